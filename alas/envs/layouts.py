"""Layout pools: every world's room arrangement, generated on the CPU at start-up.

A pool holds ``L`` layouts of one task (plan of ``K`` subtasks, ``S`` slots),
sorted by ``difficulty`` in [0, 1] so a curriculum samples indices
``[0, level * L)`` on the GPU at reset: no rejection sampling per reset.
Rejection sampling happens here, once.

All positions are world frame (Z up, metres); yaws in radians about +z. Unused
slots sit at their parking spot. Per layout and subtask ``k`` the pool stores
the matching start state used when a world is reset *into* subtask ``k``
(humanoid pose, support height under the feet, where the box is).

Layouts (the room is the square ``|x|, |y| < ROOM_HALF``):
- ``follow``: two or three pieces of furniture as obstacles; one smooth path
  that avoids them (inflated by ``clearance``) from the humanoid's start.
- ``carry``: humanoid 1-3 m from the box; box and destination (2-4.5 m from the box) each on the floor or, for
  half of the layouts (``carry_raised``), on a support 0-1 m high (the pedestal, the platform; TokenHSI's Carry).
- ``climb``: the platform 1.2-2 m ahead (its centre), facing it; its height 0.1 m (easy) to 0.5 m (hard).
- ``sit``: one of chair / armchair / sofa / bed, 1-3 m ahead.
- ``lh1``: path to the box; carry it next to a platform (0.3-0.5 m high) so it
  can serve as a step; climb the platform; sit on the chair standing on it.
- ``lh2``: path to the box; carry it beside the sofa; path to the sofa; sit.
- ``lh3``: path to the box; carry it beside the bed; path to the bedside; climb
  onto the bed; sit on it.

Imported 3D-FRONT houses (``scene=front3d``): ``alas.envs.house_layouts.build_front3d_pool``
fills the same arrays from the scene's metadata.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from alas.envs.geometry import footprint, inside_room, point_rect_dist, rects_overlap, yaw_to
from alas.envs.paths import plan_path, random_walk_path
from alas.envs.scene import BACKREST_THICK, DEFAULT_DIMS, ROOM_HALF, SLOT_ID, SLOTS, park_position

PLANS: dict[str, tuple[str, ...]] = {
    "follow": ("follow",),
    "carry": ("carry",),
    "climb": ("climb",),
    "sit": ("sit",),
    "lh1": ("follow", "carry", "climb", "sit"),
    "lh2": ("follow", "carry", "follow", "sit"),
    "lh3": ("follow", "carry", "follow", "climb", "sit"),
}
BOX_SIDES = np.array(
    [
        [0.2, 0.2, 0.2],
        [0.3, 0.3, 0.3],
        [0.4, 0.4, 0.4],
        [0.5, 0.5, 0.5],
        [0.6, 0.6, 0.6],
        [0.4, 0.3, 0.2],
        [0.5, 0.4, 0.3],
        [0.6, 0.4, 0.3],
        [0.3, 0.3, 0.5],
    ]
)  # the 9 carry boxes, m
MIN_RAISED = 0.05  # m, a lower Carry pedestal or platform is left out: the box stands on the floor


@dataclass
class LayoutCfg:
    """Pool generation settings: the ``task.layout`` keys of ``cfg/task`` (``alas.config.LayoutConfig``; the values
    and their reasons live there)."""

    pool_size: int  # layouts per pool; worlds pick one at reset
    path_dt: float  # s between stored path points (linear interpolation in between)
    path_points: int  # stored points per path
    follow_speed: tuple[float, float]  # m/s, target speed range of paths
    follow_duration: float  # s, single-skill Follow path length in time
    max_turn_rate: float  # rad/s, bound on the path's heading rate
    ramp_s: float  # s over which a path's speed ramps up from rest at its start and down at its end
    clearance: float  # m, path-to-furniture clearance (humanoid half-width + margin)
    wall_margin: float  # m, keep-out band along the walls
    carry_raised: float  # share of single-skill Carry boxes (and, drawn apart, destinations) on a raised support
    carry_raised_height: tuple[float, float]  # m, that support's height range
    carry_raised_top: float  # m, highest top of the box resting on it


@dataclass
class LayoutPool:
    """Arrays of ``L`` layouts; see the module docstring for frames."""

    task: str
    plan: tuple[str, ...]
    slot_pos: np.ndarray  # (L, S, 3) slot origin (box: its centre) at subtask 0
    slot_yaw: np.ndarray  # (L, S)
    slot_dims: np.ndarray  # (L, S, 3)
    start_xy: np.ndarray  # (L, K, 2) humanoid pelvis xy at the start of subtask k
    start_yaw: np.ndarray  # (L, K)
    start_z: np.ndarray  # (L, K) height of the surface under the feet at that start
    box_pos: np.ndarray  # (L, K, 3) box centre at the start of subtask k
    box_yaw: np.ndarray  # (L, K) box yaw at the start of subtask k (a placed box lies as its destination was checked)
    target_slot: np.ndarray  # (L, K) slot the subtask acts on (-1 for follow)
    target_pos: np.ndarray  # (L, K, 3) goal point: path end / box destination / climb or sit target
    path: np.ndarray  # (L, K, P, 2) time-indexed path points of follow subtasks (others zero)
    path_duration: np.ndarray  # (L, K) s, 0 for non-follow subtasks
    box_density: np.ndarray  # (L,) kg/m^3
    difficulty: np.ndarray  # (L,) in [0, 1], ascending
    seed: int = 0
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.difficulty)


# --- furniture dimension samplers (median real-furniture sizes) ------------------------------------------


def sample_dims(slot: str, rng: np.random.Generator) -> np.ndarray:
    """(3,) dims of one piece of furniture within the facts' ranges."""
    u = rng.uniform
    if slot == "chair":
        return np.array([u(0.42, 0.55), u(0.41, 0.69), u(0.39, 0.52)])
    if slot == "armchair":
        return np.array([u(0.55, 0.75), u(0.47, 0.60), u(0.40, 0.48)])
    if slot == "sofa":
        return np.array([u(0.80, 1.00), u(1.80, 2.40) - 0.2, u(0.40, 0.45)])
    if slot == "bed":
        return np.array([u(2.00, 2.10), u(0.90, 1.80), u(0.45, 0.60)])
    if slot == "platform":
        return np.array([u(1.2, 1.6), u(1.2, 1.6), u(0.1, 0.5)])
    if slot == "pedestal":
        return np.array([u(0.45, 0.6), u(0.45, 0.6), 0.4])
    raise KeyError(slot)


