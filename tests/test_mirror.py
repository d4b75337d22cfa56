"""Left/right mirror maps: involutions, joint pairing and signs, and agreement with the simulator
(a humanoid state mirrored in the world, y -> -y, observes as the mirror of the original observation)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import compose_cfg
from tensordict import TensorDict

import alas.envs
from alas.envs.humanoid import ACTUATED_BODIES, BODY_NAMES, JOINT_NAMES
from alas.envs.mirror import Mirror, joint_map
from alas.envs.observations import CRITIC_FIELDS, SELF_FIELDS, env_fields, field_slices
from alas.envs.rotations import quat_mul, yaw_quat
from alas.envs.scene import SLOTS, park_position

REPO = Path(__file__).resolve().parents[1]
W, G = 10, 7
FIELDS = env_fields(W, G)
D_ENV = sum(d for _, d in FIELDS)
D_SELF = sum(d for _, d in SELF_FIELDS)
D_CRIT = sum(d for _, d in CRITIC_FIELDS)


@pytest.fixture(scope="module")
def mirror():
    return Mirror(FIELDS, G, "cpu", CRITIC_FIELDS)


def random_obs(n=5, t=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "self": torch.randn(n, t, D_SELF, generator=g),
            "env": torch.randn(n, t, D_ENV, generator=g),
            "critic": torch.randn(n, D_CRIT, generator=g),
        },
        batch_size=[n],
    )


def test_maps_are_signed_permutations(mirror):
    for perm, sign, d in (
        (mirror.self_perm, mirror.self_sign, D_SELF),
        (mirror.env_perm, mirror.env_sign, D_ENV),
        (mirror.critic_perm, mirror.critic_sign, D_CRIT),
        (mirror.act_perm, mirror.act_sign, 69),
    ):
        assert perm.shape == (d,) and sorted(perm.tolist()) == list(range(d))
        assert set(sign.abs().tolist()) == {1.0}
        # an involution: perm o perm = id and the signs agree along each pair
        assert torch.equal(perm[perm], torch.arange(d))
        assert torch.equal(sign[perm] * sign, torch.ones(d))


def test_obs_and_action_mirrors_are_involutions(mirror):
    obs = random_obs()
    twice = mirror.obs(mirror.obs(obs))
    for k in ("self", "env", "critic"):
        assert torch.equal(twice[k], obs[k]), k
        assert not torch.equal(mirror.obs(obs)[k], obs[k]), k
    a = torch.randn(7, 69)
    assert torch.equal(mirror.actions(mirror.actions(a)), a)
    assert not torch.equal(mirror.actions(a), a)


def unit(name):
    a = torch.zeros(69)
    a[JOINT_NAMES.index(name)] = 1.0
    return a


@pytest.mark.parametrize(
    "src, dst, sign",
    [
        ("L_Hip_y", "R_Hip_y", 1.0),
        ("L_Hip_x", "R_Hip_x", -1.0),
        ("L_Hip_z", "R_Hip_z", -1.0),
        ("R_Knee_y", "L_Knee_y", 1.0),
        ("L_Shoulder_z", "R_Shoulder_z", -1.0),
        ("L_Elbow_x", "R_Elbow_x", -1.0),
        ("Torso_y", "Torso_y", 1.0),
        ("Torso_x", "Torso_x", -1.0),
        ("Head_z", "Head_z", -1.0),
    ],
)
def test_action_mirror_pairs_left_and_right(mirror, src, dst, sign):
    out = mirror.actions(unit(src))
    expect = sign * unit(dst)
    assert torch.equal(out, expect), (src, out.nonzero().tolist())


def test_every_left_joint_maps_to_its_right_joint():
    perm, sign = joint_map()
    for i, name in enumerate(JOINT_NAMES):
        src = JOINT_NAMES[perm[i]]
        body, axis = name.rsplit("_", 1)
        sbody, saxis = src.rsplit("_", 1)
        assert saxis == axis
        if body.startswith("L_"):
            assert sbody == "R_" + body[2:]
        elif body.startswith("R_"):
            assert sbody == "L_" + body[2:]
        else:
            assert sbody == body
        assert sign[i] == (1.0 if axis == "y" else -1.0)
    assert len(ACTUATED_BODIES) * 3 == len(JOINT_NAMES) == 69


def test_field_maps(mirror):
    """Spot checks per field: body swaps, velocity signs, waypoint y, grid columns, hand flags."""
    s, e, c = field_slices(SELF_FIELDS), field_slices(FIELDS), field_slices(CRITIC_FIELDS)
    obs = random_obs(n=1, t=1)
    m = mirror.obs(obs)
    so, sm = obs["self"][0, 0], m["self"][0, 0]
    assert sm[s["root_height"]].item() == so[s["root_height"]].item()
    lin, ang = s["root_linvel"].start, s["root_angvel"].start
    assert sm[lin : lin + 3].tolist() == [so[lin].item(), -so[lin + 1].item(), so[lin + 2].item()]
    assert sm[ang : ang + 3].tolist() == [-so[ang].item(), so[ang + 1].item(), -so[ang + 2].item()]
    names = BODY_NAMES[1:]
    b0 = s["body_pos"].start
    lh, rh = names.index("L_Hand"), names.index("R_Hand")
    assert (
        sm[b0 + 3 * rh : b0 + 3 * rh + 3].tolist()
        == (so[b0 + 3 * lh : b0 + 3 * lh + 3] * torch.tensor([1, -1, 1.0])).tolist()
    )
    eo, em = obs["env"][0, 0], m["env"][0, 0]
    w0 = e["waypoints"].start
    assert em[w0 : w0 + 4].tolist() == [eo[w0].item(), -eo[w0 + 1].item(), eo[w0 + 2].item(), -eo[w0 + 3].item()]
    hm = e["height_map"]
    grid = eo[hm].view(G, G)  # rows: x index, columns: y index
    assert torch.equal(em[hm].view(G, G), grid.flip(1))
    assert torch.equal(em[e["skill"]], eo[e["skill"]]) and torch.equal(em[e["object_size"]], eo[e["object_size"]])
    co, cm = obs["critic"][0], m["critic"][0]
    assert cm[c["hand_box"]].tolist() == co[c["hand_box"]].flip(0).tolist()


# ---------------------------------------------------------------------------------- against the simulator


@pytest.fixture(scope="module")
def env():
    return alas.envs.make_env(compose_cfg("task=follow"), 2, "cpu", seed=0)


def _mirror_quat(q):
    """Quaternion of M R M for the reflection M = diag(1, -1, 1): (w, -x, y, -z)."""
    return q * torch.tensor([1.0, -1.0, 1.0, -1.0])


def test_mirrored_world_state_observes_as_the_mirrored_observation(env):
    """World 1 holds the mirror image of world 0 (humanoid, box, path, target; furniture parked).

    Root: position y -> -y, orientation M R M, linear velocity (x, -y, z), local angular velocity
    (-x, y, -z); joints through ``mirror.joint_map``. Every observation group of world 1 must equal the
    env's mirror map applied to world 0's (1e-4), which checks the map's signs against MuJoCo.
    """
    s = env.sim
    everyone = torch.ones(2, dtype=torch.bool)
    g = torch.Generator().manual_seed(3)
    perm, sign = joint_map()
    perm, sign = torch.tensor(perm), torch.tensor(sign)
    bq = env.ids.box_qpos

    qpos, qvel = torch.zeros_like(s.qpos), torch.zeros_like(s.qvel)
    tilt = torch.nn.functional.normalize(torch.tensor([1.0, 0.08, -0.05, 0.0]), dim=0)
    qpos[0, :3] = torch.tensor([1.0, 0.8, 0.92])
    qpos[0, 3:7] = quat_mul(yaw_quat(torch.tensor(0.7)), tilt)
    qpos[0, 7:76] = env.stand_q + 0.2 * torch.randn(69, generator=g)
    qpos[0, bq : bq + 3] = torch.tensor([1.0 + 0.25, 0.8 + 0.45, 0.2])
    qpos[0, bq + 3 : bq + 7] = yaw_quat(torch.tensor(0.3))
    qvel[0, :75] = torch.randn(75, generator=g)
    qpos[1] = qpos[0]
    qpos[1, :3] *= torch.tensor([1.0, -1.0, 1.0])
    qpos[1, 3:7] = _mirror_quat(qpos[0, 3:7])
    qpos[1, 7:76] = sign * qpos[0, 7:76][perm]
    qpos[1, bq : bq + 3] *= torch.tensor([1.0, -1.0, 1.0])
    qpos[1, bq + 3 : bq + 7] = _mirror_quat(qpos[0, bq + 3 : bq + 7])
    qvel[1, 0:3] = qvel[0, 0:3] * torch.tensor([1.0, -1.0, 1.0])
    qvel[1, 3:6] = qvel[0, 3:6] * torch.tensor([-1.0, 1.0, -1.0])
    qvel[1, 6:75] = sign * qvel[0, 6:75][perm]
    parked = torch.as_tensor(np.stack([park_position(x) for x in SLOTS[1:]]), dtype=torch.float32)
    mocap_pos = parked[None].expand(2, -1, -1).clone()
    mocap_quat = torch.tensor([1.0, 0, 0, 0]).expand(2, len(SLOTS) - 1, 4).clone()
    s.reset_worlds(everyone, qpos, qvel, mocap_pos, mocap_quat)

    # task state of world 1 = mirror of world 0's (same subtask, time, path mirrored)
    env.state.k[:] = 0
    env.w_path[1] = env.w_path[0] * torch.tensor([1.0, -1.0])
    env.w_path_duration[1] = env.w_path_duration[0]
    env.w_target_pos[1] = env.w_target_pos[0] * torch.tensor([1.0, -1.0, 1.0])
    env.w_target_slot[1] = env.w_target_slot[0]
    env.episode_length_buf[:] = 12
    env.sub_t0[:] = 0.1
    env.box_mass[1] = env.box_mass[0]

    obs = env._observe(everyone)
    mirrored = env.mirror.obs(obs)
    # the test is not vacuous: world 1 differs from world 0 and from a plain copy
    assert (obs["self"][1] - obs["self"][0]).abs().max() > 0.1
    assert (obs["env"][1] - obs["env"][0]).abs().max() > 0.1
    hm = field_slices(env.env_fields)["height_map"]
    assert obs["env"][0, -1, hm].max() - obs["env"][0, -1, hm].min() > 0.2  # the box shows in the height map
    s_sl = field_slices(SELF_FIELDS)
    for name, sl in s_sl.items():
        torch.testing.assert_close(
            obs["self"][1, :, sl],
            mirrored["self"][0, :, sl],
            atol=1e-4,
            rtol=0,
            msg=lambda m, name=name: f"self.{name}: {m}",
        )
    for name, sl in field_slices(env.env_fields).items():
        torch.testing.assert_close(
            obs["env"][1, :, sl],
            mirrored["env"][0, :, sl],
            atol=1e-4,
            rtol=0,
            msg=lambda m, name=name: f"env.{name}: {m}",
        )
    torch.testing.assert_close(obs["critic"][1], mirrored["critic"][0], atol=1e-4, rtol=0)
