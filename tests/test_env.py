"""The real HSIEnv on CPU (MuJoCo-Warp's CPU device): shapes, finiteness, stream separation, records,
an rsl_rl PPO iteration through the trainer, held-out layout pools.

Envs are module-scoped (a build costs ~5 s: pool generation + kernel load) with small pools.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco_warp as mjw
import numpy as np
import pytest
import torch
import warp as wp
from conftest import compose_cfg, train_cfg
from rsl_rl.env import VecEnv
from tensordict import TensorDict

import alas.envs
import alas.train
from alas.envs.longhorizon import EPISODE_KEYS
from alas.envs.observations import CRITIC_FIELDS, SELF_FIELDS, env_fields, field_slices
from alas.envs.rotations import yaw_quat
from alas.envs.scene import SLOT_ID

REPO = Path(__file__).resolve().parents[1]
N = 3
SELF = field_slices(SELF_FIELDS)


@pytest.fixture(scope="module")
def env_lh1():
    return alas.envs.make_env(compose_cfg("task=lh1"), N, "cpu", seed=0)


@pytest.fixture(scope="module")
def env_follow():
    return alas.envs.make_env(compose_cfg("task=follow"), N, "cpu", seed=0)


def check_obs(env, obs):
    o = env.cfg.obs
    t = int(o.history)
    d_env = sum(d for _, d in env_fields(int(o.waypoints), int(o.height_grid)))
    assert isinstance(obs, TensorDict)
    assert set(obs.keys()) == {"self", "env", "critic"}
    assert obs["self"].shape == (N, t, 220) == (N, t, sum(d for _, d in SELF_FIELDS))
    assert obs["env"].shape == (N, t, d_env) and d_env == 4 + 2 * 10 + 3 + 6 + 3 + 3 + 3 + 49
    d_crit = 8 if env.cfg.obs.plan_progress else 7  # plan progress k / K: the LH tasks' yaml switches it on
    assert obs["critic"].shape == (N, d_crit) == (N, sum(d for _, d in env.critic_fields))
    assert env.critic_fields[: len(CRITIC_FIELDS)] == CRITIC_FIELDS
    for k in ("self", "env", "critic"):
        assert bool(torch.isfinite(obs[k]).all()), k


@pytest.mark.parametrize("name", ["env_lh1", "env_follow"])
def test_observations_finite_after_reset_and_random_steps(name, request):
    env = request.getfixturevalue(name)
    assert isinstance(env, VecEnv) and env.num_envs == N and env.num_actions == 69
    obs = env.get_observations()
    check_obs(env, obs)
    # after a reset every frame of the window is the current one
    assert torch.equal(obs["self"][:, 0], obs["self"][:, -1])
    # the current frame: pelvis height near standing, root rotation close to upright in the heading frame
    assert bool(((obs["self"][:, -1, 0] > 0.7) & (obs["self"][:, -1, 0] < 1.3)).all())
    g = torch.Generator().manual_seed(0)
    for i in range(10):
        obs, rew, dones, extras = env.step(0.5 * torch.randn(N, 69, generator=g))
        check_obs(env, obs)
        assert rew.shape == (N,) and bool(torch.isfinite(rew).all())
        assert dones.shape == (N,) and dones.dtype == torch.bool
        assert extras["time_outs"].shape == (N,) and extras["time_outs"].dtype == torch.bool
        assert not bool((extras["time_outs"] & ~dones).any())  # a time-out is always a done
        rec = extras["records"]
        assert set(rec) == set(EPISODE_KEYS)
        assert rec["outcome"].shape == (N, env.plan.num_subtasks) and rec["done"].tolist() == dones.tolist()
        assert ("log" in extras) == (i % env.cfg.log_every == 0)  # every log_every-th step logs
        assert all(bool(torch.isfinite(v).all()) for k, v in extras.get("log", {}).items()), extras["log"]
        assert env.episode_length_buf.max().item() <= i + 1
    assert obs["self"].dtype == torch.float32
    assert "/reward/follow_pos" in env.log_buf and "/success/follow" in env.log_buf
    # the window is shifting: not every world's oldest frame equals its newest after 10 steps
    assert not torch.equal(obs["self"][:, 0], obs["self"][:, -1])


def test_skill_one_hot_and_critic(env_follow):
    obs = env_follow.get_observations()
    e = field_slices(env_follow.env_fields)
    assert obs["env"][:, -1, e["skill"]].tolist() == [[1.0, 0, 0, 0]] * N  # follow
    crit = field_slices(CRITIC_FIELDS)
    c = obs["critic"]
    assert bool((c[:, crit["object_friction"]] == 1.0).all())
    assert bool(((c[:, crit["path_progress"]] >= 0) & (c[:, crit["path_progress"]] <= 1)).all())
    assert bool((c[:, crit["episode_time_left"]] <= float(env_follow.cfg.episode_s)).all())
    # a single-skill task keeps the 7-value critic (its checkpoints still load): no plan progress
    assert not env_follow.cfg.obs.plan_progress and env_follow.critic_fields == CRITIC_FIELDS
    assert c.shape == (N, 7)


def test_plan_progress_tells_the_two_follows_of_lh2_apart():
    """LH2 = [follow, carry, follow, sit]: the critic's plan_progress is k / K of each world's current subtask (k
    clamped to K - 1 once the plan is done), over steps with mid-plan resets and for plan states set by hand; the
    first Follow (k = 0) and the second (k = 2) read differently, though their env streams' skill one-hots match."""
    env = alas.envs.make_env(compose_cfg("task=lh2", "task.layout.pool_size=16"), N, "cpu", seed=0)
    assert env.cfg.obs.plan_progress and env.critic_fields[-1] == ("plan_progress", 1)
    pp = field_slices(env.critic_fields)["plan_progress"]
    nk = env.plan.num_subtasks
    assert nk == 4

    def by_hand():
        return (env.state.k.clamp(max=nk - 1).float() / nk)[:, None]

    obs = env.get_observations()
    torch.testing.assert_close(obs["critic"][:, pp], by_hand(), atol=0, rtol=0)
    g = torch.Generator().manual_seed(0)
    for _ in range(5):
        obs, _, _, _ = env.step(0.5 * torch.randn(N, env.num_actions, generator=g))
        torch.testing.assert_close(obs["critic"][:, pp], by_hand(), atol=0, rtol=0)
    env.state.k.copy_(torch.tensor([0, 2, nk]))  # first Follow, second Follow, plan done
    obs = env._observe(torch.zeros(N, dtype=torch.bool))
    assert obs["critic"][:, pp].squeeze(-1).tolist() == [0.0, 0.5, 0.75]
    skill = obs["env"][:, -1, field_slices(env.env_fields)["skill"]]
    assert torch.equal(skill[0], skill[1])  # both Follow: only plan progress tells them apart