# --- per-task layout samplers ----------------------------------------------------------------------


class LayoutBuilder:
    """One layout under construction (numpy, world frame)."""

    def __init__(self, k: int, cfg: LayoutCfg):
        s = len(SLOTS)
        self.dims = np.array([DEFAULT_DIMS[x] for x in SLOTS], dtype=np.float64)  # parked slots keep these
        self.pos = np.stack([park_position(x) for x in SLOTS])
        self.pos[SLOT_ID["box"], 2] = self.dims[SLOT_ID["box"], 2] / 2
        self.yaw = np.zeros(s)
        self.start_xy, self.start_yaw, self.start_z = np.zeros((k, 2)), np.zeros(k), np.zeros(k)
        self.box_pos = np.repeat(self.pos[SLOT_ID["box"]][None], k, axis=0)  # parked unless the plan moves it
        self.box_yaw = np.zeros(k)
        self.target_slot = np.full(k, -1)
        self.target_pos = np.zeros((k, 3))
        self.path = np.zeros((k, cfg.path_points, 2))
        self.path_duration = np.zeros(k)
        self.density = 100.0
        self.difficulty = 0.0
        self.rects: list[np.ndarray] = []

    def place(self, slot, xy, yaw, dims, z=0.0):
        i = SLOT_ID[slot]
        self.pos[i] = (xy[0], xy[1], z + (dims[2] / 2 if slot == "box" else 0.0))
        self.yaw[i], self.dims[i] = yaw, dims
        if slot == "box":
            self.box_yaw[:] = yaw  # every subtask starts with the box as placed unless the plan moves it

    def fits(self, slot, xy, yaw, dims, gap=0.3) -> bool:
        r = footprint(slot, np.array(xy), yaw, dims)
        return inside_room(r, 0.3) and not any(rects_overlap(r, o, gap) for o in self.rects)

    def add(self, slot, xy, yaw, dims, z=0.0):
        self.place(slot, xy, yaw, dims, z)
        if z == 0.0:
            self.rects.append(footprint(slot, np.array(xy), yaw, dims))


