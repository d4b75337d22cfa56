"""Layout pools of imported 3D-FRONT houses (``scene=front3d``): the same ``LayoutPool`` arrays as the
procedural room, generated from the import's metadata."""

from __future__ import annotations

import numpy as np

from alas.envs.geometry import footprint, point_rect_dist, rects_overlap, yaw_to
from alas.envs.imported_scene import CLIMB_CATEGORIES, SIT_CATEGORIES
from alas.envs.layouts import (
    PLANS,
    LayoutBuilder,
    LayoutCfg,
    LayoutPool,
    approach_point,
    follow_then_carry,
    follow_walk,
    sample_box,
    seat_front,
    stack_layouts,
)
from alas.envs.paths import plan_path
from alas.envs.scene import SLOT_ID, SLOTS, park_position

# --- imported houses (scene=front3d) ---------------------------------------------------------------
#
# The same ``LayoutPool`` arrays, generated from an ``ImportedScene``'s metadata. Slots
# 0 .. len(SLOTS)-1 are the procedural ones (only the box is used; the rest stay parked beyond
# the house); slots len(SLOTS) + j are the imported objects (fixed pose and dims in every
# layout). Free floor = inside a floor piece's XY outline (also at +-margin in x and y),
# ``margin`` away from every wall piece's XY rectangle, and outside every object's oriented
# bounding-box footprint (inflated by the usual clearances). Per task:
# - follow: a random-walk path on free floor avoiding every object (``clearance``).
# - carry: the box on free floor 1-3 m from the humanoid, destination 2-4.5 m away on free floor
#   (no pedestal curriculum: difficulty only raises the box density, as in the procedural pool).
# - climb: an object of CLIMB_CATEGORIES with a climb_target at most ``max_climb_height`` high;
#   the humanoid starts 1.2-3 m from its footprint; target = its climb_target.
# - sit: an object of SIT_CATEGORIES with a sit_target; start 0.8-2.5 m in front of it.
# - lh1: box carried against a climb object's side (front first) as a step; climb it; sit on
#   the same object (it must have a sit_target too: stool or bed).
# - lh2: box carried beside a seat; path to the seat's front; sit.
# - lh3: box carried past the foot of a bed; path to a bedside; climb onto it; sit on it.


class MissingCategoryError(ValueError):
    """The imported scene lacks an object a task needs."""


class _House:
    """Free-floor tests of an imported scene (world XY, metres)."""

    def __init__(self, scene):
        self.scene = scene
        self.polys = [p for p in scene.floor_polys if len(p) >= 3]
        self.walls = scene.wall_rects
        self.lo, self.hi = scene.bounds

    def on_floor(self, q: np.ndarray) -> np.ndarray:
        on = np.zeros(len(q), dtype=bool)
        for poly in self.polys:  # CCW convex: left of every edge
            e = np.roll(poly, -1, 0) - poly
            cross = e[None, :, 0] * (q[:, None, 1] - poly[None, :, 1]) - e[None, :, 1] * (
                q[:, None, 0] - poly[None, :, 0]
            )
            on |= (cross >= -1e-9).all(1)
        return on

    def inside(self, pts, margin) -> bool:
        """All points on the floor (also when moved +-margin along x / y) and ``margin`` from every wall."""
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        m = max(float(margin), 0.0)
        off = np.array([[0, 0], [m, 0], [-m, 0], [0, m], [0, -m]])
        if not self.on_floor((pts[:, None] + off).reshape(-1, 2)).all():
            return False
        return all(point_rect_dist(pts, w).min() >= margin for w in self.walls)

    def rect_free(self, rect, others, gap) -> bool:
        return (
            self.inside(rect, gap)
            and not any(rects_overlap(rect, w, gap) for w in self.walls)
            and not any(rects_overlap(rect, o, gap) for o in others)
        )

    def human_ok(self, xy, rects) -> bool:
        return self.inside(np.asarray(xy)[None], 0.5) and all(
            point_rect_dist(np.asarray(xy)[None], r)[0] > 0.45 for r in rects
        )

    def sample(self, rng, margin=0.5) -> np.ndarray:
        return rng.uniform(self.lo + margin, self.hi - margin)