def test_waypoints_start_at_the_current_path_target(env_follow):
    """Waypoint i is the path point i x spacing s from now minus the pelvis, in the heading frame (a rotation:
    lengths match); the reference interpolates the stored path points by hand."""
    env = env_follow
    everyone = torch.ones(N, dtype=torch.bool)
    env._reset_worlds(everyone)
    for _ in range(4):
        obs, _, dones, _ = env.step(torch.zeros(N, env.num_actions))
    assert not dones.any()
    sub_t = (env.episode_steps.float() * env.dt - env.sub_t0).tolist()
    path = env.w_path[env._world, 0].numpy()  # (N, P, 2)
    wp = obs["env"][:, -1, field_slices(env.env_fields)["waypoints"]].reshape(N, -1, 2)
    pelvis = env.sim.qpos[:, :2].numpy()
    spacing = float(env.cfg.obs.waypoint_spacing)
    for w in range(N):
        for i in (0, 1, 9):
            f = (sub_t[w] + i * spacing) / env.path_dt
            j = int(f)
            target = path[w, j] + (f - j) * (path[w, j + 1] - path[w, j])
            assert float(wp[w, i].norm()) == pytest.approx(float(((target - pelvis[w]) ** 2).sum() ** 0.5), abs=1e-4)
    assert sub_t[0] > 0 and float(wp[:, 0].norm(dim=-1).max()) < 0.5  # the current target is near the pelvis


def test_self_stream_ignores_moving_objects(env_lh1):
    """Move the box and a mocap furniture piece under each humanoid (qpos / mocap_pos + kinematics):
    the env window changes, the self window stays bitwise identical.

    Done through the env's own observation function ``_observe(refill)`` with ``refill`` = every world,
    so both calls fill the T-frame windows from the current state only.
    """
    env = env_lh1
    s = env.sim
    everyone = torch.ones(N, dtype=torch.bool)
    saved = (s.qpos.clone(), s.mocap_pos.clone())
    try:
        before = env._observe(everyone)
        bq = env.ids.box_qpos
        pelvis = s.qpos[:, :3].clone()
        s.qpos[0, bq : bq + 3] = pelvis[0] + torch.tensor([0.3, 0.0, -0.6])  # box in front of world 0's pelvis
        m = int(env.ids.slot_mocap[SLOT_ID["platform"]])
        s.mocap_pos[1:, m] = torch.cat([pelvis[1:, :2] + torch.tensor([0.0, 0.4]), torch.zeros(N - 1, 1)], -1)
        with wp.ScopedDevice(s.wp_device):
            mjw.kinematics(s.m, s.d)
        after = env._observe(everyone)
        assert torch.equal(before["self"], after["self"])
        e = field_slices(env.env_fields)
        hm = e["height_map"]
        for w in range(N):
            assert not torch.equal(before["env"][w, :, hm], after["env"][w, :, hm]), w
            # something now rises above the floor in the height map
            assert (after["env"][w, -1, hm] - before["env"][w, -1, hm]).max().item() > 0.05, w
    finally:
        s.qpos.copy_(saved[0]), s.mocap_pos.copy_(saved[1])
        with wp.ScopedDevice(s.wp_device):
            mjw.kinematics(s.m, s.d)
        env._obs = env._observe(everyone)


def _set_root(env, yaw, ang_local):
    """Every world standing at its current xy with heading ``yaw`` and local angular velocity ``ang_local``."""
    s = env.sim
    everyone = torch.ones(N, dtype=torch.bool)
    qpos, qvel = s.qpos.clone(), torch.zeros_like(s.qvel)
    qpos[:, 3:7] = yaw_quat(torch.full((N,), yaw))
    qpos[:, 7:76] = env.stand_q
    qvel[:, 3:6] = torch.tensor(ang_local)
    s.reset_worlds(everyone, qpos, qvel)
    return env._observe(everyone)


def test_root_linear_velocity_is_in_the_heading_frame(env_follow):
    env = env_follow
    s = env.sim
    everyone = torch.ones(N, dtype=torch.bool)
    saved = (s.qpos.clone(), s.qvel.clone())
    try:
        qpos, qvel = s.qpos.clone(), torch.zeros_like(s.qvel)
        qpos[:, 3:7] = yaw_quat(torch.full((N,), math.pi / 2))
        qvel[:, 0:3] = torch.tensor([0.0, 1.0, 0.0])  # world +y = the heading's forward
        s.reset_worlds(everyone, qpos, qvel)
        obs = env._observe(everyone)
        torch.testing.assert_close(
            obs["self"][:, -1, SELF["root_linvel"]], torch.tensor([[1.0, 0.0, 0.0]] * N), atol=1e-5, rtol=0
        )
        # root_rot: yaw-only rotation is the identity relative to the heading
        torch.testing.assert_close(
            obs["self"][:, -1, SELF["root_rot"]], torch.tensor([[1.0, 0, 0, 0, 1.0, 0]] * N), atol=1e-5, rtol=0
        )
    finally:
        s.reset_worlds(everyone, saved[0], saved[1])
        env._obs = env._observe(everyone)


def test_root_angular_velocity_is_in_the_heading_frame(env_follow):
    """Heading 90 deg, rolling about the body's x axis (= world +y): heading-frame angvel is (1, 0, 0)."""
    env = env_follow
    s = env.sim
    everyone = torch.ones(N, dtype=torch.bool)
    saved = (s.qpos.clone(), s.qvel.clone())
    try:
        obs = _set_root(env, math.pi / 2, [1.0, 0.0, 0.0])
        torch.testing.assert_close(
            obs["self"][:, -1, SELF["root_angvel"]], torch.tensor([[1.0, 0.0, 0.0]] * N), atol=1e-5, rtol=0
        )
    finally:
        s.reset_worlds(everyone, saved[0], saved[1])
        env._obs = env._observe(everyone)


def test_held_out_pool_and_trials(env_follow):
    ho = alas.envs.make_env(compose_cfg("task=follow"), N, "cpu", seed=0, held_out=True)
    L = len(ho.pool)
    assert L == len(env_follow.pool) == 16
    assert ho.pool.seed != env_follow.pool.seed
    for name in ("slot_pos", "start_xy", "path"):
        assert not torch.equal(torch.as_tensor(getattr(ho.pool, name)), torch.as_tensor(getattr(env_follow.pool, name)))
    torch.testing.assert_close(ho.layouts.slot_pos, torch.as_tensor(ho.pool.slot_pos))
    # trials: world w runs trials w, w + N, w + 2N, ...; trial t uses layout perm[t % L] at rotation (t // L) % 4,
    # perm a fixed shuffle of the difficulty-sorted pool: the first trials are not its easiest layouts
    perm = ho.layouts.trial_layout
    assert sorted(perm.tolist()) == list(range(L)) and perm.tolist() != list(range(L))
    assert ho.trial.tolist() == [0, 1, 2] and ho.layout.tolist() == perm[:3].tolist()
    one = torch.tensor([False, True, False])
    for j in range(1, 6):
        ho._reset_worlds(one)
        assert ho.trial.tolist() == [0, 1 + j * N, 2], j
        assert ho.layout.tolist() == [perm[0], perm[(1 + j * N) % L], perm[2]]
        assert ho.current_subtask.tolist() == [0, 0, 0]
    assert ho.trial[1].item() == 16 and ho.layout[1].item() == perm[0]
    assert ho.rot.tolist() == pytest.approx([0.0, math.pi / 2, 0.0])
    # layout perm[0] rotated by a quarter turn: the world's start and furniture are the pool's, rotated
    l0 = int(perm[0])
    start = torch.as_tensor(ho.pool.start_xy[l0, 0])
    torch.testing.assert_close(ho.sim.qpos[1, :2], torch.stack([-start[1], start[0]]), atol=1e-4, rtol=0)
    sp = torch.as_tensor(ho.pool.slot_pos[l0])
    placed = sp[:, 0] < 20
    torch.testing.assert_close(ho.w_slot_pos[1, placed, :2], torch.stack([-sp[placed, 1], sp[placed, 0]], -1))
    torch.testing.assert_close(ho.w_slot_pos[0], ho.layouts.slot_pos[l0])
    # the rotated furniture is where the simulator's mocap bodies are
    torch.testing.assert_close(ho.sim.mocap_pos[1], ho.w_slot_pos[1, 1:])


