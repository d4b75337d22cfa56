"""Skill success tests and rewards on hand-built states with known answers (no simulator).

Every test builds a ``SkillContext`` of a few worlds by hand (tensors + ``ContactFlags``)
and calls the skill's ``step`` with the real task config (``cfg.task.skills.<name>``).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from alas.envs.contacts import ContactFlags
from alas.envs.scene import SLOT_ID, SLOTS
from alas.envs.tasks import TRACKERS, carry, climb, follow, ratchet, sit
from alas.envs.tasks.context import SkillContext

REPO = Path(__file__).resolve().parents[1]
DT = 1.0 / 30.0
STAND = 0.95  # m, standing pelvis height used by the hand-built contexts
S = len(SLOTS)


@pytest.fixture(scope="module")
def skills():
    from conftest import compose_cfg

    return compose_cfg("task=lh1").task.skills


def flags(n, hand_box=None, foot_slot=None, box_support=None, nonfoot_slot=None) -> ContactFlags:
    return ContactFlags(
        fall=torch.zeros(n, dtype=torch.bool),
        hand_box=torch.zeros(n, 2, dtype=torch.bool) if hand_box is None else hand_box,
        foot_slot=torch.zeros(n, 2, S, dtype=torch.bool) if foot_slot is None else foot_slot,
        box_support=torch.zeros(n, dtype=torch.bool) if box_support is None else box_support,
        nonfoot_slot=torch.zeros(n, S, dtype=torch.bool) if nonfoot_slot is None else nonfoot_slot,
    )


def make_ctx(n, **kw) -> SkillContext:
    """A context of ``n`` worlds: everything zero / parked unless given."""
    z3 = torch.zeros(n, 3)
    p = 160
    base = dict(
        dt=DT,
        pelvis=z3.clone(),
        pelvis_vel=z3.clone(),
        feet=torch.zeros(n, 2, 3),
        hands=torch.zeros(n, 2, 3),
        box=z3.clone(),
        box_vel=z3.clone(),
        box_half=torch.full((n, 3), 0.2),
        contacts=flags(n),
        target_slot=torch.full((n,), -1, dtype=torch.long),
        target_pos=z3.clone(),
        slot_pos=torch.tensor([[30.0 + 3 * i, 30.0, 0.0] for i in range(S)]).expand(n, S, 3).clone(),
        slot_yaw=torch.zeros(n, S),
        slot_dims=torch.full((n, S, 3), 0.5),
        sub_t=torch.zeros(n),
        path=torch.zeros(n, p, 2),
        path_dt=0.1,
        path_duration=torch.zeros(n),
        standing_pelvis_height=STAND,
        box_start=z3.clone(),
        tr={
            k: torch.full((n,), v, dtype=torch.bool if isinstance(v, bool) else torch.float32)
            for k, v in TRACKERS.items()
        },
    )
    base.update(kw)
    return SkillContext(**base)


def run(skill, ctx: SkillContext, cfg):
    """One step of ``skill`` that stores its tracker updates in ``ctx``, as the env does."""
    out = skill.step(ctx, cfg)
    assert set(out.trackers) <= set(TRACKERS)
    ctx.tr = {**ctx.tr, **out.trackers}
    return out


def check_terms(out, weights: dict):
    """Terms are weighted by w / sum(w) and sum to the reward, which lies in [0, 1]."""
    assert set(out.terms) == set(weights)
    torch.testing.assert_close(sum(out.terms.values()), out.reward)
    assert bool(((out.reward >= 0) & (out.reward <= 1 + 1e-6)).all())


# ------------------------------------------------------------------------------------------ follow


def straight_path(n, speed=1.0, duration=8.0, p=160, dt=0.1):
    """(n, P, 2) path along +x from the origin at ``speed`` m/s, held at its end after ``duration`` s."""
    t = torch.arange(p) * dt
    x = speed * t.clamp(max=duration)
    return torch.stack([x, torch.zeros_like(x)], -1).expand(n, p, 2).clone()


def test_follow_tube_success_and_failure(skills):
    cfg = skills.follow
    assert cfg.tube == pytest.approx(0.30) and cfg.max_dev == pytest.approx(1.0)
    offsets = torch.tensor([0.29, 0.31, 0.99, 1.01])  # m off the time-indexed target, +y
    n = len(offsets)
    ctx = make_ctx(n, path=straight_path(n), path_duration=torch.full((n,), 8.0))
    steps = int(round(9.0 / DT))
    first_success = torch.full((n,), -1)
    for i in range(steps + 1):
        t = i * DT
        ctx.sub_t = torch.full((n,), t)
        ctx.pelvis = torch.stack([torch.full((n,), min(t, 8.0)), offsets, torch.full((n,), STAND)], -1)
        ctx.pelvis_vel = torch.tensor([1.0 if t < 8.0 else 0.0, 0.0, 0.0]).expand(n, 3).clone()
        out = run(follow, ctx, cfg)
        torch.testing.assert_close(out.metrics["tracking_error"], offsets)
        assert out.fail.tolist() == [False, False, False, True]
        assert out.success.dtype == torch.bool and out.fail.dtype == torch.bool
        if t < 8.0 - 1e-6:  # success only once the path's duration has elapsed
            assert not out.success.any(), t
        first_success = torch.where(out.success & (first_success < 0), torch.tensor(i), first_success)
    assert ctx.tr["follow_ok"].tolist() == [True, False, False, False]
    assert out.success.tolist() == [True, False, False, False]
    assert abs(first_success[0].item() * DT - 8.0) < DT + 1e-6  # at the first step with sub_t >= 8 s


def test_follow_success_needs_the_end_of_the_path(skills):
    """A pelvis that stayed in the tube but lags 0.5 m behind the end when time is up has not succeeded."""
    cfg = skills.follow
    n = 2
    ctx = make_ctx(n, path=straight_path(n), path_duration=torch.full((n,), 8.0))
    ctx.sub_t = torch.full((n,), 8.5)
    ctx.pelvis = torch.tensor([[8.0, 0.1, STAND], [7.5, 0.0, STAND]])
    out = run(follow, ctx, cfg)
    assert out.success.tolist() == [True, False]
    # while sub_t < duration the same on-target pelvis does not succeed
    ctx2 = make_ctx(
        1,
        path=straight_path(1),
        path_duration=torch.full((1,), 8.0),
        sub_t=torch.tensor([7.9]),
        pelvis=torch.tensor([[7.9, 0.0, STAND]]),
    )
    assert not follow.step(ctx2, cfg).success.any()


def test_follow_reward_is_the_weighted_kernel(skills):
    cfg = skills.follow
    n = 3
    ctx = make_ctx(n, path=straight_path(n), path_duration=torch.full((n,), 8.0), sub_t=torch.full((n,), 2.0))
    ctx.pelvis = torch.tensor([[2.0, 0.29, STAND], [2.0, 0.0, STAND], [2.0, 0.5, STAND]])
    ctx.pelvis_vel = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    out = run(follow, ctx, cfg)
    d = torch.tensor([0.29, 0.0, 0.5])
    dv = torch.tensor([0.0, 1.0, 1.0])  # path velocity (1, 0) m/s
    w = cfg.w_pos + cfg.w_vel
    expect = (cfg.w_pos * torch.exp(-cfg.k_pos * d**2) + cfg.w_vel * torch.exp(-cfg.k_vel * dv**2)) / w
    torch.testing.assert_close(out.reward, expect, atol=1e-5, rtol=1e-5)
    # the 0.29 m case by hand: 0.7 exp(-2 * 0.0841) + 0.3
    assert out.reward[0].item() == pytest.approx(0.7 * math.exp(-2 * 0.0841) + 0.3, abs=1e-5)
    check_terms(out, {"pos": 1, "vel": 1})
    ctx.pelvis = torch.tensor([[2.0, 0.0, STAND]] * 3)
    ctx.pelvis_vel = torch.tensor([[1.0, 0.0, 0.0]] * 3)
    assert run(follow, ctx, cfg).reward.tolist() == pytest.approx([1.0] * 3, abs=1e-5)


def test_follow_observe_gives_future_points(skills):
    n = 2
    ctx = make_ctx(n, path=straight_path(n), path_duration=torch.full((n,), 8.0), sub_t=torch.tensor([1.0, 7.0]))
    pts = follow.observe(ctx.path, ctx.sub_t, ctx.path_dt, torch.tensor([0.5, 1.0, 1.5, 2.0]))
    assert pts.shape == (n, 4, 2)
    torch.testing.assert_close(pts[0, :, 0], torch.tensor([1.5, 2.0, 2.5, 3.0]))
    torch.testing.assert_close(pts[1, :, 0], torch.tensor([7.5, 8.0, 8.0, 8.0]))  # held at the end


# ------------------------------------------------------------------------------------------ sit


def seat_ctx(n, pelvis, yaw=0.0):
    """Worlds with a chair at (1, 2) yawed by ``yaw``, dims (0.5, 0.5, 0.46); target over its seat."""
    c = SLOT_ID["chair"]
    ctx = make_ctx(n, pelvis=pelvis)
    ctx.slot_pos[:, c] = torch.tensor([1.0, 2.0, 0.0])
    ctx.slot_yaw[:, c] = yaw
    ctx.slot_dims[:, c] = torch.tensor([0.5, 0.5, 0.46])
    ctx.target_slot = torch.full((n,), c)
    off = 0.04  # BACKREST_THICK / 2 forward of the centre
    ctx.target_pos = torch.tensor([1.0 + off * math.cos(yaw), 2.0 + off * math.sin(yaw), 0.46]).expand(n, 3).clone()
    return ctx


def test_sit_on_vs_beside_the_seat(skills):
    cfg = skills.sit
    assert cfg.hold_s == pytest.approx(0.5)
    pelvis = torch.tensor(
        [
            [1.04, 2.0, 0.46 + 0.1],  # on the seat, 0.1 m above its surface
            [1.04, 2.0 + 0.25 + 0.3, 0.46 + 0.1],  # 0.3 m beside the seat's side edge
            [1.04, 2.0, 0.46 + 0.3],  # over the seat but 0.3 m above it (beyond band[1] = 0.25)
            [1.04, 2.0, 0.46 - 0.05],  # below the surface
        ]
    )
    ctx = seat_ctx(4, pelvis)
    need = math.ceil(cfg.hold_s / DT - 1e-6)
    hist = []
    for i in range(need + 5):
        out = run(sit, ctx, cfg)
        hist.append(out.success.tolist())
        assert not out.fail.any()
    torch.testing.assert_close(ctx.tr["hold_sit"], torch.tensor([(need + 5) * DT, 0.0, 0.0, 0.0]))
    first = next(i for i, s in enumerate(hist) if s[0])
    assert need - 2 <= first <= need  # after ~hold_s of holding, not before
    assert not any(s[0] for s in hist[: need - 2])
    assert not any(any(s[1:]) for s in hist)


def test_sit_hold_resets_when_the_test_breaks(skills):
    cfg = skills.sit
    ctx = seat_ctx(1, torch.tensor([[1.04, 2.0, 0.56]]))
    for _ in range(10):
        run(sit, ctx, cfg)
    assert ctx.tr["hold_sit"].item() == pytest.approx(10 * DT, abs=1e-5)
    ctx.pelvis = torch.tensor([[1.04, 2.6, 0.56]])  # stands up and steps aside
    out = run(sit, ctx, cfg)
    assert ctx.tr["hold_sit"].item() == 0.0 and not out.success.any()


def test_sit_footprint_follows_the_seat_yaw(skills):
    """Seat rotated by 90 deg: a point 0.2 m along world +y from the centre is inside, 0.2 m along +x is not."""
    cfg = skills.sit
    ctx = seat_ctx(2, torch.tensor([[1.0, 2.2, 0.56], [1.35, 2.0, 0.56]]), yaw=math.pi / 2)
    ctx.slot_dims[:, SLOT_ID["chair"]] = torch.tensor([0.8, 0.5, 0.46])  # 0.8 deep (world y), 0.5 wide (world x)
    run(sit, ctx, cfg)
    assert (ctx.tr["hold_sit"] > 0).tolist() == [True, False]


def test_sit_reward(skills):
    cfg = skills.sit
    pelvis = torch.tensor([[1.04, 2.0, 0.46 + 0.125], [1.04 + 3.0, 2.0, 0.95], [1.04 + 3.0, 2.0, 0.95]])
    ctx = seat_ctx(3, pelvis)
    ctx.pelvis_vel = torch.tensor([[0.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # world 1: 1 m/s at the seat
    out = run(sit, ctx, cfg)
    wr, wa = cfg.weights.reach, cfg.weights.approach
    mid = 0.5 * (cfg.band[0] + cfg.band[1])
    d1 = math.sqrt(3.0**2 + (0.95 - 0.46 - mid) ** 2)
    expect = [
        1.0,  # on the goal point, within 0.5 m: both kernels 1
        (wr * math.exp(-10 * d1**2) + wa * 1.0) / (wr + wa),  # approaching at the target speed
        (wr * math.exp(-10 * d1**2) + wa * math.exp(-2.0 * cfg.approach_speed**2)) / (wr + wa),
    ]
    assert out.reward.tolist() == pytest.approx(expect, abs=1e-5)
    check_terms(out, dict(cfg.weights))


# ------------------------------------------------------------------------------------------ climb


def climb_ctx(n, pelvis, feet_on):
    """Platform at (2, 0), 1.2 x 1.2 x 0.3 m; ``feet_on`` (n, 2) bools of each foot touching it."""
    p = SLOT_ID["platform"]
    ctx = make_ctx(n, pelvis=pelvis)
    ctx.slot_pos[:, p] = torch.tensor([2.0, 0.0, 0.0])
    ctx.slot_dims[:, p] = torch.tensor([1.2, 1.2, 0.3])
    ctx.target_slot = torch.full((n,), p)
    ctx.target_pos = torch.tensor([2.0, 0.0, 0.3]).expand(n, 3).clone()
    fs = torch.zeros(n, 2, S, dtype=torch.bool)
    fs[:, :, p] = feet_on
    fs[:, :, SLOT_ID["chair"]] = True  # touching another slot never counts
    ctx.contacts = flags(n, foot_slot=fs)
    ctx.feet = torch.tensor([[2.0, 0.1, 0.38], [2.0, -0.1, 0.38]]).expand(n, 2, 3).clone()
    return ctx


def test_climb_feet_on_top_and_high_pelvis(skills):
    """Standing on the top (both feet on it, or one while the other steps) succeeds after the hold time; a jump (no
    foot touching), a foot off the top's footprint, a low pelvis or a pelvis beyond the footprint never does."""
    cfg = skills.climb
    top_h = 0.3 + cfg.height_frac * STAND
    high = [2.0, 0.0, 0.3 + 0.9 * STAND]
    pelvis = torch.tensor([high, high, high, high, [2.0, 0.0, top_h - 0.05], [2.7, 0.0, 0.3 + 0.9 * STAND]])
    feet_on = torch.tensor([[True, True], [True, False], [False, False], [True, False], [True, True], [True, True]])
    ctx = climb_ctx(6, pelvis, feet_on)
    ctx.feet[3, 1, 0] = 2.65  # world 3: the lifted foot beyond the top's edge (0.6 m from its centre)
    need = math.ceil(cfg.hold_s / DT - 1e-6)
    hist = []
    for _ in range(need + 3):
        out = run(climb, ctx, cfg)
        hist.append(out.success.tolist())
        assert not out.fail.any()
    for w in (0, 1):
        first = next(i for i, s in enumerate(hist) if s[w])
        assert need - 2 <= first <= need
    assert not any(any(s[2:]) for s in hist)
    assert ctx.tr["hold_climb"][2:].tolist() == [0.0] * 4


