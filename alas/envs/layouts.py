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
- ``carry``: humanoid 1-3 m from the box; box on the floor or on the pedestal
  (higher for easier layouts); destination 2-4.5 m from the box, on the floor.
- ``climb``: the platform 1-3 m ahead; its height 0.1 m (easy) to 0.5 m (hard).
- ``sit``: one of chair / armchair / sofa / bed, 1-3 m ahead.
- ``lh1``: path to the box; carry it next to a platform (0.3-0.5 m high) so it
  can serve as a step; climb the platform; sit on the chair standing on it.
- ``lh2``: path to the box; carry it beside the sofa; path to the sofa; sit.
- ``lh3``: path to the box; carry it beside the bed; path to the bedside; climb
  onto the bed; sit on it.

Imported 3D-FRONT houses (``scene=front3d``): ``build_front3d_pool`` fills the same
arrays from the scene's metadata; see the section at the end of this module.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from alas.envs.scene import BACKREST_THICK, DEFAULT_DIMS, HEADBOARD_THICK, ROOM_HALF, SLOT_ID, SLOTS, park_position

PLANS: dict[str, tuple[str, ...]] = {
    "follow": ("follow",), "carry": ("carry",), "climb": ("climb",), "sit": ("sit",),
    "lh1": ("follow", "carry", "climb", "sit"),
    "lh2": ("follow", "carry", "follow", "sit"),
    "lh3": ("follow", "carry", "follow", "climb", "sit"),
}
BOX_SIDES = np.array([[0.2, 0.2, 0.2], [0.3, 0.3, 0.3], [0.4, 0.4, 0.4], [0.5, 0.5, 0.5], [0.6, 0.6, 0.6],
                      [0.4, 0.3, 0.2], [0.5, 0.4, 0.3], [0.6, 0.4, 0.3], [0.3, 0.3, 0.5]])  # the 9 carry boxes, m


@dataclass
class LayoutCfg:
    """Pool generation settings (the task config overrides these)."""

    pool_size: int = 1024  # layouts per pool; worlds pick one at reset
    path_dt: float = 0.1  # s between stored path points (linear interpolation in between)
    path_points: int = 160  # stored points per path (16 s at 0.1 s)
    follow_speed: tuple[float, float] = (0.5, 1.5)  # m/s, target speed range of paths
    follow_duration: float = 8.0  # s, single-skill Follow path length in time
    max_turn_rate: float = 2.0  # rad/s, bound on the path's heading rate
    clearance: float = 0.45  # m, path-to-furniture clearance (humanoid half-width + margin)
    wall_margin: float = 0.6  # m, keep-out band along the walls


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


# --- geometry helpers -------------------------------------------------------------------------

def _rect(xy, yaw, half) -> np.ndarray:
    """(4, 2) corners of a rectangle centred at xy with half extents ``half`` (2,), rotated by yaw."""
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.array([[c, -s], [s, c]])
    pts = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * half
    return pts @ r.T + xy


def rects_overlap(a: np.ndarray, b: np.ndarray, gap: float = 0.0) -> bool:
    """Separating-axis test of two convex quads (4, 2); ``gap`` inflates the separation needed."""
    for poly in (a, b):
        for i in range(4):
            e = poly[(i + 1) % 4] - poly[i]
            n = np.array([-e[1], e[0]]) / (np.linalg.norm(e) + 1e-12)
            pa, pb = a @ n, b @ n
            if pa.max() + gap <= pb.min() or pb.max() + gap <= pa.min():
                return False
    return True


def point_rect_dist(p: np.ndarray, rect: np.ndarray) -> np.ndarray:
    """Distance (M,) of points (M, 2) to a convex quad (4, 2) (0 inside)."""
    d = np.full(len(p), np.inf)
    left = np.ones(len(p), dtype=bool)  # inside = on the same side of every edge, for either winding
    right = np.ones(len(p), dtype=bool)  # (``_rect`` winds clockwise)
    for i in range(4):
        a, b = rect[i], rect[(i + 1) % 4]
        e = b - a
        t = np.clip(((p - a) @ e) / (e @ e), 0.0, 1.0)
        d = np.minimum(d, np.linalg.norm(p - (a + t[:, None] * e), axis=1))
        cross = e[0] * (p[:, 1] - a[1]) - e[1] * (p[:, 0] - a[0])
        left &= cross >= 0
        right &= cross <= 0
    return np.where(left | right, 0.0, d)


