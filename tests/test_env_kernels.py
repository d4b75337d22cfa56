"""sim.env_kernels: the env's Warp kernels (alas.envs.kernels, bound by alas.envs.env_kernels) against the torch
reference, on CPU.

Each check builds a pair of envs with the same seed, one per switch value, puts both into the same state (random
sim states, history windows, plan states and reset masks, or hand-built ones with known answers) and compares what
they compute; mirrored states; whole control steps with resets. Tolerances are float32's: the kernels follow the
torch formulas term by term, but Warp's and torch's sin / cos / atan2 may differ in the last bit (one start quaternion
component in a few hundred), which the physics then amplifies a little over the steps. A height-map ray that grazes
a geom edge can flip between hit and miss on such a bit (a held box's side lies on a grid line by construction):
the whole-env comparison allows that in a few height cells and nowhere else.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
import warp as wp
from conftest import compose_cfg

import alas.envs
from alas.envs.kernels import obs as obs_kernel
from alas.envs.kernels.replay import Bindings
from alas.envs.mirror import joint_map
from alas.envs.observations import (
    CRITIC_FIELDS,
    SELF_FIELDS,
    SELF_RAW_FIELDS,
    critic_fields,
    env_fields,
    env_raw_fields,
    field_slices,
)
from alas.envs.rotations import quat_mul, yaw_quat
from alas.envs.scene import SLOT_ID, SLOTS, park_position
from alas.envs.sizing import PER_WORLD_FIELDS
from alas.envs.tasks import SKILL_ID, SkillStep

N = 6
STATE = (
    "episode",
    "trial",
    "layout",
    "rot",
    "w_slot_pos",
    "w_slot_yaw",
    "w_slot_dims",
    "w_target_pos",
    "w_target_slot",
    "w_path",
    "w_path_duration",
    "box_half",
    "box_mass",
    "held_start",
    "episode_length_buf",
    "episode_steps",
    "sub_t0",
    "box_start",
    "prev_action",
)


def make_pair(task: str, *overrides: str, n: int = N, held_out: bool = False, device: str = "cpu"):
    """(torch reference env, kernel env) of ``task`` with the same seed and ``overrides``."""
    return tuple(
        alas.envs.make_env(
            compose_cfg(f"task={task}", f"sim.env_kernels={on}", *overrides), n, device, seed=0, held_out=held_out
        )
        for on in ("false", "true")
    )


@pytest.fixture(scope="module")
def lh1():
    return make_pair("lh1")


@pytest.fixture(scope="module")
def carry():
    phases = "task.reset.carry_phases={approach: 0.2, at_box: 0.2, reach: 0.2, held: 0.2, at_target: 0.2}"
    return make_pair("carry", phases, "task.layout.pool_size=64")  # boxes the reach table has poses for


@pytest.fixture(scope="module")
def carry_raised():
    """Every destination on a platform, every start near it with the box in the hands."""
    phases = "task.reset.carry_phases={approach: 0.0, at_box: 0.0, reach: 0.0, held: 0.0, at_target: 1.0}"
    return make_pair("carry", "task.layout.carry_raised=1", phases)


@pytest.fixture(scope="module")
def carry_put_down():
    """The weld grasp, most starts with the box held over its target (the rest, and the fallbacks, near it)."""
    phases = "task.reset.carry_phases={approach: 0, at_box: 0, reach: 0, held: 0, at_target: 0.3, put_down: 0.7}"
    return make_pair("carry", phases, "task.skills.carry.grasp=weld", "task.layout.pool_size=64")


@pytest.fixture(scope="module")
def lh1_held_out():
    return make_pair("lh1", held_out=True)


def close(a: torch.Tensor, b: torch.Tensor, what: str, atol: float = 1e-5, rtol: float = 1e-6) -> None:
    """Equal dtypes; bools and ints exactly, floats within tolerance (NaN where NaN)."""
    assert a.shape == b.shape and a.dtype == b.dtype, (what, a.shape, b.shape, a.dtype, b.dtype)
    if a.dtype in (torch.bool, torch.int32, torch.int64):
        assert torch.equal(a, b), f"{what}: {a.tolist()} != {b.tolist()}"
    else:
        torch.testing.assert_close(a, b, atol=atol, rtol=rtol, equal_nan=True, msg=lambda m: f"{what}: {m}")


def assert_obs_close(a, b, env, atol: float = 1e-5, height_flips: int = 0) -> None:
    """Every field of every observation group; up to ``height_flips`` height-map entries may differ (edge rays)."""
    groups = {
        "self": field_slices(SELF_FIELDS),
        "env": field_slices(env.env_fields),
        "critic": field_slices(env.critic_fields),
    }
    assert a["critic"].shape == b["critic"].shape == (env.num_envs, sum(d for _, d in env.critic_fields))
    for group, fields in groups.items():
        for name, sl in fields.items():
            x, y = a[group][..., sl], b[group][..., sl]
            if name == "height_map" and height_flips:
                off = ~torch.isclose(x, y, atol=atol, rtol=0)
                assert int(off.sum()) <= height_flips, f"env.height_map: {int(off.sum())} entries differ"
                x, y = x[~off], y[~off]
            close(x, y, f"{group}.{name}", atol=atol, rtol=1e-5)


def assert_states_close(ref, ker, atol: float = 1e-5, sim_atol: float = 1e-5) -> None:
    """The per-world state both envs keep: episode bookkeeping, placed layouts, plan, trackers, sim, model fields."""
    for name in STATE:
        close(getattr(ref, name), getattr(ker, name), name, atol=atol)
    for name in ("k", "outcome", "success_time"):
        close(getattr(ref.state, name), getattr(ker.state, name), f"state.{name}", atol=atol)
    for name in ref.trackers:
        close(ref.trackers[name], ker.trackers[name], f"trackers.{name}", atol=atol)
    for name in ("qpos", "qvel", "mocap_pos", "mocap_quat", "xpos", "xquat"):
        close(getattr(ref.sim, name), getattr(ker.sim, name), f"sim.{name}", atol=sim_atol, rtol=1e-5)
    for name in PER_WORLD_FIELDS:
        close(ref.sim.model_field(name), ker.sim.model_field(name), f"model.{name}", atol=atol, rtol=1e-6)
    hr, hk = ref.obs_builder.history, ker.obs_builder.history
    close(hr.self_raw, hk.self_raw, "history.self_raw", atol=max(atol, sim_atol))
    close(
        hr.env_raw[..., _no_heights(ref)],
        hk.env_raw[..., _no_heights(ref)],
        "history.env_raw",
        atol=max(atol, sim_atol),
    )


def sync(ref, ker) -> None:
    """``ker`` takes ``ref``'s whole per-world state, in place (tests share the envs of a pair)."""
    s = ref.sim
    ker.sim.reset_worlds(
        torch.ones(ref.num_envs, dtype=torch.bool), s.qpos, s.qvel, s.mocap_pos.clone(), s.mocap_quat.clone()
    )
    for name in STATE:
        getattr(ker, name).copy_(getattr(ref, name))
    for name in ("k", "outcome", "success_time"):
        getattr(ker.state, name).copy_(getattr(ref.state, name))
    for name in PER_WORLD_FIELDS:
        ker.sim.model_field(name).copy_(ref.sim.model_field(name))
    ker.trackers = {name: v.clone() for name, v in ref.trackers.items()}
    ker._last_flags = ref._last_flags
    ker.obs_builder.history.self_raw.copy_(ref.obs_builder.history.self_raw)
    ker.obs_builder.history.env_raw.copy_(ref.obs_builder.history.env_raw)


