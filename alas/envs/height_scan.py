"""The height map: mujoco_warp ray casts straight down on a G x G grid around each pelvis, batched over worlds.

Grid points are ``spacing`` m apart, centred on the pelvis and aligned with a given heading (row-major, +x rows).
Rays start ``RAY_TOP`` m above the floor (above everything in a room) and see every geom group but the humanoid's
(``HUMANOID_GEOM_GROUP``). A hit gives the surface height; a ray that hits nothing counts as the floor (z = 0).

In primitive-only scenes (the procedural rooms) the cast is ``kernels.height.cast_rays``: ``mjw.rays``' result,
tested against only the geoms those rays can hit (``ray_candidates``) instead of every geom of the model; a scene
with a mesh or height-field geom among them (imported houses) casts with ``mjw.rays``.
"""

from __future__ import annotations

import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

from alas.envs.humanoid import HUMANOID_GEOM_GROUP
from alas.envs.kernels.height import cast_rays
from alas.envs.rotations import rotate_z
from alas.envs.sim import BatchedSim

RAY_TOP = 3.0  # m, where the rays start
PRIMITIVES = tuple(
    int(t)
    for t in (
        mjw.GeomType.PLANE,
        mjw.GeomType.SPHERE,
        mjw.GeomType.CAPSULE,
        mjw.GeomType.ELLIPSOID,
        mjw.GeomType.CYLINDER,
        mjw.GeomType.BOX,
    )
)  # the geom types mujoco_warp's ray_geom casts against


def ray_candidates(m: mjw.Model, nworld: int, groups) -> np.ndarray | None:
    """(C,) ascending ids of the geoms that ``mjw.rays(m, d, ..., groups, flg_static=True, bodyexclude=-1)`` tests
    (every other geom it eliminates in every world: masked group, invisible geom or material), or ``None`` where
    ``cast_rays`` cannot stand in for it: a candidate that is not a primitive, or one eliminated in some worlds only
    (per-world colours). ``groups``: the 6 group mask (0: excluded)."""
    n = np.arange(nworld)
    matid = m.geom_matid.numpy()  # (1 or N, ngeom)
    rgba = m.geom_rgba.numpy()  # (1 or N, ngeom, 4)
    mat_rgba = m.mat_rgba.numpy()  # (1 or N, nmat, 4)
    matid = matid[n % matid.shape[0]]  # (N, ngeom) as each world reads them
    geom_alpha = rgba[n % rgba.shape[0], :, 3]
    if mat_rgba.shape[1]:
        mat_alpha = np.take_along_axis(mat_rgba[n % mat_rgba.shape[0], :, 3], np.maximum(matid, 0), 1)
    else:
        mat_alpha = np.ones_like(geom_alpha)
    invisible = np.where(matid < 0, geom_alpha == 0.0, mat_alpha == 0.0)  # (N, ngeom)
    group = np.clip(m.geom_group.numpy(), 0, 5)
    masked = np.array([groups[i] == 0 for i in range(6)])[group]  # (ngeom,)
    out = masked[None] | invisible
    if (out.any(0) != out.all(0)).any():  # eliminated in some worlds only
        return None
    ids = np.flatnonzero(~out[0])
    return ids if np.isin(m.geom_type.numpy()[ids], PRIMITIVES).all() else None


class HeightScan:
    """``scan(yaw)`` -> (N, G^2) surface height minus pelvis z around every world's pelvis.

    The kernel path (``alas.envs.kernels.height``) writes the ray origins ``pnt`` itself, then calls :meth:`cast`
    and reads ``dist``. ``ray_geoms``: (C,) the geom ids ``cast_rays`` tests, ``None`` where ``mjw.rays`` casts."""

    def __init__(self, sim: BatchedSim, grid: int, spacing: float):
        self.sim = sim
        n, g = sim.num_envs, grid
        c = (torch.arange(g, device=sim.device, dtype=torch.float32) - (g - 1) / 2) * spacing
        gx, gy = torch.meshgrid(c, c, indexing="ij")
        self._grid_l = torch.stack([gx.flatten(), gy.flatten()], -1)  # (G^2, 2) heading frame
        with wp.ScopedDevice(sim.wp_device):
            self._pnt = wp.zeros((n, g * g), dtype=wp.vec3)
            down = np.zeros((n, g * g, 3), dtype=np.float32)
            down[..., 2] = -1.0
            self._vec = wp.array(down, dtype=wp.vec3)
            self._dist = wp.zeros((n, g * g), dtype=float)
            self._geom = wp.zeros((n, g * g), dtype=int)
            self._normal = wp.zeros((n, g * g), dtype=wp.vec3)
            self._exclude = wp.full(g * g, -1, dtype=int)
        mask = [1, 1, 1, 1, 1, 1]
        mask[HUMANOID_GEOM_GROUP] = 0
        self._groups = wp.types.vector(6, wp.uint8)(*mask)
        self.ray_geoms = ray_candidates(sim.m, n, mask)
        if self.ray_geoms is not None:
            self._ray_geoms = wp.array(self.ray_geoms.astype(np.int32), dtype=int, device=sim.wp_device)
            # the geoms' world rotations: mujoco_warp 4.1's geom_xquat or 4.0's geom_xmat (cast_rays takes either)
            self._geom_rot = sim.d.geom_xquat if hasattr(sim.d, "geom_xquat") else sim.d.geom_xmat
        self._pnt_t = wp.to_torch(self._pnt)  # (N, G^2, 3) ray origins
        self._dist_t = wp.to_torch(self._dist)  # (N, G^2) m to the hit, -1: none
        self.grid = wp.from_torch(self._grid_l, dtype=wp.vec2)  # (G^2,) m, heading-frame grid points
        self.pnt, self.dist = self._pnt, self._dist  # (N, G^2) ray origins (world frame), m to the hit (-1: none)

    def __call__(self, yaw: torch.Tensor) -> torch.Tensor:
        """(N, G^2) surface height minus pelvis z on the grid aligned with heading ``yaw`` (N,) rad."""
        s = self.sim
        n = s.num_envs
        pts = rotate_z(self._grid_l[None].expand(n, -1, -1), yaw[:, None]) + s.qpos[:, None, :2]
        self._pnt_t[..., :2] = pts
        self._pnt_t[..., 2] = RAY_TOP
        self.cast()
        dist = self._dist_t
        surface = torch.where(dist >= 0, RAY_TOP - dist, torch.zeros_like(dist))
        return surface - s.qpos[:, 2:3]

    @torch.compiler.disable  # a warp launch: one clean graph break when the env runs under torch.compile
    def cast(self) -> None:
        """mujoco_warp's ray casts from ``pnt`` straight down into ``dist`` (-1: no hit); capturable in a graph."""
        s = self.sim
        with wp.ScopedDevice(s.wp_device):
            if self.ray_geoms is not None:
                wp.launch(
                    cast_rays,
                    dim=self._dist.shape,
                    inputs=[
                        s.m.geom_type,
                        s.m.geom_size,
                        s.d.geom_xpos,
                        self._geom_rot,
                        self._pnt,
                        wp.vec3(0.0, 0.0, -1.0),
                        self._ray_geoms,
                    ],
                    outputs=[self._dist, self._geom, self._normal],
                )
                return
            mjw.rays(
                s.m, s.d, self._pnt, self._vec, self._groups, True, self._exclude, self._dist, self._geom, self._normal
            )
