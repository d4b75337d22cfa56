"""Convex geometry for collision pieces: a numpy quickhull, MuJoCo-ready convex pieces and a 2D hull.

MuJoCo collides a mesh as its convex hull, so every imported collision piece is a closed convex hull with >= 4
non-coplanar vertices and outward winding, at least ``MIN_PIECE_VOLUME`` in volume. Units: metres; frames are the
caller's (the functions are frame-free).
"""

from __future__ import annotations

import math

import numpy as np

HULL_MAX_POINTS = 1024  # larger point sets are reduced before hulling (see valid_piece)
HULL_DIRECTIONS = 512
MIN_PIECE_VOLUME = 1e-8  # m^3; smaller convex pieces are dropped (MuJoCo rejects ~zero volume)


class DegenerateMeshError(ValueError):
    """A mesh or point set that spans no volume (too few points, coplanar, non-finite)."""


def hull_volume(verts: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume (m^3) of a closed, outward-wound triangle mesh."""
    a, b, c = (verts[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def convex_hull(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """3D convex hull (quickhull, numpy only) -> ``(verts, faces)`` with outward winding.

    Raises :class:`DegenerateMeshError` for < 4 points, non-finite values or coplanar input.
    """
    pts = np.unique(np.asarray(points, dtype=float).reshape(-1, 3), axis=0)
    if len(pts) < 4 or not np.isfinite(pts).all():
        raise DegenerateMeshError(f"{len(pts)} distinct finite vertices (need >= 4)")
    eps = 1e-9 * max(float(np.ptp(pts, axis=0).max()), 1e-12)
    faces, normals, offsets = _initial_simplex(pts, eps)
    alive = [True] * len(faces)
    owner, dist = _assign(pts, np.arange(len(pts)), normals, offsets, np.arange(4), eps)
    while (owner >= 0).any():
        p = int(np.argmax(np.where(owner >= 0, dist, -np.inf)))
        live = np.flatnonzero(alive)
        visible = live[normals[live] @ pts[p] - offsets[live] > eps]
        visible = np.union1d(visible, [owner[p]])
        edges = {(f[i], f[(i + 1) % 3]) for fi in visible for f in [faces[fi]] for i in range(3)}
        horizon = [e for e in edges if (e[1], e[0]) not in edges]
        new = [(a, b, p) for a, b in horizon]
        n_new = np.cross(
            pts[[b for _, b, _ in new]] - pts[[a for a, _, _ in new]], pts[p] - pts[[a for a, _, _ in new]]
        )
        n_new /= np.linalg.norm(n_new, axis=1, keepdims=True) + 1e-300
        first = len(faces)
        faces += new
        alive += [True] * len(new)
        for fi in visible:
            alive[fi] = False
        normals = np.vstack([normals, n_new])
        offsets = np.concatenate([offsets, np.einsum("ij,ij->i", n_new, pts[[a for a, _, _ in new]])])
        orphans = np.flatnonzero(np.isin(owner, visible))
        o, d = _assign(pts, orphans, normals, offsets, np.arange(first, len(faces)), eps)
        owner[orphans], dist[orphans] = o, d
        owner[p] = -1
    return _compact(pts, np.array([f for f, a in zip(faces, alive) if a], dtype=np.int64))


def _initial_simplex(pts: np.ndarray, eps: float):
    """Tetrahedron of far-apart points, as (faces list, normals (4,3), offsets (4,))."""
    i0, i1 = int(np.argmin(pts[:, 0])), int(np.argmax(pts[:, 0]))
    if np.linalg.norm(pts[i1] - pts[i0]) <= eps:
        i0, i1 = 0, int(np.argmax(np.linalg.norm(pts - pts[0], axis=1)))
    d01 = pts[i1] - pts[i0]
    i2 = int(np.argmax(np.linalg.norm(np.cross(pts - pts[i0], d01), axis=1)))
    n = np.cross(d01, pts[i2] - pts[i0])
    h = (pts - pts[i0]) @ n / (np.linalg.norm(n) + 1e-300)
    i3 = int(np.argmax(np.abs(h)))
    if abs(h[i3]) <= eps * 10:
        raise DegenerateMeshError("vertices are coplanar (zero volume)")
    if h[i3] > 0:
        i1, i2 = i2, i1
    faces = [(i0, i1, i2), (i0, i3, i1), (i1, i3, i2), (i2, i3, i0)]
    idx = np.array(faces)
    normals = np.cross(pts[idx[:, 1]] - pts[idx[:, 0]], pts[idx[:, 2]] - pts[idx[:, 0]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return faces, normals, np.einsum("ij,ij->i", normals, pts[idx[:, 0]])


def _assign(pts, which, normals, offsets, candidates, eps):
    """Assign points ``which`` to the candidate face they are farthest outside of (-1 = inside)."""
    if len(which) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    d = pts[which] @ normals[candidates].T - offsets[candidates]
    best = np.argmax(d, axis=1)
    dist = d[np.arange(len(which)), best]
    owner = np.where(dist > eps, candidates[best], -1)
    return owner.astype(np.int64), dist


def _compact(pts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used, inverse = np.unique(faces, return_inverse=True)
    return pts[used], inverse.reshape(-1, 3)


def check_solid(verts: np.ndarray) -> None:
    """Raise :class:`DegenerateMeshError` unless ``verts`` span 3D (>= 4 points, not coplanar)."""
    if len(verts) < 4 or not np.isfinite(verts).all():
        raise DegenerateMeshError(f"{len(verts)} vertices (need >= 4 finite)")
    s = np.linalg.svd(verts - verts.mean(0), compute_uv=False)
    if s[0] <= 0 or s[-1] / s[0] < 1e-6:
        raise DegenerateMeshError("vertices are coplanar or collinear (zero volume)")


def _extreme_points(pts: np.ndarray, n_dirs: int) -> np.ndarray:
    """Points extreme along ``n_dirs`` Fibonacci-sphere directions (inner hull approximation)."""
    k = np.arange(n_dirs) + 0.5
    polar, azim = np.arccos(1 - 2 * k / n_dirs), math.pi * (1 + 5**0.5) * k
    dirs = np.stack([np.cos(azim) * np.sin(polar), np.sin(azim) * np.sin(polar), np.cos(polar)], axis=1)
    return pts[np.unique(np.argmax(pts @ dirs.T, axis=0))]


def valid_piece(verts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Convex hull of ``verts`` checked as a MuJoCo-ready piece (raises if degenerate).

    Inputs with more than HULL_MAX_POINTS points are first reduced to their extreme points along
    HULL_DIRECTIONS directions (<= HULL_DIRECTIONS hull vertices, ~1 mm error on a 0.4 m sphere).
    """
    verts = np.asarray(verts, dtype=float)
    if len(verts) > HULL_MAX_POINTS and np.isfinite(verts).all():
        verts = _extreme_points(verts, HULL_DIRECTIONS)
    v, f = convex_hull(verts)
    vol = hull_volume(v, f)
    if vol < MIN_PIECE_VOLUME:
        raise DegenerateMeshError(f"convex volume {vol:.3g} m^3 < {MIN_PIECE_VOLUME:g}")
    return v, f


def _cross2(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def hull2d(p: np.ndarray) -> np.ndarray:
    """Indices (H,) of the 2D convex hull of ``p`` (N, 2), counter-clockwise (monotone chain; duplicate and
    collinear points are dropped; fewer than 3 points are returned as they are)."""
    if len(p) < 3:
        return np.arange(len(p))
    order = np.lexsort((p[:, 1], p[:, 0]))

    def chain(idx):
        out = []
        for i in idx:
            while len(out) >= 2 and _cross2(p[out[-1]] - p[out[-2]], p[i] - p[out[-2]]) <= 1e-12:
                out.pop()
            out.append(i)
        return out[:-1]

    return np.array(chain(order) + chain(order[::-1]))