def test_rsl_rl_ppo_iteration_on_the_real_env(tmp_path):
    cfg = train_cfg(tmp_path, "num_envs=2", "max_iterations=1", "task.layout.pool_size=16", "algo.num_steps_per_env=8")
    summary = alas.train.train(cfg)
    assert summary["iteration"] == 1
    ck = tmp_path / "model_1.pt"
    assert ck.is_file() and ck.stat().st_size > 0
    from alas.algos.checkpoint import load_checkpoint

    state = load_checkpoint(ck)
    assert state["iteration"] == 1 and state["config"]["task"]["name"] == "follow"
    for v in state["actor_state_dict"].values():
        assert bool(torch.isfinite(v).all())
    # the curriculum and the success EMA survive a resume
    assert state["env"]["state"]["curriculum"].item() == pytest.approx(0.3)
    state["env"]["state"]["curriculum"].fill_(0.8)
    state["env"]["state"]["success_ema"].fill_(0.6)
    from alas.algos.checkpoint import save_checkpoint

    save_checkpoint(tmp_path / "edited.pt", state)
    alas.train.train(
        train_cfg(
            tmp_path / "resumed",
            "num_envs=2",
            "max_iterations=2",
            "task.layout.pool_size=16",
            "algo.num_steps_per_env=8",
            f"resume={tmp_path / 'edited.pt'}",
        )
    )
    resumed = load_checkpoint(tmp_path / "resumed" / "model_2.pt")["env"]["state"]
    assert resumed["curriculum"].item() >= 0.8  # the cap only grows; 0.6 > success_up lets it
    assert resumed["success_ema"][0].item() > 0.3  # EMA steps from 0.6 (at most 0.05 each), not from 0


def test_contact_flags_from_hand_built_rows(env_lh1):
    """ContactClassifier on pooled contact rows of the real scene model (rows >= nacon are ignored)."""
    env = env_lh1
    m = env.mj_model

    def geom_of(body):
        bid = m.body(body).id
        return int(next(g for g in range(m.ngeom) if m.geom_bodyid[g] == bid))

    floor, wall = int(env.ids.floor_geom), int(env.ids.wall_geoms[0])
    box = int(env.ids.slot_geom_start[SLOT_ID["box"]])
    plat = int(env.ids.slot_geom_start[SLOT_ID["platform"]])
    chair = int(env.ids.slot_geom_start[SLOT_ID["chair"]])
    rows = [
        (0, geom_of("Pelvis"), floor),  # world 0: pelvis on the floor = fall
        (1, geom_of("L_Ankle"), plat),  # world 1: both feet on the platform, pelvis on the chair
        (1, plat, geom_of("R_Toe")),
        (1, geom_of("Pelvis"), chair),
        (1, geom_of("L_Hand"), wall),  #          a hand on the wall is allowed
        (1, geom_of("L_Elbow"), chair),  #          a forearm on an armrest and the back against the
        (1, chair, geom_of("Spine")),  #          backrest are how people sit
        (2, box, floor),  # world 2: box on the floor held by both hands, a hand on the floor
        (2, geom_of("L_Hand"), box),  #          (picking a small box up from it): no fall
        (2, box, geom_of("R_Wrist")),
        (2, geom_of("R_Hand"), floor),
        (0, geom_of("Head"), wall),  # beyond nacon: ignored
    ]
    nacon = torch.tensor([len(rows) - 1], dtype=torch.int32)
    world = torch.tensor([r[0] for r in rows], dtype=torch.int32)
    geom = torch.tensor([[r[1], r[2]] for r in rows], dtype=torch.int32)
    fl = env.contacts(geom, world, nacon, N)
    assert fl.fall.tolist() == [True, False, False]
    assert fl.hand_box.tolist() == [[False, False], [False, False], [True, True]]
    p, c = SLOT_ID["platform"], SLOT_ID["chair"]
    assert fl.foot_slot[1, :, p].tolist() == [True, True] and int(fl.foot_slot.sum()) == 2
    assert fl.box_support.tolist() == [False, False, True]
    assert fl.body_slot[1].nonzero().flatten().tolist() == sorted([p, c])
    assert fl.body_slot[2].nonzero().flatten().tolist() == [SLOT_ID["box"]]
    # bodies other than the feet: the pelvis, a forearm and the back on the chair, the hands on the box
    assert [r.nonzero().flatten().tolist() for r in fl.nonfoot_slot] == [[], [c], [SLOT_ID["box"]]]
    # what a seated person does not rest on furniture, and the resting bodies on the floor, are falls
    rows = [(0, geom_of("Head"), chair), (1, geom_of("L_Elbow"), floor), (2, geom_of("Torso"), floor)]
    fl = env.contacts(
        torch.tensor([[r[1], r[2]] for r in rows], dtype=torch.int32),
        torch.tensor([r[0] for r in rows], dtype=torch.int32),
        torch.tensor([3], dtype=torch.int32),
        N,
    )
    assert fl.fall.tolist() == [True, True, True]
    # the same rows with nacon = 0: nothing
    fl0 = env.contacts(geom, world, torch.tensor([0], dtype=torch.int32), N)
    assert not fl0.fall.any() and not fl0.box_support.any() and not fl0.body_slot.any()


def test_random_initial_episode_lengths_do_not_shift_the_plan_clock(env_follow):
    """rsl_rl's init_at_random_ep_len randomises episode_length_buf; path time must still start at 0."""
    env = env_follow
    everyone = torch.ones(N, dtype=torch.bool)
    env._reset_worlds(everyone)
    env.episode_length_buf[:] = torch.tensor([0, 150, 300])[:N]
    _, _, dones, _ = env.step(torch.zeros(N, env.num_actions))
    assert env.episode_steps.tolist() == [1] * N
    assert not dones.any()  # a shifted clock would put the path target metres ahead: deviation > 1 m ends it


def _c_model_of_world(env, w: int):
    """MuJoCo C model of world ``w``: its per-world geom sizes and box mass/inertia, constants from mj_setConst."""
    import copy

    import mujoco

    m = copy.deepcopy(env.mj_model)
    for f in ("geom_size", "geom_pos", "geom_aabb", "geom_rbound", "body_mass", "body_inertia"):
        v = env.sim.model_field(f)[w].numpy()
        getattr(m, f)[...] = v.reshape(getattr(m, f).shape)
    d = mujoco.MjData(m)
    mujoco.mj_setConst(m, d)
    return m, d


