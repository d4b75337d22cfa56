"""Per-world sizes: the furniture geoms of each world's layout and its box's size, mass and inertia, written into
the model fields that mujoco_warp keeps per world (``PER_WORLD_FIELDS``).

With the box's mass and inertia go the constants ``mj_setConst`` derives from them for a free body:
``body_subtreemass`` (the box's, and the world body's total), ``body_invweight0`` (1/m, mean 1/I) and
``dof_invweight0`` (1/m x3, mean 1/I x3). mujoco_warp takes the subtree centre of mass from ``body_subtreemass``:
left at the compiled 6.4 kg reference box's, a lighter box's rotation gains energy in free flight (|omega| 14 ->
NaN within 1 s). The solver scales each contact's regularisation by the inverse weights. ``alas.envs.kernels.sizing``
is the Warp counterpart (``sim.env_kernels``); this module is its reference.
"""

from __future__ import annotations

import torch

from alas.envs.scene import SLOT_ID, SLOTS, SceneIds, box_mass_inertia, slot_geom_affine
from alas.envs.sim import BatchedSim

PER_WORLD_FIELDS = (
    "geom_size",
    "geom_pos",
    "geom_aabb",
    "geom_rbound",
    "body_mass",
    "body_inertia",
    "body_subtreemass",
    "body_invweight0",
    "dof_invweight0",
)


class WorldSizer:
    """Writes the masked worlds' slot geom sizes / offsets (+ AABB half sizes, bounding radii) and box mass /
    inertia (+ derived constants) into ``sim``'s per-world model fields.

    The slot geoms are contiguous in the compiled model; imported objects (virtual slots) keep their compiled geoms.
    """

    def __init__(self, sim: BatchedSim, ids: SceneIds):
        self._fields = {f: sim.model_field(f) for f in PER_WORLD_FIELDS}  # (N, ...) writable views
        g0 = int(ids.slot_geom_start[0])
        g1 = int(ids.slot_geom_start[len(SLOTS) - 1] + ids.slot_ngeom[len(SLOTS) - 1])
        if g1 - g0 != int(ids.slot_ngeom[: len(SLOTS)].sum()):
            raise AssertionError("slot geoms are not contiguous in the compiled model")
        self._geom_range = slice(g0, g1)
        self._geom_affine = tuple(
            torch.as_tensor(x, device=sim.device, dtype=torch.long if i == 0 else torch.float32)
            for i, x in enumerate(slot_geom_affine())
        )
        self.box_body = int(ids.slot_body[SLOT_ID["box"]])
        self._box_dof = int(ids.box_qvel)

    def apply(
        self, mask: torch.Tensor, slot_dims: torch.Tensor, density: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Size the worlds in ``mask`` (N,) by their slots' ``slot_dims`` (N, S, 3) m and box ``density`` (N,) kg/m^3.

        Returns every world's box half sizes (N, 3) m and mass (N,) kg for these dims (valid where ``mask``).
        """
        gsize, gpos, aabb, rbound = (self._fields[f] for f in ("geom_size", "geom_pos", "geom_aabb", "geom_rbound"))
        geom_slot, a_pos, b_pos, a_size, b_size = self._geom_affine
        d = slot_dims[:, geom_slot]  # (N, G, 3)
        pos = torch.einsum("gij,ngj->ngi", a_pos, d) + b_pos
        size = torch.einsum("gij,ngj->ngi", a_size, d) + b_size
        sl, m = self._geom_range, mask[:, None, None]
        gsize[:, sl] = torch.where(m, size, gsize[:, sl])
        gpos[:, sl] = torch.where(m, pos, gpos[:, sl])
        aabb[:, sl, 1] = torch.where(m, size, aabb[:, sl, 1])  # box AABBs are centred (centre row stays 0)
        rbound[:, sl] = torch.where(mask[:, None], torch.linalg.norm(size, dim=-1), rbound[:, sl])
        dims = slot_dims[:, SLOT_ID["box"]]
        mass, inertia = box_mass_inertia(dims, density)
        b = self.box_body
        bm, bi = self._fields["body_mass"], self._fields["body_inertia"]
        bm[:, b] = torch.where(mask, mass, bm[:, b])
        bi[:, b] = torch.where(mask[:, None], inertia, bi[:, b])
        sm = self._fields["body_subtreemass"]  # (N, nbody); the box is a leaf, the world body holds the total
        sm[:, b] = bm[:, b]
        sm[:, 0] = bm.sum(-1)
        inv_m, inv_i = 1.0 / mass, (1.0 / inertia).mean(-1)  # (N,), (N,)
        bw = self._fields["body_invweight0"]  # (N, nbody, 2)
        bw[:, b] = torch.where(mask[:, None], torch.stack([inv_m, inv_i], -1), bw[:, b])
        dw, d0 = self._fields["dof_invweight0"], self._box_dof  # (N, nv)
        dw[:, d0 : d0 + 6] = torch.where(mask[:, None], torch.stack([inv_m] * 3 + [inv_i] * 3, -1), dw[:, d0 : d0 + 6])
        return dims / 2, mass