def _free_xy(rng, lay: LayoutBuilder, slot, dims, tries=200, near=None, dist=(1.0, 3.0)):
    for _ in range(tries):
        if near is None:
            xy = rng.uniform(-ROOM_HALF + 1.2, ROOM_HALF - 1.2, 2)
        else:
            a = rng.uniform(-np.pi, np.pi)
            xy = np.asarray(near)[:2] + rng.uniform(*dist) * np.array([np.cos(a), np.sin(a)])
        yaw = rng.uniform(-np.pi, np.pi)
        if lay.fits(slot, xy, yaw, dims):
            return xy, yaw
    return None


def _human_ok(lay: LayoutBuilder, xy) -> bool:
    return inside_room(np.asarray(xy)[None], 0.5) and all(
        point_rect_dist(np.asarray(xy)[None], r)[0] > 0.45 for r in lay.rects
    )


def sample_box(rng):
    return BOX_SIDES[rng.integers(len(BOX_SIDES))].copy()


def approach_point(obj_xy, from_xy, standoff):
    """Point ``standoff`` m from obj towards ``from_xy`` and the yaw facing obj from there."""
    d = np.asarray(from_xy, float) - np.asarray(obj_xy, float)[:2]
    d /= np.linalg.norm(d) + 1e-9
    p = np.asarray(obj_xy, float)[:2] + standoff * d
    return p, float(np.arctan2(-d[1], -d[0]))


def seat_front(slot, pos, yaw, dims, dist):
    """Point ``dist`` m in front of a seat's front edge (along its facing) and the yaw facing it."""
    f = np.array([np.cos(yaw), np.sin(yaw)])
    return np.asarray(pos[:2]) + f * (dims[0] / 2 + dist), yaw + np.pi


def _sit_target(slot, pos, yaw, dims, seat_z) -> np.ndarray:
    """Pelvis target when seated: over the seat centre (biased forward of the backrest), at the seat top."""
    f = np.array([np.cos(yaw), np.sin(yaw)])
    off = 0.0 if slot == "bed" else BACKREST_THICK / 2
    xy = np.asarray(pos[:2]) + f * off
    return np.array([xy[0], xy[1], seat_z])


def follow_then_carry(
    lay: LayoutBuilder,
    rng,
    start,
    bxy,
    dest,
    dest_yaw: float,
    box,
    obstacles,
    cfg: LayoutCfg,
    speed: float,
    inside=None,
) -> bool:
    """Fill subtasks 0 (a path from ``start`` to 0.7 m before the box at ``bxy``) and 1 (carry the box to
    ``dest``) of an LH layout; later subtasks start with the box at ``dest``, turned to ``dest_yaw`` (the yaw its
    destination footprint was checked at). False if no path was found."""
    pre_box, yaw_box = approach_point(bxy, start, 0.7)
    p1 = plan_path(rng, start, pre_box, obstacles, cfg, speed, inside=inside)
    if p1 is None:
        return False
    lay.path[0], lay.path_duration[0] = p1
    lay.start_xy[0], lay.start_yaw[0] = start, yaw_to(p1[0][0], p1[0][min(5, cfg.path_points - 1)])
    lay.target_pos[0, :2] = pre_box
    lay.box_pos[:] = lay.pos[SLOT_ID["box"]]
    lay.start_xy[1], lay.start_yaw[1] = pre_box, yaw_box  # carry starts before the box, facing it
    lay.target_slot[1] = SLOT_ID["box"]
    lay.target_pos[1] = (dest[0], dest[1], box[2] / 2)
    lay.box_pos[2:] = (dest[0], dest[1], box[2] / 2)
    lay.box_yaw[2:] = dest_yaw
    return True