@pytest.fixture(scope="module")
def env_carry():
    return alas.envs.make_env(compose_cfg("task=carry"), 4, "cpu", seed=3)


def test_box_mass_constants_match_mj_setconst(env_carry):
    """Every constant MuJoCo derives from the per-world box mass/inertia is the box's own (mj_setConst's)."""
    env = env_carry
    b = env.sizer.box_body
    masses = env.sim.model_field("body_mass")[:, b]
    assert (masses - 6.4).abs().min() > 0.1  # every world's box differs from the compiled reference box
    for w in range(env.num_envs):
        m, _ = _c_model_of_world(env, w)
        for f in ("body_subtreemass", "body_invweight0", "dof_invweight0"):
            torch.testing.assert_close(
                env.sim.model_field(f)[w].double(),
                torch.as_tensor(getattr(m, f)),
                rtol=1e-5,
                atol=1e-6,
                msg=lambda e: f"world {w} {f}: {e}",
            )


def test_box_in_free_flight_matches_the_c_engine(env_carry):
    """A spinning box thrown clear of everything keeps the C engine's angular velocity for 0.5 s (energy-conserving
    free rotation). With the compiled reference box's body_subtreemass, mujoco_warp's |omega| grew 14 -> 40 rad/s."""
    import mujoco

    env = env_carry
    s, bp, bv = env.sim, env.ids.box_qpos, env.ids.box_qvel
    env._reset_worlds(torch.ones(env.num_envs, dtype=torch.bool))
    s.qpos[:, bp + 2] = 4.0  # 4 m up: 0.5 s of falling ends 2.8 m up, above the humanoid
    s.qvel[:, bv : bv + 3] = 0.0
    s.qvel[:, bv + 3 : bv + 6] = torch.tensor([10.0, -8.0, 6.0])
    start_q, start_v = s.qpos.clone(), s.qvel.clone()
    steps = round(0.5 / s.cfg.timestep)
    for _ in range(steps):
        mjw.step(s.m, s.d)
    for w in range(env.num_envs):
        m, d = _c_model_of_world(env, w)
        d.qpos[:], d.qvel[:] = start_q[w].numpy(), start_v[w].numpy()
        d.mocap_pos[:], d.mocap_quat[:] = s.mocap_pos[w].numpy(), s.mocap_quat[w].numpy()
        d.ctrl[:] = s.ctrl[w].numpy()
        for _ in range(steps):
            mujoco.mj_step(m, d)
        torch.testing.assert_close(
            s.qvel[w, bv : bv + 6].double(), torch.as_tensor(d.qvel[bv : bv + 6]), rtol=0.0, atol=0.05
        )


def carry_phases(approach=0.0, at_box=0.0, held=0.0, at_target=0.0, reach=0.0, put_down=0.0) -> list[str]:
    """Overrides of ``task.reset.carry_phases``."""
    weights = dict(approach=approach, at_box=at_box, held=held, at_target=at_target, reach=reach, put_down=put_down)
    return [f"task.reset.carry_phases.{k}={v}" for k, v in weights.items()]


def test_carry_can_start_with_the_box_in_the_hands():
    """carry_phases held=1: the box sits between the hands, off every support, already counted as grasped."""
    env = alas.envs.make_env(compose_cfg("task=carry", *carry_phases(held=1.0)), N, "cpu", seed=0)
    s, m = env.sim, env.mj_model
    assert env.held_start.all() and env.trackers["grasped"].all()
    box = s.qpos[:, env.ids.box_qpos : env.ids.box_qpos + 3]
    gl, gr = m.geom("L_Hand_geom").id, m.geom("R_Hand_geom").id
    torch.testing.assert_close(box, 0.5 * (s.geom_xpos[:, gl] + s.geom_xpos[:, gr]))
    assert (box[:, 2] > env.w_slot_dims[:, 0, 2] / 2 + 0.3).all()  # lifted well off the floor
    # the box's resting height is the reference for "lifted", so the held box counts as lifted
    assert (box[:, 2] - env.box_start[:, 2] > env.cfg.skills.carry.lift).all()
    kind = env.layouts.box_kind[env.layout]
    from alas.envs.layouts import BOX_SIDES

    sides = torch.as_tensor(BOX_SIDES, dtype=torch.float32)
    assert torch.equal(kind, torch.cdist(env.w_slot_dims[:, 0], sides).argmin(-1))
    hold = (env.carry_start.hold_q[kind] - env.stand_q) / env.action_map.scale  # actions whose PD targets hold
    gl, gr = m.geom("L_Hand_geom").id, m.geom("R_Hand_geom").id
    episode0 = env.episode.clone()
    for t in range(30):  # 1 s holding the pose: the grasp holds (the arms sag a little without a policy)
        env.step(hold)
        if t == 0:  # the start spot was chosen clear of the furniture (here: the box's pedestal)
            assert not env._last_flags.body_slot[:, 1:].any()
        kept = env.episode == episode0  # worlds whose episode has not ended
        assert not (env._last_flags.box_support & kept).any()
    hands_z = 0.5 * (s.geom_xpos[:, gl, 2] + s.geom_xpos[:, gr, 2])
    assert kept.any()
    assert ((box[:, 2] - hands_z).abs()[kept] < 0.08).all()  # the 0.6 m, 15 kg box slides 6 cm in that second
    plain = alas.envs.make_env(compose_cfg("task=carry", *carry_phases(approach=1.0)), N, "cpu", seed=0)
    assert not plain.held_start.any() and not plain.trackers["grasped"].any()
    # held-out trials (evaluation) start every carry with the box on its support, whatever the training phases
    held_out = alas.envs.make_env(compose_cfg("task=carry", *carry_phases(held=1.0)), N, "cpu", seed=0, held_out=True)
    assert not held_out.held_start.any() and not held_out.trackers["grasped"].any()


