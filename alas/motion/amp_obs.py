"""AMP observations: per-frame motion features of the humanoid (TokenHSI's ``build_amp_observations``) and their
K-frame windows.

One function, :func:`amp_features`, turns a batch of humanoid states into features; the simulator
(:func:`frame_from_sim`, what ``HSIEnv.amp_frame`` returns) and the motion clips (:func:`clip_features`) only gather
its inputs, so expert and policy features come from the same code.

A frame's features (``FIELDS``, ``FRAME_DIM`` = 166 values), in the heading frame of the root (world Z up, rotated
about +z by minus the root's heading: the yaw of the pelvis x axis projected on the ground, TokenHSI's
``calc_heading``):

- ``root_height`` (1) m: the pelvis height above z = 0 (the room's floor);
- ``root_rot`` (6): the pelvis orientation in the heading frame as its tangent (x axis) and normal (z axis),
  TokenHSI's ``quat_to_tan_norm``;
- ``root_lin_vel`` (3) m/s and ``root_ang_vel`` (3) rad/s: the pelvis velocities in the heading frame;
- ``dof_pos`` (69) rad and ``dof_vel`` (69) rad/s: the hinge angles and rates in ``JOINT_NAMES`` order (``qpos[7:]``,
  ``qvel[6:]``);
- ``key_pos`` (15) m: ``KEY_BODIES`` (hands, feet, head) relative to the pelvis, in the heading frame.

A window (:class:`FrameWindow`) stacks the last K frames of each world oldest first, (N, K, d); a world that was
just reset has K copies of its current frame. The discriminator's frames keep only the features some clip moves
(:func:`moving_features`: 101 of the 166 with the bundled clips).
"""

from __future__ import annotations

import numpy as np
import torch

from alas.envs.humanoid import BODY_NAMES, NUM_DOF
from alas.envs.rotations import mat_heading, quat_to_mat, rotate_z

KEY_BODIES: tuple[str, ...] = ("L_Hand", "R_Hand", "L_Ankle", "R_Ankle", "Head")
"""Bodies whose positions relative to the root enter the features (the env's hands and feet, and the head)."""
KEY_IDS: tuple[int, ...] = tuple(BODY_NAMES.index(b) for b in KEY_BODIES)
FIELDS: tuple[tuple[str, int], ...] = (
    ("root_height", 1),
    ("root_rot", 6),
    ("root_lin_vel", 3),
    ("root_ang_vel", 3),
    ("dof_pos", NUM_DOF),
    ("dof_vel", NUM_DOF),
    ("key_pos", 3 * len(KEY_BODIES)),
)
FRAME_DIM = sum(d for _, d in FIELDS)  # 166


def amp_features(
    root_pos: torch.Tensor,
    root_quat: torch.Tensor,
    root_lin_vel: torch.Tensor,
    root_ang_vel: torch.Tensor,
    dof_pos: torch.Tensor,
    dof_vel: torch.Tensor,
    key_pos: torch.Tensor,
) -> torch.Tensor:
    """(..., FRAME_DIM) features (module docstring) of humanoid states given in the world frame.

    ``root_pos`` (..., 3) m and ``root_quat`` (..., 4) (w, x, y, z): the pelvis; ``root_lin_vel`` (..., 3) m/s and
    ``root_ang_vel`` (..., 3) rad/s: its velocities in the WORLD frame; ``dof_pos`` / ``dof_vel`` (..., 69) rad,
    rad/s; ``key_pos`` (..., len(KEY_BODIES), 3) m, world positions of ``KEY_BODIES``."""
    rot = quat_to_mat(root_quat)  # (..., 3, 3), columns: the pelvis axes in the world
    yaw = mat_heading(rot)  # (...,)
    local = lambda v, y=yaw: rotate_z(v, -y)  # noqa: E731  world -> heading frame
    tan, norm = local(rot[..., :, 0]), local(rot[..., :, 2])
    key = local(key_pos - root_pos[..., None, :], yaw[..., None])  # (..., B, 3)
    return torch.cat(
        [root_pos[..., 2:3], tan, norm, local(root_lin_vel), local(root_ang_vel), dof_pos, dof_vel, key.flatten(-2)], -1
    )