def footprint(slot: str, pos, yaw, dims) -> np.ndarray:
    """(4, 2) floor footprint of a slot including backrests, arms and headboards."""
    a, b = dims[0], dims[1]
    if slot == "box":
        return _rect(pos[:2], yaw, np.array([a, b]) / 2)
    if slot == "bed":  # headboard behind -x
        c = np.array(pos[:2]) + np.array([np.cos(yaw), np.sin(yaw)]) * (-HEADBOARD_THICK / 2)
        return _rect(c, yaw, np.array([a / 2 + HEADBOARD_THICK / 2, b / 2]))
    if slot in ("armchair", "sofa"):
        return _rect(pos[:2], yaw, np.array([a / 2, b / 2 + 0.10]))
    return _rect(pos[:2], yaw, np.array([a / 2, b / 2]))


def _inside_room(pts: np.ndarray, margin: float) -> bool:
    return bool(np.all(np.abs(pts) <= ROOM_HALF - margin))


def _yaw_to(a, b) -> float:
    d = np.asarray(b, dtype=float)[:2] - np.asarray(a, dtype=float)[:2]
    return float(np.arctan2(d[1], d[0]))


# --- furniture dimension samplers (hsi_facts section 5) ------------------------------------------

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


# --- paths --------------------------------------------------------------------------------------

def _resample(poly: np.ndarray, speed: float, dt: float, npts: int) -> tuple[np.ndarray, float]:
    """Time-indexed points (npts, 2) moving at ``speed`` along a polyline; holds the end."""
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    duration = s[-1] / speed
    t = np.arange(npts) * dt
    q = np.clip(t * speed, 0.0, s[-1])
    return np.stack([np.interp(q, s, poly[:, 0]), np.interp(q, s, poly[:, 1])], -1), float(duration)