def test_carry_reach_starts_put_the_hands_around_the_box():
    """reach: where the reach table has a pose for the box's height and width, the humanoid faces the box along its
    x axis with the two hand geoms (MuJoCo's C engine on the start state) just off its y faces around its centre,
    the box where the layout put it and not held; the other worlds start at the box with their arms hanging (or at
    the layout's start where that spot is blocked as well)."""
    import mujoco

    from alas.envs.grasp import box_surface_distance

    n, pool = 32, ("task.layout.pool_size=64", "task.curriculum_start=1.0")  # boxes of every height
    fresh = alas.envs.make_env(compose_cfg("task=carry", *pool, *carry_phases(approach=1.0)), n, "cpu", seed=0)
    env = alas.envs.make_env(compose_cfg("task=carry", *pool, *carry_phases(reach=1.0)), n, "cpu", seed=0)
    b = env.ids.box_qpos
    box, box_quat = env.sim.qpos[:, b : b + 3], env.sim.qpos[:, b + 3 : b + 7]
    torch.testing.assert_close(box, fresh.sim.qpos[:, b : b + 3])
    assert not env.held_start.any() and not env.trackers["grasped"].any()
    m, d = env.mj_model, mujoco.MjData(env.mj_model)
    hand_geoms = [m.geom("L_Hand_geom").id, m.geom("R_Hand_geom").id]
    arms = (env.sim.qpos[:, 7 : 7 + 69] - fresh.sim.qpos[:, 7 : 7 + 69]).abs().amax(-1) > 0.2  # posed, not noise
    assert 4 <= int(arms.sum()) < n  # both kinds of world occur
    for w in range(n):
        dist = torch.linalg.norm(box[w, :2] - env.sim.qpos[w, :2])
        if not arms[w]:  # the at-box fallback, or the layout's start where that spot is blocked too
            at_start = torch.allclose(env.sim.qpos[w, :2], fresh.sim.qpos[w, :2])
            assert at_start or 0.45 - 1e-5 <= dist <= 0.6 + 1e-5, w
            continue
        d.qpos[:] = env.sim.qpos[w].double().numpy()
        mujoco.mj_kinematics(m, d)
        hands = torch.tensor(d.geom_xpos[hand_geoms], dtype=torch.float32)  # (2, 3)
        mid = hands.mean(0)
        assert torch.linalg.norm(mid[:2] - box[w, :2]) < 0.04, w
        assert abs(float(mid[2] - box[w, 2])) < 0.06, w  # table rows are 5 cm apart
        half = env.box_half[w]
        gap = box_surface_distance(hands[None], box[w : w + 1], box_quat[w : w + 1], half[None])[0]  # (2,)
        assert (gap > 0.0).all() and (gap < 0.08).all(), (w, gap)  # off the box, next to it


def test_put_down_starts_hold_the_box_over_its_target_above_the_weld_release():
    """put_down (weld grasp): the box over the target, half the success radius short of it on the line from the box's
    start, 0.05-0.35 m above its resting height there plus the release height, the hand geoms at its two y faces
    (MuJoCo's C kinematics), welded and counted as grasped; holding the pose keeps it off every support until the
    sagging arms bring it within the release height. Starts the reach table has no pose
    for, or whose spot is blocked, stand 80-95 % of the way instead (at_target), and with the physical grasp every
    start does; a start whose spot is blocked for that too is the layout's own (approach)."""
    import mujoco

    n = 64  # a destination platform often reaches under the humanoid's feet: those start at_target
    pool = ("task.layout.pool_size=64", "task.curriculum_start=1.0", "task.layout.carry_raised=1")
    weld = ("task.skills.carry.grasp=weld",)
    env = alas.envs.make_env(compose_cfg("task=carry", *pool, *weld, *carry_phases(put_down=1.0)), n, "cpu", seed=0)
    b, release, tol = env.ids.box_qpos, float(env.cfg.skills.carry.weld_release), float(env.cfg.skills.carry.tol)
    box, goal = env.sim.qpos[:, b : b + 3].clone(), env.w_target_pos[:, 0]
    fresh = alas.envs.make_env(compose_cfg("task=carry", *pool, *weld, *carry_phases(approach=1.0)), n, "cpu", seed=0)
    origin = fresh.sim.qpos[:, b : b + 2]  # where the layout put the box
    route = (goal[:, :2] - origin) / torch.linalg.norm(goal[:, :2] - origin, dim=-1, keepdim=True)
    over = torch.linalg.norm(box[:, :2] - (goal[:, :2] - 0.5 * tol * route), dim=-1) < 1e-4
    held = env.held_start
    assert torch.equal(env.trackers["grasped"], held) and held[over].all()
    assert 3 <= int(over.sum()) < int(held.sum())  # both kinds of held start occur
    lift = box[over, 2] - goal[over, 2]
    assert ((lift >= release + 0.05 - 1e-4) & (lift <= release + 0.35 + 1e-4)).all(), lift
    assert env.grasp.engaged[over].all()
    m, d = env.mj_model, mujoco.MjData(env.mj_model)
    hand_geoms = [m.geom("L_Hand_geom").id, m.geom("R_Hand_geom").id]
    for w in over.nonzero()[:, 0].tolist():
        d.qpos[:] = env.sim.qpos[w].double().numpy()
        mujoco.mj_kinematics(m, d)
        mid = torch.tensor(d.geom_xpos[hand_geoms], dtype=torch.float32).mean(0)
        assert torch.linalg.norm(mid[:2] - box[w, :2]) < 0.04, w
        assert abs(float(mid[2] - box[w, 2])) < 0.06, w  # table rows are 5 cm apart
    frac = torch.linalg.norm(box[:, :2] - origin, dim=-1) / torch.linalg.norm(goal[:, :2] - origin, dim=-1)
    near = held & ~over
    assert ((frac[near] >= 0.8 - 1e-4) & (frac[near] <= 0.95 + 1e-4)).all()
    torch.testing.assert_close(box[~held, :2], origin[~held])
    pose = (env.sim.qpos[:, 7 : 7 + 69] - env.resets.stand_q) / env.action_map.scale  # actions that hold the pose
    episode0 = env.episode.clone()
    for _ in range(10):  # the arms sag under the box: a weld let go was lowered into weld_release by them
        env.step(pose)
        kept = (env.episode == episode0) & over
        welded = env.grasp.engaged
        assert not (env._last_flags.box_support & kept & welded).any()  # welded: still off its support
        lift = env.sim.qpos[:, b + 2] - goal[:, 2]
        assert (lift[kept & ~welded] <= release + 0.03).all()  # let go only near its rest (one step's sag above)
    assert (kept & welded).any()
    physical = alas.envs.make_env(compose_cfg("task=carry", *pool, *carry_phases(put_down=1.0)), n, "cpu", seed=0)
    to_goal = torch.linalg.norm(physical.sim.qpos[:, b : b + 2] - physical.w_target_pos[:, 0, :2], dim=-1)
    assert physical.held_start.sum() >= held.sum() - 2 and (to_goal > 1e-3).all()