def _layout_follow(rng, cfg, k):
    lay = LayoutBuilder(k, cfg)
    for slot in rng.choice(["chair", "armchair", "sofa", "platform", "bed"], size=rng.integers(2, 4), replace=False):
        dims = sample_dims(slot, rng)
        got = _free_xy(rng, lay, slot, dims)
        if got:
            lay.add(slot, got[0], got[1], dims)
    return follow_walk(
        lay, rng, cfg, lambda: rng.uniform(-ROOM_HALF + 1.5, ROOM_HALF - 1.5, 2), lambda p: _human_ok(lay, p)
    )


def follow_walk(lay: LayoutBuilder, rng, cfg: LayoutCfg, sample_start, start_ok, inside=None):
    """Fill the single Follow subtask with a random-walk path from a free start; ``lay`` or None after 50 tries.

    ``sample_start() -> (2,)`` proposes starts, ``start_ok(p) -> bool`` accepts them, ``inside`` is the room
    test of ``random_walk_path`` (imported houses). Difficulty = the path's speed within ``follow_speed``.
    """
    speed = rng.uniform(*cfg.follow_speed)
    for _ in range(50):
        start = sample_start()
        if not start_ok(start):
            continue
        yaw = rng.uniform(-np.pi, np.pi)
        got = random_walk_path(rng, start, yaw, lay.rects, cfg, speed, tries=20, inside=inside)
        if got:
            lay.path[0], lay.path_duration[0] = got
            lay.start_xy[0], lay.start_yaw[0] = start, yaw
            lay.target_pos[0, :2] = got[0][-1]
            lay.difficulty = (speed - cfg.follow_speed[0]) / (cfg.follow_speed[1] - cfg.follow_speed[0] + 1e-9)
            return lay
    return None


def _layout_carry(rng, cfg, k, kidx=0, lay=None, start=None):
    """Carry in an empty room (single skill). As in TokenHSI, a share ``cfg.carry_raised`` of the boxes starts on a
    pedestal and a share of the destinations is the top of a platform (the ``platform`` slot), each of uniform
    height in ``cfg.carry_raised_height`` and lowered so that the box's top stays below ``cfg.carry_raised_top``;
    the rest are on the floor. Difficulty grows, in equal thirds, with the box mass, with how low the box starts
    and with how low its destination is (a box at hand height is picked up, and put down, without a squat)."""
    lay = lay or LayoutBuilder(k, cfg)
    u = rng.uniform()
    box = sample_box(rng)
    start = rng.uniform(-ROOM_HALF + 2, ROOM_HALF - 2, 2) if start is None else start
    got = _free_xy(rng, lay, "pedestal", (0.6, 0.6, 1), near=start, dist=(1.0, 3.0))
    if got is None:
        return None
    bxy = got[0]
    ped_h = _raised_height(rng, cfg, box)
    if ped_h > 0.0:  # a top 5 cm inside the box's footprint on each side (0.15 m at least): hands reach its sides
        lay.add("pedestal", bxy, got[1], np.array([max(box[0] - 0.1, 0.15), max(box[1] - 0.1, 0.15), ped_h]))
    dest = _free_xy(rng, lay, "box", box + 0.6, near=bxy, dist=(2.0, 4.5))
    if dest is None or not _human_ok(lay, start):
        return None
    lay.add("box", bxy, got[1], box, z=ped_h)
    lay.rects.append(footprint("box", np.array(dest[0]), 0.0, box + 0.4))
    dest_h = _raised_height(rng, cfg, box)
    if dest_h > 0.0:  # a square top that holds the box centred at any yaw, 5 cm to spare
        side = float(np.hypot(box[0], box[1])) + 0.1
        lay.add("platform", dest[0], 0.0, np.array([side, side, dest_h]))
        if not _human_ok(lay, start):
            return None
    lay.start_xy[kidx], lay.start_yaw[kidx] = start, yaw_to(start, bxy) + rng.normal(0, 0.3)
    lay.box_pos[kidx] = lay.pos[SLOT_ID["box"]]
    lay.target_slot[kidx] = SLOT_ID["box"]
    lay.target_pos[kidx] = (dest[0][0], dest[0][1], dest_h + box[2] / 2)
    lay.density = 100.0 * (0.5 + 0.5 * u)
    low = lambda h: 1.0 - h / max(cfg.carry_raised_height[1], 1e-9)  # noqa: E731  0 at the highest support, 1 on the floor
    lay.difficulty = (u + low(ped_h) + low(dest_h)) / 3.0
    return lay


