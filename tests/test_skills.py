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
from alas.envs.tasks import carry, climb, follow, sit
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
        nonfoot_slot=torch.zeros(n, S, dtype=torch.bool) if nonfoot_slot is None else nonfoot_slot)


def make_ctx(n, **kw) -> SkillContext:
    """A context of ``n`` worlds: everything zero / parked unless given."""
    z3 = torch.zeros(n, 3)
    p = 160
    base = dict(
        dt=DT, pelvis=z3.clone(), pelvis_vel=z3.clone(), feet=torch.zeros(n, 2, 3), hands=torch.zeros(n, 2, 3),
        box=z3.clone(), box_vel=z3.clone(), box_half=torch.full((n, 3), 0.2), contacts=flags(n),
        target_slot=torch.full((n,), -1, dtype=torch.long), target_pos=z3.clone(),
        slot_pos=torch.tensor([[30.0 + 3 * i, 30.0, 0.0] for i in range(S)]).expand(n, S, 3).clone(),
        slot_yaw=torch.zeros(n, S), slot_dims=torch.full((n, S, 3), 0.5), sub_t=torch.zeros(n),
        path=torch.zeros(n, p, 2), path_dt=0.1, path_duration=torch.zeros(n), standing_pelvis_height=STAND,
        follow_ok=torch.ones(n, dtype=torch.bool), grasped=torch.zeros(n, dtype=torch.bool), pushed=torch.zeros(n),
        hold_climb=torch.zeros(n), hold_sit=torch.zeros(n), box_start_z=torch.zeros(n))
    base.update(kw)
    return SkillContext(**base)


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
        out = follow.step(ctx, cfg)
        torch.testing.assert_close(out.metrics["tracking_error"], offsets)
        assert out.fail.tolist() == [False, False, False, True]
        assert out.success.dtype == torch.bool and out.fail.dtype == torch.bool
        if t < 8.0 - 1e-6:  # success only once the path's duration has elapsed
            assert not out.success.any(), t
        first_success = torch.where(out.success & (first_success < 0), torch.tensor(i), first_success)
    assert ctx.follow_ok.tolist() == [True, False, False, False]
    assert out.success.tolist() == [True, False, False, False]
    assert abs(first_success[0].item() * DT - 8.0) < DT + 1e-6  # at the first step with sub_t >= 8 s


def test_follow_success_needs_the_end_of_the_path(skills):
    """A pelvis that stayed in the tube but lags 0.5 m behind the end when time is up has not succeeded."""
    cfg = skills.follow
    n = 2
    ctx = make_ctx(n, path=straight_path(n), path_duration=torch.full((n,), 8.0))
    ctx.sub_t = torch.full((n,), 8.5)
    ctx.pelvis = torch.tensor([[8.0, 0.1, STAND], [7.5, 0.0, STAND]])
    out = follow.step(ctx, cfg)
    assert out.success.tolist() == [True, False]
    # while sub_t < duration the same on-target pelvis does not succeed
    ctx2 = make_ctx(1, path=straight_path(1), path_duration=torch.full((1,), 8.0), sub_t=torch.tensor([7.9]),
                    pelvis=torch.tensor([[7.9, 0.0, STAND]]))
    assert not follow.step(ctx2, cfg).success.any()