def _house_layout(k: int, cfg: LayoutCfg, scene) -> LayoutBuilder:
    """A layout with every procedural slot parked beyond the house and the imported objects appended."""
    lay = LayoutBuilder(k, cfg)
    lay.pos = np.stack([park_position(x, scene.park_xy) for x in SLOTS])
    lay.pos[SLOT_ID["box"], 2] = lay.dims[SLOT_ID["box"], 2] / 2
    lay.box_pos = np.repeat(lay.pos[SLOT_ID["box"]][None], k, axis=0)
    lay.box_yaw = np.zeros(k)
    if scene.objects:
        lay.pos = np.concatenate([lay.pos, np.stack([o.pos for o in scene.objects])])
        lay.yaw = np.concatenate([lay.yaw, [o.yaw for o in scene.objects]])
        lay.dims = np.concatenate([lay.dims, np.stack([o.dims for o in scene.objects])])
    lay.rects = [o.rect for o in scene.objects]
    return lay


def _half_along(o, d) -> float:
    """Half extent of object ``o``'s oriented footprint along the unit direction ``d`` (2,)."""
    f = np.array([np.cos(o.yaw), np.sin(o.yaw)])
    return abs(d @ f) * o.dims[0] / 2 + abs(d[0] * -f[1] + d[1] * f[0]) * o.dims[1] / 2


def _first_free(house, rects, draw, tries=50):
    """The first of ``tries`` humanoid positions ``draw()`` that is free of ``rects``, else None."""
    for _ in range(tries):
        p = draw()
        if house.human_ok(p, rects):
            return p
    return None


def _near(rng, house, rects, center, dist, tries=50):
    """A free humanoid position ``dist`` (lo, hi) m from ``center``."""

    def draw():
        a = rng.uniform(-np.pi, np.pi)
        return np.asarray(center)[:2] + rng.uniform(*dist) * np.array([np.cos(a), np.sin(a)])

    return _first_free(house, rects, draw, tries)


def _free_box(rng, house, lay, dims, near, dist, gap=0.3, tries=200):
    for _ in range(tries):
        a = rng.uniform(-np.pi, np.pi)
        xy = np.asarray(near)[:2] + rng.uniform(*dist) * np.array([np.cos(a), np.sin(a)])
        yaw = rng.uniform(-np.pi, np.pi)
        if house.rect_free(footprint("box", xy, yaw, dims), lay.rects, gap):
            return xy, yaw
    return None


def _h_follow(rng, cfg, k, house, scene):
    lay = _house_layout(k, cfg, scene)
    return follow_walk(
        lay, rng, cfg, lambda: house.sample(rng), lambda p: house.human_ok(p, lay.rects), inside=house.inside
    )


def _h_carry(rng, cfg, k, house, scene):
    lay = _house_layout(k, cfg, scene)
    u = rng.uniform()
    box = sample_box(rng)
    start = house.sample(rng)
    if not house.human_ok(start, lay.rects):
        return None
    got = _free_box(rng, house, lay, box + 0.2, start, (1.0, 3.0))
    if got is None:
        return None
    bxy, byaw = got
    lay.place("box", bxy, byaw, box)
    lay.rects.append(footprint("box", bxy, byaw, box))
    dest = _free_box(rng, house, lay, box + 0.6, bxy, (2.0, 4.5))
    if dest is None or not house.human_ok(start, lay.rects):
        return None
    lay.start_xy[0], lay.start_yaw[0] = start, yaw_to(start, bxy) + rng.normal(0, 0.3)
    lay.box_pos[0] = lay.pos[SLOT_ID["box"]]
    lay.target_slot[0] = SLOT_ID["box"]
    lay.target_pos[0] = (dest[0][0], dest[0][1], box[2] / 2)
    lay.density = 100.0 * (0.5 + 0.5 * u)
    lay.difficulty = u
    return lay


def _h_climb(rng, cfg, k, house, scene, cands):
    lay = _house_layout(k, cfg, scene)
    j = int(cands[rng.integers(len(cands))])
    o = scene.objects[j]

    def draw():
        a = rng.uniform(-np.pi, np.pi)
        d = np.array([np.cos(a), np.sin(a)])
        return o.pos[:2] + d * (_half_along(o, d) + rng.uniform(1.2, 3.0))

    start = _first_free(house, lay.rects, draw)
    if start is None:
        return None
    lay.start_xy[0], lay.start_yaw[0] = start, yaw_to(start, o.climb_target) + rng.normal(0, 0.3)
    lay.target_slot[0] = len(SLOTS) + j
    lay.target_pos[0] = o.climb_target
    lay.difficulty = float(np.clip((o.climb_target[2] - 0.1) / 0.4, 0.0, 1.0)) + 1e-3 * rng.uniform()
    return lay


