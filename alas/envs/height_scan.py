"""The height map: mujoco_warp ray casts straight down on a G x G grid around each pelvis, batched over worlds.

Grid points are ``spacing`` m apart, centred on the pelvis and aligned with a given heading (row-major, +x rows).
Rays start ``RAY_TOP`` m above the floor (above everything in a room) and see every geom group but the humanoid's
(``HUMANOID_GEOM_GROUP``). A hit gives the surface height; a ray that hits nothing counts as the floor (z = 0).
"""

from __future__ import annotations

import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

from alas.envs.humanoid import HUMANOID_GEOM_GROUP
from alas.envs.rotations import rotate_z
from alas.envs.sim import BatchedSim

RAY_TOP = 3.0  # m, where the rays start


class HeightScan:
    """``scan(yaw)`` -> (N, G^2) surface height minus pelvis z around every world's pelvis.

    The kernel path (``alas.envs.kernels.height``) writes the ray origins ``pnt`` itself, then calls :meth:`cast`
    and reads ``dist``."""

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
            mjw.rays(
                s.m, s.d, self._pnt, self._vec, self._groups, True, self._exclude, self._dist, self._geom, self._normal
            )
