"""Rotation conversions for motion clips (numpy, float64, batched over leading dimensions).

Conventions: quaternions are (w, x, y, z) like MuJoCo; rotation matrices act on column vectors and their columns
are the rotated frame's axes; angles in radians. Every function accepts arrays of shape (..., k) and returns
(..., k') with the same leading shape.

Our humanoid's joints are three hinges per body about the body's local x, then y, then z axis (the MJCF lists
them in that order, and MuJoCo composes a body's joints in order), so the child's rotation relative to its parent
is the intrinsic product ``Rx(a) @ Ry(b) @ Rz(c)``: :func:`euler_xyz_to_mat` and its inverse
:func:`mat_to_euler_xyz`.
"""

from __future__ import annotations

import numpy as np
import torch

from alas.envs import rotations


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (w, x, y, z), normalised here -> (..., 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    return rotations.quat_to_mat(torch.from_numpy(q / np.linalg.norm(q, axis=-1, keepdims=True))).numpy()


def mat_to_quat(m: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions (w, x, y, z) with w >= 0."""
    shape = np.shape(m)[:-2]
    m = np.asarray(m, dtype=np.float64).reshape(-1, 3, 3)
    tr = np.trace(m, axis1=-2, axis2=-1)
    # 4 q_i^2 from the diagonal; take the largest for a well-conditioned division (Shepperd's method)
    sq = np.stack([1 + tr, 1 + 2 * m[..., 0, 0] - tr, 1 + 2 * m[..., 1, 1] - tr, 1 + 2 * m[..., 2, 2] - tr], -1)
    k = np.argmax(sq, axis=-1)
    r = np.sqrt(np.maximum(np.take_along_axis(sq, k[..., None], -1)[..., 0], 1e-300))  # 2 |q_k|
    d = {  # q * (2 |q_k|) for each choice of k, rows (w, x, y, z)
        0: (r * r, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]),
        1: (m[..., 2, 1] - m[..., 1, 2], r * r, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]),
        2: (m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], r * r, m[..., 1, 2] + m[..., 2, 1]),
        3: (m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], r * r),
    }
    q = np.zeros(m.shape[:-2] + (4,))
    for i, comps in d.items():
        sel = k == i
        q[sel] = np.stack(comps, -1)[sel] / (2 * r[sel, None])
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q).reshape(shape + (4,))


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (..., 4) quaternions (the rotation b first, then a)."""
    a, b = np.broadcast_arrays(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    return rotations.quat_mul(
        torch.from_numpy(np.ascontiguousarray(a)), torch.from_numpy(np.ascontiguousarray(b))
    ).numpy()


def quat_conj(q: np.ndarray) -> np.ndarray:
    """(..., 4) conjugate (the inverse of a unit quaternion)."""
    return rotations.quat_conj(torch.from_numpy(np.asarray(q, dtype=np.float64))).numpy()


def axis_angle_to_quat(v: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors (axis * angle, rad) -> (..., 4) unit quaternions."""
    v = np.asarray(v, dtype=np.float64)
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    # sin(angle/2)/angle -> 1/2 as angle -> 0
    s = np.where(angle > 1e-12, np.sin(0.5 * angle) / np.maximum(angle, 1e-300), 0.5)
    return np.concatenate([np.cos(0.5 * angle), s * v], -1)


def quat_to_axis_angle(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions -> (..., 3) rotation vectors with angle in [0, pi]."""
    q = np.asarray(q, dtype=np.float64)
    q = np.where(q[..., :1] < 0, -q, q)
    xyz = q[..., 1:]
    s = np.linalg.norm(xyz, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    return np.where(s > 1e-12, xyz * angle / np.maximum(s, 1e-300), 2.0 * xyz)


def axis_angle_to_mat(v: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors -> (..., 3, 3) rotation matrices."""
    return quat_to_mat(axis_angle_to_quat(v))


def mat_power(m: np.ndarray, f: float) -> np.ndarray:
    """(..., 3, 3) rotation ``m`` raised to the real power ``f``: same axis, ``f`` times the angle (in [0, pi]).

    ``mat_power(m, 1/n)`` composed n times gives back ``m``: it splits one joint's rotation over a chain."""
    return axis_angle_to_mat(f * quat_to_axis_angle(mat_to_quat(m)))


def slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Spherical interpolation of (..., 4) unit quaternions at fractions ``w`` (...,) in [0, 1] (shortest arc).

    ``w == 0`` returns ``q0`` exactly and ``w == 1`` returns ``q1`` (up to sign)."""
    q0, q1 = np.asarray(q0, dtype=np.float64), np.asarray(q1, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, -1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    small = sin < 1e-8  # nearly equal: linear interpolation is exact to rounding
    a = np.where(small, 1 - w, np.sin((1 - w) * theta) / np.where(small, 1.0, sin))
    b = np.where(small, w, np.sin(w * theta) / np.where(small, 1.0, sin))
    out = a * q0 + b * q1
    out = np.where(w == 0, q0, out)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def _rot(axis: int, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(angle), np.zeros_like(angle)
    rows = {0: (o, z, z, z, c, -s, z, s, c), 1: (c, z, s, z, o, z, -s, z, c), 2: (c, -s, z, s, c, z, z, z, o)}[axis]
    return np.stack(rows, -1).reshape(angle.shape + (3, 3))


def euler_xyz_to_mat(angles: np.ndarray) -> np.ndarray:
    """(..., 3) hinge angles (x, y, z) -> (..., 3, 3) rotation ``Rx(a) @ Ry(b) @ Rz(c)`` (child relative to parent)."""
    angles = np.asarray(angles, dtype=np.float64)
    return _rot(0, angles[..., 0]) @ _rot(1, angles[..., 1]) @ _rot(2, angles[..., 2])


def _violation(angles: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.sum(np.maximum(lo - angles, 0.0) + np.maximum(angles - hi, 0.0), -1)


def mat_to_euler_xyz(m: np.ndarray, lo: np.ndarray | None = None, hi: np.ndarray | None = None) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 3) angles (a, b, c) with ``euler_xyz_to_mat((a, b, c)) == m``, in (-pi, pi].

    A rotation has two such triples, (a, b, c) with |b| <= pi/2 and (a + pi, pi - b, c + pi) (wrapped). Without
    limits the first is returned; with joint limits ``lo``, ``hi`` (3,) (or broadcastable to (..., 3)) the one
    with the smaller total distance outside [lo, hi], the first on a tie. At the gimbal lock (|b| = pi/2) only
    a +- c is defined and c = 0 is returned."""
    m = np.asarray(m, dtype=np.float64)
    cb = np.hypot(m[..., 0, 0], m[..., 0, 1])  # |cos b|
    sb = np.clip(m[..., 0, 2], -1.0, 1.0)
    lock = cb < 1e-9
    a1 = np.where(lock, np.arctan2(m[..., 2, 1], m[..., 1, 1]), np.arctan2(-m[..., 1, 2], m[..., 2, 2]))
    c1 = np.where(lock, 0.0, np.arctan2(-m[..., 0, 1], m[..., 0, 0]))
    first = np.stack([a1, np.arctan2(sb, cb), c1], -1)
    if lo is None and hi is None:
        return first
    lo = np.full(3, -np.inf) if lo is None else np.asarray(lo, dtype=np.float64)
    hi = np.full(3, np.inf) if hi is None else np.asarray(hi, dtype=np.float64)
    a2 = np.where(lock, a1, np.arctan2(m[..., 1, 2], -m[..., 2, 2]))
    c2 = np.where(lock, 0.0, np.arctan2(m[..., 0, 1], -m[..., 0, 0]))
    second = np.stack([a2, np.arctan2(sb, -cb), c2], -1)
    use_second = _violation(second, lo, hi) < _violation(first, lo, hi)
    return np.where(use_second[..., None], second, first)


def fit_euler_xyz(m: np.ndarray, lo: np.ndarray, hi: np.ndarray, sweeps: int = 20) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 3) angles inside [lo, hi] (3,) whose ``Rx Ry Rz`` is closest to ``m``.

    Closest in the Frobenius norm (equivalently, largest trace of ``m^T R``), a local optimum: exact coordinate
    descent from :func:`mat_to_euler_xyz`'s branch clamped to the limits; each step maximises the trace over one
    angle in closed form (a sinusoid in that angle, best at its peak or at the limit nearer to it). Angles of a
    rotation that is inside the limits are returned unchanged (the exact decomposition)."""
    m = np.asarray(m, dtype=np.float64)
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    ang = np.clip(mat_to_euler_xyz(m, lo, hi), lo, hi)
    mt = np.swapaxes(m, -1, -2)
    for _ in range(sweeps):
        for k, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
            rots = [_rot(a, ang[..., a]) for a in range(3)]
            before = rots[0] @ rots[1] if k == 2 else (rots[0] if k == 1 else np.eye(3))
            after = rots[1] @ rots[2] if k == 0 else (rots[2] if k == 1 else np.eye(3))
            mm = after @ mt @ before  # trace(m^T before R_k after) = trace(mm R_k)
            peak = np.arctan2(mm[..., i, j] - mm[..., j, i], mm[..., i, i] + mm[..., j, j])
            inside = (peak >= lo[k]) & (peak <= hi[k])
            dist_lo = np.abs(np.angle(np.exp(1j * (peak - lo[k]))))
            dist_hi = np.abs(np.angle(np.exp(1j * (peak - hi[k]))))
            ang[..., k] = np.where(inside, peak, np.where(dist_lo < dist_hi, lo[k], hi[k]))
    return ang


def yaw_quat(yaw: np.ndarray) -> np.ndarray:
    """(...,) yaw about +z (rad) -> (..., 4) quaternions."""
    h = 0.5 * np.asarray(yaw, dtype=np.float64)
    z = np.zeros_like(h)
    return np.stack([np.cos(h), z, z, np.sin(h)], -1)


def heading(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions -> (...,) heading: the twist angle about world +z, ``2 atan2(q_z, q_w)``, in (-pi, pi].

    ``q = yaw_quat(heading(q)) * s`` with ``s`` a rotation about a horizontal axis. For ``Rz(yaw) Ry(pitch)`` and
    ``Rz(yaw) Rx(roll)`` it is ``yaw``, the same as the yaw of the body's x axis projected on the ground while
    |pitch| < pi/2; unlike that projection it stays defined for a body lying on its back or front."""
    q = np.asarray(q, dtype=np.float64)
    return np.angle(np.exp(2j * np.arctan2(q[..., 3], q[..., 0])))


def resample_times(num_frames: int, src_fps: float, fps: float) -> np.ndarray:
    """(F',) source-frame positions (fractional indices) of output frames at ``fps`` spanning the source clip.

    Output frame k lies at time k / fps; the last one at or before the clip's end ((num_frames - 1) / src_fps),
    allowing 1 % of an output frame of rounding. Index k * src_fps / fps is exact for integer ratios
    (120 Hz -> 30 Hz gives 0, 4, 8, ...)."""
    duration_frames = (num_frames - 1) * fps / src_fps
    k = np.arange(int(np.floor(duration_frames + 1e-2)) + 1, dtype=np.float64)
    return np.minimum(k * src_fps / fps, num_frames - 1)


def _split(u: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    i0 = np.minimum(np.floor(u).astype(np.int64), n - 1)
    i1 = np.minimum(i0 + 1, n - 1)
    return i0, i1, u - i0


def resample_linear(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(F, ...) values sampled at integer frames -> (F', ...) linearly interpolated at fractional indices ``u``."""
    x = np.asarray(x, dtype=np.float64)
    i0, i1, w = _split(u, len(x))
    w = w.reshape(w.shape + (1,) * (x.ndim - 1))
    return x[i0] + w * (x[i1] - x[i0])


def resample_quat(q: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(F, ..., 4) quaternions at integer frames -> (F', ..., 4) slerped at fractional indices ``u``."""
    q = np.asarray(q, dtype=np.float64)
    i0, i1, w = _split(u, len(q))
    w = np.broadcast_to(w.reshape(w.shape + (1,) * (q.ndim - 2)), (len(u),) + q.shape[1:-1])
    return slerp(q[i0], q[i1], w)


def continuous_quats(q: np.ndarray) -> np.ndarray:
    """(F, 4) quaternions with signs flipped so that consecutive ones have a non-negative dot product."""
    q = np.array(q, dtype=np.float64)
    for i in range(1, len(q)):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    return q