def _raised_height(rng, cfg, box) -> float:
    """m, the height of a Carry support under ``box`` (dims (3,)): with probability ``cfg.carry_raised`` uniform in
    ``cfg.carry_raised_height`` and at most ``cfg.carry_raised_top`` less the box's height, else 0 (the floor; also
    for a support lower than ``MIN_RAISED``)."""
    raised = rng.uniform() < cfg.carry_raised
    h = min(rng.uniform(*cfg.carry_raised_height), cfg.carry_raised_top - box[2])
    return float(h) if raised and h > MIN_RAISED else 0.0


def _layout_climb(rng, cfg, k):
    lay = LayoutBuilder(k, cfg)
    u = rng.uniform()
    dims = sample_dims("platform", rng)
    dims[2] = 0.1 + 0.4 * u
    start = rng.uniform(-ROOM_HALF + 2, ROOM_HALF - 2, 2)
    got = _free_xy(rng, lay, "platform", dims, near=start, dist=(1.2, 2.0))  # 0.45-1.4 m from its edge
    if got is None:
        return None
    lay.add("platform", got[0], got[1], dims)
    if not _human_ok(lay, start):
        return None
    lay.start_xy[0], lay.start_yaw[0] = start, yaw_to(start, got[0]) + rng.normal(0, 0.3)
    lay.target_slot[0] = SLOT_ID["platform"]
    lay.target_pos[0] = (got[0][0], got[0][1], dims[2])
    lay.difficulty = u
    return lay


def _layout_sit(rng, cfg, k):
    lay = LayoutBuilder(k, cfg)
    slot = str(rng.choice(["chair", "armchair", "sofa", "bed"]))
    dims = sample_dims(slot, rng)
    got = _free_xy(rng, lay, slot, dims)
    if got is None:
        return None
    lay.add(slot, got[0], got[1], dims)
    front, _ = seat_front(slot, lay.pos[SLOT_ID[slot]], got[1], dims, rng.uniform(0.8, 2.5))
    start = front + rng.normal(0, 0.5, 2)
    if not _human_ok(lay, start):
        return None
    lay.start_xy[0], lay.start_yaw[0] = start, yaw_to(start, got[0]) + rng.normal(0, 0.3)
    lay.target_slot[0] = SLOT_ID[slot]
    lay.target_pos[0] = _sit_target(slot, lay.pos[SLOT_ID[slot]], got[1], dims, dims[2])
    lay.difficulty = rng.uniform()
    return lay


