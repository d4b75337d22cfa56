"""Batched rotation helpers (torch). Quaternions are MuJoCo's (w, x, y, z)."""

from __future__ import annotations

import torch


def yaw_quat(yaw: torch.Tensor) -> torch.Tensor:
    """(...,) yaw about +z -> (..., 4) quaternion."""
    h = 0.5 * yaw
    z = torch.zeros_like(h)
    return torch.stack([torch.cos(h), z, z, torch.sin(h)], -1)


def yaw_mat(yaw: torch.Tensor) -> torch.Tensor:
    """(...,) yaw about +z -> (..., 3, 3) rotation matrices."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    z, o = torch.zeros_like(yaw), torch.ones_like(yaw)
    return torch.stack([c, -s, z, s, c, z, z, z, o], -1).unflatten(-1, (3, 3))


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a * b of (..., 4) quaternions."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def quat_conj(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) conjugate (w, -x, -y, -z): the inverse of a unit quaternion."""
    return torch.cat([q[..., :1], -q[..., 1:]], -1)


def quat_to_mat(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) unit quaternions (w, x, y, z) -> (..., 3, 3) rotation matrices (columns = the rotated frame's axes)."""
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        -1,
    ).unflatten(-1, (3, 3))


def mat_heading(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (...,) yaw of the body's x axis projected on the ground plane."""
    return torch.atan2(m[..., 1, 0], m[..., 0, 0])


def rotate_z(v: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """Rotate (..., 3) or (..., 2) vectors by ``yaw`` (broadcast over the leading dims) about +z."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    x, y = v[..., 0], v[..., 1]
    xy = torch.stack([c * x - s * y, s * x + c * y], -1)
    return torch.cat([xy, v[..., 2:]], -1) if v.shape[-1] == 3 else xy


def mat_to_6d(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6): the first two columns (tangent-normal 6D representation)."""
    return torch.cat([m[..., :, 0], m[..., :, 1]], -1)
