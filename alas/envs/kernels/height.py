"""Height-map work around ``mjw.rays``: the ray origins on each pelvis' heading-aligned grid before the cast, and the
surface height minus pelvis z after it (read by the observation kernel, ``kernels.obs``). The counterpart of
``alas.envs.height_scan.HeightScan`` (torch, the reference). World frame, metres, radians.
"""

from __future__ import annotations

import warp as wp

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