def _layout_lh(rng, cfg, task):
    plan = PLANS[task]
    k = len(plan)
    lay = LayoutBuilder(k, cfg)
    speed = rng.uniform(*cfg.follow_speed)
    # 1. the goal furniture
    if task == "lh1":
        goal_slot, gdims = "platform", sample_dims("platform", rng)
        gdims[2] = rng.uniform(0.3, 0.5)
    else:
        goal_slot = "sofa" if task == "lh2" else "bed"
        gdims = sample_dims(goal_slot, rng)
    got = _free_xy(rng, lay, goal_slot, gdims)
    if got is None:
        return None
    gxy, gyaw = got
    lay.add(goal_slot, gxy, gyaw, gdims)
    gpos = lay.pos[SLOT_ID[goal_slot]]
    # 2. the box destination beside the goal (LH1: against the platform's front edge, as a step)
    box = sample_box(rng)
    f = np.array([np.cos(gyaw), np.sin(gyaw)])
    side = np.array([-f[1], f[0]])
    if task == "lh1":
        dest = gxy + f * (gdims[0] / 2 + box[0] / 2 + 0.05)
    elif task == "lh2":
        dest = gxy + side * (gdims[1] / 2 + 0.35 + box[1] / 2) + f * 0.2
    else:
        dest = gxy + f * (gdims[0] / 2 + 0.4 + box[0] / 2)  # past the foot of the bed
    dest_rect = footprint("box", np.array(dest), gyaw, box)
    if not inside_room(dest_rect, 0.3) or any(rects_overlap(dest_rect, r, 0.02) for r in lay.rects):
        return None
    # 3. the box's start and the humanoid's start
    got = _free_xy(rng, lay, "box", box + 0.8, near=dest, dist=(2.0, 4.5))
    if got is None:
        return None
    bxy, byaw = got
    lay.add("box", bxy, byaw, box)
    lay.rects.append(dest_rect)
    start = None
    for _ in range(100):
        a = rng.uniform(-np.pi, np.pi)
        cand = bxy + rng.uniform(2.5, 5.0) * np.array([np.cos(a), np.sin(a)])
        if _human_ok(lay, cand):
            start = cand
            break
    if start is None:
        return None
    box_rect = lay.rects[-2]  # the path ends 0.7 m before the box: only it may be near
    if not follow_then_carry(
        lay, rng, start, bxy, dest, gyaw, box, [r for r in lay.rects if r is not box_rect], cfg, speed
    ):
        return None
    lay.rects = [r for r in lay.rects if r is not box_rect]  # the box has moved to ``dest``
    after_carry = None
    for toward in (bxy, gxy + 3.0 * (dest - gxy), dest + side, dest - side):  # stand back from the placed box
        cand, yaw_after = approach_point(dest, toward, max(box[:2]) / 2 + 0.6)
        if _human_ok(lay, cand):
            after_carry = cand
            break
    if after_carry is None:
        return None
    if task == "lh1":
        cdims = sample_dims("chair", rng)
        cdims[:2] = np.minimum(cdims[:2], gdims[:2] / 2.2)
        cxy = gxy - f * (gdims[0] / 2 - cdims[0] / 2 - 0.05)  # chair at the platform's back, facing +f
        lay.place("chair", cxy, gyaw, cdims, z=gdims[2])
        # climb (k = 2): from behind the placed box; target = platform top in front of the chair
        lay.start_xy[2], lay.start_yaw[2] = after_carry, yaw_after
        lay.target_slot[2] = SLOT_ID["platform"]
        stand = gxy + f * (gdims[0] / 2 - 0.35)
        lay.target_pos[2] = (stand[0], stand[1], gdims[2])
        # sit (k = 3): standing on the platform in front of the chair
        lay.start_xy[3], lay.start_yaw[3], lay.start_z[3] = stand, gyaw + np.pi, gdims[2]
        lay.target_slot[3] = SLOT_ID["chair"]
        lay.target_pos[3] = _sit_target("chair", lay.pos[SLOT_ID["chair"]], gyaw, cdims, gdims[2] + cdims[2])
    else:
        # follow 2 (k = 2): from beside the placed box to the seat's front / the bedside
        if task == "lh2":
            goal2, yaw2 = seat_front("sofa", gpos, gyaw, gdims, 0.55)
        else:
            goal2, yaw2 = seat_front("bed", gpos, gyaw + np.pi / 2, gdims[[1, 0, 2]], 0.55)
        p2 = plan_path(rng, after_carry, goal2, lay.rects, cfg, speed) if _human_ok(lay, goal2) else None
        if p2 is None:
            return None
        lay.path[2], lay.path_duration[2] = p2
        lay.start_xy[2], lay.start_yaw[2] = after_carry, yaw_to(p2[0][0], p2[0][min(5, cfg.path_points - 1)])
        lay.target_pos[2, :2] = goal2
        if task == "lh2":
            lay.start_xy[3], lay.start_yaw[3] = goal2, yaw2
            lay.target_slot[3] = SLOT_ID["sofa"]
            lay.target_pos[3] = _sit_target("sofa", gpos, gyaw, gdims, gdims[2])
        else:
            lay.start_xy[3], lay.start_yaw[3] = goal2, yaw2
            lay.target_slot[3] = SLOT_ID["bed"]
            lay.target_pos[3] = (gxy[0], gxy[1], gdims[2])
            lay.start_xy[4], lay.start_yaw[4], lay.start_z[4] = gxy, gyaw, gdims[2]
            lay.target_slot[4] = SLOT_ID["bed"]
            lay.target_pos[4] = _sit_target("bed", gpos, gyaw, gdims, gdims[2])
    lay.difficulty = rng.uniform()
    return lay


