"""Height-map work around the ray cast: the ray origins on each pelvis' heading-aligned grid before the cast, the
cast itself in primitive-only scenes (``cast_rays``, ``mjw.rays``' result against a short list of geoms), and the
surface height minus pelvis z after it (read by the observation kernel, ``kernels.obs``). The counterpart of
``alas.envs.height_scan.HeightScan`` (torch, the reference). World frame, metres, radians.
"""

from __future__ import annotations

from typing import Any

import warp as wp
from mujoco_warp._src.math import quat_to_mat
from mujoco_warp._src.ray import ray_geom
from mujoco_warp._src.types import MJ_MAXVAL

from alas.envs.kernels.rotations import heading


@wp.func
def surface_above_pelvis(dist: float, pelvis_z: float, ray_top: float) -> float:
    """m, the surface height under a downward ray cast from ``ray_top`` (the hit ``dist`` m below it; -1: no hit,
    the floor z = 0) minus the pelvis height ``pelvis_z``."""
    surface = wp.where(dist >= 0.0, ray_top - dist, 0.0)
    return surface - pelvis_z


@wp.kernel
def ray_origins(
    # In:
    qpos_in: wp.array2d[float],  # (N, nq) the pelvis free joint first
    xquat_in: wp.array2d[wp.quat],  # (N, nbody) (w, x, y, z)
    grid_in: wp.array[wp.vec2],  # (G^2,) m, grid points in the heading frame, row-major (+x rows)
    pelvis_body: int,
    ray_top: float,  # m, the rays' start height
    # Out:
    pnt_out: wp.array2d[wp.vec3],  # (N, G^2) ray origins, world frame
):
    """Ray origin ``(N, G^2)`` of every grid point: the grid turned by the pelvis heading (yaw of its x axis) about
    the pelvis xy, at ``ray_top``. Launch dim (N, G^2)."""
    w, i = wp.tid()
    yaw = heading(xquat_in[w, pelvis_body])
    c, s = wp.cos(yaw), wp.sin(yaw)
    g = grid_in[i]
    pnt_out[w, i] = wp.vec3(c * g[0] - s * g[1] + qpos_in[w, 0], s * g[0] + c * g[1] + qpos_in[w, 1], ray_top)


@wp.func
def geom_mat(quat: wp.quat) -> wp.mat33:
    """A geom's world rotation from mujoco_warp >= 4.1's ``geom_xquat`` (w, x, y, z)."""
    return quat_to_mat(quat)


@wp.func
def geom_mat(mat: wp.mat33) -> wp.mat33:  # noqa: F811  (a warp overload)
    """A geom's world rotation from mujoco_warp 4.0's ``geom_xmat``."""
    return mat


@wp.kernel
def cast_rays(
    # Model:
    geom_type: wp.array[int],  # (ngeom,) mjw.GeomType
    geom_size: wp.array2d[wp.vec3],  # (1 or N, ngeom) m
    # Data in:
    geom_xpos_in: wp.array2d[wp.vec3],  # (N, ngeom) world frame
    geom_xrot_in: wp.array2d[Any],  # (N, ngeom) world rotation: geom_xquat (wp.quat) or geom_xmat (wp.mat33)
    # In:
    pnt_in: wp.array2d[wp.vec3],  # (N, R) ray origins, world frame
    vec: wp.vec3,  # the rays' direction, world frame
    geoms_in: wp.array[int],  # (C,) candidate geom ids, ascending, all primitive types
    # Out:
    dist_out: wp.array2d[float],  # (N, R) m along ``vec`` to the nearest hit, -1: none
    geomid_out: wp.array2d[int],  # (N, R) the hit geom, -1: none
    normal_out: wp.array2d[wp.vec3],  # (N, R) surface normal at the hit (zero: none), world frame
):
    """``mjw.rays`` against the candidate geoms only: each ray's nearest hit, ties to the lowest geom id (as
    ``mjw.rays``' reduction), through mujoco_warp's own ``ray_geom``. Launch dim (N, R), one thread per ray."""
    w, r = wp.tid()
    pnt = pnt_in[w, r]
    best = float(MJ_MAXVAL)
    best_geom = int(-1)
    best_normal = wp.vec3()
    for k in range(geoms_in.shape[0]):
        g = geoms_in[k]
        mat = geom_mat(geom_xrot_in[w, g])
        dist, normal = ray_geom(geom_xpos_in[w, g], mat, geom_size[w % geom_size.shape[0], g], pnt, vec, geom_type[g])
        if dist >= 0.0 and dist < best:  # strict: an equal later geom keeps the earlier (lower id) one
            best = dist
            best_geom = g
            best_normal = normal
    dist_out[w, r] = wp.where(best_geom < 0, -1.0, best)
    geomid_out[w, r] = best_geom
    normal_out[w, r] = best_normal


# one compiled instance per mujoco_warp orientation field, both built before any graph capture
wp.overload(cast_rays, {"geom_xrot_in": wp.array2d[wp.quat]})
wp.overload(cast_rays, {"geom_xrot_in": wp.array2d[wp.mat33]})