def test_follow_reward_is_the_weighted_kernel(skills):
    cfg = skills.follow
    n = 3
    ctx = make_ctx(n, path=straight_path(n), path_duration=torch.full((n,), 8.0), sub_t=torch.full((n,), 2.0))
    ctx.pelvis = torch.tensor([[2.0, 0.29, STAND], [2.0, 0.0, STAND], [2.0, 0.5, STAND]])
    ctx.pelvis_vel = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    out = follow.step(ctx, cfg)
    d = torch.tensor([0.29, 0.0, 0.5])
    dv = torch.tensor([0.0, 1.0, 1.0])  # path velocity (1, 0) m/s
    w = cfg.w_pos + cfg.w_vel
    expect = (cfg.w_pos * torch.exp(-cfg.k_pos * d ** 2) + cfg.w_vel * torch.exp(-cfg.k_vel * dv ** 2)) / w
    torch.testing.assert_close(out.reward, expect, atol=1e-5, rtol=1e-5)
    # the 0.29 m case by hand: 0.7 exp(-2 * 0.0841) + 0.3
    assert out.reward[0].item() == pytest.approx(0.7 * math.exp(-2 * 0.0841) + 0.3, abs=1e-5)
    check_terms(out, {"pos": 1, "vel": 1})
    ctx.pelvis = torch.tensor([[2.0, 0.0, STAND]] * 3)
    ctx.pelvis_vel = torch.tensor([[1.0, 0.0, 0.0]] * 3)
    assert follow.step(ctx, cfg).reward.tolist() == pytest.approx([1.0] * 3, abs=1e-5)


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
    pelvis = torch.tensor([
        [1.04, 2.0, 0.46 + 0.1],   # on the seat, 0.1 m above its surface
        [1.04, 2.0 + 0.25 + 0.3, 0.46 + 0.1],  # 0.3 m beside the seat's side edge
        [1.04, 2.0, 0.46 + 0.3],   # over the seat but 0.3 m above it (beyond band[1] = 0.25)
        [1.04, 2.0, 0.46 - 0.05],  # below the surface
    ])
    ctx = seat_ctx(4, pelvis)
    need = math.ceil(cfg.hold_s / DT - 1e-6)
    hist = []
    for i in range(need + 5):
        out = sit.step(ctx, cfg)
        hist.append(out.success.tolist())
        assert not out.fail.any()
    torch.testing.assert_close(ctx.hold_sit, torch.tensor([(need + 5) * DT, 0.0, 0.0, 0.0]))
    first = next(i for i, s in enumerate(hist) if s[0])
    assert need - 2 <= first <= need  # after ~hold_s of holding, not before
    assert not any(s[0] for s in hist[:need - 2])
    assert not any(any(s[1:]) for s in hist)


def test_sit_hold_resets_when_the_test_breaks(skills):
    cfg = skills.sit
    ctx = seat_ctx(1, torch.tensor([[1.04, 2.0, 0.56]]))
    for _ in range(10):
        sit.step(ctx, cfg)
    assert ctx.hold_sit.item() == pytest.approx(10 * DT, abs=1e-5)
    ctx.pelvis = torch.tensor([[1.04, 2.6, 0.56]])  # stands up and steps aside
    out = sit.step(ctx, cfg)
    assert ctx.hold_sit.item() == 0.0 and not out.success.any()


def test_sit_footprint_follows_the_seat_yaw(skills):
    """Seat rotated by 90 deg: a point 0.2 m along world +y from the centre is inside, 0.2 m along +x is not."""
    cfg = skills.sit
    ctx = seat_ctx(2, torch.tensor([[1.0, 2.2, 0.56], [1.35, 2.0, 0.56]]), yaw=math.pi / 2)
    ctx.slot_dims[:, SLOT_ID["chair"]] = torch.tensor([0.8, 0.5, 0.46])  # 0.8 deep (world y), 0.5 wide (world x)
    sit.step(ctx, cfg)
    assert (ctx.hold_sit > 0).tolist() == [True, False]


