"""Reference-state initialisation (RSI, as in DeepMimic and AMP): fresh walking starts in a random motion-clip frame.

A fraction of the fresh starts of a plan whose first subtask is Follow (the Follow task; the walking start of the LH
plans) begins in a frame of the clips instead of the standing pose: the frame's joint angles and rates, its root
height above the floor and its root velocities, with the clip's heading turned to the start's yaw and the root at
the layout's start XY. Only frames in which nothing but the feet can touch the floor are drawn
(:func:`alas.motion.clips.feet_only_on_floor`, ``FLOOR_CLEARANCE``): the env counts any other body on the floor as a
fall. Held-out trials never start from a clip frame.

The env calls :func:`apply` once where it builds its start states (``HSIEnv._reset_worlds``, right after
``Resets.standing_state``; with ``sim.env_kernels``, ``EnvKernels.reset`` between its draws and the simulator's
reset); it changes nothing unless :func:`attach` gave the env its :class:`ReferenceStarts`
(``prior.reference_starts`` > 0 with ``prior=amp``). Draws are counter-based (``alas.envs.rng``, stream
``STREAM_REFERENCE``): a world's choice depends on (seed, world, episode) only, with no host sync.

Frames: world Z up, metres, radians; quaternions (w, x, y, z); MuJoCo's free joint: ``qvel[0:3]`` world-frame linear
velocity, ``qvel[3:6]`` angular velocity in the pelvis frame.
"""

from __future__ import annotations

import numpy as np
import torch

from alas.envs import rng
from alas.envs.rotations import quat_mul, quat_to_mat, rotate_z, yaw_quat

STREAM_REFERENCE = 11  # the rng stream of these draws (the env's own streams are alas.envs.rng.STREAM_*)
FLOOR_CLEARANCE = 0.05  # m every body but the feet keeps above the floor in a frame used as a start


