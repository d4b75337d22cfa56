"""Layout pools: placements never overlap, stay in the room, paths keep their clearance, pools are reproducible."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from conftest import layout_cfg

from alas.envs.geometry import footprint, point_rect_dist, rects_overlap
from alas.envs.layouts import PLANS, build_pool
from alas.envs.scene import ROOM_HALF, SLOT_ID, SLOTS

TASKS = ("follow", "carry", "climb", "sit", "lh1", "lh2", "lh3")
SEEDS = (0, 1, 2)
POOL = 24
CFG = layout_cfg(pool_size=POOL)
TOL = 1e-4  # the pool stores float32


def rect_dist(pts, rect) -> np.ndarray:
    """Distance (M,) of points (M, 2) to a rectangle given by its 4 corners (0 inside), in the rectangle's frame.

    Independent of ``layouts.point_rect_dist`` (which the pools are built with) so a bug there shows up here.
    """
    rect = np.asarray(rect, float)
    c = rect.mean(0)
    e1, e2 = rect[1] - rect[0], rect[3] - rect[0]
    h1, h2 = np.linalg.norm(e1) / 2, np.linalg.norm(e2) / 2
    q = np.atleast_2d(pts) - c
    d1 = np.maximum(np.abs(q @ (e1 / (2 * h1))) - h1, 0.0)
    d2 = np.maximum(np.abs(q @ (e2 / (2 * h2))) - h2, 0.0)
    return np.hypot(d1, d2)


@functools.lru_cache(maxsize=None)
def pool(task: str, seed: int):
    return build_pool(task, CFG, seed)


def placed(p, i):
    """[(slot, footprint, on_floor)] of the slots of layout ``i`` that are not parked."""
    out = []
    for s, slot in enumerate(SLOTS):
        pos, yaw, dims = p.slot_pos[i, s].astype(float), float(p.slot_yaw[i, s]), p.slot_dims[i, s].astype(float)
        if pos[0] >= 20.0:
            continue
        bottom = pos[2] - dims[2] / 2 if slot == "box" else pos[2]  # the box's origin is its centre
        out.append((slot, footprint(slot, pos, yaw, dims), abs(bottom) < 1e-5, pos))
    return out


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("seed", SEEDS)
def test_placements_never_overlap_and_stay_in_the_room(task, seed):
    p = pool(task, seed)
    assert len(p) == POOL and p.plan == PLANS[task]
    for i in range(POOL):
        slots = placed(p, i)
        assert slots, (task, i)
        for slot, fp, on_floor, pos in slots:
            assert np.all(np.abs(fp) <= ROOM_HALF - 0.3 + TOL), (task, seed, i, slot)
            if not on_floor:  # only the LH1 chair on its platform and the carry box on its pedestal
                assert (task, slot) in (("lh1", "chair"), ("carry", "box")), (task, seed, i, slot, pos)
        floor = [(s, fp) for s, fp, on, _ in slots if on]
        for a in range(len(floor)):
            for c in range(a + 1, len(floor)):
                (sa, fa), (sc, fc) = floor[a], floor[c]
                assert not rects_overlap(fa, fc), (task, seed, i, sa, sc)
        if task == "lh1":  # the chair stands on (inside) the platform's top
            chair, plat = SLOT_ID["chair"], SLOT_ID["platform"]
            assert p.slot_pos[i, chair, 2] == pytest.approx(p.slot_dims[i, plat, 2])
            cfp = footprint("chair", p.slot_pos[i, chair], p.slot_yaw[i, chair], p.slot_dims[i, chair])
            pfp = footprint("platform", p.slot_pos[i, plat], p.slot_yaw[i, plat], p.slot_dims[i, plat])
            assert rect_dist(cfp, pfp).max() <= TOL, (seed, i)
        if task == "carry" and not on_pedestal(p)[i]:
            assert p.slot_pos[i, SLOT_ID["box"], 2] == pytest.approx(p.slot_dims[i, SLOT_ID["box"], 2] / 2)


def on_pedestal(p) -> np.ndarray:
    """(L,) bool: the Carry box starts on the pedestal (placed slots stand inside the room; unused ones far out)."""
    return p.slot_pos[:, SLOT_ID["pedestal"], 0] < 20.0


def raised_destination(p, i) -> bool:
    """Single-skill Carry: the destination is on the platform (the only use of that slot in a Carry layout)."""
    return p.task == "carry" and bool(p.slot_pos[i, SLOT_ID["platform"], 0] < 20.0)


@pytest.mark.parametrize("task", ("carry", "lh1", "lh2", "lh3"))
@pytest.mark.parametrize("seed", SEEDS)
def test_box_destination_is_free_floor_or_a_platform_top(task, seed):
    """The carry destination lies in the room and on no furniture (LH1: against, not on, the platform), except a
    single-skill Carry destination on its platform: there the box rests on the top, inside its edges at any yaw."""
    p = pool(task, seed)
    k = PLANS[task].index("carry")
    b, plat = SLOT_ID["box"], SLOT_ID["platform"]
    for i in range(POOL):
        assert p.target_slot[i, k] == b
        dest = p.target_pos[i, k].astype(float)
        dims = p.slot_dims[i, b].astype(float)
        raised = raised_destination(p, i)
        top = p.slot_dims[i, plat, 2] if raised else 0.0
        assert dest[2] == pytest.approx(top + dims[2] / 2)
        yaw = p.slot_yaw[i, plat] if task == "lh1" else 0.0
        fp = footprint("box", dest, yaw if task == "lh1" else 0.0, dims)
        assert np.all(np.abs(fp) <= ROOM_HALF - 0.3 + TOL)
        if raised:  # centred on the top, which is wider than the box's diagonal
            ppos, pdims = p.slot_pos[i, plat].astype(float), p.slot_dims[i, plat].astype(float)
            assert np.allclose(ppos[:2], dest[:2], atol=TOL) and ppos[2] == 0.0
            assert min(pdims[0], pdims[1]) >= np.hypot(dims[0], dims[1]) - TOL
        for slot, ofp, on_floor, _ in placed(p, i):
            if slot == "box" or not on_floor or (raised and slot == "platform"):
                continue
            assert not rects_overlap(fp, ofp), (task, seed, i, slot)
        # later subtasks see the box where it was put down
        assert np.allclose(p.box_pos[i, k + 1 :], dest, atol=TOL)
        assert np.allclose(p.box_pos[i, : k + 1], p.slot_pos[i, b], atol=TOL)


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("seed", SEEDS)
def test_humanoid_start_is_free_and_in_the_room(task, seed):
    p = pool(task, seed)
    for i in range(POOL):
        start = p.start_xy[i, 0].astype(float)
        assert np.all(np.abs(start) <= ROOM_HALF - 0.5 + TOL), (task, seed, i)
        assert p.start_z[i, 0] == 0.0
        for slot, fp, _, _ in placed(p, i):
            assert rect_dist(start[None], fp)[0] > 0.45 - TOL, (task, seed, i, slot)
        # every later start is in the room too; those on a support have start_z = its top
        assert np.all(np.abs(p.start_xy[i]) <= ROOM_HALF - 0.3 + TOL)
        assert np.all(np.isfinite(p.start_yaw[i]))


@pytest.mark.parametrize("task", ("follow", "lh1", "lh2", "lh3"))
@pytest.mark.parametrize("seed", SEEDS)
def test_follow_paths_keep_clearance_and_stay_in_the_room(task, seed):
    p = pool(task, seed)
    plan = PLANS[task]
    b = SLOT_ID["box"]
    for i in range(POOL):
        for k, skill in enumerate(plan):
            dur = float(p.path_duration[i, k])
            if skill != "follow":
                assert dur == 0.0 and p.target_slot[i, k] >= 0
                continue
            assert p.target_slot[i, k] == -1
            assert 0.0 < dur <= (CFG.path_points - 1) * CFG.path_dt + TOL
            n_pts = int(np.ceil(dur / CFG.path_dt)) + 1
            pts = p.path[i, k, :n_pts].astype(float)
            assert np.allclose(p.path[i, k, n_pts:], p.path[i, k, -1], atol=TOL)  # held at the end
            assert np.allclose(pts[0], p.start_xy[i, k], atol=1e-3), (task, seed, i, k)
            assert np.allclose(p.path[i, k, -1], p.target_pos[i, k, :2], atol=1e-3)
            margin = CFG.wall_margin - 0.2 if task != "follow" else CFG.wall_margin
            assert np.all(np.abs(pts) <= ROOM_HALF - margin + TOL), (task, seed, i, k)
            # speed within the configured range (time-indexed: equal spacing per path_dt)
            step = np.linalg.norm(np.diff(pts[: max(int(dur / CFG.path_dt) - 1, 2)], axis=0), axis=1)
            assert step.max() <= CFG.follow_speed[1] * CFG.path_dt * 1.05 + 1e-3, (task, seed, i, k)
            obstacles = []
            for slot, fp, on_floor, _ in placed(p, i):
                if not on_floor:
                    continue
                if slot == "box":
                    if k == 0 and task != "follow":
                        continue  # the first LH path ends 0.7 m before the box it leads to
                    fp = footprint("box", p.box_pos[i, k], p.slot_yaw[i, b], p.slot_dims[i, b])
                obstacles.append((slot, fp))
            if task != "follow" and k > 0:  # the placed box at the carry destination
                obstacles = [o for o in obstacles if o[0] != "box"]
                obstacles.append(("box_dest", footprint("box", p.box_pos[i, k], 0.0, p.slot_dims[i, b])))
            for slot, fp in obstacles:
                if slot == "box_dest":
                    # the second path starts beside the placed box: only its inner part must keep clear
                    inner = pts[3:-3]
                    d = rect_dist(inner, fp).min() if len(inner) else np.inf
                    assert d >= 0.1, (task, seed, i, k, slot, d)
                    continue
                d = rect_dist(pts, fp).min()
                assert d >= CFG.clearance - 0.05, (task, seed, i, k, slot, d)


@pytest.mark.parametrize("task", TASKS)
def test_pools_are_deterministic_and_sorted(task):
    a = pool(task, 0)
    again = build_pool(task, CFG, 0)
    other = pool(task, 1)
    for name in (
        "slot_pos",
        "slot_yaw",
        "slot_dims",
        "start_xy",
        "start_yaw",
        "start_z",
        "box_pos",
        "target_slot",
        "target_pos",
        "path",
        "path_duration",
        "box_density",
        "difficulty",
    ):
        assert np.array_equal(getattr(a, name), getattr(again, name)), name
    assert not np.array_equal(a.slot_pos, other.slot_pos)
    assert np.all(np.diff(a.difficulty) >= 0)
    assert a.difficulty.min() >= 0.0 and a.difficulty.max() <= 1.0 + 1e-6
    assert a.slot_pos.shape == (POOL, len(SLOTS), 3) and a.path.shape == (POOL, len(PLANS[task]), CFG.path_points, 2)
    for name in ("slot_pos", "slot_dims", "start_xy", "target_pos", "path", "box_density"):
        assert np.all(np.isfinite(getattr(a, name))), name


def test_carry_boxes_and_destinations_are_raised_as_configured():
    """About ``carry_raised`` of a large pool's destinations stand on a platform and, drawn apart, of its boxes on a
    pedestal; heights follow ``carry_raised_height`` and the box's top stays below ``carry_raised_top``; the box
    rests on the pedestal's top, which lies inside the box's footprint; 0 and 1 give all-floor and all-raised pools
    (but for supports too low to keep)."""
    n = 400
    p = build_pool("carry", layout_cfg(pool_size=n), 3)
    plat, ped, b = SLOT_ID["platform"], SLOT_ID["pedestal"], SLOT_ID["box"]
    for support, slot in ((np.array([raised_destination(p, i) for i in range(n)]), plat), (on_pedestal(p), ped)):
        h = p.slot_dims[support, slot, 2]
        top = h + p.slot_dims[support, b, 2]
        assert abs(support.mean() - CFG.carry_raised) < 4 * np.sqrt(0.25 / n)  # binomial, 4 sigma
        assert h.min() > 0.05 - TOL and h.max() <= CFG.carry_raised_height[1] + TOL and top.max() <= 1.2 + TOL
        assert h.max() > 0.8  # the whole range is used
    on = on_pedestal(p)
    assert abs(np.mean(on & np.array([raised_destination(p, i) for i in range(n)])) - 0.25) < 0.1  # independent
    np.testing.assert_allclose(p.slot_pos[on, b, 2], p.slot_dims[on, ped, 2] + p.slot_dims[on, b, 2] / 2, atol=TOL)
    assert np.all(p.slot_dims[on, ped, :2] < p.slot_dims[on, b, :2])
    for share, want in ((0.0, 0.0), (1.0, 0.9)):
        q = build_pool("carry", layout_cfg(pool_size=60, carry_raised=share), 3)
        got = np.mean([raised_destination(q, i) for i in range(60)])
        assert (
            (got == 0.0 and not on_pedestal(q).any())
            if want == 0.0
            else (got >= want and on_pedestal(q).mean() >= want)
        )


def test_curriculum_difficulty_means_something():
    """Climb: harder layouts have higher platforms; carry: harder layouts have heavier boxes, starting and ending
    lower; a carry layout's difficulty is the mean of its mass fraction, start lowness and destination lowness."""
    c = pool("climb", 0)
    h = c.slot_dims[:, SLOT_ID["platform"], 2]
    assert np.all(np.diff(h) >= -1e-6) and h.min() >= 0.1 - 1e-6 and h.max() <= 0.5 + 1e-6
    c = pool("carry", 0)
    assert np.all(np.diff(c.difficulty) >= 0.0)
    h = np.where(c.slot_pos[:, SLOT_ID["pedestal"], 0] < 20.0, c.slot_dims[:, SLOT_ID["pedestal"], 2], 0.0)
    first, last = slice(0, len(c) // 4), slice(-(len(c) // 4), None)
    assert c.box_density[first].mean() < c.box_density[last].mean()  # light boxes first
    assert h[first].mean() > h[last].mean() + 0.2  # boxes near hand height first, on the floor later
    plat = c.slot_dims[:, SLOT_ID["platform"], 2]
    dest = np.array([plat[i] if raised_destination(c, i) else 0.0 for i in range(len(c))])
    assert dest[first].mean() > dest[last].mean() + 0.2  # destinations near hand height first
    u = c.box_density / 50.0 - 1.0  # density = 100 (0.5 + 0.5 u), u the mass fraction
    top = CFG.carry_raised_height[1]
    np.testing.assert_allclose(c.difficulty, (u + (1 - h / top) + (1 - dest / top)) / 3, atol=1e-6)


def test_geometry_helpers():
    """``point_rect_dist`` is 0 inside a footprint (whatever its winding) and exact outside; SAT overlap."""
    r = footprint("bed", np.array([1.0, 2.0, 0.0]), 0.3, np.array([2.0, 1.6, 0.5]))
    pts = np.array([r.mean(0), r.mean(0) + [0.3, 0.2], r.mean(0) + [4.0, 0.0], r[0] + (r[0] - r.mean(0)) * 0.5])
    for rr in (r, r[::-1]):
        got = point_rect_dist(pts, rr)
        assert got[:2].tolist() == [0.0, 0.0]
        np.testing.assert_allclose(got, rect_dist(pts, r), atol=1e-9)
    a = footprint("box", np.zeros(3), 0.0, np.array([1.0, 1.0, 1.0]))
    assert rects_overlap(a, footprint("box", np.array([0.8, 0.0, 0]), np.pi / 4, np.array([0.5, 0.5, 0.5])))
    assert not rects_overlap(a, footprint("box", np.array([0.9, 0.0, 0]), np.pi / 4, np.array([0.5, 0.5, 0.5])))
    assert rects_overlap(a, footprint("box", np.array([1.1, 0.0, 0]), 0.0, np.array([1.0, 1.0, 1.0])), gap=0.2)
    # the sofa / armchair footprint includes the arms, the bed's the headboard behind -x
    s = footprint("sofa", np.zeros(3), 0.0, np.array([0.9, 2.0, 0.4]))
    assert np.abs(s).max(0).tolist() == pytest.approx([0.45, 1.1])
    bed = footprint("bed", np.zeros(3), 0.0, np.array([2.0, 1.0, 0.5]))
    assert bed[:, 0].min() == pytest.approx(-1.08) and bed[:, 0].max() == pytest.approx(1.0)


def test_unknown_task_raises():
    with pytest.raises(ValueError, match=r"task='jump'.*expected one of"):
        build_pool("jump", CFG, 0)


@pytest.mark.parametrize("task", ("follow", "lh2", "lh3"))
def test_follow_paths_start_and_end_at_rest(task):
    """Speed per 0.1 s step <= a t at the start and <= a (duration - t) at the end (a = max speed / ramp_s): the
    humanoid, standing at a subtask's start, can keep within the tube, and can stop at the end."""
    p = pool(task, 0)
    a = CFG.follow_speed[1] / CFG.ramp_s
    dt = CFG.path_dt
    for i in range(POOL):
        for k, skill in enumerate(PLANS[task]):
            if skill != "follow":
                continue
            dur = float(p.path_duration[i, k])
            speed = np.linalg.norm(np.diff(p.path[i, k].astype(float), axis=0), axis=1) / dt  # (P-1,) step means
            t1 = (np.arange(len(speed)) + 1) * dt  # each step's end time
            assert np.all(speed <= a * t1 + 1e-2), (task, i, k)
            assert np.all(speed <= a * np.maximum(dur - (t1 - dt), 0.0) + 1e-2), (task, i, k)
            assert speed.max() >= CFG.follow_speed[0] * 0.9  # still a walk: the ramps do not eat the path


@pytest.mark.parametrize("length", [0.3, 1.0, 1.5, 4.0, 9.0])
def test_arc_length_profile(length):
    """Closed form: a trapezoid (or a triangle for short paths) of acceleration speed / ramp_s."""
    from alas.envs.paths import arc_length, travel_time

    speed, ramp = 1.5, 1.0
    dur = travel_time(length, speed, ramp)
    t = np.linspace(0.0, dur, 2001)
    s = arc_length(t, speed, ramp, dur)
    assert s[0] == 0.0 and s[-1] == pytest.approx(length, rel=1e-9)
    v = np.diff(s) / np.diff(t)
    assert v.min() >= -1e-9 and v.max() <= speed + 1e-9
    assert np.abs(np.diff(v) / np.diff(t[:-1])).max() <= speed / ramp * 1.01  # |acceleration| <= speed / ramp_s
    assert arc_length(dur + 5.0, speed, ramp, dur) == pytest.approx(length)  # holds the end
    if length >= speed * ramp:
        assert dur == pytest.approx(length / speed + ramp)
