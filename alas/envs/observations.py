"""Observation streams: the self window, the env window and the privileged critic group.

Every frame is stored in world-aligned form relative to that frame's pelvis
(vectors; rotations as their x and y axes); on read, all ``T`` frames are
rotated into the CURRENT heading frame (yaw of the pelvis' x axis), so the
past is expressed where the policy is now. Index ``T - 1`` is the current frame.

``self`` (proprioception only; nothing here changes when only an object moves):

| field        | dim | unit / frame                                                   |
|--------------|-----|----------------------------------------------------------------|
| root_height  | 1   | m, pelvis z above the world floor (z = 0); the height map gives the surface under the feet |
| root_rot     | 6   | pelvis rotation relative to the current heading, 6D (two matrix columns) |
| root_linvel  | 3   | m/s, pelvis velocity, current heading frame                    |
| root_angvel  | 3   | rad/s, pelvis angular velocity, current heading frame          |
| joint_pos    | 69  | rad, hinge angles in ``JOINT_NAMES`` order                     |
| joint_vel    | 69  | rad/s                                                          |
| body_pos     | 69  | m, 23 non-root bodies minus that frame's pelvis, current heading frame |

``env`` (what the current skill needs; the skill one-hot never says which
subtask of a plan this is, so a second Follow looks like the first):

| field        | dim | unit / frame                                                   |
|--------------|-----|----------------------------------------------------------------|
| skill        | 4   | one-hot follow, carry, climb, sit                              |
| waypoints    | 2W  | m, W path points from now on (Follow; else zeros) minus pelvis, heading frame XY |
| object_pos   | 3   | m, the skill's object (box for Carry, target furniture otherwise) minus pelvis |
| object_rot   | 6   | object rotation relative to the current heading, 6D            |
| object_size  | 3   | m, half extents of the object's main block                     |
| object_vel   | 3   | m/s, object velocity, heading frame (0 for furniture)          |
| target_pos   | 3   | m, the skill's goal point minus pelvis, heading frame          |
| height_map   | G^2 | m, surface height minus pelvis z on a G x G grid in that frame's heading (row-major, +x rows) |

``critic`` (current frame only): object mass (kg), object friction, left/right
hand touching the box, subtask time left (s), episode time left (s), path
progress (fraction of the Follow path's duration elapsed).
"""

from __future__ import annotations

import torch


SELF_FIELDS = (("root_height", 1), ("root_rot", 6), ("root_linvel", 3), ("root_angvel", 3),
               ("joint_pos", 69), ("joint_vel", 69), ("body_pos", 69))
CRITIC_FIELDS = (("object_mass", 1), ("object_friction", 1), ("hand_box", 2), ("subtask_time_left", 1),
                 ("episode_time_left", 1), ("path_progress", 1))


def env_fields(num_waypoints: int, grid: int) -> tuple[tuple[str, int], ...]:
    return (("skill", 4), ("waypoints", 2 * num_waypoints), ("object_pos", 3), ("object_rot", 6),
            ("object_size", 3), ("object_vel", 3), ("target_pos", 3), ("height_map", grid * grid))


def field_slices(fields) -> dict[str, slice]:
    out, i = {}, 0
    for name, dim in fields:
        out[name] = slice(i, i + dim)
        i += dim
    return out