def twist_heading(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) -> (...,) rad, the rotation's twist about +z, ``2 atan2(q_z, q_w)`` (``alas.motion.retarget.heading``:
    the clips are normalised with it; for a pure yaw quaternion it is that yaw)."""
    return 2.0 * torch.atan2(q[..., 3], q[..., 0])


class ReferenceStarts:
    """Clip frames to start from, and the change of a batch of standing start states into them.

    ``clips``: :class:`alas.motion.clips.Clip` s at the env's rate; ``fraction`` of the eligible starts use a frame;
    ``pelvis_height`` m, the standing pose's pelvis height on flat ground (the env's standing start puts the pelvis
    that high above the start's floor, plus its lift); ``joint_lo`` / ``joint_hi`` (69,) rad, the env's joint limits.
    """

    def __init__(
        self,
        clips,
        fraction: float,
        seed: int,
        pelvis_height: float,
        joint_lo: torch.Tensor,
        joint_hi: torch.Tensor,
        model=None,
    ):
        from alas.motion.clips import feet_only_on_floor

        if not 0.0 < fraction <= 1.0:
            raise ValueError(f"reference start fraction must lie in (0, 1], got {fraction}")
        dev = joint_lo.device
        pick = [(c, feet_only_on_floor(c, FLOOR_CLEARANCE, model)) for c in clips]

        def cat(key: str) -> torch.Tensor:
            return torch.as_tensor(
                np.concatenate([getattr(c, key)[m] for c, m in pick]), dtype=torch.float32, device=dev
            )

        self.root_z, self.root_quat = cat("root_pos")[:, 2], cat("root_quat")  # (M,), (M, 4)
        self.lin_vel, self.ang_vel = cat("root_lin_vel"), cat("root_ang_vel")  # (M, 3) each, world frame
        self.dof_pos, self.dof_vel = cat("dof_pos"), cat("dof_vel")  # (M, 69) each
        if self.root_z.shape[0] == 0:
            raise ValueError(
                f"no clip frame has only the feet within {FLOOR_CLEARANCE} m of the floor; reference "
                f"starts need standing or walking frames (clips: {', '.join(c.name for c in clips)})"
            )
        self.fraction, self.seed, self.pelvis_height = float(fraction), int(seed), float(pelvis_height)
        self.lo, self.hi = joint_lo, joint_hi

    @property
    def num_frames(self) -> int:
        return self.root_z.shape[0]

    def __call__(
        self, qpos: torch.Tensor, qvel: torch.Tensor, world: torch.Tensor, episode: torch.Tensor, eligible: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Standing starts ``qpos`` (N, nq) / ``qvel`` (N, nv) (the humanoid first: free joint, 69 hinges) of worlds
        ``world`` (N,) at ``episode`` (N,), with a drawn ``fraction`` of the ``eligible`` (N,) ones replaced by clip
        frames (module docstring); the start's XY and yaw are kept. Returns new tensors (qpos, qvel)."""
        u = rng.uniform(self.seed, world, episode, STREAM_REFERENCE, 2)
        use = eligible & (u[:, 0] < self.fraction)  # (N,)
        f = (u[:, 1] * self.num_frames).long().clamp(max=self.num_frames - 1)
        turn = twist_heading(qpos[:, 3:7]) - twist_heading(self.root_quat[f])  # (N,) clip heading -> start yaw
        quat = quat_mul(yaw_quat(turn), self.root_quat[f])
        ang_world = rotate_z(self.ang_vel[f], turn)
        ang_body = (quat_to_mat(quat).transpose(-1, -2) @ ang_world[..., None])[..., 0]
        floor = qpos[:, 2] - self.pelvis_height  # the start's floor height plus the standing start's lift
        ref_q = torch.cat(
            [qpos[:, 0:2], (floor + self.root_z[f])[:, None], quat, torch.clamp(self.dof_pos[f], self.lo, self.hi)], -1
        )
        ref_v = torch.cat([rotate_z(self.lin_vel[f], turn), ang_body, self.dof_vel[f]], -1)
        nq, nv = ref_q.shape[1], ref_v.shape[1]  # 76, 75
        u2 = use[:, None]
        qpos = torch.cat([torch.where(u2, ref_q, qpos[:, :nq]), qpos[:, nq:]], -1)
        qvel = torch.cat([torch.where(u2, ref_v, qvel[:, :nv]), qvel[:, nv:]], -1)
        return qpos, qvel


def attach(env, clips, fraction: float) -> None:
    """Give ``env`` (an ``HSIEnv``) reference starts from ``clips`` for ``fraction`` of its fresh walking starts. A
    held-out env, or a plan that does not start with Follow, gets none. Raises ``ValueError`` for an env that is no
    ``HSIEnv``."""
    for attr in ("plan", "held_out", "seed", "standing_pelvis_height", "action_map", "_world", "episode"):
        if not hasattr(env, attr):
            raise ValueError(
                f"prior.reference_starts > 0 needs an HSIEnv (alas.envs.hsi_env); {type(env).__name__} "
                f"has no '{attr}' (set prior.reference_starts=0)"
            )
    if env.held_out or env.plan.skills[0] != "follow":
        return
    dev = env.device
    lo = torch.as_tensor(env.action_map.lo, dtype=torch.float32, device=dev)
    hi = torch.as_tensor(env.action_map.hi, dtype=torch.float32, device=dev)
    env.reference_starts = ReferenceStarts(clips, fraction, env.seed, env.standing_pelvis_height, lo, hi)


def apply(env, qpos: torch.Tensor, qvel: torch.Tensor, start: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The env's hook: its start states ``qpos`` (N, nq) / ``qvel`` (N, nv) for start subtasks ``start`` (N,), with
    reference starts where :func:`attach` gave it some (fresh starts, subtask 0, never held out); else unchanged."""
    ref = getattr(env, "reference_starts", None)
    if ref is None or env.held_out:
        return qpos, qvel
    return ref(qpos, qvel, env._world, env.episode, start == 0)