def test_carry_starts_at_the_box_and_next_to_the_target():
    """at_box: standing 0.45-0.6 m before the box (on the line from the layout's start), facing it, the box where the
    layout put it, no grasp. at_target: the box in the hands, 80-95 % of the way from the box's spot to the target."""
    from alas.envs.rotations import mat_heading, quat_to_mat

    fresh = alas.envs.make_env(compose_cfg("task=carry", *carry_phases(approach=1.0)), N, "cpu", seed=0)
    near = alas.envs.make_env(compose_cfg("task=carry", *carry_phases(at_box=1.0)), N, "cpu", seed=0)
    b = near.ids.box_qpos
    box = near.sim.qpos[:, b : b + 3]
    torch.testing.assert_close(box, fresh.sim.qpos[:, b : b + 3])  # the box is where the layout put it
    to_box = box[:, :2] - near.sim.qpos[:, :2]
    dist = torch.linalg.norm(to_box, dim=-1)
    assert ((dist >= 0.45 - 1e-5) & (dist <= 0.6 + 1e-5)).all()
    heading = mat_heading(quat_to_mat(near.sim.qpos[:, 3:7]))
    facing = torch.atan2(to_box[:, 1], to_box[:, 0])
    err = torch.remainder(heading - facing + math.pi, 2 * math.pi) - math.pi
    assert (err.abs() < 0.25).all()  # yaw faces the box (the joint noise tilts the pelvis a little)
    # on the line from the layout's start towards the box
    start = fresh.sim.qpos[:, :2]
    d0 = box[:, :2] - start
    cross = d0[:, 0] * to_box[:, 1] - d0[:, 1] * to_box[:, 0]
    assert (cross.abs() / torch.linalg.norm(d0, dim=-1) < 1e-3).all()
    assert not near.held_start.any() and not near.trackers["grasped"].any()
    end = alas.envs.make_env(compose_cfg("task=carry", *carry_phases(at_target=1.0)), N, "cpu", seed=0)
    assert end.held_start.all() and end.trackers["grasped"].all()
    origin = fresh.sim.qpos[:, b : b + 2]
    goal = end.w_target_pos[:, 0, :2]
    frac = torch.linalg.norm(end.sim.qpos[:, b : b + 2] - origin, dim=-1) / torch.linalg.norm(goal - origin, dim=-1)
    assert ((frac >= 0.8 - 1e-4) & (frac <= 0.95 + 1e-4)).all()


@pytest.mark.parametrize("task", ["carry", "sit"])
def test_surviving_a_fresh_start_pays_under_exploration_noise(task):
    """Standing still with the initial policy's Gaussian noise (std ``model.init_std``) at a fresh start must earn
    > 0 per step, else ending the episode by falling is the best return (with ``reward.alive=0
    reward.action_rate=0.005`` this mean is -0.11 for carry and -0.15 for sit)."""
    cfg = compose_cfg(f"task={task}", *carry_phases(approach=1.0))
    n = 8
    env = alas.envs.make_env(cfg, n, "cpu", seed=0)
    g = torch.Generator().manual_seed(0)
    rewards = []
    for _ in range(20):
        _, r, _, _ = env.step(float(cfg.model.init_std) * torch.randn(n, env.num_actions, generator=g))
        rewards.append(r)
    assert torch.stack(rewards).mean() > 0.05


def test_env_stream_object_fields_in_the_heading_frame():
    """Carry: pelvis facing +y, box 1 m along +x with yaw 0 -> box at (0, -1) to the right, its x axis pointing
    right."""
    env = alas.envs.make_env(compose_cfg("task=carry", *carry_phases(approach=1.0)), N, "cpu", seed=0)
    s = env.sim
    everyone = torch.ones(N, dtype=torch.bool)
    q = s.qpos.clone()
    q[:, 0:3] = torch.tensor([0.0, 0.0, 0.96])
    q[:, 3:7] = yaw_quat(torch.full((N,), math.pi / 2))
    b = env.ids.box_qpos
    q[:, b : b + 3] = torch.tensor([1.0, 0.0, 0.96 + 0.3])
    q[:, b + 3 : b + 7] = torch.tensor([1.0, 0.0, 0.0, 0.0])
    qv = torch.zeros_like(s.qvel)
    qv[:, env.ids.box_qvel : env.ids.box_qvel + 3] = torch.tensor([0.5, 0.0, 0.0])  # box moving along +x
    s.reset_worlds(everyone, q, qv)
    e = field_slices(env_fields(env.num_wp, env.grid))
    cur = env._observe(everyone)["env"][:, -1]
    torch.testing.assert_close(cur[:, e["object_pos"]], torch.tensor([[0.0, -1.0, 0.3]] * N), atol=1e-5, rtol=0)
    torch.testing.assert_close(
        cur[:, e["object_rot"]], torch.tensor([[0.0, -1.0, 0.0, 1.0, 0.0, 0.0]] * N), atol=1e-5, rtol=0
    )
    torch.testing.assert_close(cur[:, e["object_vel"]], torch.tensor([[0.0, -0.5, 0.0]] * N), atol=1e-5, rtol=0)
    torch.testing.assert_close(cur[:, e["object_size"]], env.box_half)
    assert torch.equal(cur[:, e["skill"]], torch.tensor([[0.0, 1.0, 0.0, 0.0]] * N))  # carry one-hot


_SYNCING_OPS = (
    "item",
    "_local_scalar_dense",
    "nonzero",
    "masked_select",
    "unique",
    "is_nonzero",
    "equal",
    "allclose",
    "repeat_interleave",
)


class _SyncRecorder:
    """Dispatch mode recording ops whose result lives on the host or whose output size depends on data: on a GPU
    each one waits for the device (``.item()``, ``int(t)``, ``bool(t)``, ``nonzero`` ...). CPU-visible proxy for
    the GPU benchmark's sync report."""

    def __enter__(self):
        from torch.utils._python_dispatch import TorchDispatchMode

        found = self.found = []

        class Mode(TorchDispatchMode):
            def __torch_dispatch__(self, func, types, args=(), kwargs=None):
                if func.__name__.split(".")[0] in _SYNCING_OPS:
                    import traceback

                    stack = traceback.extract_stack()
                    site = next(
                        (
                            f"{f.filename}:{f.lineno} in {f.name}"
                            for f in reversed(stack)
                            if "/alas/" in f.filename or "/rsl_rl/" in f.filename
                        ),
                        "?",
                    )
                    via = " via torch.optim" if any("/torch/optim/" in f.filename for f in stack) else ""
                    found.append(f"{func.__name__} at {site}{via}")
                return func(*args, **(kwargs or {}))

        self._mode = Mode()
        self._mode.__enter__()
        return self

    def __exit__(self, *exc):
        self._mode.__exit__(*exc)


WELD = ("task.skills.carry.grasp=weld", *carry_phases(approach=0.5, held=0.5))  # welds switching on and off


@pytest.mark.parametrize(
    "task,model,extra", [("follow", "mlp", ()), ("lh1", "mlp", ()), ("follow", "alas", ()), ("carry", "mlp", WELD)]
)
def test_training_step_has_no_host_syncing_ops(tmp_path, task, model, extra):
    """A rollout step of training (policy act, env step with resets, PPO storage, logger) never needs a value on
    the host: a sync per step would serialise the CPU and the GPU. Carry runs with the weld grasp."""
    cfg = train_cfg(tmp_path, f"task={task}", f"model={model}", "num_envs=4", "task.layout.pool_size=16", *extra)
    env = alas.envs.make_env(cfg, 4, "cpu", seed=0)
    runner = alas.train.make_runner(cfg, env, log_dir=str(tmp_path), device="cpu")
    runner.logger.init_logging_writer()
    runner.alg.train_mode()
    obs = env.get_observations()
    with torch.inference_mode():
        for t in range(6):
            if t == 3:
                env.episode_length_buf[:2] = env.max_episode_length  # time-outs: two worlds reset next step
            with _SyncRecorder() as rec:
                actions = runner.alg.act(obs)
                obs, rewards, dones, extras = env.step(actions)
                runner.alg.process_env_step(obs, rewards, dones, extras)
                runner.logger.process_env_step(rewards, dones, extras, None)
            assert rec.found == [], rec.found
    assert dones.any() or env.episode.max() > 1  # resets really happened inside the recorded steps
    runner.logger.close()