def _h_sit(rng, cfg, k, house, scene, cands):
    lay = _house_layout(k, cfg, scene)
    j = int(cands[rng.integers(len(cands))])
    o = scene.objects[j]

    def draw():
        a = o.yaw + rng.normal(0, 0.8)  # mostly in front of the seat
        d = np.array([np.cos(a), np.sin(a)])
        return o.pos[:2] + d * (_half_along(o, d) + rng.uniform(0.8, 2.5)) + rng.normal(0, 0.3, 2)

    start = _first_free(house, lay.rects, draw)
    if start is None:
        return None
    lay.start_xy[0], lay.start_yaw[0] = start, yaw_to(start, o.sit_target) + rng.normal(0, 0.3)
    lay.target_slot[0] = len(SLOTS) + j
    lay.target_pos[0] = o.sit_target
    lay.difficulty = rng.uniform()
    return lay


def _h_lh(rng, cfg, task, house, scene, cands):
    plan = PLANS[task]
    k = len(plan)
    lay = _house_layout(k, cfg, scene)
    speed = rng.uniform(*cfg.follow_speed)
    j = int(cands[rng.integers(len(cands))])
    g = scene.objects[j]
    gxy, gyaw, gdims = g.pos[:2], g.yaw, g.dims
    f = np.array([np.cos(gyaw), np.sin(gyaw)])
    side = np.array([-f[1], f[0]])
    box = sample_box(rng)
    # 1. the box destination next to the goal object
    if task == "lh1":  # against one of its sides (front first), as a step
        dests = [gxy + d * (_half_along(g, d) + box[0] / 2 + 0.05) for d in (f, -f, side, -side)]
    elif task == "lh2":  # beside the seat
        sgn = rng.choice([1.0, -1.0])
        dests = [gxy + s * side * (gdims[1] / 2 + 0.35 + box[1] / 2) + f * 0.2 for s in (sgn, -sgn)]
    else:  # past the foot of the bed, else beside it
        dests = [gxy + f * (gdims[0] / 2 + 0.4 + box[0] / 2)] + [
            gxy + s * side * (gdims[1] / 2 + 0.4 + box[1] / 2) for s in (1.0, -1.0)
        ]
    dest = dest_rect = None
    for cand in dests:
        r = footprint("box", cand, gyaw, box)
        if house.rect_free(r, lay.rects, 0.02):
            dest, dest_rect = cand, r
            break
    if dest is None:
        return None
    # 2. the box's start and the humanoid's start
    got = _free_box(rng, house, lay, box + 0.8, dest, (2.0, 4.5))
    if got is None:
        return None
    bxy, byaw = got
    lay.place("box", bxy, byaw, box)
    box_rect = footprint("box", bxy, byaw, box)
    others = list(lay.rects)
    start = _near(rng, house, others + [box_rect, dest_rect], bxy, (2.5, 5.0), tries=100)
    if start is None:
        return None
    if not follow_then_carry(
        lay, rng, start, bxy, dest, gyaw, box, others + [dest_rect], cfg, speed, inside=house.inside
    ):
        return None
    rects = others + [dest_rect]  # the box now stands at ``dest``
    after_carry = None
    for toward in (bxy, dest + 3.0 * (dest - gxy), dest + side, dest - side):
        cand, yaw_after = approach_point(dest, toward, max(box[:2]) / 2 + 0.6)
        if house.human_ok(cand, rects):
            after_carry = cand
            break
    if after_carry is None:
        return None
    ts = len(SLOTS) + j
    if task == "lh1":
        lay.start_xy[2], lay.start_yaw[2] = after_carry, yaw_after
        lay.target_slot[2], lay.target_pos[2] = ts, g.climb_target
        lay.start_xy[3], lay.start_yaw[3], lay.start_z[3] = g.climb_target[:2], gyaw, g.climb_target[2]
        lay.target_slot[3], lay.target_pos[3] = ts, g.sit_target
    else:
        goal2 = None
        if task == "lh2":
            cands2 = [seat_front("sofa", g.pos, gyaw, gdims, 0.55)]
        else:
            cands2 = [seat_front("bed", g.pos, gyaw + s * np.pi / 2, gdims[[1, 0, 2]], 0.55) for s in (1, -1)]
        for goal2_c, yaw2_c in cands2:
            if house.human_ok(goal2_c, rects):
                goal2, yaw2 = goal2_c, yaw2_c
                break
        p2 = plan_path(rng, after_carry, goal2, rects, cfg, speed, inside=house.inside) if goal2 is not None else None
        if p2 is None:
            return None
        lay.path[2], lay.path_duration[2] = p2
        lay.start_xy[2], lay.start_yaw[2] = after_carry, yaw_to(p2[0][0], p2[0][min(5, cfg.path_points - 1)])
        lay.target_pos[2, :2] = goal2
        lay.start_xy[3], lay.start_yaw[3] = goal2, yaw2
        if task == "lh2":
            lay.target_slot[3], lay.target_pos[3] = ts, g.sit_target
        else:
            lay.target_slot[3], lay.target_pos[3] = ts, g.climb_target
            lay.start_xy[4], lay.start_yaw[4], lay.start_z[4] = g.climb_target[:2], gyaw, g.climb_target[2]
            lay.target_slot[4], lay.target_pos[4] = ts, g.sit_target
    lay.difficulty = rng.uniform()
    return lay