def test_sit_reward(skills):
    cfg = skills.sit
    pelvis = torch.tensor([[1.04, 2.0, 0.46 + 0.125], [1.04 + 3.0, 2.0, 0.95], [1.04 + 3.0, 2.0, 0.95]])
    ctx = seat_ctx(3, pelvis)
    ctx.pelvis_vel = torch.tensor([[0.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # world 1: 1 m/s at the seat
    out = sit.step(ctx, cfg)
    wr, wa = cfg.weights.reach, cfg.weights.approach
    mid = 0.5 * (cfg.band[0] + cfg.band[1])
    d1 = math.sqrt(3.0 ** 2 + (0.95 - 0.46 - mid) ** 2)
    expect = [1.0,  # on the goal point, within 0.5 m: both kernels 1
              (wr * math.exp(-10 * d1 ** 2) + wa * 1.0) / (wr + wa),  # approaching at the target speed
              (wr * math.exp(-10 * d1 ** 2) + wa * math.exp(-2.0 * cfg.approach_speed ** 2)) / (wr + wa)]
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


def test_climb_both_feet_and_high_pelvis(skills):
    cfg = skills.climb
    top_h = 0.3 + cfg.height_frac * STAND
    pelvis = torch.tensor([[2.0, 0.0, 0.3 + 0.9 * STAND], [2.0, 0.0, 0.3 + 0.9 * STAND],
                           [2.0, 0.0, top_h - 0.05], [2.0 + 0.7, 0.0, 0.3 + 0.9 * STAND]])
    feet_on = torch.tensor([[True, True], [True, False], [True, True], [True, True]])
    ctx = climb_ctx(4, pelvis, feet_on)
    need = math.ceil(cfg.hold_s / DT - 1e-6)
    hist = []
    for _ in range(need + 3):
        out = climb.step(ctx, cfg)
        hist.append(out.success.tolist())
        assert not out.fail.any()
    first = next(i for i, s in enumerate(hist) if s[0])
    assert need - 2 <= first <= need
    # one foot only / pelvis too low / pelvis beyond the top's footprint: never
    assert not any(any(s[1:]) for s in hist)
    assert ctx.hold_climb[1:].tolist() == [0.0, 0.0, 0.0]


def test_climb_ignores_other_slots_and_no_target(skills):
    cfg = skills.climb
    ctx = climb_ctx(1, torch.tensor([[2.0, 0.0, 1.3]]), torch.tensor([[False, False]]))
    for _ in range(30):
        assert not climb.step(ctx, cfg).success.any()  # feet on the chair slot only


def test_climb_reward(skills):
    cfg = skills.climb
    p = SLOT_ID["platform"]
    # world 0: standing on the top (feet z - 0.08 = top, pelvis at top + standing height, over the target)
    # world 1: on the floor 1 m before the platform
    # world 2: on all fours on the top, hands and shins on it (pelvis over it, 0.3 m above the top, ankles at the
    #          top's height, the feet not touching it): what the MLP learned in sessions 32 and 33
    # world 3: the same pelvis and feet with nothing but the feet on the top (a squat on it)
    pelvis = torch.tensor([[2.0, 0.0, 0.3 + STAND], [1.0, 0.0, STAND], [2.0, 0.0, 0.6], [2.0, 0.0, 0.6]])
    ctx = climb_ctx(4, pelvis, torch.tensor([[True, True], [False, False], [False, False], [False, False]]))
    ctx.contacts.nonfoot_slot[2, p] = True
    ctx.contacts.nonfoot_slot[:, SLOT_ID["chair"]] = True  # a hand on another slot never counts
    ctx.feet = torch.tensor([[[2.0, 0.1, 0.38], [2.0, -0.1, 0.38]], [[1.0, 0.1, 0.08], [1.0, -0.1, 0.08]],
                             [[1.7, 0.1, 0.38], [1.7, -0.1, 0.38]], [[1.7, 0.1, 0.38], [1.7, -0.1, 0.38]]])
    out = climb.step(ctx, cfg)
    w = dict(cfg.weights)
    tot = sum(w.values())
    # world 1 stands still (approach exp(-2 x speed^2)), 1 m and 0.3 m below the goal (reach exp(-10 x 1.09)),
    # not on the top (stand 0)
    r1 = (w["approach"] * math.exp(-2 * cfg.approach_speed ** 2) + w["feet"] * math.exp(-50 * 0.09)
          + w["reach"] * math.exp(-10 * 1.09)) / tot
    # world 2: within 0.5 m (approach 1), STAND - 0.3 below the goal; not on its feet: no feet, no stand
    r2 = (w["approach"] + w["reach"] * math.exp(-10 * (STAND - 0.3) ** 2)) / tot
    # world 3: as world 2, and feet at the top (1), stand 0.3 / STAND
    r3 = r2 + (w["feet"] + w["stand"] * 0.3 / STAND) / tot
    assert out.reward.tolist() == pytest.approx([1.0, r1, r2, r3], abs=1e-5)
    assert out.terms["stand"].tolist() == pytest.approx(
        [w["stand"] / tot, 0.0, 0.0, w["stand"] * 0.3 / STAND / tot], abs=1e-6)
    assert out.terms["feet"][2].item() == 0.0
    assert r2 < 0.2 and r3 < 0.6  # crawling or squatting on the top is far short of standing on it
    # walking towards it at the approach speed earns the full approach term
    ctx.pelvis_vel = torch.tensor([[0.0, 0.0, 0.0], [cfg.approach_speed, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    r1 += w["approach"] * (1 - math.exp(-2 * cfg.approach_speed ** 2)) / tot
    assert climb.step(ctx, cfg).reward.tolist() == pytest.approx([1.0, r1, r2, r3], abs=1e-5)
    check_terms(out, w)


# ------------------------------------------------------------------------------------------ carry

def carry_ctx(n):
    """Box (0.4 m cube) starting on the floor at the origin; destination (3, 0)."""
    b = SLOT_ID["box"]
    ctx = make_ctx(n, box=torch.tensor([0.0, 0.0, 0.2]).expand(n, 3).clone(), box_start_z=torch.full((n,), 0.2))
    ctx.target_slot = torch.full((n,), b)
    ctx.target_pos = torch.tensor([3.0, 0.0, 0.2]).expand(n, 3).clone()
    return ctx


def _carry_step(ctx, cfg, box, vel, hands, support):
    ctx.box = torch.as_tensor(box, dtype=torch.float32)
    ctx.box_vel = torch.as_tensor(vel, dtype=torch.float32)
    ctx.hands = ctx.box[:, None] + torch.tensor([[0.0, 0.2, 0.0], [0.0, -0.2, 0.0]])
    ctx.pelvis = ctx.box + torch.tensor([-0.4, 0.0, 0.75])
    ctx.contacts = flags(ctx.box.shape[0], hand_box=torch.as_tensor(hands), box_support=torch.as_tensor(support))
    return carry.step(ctx, cfg)


def test_carry_lift_carry_place(skills):
    """World 0 lifts, carries and places: success. World 1 pushes the box to the target: never."""
    cfg = skills.carry
    n = 2
    ctx = carry_ctx(n)
    both, none = [True, True], [False, False]
    succ, fail = [], []

    def step(b0, b1, v0, v1, h0, h1, s0, s1):
        out = _carry_step(ctx, cfg, [b0, b1], [v0, v1], [h0, h1], [s0, s1])
        succ.append(out.success.tolist()), fail.append(out.fail.tolist())
        return out

    # 1. hands on, box still on the floor (world 0); world 1 pushes it with no hands
    step([0, 0, 0.2], [0, 0, 0.2], [0, 0, 0], [0, 0, 0], both, none, True, True)
    assert ctx.grasped.tolist() == [False, False]
    # 2. world 0 raises it 3 cm (below lift = 5 cm) off the floor: not yet a grasp
    step([0, 0, 0.23], [0.1, 0, 0.2], [0, 0, 0.5], [1.5, 0, 0], both, none, False, True)
    assert ctx.grasped.tolist() == [False, False]
    # 3. lifted 10 cm, both hands, no support: grasp latched
    step([0, 0, 0.3], [0.2, 0, 0.2], [0, 0, 0.5], [1.5, 0, 0], both, none, False, True)
    assert ctx.grasped.tolist() == [True, False]
    # 4. carried through the air to the target while world 1 slides its box there along the floor
    for i in range(1, 20):
        x = 3.0 * i / 20
        step([x, 0, 0.3], [0.2 + 2.8 * i / 20, 0, 0.2], [1.0, 0, 0], [1.0, 0, 0], both, none, False, True)
    assert ctx.grasped.tolist() == [True, False]
    assert not any(any(s) for s in succ)
    # 5. put down on the target, hands still on it, not yet at rest (0.3 m/s): no success
    step([3.05, 0, 0.2], [3.0, 0, 0.2], [0.3, 0, 0], [0.3, 0, 0], both, none, True, True)
    assert succ[-1] == [False, False]
    # 6. at rest within tol (5 cm off): world 0 succeeds, the pushed box of world 1 does not
    out = step([3.05, 0, 0.2], [3.0, 0, 0.2], [0, 0, 0], [0, 0, 0], none, none, True, True)
    assert succ[-1] == [True, False]
    assert not any(any(f) for f in fail)
    assert ctx.pushed[0].item() == pytest.approx(0.0, abs=1e-6)  # never rested on a support without hands while moving
    assert ctx.pushed[1].item() == 0.0  # no grasp: pushing is not tracked (and never succeeds)
    assert out.fail.tolist() == [False, False]


def test_carry_success_needs_the_tolerance(skills):
    cfg = skills.carry
    assert cfg.tol == pytest.approx(0.2)
    ctx = carry_ctx(2)
    ctx.grasped[:] = True
    out = _carry_step(ctx, cfg, [[3.19, 0, 0.2], [3.21, 0, 0.2]], [[0, 0, 0.05]] * 2, [[False] * 2] * 2, [True, True])
    assert out.success.tolist() == [True, False]
    out = _carry_step(ctx, cfg, [[3.1, 0, 0.2]] * 2, [[0, 0, 0], [0, 0, 0]], [[False] * 2] * 2, [False, False])
    assert out.success.tolist() == [False, False]  # still in the air (no support): not resting


def test_carry_pushed_after_the_grasp_fails(skills):
    """After a grasp the box is dropped and slid along the floor by more than max_push: failure, no success."""
    cfg = skills.carry
    assert cfg.max_push == pytest.approx(0.3)
    ctx = carry_ctx(1)
    _carry_step(ctx, cfg, [[0, 0, 0.3]], [[0, 0, 0]], [[True, True]], [False])
    assert ctx.grasped.tolist() == [True]
    speed = 1.0  # m/s, no hands, resting on the floor: 1/30 m per step
    x, failed_at, out = 0.0, None, None
    for i in range(20):
        x += speed * DT
        out = _carry_step(ctx, cfg, [[x, 0, 0.2]], [[speed, 0, 0]], [[False, False]], [True])
        assert not out.success.any()
        if out.fail.item() and failed_at is None:
            failed_at = i
    assert ctx.pushed.item() == pytest.approx(20 * DT * speed, abs=1e-4)
    assert failed_at is not None and abs((failed_at + 1) * DT * speed - cfg.max_push) <= DT + 1e-6
    # brought to rest exactly on the target afterwards: still no success, still failed
    out = _carry_step(ctx, cfg, [[3.0, 0, 0.2]], [[0, 0, 0]], [[False, False]], [True])
    assert out.success.tolist() == [False] and out.fail.tolist() == [True]


def test_carry_reward(skills):
    cfg = skills.carry
    ctx = carry_ctx(2)
    # world 0: walking, pelvis 1 m from the box, hands 0.5 m beyond the box sides; world 1: holding it 0.25 m up
    ctx.pelvis = torch.tensor([[-1.0, 0.0, 0.95], [0.5, 0.0, 0.95]])
    ctx.box = torch.tensor([[0.0, 0.0, 0.2], [1.0, 0.0, 0.45]])
    ctx.hands = torch.tensor([[[0.0, 0.7, 0.2], [0.0, -0.7, 0.2]], [[1.0, 0.2, 0.45], [1.0, -0.2, 0.45]]])
    ctx.contacts = flags(2, hand_box=torch.tensor([[False, False], [True, True]]),
                         box_support=torch.tensor([True, False]))
    out = carry.step(ctx, cfg)
    assert ctx.grasped.tolist() == [False, True]
    w = dict(cfg.weights)
    tot = sum(w.values())
    walk_held = out.terms["walk"][1].item()
    # world 0 stands still 1 m from the box: approach kernel exp(-2 x approach_speed^2); world 1 holds it: 1
    r0 = (w["walk"] * math.exp(-0.5) + w["approach"] * math.exp(-2 * cfg.approach_speed ** 2)
          + w["hands"] * math.exp(-cfg.hands_k * 0.25)) / tot
    r1 = (w["walk"] + w["approach"] + w["hands"] + w["lift"] * 1.0 + w["carry"] * math.exp(-0.5 * 4.0)) / tot
    assert out.reward.tolist() == pytest.approx([r0, r1], abs=1e-5)
    check_terms(out, w)
    # world 1 drops the box 2 m away on the floor: grasped stays latched, but walk and approach track the box again
    # and carry pays nothing (the session-32 carry MLP dropped the box and stood, paid all three for ever)
    ctx.box = torch.tensor([[0.0, 0.0, 0.2], [2.5, 0.0, 0.1]])
    ctx.hands = torch.tensor([[[0.0, 0.7, 0.2], [0.0, -0.7, 0.2]], [[0.5, 0.2, 0.9], [0.5, -0.2, 0.9]]])
    ctx.contacts = flags(2, hand_box=torch.tensor([[False, False], [False, False]]),
                         box_support=torch.tensor([True, True]))
    out = carry.step(ctx, cfg)
    assert ctx.grasped.tolist() == [False, True]
    assert walk_held == pytest.approx(w["walk"] / tot)
    assert out.terms["walk"][1].item() == pytest.approx(w["walk"] * math.exp(-0.5 * 4.0) / tot, abs=1e-6)
    assert out.terms["approach"][1].item() == pytest.approx(
        w["approach"] * math.exp(-2 * cfg.approach_speed ** 2) / tot, abs=1e-6)
    assert out.terms["carry"][1].item() == 0.0


def test_carry_hands_kernel_is_the_configured_one(skills):
    """``hands_k`` sets the hands kernel: both hands 0.5 m beyond the box's sides earn exp(-k 0.25) of the term
    (the default k is test_carry_reward's)."""
    from omegaconf import OmegaConf

    k = 20.0
    cfg = OmegaConf.merge(skills.carry, {"hands_k": k})
    ctx = carry_ctx(1)
    ctx.hands = torch.tensor([[[0.0, 0.7, 0.2], [0.0, -0.7, 0.2]]])  # box: 0.4 m cube centred at (0, 0, 0.2)
    ctx.contacts = flags(1, box_support=torch.tensor([True]))
    w = dict(cfg.weights)
    got = carry.step(ctx, cfg).terms["hands"][0].item()
    assert got == pytest.approx(w["hands"] / sum(w.values()) * math.exp(-k * 0.25), rel=1e-5)