@pytest.mark.parametrize("k", [2, 3])
def test_placed_box_starts_clear_of_the_platform(k):
    """LH1 started inside climb / sit: the box lies where the carry put it, turned as its destination was
    checked, so it does not intersect the platform (with its start yaw it would, up to 16 cm deep). The torch path:
    its ``plan.sample_start`` is the hook that picks the subtask (the reset kernel draws it itself; its starts equal
    these, tests/test_env_kernels.py)."""
    n = 32
    env = alas.envs.make_env(compose_cfg("task=lh1", "sim.env_kernels=false"), n, "cpu", seed=0)
    env.plan.sample_start = lambda u, w: torch.full_like(u, k, dtype=torch.long)
    everyone = torch.ones(n, dtype=torch.bool)
    env._reset_worlds(everyone)
    torch.testing.assert_close(
        env.sim.qpos[:, env.ids.box_qpos + 3 : env.ids.box_qpos + 7],
        yaw_quat(env.layouts.box_yaw[env.layout, k] + env.rot),
    )
    env.step(torch.zeros(n, env.num_actions))
    s = env.sim
    rows = slice(0, int(s.nacon[0]))
    box_g = int(env.ids.slot_geom_start[SLOT_ID["box"]])
    g, d = s.contact_geom[rows], s.contact_dist[rows]
    box_rows = (g == box_g).any(1)
    assert box_rows.any()  # the box rests on the floor
    assert d[box_rows].min() > -0.01


FOLLOW_TEACHER = ("algo.teacher.path=data/checkpoints/follow_mlp/policy_inference.pt",)


@pytest.mark.parametrize("model,extra", [("mlp", ()), ("alas", ()), ("alas", FOLLOW_TEACHER)])
def test_ppo_update_syncs_with_the_host_once(tmp_path, model, extra):
    """The update's mini-batches wait for the device only where rsl_rl's adaptive schedule decides the learning rate
    from the KL (a Python float); loss sums stay on the device and come back in one transfer at the end. (torch's
    CPU Adam reads its step counts with .item(); on CUDA they stay on the host.) The teacher's term adds none."""
    cfg = train_cfg(
        tmp_path,
        "task=follow",
        f"model={model}",
        "num_envs=4",
        "task.layout.pool_size=16",
        "algo.num_steps_per_env=4",
        *(o.replace("=data/", f"={REPO}/data/") for o in extra),
    )
    env = alas.envs.make_env(cfg, 4, "cpu", seed=0)
    runner = alas.train.make_runner(cfg, env, log_dir=None, device="cpu")
    runner.alg.train_mode()
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(4):
            obs, rewards, dones, extras = env.step(runner.alg.act(obs))
            runner.alg.process_env_step(obs, rewards, dones, extras)
        runner.alg.compute_returns(obs)
    runner.before_update(0)
    with _SyncRecorder() as rec:
        losses = runner.alg.update()
    rest = [f for f in rec.found if "via torch.optim" not in f and "in _adapt_learning_rate" not in f]
    assert len(rest) <= 1, rest
    assert losses and all(isinstance(v, float) for v in losses.values())