def _one(task, rng, cfg):
    k = len(PLANS[task])
    if task == "follow":
        return _layout_follow(rng, cfg, k)
    if task == "carry":
        return _layout_carry(rng, cfg, k)
    if task == "climb":
        return _layout_climb(rng, cfg, k)
    if task == "sit":
        return _layout_sit(rng, cfg, k)
    return _layout_lh(rng, cfg, task)


def build_pool(task: str, cfg: LayoutCfg, seed: int, max_tries_per_layout: int = 200) -> LayoutPool:
    """Generate ``cfg.pool_size`` layouts of ``task`` (deterministic in ``seed``), sorted by difficulty."""
    if task not in PLANS:
        raise ValueError(f"task={task!r}: expected one of {sorted(PLANS)}")
    rng = np.random.default_rng(seed)
    lays = []
    fails = 0
    while len(lays) < cfg.pool_size:
        lay = _one(task, rng, cfg)
        if lay is None:
            fails += 1
            if fails > max_tries_per_layout * cfg.pool_size:
                raise RuntimeError(f"layout pool for {task}: too many rejections ({fails}); loosen LayoutCfg")
            continue
        lays.append(lay)
    return stack_layouts(task, lays, seed, fails)


def stack_layouts(task: str, lays: list, seed: int, fails: int, meta: dict | None = None) -> LayoutPool:
    order = np.argsort([lay.difficulty for lay in lays], kind="stable")
    lays = [lays[i] for i in order]

    def st(attr):
        return np.stack([getattr(x, attr) for x in lays]).astype(np.float32)

    return LayoutPool(
        task=task,
        plan=PLANS[task],
        slot_pos=st("pos"),
        slot_yaw=st("yaw"),
        slot_dims=st("dims"),
        start_xy=st("start_xy"),
        start_yaw=st("start_yaw"),
        start_z=st("start_z"),
        box_pos=st("box_pos"),
        box_yaw=st("box_yaw"),
        target_slot=np.stack([x.target_slot for x in lays]).astype(np.int64),
        target_pos=st("target_pos"),
        path=st("path"),
        path_duration=st("path_duration"),
        box_density=st("density"),
        difficulty=st("difficulty"),
        seed=seed,
        meta={"rejections": fails, **(meta or {})},
    )