def test_climb_ignores_other_slots_and_no_target(skills):
    cfg = skills.climb
    ctx = climb_ctx(1, torch.tensor([[2.0, 0.0, 1.3]]), torch.tensor([[False, False]]))
    for _ in range(30):
        assert not run(climb, ctx, cfg).success.any()  # feet on the chair slot only


def test_climb_reward(skills):
    cfg = skills.climb
    p = SLOT_ID["platform"]
    # world 0: standing on the top (feet z - 0.08 = top, pelvis at top + standing height, over the target)
    # world 1: on the floor 1 m before the platform's centre (0.4 m before its edge)
    # world 2: on all fours on the top, hands and shins on it (pelvis over it, 0.3 m above the top, ankles at the
    #          top's height, the feet not touching it)
    # world 3: the same pelvis and feet with nothing but the feet on the top (a squat on it)
    pelvis = torch.tensor([[2.0, 0.0, 0.3 + STAND], [1.0, 0.0, STAND], [2.0, 0.0, 0.6], [2.0, 0.0, 0.6]])
    ctx = climb_ctx(4, pelvis, torch.tensor([[True, True], [False, False], [False, False], [False, False]]))
    ctx.contacts.nonfoot_slot[2, p] = True
    ctx.contacts.nonfoot_slot[:, SLOT_ID["chair"]] = True  # a hand on another slot never counts
    ctx.feet = torch.tensor(
        [
            [[2.0, 0.1, 0.38], [2.0, -0.1, 0.38]],
            [[1.0, 0.1, 0.38], [1.0, -0.1, 0.38]],
            [[1.7, 0.1, 0.38], [1.7, -0.1, 0.38]],
            [[1.7, 0.1, 0.38], [1.7, -0.1, 0.38]],
        ]
    )
    out = run(climb, ctx, cfg)
    w = dict(cfg.weights)
    tot = sum(w.values())
    # world 0: every term but progress is 1 (progress pays only for new ground: none on the first step)
    r0 = (tot - w["progress"]) / tot
    # world 1 stands still (approach exp(-2 x speed^2)), 1 m and 0.3 m below the goal (reach exp(-10 x 1.09)); its
    # feet are lifted to the top's height but not over it (feet 0: TokenHSI pays it only inside the target's radius)
    r1 = (w["approach"] * math.exp(-2 * cfg.approach_speed**2) + w["reach"] * math.exp(-10 * 1.09)) / tot
    # world 2: within 0.5 m (approach 1), STAND - 0.3 below the goal; not on its feet: no feet, no stand
    r2 = (w["approach"] + w["reach"] * math.exp(-10 * (STAND - 0.3) ** 2)) / tot
    # world 3: as world 2, and feet at the top (1), stand 0.3 / STAND
    r3 = r2 + (w["feet"] + w["stand"] * 0.3 / STAND) / tot
    assert out.reward.tolist() == pytest.approx([r0, r1, r2, r3], abs=1e-5)
    assert out.terms["stand"].tolist() == pytest.approx(
        [w["stand"] / tot, 0.0, 0.0, w["stand"] * 0.3 / STAND / tot], abs=1e-6
    )
    assert out.terms["feet"][1].item() == 0.0 and out.terms["feet"][2].item() == 0.0
    assert out.fail.tolist() == [False, False, True, False]  # the crawl ends the attempt
    assert r3 < 0.7 * r0  # squatting on the top is well short of standing on it
    # walking towards it at the approach speed earns the full approach term and 1 of progress (0.4 m/s towards
    # the goal, mostly along x) only for the ground gained beyond the best so far
    ctx.pelvis_vel = torch.tensor([[0.0, 0.0, 0.0], [cfg.approach_speed, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    r1 += w["approach"] * (1 - math.exp(-2 * cfg.approach_speed**2)) / tot
    assert run(climb, ctx, cfg).reward.tolist() == pytest.approx([r0, r1, r2, r3], abs=1e-5)  # no new ground
    d_before = math.sqrt(1.0 + 0.09)
    ctx.pelvis[1, 0] += 0.5 * cfg.progress_speed * DT  # half a step's worth of new ground (at 1 m, mostly along x)
    d_after = math.sqrt((1.0 - 0.5 * cfg.progress_speed * DT) ** 2 + 0.09)
    out = run(climb, ctx, cfg)
    assert out.terms["progress"][1].item() * tot / w["progress"] == pytest.approx(
        (d_before - d_after) / (cfg.progress_speed * DT), rel=1e-3
    )
    check_terms(out, w)


def test_climb_crawl_fails_only_when_configured(skills):
    from omegaconf import OmegaConf

    p = SLOT_ID["platform"]
    ctx = climb_ctx(1, torch.tensor([[2.0, 0.0, 0.6]]), torch.tensor([[True, False]]))
    ctx.contacts.nonfoot_slot[0, p] = True  # a knee on the top
    assert run(climb, ctx, skills.climb).fail.tolist() == [True]
    assert run(climb, ctx, OmegaConf.merge(skills.climb, {"crawl_fails": False})).fail.tolist() == [False]


def test_ratchet_pays_new_ground_only():
    """Best-so-far progress by hand: d = 2.0, 1.99, 1.98, 2.5 (a step back), 1.97, 1.80 with 0.05 m per step = 1."""
    best = torch.tensor([float("inf")])
    got = []
    for d in (2.0, 1.99, 1.98, 2.5, 1.97, 1.80):
        r, best = ratchet(best, torch.tensor([d]), 0.05)
        got.append(r.item())
    assert got == pytest.approx([0.0, 0.2, 0.2, 0.0, 0.2, 1.0], abs=1e-5)
    assert best.item() == pytest.approx(1.80)


# ------------------------------------------------------------------------------------------ carry


def carry_ctx(n):
    """Box (0.4 m cube) resting on the floor at the origin; destination (3, 0) (its centre resting there)."""
    b = SLOT_ID["box"]
    box = torch.tensor([0.0, 0.0, 0.2]).expand(n, 3).clone()
    ctx = make_ctx(n, box=box, box_start=box.clone())
    ctx.target_slot = torch.full((n,), b)
    ctx.target_pos = torch.tensor([3.0, 0.0, 0.2]).expand(n, 3).clone()
    return ctx


def _carry_step(ctx, cfg, box, vel, hands, support):
    """A step with the hands on the box's sides and the pelvis 0.4 m behind it."""
    ctx.box = torch.as_tensor(box, dtype=torch.float32)
    ctx.box_vel = torch.as_tensor(vel, dtype=torch.float32)
    ctx.hands = ctx.box[:, None] + torch.tensor([[0.0, 0.2, 0.0], [0.0, -0.2, 0.0]])
    ctx.pelvis = ctx.box + torch.tensor([-0.4, 0.0, 0.75])
    ctx.contacts = flags(ctx.box.shape[0], hand_box=torch.as_tensor(hands), box_support=torch.as_tensor(support))
    return run(carry, ctx, cfg)


def test_carry_lift_carry_place(skills):
    """World 0 lifts, carries and places: success. World 1 slides the box along the floor without a grasp: a
    kick, which fails once the box is more than max_kick from its start."""
    cfg = skills.carry
    ctx = carry_ctx(2)
    both, none = [True, True], [False, False]
    succ, fail = [], []

    def step(b0, b1, v0, v1, h0, h1, s0, s1):
        out = _carry_step(ctx, cfg, [b0, b1], [v0, v1], [h0, h1], [s0, s1])
        succ.append(out.success.tolist()), fail.append(out.fail.tolist())
        return out

    # 1. hands on, box still on the floor
    step([0, 0, 0.2], [0, 0, 0.2], [0, 0, 0], [0, 0, 0], both, none, True, True)
    assert ctx.tr["grasped"].tolist() == [False, False]
    # 2. world 0 raises it 3 cm (below lift = 5 cm): not yet a grasp; world 1's box slid 0.1 m
    step([0, 0, 0.23], [0.1, 0, 0.2], [0, 0, 0.5], [1.5, 0, 0], both, none, False, True)
    assert ctx.tr["grasped"].tolist() == [False, False] and fail[-1] == [False, False]
    # 3. world 1's box at 0.9 m from its start: nudged, not yet kicked
    step([0, 0, 0.23], [0.9, 0, 0.2], [0, 0, 0.5], [1.5, 0, 0], both, none, False, True)
    assert fail[-1] == [False, False]
    # 4. lifted 10 cm, both hands, no support: grasp latched; world 1's box at 1.01 m from its start: kicked
    assert cfg.max_kick == pytest.approx(1.0)
    step([0, 0, 0.3], [1.01, 0, 0.2], [0, 0, 0.5], [1.5, 0, 0], both, none, False, True)
    assert ctx.tr["grasped"].tolist() == [True, False]
    assert fail[-1] == [False, True]
    # 5. carried through the air to the target
    for i in range(1, 20):
        step([3.0 * i / 20, 0, 0.3], [1.01, 0, 0.2], [1.0, 0, 0], [0, 0, 0], both, none, False, True)
    assert ctx.tr["carry_best"][0].item() == pytest.approx(3.0 / 20, abs=1e-5)  # the closest it came
    assert not any(s[0] for s in succ) and not any(f[0] for f in fail)
    # 6. put down on the target, hands still on it, not yet at rest (0.3 m/s): no success
    step([3.05, 0, 0.2], [1.01, 0, 0.2], [0.3, 0, 0], [0, 0, 0], both, none, True, True)
    assert succ[-1] == [False, False]
    # 7. at rest within tol (5 cm off), hands off: success; never pushed (it did not slide without hands)
    step([3.05, 0, 0.2], [1.01, 0, 0.2], [0, 0, 0], [0, 0, 0], none, none, True, True)
    assert succ[-1] == [True, False] and fail[-1] == [False, True]
    assert ctx.tr["pushed"][0].item() == pytest.approx(0.0, abs=1e-6)


def test_carry_success_needs_the_tolerance(skills):
    cfg = skills.carry
    assert cfg.tol == pytest.approx(0.2)
    ctx = carry_ctx(2)
    ctx.tr["grasped"][:] = True
    out = _carry_step(ctx, cfg, [[3.19, 0, 0.2], [3.21, 0, 0.2]], [[0, 0, 0.05]] * 2, [[False] * 2] * 2, [True, True])
    assert out.success.tolist() == [True, False]
    out = _carry_step(ctx, cfg, [[3.1, 0, 0.2]] * 2, [[0, 0, 0], [0, 0, 0]], [[False] * 2] * 2, [False, False])
    assert out.success.tolist() == [False, False]  # still in the air (no support): not resting


def test_carry_drop_far_from_the_target_fails(skills):
    """A grasped box back on the floor without both hands: a drop beyond drop_radius fails at once, within it not."""
    cfg = skills.carry
    assert cfg.drop_radius == pytest.approx(0.5)
    ctx = carry_ctx(3)
    ctx.tr["grasped"][:] = True
    box = [[1.0, 0, 0.2], [3.0 - 0.49, 0, 0.2], [3.0 - 0.49, 0, 0.2]]
    hands = [[False, False], [False, False], [True, True]]
    out = _carry_step(ctx, cfg, box, [[0, 0, 0]] * 3, hands, [True] * 3)
    assert out.fail.tolist() == [True, False, False]
    assert out.success.tolist() == [False, False, False]


def test_carry_pushed_after_the_grasp_fails(skills):
    """After a grasp the box is set down 0.45 m short of the target and slid there along the floor without hands:
    failure once it slid max_push, and no success when it comes to rest on the target."""
    cfg = skills.carry
    assert cfg.max_push == pytest.approx(0.3)
    ctx = carry_ctx(1)
    ctx.tr["grasped"][:] = True
    speed = 1.0  # m/s, no hands, resting on the floor: 1/30 m per step
    x, failed_at = 2.55, None
    for i in range(12):
        x += speed * DT
        out = _carry_step(ctx, cfg, [[x, 0, 0.2]], [[speed, 0, 0]], [[False, False]], [True])
        assert not out.success.any()
        if out.fail.item() and failed_at is None:
            failed_at = i
    assert ctx.tr["pushed"].item() == pytest.approx(12 * DT * speed, abs=1e-4)
    assert failed_at is not None and abs((failed_at + 1) * DT * speed - cfg.max_push) <= DT + 1e-6
    out = _carry_step(ctx, cfg, [[3.0, 0, 0.2]], [[0, 0, 0]], [[False, False]], [True])
    assert out.success.tolist() == [False] and out.fail.tolist() == [True]


def test_carry_reward(skills):
    cfg = skills.carry
    w = dict(cfg.weights)
    tot = sum(w.values())
    ctx = carry_ctx(3)
    # world 0: standing 1 m from the box (beyond near_box), hands hanging; world 1: holding it 0.25 m up, 2 m from
    # the target, pelvis 0.5 m behind it; world 2: both hands on one side of the box resting on the floor, 0.45 m away
    ctx.pelvis = torch.tensor([[-1.0, 0.0, 0.95], [0.5, 0.0, 0.95], [-0.45, 0.0, 0.95]])
    ctx.box = torch.tensor([[0.0, 0.0, 0.2], [1.0, 0.0, 0.45], [0.0, 0.0, 0.2]])
    ctx.hands = torch.tensor(
        [
            [[-1.0, 0.2, 0.6], [-1.0, -0.2, 0.6]],
            [[1.0, 0.2, 0.45], [1.0, -0.2, 0.45]],
            [[0.0, 0.2, 0.3], [0.0, 0.2, 0.1]],
        ]
    )
    ctx.contacts = flags(
        3,
        hand_box=torch.tensor([[False, False], [True, True], [True, True]]),
        box_support=torch.tensor([True, False, True]),
    )
    out = run(carry, ctx, cfg)
    assert ctx.tr["grasped"].tolist() == [False, True, False]
    still = math.exp(-2 * cfg.approach_speed**2)  # approach kernel of a standing humanoid
    r0 = (w["walk"] * math.exp(-0.5) + w["approach"] * still) / tot  # no hands term beyond near_box
    r1 = (
        w["walk"]
        + w["approach"]
        + w["hands"]
        + w["lift"]
        + w["carry"] * (0.5 * math.exp(-0.5 * 4.0) + 0.5 * math.exp(-cfg.aim_k * 4.0))
        + w["place"] * (0.5 * math.exp(-cfg.place_k * 4.0625) + 0.5 * math.exp(-cfg.settle_k * 4.0625))  # 2 m, 0.25 up
    ) / tot  # no progress on the first carried step
    # world 2: hands' midpoint 0.2 m beside the centre (exp(-k 0.04)); no lift yet (box on the floor)
    r2 = (w["walk"] * math.exp(-0.5 * 0.45**2) + w["approach"] + w["hands"] * math.exp(-cfg.hands_k * 0.04)) / tot
    assert out.reward.tolist() == pytest.approx([r0, r1, r2], abs=1e-5)
    check_terms(out, w)
    # world 1 carries the box 2 cm closer: progress 0.02 / (carry_speed x dt)
    ctx.box[1, 0] += 0.02
    ctx.hands[1, :, 0] += 0.02
    out = run(carry, ctx, cfg)
    assert out.terms["progress"][1].item() * tot / w["progress"] == pytest.approx(
        0.02 / (cfg.carry_speed * DT), rel=1e-3
    )
    # world 1 at the target with the box set down: lift, carry and place pay in full once grasped
    ctx.box[1] = torch.tensor([3.1, 0.0, 0.2])
    ctx.contacts.box_support[1] = True
    out = run(carry, ctx, cfg)
    for k in ("walk", "approach", "lift"):
        assert out.terms[k][1].item() == pytest.approx(w[k] / tot, abs=1e-6), k
    aimed = 0.5 * math.exp(-0.5 * 0.01) + 0.5 * math.exp(-cfg.aim_k * 0.01)  # set down 0.1 m (XY) off the target
    assert out.terms["carry"][1].item() == pytest.approx(w["carry"] * aimed / tot, abs=1e-6)
    placed = 0.5 * math.exp(-cfg.place_k * 0.01) + 0.5 * math.exp(-cfg.settle_k * 0.01)
    assert out.terms["place"][1].item() == pytest.approx(w["place"] * placed / tot, abs=1e-6)


def test_carry_hands_kernel_is_the_configured_one(skills):
    """``hands_k`` sets the hands kernel: the hands' midpoint 0.5 m from the box centre earns exp(-k 0.25) of the
    term while the pelvis is within near_box, nothing beyond."""
    from omegaconf import OmegaConf

    k = 20.0
    cfg = OmegaConf.merge(skills.carry, {"hands_k": k})
    ctx = carry_ctx(2)
    ctx.pelvis = torch.tensor([[-0.6, 0.0, 0.95], [-0.8, 0.0, 0.95]])
    ctx.hands = torch.tensor([[[-0.5, 0.2, 0.2], [-0.5, -0.2, 0.2]]] * 2)  # box: 0.4 m cube at (0, 0, 0.2)
    ctx.contacts = flags(2, box_support=torch.tensor([True, True]))
    w = dict(cfg.weights)
    got = run(carry, ctx, cfg).terms["hands"]
    assert got.tolist() == pytest.approx([w["hands"] / sum(w.values()) * math.exp(-k * 0.25), 0.0], rel=1e-5)


def test_carry_kernel_aims_with_aim_k(skills):
    """The carry term is (exp(-0.5 d^2) + exp(-aim_k d^2)) / 2 of the box's XY distance d to the target: a carried box
    2 m off, a box lowered onto a support 0.3 m off (grasped, within 0.5 m: still paid), the same lowered box 0.6 m
    off (no longer paid) and one on the target; the sharp half is worth more the closer the box gets."""
    from omegaconf import OmegaConf

    for k in (10.0, 40.0):
        cfg = OmegaConf.merge(skills.carry, {"aim_k": k})
        ctx = carry_ctx(4)
        ctx.tr["grasped"] = torch.tensor([True] * 4)
        box = [[1.0, 0.0, 0.6], [2.7, 0.0, 0.2], [2.4, 0.0, 0.2], [3.0, 0.0, 0.2]]
        out = _carry_step(ctx, cfg, box, [[0.0] * 3] * 4, [[True, True]] * 4, [False, True, True, True])
        w = dict(cfg.weights)
        kern = lambda d: 0.5 * math.exp(-0.5 * d * d) + 0.5 * math.exp(-k * d * d)  # noqa: E731
        want = [w["carry"] / sum(w.values()) * v for v in (kern(2.0), kern(0.3), 0.0, 1.0)]
        assert out.terms["carry"].tolist() == pytest.approx(want, rel=1e-5, abs=1e-7), k


def test_carry_place_kernel_is_the_configured_one(skills):
    """``place_k`` and ``settle_k`` set the two halves of the put-down kernel: a grasped box held 0.6 m above its
    resting spot at the target and 0.3 m beside it earns (exp(-place_k 0.45) + exp(-settle_k 0.45)) / 2 of the term;
    the same box in a world without a grasp (no hand on it) earns nothing."""
    from omegaconf import OmegaConf

    for wide, sharp in ((2.0, 10.0), (1.0, 40.0)):
        cfg = OmegaConf.merge(skills.carry, {"place_k": wide, "settle_k": sharp})
        ctx = carry_ctx(2)
        ctx.tr["grasped"] = torch.tensor([True, False])
        box = [[3.3, 0.0, 0.8], [3.3, 0.0, 0.8]]
        out = _carry_step(ctx, cfg, box, [[0.0] * 3] * 2, [[True, True], [False, False]], [False, False])
        w = dict(cfg.weights)
        d2 = 0.3**2 + 0.6**2
        want = w["place"] / sum(w.values()) * (0.5 * math.exp(-wide * d2) + 0.5 * math.exp(-sharp * d2))
        assert out.terms["place"].tolist() == pytest.approx([want, 0.0], rel=1e-5), (wide, sharp)