def frame_from_sim(qpos: torch.Tensor, qvel: torch.Tensor, body_pos: torch.Tensor) -> torch.Tensor:
    """(N, FRAME_DIM) features of simulator states: ``qpos`` (N, >= 76) and ``qvel`` (N, >= 75) with the humanoid's
    free joint first, then its 69 hinges; ``body_pos`` (N, 24, 3) m, world positions of the bodies in
    ``BODY_NAMES`` order (``xpos`` of those bodies). MuJoCo's free-joint angular velocity ``qvel[3:6]`` is in the
    pelvis frame; it is turned into the world frame here."""
    quat = qpos[:, 3:7]
    ang_world = (quat_to_mat(quat) @ qvel[:, 3:6, None])[..., 0]
    return amp_features(
        qpos[:, 0:3],
        quat,
        qvel[:, 0:3],
        ang_world,
        qpos[:, 7 : 7 + NUM_DOF],
        qvel[:, 6 : 6 + NUM_DOF],
        body_pos[:, list(KEY_IDS)],
    )


def clip_features(clip, model=None, device: str | torch.device = "cpu") -> torch.Tensor:
    """(F, FRAME_DIM) float32 features of every frame of ``clip`` (an :class:`alas.motion.clips.Clip`): its root
    pose and finite-difference velocities (world frame), joint angles and rates, and the key bodies' positions by
    MuJoCo forward kinematics (:func:`alas.motion.clips.body_positions` on ``model``, default: the default
    humanoid)."""
    from alas.motion.clips import body_positions

    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32, device=device)  # noqa: E731
    bodies = body_positions(clip, model)[:, list(KEY_IDS)]  # (F, B, 3)
    return amp_features(
        t(clip.root_pos),
        t(clip.root_quat),
        t(clip.root_lin_vel),
        t(clip.root_ang_vel),
        t(clip.dof_pos),
        t(clip.dof_vel),
        t(bodies),
    )


def moving_features(frames: torch.Tensor, tol: float = 1.0e-6) -> torch.Tensor:
    """(d',) int64 indices, ascending, of the features that vary over ``frames`` (F, FRAME_DIM): all frames of a
    clip set. A feature that no clip moves (a joint its source skeleton lacks, held at 0 with rate 0; the heading
    frame's zero tangent y) carries no style, and a PD-driven body never holds it exactly, so it alone would let
    a discriminator tell every policy window from the clips: the discriminator sees only these features."""
    spread = frames.amax(0) - frames.amin(0)  # (FRAME_DIM,)
    return torch.nonzero(spread > tol).flatten()


class FrameWindow:
    """The last ``window`` frames of each of ``num_envs`` worlds, oldest first: (N, K, d).

    Updated in place (inside ``torch.inference_mode`` too, without host syncs): :meth:`reset` fills every world's
    window with its current frame; :meth:`push` appends the newest frame and refills the worlds that were just
    reset (``dones``) with it."""

    def __init__(self, num_envs: int, window: int, dim: int = FRAME_DIM, device: str | torch.device = "cpu"):
        if window < 1:
            raise ValueError(f"AMP window must be >= 1 frame, got {window}")
        self.buf = torch.zeros(num_envs, window, dim, device=device)  # (N, K, d)

    def reset(self, frame: torch.Tensor) -> torch.Tensor:
        """Every world's window = K copies of ``frame`` (N, d); returns the windows (N, K, d)."""
        self.buf.copy_(frame[:, None].expand_as(self.buf))
        return self.buf

    def push(self, frame: torch.Tensor, dones: torch.Tensor) -> torch.Tensor:
        """Append ``frame`` (N, d) (the state after a step); worlds with ``dones`` (N,) start afresh from it.
        Returns the windows (N, K, d) (the buffer itself: copy what must outlive the next push)."""
        shifted = torch.cat([self.buf[:, 1:], frame[:, None]], 1)
        self.buf.copy_(torch.where(dones.bool()[:, None, None], frame[:, None].expand_as(shifted), shifted))
        return self.buf
