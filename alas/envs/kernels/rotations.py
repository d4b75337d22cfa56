"""Rotation helpers for Warp kernels: the counterparts of ``alas.envs.rotations`` (torch), same formulas and order.

Quaternions are MuJoCo's (w, x, y, z). mujoco_warp stores them in ``wp.quat`` arrays in that order, so component 0 is
w; Warp's own quaternion builtins assume (x, y, z, w) and are never used on them. Yaws are radians about +z.
"""

from __future__ import annotations

import warp as wp


@wp.func
def quat_axis_x(q: wp.quat) -> wp.vec3:
    """The rotated frame's x axis (first matrix column) of a (w, x, y, z) unit quaternion."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return wp.vec3(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y))


@wp.func
def quat_axis_y(q: wp.quat) -> wp.vec3:
    """The rotated frame's y axis (second matrix column) of a (w, x, y, z) unit quaternion."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return wp.vec3(2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x))


@wp.func
def quat_rotate(q: wp.quat, v: wp.vec3) -> wp.vec3:
    """``quat_to_mat(q) @ v`` for a (w, x, y, z) unit quaternion, row by row as the matrix product sums."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    r0 = wp.vec3(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y))
    r1 = wp.vec3(2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x))
    r2 = wp.vec3(2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))
    return wp.vec3(
        r0[0] * v[0] + r0[1] * v[1] + r0[2] * v[2],
        r1[0] * v[0] + r1[1] * v[1] + r1[2] * v[2],
        r2[0] * v[0] + r2[1] * v[1] + r2[2] * v[2],
    )


@wp.func
def heading(q: wp.quat) -> float:
    """rad, yaw of the body's x axis projected on the ground plane (``rotations.mat_heading``)."""
    ax = quat_axis_x(q)
    return wp.atan2(ax[1], ax[0])


@wp.func
def rotate_z(v: wp.vec3, c: float, s: float) -> wp.vec3:
    """``v`` turned about +z by the angle whose cosine / sine are ``c`` / ``s`` (z unchanged)."""
    return wp.vec3(c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])


@wp.func
def rotate_z2(v: wp.vec2, c: float, s: float) -> wp.vec2:
    """``v`` (xy) turned about +z by the angle whose cosine / sine are ``c`` / ``s``."""
    return wp.vec2(c * v[0] - s * v[1], s * v[0] + c * v[1])


@wp.func
def yaw_quat(yaw: float) -> wp.quat:
    """(w, x, y, z) quaternion of ``yaw`` rad about +z, in mujoco_warp's storage order."""
    h = 0.5 * yaw
    return wp.quat(wp.cos(h), 0.0, 0.0, wp.sin(h))
