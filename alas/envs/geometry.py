"""Planar geometry of layouts: oriented rectangles (footprints), overlap and distance tests (numpy)."""

from __future__ import annotations

import numpy as np

from alas.envs.scene import HEADBOARD_THICK, ROOM_HALF


def _rect(xy, yaw, half) -> np.ndarray:
    """(4, 2) corners of a rectangle centred at xy with half extents ``half`` (2,), rotated by yaw."""
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.array([[c, -s], [s, c]])
    pts = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * half
    return pts @ r.T + xy


def rects_overlap(a: np.ndarray, b: np.ndarray, gap: float = 0.0) -> bool:
    """Separating-axis test of two convex quads (4, 2); ``gap`` inflates the separation needed."""
    for poly in (a, b):
        for i in range(4):
            e = poly[(i + 1) % 4] - poly[i]
            n = np.array([-e[1], e[0]]) / (np.linalg.norm(e) + 1e-12)
            pa, pb = a @ n, b @ n
            if pa.max() + gap <= pb.min() or pb.max() + gap <= pa.min():
                return False
    return True


def point_rect_dist(p: np.ndarray, rect: np.ndarray) -> np.ndarray:
    """Distance (M,) of points (M, 2) to a convex quad (4, 2) (0 inside)."""
    d = np.full(len(p), np.inf)
    left = np.ones(len(p), dtype=bool)  # inside = on the same side of every edge, for either winding
    right = np.ones(len(p), dtype=bool)  # (``_rect`` winds clockwise)
    for i in range(4):
        a, b = rect[i], rect[(i + 1) % 4]
        e = b - a
        t = np.clip(((p - a) @ e) / (e @ e), 0.0, 1.0)
        d = np.minimum(d, np.linalg.norm(p - (a + t[:, None] * e), axis=1))
        cross = e[0] * (p[:, 1] - a[1]) - e[1] * (p[:, 0] - a[0])
        left &= cross >= 0
        right &= cross <= 0
    return np.where(left | right, 0.0, d)


def footprint(slot: str, pos, yaw, dims) -> np.ndarray:
    """(4, 2) floor footprint of a slot including backrests, arms and headboards."""
    a, b = dims[0], dims[1]
    if slot == "box":
        return _rect(pos[:2], yaw, np.array([a, b]) / 2)
    if slot == "bed":  # headboard behind -x
        c = np.array(pos[:2]) + np.array([np.cos(yaw), np.sin(yaw)]) * (-HEADBOARD_THICK / 2)
        return _rect(c, yaw, np.array([a / 2 + HEADBOARD_THICK / 2, b / 2]))
    if slot in ("armchair", "sofa"):
        return _rect(pos[:2], yaw, np.array([a / 2, b / 2 + 0.10]))
    return _rect(pos[:2], yaw, np.array([a / 2, b / 2]))


def inside_room(pts: np.ndarray, margin: float) -> bool:
    return bool(np.all(np.abs(pts) <= ROOM_HALF - margin))


def yaw_to(a, b) -> float:
    d = np.asarray(b, dtype=float)[:2] - np.asarray(a, dtype=float)[:2]
    return float(np.arctan2(d[1], d[0]))