class History:
    """The last T raw frames per world (shifted each step; T is small), and their heading-frame views.

    Raw frames keep every vector in world orientation (relative to that frame's pelvis) in one
    contiguous block, so re-expressing all T frames in the current heading is one rotation:
    self raw = [root_z (1), joint_pos (69), joint_vel (69), vec3 x 27: pelvis x axis, pelvis y axis
    (the 6D rotation), linvel, angvel, 23 body offsets]; env raw = [skill (4), height_map (G^2),
    object_size (3), waypoints (W x 2), vec3 x 5: object_pos, object x axis, object y axis,
    object_vel, target_pos]. Build frames with ``self_frame`` / ``env_frame``.
    """

    def __init__(self, n: int, t: int, num_waypoints: int, grid: int, device: str):
        self.t, self.w, self.g = t, num_waypoints, grid
        self.self_raw = torch.zeros(n, t, 1 + 69 + 69 + 27 * 3, device=device)
        self.env_raw = torch.zeros(n, t, 4 + grid * grid + 3 + 2 * num_waypoints + 5 * 3, device=device)

    @staticmethod
    def self_frame(root_z, joint_pos, joint_vel, rot_w, linvel_w, angvel_w, body_rel_w) -> torch.Tensor:
        """(N, 220) raw self frame; ``rot_w`` (N, 3, 3) pelvis rotation, ``body_rel_w`` (N, 23, 3)."""
        vec = torch.cat([rot_w[..., :, 0:1].mT, rot_w[..., :, 1:2].mT, linvel_w[:, None], angvel_w[:, None],
                         body_rel_w], 1)  # (N, 27, 3)
        return torch.cat([root_z[:, None], joint_pos, joint_vel, vec.flatten(1)], -1)

    @staticmethod
    def env_frame(skill, heights, obj_half, waypoints_rel_w, obj_rel_w, obj_rot_w, obj_vel_w, target_rel_w):
        """Raw env frame; ``waypoints_rel_w`` (N, W, 2), ``obj_rot_w`` (N, 3, 3), other vectors (N, 3)."""
        vec = torch.stack([obj_rel_w, obj_rot_w[..., :, 0], obj_rot_w[..., :, 1], obj_vel_w, target_rel_w], 1)
        return torch.cat([skill, heights, obj_half, waypoints_rel_w.flatten(1), vec.flatten(1)], -1)

    def push(self, self_frame: torch.Tensor, env_frame: torch.Tensor, refill: torch.Tensor) -> None:
        """Append the current frames (N, D); worlds in ``refill`` (N,) get T copies (after a reset)."""
        self.self_raw = torch.cat([self.self_raw[:, 1:], self_frame[:, None]], 1)
        self.env_raw = torch.cat([self.env_raw[:, 1:], env_frame[:, None]], 1)
        m = refill[:, None, None]
        self.self_raw = torch.where(m, self_frame[:, None].expand_as(self.self_raw), self.self_raw)
        self.env_raw = torch.where(m, env_frame[:, None].expand_as(self.env_raw), self.env_raw)

    def _heading_cs(self) -> tuple[torch.Tensor, torch.Tensor]:
        """cos, sin (N, 1, 1) of minus the current heading (yaw of the pelvis x axis)."""
        x_axis = self.self_raw[:, -1, 139:142]
        yaw = torch.atan2(x_axis[:, 1], x_axis[:, 0])[:, None, None]
        return torch.cos(-yaw), torch.sin(-yaw)

    @staticmethod
    def _rotate(v: torch.Tensor, c: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """Rotate (N, T, K, 2 or 3) vectors by the angle whose cos / sin are ``c``, ``s`` (N, 1, 1)."""
        x, y = v[..., 0], v[..., 1]
        xy = torch.stack([c * x - s * y, s * x + c * y], -1)
        return torch.cat([xy, v[..., 2:]], -1)

    def self_obs(self) -> torch.Tensor:
        """(N, T, 220) self window in the current heading frame, in ``SELF_FIELDS`` order."""
        r = self.self_raw
        c, s = self._heading_cs()
        vec = self._rotate(r[..., 139:].unflatten(-1, (27, 3)), c, s)  # (N, T, 27, 3)
        return torch.cat([r[..., 0:1], vec[..., 0:2, :].flatten(-2), vec[..., 2, :], vec[..., 3, :],
                          r[..., 1:139], vec[..., 4:, :].flatten(-2)], -1)

    def env_obs(self) -> torch.Tensor:
        """(N, T, d_env) env window in the current heading frame, in ``env_fields`` order."""
        r, w, g2 = self.env_raw, self.w, self.g * self.g
        c, s = self._heading_cs()
        i = 4 + g2 + 3
        wp = self._rotate(r[..., i:i + 2 * w].unflatten(-1, (w, 2)), c, s).flatten(-2)
        vec = self._rotate(r[..., i + 2 * w:].unflatten(-1, (5, 3)), c, s)  # (N, T, 5, 3)
        return torch.cat([r[..., :4], wp, vec[..., 0, :], vec[..., 1:3, :].flatten(-2), r[..., 4 + g2:i],
                          vec[..., 3, :], vec[..., 4, :], r[..., 4:4 + g2]], -1)
