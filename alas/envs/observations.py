"""Observation streams: the self window, the env window and the privileged critic group.

Every frame is stored in world-aligned form relative to that frame's pelvis
(vectors) plus that frame's absolute rotations; on read, all ``T`` frames are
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
| waypoints    | 2W  | m, next W path points (Follow; else zeros) minus pelvis, heading frame XY |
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

from alas.envs.rotations import mat_to_6d, quat_to_mat, rotate_z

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
    """Ring-free history of T raw frames per world (shifted each step; T is small).

    Raw self frame: [root_z(1), root_quat(4), linvel_w(3), angvel_w(3), qj(69), qdj(69), body_rel_w(69)].
    Raw env frame: [skill(4), wp_rel_w(2W), obj_rel_w(3), obj_quat(4), obj_half(3), obj_vel_w(3),
    target_rel_w(3), heights(G^2)].
    """

    def __init__(self, n: int, t: int, num_waypoints: int, grid: int, device: str):
        self.t, self.w, self.g = t, num_waypoints, grid
        self.self_raw = torch.zeros(n, t, 1 + 4 + 3 + 3 + 69 + 69 + 69, device=device)
        self.env_raw = torch.zeros(n, t, 4 + 2 * num_waypoints + 3 + 4 + 3 + 3 + 3 + grid * grid, device=device)

    def push(self, self_frame: torch.Tensor, env_frame: torch.Tensor, refill: torch.Tensor) -> None:
        """Append the current frames (N, D); worlds in ``refill`` (N,) get T copies (after a reset)."""
        self.self_raw = torch.cat([self.self_raw[:, 1:], self_frame[:, None]], 1)
        self.env_raw = torch.cat([self.env_raw[:, 1:], env_frame[:, None]], 1)
        m = refill[:, None, None]
        self.self_raw = torch.where(m, self_frame[:, None].expand_as(self.self_raw), self.self_raw)
        self.env_raw = torch.where(m, env_frame[:, None].expand_as(self.env_raw), self.env_raw)

    def self_obs(self) -> torch.Tensor:
        """(N, T, 220) self window in the current heading frame."""
        r = self.self_raw
        yaw = _yaw_of(r[:, -1, 1:5])[:, None]  # (N, 1) current heading
        rot = _relative_6d(r[..., 1:5], yaw)
        lin = rotate_z(r[..., 5:8], -yaw)
        ang = rotate_z(r[..., 8:11], -yaw)
        body = rotate_z(r[..., 149:218].unflatten(-1, (23, 3)), -yaw[..., None]).flatten(-2)
        return torch.cat([r[..., 0:1], rot, lin, ang, r[..., 11:149], body], -1)

    def env_obs(self) -> torch.Tensor:
        """(N, T, d_env) env window in the current heading frame."""
        r, w = self.env_raw, self.w
        yaw = _yaw_of(self.self_raw[:, -1, 1:5])[:, None]
        i = 4
        wp = rotate_z(r[..., i:i + 2 * w].unflatten(-1, (w, 2)), -yaw[..., None]).flatten(-2)
        i += 2 * w
        obj = rotate_z(r[..., i:i + 3], -yaw)
        rot = _relative_6d(r[..., i + 3:i + 7], yaw)
        half = r[..., i + 7:i + 10]
        vel = rotate_z(r[..., i + 10:i + 13], -yaw)
        tgt = rotate_z(r[..., i + 13:i + 16], -yaw)
        heights = r[..., i + 16:]
        return torch.cat([r[..., :4], wp, obj, rot, half, vel, tgt, heights], -1)


def _yaw_of(q: torch.Tensor) -> torch.Tensor:
    w, x, y, z = q.unbind(-1)
    return torch.atan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))


def _relative_6d(q: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """6D of Rz(-yaw) R(q) for (..., 4) quats and yaw broadcastable to q's leading dims."""
    m = quat_to_mat(q)
    c, s = torch.cos(-yaw), torch.sin(-yaw)
    rows = torch.stack([c[..., None] * m[..., 0, :] - s[..., None] * m[..., 1, :],
                        s[..., None] * m[..., 0, :] + c[..., None] * m[..., 1, :], m[..., 2, :]], -2)
    return mat_to_6d(rows)
