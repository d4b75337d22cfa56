"""sim.env_kernels: the four skill kernels and the regularisers (alas.envs.kernels.skills, .regularisers) against the
torch reference (alas.envs.tasks.follow / carry / climb / sit, HSIEnv._regularisers), on CPU.

As in test_env_kernels: a pair of LH1 envs (its plan has the four skills), one per switch value, put into the same
random or hand-built state; every reward term, the rewards, success, failure, trackers and metrics compared to
float32 tolerance, hand-built states against their known answers too (Climb's also with crawl_fails off, on a pair
of Climb-task envs). Whole control steps of every task are compared in
test_env_kernels.test_env_steps_alike_with_the_switch_off_and_on.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from test_env_kernels import close, make_pair, plan_and_regularisers, random_state, sync

from alas.envs.kernels import regularisers as reg_kernel
from alas.envs.rotations import rotate_z, yaw_quat
from alas.envs.scene import SLOT_ID
from alas.envs.tasks import SkillStep, carry, climb, follow, sit
from alas.envs.tasks.context import path_at

N = 6
TORCH_STEP = {"follow": follow.step, "carry": carry.step, "climb": climb.step, "sit": sit.step}


@pytest.fixture(scope="module")
def lh1():
    return make_pair("lh1")


@pytest.fixture(scope="module")
def climb_no_crawl():
    return make_pair("climb", "task.skills.climb.crawl_fails=false")


def skill_steps(env) -> dict[str, SkillStep]:
    """The skills' steps of the env's current state (plan order): the kernels' with the switch on, else the torch
    ones."""
    if env.kernels is not None:
        return env.kernels.skill_steps()
    ctx = env._context(env._last_flags)
    return {name: TORCH_STEP[name](ctx, getattr(env.cfg.skills, name)) for name in env._plan_skills}


def assert_steps_close(a: dict[str, SkillStep], b: dict[str, SkillStep]) -> None:
    """The same skills with the same term / tracker / metric names (in order) and values."""
    assert list(a) == list(b)
    for name in a:
        x, y = a[name], b[name]
        close(x.reward, y.reward, f"{name}.reward")
        for part in ("terms", "trackers", "metrics"):
            assert list(getattr(x, part)) == list(getattr(y, part)), (name, part)
            for key, v in getattr(x, part).items():
                close(v, getattr(y, part)[key], f"{name}.{part}.{key}")
        close(x.success, y.success, f"{name}.success")
        close(x.fail, y.fail, f"{name}.fail")


# ---------------------------------------------------------------------------------- random states


def compared_steps(pair, make_state, seeds):
    """For each seed, both envs put into ``make_state(env, seed)`` and their skill steps compared; yields the kernel
    env's steps (read before the next seed's state)."""
    ref, ker = pair
    sync(ref, ker)
    for seed in seeds:
        for env in pair:
            make_state(env, seed)
        a, b = skill_steps(ref), skill_steps(ker)
        assert_steps_close(a, b)
        yield b


def random_skill_state(env, seed: int) -> None:
    """``random_state``, then straight noisy Follow paths (up to 1.5 m/s) with half the clocks just past their end;
    the pelvis near the path's current point (even worlds) or over the current target's seat near its footprint's
    edges and the sit band (odd worlds); random Follow and Sit trackers."""
    random_state(env, seed)
    g = torch.Generator().manual_seed(1000 + seed)
    u = lambda *shape: torch.rand(*shape, generator=g)  # noqa: E731
    nrm = lambda *shape: torch.randn(*shape, generator=g)  # noqa: E731
    n, s, nk = env.num_envs, env.sim, env.plan.num_subtasks
    idx, k = torch.arange(n), env.state.k.clamp(max=nk - 1)
    t = torch.arange(env.w_path.shape[2]) * env.path_dt  # (P,) s
    heading, speed = 2 * math.pi * u(n, nk), 0.3 + 1.2 * u(n, nk)
    step = torch.stack([torch.cos(heading), torch.sin(heading)], -1) * speed[..., None]  # (N, K, 2) m/s
    env.w_path.copy_(nrm(n, nk, 1, 2) + step[:, :, None] * t[:, None] + 0.02 * nrm(*env.w_path.shape))
    ep = env.episode_steps.float() * env.dt
    past = ep - env.w_path_duration[idx, k] - 0.3 * u(n)
    env.sub_t0.copy_(torch.where(u(n) < 0.5, past, env.sub_t0))
    now = path_at(env.w_path[idx, k], ep - env.sub_t0, env.path_dt)
    slot = env.w_target_slot[idx, k].clamp_min(0)
    rel = 1.1 * (u(n, 2) - 0.5) * env.w_slot_dims[idx, slot, :2]
    seat = env.w_slot_pos[idx, slot, :2] + rotate_z(rel, env.w_slot_yaw[idx, slot])
    qpos = s.qpos.clone()
    even, odd = idx % 2 == 0, idx % 2 == 1
    qpos[even, :2] = now[even] + 0.2 * nrm(int(even.sum()), 2)
    qpos[odd, :2] = seat[odd]
    qpos[odd, 2] = env.w_target_pos[idx, k, 2][odd] - 0.2 + 0.6 * u(int(odd.sum()))
    s.reset_worlds(torch.ones(n, dtype=torch.bool), qpos, s.qvel.clone())
    env.trackers["follow_ok"] = u(n) < 0.7
    env.trackers["hold_sit"] = 0.6 * u(n)


def test_skill_steps_match_the_reference_on_random_states(lh1):
    """Random states near the paths and the seats (subtasks of every skill, done plans too): Follow's and Sit's
    rewards, terms, success, failure, trackers and metrics agree; successes, failures and both test outcomes occur."""
    counts = torch.zeros(5)
    for b in compared_steps(lh1, random_skill_state, range(8)):
        f, st = b["follow"], b["sit"]
        counts += torch.stack(
            [f.success.sum(), f.fail.sum(), (f.trackers["follow_ok"] & ~f.success).sum(), st.success.sum()]
            + [((st.trackers["hold_sit"] > 0) & ~st.success).sum()]
        ).float()
    assert (counts > 0).all(), counts


# ---------------------------------------------------------------------------------- hand-built states


def _put_pelvis(env, pos: torch.Tensor, vel: torch.Tensor) -> None:
    """Every world standing upright with its pelvis at ``pos`` (N, 3), moving at ``vel`` (N, 3) m/s."""
    s = env.sim
    qpos, qvel = s.qpos.clone(), torch.zeros_like(s.qvel)
    qpos[:, :3], qpos[:, 3:7] = pos, torch.tensor([1.0, 0.0, 0.0, 0.0])
    qpos[:, 7 : 7 + env.num_actions] = env.stand_q
    qvel[:, :3] = vel
    s.reset_worlds(torch.ones(env.num_envs, dtype=torch.bool), qpos, qvel)


def _at_slot(env, skill: str, slot: int, target: torch.Tensor, dims: torch.Tensor) -> int:
    """Every world at ``skill``'s subtask (returned), its target ``target`` (3,) on the furniture of ``slot``, which
    stands at (1, 1) turned 90 deg with sides ``dims`` (3,) m."""
    k = env.plan.skills.index(skill)
    env.state.k.fill_(k)
    env.w_target_slot[:, k] = slot
    env.w_target_pos[:, k] = target
    env.w_slot_pos[:, slot] = torch.tensor([1.0, 1.0, 0.0])
    env.w_slot_yaw[:, slot] = math.pi / 2
    env.w_slot_dims[:, slot] = dims
    return k


def test_follow_of_hand_built_states(lh1):
    """A path along +x at 1 m/s from the origin, 8 s long. At 2 s: world 0 exactly on the path point (2, 0) moving
    with the path (full reward, in the tube, no success yet), world 1 1.2 m off it (fails), world 5 0.2 m off and
    still (in the tube, velocity term exp(-1)). At 8.1 s: world 2 0.11 m from both the current and the end point
    (succeeds), world 3 the same having left the tube before (no success). World 4 at 7.9 s next to the end point:
    the duration has not elapsed (no success). Both envs give these answers."""
    sync(*lh1)
    steps = torch.tensor([60, 60, 243, 243, 237, 60])  # control steps: 2 s, 8.1 s, 7.9 s
    pelvis = torch.tensor(
        [[2.0, 0.0, 0.9], [2.0, 1.2, 0.9], [8.05, 0.1, 0.9], [8.05, 0.1, 0.9], [7.95, 0.0, 0.9], [2.0, 0.2, 0.9]]
    )
    vel = torch.tensor([[1.0, 0.0, 0.0]] * 5 + [[0.0, 0.0, 0.0]])
    out = []
    for env in lh1:
        env.state.k.zero_()  # Follow
        env.episode_steps.copy_(steps)
        env.sub_t0.zero_()
        p = torch.arange(env.w_path.shape[2]) * env.path_dt
        env.w_path.copy_(torch.stack([p, torch.zeros_like(p)], -1).expand_as(env.w_path))
        env.w_path_duration.fill_(8.0)
        _put_pelvis(env, pelvis, vel)
        env.trackers["follow_ok"] = torch.tensor([True, True, True, False, True, True])
        out.append(skill_steps(env))
    assert_steps_close(*out)
    cfg = lh1[0].cfg.skills.follow
    w_pos, w_vel = cfg.w_pos / (cfg.w_pos + cfg.w_vel), cfg.w_vel / (cfg.w_pos + cfg.w_vel)
    d = torch.tensor([0.0, 1.2, math.hypot(0.05, 0.1), math.hypot(0.05, 0.1), 0.05, 0.2])
    for step in (o["follow"] for o in out):
        torch.testing.assert_close(step.metrics["tracking_error"], d, atol=1e-5, rtol=0)
        torch.testing.assert_close(step.terms["pos"], w_pos * torch.exp(-cfg.k_pos * d**2), atol=1e-5, rtol=0)
        expect_vel = torch.tensor([w_vel] * 5 + [w_vel * math.exp(-cfg.k_vel)])
        torch.testing.assert_close(step.terms["vel"], expect_vel, atol=1e-5, rtol=0)
        torch.testing.assert_close(step.reward, step.terms["pos"] + step.terms["vel"])
        assert step.reward[0] == pytest.approx(1.0, abs=1e-5)
        assert step.trackers["follow_ok"].tolist() == [True, False, True, False, True, True]
        assert step.success.tolist() == [False, False, True, False, False, False]
        assert step.fail.tolist() == [False, True, False, False, False, False]


def test_sit_of_hand_built_states(lh1):
    """A chair at (1, 1) turned 90 deg (its 0.5 m side along world y, 0.4 m along x), seat 0.45 m up; band [0, 0.25],
    margin 0.02. World 0 on the seat's centre 0.1 m up, held 0.48 s before: succeeds; world 1 0.24 m along the
    chair's x axis (inside the footprint, outside the margin) and world 2 0.19 m along its y axis (inside the margin
    were the chair not turned): the test fails, the hold restarts; world 3 0.15 m along its y axis: holds on;
    world 4 above the band; world 5 3 m away, walking towards the seat at 0.5 m/s: approach exp(-2 x 0.5^2).
    Both envs give these answers."""
    sync(*lh1)
    chair = SLOT_ID["chair"]
    pelvis = torch.tensor(
        [[1.0, 1.0, 0.55], [1.0, 1.24, 0.55], [1.19, 1.0, 0.55], [1.15, 1.0, 0.55], [1.0, 1.0, 0.75], [4.0, 1.0, 0.9]]
    )
    vel = torch.tensor([[0.0, 0.0, 0.0]] * 5 + [[-0.5, 0.0, 0.0]])
    hold = torch.tensor([0.48, 0.3, 0.3, 0.1, 0.3, 0.0])
    out = []
    for env in lh1:
        _at_slot(env, "sit", chair, torch.tensor([1.0, 1.0, 0.45]), torch.tensor([0.5, 0.4, 0.45]))
        _put_pelvis(env, pelvis, vel)
        env.trackers["hold_sit"] = hold.clone()
        out.append(skill_steps(env))
    assert_steps_close(*out)
    cfg, dt = lh1[0].cfg.skills.sit, lh1[0].dt
    assert tuple(cfg.band) == (0.0, 0.25) and cfg.margin == 0.02 and cfg.hold_s == 0.5 and cfg.approach_speed == 1.0
    total = sum(cfg.weights.values())
    w_reach, w_appr = cfg.weights["reach"] / total, cfg.weights["approach"] / total
    goal = torch.tensor([1.0, 1.0, 0.45 + 0.125])
    for step in (o["sit"] for o in out):
        held = step.trackers["hold_sit"]
        torch.testing.assert_close(held, torch.tensor([0.48 + dt, 0, 0, 0.1 + dt, 0, 0]), atol=1e-6, rtol=0)
        assert step.success.tolist() == [True] + [False] * 5 and not step.fail.any()
        reach = w_reach * torch.exp(-10.0 * ((pelvis - goal) ** 2).sum(-1))
        torch.testing.assert_close(step.terms["reach"], reach, atol=1e-6, rtol=0)
        appr = torch.tensor([w_appr] * 5 + [w_appr * math.exp(-2 * 0.5**2)])
        torch.testing.assert_close(step.terms["approach"], appr, atol=1e-6, rtol=0)
        torch.testing.assert_close(step.reward, reach + appr, atol=1e-6, rtol=0)


# ---------------------------------------------------------------------------------- Climb


def _climb_goal_distance(env, k: int) -> torch.Tensor:
    """(N,) m, the pelvis to Climb's reach goal (the subtask-``k`` target's xy, top + standing pelvis height)."""
    goal = env.w_target_pos[:, k].clone()
    goal[:, 2] += env.standing_pelvis_height
    return torch.linalg.norm(goal - env.sim.qpos[:, :3], dim=-1)


def random_climb_state(env, seed: int) -> None:
    """``random_state``, then every world at its Climb subtask (the last one a done plan, which reads Sit's target) on
    a platform of its own sides (0.8-1.6 m), height (0.1-0.5 m), yaw and place, the target near its top's centre: the
    pelvis upright with a random heading and the joints near the standing pose, over the top or near its edges, from
    0.2 to 1.1 standing pelvis heights above it, moving at random; random foot and other-body contacts with every slot;
    random hold trackers and progress ratchets (inf, or near the pelvis's goal distance: no, part and full gain)."""
    random_state(env, seed)
    g = torch.Generator().manual_seed(2000 + seed)
    u = lambda *shape: torch.rand(*shape, generator=g)  # noqa: E731
    nrm = lambda *shape: torch.randn(*shape, generator=g)  # noqa: E731
    n, s, na = env.num_envs, env.sim, env.num_actions
    k, plat = env.plan.skills.index("climb"), SLOT_ID["platform"]
    env.state.k.fill_(k)
    env.state.k[-1] = env.plan.num_subtasks
    dims = torch.stack([0.8 + 0.8 * u(n), 0.8 + 0.8 * u(n), 0.1 + 0.4 * u(n)], -1)
    yaw, origin = 2 * math.pi * u(n) - math.pi, 3.0 * u(n, 2) - 1.5
    env.w_slot_dims[:, plat] = dims
    env.w_slot_yaw[:, plat] = yaw
    env.w_slot_pos[:, plat] = torch.cat([origin, torch.zeros(n, 1)], -1)
    env.w_target_slot[:, k] = plat
    target = origin + rotate_z(0.1 * nrm(n, 2), yaw)
    env.w_target_pos[:, k] = torch.cat([target, dims[:, 2:]], -1)
    qpos = s.qpos.clone()
    qpos[:, :2] = origin + rotate_z(1.2 * (u(n, 2) - 0.5) * dims[:, :2], yaw)
    qpos[:, 2] = dims[:, 2] + env.standing_pelvis_height * (0.2 + 0.9 * u(n))
    qpos[:, 3:7] = yaw_quat(2 * math.pi * u(n))
    qpos[:, 7 : 7 + na] = env.stand_q + 0.1 * nrm(n, na)
    s.reset_worlds(torch.ones(n, dtype=torch.bool), qpos, s.qvel.clone())
    flags = env._last_flags
    env._last_flags = dataclasses.replace(
        flags, foot_slot=u(*flags.foot_slot.shape) < 0.5, nonfoot_slot=u(*flags.nonfoot_slot.shape) < 0.25
    )
    env.trackers["hold_climb"] = 0.3 + 0.3 * u(n)
    best = _climb_goal_distance(env, k) + 0.04 * (u(n) - 0.4)
    env.trackers["climb_best"] = torch.where(u(n) < 0.3, torch.full((n,), math.inf), best)


def test_climb_matches_the_reference_on_random_states(lh1):
    """Random platforms and poses on and around them (``random_climb_state``): Climb's reward, terms, success,
    failure and trackers agree (the other kernel skills' too); successes, failures and both outcomes of the hold,
    crawl, foot-down and height tests, of the feet and stand conditions and of the ratchet (no, part and full gain)
    occur."""
    ker = lh1[1]
    cfg, k, plat = ker.cfg.skills.climb, ker.plan.skills.index("climb"), SLOT_ID["platform"]
    w_progress = cfg.weights["progress"] / sum(cfg.weights.values())
    counts = torch.zeros(15)
    for b in compared_steps(lh1, random_climb_state, range(12)):
        c, only_feet = b["climb"], ~b["climb"].fail
        held, progress = c.trackers["hold_climb"], c.terms["progress"]
        foot_on = ker._last_flags.foot_slot[:, :, plat].any(-1)
        high = ker.sim.qpos[:, 2] >= ker.w_target_pos[:, k, 2] + cfg.height_frac * ker.standing_pelvis_height
        counts += torch.stack(
            [c.success.sum(), c.fail.sum(), ((held > 0) & ~c.success).sum(), (held == 0).sum()]
            + [(c.terms["feet"] > 0).sum(), ((c.terms["feet"] == 0) & only_feet).sum()]
            + [(c.terms["stand"] > 0).sum(), ((c.terms["stand"] == 0) & only_feet).sum()]
            + [(progress == 0).sum(), ((progress > 0) & (progress < w_progress - 1e-6)).sum()]
            + [(progress > w_progress - 1e-6).sum(), foot_on.sum(), (~foot_on).sum()]
            + [high.sum(), (~high).sum()]
        ).float()
    assert (counts > 0).all(), counts


@pytest.mark.parametrize("pair", ["lh1", "climb_no_crawl"])
def test_climb_of_hand_built_states(pair, request):
    """A platform at (1, 1) turned 90 deg (its 1.2 m side along world y, 0.8 m along x), 0.4 m high, the target on
    its top's centre; the humanoid upright facing +x in the standing pose (ankles 0.07 m either side of the pelvis,
    0.86 m below it). World 0 stands on the top, pelvis at top + 0.94 m (the standing pelvis height), one foot
    down, held 0.48 s before: succeeds, every term but progress full. World 1 crawls onto it (pelvis 0.3 m above
    the top, a knee touching it, no foot): fails if crawl_fails, the hold restarts, no feet or stand term. World 2
    has both feet down over the top but the pelvis only 0.5 m above it (below 0.75 x 0.94): no success, half the
    stand term. World 3 jumps (pelvis 0.2 m higher, no foot down): the hold restarts. World 4 stands at the top's
    edge with its left ankle outside the footprint: no success, no feet term, the stand term full, standing still
    0.56 m from the target: approach exp(-2). World 5 walks
    at 0.5 m/s towards the target from 1.5 m before the platform, 1 cm closer than its best: approach
    exp(-2 x 0.5^2), progress 0.6. Both envs give these answers."""
    pair = request.getfixturevalue(pair)
    sync(*pair)
    plat = SLOT_ID["platform"]
    pelvis = torch.tensor(
        [[1.0, 1.0, 1.34], [1.0, 1.0, 0.7], [1.0, 1.0, 0.9], [1.0, 1.0, 1.54], [1.0, 1.56, 1.34], [-0.5, 1.0, 0.94]]
    )
    vel = torch.tensor([[0.0, 0.0, 0.0]] * 5 + [[0.5, 0.0, 0.0]])
    hold = torch.tensor([0.48, 0.3, 0.48, 0.48, 0.48, 0.0])
    out = []
    for env in pair:
        k = _at_slot(env, "climb", plat, torch.tensor([1.0, 1.0, 0.4]), torch.tensor([1.2, 0.8, 0.4]))
        _put_pelvis(env, pelvis, vel)
        flags = env._last_flags
        foot, other = torch.zeros_like(flags.foot_slot), torch.zeros_like(flags.nonfoot_slot)
        foot[0, 0, plat] = foot[2, :, plat] = foot[4, 1, plat] = True
        other[1, plat] = True
        env._last_flags = dataclasses.replace(flags, foot_slot=foot, nonfoot_slot=other)
        env.trackers["hold_climb"] = hold.clone()
        best = torch.full((N,), math.inf)
        best[5] = _climb_goal_distance(env, k)[5] + 0.01
        env.trackers["climb_best"] = best
        out.append(skill_steps(env))
    assert_steps_close(*out)
    env = pair[0]
    cfg, dt, h = env.cfg.skills.climb, env.dt, env.standing_pelvis_height
    assert h == pytest.approx(0.94) and cfg.height_frac == 0.75 and cfg.hold_s == 0.5 and cfg.approach_speed == 1.0
    total = sum(cfg.weights.values())
    w = {t: cfg.weights[t] / total for t in cfg.weights}
    feet = env.sim.xpos[:, env.feet_ids]  # (N, 2, 3)
    assert torch.allclose(feet[:, :, 2], (pelvis[:, 2] - 0.86)[:, None], atol=1e-5)
    d = _climb_goal_distance(env, env.plan.skills.index("climb"))
    feet_term = w["feet"] * torch.exp(-50.0 * (feet[:, :, 2].mean(-1) - 0.08 - 0.4) ** 2)
    feet_term[[1, 4, 5]] = 0.0
    for step in (o["climb"] for o in out):
        assert step.success.tolist() == [True] + [False] * 5
        assert step.fail.tolist() == [False, bool(cfg.crawl_fails)] + [False] * 4
        torch.testing.assert_close(step.trackers["hold_climb"], torch.tensor([0.48 + dt] + [0.0] * 5))
        torch.testing.assert_close(step.trackers["climb_best"], d, atol=1e-6, rtol=0)
        appr = w["approach"] * torch.tensor([1.0] * 4 + [math.exp(-2.0), math.exp(-2 * 0.5**2)])
        torch.testing.assert_close(step.terms["approach"], appr, atol=1e-6, rtol=0)
        torch.testing.assert_close(step.terms["reach"], w["reach"] * torch.exp(-10.0 * d**2), atol=1e-6, rtol=0)
        assert step.terms["feet"][0] == pytest.approx(w["feet"], abs=1e-5)
        torch.testing.assert_close(step.terms["feet"], feet_term, atol=1e-6, rtol=0)
        stand = w["stand"] * torch.tensor([1.0, 0.0, 0.5 / 0.94, 1.0, 1.0, 0.0])
        torch.testing.assert_close(step.terms["stand"], stand, atol=1e-6, rtol=0)
        progress = torch.tensor([0.0] * 5 + [w["progress"] * 0.01 / (cfg.progress_speed * dt)])
        torch.testing.assert_close(step.terms["progress"], progress, atol=1e-4, rtol=0)
        torch.testing.assert_close(step.reward, sum(step.terms.values()), atol=1e-6, rtol=0)


# ---------------------------------------------------------------------------------- Carry


def _put_box(env, pelvis, box, box_vel) -> None:
    """Every world standing upright in the standing pose with its pelvis at ``pelvis`` (N, 3), at rest, the box's
    centre at ``box`` (N, 3), unturned, moving at ``box_vel`` (N, 3) m/s."""
    s, b, bv, na = env.sim, int(env.ids.box_qpos), int(env.ids.box_qvel), env.num_actions
    qpos, qvel = s.qpos.clone(), torch.zeros_like(s.qvel)
    qpos[:, :3], qpos[:, 3:7] = pelvis, torch.tensor([1.0, 0.0, 0.0, 0.0])
    qpos[:, 7 : 7 + na] = env.stand_q
    qpos[:, b : b + 3], qpos[:, b + 3 : b + 7] = box, torch.tensor([1.0, 0.0, 0.0, 0.0])
    qvel[:, bv : bv + 3] = box_vel
    s.reset_worlds(torch.ones(env.num_envs, dtype=torch.bool), qpos, qvel)


def random_carry_state(env, seed: int) -> None:
    """Every world at its Carry subtask (the last one a done plan, which reads Sit's target): a random target, the box's
    start near the origin (its rest height 0.2-0.4 m), the box near the target on or just above it (worlds 0, 3),
    lifted 0-0.4 m near its start (1, 4) or anywhere (2, 5), resting or moving; the pelvis 0-1.5 m from the box; random
    hand-box and box-support contacts and Carry trackers (grasp latched or not, both likelier near the target; pushed
    0-0.35 m, the ratchet inf or near the box's target distance: no, part and full gain)."""
    random_state(env, seed)
    g = torch.Generator().manual_seed(3000 + seed)
    u = lambda *shape: torch.rand(*shape, generator=g)  # noqa: E731
    n, k = env.num_envs, env.plan.skills.index("carry")
    env.state.k.fill_(k)
    env.state.k[-1] = env.plan.num_subtasks
    target = torch.cat([3.0 * u(n, 2) - 1.5, 0.2 + 0.2 * u(n, 1)], -1)
    env.w_target_pos[:, k] = target
    start = torch.cat([0.6 * u(n, 2) - 0.3, 0.2 + 0.2 * u(n, 1)], -1)
    env.box_start.copy_(start)
    kind = torch.arange(n) % 3
    near = target + torch.cat([0.4 * u(n, 2) - 0.2, 0.05 * u(n, 1)], -1)
    lifted = start + torch.cat([0.8 * u(n, 2) - 0.4, 0.4 * u(n, 1) - 0.02], -1)
    anywhere = torch.cat([4.0 * u(n, 2) - 2.0, 0.1 + 0.6 * u(n, 1)], -1)
    box = torch.where((kind == 0)[:, None], near, torch.where((kind == 1)[:, None], lifted, anywhere))
    box_vel = torch.where(u(n, 1) < 0.5, 0.15 * (u(n, 3) - 0.5), 1.5 * (u(n, 3) - 0.5))
    heading = 2 * math.pi * u(n)
    pelvis = torch.cat(
        [box[:, :2] + 1.5 * u(n, 1) * torch.stack([heading.cos(), heading.sin()], -1), 0.9 + 0 * u(n, 1)], -1
    )
    _put_box(env, pelvis, box, box_vel)
    flags = env._last_flags
    often = torch.where(kind == 0, 0.8, 0.5)  # near the target: mostly grasped before, on its support
    env._last_flags = dataclasses.replace(flags, hand_box=u(n, 2) < 0.7, box_support=u(n) < often)
    env.trackers["grasped"] = u(n) < often
    env.trackers["pushed"] = 0.35 * u(n)
    to_target = torch.linalg.norm(box[:, :2] - target[:, :2], dim=-1)
    best = to_target + 0.1 * (u(n) - 0.3)
    env.trackers["carry_best"] = torch.where(u(n) < 0.3, torch.full((n,), math.inf), best)


def test_carry_matches_the_reference_on_random_states(lh1):
    """Random boxes, targets, poses, contacts and trackers (``random_carry_state``): Carry's reward, terms, success,
    failure, trackers and metrics agree (the other skills' too); successes, failures, new grasps, carried and
    near-target boxes, the hands term paid and not, and the ratchet's no, part and full gain all occur."""
    ker = lh1[1]
    cfg = ker.cfg.skills.carry
    w_progress = cfg.weights["progress"] / sum(cfg.weights.values())
    counts = torch.zeros(10)
    for b in compared_steps(lh1, random_carry_state, range(16)):
        c, grasped_before = b["carry"], ker.trackers["grasped"]  # the kernels do not write the env's trackers
        progress, hands = c.terms["progress"], c.terms["hands"]
        counts += torch.stack(
            [c.success.sum(), c.fail.sum(), (c.trackers["grasped"] & ~grasped_before).sum()]
            + [(c.terms["carry"] > 0).sum(), (c.metrics["box_to_target"] <= 0.5).sum()]
            + [(hands > 0).sum(), (hands == 0).sum(), (progress == 0).sum()]
            + [((progress > 0) & (progress < w_progress - 1e-6)).sum(), (progress > w_progress - 1e-6).sum()]
        ).float()
    assert (counts > 0).all(), counts


def test_carry_of_hand_built_states(lh1):
    """The box's start at (0, 0, 0.3), the target (1, 0, 0.3); upright humanoids in the standing pose. World 0
    lifts the box 0.15 m with both hands, off its support (a new grasp; carried, the ratchet's first step gains
    nothing), pelvis 0.3 m behind it. World 1 kicked the box 1.05 m from its start (-0.7, 0, 0.3) without a
    grasp (fails), standing still 0.85 m from it: walk exp(-0.5 x 0.85^2), approach exp(-2), no hands term.
    World 2 let the grasped box down 0.7 m from the target, sliding at 0.3 m/s (dropped: fails, pushed 0.1 m +
    0.3 m/s dt). World 3 holds the grasped box resting 0.14 m from the target (succeeds; lift full near the
    target, carry the kernel of 0.14 m: paid while lowered there). World 4 slides the grasped box on its support
    with one hand at 0.6 m/s, 0.2 m from the target, pushed 0.29 m before (fails: 0.29 + 0.6 dt >= 0.3). World 5
    carries it 0.2 m up, 0.6 m from the target, 2 cm closer than its best: progress 0.02 / (carry_speed dt). Both
    envs give these answers."""
    sync(*lh1)
    pelvis = torch.tensor(
        [[-0.3, 0.0, 0.9], [-0.5, 0.0, 0.9], [-0.5, 0.0, 0.9], [0.5, 0.1, 0.9], [0.2, 0.0, 0.9], [0.0, 0.0, 0.9]]
    )
    box = torch.tensor(
        [[0.0, 0.0, 0.45], [0.35, 0.0, 0.3], [0.3, 0.0, 0.3], [0.9, 0.1, 0.3], [0.8, 0.0, 0.3], [0.4, 0.0, 0.5]]
    )
    box_vel = torch.zeros(N, 3)
    box_vel[2, 0], box_vel[3, 0], box_vel[4, 0] = 0.3, 0.05, 0.6
    hand_box = torch.tensor([[True, True], [False, False], [False, False], [True, True], [True, False], [True, True]])
    support = torch.tensor([False, True, True, True, True, False])
    grasped = torch.tensor([False, False, True, True, True, True])
    pushed = torch.tensor([0.0, 0.0, 0.1, 0.0, 0.29, 0.0])
    best = torch.full((N,), math.inf)
    best[5] = 0.62
    out = []
    for env in lh1:
        k = env.plan.skills.index("carry")
        env.state.k.fill_(k)
        env.w_target_pos[:, k] = torch.tensor([1.0, 0.0, 0.3])
        env.box_start.copy_(torch.tensor([0.0, 0.0, 0.3]).expand(N, 3))
        env.box_start[1, 0] = -0.7
        _put_box(env, pelvis, box, box_vel)
        env._last_flags = dataclasses.replace(env._last_flags, hand_box=hand_box, box_support=support)
        env.trackers["grasped"], env.trackers["pushed"] = grasped.clone(), pushed.clone()
        env.trackers["carry_best"] = best.clone()
        out.append(skill_steps(env))
    assert_steps_close(*out)
    env = lh1[0]
    cfg, dt = env.cfg.skills.carry, env.dt
    assert (cfg.lift, cfg.lift_target, cfg.carry_height, cfg.rest_speed, cfg.tol) == (0.05, 0.25, 0.1, 0.1, 0.2)
    assert (cfg.max_push, cfg.max_kick, cfg.drop_radius, cfg.near_box) == (0.3, 1.0, 0.5, 0.7)
    assert (cfg.approach_speed, cfg.aim_k, cfg.place_k, cfg.settle_k) == (1.0, 10.0, 2.0, 10.0)
    total = sum(cfg.weights.values())
    w = {t: cfg.weights[t] / total for t in cfg.weights}
    target = torch.tensor([1.0, 0.0, 0.3])
    mid = env.sim.xpos[:, env.hand_ids].mean(1)  # (N, 3) the hands' midpoint
    hands = torch.exp(-cfg.hands_k * ((mid - box) ** 2).sum(-1))
    hands[[1, 2]] = 0.0  # pelvis farther than near_box from the box
    d3 = ((box - target) ** 2).sum(-1)
    place = 0.5 * torch.exp(-cfg.place_k * d3) + 0.5 * torch.exp(-cfg.settle_k * d3)
    place[1] = 0.0  # no grasp
    aim = lambda d: 0.5 * math.exp(-0.5 * d * d) + 0.5 * math.exp(-cfg.aim_k * d * d)  # noqa: E731
    expect = {
        "walk": torch.tensor([1.0, math.exp(-0.5 * 0.85**2), 1.0, 1.0, 1.0, 1.0]),
        "approach": torch.tensor([1.0, math.exp(-2.0), 1.0, 1.0, 1.0, 1.0]),
        "hands": hands,
        "lift": torch.tensor([0.15 / 0.25, 0.0, 0.0, 1.0, 1.0, 0.2 / 0.25]),
        "carry": torch.tensor([aim(1.0), 0.0, 0.0, aim(math.hypot(0.1, 0.1)), aim(0.2), aim(0.6)]),
        "progress": torch.tensor([0.0] * 5 + [0.02 / (cfg.carry_speed * dt)]),
        "place": place,
    }
    for step in (o["carry"] for o in out):
        assert step.success.tolist() == [False, False, False, True, False, False]
        assert step.fail.tolist() == [False, True, True, False, True, False]
        assert step.trackers["grasped"].tolist() == [True, False, True, True, True, True]
        pushed_out = torch.tensor([0.0, 0.0, 0.1 + 0.3 * dt, 0.0, 0.29 + 0.6 * dt, 0.0])
        torch.testing.assert_close(step.trackers["pushed"], pushed_out, atol=1e-6, rtol=0)
        best_out = torch.tensor([1.0, math.inf, math.inf, math.inf, math.inf, 0.6])
        torch.testing.assert_close(step.trackers["carry_best"], best_out, atol=1e-6, rtol=0)
        to_target = torch.tensor([1.0, 0.65, 0.7, math.hypot(0.1, 0.1), 0.2, 0.6])
        torch.testing.assert_close(step.metrics["box_to_target"], to_target, atol=1e-6, rtol=0)
        for t, v in expect.items():
            torch.testing.assert_close(step.terms[t], w[t] * v, atol=1e-4, rtol=0, msg=lambda m, t=t: f"{t}: {m}")
        torch.testing.assert_close(step.reward, sum(step.terms.values()), atol=1e-6, rtol=0)


# ---------------------------------------------------------------------------------- the regularisers


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_regularisers_match_the_reference_on_random_states(lh1, seed):
    """Random humanoid states (joints past the limit band, tilted pelvis), PD targets, actions and previous actions:
    every regulariser term and the reward they add to the plan's agree (the plan's own step is compared in
    test_env_kernels); every term is non-zero somewhere."""
    ref, ker = lh1
    sync(ref, ker)
    outs = []
    for env in lh1:
        random_state(env, seed)
        g = torch.Generator().manual_seed(seed)
        n, na = env.num_envs, env.num_actions
        env.sim.ctrl.copy_(env.stand_q + 0.5 * torch.randn(n, na, generator=g))
        env.prev_action.copy_(torch.randn(n, na, generator=g))
        a = torch.randn(n, na, generator=g)
        no = torch.zeros(n, dtype=torch.bool)
        results = {name: SkillStep(torch.rand(n, generator=g), {}, no, no) for name in env._plan_skills}
        outs.append(plan_and_regularisers(env, results, no, a))
    (_, _, rew_r, reg_r, _, _), (_, _, rew_k, reg_k, _, _) = outs
    assert list(reg_r) == list(reg_k) == list(reg_kernel.TERMS)
    for name in reg_r:
        close(reg_r[name], reg_k[name], name, rtol=1e-5)
        assert (reg_k[name] < 0).any(), name
    close(rew_r, rew_k, "reward", rtol=1e-5)


def test_regularisers_of_hand_built_states(lh1):
    """Worlds standing with every joint at the middle of its range, PD targets there, at rest, upright, the action
    unchanged: all four terms 0 (world 0). World 1: joint 0 at its upper limit (excess 1 - frac); world 2 pitched
    90 deg (pelvis up . world up = 0); world 3 four actions changed by 1; world 4 joint 5 moving at 2 rad/s with
    its PD target 0.1 rad ahead (|tau qdot| = |kp 0.1 - kd 2| 2). Both envs give these answers."""
    sync(*lh1)
    outs = []
    for env in lh1:
        s, n, na = env.sim, env.num_envs, env.num_actions
        lo, hi = env._amap["lo"], env._amap["hi"]
        mid = (lo + hi) / 2
        qpos, qvel = s.qpos.clone(), torch.zeros_like(s.qvel)
        qpos[:, :3] = torch.tensor([0.0, 0.0, 0.9])
        qpos[:, 3:7] = torch.tensor([1.0, 0.0, 0.0, 0.0])
        qpos[:, 7 : 7 + na] = mid
        qpos[1, 7] = hi[0]
        qpos[2, 3:7] = torch.tensor([math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0])  # 90 deg about y
        qvel[4, 6 + 5] = 2.0
        s.reset_worlds(torch.ones(n, dtype=torch.bool), qpos, qvel)
        s.ctrl.copy_(mid.expand(n, -1))
        s.ctrl[4, 5] = mid[5] + 0.1
        env.prev_action.zero_()
        a = torch.zeros(n, na)
        a[3, :4] = 1.0
        no = torch.zeros(n, dtype=torch.bool)
        results = {name: SkillStep(torch.zeros(n), {}, no, no) for name in env._plan_skills}
        outs.append(plan_and_regularisers(env, results, no, a))
    env, r = lh1[0], lh1[0].cfg.reward
    expect = {name: torch.zeros(N) for name in reg_kernel.TERMS}
    expect["joint_limit"][1] = -r.joint_limit * (1.0 - r.joint_limit_frac)
    expect["upright"][2] = -r.upright
    expect["action_rate"][3] = -r.action_rate * 4
    expect["energy"][4] = -r.energy * abs(float(env.kp[5]) * 0.1 - float(env.kd[5]) * 2.0) * 2.0
    for _, _, _, reg, _, _ in outs:
        for name, v in expect.items():
            torch.testing.assert_close(reg[name], v, atol=1e-6, rtol=1e-4, msg=lambda m, name=name: f"{name}: {m}")
    close(outs[0][2], outs[1][2], "reward", rtol=1e-5)