def first_attempts(env, action: torch.Tensor, steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Step ``env`` with a fixed ``action`` (N, A) for ``steps`` steps; per world (N,) bool: whether its first attempt
    ended as a plan success, and whether it ended as a fall (later attempts after the auto-reset are ignored)."""
    n = env.num_envs
    ended = torch.zeros(n, dtype=torch.bool)
    success, fall = torch.zeros(n, dtype=torch.bool), torch.zeros(n, dtype=torch.bool)
    for _ in range(steps):
        _, _, dones, extras = env.step(action)
        first, rec = dones & ~ended, extras["records"]
        success |= first & (rec["outcome"][:, 0] >= 1)
        fall |= first & rec["fall"]
        ended |= dones
    return success, fall


@pytest.mark.slow
def test_a_seated_pose_on_a_chair_passes_the_sit_test():
    """Hand-built: the humanoid placed on the sit target in a seated pose (hips and knees at 85 deg, arms at its
    sides, on the armrests of an armchair) and held there by its PD targets sits: on chairs and armchairs the Sit
    test succeeds after its hold time and no fall is flagged (forearms may rest on armrests). Sofas
    (0.9 m deep: this fixed pose perches on the front edge, too high for the band): no fall either."""
    from alas.envs.humanoid import JOINT_NAMES

    n = 24
    env = alas.envs.make_env(compose_cfg("task=sit", "task.layout.pool_size=64"), n, "cpu", seed=0)
    s, w = env.sim, torch.arange(n)
    slot = env.w_target_slot[w, 0]
    target = env.w_target_pos[w, 0]
    default = torch.as_tensor(env.action_map.default, dtype=torch.float32)
    pose = default.clone()
    for side in "LR":
        pose[JOINT_NAMES.index(f"{side}_Hip_y")] = math.radians(-85.0)
        pose[JOINT_NAMES.index(f"{side}_Knee_y")] = math.radians(85.0)
    qpos = s.qpos.clone()
    qpos[:, 0:2], qpos[:, 2] = target[:, :2], target[:, 2] + 0.12
    qpos[:, 3:7] = yaw_quat(env.w_slot_yaw[w, slot])  # facing the way the seat faces
    qpos[:, 7 : 7 + env.num_actions] = pose
    everyone = torch.ones(n, dtype=torch.bool)
    s.reset_worlds(everyone, qpos, torch.zeros_like(s.qvel))
    env._obs = env._observe(everyone)
    success, fall = first_attempts(env, ((pose - default) / env.action_map.scale).expand(n, -1), 45)
    chair = (slot == SLOT_ID["chair"]) | (slot == SLOT_ID["armchair"])
    sofa = slot == SLOT_ID["sofa"]
    assert int((slot == SLOT_ID["chair"]).sum()) >= 3 and int((slot == SLOT_ID["armchair"]).sum()) >= 2 and sofa.any()
    assert success[chair].all() and not fall[chair | sofa].any()


@pytest.mark.parametrize("task", ["carry", "climb", "sit", "lh1"])
def test_actions_reach_every_joint_limit(env_follow, task):
    """action_clip x action_scale spans each hinge's range from the standing pose in every task that needs deep
    postures (a step up, a low seat, a squat to the box), so none is cut off by the action clip; the PD target still
    stops at the limits. (Follow clips tighter: walking needs less.)"""
    amap = env_follow.action_map  # the same humanoid in every task
    clip = float(compose_cfg(f"task={task}").task.action_clip)
    reach = clip * amap.scale
    need = np.maximum(amap.hi - amap.default, amap.default - amap.lo)
    assert reach >= need.max(), (reach, need.max())
    big = torch.full((1, env_follow.num_actions), clip)
    torch.testing.assert_close(amap(big)[0], torch.as_tensor(amap.hi, dtype=torch.float32))


def test_standing_on_the_platform_passes_the_climb_test():
    """Hand-built: the humanoid placed standing on the climb target (the platform top) and holding the standing
    pose succeeds after the hold time in every world, with no fall."""
    n = 8
    env = alas.envs.make_env(compose_cfg("task=climb"), n, "cpu", seed=0)
    s = env.sim
    target = env.w_target_pos[torch.arange(n), 0]
    qpos = s.qpos.clone()
    qpos[:, 0:2], qpos[:, 2] = target[:, :2], target[:, 2] + s.qpos[:, 2]  # the reset's standing height, on top
    everyone = torch.ones(n, dtype=torch.bool)
    s.reset_worlds(everyone, qpos, torch.zeros_like(s.qvel))
    env._obs = env._observe(everyone)
    success, fall = first_attempts(env, torch.zeros(n, env.num_actions), 30)
    assert (target[:, 2] > 0.05).all()  # real platforms, not the floor
    assert success.all() and not fall.any()


def test_a_box_set_down_on_a_raised_destination_completes_carry():
    """Hand-built: every Carry destination raised (``task.layout.carry_raised=1``, platforms 0.3-1 m high), the box
    (grasped) let go 5 cm above its resting spot there and the humanoid standing where it started. The box lands on
    the platform's top and the subtask succeeds in every world; the same box let go 0.35 m beside the target (beyond
    ``tol``) never does."""
    n = 6
    cfg = compose_cfg(
        "task=carry",
        "task.layout.carry_raised=1",
        "task.layout.carry_raised_height=[0.3,1.0]",
        *carry_phases(approach=1.0),
    )
    results = []
    for offset in (0.0, 0.35):
        env = alas.envs.make_env(cfg, n, "cpu", seed=0)
        s, b = env.sim, env.ids.box_qpos
        target = env.w_target_pos[torch.arange(n), 0]  # (n, 3) the box centre resting on the platform
        plat = env.w_slot_dims[:, SLOT_ID["platform"]]  # (n, 3)
        assert (target[:, 2] - env.box_half[:, 2] > 0.05).all()  # raised: the top is the platform's
        torch.testing.assert_close(target[:, 2] - env.box_half[:, 2], plat[:, 2])
        qpos = s.qpos.clone()
        qpos[:, b : b + 3] = target + torch.tensor([offset, 0.0, 0.05])
        qpos[:, b + 3 : b + 7] = torch.tensor([1.0, 0.0, 0.0, 0.0])
        everyone = torch.ones(n, dtype=torch.bool)
        s.reset_worlds(everyone, qpos, torch.zeros_like(s.qvel))
        env.trackers["grasped"] = everyone.clone()
        env._obs = env._observe(everyone)
        ended, success = torch.zeros(n, dtype=torch.bool), torch.zeros(n, dtype=torch.bool)
        z_at_end = torch.zeros(n)
        for _ in range(20):
            z = s.qpos[:, b + 2].clone()  # before the step: a world that ends in it is reset inside it
            _, _, dones, extras = env.step(torch.zeros(n, env.num_actions))
            first = dones & ~ended
            success |= first & (extras["records"]["outcome"][:, 0] >= 1)
            z_at_end = torch.where(first, z, z_at_end)
            ended |= dones
        results.append(success)
        if offset == 0.0:  # it rests on the top, not on the floor below it
            assert (z_at_end - target[:, 2]).abs().max() < 0.03
    assert results[0].all() and not results[1].any()


@pytest.mark.slow
def test_compiled_env_steps_like_the_eager_env():
    """sim.compile_env=<backend> runs the reset and observation work through torch.compile; aot_eager traces the
    graphs inductor would compile. Same seed and actions, with resets under way, under inference mode: the same
    observations, rewards and dones as the eager env, step for step."""
    from torch._dynamo.utils import counters

    torch._dynamo.reset()
    before = counters["stats"]["unique_graphs"]
    envs = {}
    for backend in ("aot_eager", None):
        envs[backend] = alas.envs.make_env(
            compose_cfg("task=lh1", f"sim.compile_env={backend or 'null'}"), 8, "cpu", seed=0
        )
        envs[backend].episode_length_buf[:3] = envs[backend].max_episode_length - 2  # three worlds time out
    g = torch.Generator().manual_seed(0)
    resets = 0
    for step in range(4):
        a = 0.3 * torch.randn(8, envs[None].num_actions, generator=g)
        with torch.inference_mode():  # as rsl_rl's rollouts and the eval step the env
            (obs_c, rew_c, done_c, _), (obs_e, rew_e, done_e, _) = envs["aot_eager"].step(a), envs[None].step(a)
        assert torch.equal(done_c, done_e), step
        resets += int(done_e.sum())
        torch.testing.assert_close(rew_c, rew_e, rtol=1e-5, atol=1e-6)
        for k in obs_e.keys():
            torch.testing.assert_close(obs_c[k], obs_e[k], rtol=1e-5, atol=1e-5, msg=lambda m, k=k: f"{step} {k}: {m}")
    assert resets >= 3  # the timed-out worlds (at least) were reset inside the compared steps
    assert counters["stats"]["unique_graphs"] > before  # the env really went through torch.compile


def test_train_subtasks_keep_training_out_of_the_other_subtasks():
    """LH1 with train_subtasks [follow, carry]: no training world starts in Climb or Sit; held-out worlds start at
    the plan's beginning and keep the whole plan."""
    env = alas.envs.make_env(compose_cfg("task=lh1", "task.train_subtasks=[follow,carry]"), 16, "cpu", seed=0)
    w = env.resets.start_weights(env.logs.success_ema)
    assert w[2:].tolist() == [0.0, 0.0] and w[:2].sum().item() == pytest.approx(1.0)
    assert (env.state.k <= 1).all() and (env.state.k == 1).any()  # mid-plan starts inside Carry still happen
    assert env.plan.last_trained.tolist() == [False, True, False, False]


def test_curriculum_survives_a_resume_with_another_world_count(tmp_path):
    """The curriculum and the success EMA do not depend on the world count: a run resumed on 3 worlds from a
    checkpoint of 2 carries them on (the episode clocks start afresh)."""
    alas.train.train(
        train_cfg(tmp_path, "num_envs=2", "max_iterations=1", "task.layout.pool_size=16", "algo.num_steps_per_env=8")
    )
    from alas.algos.checkpoint import load_checkpoint, save_checkpoint

    state = load_checkpoint(tmp_path / "model_1.pt")
    state["env"]["state"]["curriculum"].fill_(0.8)
    state["env"]["state"]["success_ema"].fill_(0.6)
    save_checkpoint(tmp_path / "edited.pt", state)
    alas.train.train(
        train_cfg(
            tmp_path / "resumed",
            "num_envs=3",
            "max_iterations=2",
            "task.layout.pool_size=16",
            "algo.num_steps_per_env=8",
            f"resume={tmp_path / 'edited.pt'}",
        )
    )
    resumed = load_checkpoint(tmp_path / "resumed" / "model_2.pt")["env"]["state"]
    assert resumed["curriculum"].item() >= 0.8 and resumed["success_ema"][0].item() > 0.3