def _smooth_curve(ctrl: np.ndarray, n: int = 200) -> np.ndarray:
    """Catmull-Rom spline through control points (C, 2), ``n`` samples."""
    p = np.concatenate([ctrl[:1], ctrl, ctrl[-1:]])
    out = []
    segs = len(ctrl) - 1
    for i in range(segs):
        p0, p1, p2, p3 = p[i], p[i + 1], p[i + 2], p[i + 3]
        t = np.linspace(0, 1, max(n // segs, 2), endpoint=(i == segs - 1))[:, None]
        out.append(0.5 * ((2 * p1) + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t ** 2
                          + (-p0 + 3 * p1 - 3 * p2 + p3) * t ** 3))
    return np.concatenate(out)


def _max_curvature(curve: np.ndarray) -> float:
    """Largest heading change per metre (1/m) along a dense polyline."""
    d = np.diff(curve, axis=0)
    ds = np.linalg.norm(d, axis=1)
    keep = ds > 1e-6
    h = np.unwrap(np.arctan2(d[keep, 1], d[keep, 0]))
    if len(h) < 3:
        return 0.0
    # over ~10 cm windows: single-sample kinks of the spline joints are not turns
    w = max(1, int(0.1 / max(np.median(ds[keep]), 1e-6)))
    dh = np.abs(h[w:] - h[:-w])
    arc = np.convolve(ds[keep], np.ones(w), mode="valid")[1:len(dh) + 1]
    return float((dh / np.maximum(arc, 1e-6)).max()) if len(dh) else 0.0


def _clear(pts: np.ndarray, obstacles: list[np.ndarray], clearance: float) -> bool:
    return all(point_rect_dist(pts, r).min() >= clearance for r in obstacles)


def plan_path(rng, start, goal, obstacles, cfg: LayoutCfg, speed: float, tries: int = 200, inside=None):
    """A smooth collision-free path start -> goal (Catmull-Rom through 0-2 random via points).

    The speed is lowered (never below ``follow_speed[0]``) where the curve would
    need a faster turn than ``max_turn_rate``. Returns (points (P, 2), duration s)
    or None. The caller sets the humanoid's start yaw along the path. ``inside(points, margin) -> bool``
    replaces the procedural room test (imported houses).
    """
    inside = inside or _inside_room
    start, goal = np.asarray(start, float)[:2], np.asarray(goal, float)[:2]
    line = goal - start
    perp = np.array([-line[1], line[0]]) / (np.linalg.norm(line) + 1e-9)
    corners = []  # detour points just outside each obstacle's corners
    for r in obstacles:
        c = r.mean(0)
        corners += [p + (p - c) / (np.linalg.norm(p - c) + 1e-9) * (cfg.clearance + 0.3) for p in r]
    for i in range(tries):
        if i >= 2 and corners and i % 2:
            via = [corners[j] for j in rng.choice(len(corners), size=rng.integers(1, 3), replace=False)]
            via.sort(key=lambda p: (p - start) @ line)
        else:
            fr = np.sort(rng.uniform(0.25, 0.75, 0 if i < 2 else rng.integers(1, 3)))
            via = [start + line * f + perp * rng.normal(0, 1.2) for f in fr]
        curve = _smooth_curve(np.stack([start, *via, goal]))
        if not inside(curve, cfg.wall_margin - 0.2) or not _clear(curve[5:-5], obstacles, cfg.clearance):
            continue
        v = min(speed, cfg.max_turn_rate / max(_max_curvature(curve), 1e-6))
        if v < cfg.follow_speed[0]:
            continue
        pts, dur = _resample(curve, v, cfg.path_dt, cfg.path_points)
        if dur > (cfg.path_points - 1) * cfg.path_dt:
            continue
        return pts, dur
    return None


def random_walk_path(rng, start, yaw, obstacles, cfg: LayoutCfg, speed: float, tries: int = 400, inside=None):
    """A smooth path of ``follow_duration`` s from ``start`` with bounded, smoothly varying turn rate."""
    inside = inside or _inside_room
    n = int(round(cfg.follow_duration / cfg.path_dt))
    for _ in range(tries):
        w = np.convolve(rng.normal(0, 1.0, n + 20), np.ones(10) / 10, mode="same")[10:10 + n]
        if rng.uniform() < 0.3:  # an occasional sharp turn
            k = rng.integers(n // 4, 3 * n // 4)
            w[k:k + 5] += rng.choice([-1, 1]) * cfg.max_turn_rate * 0.9
        w = np.clip(w, -cfg.max_turn_rate, cfg.max_turn_rate)
        h = yaw + np.cumsum(w) * cfg.path_dt
        step = speed * cfg.path_dt * np.stack([np.cos(h), np.sin(h)], -1)
        pts = np.concatenate([[start], start + np.cumsum(step, axis=0)])
        if inside(pts, cfg.wall_margin) and _clear(pts, obstacles, cfg.clearance):
            out = np.repeat(pts[-1:], cfg.path_points, axis=0)
            out[:len(pts)] = pts[:cfg.path_points]
            return out, cfg.follow_duration
    return None


# --- per-task layout samplers ----------------------------------------------------------------------

class _Layout:
    """One layout under construction (numpy, world frame)."""

    def __init__(self, k: int, cfg: LayoutCfg):
        s = len(SLOTS)
        self.dims = np.array([DEFAULT_DIMS[x] for x in SLOTS], dtype=np.float64)  # parked slots keep these
        self.pos = np.stack([park_position(x) for x in SLOTS])
        self.pos[SLOT_ID["box"], 2] = self.dims[SLOT_ID["box"], 2] / 2
        self.yaw = np.zeros(s)
        self.start_xy, self.start_yaw, self.start_z = np.zeros((k, 2)), np.zeros(k), np.zeros(k)
        self.box_pos = np.repeat(self.pos[SLOT_ID["box"]][None], k, axis=0)  # parked unless the plan moves it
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

    def fits(self, slot, xy, yaw, dims, gap=0.3) -> bool:
        r = footprint(slot, np.array(xy), yaw, dims)
        return _inside_room(r, 0.3) and not any(rects_overlap(r, o, gap) for o in self.rects)

    def add(self, slot, xy, yaw, dims, z=0.0):
        self.place(slot, xy, yaw, dims, z)
        if z == 0.0:
            self.rects.append(footprint(slot, np.array(xy), yaw, dims))


def _free_xy(rng, lay: _Layout, slot, dims, tries=200, near=None, dist=(1.0, 3.0)):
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


def _human_ok(lay: _Layout, xy) -> bool:
    return _inside_room(np.asarray(xy)[None], 0.5) and all(
        point_rect_dist(np.asarray(xy)[None], r)[0] > 0.45 for r in lay.rects)


def _box(rng):
    return BOX_SIDES[rng.integers(len(BOX_SIDES))].copy()


def _approach(obj_xy, from_xy, standoff):
    """Point ``standoff`` m from obj towards ``from_xy`` and the yaw facing obj from there."""
    d = np.asarray(from_xy, float) - np.asarray(obj_xy, float)[:2]
    d /= np.linalg.norm(d) + 1e-9
    p = np.asarray(obj_xy, float)[:2] + standoff * d
    return p, float(np.arctan2(-d[1], -d[0]))


def _seat_front(slot, pos, yaw, dims, dist):
    """Point ``dist`` m in front of a seat's front edge (along its facing) and the yaw facing it."""
    f = np.array([np.cos(yaw), np.sin(yaw)])
    return np.asarray(pos[:2]) + f * (dims[0] / 2 + dist), yaw + np.pi


def _sit_target(slot, pos, yaw, dims, seat_z) -> np.ndarray:
    """Pelvis target when seated: over the seat centre (biased forward of the backrest), at the seat top."""
    f = np.array([np.cos(yaw), np.sin(yaw)])
    off = 0.0 if slot == "bed" else BACKREST_THICK / 2
    xy = np.asarray(pos[:2]) + f * off
    return np.array([xy[0], xy[1], seat_z])


def _layout_follow(rng, cfg, k):
    lay = _Layout(k, cfg)
    for slot in rng.choice(["chair", "armchair", "sofa", "platform", "bed"], size=rng.integers(2, 4), replace=False):
        dims = sample_dims(slot, rng)
        got = _free_xy(rng, lay, slot, dims)
        if got:
            lay.add(slot, got[0], got[1], dims)
    speed = rng.uniform(*cfg.follow_speed)
    for _ in range(50):
        start = rng.uniform(-ROOM_HALF + 1.5, ROOM_HALF - 1.5, 2)
        if not _human_ok(lay, start):
            continue
        yaw = rng.uniform(-np.pi, np.pi)
        got = random_walk_path(rng, start, yaw, lay.rects, cfg, speed, tries=20)
        if got:
            lay.path[0], lay.path_duration[0] = got
            lay.start_xy[0], lay.start_yaw[0] = start, yaw
            lay.target_pos[0, :2] = got[0][-1]
            lay.difficulty = (speed - cfg.follow_speed[0]) / (cfg.follow_speed[1] - cfg.follow_speed[0] + 1e-9)
            return lay
    return None


def _layout_carry(rng, cfg, k, kidx=0, lay=None, start=None):
    """Carry in an empty room (single skill); difficulty lowers the pedestal and raises the box mass."""
    lay = lay or _Layout(k, cfg)
    u = rng.uniform()
    box = _box(rng)
    start = rng.uniform(-ROOM_HALF + 2, ROOM_HALF - 2, 2) if start is None else start
    got = _free_xy(rng, lay, "pedestal", (0.6, 0.6, 1), near=start, dist=(1.0, 3.0))
    if got is None:
        return None
    bxy = got[0]
    ped_h = 0.4 * (1.0 - u) if u < 0.7 else 0.0  # pedestal early in the curriculum, then the floor
    if ped_h > 0.05:
        lay.add("pedestal", bxy, got[1], np.array([0.55, 0.55, ped_h]))
    dest = _free_xy(rng, lay, "box", box + 0.6, near=bxy, dist=(2.0, 4.5))
    if dest is None or not _human_ok(lay, start):
        return None
    lay.add("box", bxy, got[1], box, z=ped_h if ped_h > 0.05 else 0.0)
    lay.rects.append(footprint("box", np.array(dest[0]), 0.0, box + 0.4))
    lay.start_xy[kidx], lay.start_yaw[kidx] = start, _yaw_to(start, bxy) + rng.normal(0, 0.3)
    lay.box_pos[kidx] = lay.pos[SLOT_ID["box"]]
    lay.target_slot[kidx] = SLOT_ID["box"]
    lay.target_pos[kidx] = (dest[0][0], dest[0][1], box[2] / 2)
    lay.density = 100.0 * (0.5 + 0.5 * u)
    lay.difficulty = u
    return lay


def _layout_climb(rng, cfg, k):
    lay = _Layout(k, cfg)
    u = rng.uniform()
    dims = sample_dims("platform", rng)
    dims[2] = 0.1 + 0.4 * u
    start = rng.uniform(-ROOM_HALF + 2, ROOM_HALF - 2, 2)
    got = _free_xy(rng, lay, "platform", dims, near=start, dist=(1.2, 3.0))
    if got is None:
        return None
    lay.add("platform", got[0], got[1], dims)
    if not _human_ok(lay, start):
        return None
    lay.start_xy[0], lay.start_yaw[0] = start, _yaw_to(start, got[0]) + rng.normal(0, 0.3)
    lay.target_slot[0] = SLOT_ID["platform"]
    lay.target_pos[0] = (got[0][0], got[0][1], dims[2])
    lay.difficulty = u
    return lay


def _layout_sit(rng, cfg, k):
    lay = _Layout(k, cfg)
    slot = str(rng.choice(["chair", "armchair", "sofa", "bed"]))
    dims = sample_dims(slot, rng)
    got = _free_xy(rng, lay, slot, dims)
    if got is None:
        return None
    lay.add(slot, got[0], got[1], dims)
    front, _ = _seat_front(slot, lay.pos[SLOT_ID[slot]], got[1], dims, rng.uniform(0.8, 2.5))
    start = front + rng.normal(0, 0.5, 2)
    if not _human_ok(lay, start):
        return None
    lay.start_xy[0], lay.start_yaw[0] = start, _yaw_to(start, got[0]) + rng.normal(0, 0.3)
    lay.target_slot[0] = SLOT_ID[slot]
    lay.target_pos[0] = _sit_target(slot, lay.pos[SLOT_ID[slot]], got[1], dims, dims[2])
    lay.difficulty = rng.uniform()
    return lay


def _layout_lh(rng, cfg, task):
    plan = PLANS[task]
    k = len(plan)
    lay = _Layout(k, cfg)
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
    box = _box(rng)
    f = np.array([np.cos(gyaw), np.sin(gyaw)])
    side = np.array([-f[1], f[0]])
    if task == "lh1":
        dest = gxy + f * (gdims[0] / 2 + box[0] / 2 + 0.05)
    elif task == "lh2":
        dest = gxy + side * (gdims[1] / 2 + 0.35 + box[1] / 2) + f * 0.2
    else:
        dest = gxy + f * (gdims[0] / 2 + 0.4 + box[0] / 2)  # past the foot of the bed
    dest_rect = footprint("box", np.array(dest), gyaw, box)
    if not _inside_room(dest_rect, 0.3) or any(rects_overlap(dest_rect, r, 0.02) for r in lay.rects):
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
    pre_box, yaw_box = _approach(bxy, start, 0.7)
    box_rect = lay.rects[-2]  # the path ends 0.7 m before the box: only it may be near
    p1 = plan_path(rng, start, pre_box, [r for r in lay.rects if r is not box_rect], cfg, speed)
    if p1 is None:
        return None
    lay.path[0], lay.path_duration[0] = p1
    lay.start_xy[0], lay.start_yaw[0] = start, _yaw_to(p1[0][0], p1[0][min(5, cfg.path_points - 1)])
    lay.target_pos[0, :2] = pre_box
    lay.box_pos[:] = lay.pos[SLOT_ID["box"]]
    # carry (k = 1): start before the box, facing it
    lay.start_xy[1], lay.start_yaw[1] = pre_box, yaw_box
    lay.target_slot[1] = SLOT_ID["box"]
    lay.target_pos[1] = (dest[0], dest[1], box[2] / 2)
    placed = np.array([dest[0], dest[1], box[2] / 2])
    lay.box_pos[2:] = placed
    lay.rects = [r for r in lay.rects if r is not box_rect]  # the box has moved to ``dest``
    after_carry = None
    for toward in (bxy, gxy + 3.0 * (dest - gxy), dest + side, dest - side):  # stand back from the placed box
        cand, yaw_after = _approach(dest, toward, max(box[:2]) / 2 + 0.6)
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
            goal2, yaw2 = _seat_front("sofa", gpos, gyaw, gdims, 0.55)
        else:
            goal2, yaw2 = _seat_front("bed", gpos, gyaw + np.pi / 2, gdims[[1, 0, 2]], 0.55)
        p2 = plan_path(rng, after_carry, goal2, lay.rects, cfg, speed) if _human_ok(lay, goal2) else None
        if p2 is None:
            return None
        lay.path[2], lay.path_duration[2] = p2
        lay.start_xy[2], lay.start_yaw[2] = after_carry, _yaw_to(p2[0][0], p2[0][min(5, cfg.path_points - 1)])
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
    return _stack(task, lays, seed, fails)


def _stack(task: str, lays: list, seed: int, fails: int, meta: dict | None = None) -> LayoutPool:
    order = np.argsort([lay.difficulty for lay in lays], kind="stable")
    lays = [lays[i] for i in order]

    def st(attr):
        return np.stack([getattr(x, attr) for x in lays]).astype(np.float32)

    return LayoutPool(
        task=task, plan=PLANS[task], slot_pos=st("pos"), slot_yaw=st("yaw"), slot_dims=st("dims"),
        start_xy=st("start_xy"), start_yaw=st("start_yaw"), start_z=st("start_z"), box_pos=st("box_pos"),
        target_slot=np.stack([x.target_slot for x in lays]).astype(np.int64), target_pos=st("target_pos"),
        path=st("path"), path_duration=st("path_duration"), box_density=st("density"),
        difficulty=st("difficulty"), seed=seed, meta={"rejections": fails, **(meta or {})})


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

from alas.envs.scene import SIT_CATEGORIES, CLIMB_CATEGORIES  # noqa: E402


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
            cross = e[None, :, 0] * (q[:, None, 1] - poly[None, :, 1]) - e[None, :, 1] * (q[:, None, 0] - poly[None, :, 0])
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
        return (self.inside(rect, gap) and not any(rects_overlap(rect, w, gap) for w in self.walls)
                and not any(rects_overlap(rect, o, gap) for o in others))

    def human_ok(self, xy, rects) -> bool:
        return self.inside(np.asarray(xy)[None], 0.5) and all(point_rect_dist(np.asarray(xy)[None], r)[0] > 0.45
                                                              for r in rects)

    def sample(self, rng, margin=0.5) -> np.ndarray:
        return rng.uniform(self.lo + margin, self.hi - margin)


def _house_layout(k: int, cfg: LayoutCfg, scene) -> _Layout:
    """A layout with every procedural slot parked beyond the house and the imported objects appended."""
    lay = _Layout(k, cfg)
    lay.pos = np.stack([park_position(x, scene.park_xy) for x in SLOTS])
    lay.pos[SLOT_ID["box"], 2] = lay.dims[SLOT_ID["box"], 2] / 2
    lay.box_pos = np.repeat(lay.pos[SLOT_ID["box"]][None], k, axis=0)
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


def _near(rng, house, rects, center, dist, tries=50):
    """A free humanoid position ``dist`` (lo, hi) m from ``center``."""
    for _ in range(tries):
        a = rng.uniform(-np.pi, np.pi)
        p = np.asarray(center)[:2] + rng.uniform(*dist) * np.array([np.cos(a), np.sin(a)])
        if house.human_ok(p, rects):
            return p
    return None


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
    speed = rng.uniform(*cfg.follow_speed)
    for _ in range(50):
        start = house.sample(rng)
        if not house.human_ok(start, lay.rects):
            continue
        yaw = rng.uniform(-np.pi, np.pi)
        got = random_walk_path(rng, start, yaw, lay.rects, cfg, speed, tries=20, inside=house.inside)
        if got:
            lay.path[0], lay.path_duration[0] = got
            lay.start_xy[0], lay.start_yaw[0] = start, yaw
            lay.target_pos[0, :2] = got[0][-1]
            lay.difficulty = (speed - cfg.follow_speed[0]) / (cfg.follow_speed[1] - cfg.follow_speed[0] + 1e-9)
            return lay
    return None


def _h_carry(rng, cfg, k, house, scene):
    lay = _house_layout(k, cfg, scene)
    u = rng.uniform()
    box = _box(rng)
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
    lay.start_xy[0], lay.start_yaw[0] = start, _yaw_to(start, bxy) + rng.normal(0, 0.3)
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
    start = None
    for _ in range(50):
        a = rng.uniform(-np.pi, np.pi)
        d = np.array([np.cos(a), np.sin(a)])
        p = o.pos[:2] + d * (_half_along(o, d) + rng.uniform(1.2, 3.0))
        if house.human_ok(p, lay.rects):
            start = p
            break
    if start is None:
        return None
    lay.start_xy[0], lay.start_yaw[0] = start, _yaw_to(start, o.climb_target) + rng.normal(0, 0.3)
    lay.target_slot[0] = len(SLOTS) + j
    lay.target_pos[0] = o.climb_target
    lay.difficulty = float(np.clip((o.climb_target[2] - 0.1) / 0.4, 0.0, 1.0)) + 1e-3 * rng.uniform()
    return lay


def _h_sit(rng, cfg, k, house, scene, cands):
    lay = _house_layout(k, cfg, scene)
    j = int(cands[rng.integers(len(cands))])
    o = scene.objects[j]
    start = None
    for _ in range(50):
        a = o.yaw + rng.normal(0, 0.8)  # mostly in front of the seat
        d = np.array([np.cos(a), np.sin(a)])
        p = o.pos[:2] + d * (_half_along(o, d) + rng.uniform(0.8, 2.5)) + rng.normal(0, 0.3, 2)
        if house.human_ok(p, lay.rects):
            start = p
            break
    if start is None:
        return None
    lay.start_xy[0], lay.start_yaw[0] = start, _yaw_to(start, o.sit_target) + rng.normal(0, 0.3)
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
    box = _box(rng)
    # 1. the box destination next to the goal object
    if task == "lh1":  # against one of its sides (front first), as a step
        dests = [gxy + d * (_half_along(g, d) + box[0] / 2 + 0.05) for d in (f, -f, side, -side)]
    elif task == "lh2":  # beside the seat
        sgn = rng.choice([1.0, -1.0])
        dests = [gxy + s * side * (gdims[1] / 2 + 0.35 + box[1] / 2) + f * 0.2 for s in (sgn, -sgn)]
    else:  # past the foot of the bed, else beside it
        dests = [gxy + f * (gdims[0] / 2 + 0.4 + box[0] / 2)] + [
            gxy + s * side * (gdims[1] / 2 + 0.4 + box[1] / 2) for s in (1.0, -1.0)]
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
    pre_box, yaw_box = _approach(bxy, start, 0.7)
    p1 = plan_path(rng, start, pre_box, others + [dest_rect], cfg, speed, inside=house.inside)
    if p1 is None:
        return None
    lay.path[0], lay.path_duration[0] = p1
    lay.start_xy[0], lay.start_yaw[0] = start, _yaw_to(p1[0][0], p1[0][min(5, cfg.path_points - 1)])
    lay.target_pos[0, :2] = pre_box
    lay.box_pos[:] = lay.pos[SLOT_ID["box"]]
    # carry (k = 1)
    lay.start_xy[1], lay.start_yaw[1] = pre_box, yaw_box
    lay.target_slot[1] = SLOT_ID["box"]
    lay.target_pos[1] = (dest[0], dest[1], box[2] / 2)
    lay.box_pos[2:] = (dest[0], dest[1], box[2] / 2)
    rects = others + [dest_rect]  # the box now stands at ``dest``
    after_carry = None
    for toward in (bxy, dest + 3.0 * (dest - gxy), dest + side, dest - side):
        cand, yaw_after = _approach(dest, toward, max(box[:2]) / 2 + 0.6)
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
            cands2 = [_seat_front("sofa", g.pos, gyaw, gdims, 0.55)]
        else:
            cands2 = [_seat_front("bed", g.pos, gyaw + s * np.pi / 2, gdims[[1, 0, 2]], 0.55) for s in (1, -1)]
        for goal2_c, yaw2_c in cands2:
            if house.human_ok(goal2_c, rects):
                goal2, yaw2 = goal2_c, yaw2_c
                break
        p2 = plan_path(rng, after_carry, goal2, rects, cfg, speed, inside=house.inside) if goal2 is not None else None
        if p2 is None:
            return None
        lay.path[2], lay.path_duration[2] = p2
        lay.start_xy[2], lay.start_yaw[2] = after_carry, _yaw_to(p2[0][0], p2[0][min(5, cfg.path_points - 1)])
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
        cands, need = scene.candidates(SIT_CATEGORIES, "sit_target"), f"a seat ({'/'.join(SIT_CATEGORIES)}) with a sit_target"
    elif task == "climb":
        cands = [j for j in scene.candidates(CLIMB_CATEGORIES, "climb_target") if climbable(j)]
        need = f"a {'/'.join(CLIMB_CATEGORIES)} with a climb_target at most {max_climb_height} m high"
    elif task == "lh1":
        cands = [j for j in scene.candidates(CLIMB_CATEGORIES, "climb_target")
                 if climbable(j) and scene.objects[j].sit_target is not None]
        need = (f"a {'/'.join(CLIMB_CATEGORIES)} with a climb_target at most {max_climb_height} m high "
                "and a sit_target (climbed, then sat on)")
    else:
        cands = [j for j in scene.candidates(("bed",), "climb_target")
                 if climbable(j) and scene.objects[j].sit_target is not None]
        need = f"a bed with a sit_target and a climb_target at most {max_climb_height} m high"
    if not cands:
        room = f" (room {scene.room!r})" if scene.room else ""
        raise MissingCategoryError(f"task={task}: scene {scene.path}{room} has no {need}; "
                                   f"its objects by category: {scene.counts()}")
    return cands


def build_front3d_pool(task: str, cfg: LayoutCfg, seed: int, scene, max_climb_height: float = 0.6,
                       max_tries_per_layout: int = 200) -> LayoutPool:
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
                raise RuntimeError(f"layout pool for {task} in {scene.path}: too many rejections ({fails}); the free "
                                   "floor may be too small (lower task.layout.follow_speed / follow_duration, "
                                   "or pick a larger scene.room)")
            continue
        lays.append(lay)
    return _stack(task, lays, seed, fails, {"scene": str(scene.path)})