def _arrays(obj, prefix=""):
    """(name, wp.array) of every array of a mujoco_warp dataclass (nested ones too)."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, wp.array):
            yield prefix + f.name, v
        elif dataclasses.is_dataclass(v):
            yield from _arrays(v, f"{prefix}{f.name}.")


def copy_physics(src, dst) -> None:
    """``dst``'s simulator takes ``src``'s state bit for bit: every array of mujoco_warp's Data (contacts, constraint
    rows and warm starts too) and the BatchedSim's flags and counters."""
    for (name, a), (_, b) in zip(_arrays(src.sim.d), _arrays(dst.sim.d)):
        wp.copy(b, a)
    for name in ("_bad_wp", "_unstable_count_wp", "_overflow_count_wp", "_overflow_bits_wp"):
        wp.copy(getattr(dst.sim, name), getattr(src.sim, name))


def _no_heights(env) -> torch.Tensor:
    """Column mask of the raw env frame without the height map."""
    sl = field_slices(env_raw_fields(env.num_wp, env.grid))["height_map"]
    keep = torch.ones(env.obs_builder.history.env_raw.shape[-1], dtype=torch.bool, device=env.device)
    keep[sl] = False
    return keep


def random_state(env, seed: int) -> None:
    """A random but valid state, the same for every env built alike: sim (humanoid, box), subtask, clocks, placed
    layout, box, hand contacts and both history windows; written in place (the kernels' bindings stay)."""
    g = torch.Generator().manual_seed(seed)
    n, s, k = env.num_envs, env.sim, env.plan.num_subtasks
    u = lambda *shape: torch.rand(*shape, generator=g)  # noqa: E731
    nrm = lambda *shape: torch.randn(*shape, generator=g)  # noqa: E731
    qpos, qvel = s.qpos.clone(), 0.8 * nrm(*s.qvel.shape)
    qpos[:, 0:2] = 3.0 * u(n, 2) - 1.5
    qpos[:, 2] = 0.6 + 0.5 * u(n)
    qpos[:, 3:7] = torch.nn.functional.normalize(nrm(n, 4), dim=-1)
    qpos[:, 7 : 7 + env.num_actions] = env.stand_q + 0.3 * nrm(n, env.num_actions)
    b = env.ids.box_qpos
    qpos[:, b : b + 2] = 3.0 * u(n, 2) - 1.5
    qpos[:, b + 2] = 0.1 + u(n)
    qpos[:, b + 3 : b + 7] = torch.nn.functional.normalize(nrm(n, 4), dim=-1)
    s.reset_worlds(torch.ones(n, dtype=torch.bool), qpos, qvel)
    env.state.k.copy_(torch.randint(0, k + 1, (n,), generator=g))  # K: the plan is complete
    env.episode_steps.copy_(torch.randint(0, 400, (n,), generator=g))
    env.sub_t0.copy_(u(n) * env.episode_steps.float() * env.dt)
    env.w_target_slot.copy_(torch.randint(-1, env.w_slot_pos.shape[1], env.w_target_slot.shape, generator=g))
    env.w_target_slot[:, 0] = torch.tensor([-1, SLOT_ID["box"]] * (n // 2) + [-1] * (n % 2))  # none and the box
    env.w_target_pos.copy_(nrm(*env.w_target_pos.shape))
    env.w_slot_pos[:, :, :2].copy_(3.0 * u(*env.w_slot_pos.shape[:2], 2) - 1.5)
    env.w_slot_yaw.copy_(4.0 * u(*env.w_slot_yaw.shape) - 2.0)
    env.w_slot_dims.copy_(0.2 + u(*env.w_slot_dims.shape))
    env.w_path.copy_(2.0 * nrm(*env.w_path.shape))
    env.w_path_duration.copy_(12.0 * u(*env.w_path_duration.shape))
    env.box_half.copy_(0.1 + 0.2 * u(n, 3))
    env.box_mass.copy_(1.0 + 9.0 * u(n))
    env._last_flags = dataclasses.replace(env._last_flags, hand_box=u(n, 2) < 0.5)
    hist = env.obs_builder.history
    hist.self_raw.copy_(nrm(*hist.self_raw.shape))
    hist.env_raw.copy_(nrm(*hist.env_raw.shape))


# ---------------------------------------------------------------------------------- the item table


@pytest.mark.parametrize("plan_progress", [False, True])
def test_item_table_covers_every_column_once(plan_progress):
    """Every raw and output column of the self and env frames and every critic column (7, or 8 with plan progress)
    is written by one item."""
    w, g = 10, 7
    crit = critic_fields(plan_progress)
    assert len(crit) == len(CRITIC_FIELDS) + plan_progress
    items = obs_kernel.item_table(w, g, crit)
    for grp, raw, out in (
        (obs_kernel.SELF_GROUP, SELF_RAW_FIELDS, SELF_FIELDS),
        (obs_kernel.ENV_GROUP, env_raw_fields(w, g), env_fields(w, g)),
        (obs_kernel.CRITIC_GROUP, None, crit),
    ):
        rows = items[items[:, obs_kernel.GROUP] == grp]
        for col, fields in ((obs_kernel.RAW_COL, raw), (obs_kernel.OUT_COL, out)):
            if fields is None:
                continue
            cols = np.concatenate([np.arange(r[col], r[col] + r[obs_kernel.WIDTH]) for r in rows])
            assert sorted(cols.tolist()) == list(range(sum(d for _, d in fields))), (grp, col)


# ---------------------------------------------------------------------------------- observations


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_observations_match_the_reference_on_random_states(lh1, seed):
    """Random sim states, subtasks (done plans too), clocks, targets (none, the box, furniture), paths, windows and
    refill masks: every field of the self and env windows, the critic and both raw windows agree."""
    ref, ker = lh1
    assert ref.critic_fields == ker.critic_fields == critic_fields(True)  # lh1.yaml: task.obs.plan_progress
    sync(ref, ker)
    for env in lh1:
        random_state(env, seed)
    refill = torch.rand(N, generator=torch.Generator().manual_seed(seed)) < 0.4
    refill[0], refill[1] = True, False
    a, b = ref._observe(refill), ker._observe(refill)
    assert_obs_close(a, b, ref)
    k, nk = ker.state.k, ker.plan.num_subtasks
    pp = b["critic"][:, field_slices(ker.critic_fields)["plan_progress"]].squeeze(-1)
    torch.testing.assert_close(pp, k.clamp(max=nk - 1).float() / nk, atol=1e-6, rtol=0)
    assert len(set(pp.tolist())) > 1  # not vacuous: worlds in different subtasks
    torch.testing.assert_close(ker.height_map._pnt_t, ref.height_map._pnt_t, atol=1e-5, rtol=0)  # ray origins
    assert_states_close(ref, ker)
    # not vacuous: frames differ over time, heights see something, both target kinds occur
    assert (b["self"][1, 0] - b["self"][1, -1]).abs().max() > 0.1
    hm = field_slices(ref.env_fields)["height_map"]
    assert (b["env"][..., hm].amax(-1) - b["env"][..., hm].amin(-1)).max() > 0.1


def _place(env, yaw: float) -> None:
    """Every world's pelvis at (1, 0.8, 0.9) with heading ``yaw``, standing, moving +x at 1 m/s and turning about its
    z axis at 0.5 rad/s; the box far away, the furniture parked."""
    s, n = env.sim, env.num_envs
    qpos, qvel = s.qpos.clone(), torch.zeros_like(s.qvel)
    qpos[:, :3] = torch.tensor([1.0, 0.8, 0.9])
    qpos[:, 3:7] = yaw_quat(torch.full((n,), yaw))
    qpos[:, 7 : 7 + env.num_actions] = env.stand_q
    b = env.ids.box_qpos
    qpos[:, b : b + 7] = torch.tensor([6.0, 6.0, 0.2, 1.0, 0.0, 0.0, 0.0])
    qvel[:, 0], qvel[:, 5] = 1.0, 0.5
    parked = torch.as_tensor(np.stack([park_position(x) for x in SLOTS[1:]]), dtype=torch.float32)
    s.reset_worlds(
        torch.ones(n, dtype=torch.bool),
        qpos,
        qvel,
        parked[None].expand(n, -1, -1).clone(),
        torch.tensor([1.0, 0, 0, 0]).expand(n, len(SLOTS) - 1, 4).clone(),
    )


def test_observations_of_a_hand_built_pose(lh1):
    """Pelvis at (1, 0.8, 0.9) facing +y (yaw 90 deg), moving +x at 1 m/s and turning about +z at 0.5 rad/s; the
    Follow path 2 m ahead of it on the world's +y axis; target 1 m along +y; furniture parked: in the heading frame
    the velocity points right (0, -1, 0), the rotation is the identity, the waypoints are (2, 0), the target (1, 0),
    the floor 0.9 m below, no object (its rotation: the world's axes, turned by -90 deg). One step later, turned to
    yaw 180 deg, the past frame (yaw 90 deg) reads a rotation of -90 deg and the same world velocity as (-1, 0, 0).
    Both envs give these answers."""
    sync(*lh1)
    everyone = torch.ones(N, dtype=torch.bool)
    sf, ef, cf = field_slices(SELF_FIELDS), field_slices(lh1[0].env_fields), field_slices(lh1[0].critic_fields)
    expect = lambda v: torch.tensor([v] * N)  # noqa: E731
    first, second = [], []
    for env in lh1:
        _place(env, math.pi / 2)
        env.state.k.zero_()  # Follow
        env.episode_steps.fill_(30)
        env.sub_t0.fill_(0.5)
        env.w_path.copy_(torch.tensor([1.0, 2.8]).expand_as(env.w_path))
        env.w_path_duration.fill_(8.0)
        env.w_target_pos[:, 0] = torch.tensor([1.0, 1.8, 0.9])
        env.w_target_slot[:, 0] = -1  # Follow acts on no object
        env.box_mass.fill_(4.0)
        env._last_flags = dataclasses.replace(env._last_flags, hand_box=torch.tensor([[True, False]] * N))
        first.append(env._observe(everyone))
        _place(env, math.pi)  # one frame later, turned to face -x
        second.append(env._observe(torch.zeros(N, dtype=torch.bool)))
    ker = lh1[1]
    for o, o2 in zip(first, second):
        cur = o["self"][:, -1]
        torch.testing.assert_close(cur[:, sf["root_height"]], expect([0.9]), atol=1e-6, rtol=0)
        torch.testing.assert_close(cur[:, sf["root_rot"]], expect([1.0, 0, 0, 0, 1, 0]), atol=1e-6, rtol=0)
        torch.testing.assert_close(cur[:, sf["root_linvel"]], expect([0.0, -1.0, 0.0]), atol=1e-6, rtol=0)
        torch.testing.assert_close(cur[:, sf["root_angvel"]], expect([0.0, 0.0, 0.5]), atol=1e-6, rtol=0)
        torch.testing.assert_close(cur[:, sf["joint_pos"]], ker.stand_q.expand(N, -1))
        assert torch.equal(o["self"][:, 0], o["self"][:, -1])  # refilled: every frame is the current one
        env_cur = o["env"][:, -1]
        torch.testing.assert_close(env_cur[:, ef["skill"]], expect([1.0, 0, 0, 0]))
        torch.testing.assert_close(env_cur[:, ef["waypoints"]], expect([2.0, 0.0] * ker.num_wp), atol=1e-5, rtol=0)
        torch.testing.assert_close(env_cur[:, ef["target_pos"]], expect([1.0, 0.0, 0.0]), atol=1e-5, rtol=0)
        torch.testing.assert_close(env_cur[:, ef["object_pos"]], expect([0.0] * 3))  # Follow: no object
        torch.testing.assert_close(env_cur[:, ef["object_rot"]], expect([0.0, -1.0, 0, 1.0, 0, 0]))  # world axes
        torch.testing.assert_close(env_cur[:, ef["height_map"]], expect([-0.9] * ker.grid**2), atol=1e-5, rtol=0)
        crit, t = o["critic"], 30 * ker.dt
        torch.testing.assert_close(crit[:, cf["object_mass"]], expect([4.0]))
        torch.testing.assert_close(crit[:, cf["hand_box"]], expect([1.0, 0.0]))
        torch.testing.assert_close(crit[:, cf["subtask_time_left"]], expect([8.0 + ker._follow_slack - (t - 0.5)]))
        torch.testing.assert_close(crit[:, cf["episode_time_left"]], expect([ker.episode_s - t]))
        torch.testing.assert_close(crit[:, cf["path_progress"]], expect([(t - 0.5) / 8.0]))
        torch.testing.assert_close(crit[:, cf["plan_progress"]], expect([0.0]))  # the first subtask
        past, cur = o2["self"][:, -2], o2["self"][:, -1]
        torch.testing.assert_close(past[:, sf["root_rot"]], expect([0.0, -1.0, 0, 1.0, 0, 0]), atol=1e-6, rtol=0)
        torch.testing.assert_close(past[:, sf["root_linvel"]], expect([-1.0, 0.0, 0.0]), atol=1e-6, rtol=0)
        torch.testing.assert_close(cur[:, sf["root_linvel"]], expect([-1.0, 0.0, 0.0]), atol=1e-6, rtol=0)
        torch.testing.assert_close(cur[:, sf["root_rot"]], expect([1.0, 0, 0, 0, 1, 0]), atol=1e-6, rtol=0)
        torch.testing.assert_close(
            o2["env"][:, -1, ef["waypoints"]], expect([0.0, -2.0] * ker.num_wp), atol=1e-5, rtol=0
        )
    assert_obs_close(first[0], first[1], lh1[0])
    assert_obs_close(second[0], second[1], lh1[0])


def _mirror_quat(q):
    """Quaternion of M R M for the reflection M = diag(1, -1, 1): (w, -x, y, -z)."""
    return q * torch.tensor([1.0, -1.0, 1.0, -1.0])


def test_kernel_observation_of_a_mirrored_state_is_the_mirrored_observation(lh1):
    """Odd worlds hold the mirror image (y -> -y) of the even world before them: humanoid, box, path, target and
    hand contacts, furniture parked. The kernel's observation of each odd world equals the env's mirror map applied
    to its even neighbour's."""
    _, env = lh1
    s, g = env.sim, torch.Generator().manual_seed(5)
    perm, sign = (torch.tensor(x) for x in joint_map())
    bq, na = env.ids.box_qpos, env.num_actions
    qpos, qvel = torch.zeros_like(s.qpos), torch.zeros_like(s.qvel)
    even, odd = torch.arange(0, N, 2), torch.arange(1, N, 2)
    m = len(even)
    tilt = torch.nn.functional.normalize(
        torch.tensor([1.0, 0.08, -0.05, 0.0]) + 0.05 * torch.randn(m, 4, generator=g), dim=-1
    )
    qpos[even, :3] = torch.tensor([1.0, 0.8, 0.92]) + 0.1 * torch.randn(m, 3, generator=g)
    qpos[even, 3:7] = quat_mul(yaw_quat(0.7 + torch.randn(m, generator=g)), tilt)
    qpos[even, 7 : 7 + na] = env.stand_q + 0.2 * torch.randn(m, na, generator=g)
    qpos[even, bq : bq + 3] = torch.tensor([1.25, 1.25, 0.2])
    qpos[even, bq + 3 : bq + 7] = yaw_quat(torch.full((m,), 0.3))
    qvel[even, : 6 + na] = torch.randn(m, 6 + na, generator=g)
    flip = torch.tensor([1.0, -1.0, 1.0])
    qpos[odd] = qpos[even]
    qpos[odd, :3] *= flip
    qpos[odd, 3:7] = _mirror_quat(qpos[even, 3:7])
    qpos[odd, 7 : 7 + na] = sign * qpos[even, 7 : 7 + na][:, perm]
    qpos[odd, bq : bq + 3] *= flip
    qpos[odd, bq + 3 : bq + 7] = _mirror_quat(qpos[even, bq + 3 : bq + 7])
    qvel[odd, 0:3] = qvel[even, 0:3] * flip
    qvel[odd, 3:6] = qvel[even, 3:6] * torch.tensor([-1.0, 1.0, -1.0])
    qvel[odd, 6 : 6 + na] = sign * qvel[even, 6 : 6 + na][:, perm]
    parked = torch.as_tensor(np.stack([park_position(x) for x in SLOTS[1:]]), dtype=torch.float32)
    s.reset_worlds(
        torch.ones(N, dtype=torch.bool),
        qpos,
        qvel,
        parked[None].expand(N, -1, -1).clone(),
        torch.tensor([1.0, 0, 0, 0]).expand(N, len(SLOTS) - 1, 4).clone(),
    )
    for name in ("geom_size", "geom_pos", "geom_aabb", "geom_rbound"):  # the same box (the rays see its geom)
        field = s.model_field(name)
        field[odd] = field[even]
    for kk, target in ((0, -1), (1, SLOT_ID["box"])):  # Follow (waypoints), then Carry (the box)
        env.state.k.fill_(kk)
        env.w_path[odd] = env.w_path[even] * torch.tensor([1.0, -1.0])
        env.w_path_duration[odd] = env.w_path_duration[even]
        env.w_target_pos[odd] = env.w_target_pos[even] * flip
        env.w_target_slot[:, kk] = target
        env.box_half[odd], env.box_mass[odd] = env.box_half[even], env.box_mass[even]
        env.episode_steps.fill_(12)
        env.sub_t0.fill_(0.1)
        hand = torch.rand(N, 2, generator=g) < 0.5
        hand[odd] = hand[even].flip(1)
        env._last_flags = dataclasses.replace(env._last_flags, hand_box=hand)
        o = env._observe(torch.ones(N, dtype=torch.bool))
        mirrored = env.mirror.obs(o)
        assert (o["self"][odd] - o["self"][even]).abs().max() > 0.1  # not vacuous
        for group, fields in (
            ("self", field_slices(SELF_FIELDS)),
            ("env", field_slices(env.env_fields)),
            ("critic", field_slices(env.critic_fields)),
        ):
            for name, sl in fields.items():
                torch.testing.assert_close(
                    o[group][odd][..., sl],
                    mirrored[group][even][..., sl],
                    atol=1e-4,
                    rtol=0,
                    msg=lambda msg, f=f"{group}.{name}", k=kk: f"k={k} {f}: {msg}",
                )


# ---------------------------------------------------------------------------------- the plan


def _random_results(env, g) -> tuple[dict, torch.Tensor]:
    n = env.num_envs
    results = {
        name: SkillStep(
            torch.rand(n, generator=g), {}, torch.rand(n, generator=g) < 0.35, torch.rand(n, generator=g) < 0.15
        )
        for name in env._plan_skills
    }
    return results, torch.rand(n, generator=g) < 0.15


def random_plan_state(env, seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    n, k = env.num_envs, env.plan.num_subtasks
    env.state.k.copy_(torch.randint(0, k + 1, (n,), generator=g))
    env.state.outcome.copy_(torch.randint(0, 3, (n, k), generator=g).float() / 2)
    st = torch.rand(n, k, generator=g) * 50
    env.state.success_time.copy_(torch.where(torch.rand(n, k, generator=g) < 0.5, st, float("nan")))
    limit = int(env.episode_s / env.dt)
    env.episode_steps.copy_(torch.randint(limit - 40, limit + 2, (n,), generator=g))  # some at the episode limit
    env.episode_steps[: n // 2] = torch.randint(0, 400, (n // 2,), generator=g)
    env.sub_t0.copy_(env.episode_steps.float() * env.dt - 40 * torch.rand(n, generator=g))  # some past the limit
    env.w_path_duration.copy_(20 * torch.rand(*env.w_path_duration.shape, generator=g))
    env.episode_length_buf.copy_(
        torch.randint(env.max_episode_length - 3, env.max_episode_length + 1, (n,), generator=g)
    )
    env.episode_length_buf[: n // 2] = 5
    env.trackers["grasped"] = torch.rand(n, generator=g) < 0.5
    env.box_start.copy_(torch.randn(n, 3, generator=g))


@pytest.mark.parametrize("pair", ["lh1", "lh1_held_out", "carry"])
def test_plan_step_matches_the_reference_on_random_plan_states(pair, request):
    """Random subtasks (done plans too), outcomes, clocks near every limit, grasps, skill results and falls: the
    active skill, every StepOutcome field, the plan reward, dones, time-outs and the plan state after the step."""
    ref, ker = request.getfixturevalue(pair)
    sync(ref, ker)
    counts = torch.zeros(3)
    for seed in range(6):
        counts += _compare_plan_steps(ref, ker, seed)
    assert (counts > 0).all()  # not vacuous: advances, attempts ended and attempts going on


def plan_and_regularisers(env, results: dict, fall: torch.Tensor, a: torch.Tensor):
    """The plan's step and the regularisers for the clipped actions ``a``, as ``HSIEnv._after_physics`` runs them:
    (active skill, StepOutcome, reward with the regularisers, regulariser dict, dones, time-outs)."""
    if env.kernels is not None:
        return env.kernels.plan_step(results, fall, a)
    ep_time = env.episode_steps.float() * env.dt
    skill, out, reward, dones, time_outs = env._plan_step(results, env._context(env._last_flags), fall, ep_time)
    reg = env._regularisers(a)
    return skill, out, env._total_reward(reward, reg), reg, dones, time_outs


def _compare_plan_steps(ref, ker, seed: int) -> torch.Tensor:
    """One random plan step in both envs, compared; (3,) worlds that advanced, ended and went on."""
    outs = []
    for env in (ref, ker):
        random_plan_state(env, seed)
        results, fall = _random_results(env, torch.Generator().manual_seed(100 + seed))
        a = torch.randn(env.num_envs, env.num_actions, generator=torch.Generator().manual_seed(200 + seed))
        outs.append(plan_and_regularisers(env, results, fall, a))
    (skill_r, out_r, rew_r, reg_r, done_r, to_r), (skill_k, out_k, rew_k, reg_k, done_k, to_k) = outs
    close(skill_r, skill_k, "skill")
    for f in dataclasses.fields(out_r):
        if f.name != "num_subtasks":
            close(getattr(out_r, f.name), getattr(out_k, f.name), f"out.{f.name}")
    assert list(reg_r) == list(reg_k)
    for name in reg_r:
        close(reg_r[name], reg_k[name], name, rtol=1e-5)
    close(rew_r, rew_k, "reward", rtol=1e-5)
    close(done_r, done_k, "dones")
    close(to_r, to_k, "time_outs")
    for name in ("k", "outcome", "success_time"):
        close(getattr(ref.state, name), getattr(ker.state, name), f"state.{name}")
    for name in ("sub_t0", "box_start"):
        close(getattr(ref, name), getattr(ker, name), name)
    for name in ref.trackers:
        close(ref.trackers[name], ker.trackers[name], f"trackers.{name}")
    return torch.stack([out_k.advanced.sum(), out_k.done.sum(), (~out_k.done).sum()]).float()


def test_plan_step_of_hand_built_states(lh1):
    """LH1 (K = 4): world 0 succeeds at Sit (the last subtask): completed, paid task (3 + r) / 4 + alive + bonus +
    completion; world 1 fails Carry holding the box: outcome 0.5, failed; world 2 succeeds at Follow: advanced, the
    Carry clock starts now with the box where it is; world 3 times out its Follow (path 5 s + slack). The reward
    returned adds the regularisers to that plan reward."""
    _, ker = lh1
    ker.state.k.copy_(torch.tensor([3, 1, 0, 0, 0, 0]))
    ker.state.outcome.zero_()
    ker.state.success_time.fill_(float("nan"))
    ker.episode_steps.fill_(300)
    ker.episode_length_buf.fill_(300)
    ker.sub_t0.fill_(0.0)
    ker.sub_t0[:3] = 9.0
    ker.w_path_duration.fill_(5.0)
    ker.trackers["grasped"] = torch.tensor([False, True, False, False, False, False])
    n = N
    r = torch.full((n,), 0.25)
    no = torch.zeros(n, dtype=torch.bool)
    success = no.clone()
    success[[0, 2]] = True
    fail = no.clone()
    fail[1] = True
    results = {name: SkillStep(r, {}, success, fail) for name in ker._plan_skills}
    skill, out, reward, reg, dones, time_outs = ker.kernels.plan_step(results, no, torch.zeros(n, ker.num_actions))
    assert skill.tolist() == [SKILL_ID["sit"], SKILL_ID["carry"]] + [SKILL_ID["follow"]] * 4
    assert out.completed.tolist() == [True] + [False] * 5
    assert out.failed.tolist() == [False, True, False, True, True, True]
    assert out.advanced.tolist() == [True, False, True, False, False, False]
    assert dones.tolist() == [True, True, False, True, True, True] and not time_outs.any()
    assert ker.state.outcome[0, 3] == 1.0 and ker.state.outcome[1, 1] == 0.5 and ker.state.outcome[2, 0] == 1.0
    assert ker.state.k.tolist() == [4, 1, 1, 0, 0, 0]
    t = 300 * ker.dt
    assert ker.state.success_time[0, 3] == pytest.approx(t) and ker.sub_t0[2] == pytest.approx(t)
    torch.testing.assert_close(ker.box_start[2], ker.sim.qpos[2, ker.ids.box_qpos : ker.ids.box_qpos + 3])
    rew = ker.cfg.reward
    pay = rew.completion_bonus + (rew.task + rew.alive) / (1 - rew.success_gamma)
    expect = [
        rew.task * (3 + 0.25) / 4 + rew.alive + rew.subtask_bonus + pay,
        rew.task * (1 + 0.25) / 4 + rew.alive,
        rew.task * 0.25 / 4 + rew.alive + rew.subtask_bonus,
    ] + [rew.task * 0.25 / 4 + rew.alive] * 3
    torch.testing.assert_close(ker.kernels.plan_reward, torch.tensor(expect))
    torch.testing.assert_close(reward, ker.kernels.plan_reward + sum(reg.values()))


def test_only_positive_clips_the_step_reward_at_zero(carry):
    """Carry's ``task.reward.only_positive``: the step's reward is max(plan reward + regularisers, 0), in the kernel
    and in the reference; jumps of 3 rad-units in the actions make the total negative except where a subtask pays."""
    ref, ker = carry
    assert ker.cfg.reward.only_positive and ref.cfg.reward.only_positive
    sync(ref, ker)
    outs = []
    for env in (ref, ker):
        random_plan_state(env, 7)
        results, fall = _random_results(env, torch.Generator().manual_seed(107))
        a = 3 * torch.randn(env.num_envs, env.num_actions, generator=torch.Generator().manual_seed(207))
        outs.append(plan_and_regularisers(env, results, fall, a))
    reward_r, (_, _, reward_k, reg_k, _, _) = outs[0][2], outs[1]
    total = ker.kernels.plan_reward + sum(reg_k.values())  # (N,) before the clip
    assert (total < 0).any() and (total > 0).any(), total
    close(reward_k, total.clamp_min(0.0), "reward", rtol=1e-5)
    close(reward_r, reward_k, "reward (reference)", rtol=1e-5)


# ---------------------------------------------------------------------------------- resets


def random_reset_state(env, seed: int) -> torch.Tensor:
    """Random episode counters, curriculum and success EMA (the draws' inputs) and a random reset mask."""
    g = torch.Generator().manual_seed(seed)
    n = env.num_envs
    env.episode.copy_(torch.randint(0, 50, (n,), generator=g))
    if env.held_out:
        env.trial.copy_(torch.arange(n) + n * torch.randint(0, 9, (n,), generator=g))
    env.logs.curriculum = torch.rand((), generator=g)
    env.logs.success_ema = torch.rand(env.logs.success_ema.shape, generator=g)
    mask = torch.rand(n, generator=g) < 0.6
    mask[0], mask[1] = True, False
    return mask


@pytest.mark.parametrize("pair", ["lh1", "lh1_held_out", "carry", "carry_raised", "carry_put_down"])
def test_resets_match_the_reference_on_random_masks(pair, request):
    """Random masks, episode counts, curricula and success EMAs (mid-plan starts, every Carry phase): the placed
    layouts, plan restarts, sizes and model fields, start states, held starts and clocks agree, round after round."""
    ref, ker = request.getfixturevalue(pair)
    sync(ref, ker)
    held = at_box = reach = resets = over = 0
    for seed in range(6):
        for env in (ref, ker):
            mask = random_reset_state(env, seed)
            env._reset_worlds(mask)
        assert_states_close(ref, ker, sim_atol=2e-5)
        close(ref.sim.qpos[mask], ker.kernels.start_qpos[mask], "start qpos", atol=2e-5)
        close(ref.sim.qvel[mask], ker.kernels.start_qvel[mask], "start qvel", atol=2e-5)
        held += int(ker.held_start[mask].sum())
        resets += int(mask.sum())
        if ker.carry_start.enabled:
            b = ker.ids.box_qpos
            dist = torch.linalg.norm(ker.sim.qpos[:, b : b + 2] - ker.sim.qpos[:, :2], dim=-1)
            at_box += int(((dist > 0.44) & (dist < 0.61) & ~ker.held_start & mask).sum())
            posed = (ker.sim.qpos[:, 7 : 7 + 69] - ker.resets.stand_q).abs().amax(-1) > 0.3  # beyond the joint noise
            reach += int((posed & ~ker.held_start & mask).sum())
            to_goal = torch.linalg.norm(ker.sim.qpos[:, b : b + 2] - ker.w_target_pos[:, 0, :2], dim=-1)
            short = (to_goal - ker.carry_start.put_down_back).abs() < 1e-4
            over += int((ker.held_start & mask & short).sum())  # put_down: the box just short of its target
    if pair == "carry":
        assert held > 0 and at_box > 0 and reach > 0  # the Carry phases were exercised
    if pair == "carry_raised":  # the held box may pass over the destination's platform: no start falls back
        assert held == resets
    if pair == "carry_put_down":
        assert 0 < over < held  # put_down starts, and at_target ones


def test_held_out_resets_place_known_layouts(lh1_held_out):
    """Held-out trial t plays layout trial_layout[t % L] at (t // L) quarter turns from subtask 0: a world at trial
    L + j gets layout trial_layout[j] turned by 90 deg, its furniture (x, y) -> (-y, x), parked slots in place."""
    _, ker = lh1_held_out
    L = ker.layouts.size
    ker.episode.fill_(3)
    ker.trial.copy_(torch.arange(N) + L - N)  # the next trial of world w: L + w
    mask = torch.ones(N, dtype=torch.bool)
    mask[-1] = False
    ker._reset_worlds(mask)
    assert ker.trial[:-1].tolist() == [L + w for w in range(N - 1)] and ker.episode[:-1].tolist() == [4] * (N - 1)
    lay = ker.layouts.trial_layout[: N - 1]
    assert ker.layout[:-1].tolist() == lay.tolist() and ker.state.k[:-1].tolist() == [0] * (N - 1)
    torch.testing.assert_close(ker.rot[:-1], torch.full((N - 1,), math.pi / 2))
    sp = ker.layouts.slot_pos[lay]
    turned = torch.stack([-sp[..., 1], sp[..., 0], sp[..., 2]], -1)
    parked = sp[..., 0:1] > 20
    torch.testing.assert_close(ker.w_slot_pos[:-1], torch.where(parked, sp, turned), atol=1e-5, rtol=0)
    torch.testing.assert_close(ker.sim.mocap_pos[:-1], ker.w_slot_pos[:-1, 1 : len(SLOTS)])
    start = ker.layouts.start_xy[lay, 0]
    torch.testing.assert_close(ker.sim.qpos[:-1, :2], torch.stack([-start[:, 1], start[:, 0]], -1), atol=1e-4, rtol=0)
    assert ker.episode_steps[:-1].tolist() == [0] * (N - 1) and not ker.held_start.any()


# ---------------------------------------------------------------------------------- whole control steps


@pytest.mark.parametrize(
    "task,held_out,graph",
    [
        ("lh1", False, True),
        ("carry", False, False),
        ("follow", True, True),
        ("sit", False, True),
        ("sit", True, False),
        ("climb", False, True),
        ("climb", True, False),
    ],
)
def test_env_steps_alike_with_the_switch_off_and_on(task, held_out, graph):
    """Same seed and actions, 10 control steps with time-outs, falls and auto-resets: the same observations,
    rewards, dones, time-outs, records, logs (the skills' terms, the regularisers) and states (the trackers) with the
    kernels (captured graphs, or eager launches) as with the torch reference, step for step. After each compared
    step the kernel env's simulator takes the reference's bit for bit, so that the physics' amplification of
    last-bit differences (a start quaternion's cosine) does not pile up; each launch sequence is captured once, the
    skill kernels' too."""
    ref, ker = make_pair(task, f"sim.use_cuda_graph={str(graph).lower()}", n=8, held_out=held_out)
    # LH plans give the critic plan progress (k / K) through their task yaml; single-skill tasks keep 7 values
    for env in (ref, ker):
        assert env.critic_fields == critic_fields(task.startswith("lh"))
    g = torch.Generator().manual_seed(0)
    assert_obs_close(ref.get_observations(), ker.get_observations(), ref, height_flips=8 * 8)
    resets = 0
    for step in range(10):
        copy_physics(ref, ker)
        if step == 3:
            for env in (ref, ker):
                env.episode_length_buf[:3] = env.max_episode_length - 1  # three time-outs next step
        a = 0.8 * torch.randn(8, ref.num_actions, generator=g)
        (o_r, r_r, d_r, x_r), (o_k, r_k, d_k, x_k) = ref.step(a), ker.step(a)
        close(d_r, d_k, f"{step} dones")
        close(r_r, r_k, f"{step} reward", atol=1e-5, rtol=1e-5)
        close(x_r["time_outs"], x_k["time_outs"], f"{step} time_outs")
        for name, v in x_r["records"].items():
            close(v, x_k["records"][name], f"{step} records.{name}")
        assert ("log" in x_r) == ("log" in x_k) == (step % ref.cfg.log_every == 0)
        for name, v in x_r.get("log", {}).items():
            close(v, x_k["log"][name], f"{step} log {name}", rtol=1e-5)
        assert_obs_close(o_r, o_k, ref, atol=2e-5, height_flips=8 * 8)
        assert_states_close(ref, ker, sim_atol=2e-5)
        resets += int(d_r.sum())
    assert resets >= 3
    kernels = ker.kernels
    replays = [kernels.skills_replay, kernels.plan_replay, kernels.reset_replay, kernels.observe_replay]
    assert [r.captures for r in replays] == [int(graph)] * len(replays)


def test_free_running_envs_stay_together():
    """Without re-synchronising the simulators: over 10 steps with resets the physics amplifies the last-bit
    differences of the kernels' start states (a box settling on its support: up to ~1e-2 m/s for a step, then
    damped), nothing more; dones stay identical."""
    ref, ker = make_pair("lh1", n=8)
    g = torch.Generator().manual_seed(0)
    for step in range(10):
        if step == 2:
            for env in (ref, ker):
                env.episode_length_buf[:4] = env.max_episode_length - 1
        a = 0.3 * torch.randn(8, ref.num_actions, generator=g)
        (o_r, r_r, d_r, _), (o_k, r_k, d_k, _) = ref.step(a), ker.step(a)
        close(d_r, d_k, f"{step} dones")
        close(r_r, r_k, f"{step} reward", atol=1e-3, rtol=1e-3)
        assert_obs_close(o_r, o_k, ref, atol=5e-2, height_flips=8 * 8)
        for name in ("qpos", "qvel"):
            close(getattr(ref.sim, name), getattr(ker.sim, name), f"{step} sim.{name}", atol=5e-2, rtol=1e-3)


def test_a_name_binds_one_tensor():
    """Two tensors under one name would let a kernel read the other's values: binding a name twice is refused."""
    b = Bindings()
    b.add("grasped", lambda: torch.zeros(3, dtype=torch.bool))
    with pytest.raises(ValueError, match="'grasped' is already bound"):
        b.add("grasped", lambda: torch.ones(3, dtype=torch.bool))


def test_rebound_tensors_are_followed():
    """rsl_rl's runner re-binds ``episode_length_buf`` (random initial lengths): the kernels follow the new tensor
    (one more capture) and the env still steps like the reference."""
    ref, ker = make_pair("follow", n=4)
    before = ker.kernels.plan_replay.captures
    for env in (ref, ker):
        env.episode_length_buf = torch.tensor([0, 1, env.max_episode_length - 1, 5])
    a = torch.zeros(4, ref.num_actions)
    (_, r_r, d_r, _), (_, r_k, d_k, _) = ref.step(a), ker.step(a)
    close(d_r, d_k, "dones")
    assert d_k.tolist() == [False, False, True, False]
    close(r_r, r_k, "reward", atol=1e-5)
    assert ker.kernels.plan_replay.captures == before + 1
    ker.step(a)
    assert ker.kernels.plan_replay.captures == before + 1


def test_training_step_with_kernels_has_no_host_syncing_ops(tmp_path):
    """The switch on: a rollout step of training still never needs a value on the host (see test_env)."""
    from conftest import train_cfg
    from test_env import _SyncRecorder

    import alas.train

    cfg = train_cfg(tmp_path, "task=lh1", "num_envs=4", "task.layout.pool_size=16", "sim.env_kernels=true")
    env = alas.envs.make_env(cfg, 4, "cpu", seed=0)
    runner = alas.train.make_runner(cfg, env, log_dir=str(tmp_path), device="cpu")
    runner.logger.init_logging_writer()
    runner.alg.train_mode()
    obs = env.get_observations()
    with torch.inference_mode():
        for t in range(6):
            if t == 3:
                env.episode_length_buf[:2] = env.max_episode_length
            with _SyncRecorder() as rec:
                actions = runner.alg.act(obs)
                obs, rewards, dones, extras = env.step(actions)
                runner.alg.process_env_step(obs, rewards, dones, extras)
                runner.logger.process_env_step(rewards, dones, extras, None)
            assert rec.found == [], rec.found
    assert env.episode.max() > 1
    runner.logger.close()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_kernels_on_cuda_step_like_the_reference_without_host_syncs():
    """On a GPU (the CUDA graphs): 20 LH1 steps with resets agree with the torch reference, the simulators
    re-synchronised after each step (GPU contact order may differ between the two envs: looser tolerances); no
    host synchronisation inside a step; each launch sequence (the skill kernels' too) captured once."""
    n = 256
    ref, ker = make_pair("lh1", n=n, device="cuda:0")
    g = torch.Generator().manual_seed(0)
    resets = 0
    for step in range(20):
        copy_physics(ref, ker)
        if step == 3:
            for env in (ref, ker):
                env.episode_length_buf[:16] = env.max_episode_length - 1
        a = (0.8 * torch.randn(n, ref.num_actions, generator=g)).cuda()
        o_r, r_r, d_r, _ = ref.step(a)
        torch.cuda.synchronize()
        torch.cuda.set_sync_debug_mode("error")
        try:
            o_k, r_k, d_k, _ = ker.step(a)
        finally:
            torch.cuda.set_sync_debug_mode(0)
        close(d_r, d_k, f"{step} dones")
        close(r_r, r_k, f"{step} reward", atol=1e-4, rtol=1e-4)
        assert_obs_close(o_r, o_k, ref, atol=1e-3, height_flips=n * 8)
        assert_states_close(ref, ker, atol=1e-4, sim_atol=1e-3)
        resets += int(d_r.sum())
    assert resets >= 16
    kernels = ker.kernels
    replays = (kernels.skills_replay, kernels.plan_replay, kernels.reset_replay, kernels.observe_replay)
    assert [r.captures for r in replays] == [1, 1, 1, 1]
