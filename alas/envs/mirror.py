"""SMPL left/right mirror maps for actions and both observation windows.

The mirror is the reflection y -> -y of the heading frame (x forward, z up).
Under it, body L_X swaps with R_X; a hinge about local x or z flips sign, one
about y keeps it (``JOINT_NAMES`` order); polar vectors flip their y
component; angular velocity (a pseudo-vector) flips x and z; a rotation R
becomes M R M (its 6D columns flip as (+,-,+) and (-,+,-)); the height map's
columns (its y index) reverse. Every map is a fixed permutation plus signs, so
applying it twice is the identity.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from alas.envs.humanoid import ACTUATED_BODIES, BODY_NAMES
from alas.envs.observations import SELF_FIELDS, field_slices


def _mirror_name(b: str) -> str:
    return "R_" + b[2:] if b.startswith("L_") else "L_" + b[2:] if b.startswith("R_") else b


def joint_map() -> tuple[list[int], list[float]]:
    """(perm, sign) of the 69 hinges: mirrored[i] = sign[i] * q[perm[i]]."""
    perm, sign = [], []
    for b in ACTUATED_BODIES:
        j = ACTUATED_BODIES.index(_mirror_name(b))
        perm += [3 * j, 3 * j + 1, 3 * j + 2]
        sign += [-1.0, 1.0, -1.0]
    return perm, sign


class _Builder:
    def __init__(self):
        self.perm: list[int] = []
        self.sign: list[float] = []

    def same(self, sl: slice):
        self.perm += list(range(sl.start, sl.stop))
        self.sign += [1.0] * (sl.stop - sl.start)

    def vec(self, sl: slice, pattern):
        k = len(pattern)
        for i in range(sl.start, sl.stop, k):
            self.perm += list(range(i, i + k))
            self.sign += list(pattern)

    def joints(self, sl: slice):
        p, s = joint_map()
        self.perm += [sl.start + i for i in p]
        self.sign += s

    def bodies(self, sl: slice):
        names = BODY_NAMES[1:]
        for b in names:
            j = names.index(_mirror_name(b))
            self.perm += [sl.start + 3 * j, sl.start + 3 * j + 1, sl.start + 3 * j + 2]
            self.sign += [1.0, -1.0, 1.0]

    def grid(self, sl: slice, g: int):
        for ix in range(g):
            for iy in range(g):
                self.perm.append(sl.start + ix * g + (g - 1 - iy))
                self.sign.append(1.0)

    def swap2(self, sl: slice):
        self.perm += [sl.start + 1, sl.start]
        self.sign += [1.0, 1.0]

    def tensors(self, device):
        return (
            torch.tensor(self.perm, dtype=torch.long, device=device),
            torch.tensor(self.sign, dtype=torch.float32, device=device),
        )


ROT6D = (1.0, -1.0, 1.0, -1.0, 1.0, -1.0)
POLAR = (1.0, -1.0, 1.0)
AXIAL = (-1.0, 1.0, -1.0)


class Mirror:
    """Mirror maps for the env's observation layout (``env_fields``, ``critic_fields``) on ``device``."""

    def __init__(self, env_fields, grid: int, device, critic_fields):
        b = _Builder()
        s = field_slices(SELF_FIELDS)
        b.same(s["root_height"]), b.vec(s["root_rot"], ROT6D), b.vec(s["root_linvel"], POLAR)
        b.vec(s["root_angvel"], AXIAL), b.joints(s["joint_pos"]), b.joints(s["joint_vel"]), b.bodies(s["body_pos"])
        self.self_perm, self.self_sign = b.tensors(device)
        b = _Builder()
        e = field_slices(env_fields)
        b.same(e["skill"]), b.vec(e["waypoints"], (1.0, -1.0)), b.vec(e["object_pos"], POLAR)
        b.vec(e["object_rot"], ROT6D), b.same(e["object_size"]), b.vec(e["object_vel"], POLAR)
        b.vec(e["target_pos"], POLAR), b.grid(e["height_map"], grid)
        self.env_perm, self.env_sign = b.tensors(device)
        b = _Builder()
        c = field_slices(critic_fields)
        b.same(c["object_mass"]), b.same(c["object_friction"]), b.swap2(c["hand_box"])
        b.same(c["subtask_time_left"]), b.same(c["episode_time_left"]), b.same(c["path_progress"])
        if "plan_progress" in c:
            b.same(c["plan_progress"])
        self.critic_perm, self.critic_sign = b.tensors(device)
        p, sg = joint_map()
        self.act_perm = torch.tensor(p, dtype=torch.long, device=device)
        self.act_sign = torch.tensor(sg, dtype=torch.float32, device=device)

    def actions(self, a: torch.Tensor) -> torch.Tensor:
        """(..., 69) mirrored actions."""
        return a[..., self.act_perm] * self.act_sign

    def obs(self, obs: TensorDict) -> TensorDict:
        """Mirror every group of an observation TensorDict (``self``, ``env``, ``critic``)."""
        out = {
            "self": obs["self"][..., self.self_perm] * self.self_sign,
            "env": obs["env"][..., self.env_perm] * self.env_sign,
            "critic": obs["critic"][..., self.critic_perm] * self.critic_sign,
        }
        return TensorDict(out, batch_size=obs.batch_size, device=obs.device)