def front3d_candidates(task: str, scene, max_climb_height: float) -> list[int] | None:
    """Indices of the imported objects ``task`` may target (None: the task needs none).

    Raises ``MissingCategoryError`` naming the task, the categories and the scene file when empty.
    """

    def climbable(j):
        return scene.objects[j].climb_target[2] <= max_climb_height

    if task in ("follow", "carry"):
        return None
    if task in ("sit", "lh2"):
        cands = scene.candidates(SIT_CATEGORIES, "sit_target")
        need = f"a seat ({'/'.join(SIT_CATEGORIES)}) with a sit_target"
    elif task == "climb":
        cands = [j for j in scene.candidates(CLIMB_CATEGORIES, "climb_target") if climbable(j)]
        need = f"a {'/'.join(CLIMB_CATEGORIES)} with a climb_target at most {max_climb_height} m high"
    elif task == "lh1":
        cands = [
            j
            for j in scene.candidates(CLIMB_CATEGORIES, "climb_target")
            if climbable(j) and scene.objects[j].sit_target is not None
        ]
        need = (
            f"a {'/'.join(CLIMB_CATEGORIES)} with a climb_target at most {max_climb_height} m high "
            "and a sit_target (climbed, then sat on)"
        )
    else:
        cands = [
            j
            for j in scene.candidates(("bed",), "climb_target")
            if climbable(j) and scene.objects[j].sit_target is not None
        ]
        need = f"a bed with a sit_target and a climb_target at most {max_climb_height} m high"
    if not cands:
        room = f" (room {scene.room!r})" if scene.room else ""
        raise MissingCategoryError(
            f"task={task}: scene {scene.path}{room} has no {need}; its objects by category: {scene.counts()}"
        )
    return cands


def build_front3d_pool(
    task: str, cfg: LayoutCfg, seed: int, scene, max_climb_height: float, max_tries_per_layout: int = 200
) -> LayoutPool:
    """``cfg.pool_size`` layouts of ``task`` in an imported scene (deterministic in ``seed``)."""
    if task not in PLANS:
        raise ValueError(f"task={task!r}: expected one of {sorted(PLANS)}")
    cands = front3d_candidates(task, scene, max_climb_height)
    house = _House(scene)
    rng = np.random.default_rng(seed)
    k = len(PLANS[task])
    lays, fails = [], 0
    while len(lays) < cfg.pool_size:
        if task == "follow":
            lay = _h_follow(rng, cfg, k, house, scene)
        elif task == "carry":
            lay = _h_carry(rng, cfg, k, house, scene)
        elif task == "climb":
            lay = _h_climb(rng, cfg, k, house, scene, cands)
        elif task == "sit":
            lay = _h_sit(rng, cfg, k, house, scene, cands)
        else:
            lay = _h_lh(rng, cfg, task, house, scene, cands)
        if lay is None:
            fails += 1
            if fails > max_tries_per_layout * cfg.pool_size:
                raise RuntimeError(
                    f"layout pool for {task} in {scene.path}: too many rejections ({fails}); the free "
                    "floor may be too small (lower task.layout.follow_speed / follow_duration, "
                    "or pick a larger scene.room)"
                )
            continue
        lays.append(lay)
    return stack_layouts(task, lays, seed, fails, {"scene": str(scene.path)})
