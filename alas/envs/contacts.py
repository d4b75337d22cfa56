"""Per-world contact flags from mujoco_warp's pooled contact rows, without host syncs.

Contact rows are pooled over worlds: rows ``[0, nacon)`` are valid, each with two
geom ids and a world id. Every geom of the scene gets a *class*; every humanoid
geom the index of its SMPL body. Flags are built with scatter-adds into an
``(N + 1, ...)`` buffer whose last row collects the invalid rows.

One Warp kernel thread per contact row sets the flags (benign races: every
writer stores 1); the outputs are zero-copy torch views.

Fall rule: a humanoid body touching the floor, a wall or furniture is
a fall unless that body may touch it: feet and hands on anything (a hand on the
floor is how a small box is picked up from it, and how a stumble is caught); the
bodies a seated or climbing person rests on furniture (``REST_BODIES``: pelvis,
thighs and shins on a seat or a platform edge, the trunk against a backrest, the
arms on armrests). The box may touch any body (carrying). Height thresholds are
never used, so picking a box off the floor is not a fall. The head, neck and
collar bones touching the floor, a wall or furniture, and any body but the feet
and hands on the floor, still are.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import torch
import warp as wp

from alas.envs.humanoid import BODY_NAMES, FOOT_BODIES, HAND_BODIES
from alas.envs.scene import SLOTS, SceneIds

FLOOR, WALL, FURNITURE, BOX, HUMAN = 0, 1, 2, 3, 4
REST_BODIES = (
    "Pelvis",
    "L_Hip",
    "R_Hip",
    "L_Knee",
    "R_Knee",  # seat: pelvis, thighs, shins
    "Torso",
    "Spine",
    "Chest",  # back against a backrest
    "L_Shoulder",
    "R_Shoulder",
    "L_Elbow",
    "R_Elbow",
)  # upper arms, forearms on armrests
_FLOOR, _FURNITURE, _BOX, _HUMAN = wp.constant(FLOOR), wp.constant(FURNITURE), wp.constant(BOX), wp.constant(HUMAN)


@wp.kernel
def _classify(
    geom: wp.array2d(dtype=wp.int32),
    world: wp.array(dtype=wp.int32),
    nacon: wp.array(dtype=wp.int32),
    cls: wp.array(dtype=wp.int32),
    slot: wp.array(dtype=wp.int32),
    hbody: wp.array(dtype=wp.int32),
    allowed: wp.array2d(dtype=wp.int32),
    is_foot: wp.array(dtype=wp.int32),
    is_hand: wp.array(dtype=wp.int32),
    side: wp.array(dtype=wp.int32),
    fall: wp.array(dtype=wp.int32),
    hand_box: wp.array2d(dtype=wp.int32),
    foot_slot: wp.array3d(dtype=wp.int32),
    nonfoot_slot: wp.array2d(dtype=wp.int32),
    box_support: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    if i >= nacon[0]:
        return
    w = world[i]
    for k in range(2):
        a = geom[i, k]
        b = geom[i, 1 - k]
        if a >= 0 and b >= 0:
            ca = cls[a]
            cb = cls[b]
            if ca == _HUMAN and cb < _HUMAN:
                hb = hbody[a]
                if allowed[hb, cb] == 0:
                    fall[w] = 1
                if cb == _BOX and is_hand[hb] != 0:
                    hand_box[w, side[hb]] = 1
                sb = slot[b]
                if sb >= 0:
                    if is_foot[hb] != 0:
                        foot_slot[w, side[hb], sb] = 1
                    else:
                        nonfoot_slot[w, sb] = 1
            if ca == _BOX and (cb == _FLOOR or cb == _FURNITURE):
                box_support[w] = 1


@dataclass
class ContactFlags:
    """Per-world flags of the current step (all (N,) bool unless noted)."""

    fall: torch.Tensor
    hand_box: torch.Tensor  # (N, 2) left, right hand (wrist or hand body) touching the box
    foot_slot: torch.Tensor  # (N, 2, S) left, right foot (ankle or toe) touching slot s
    box_support: torch.Tensor  # box touching the floor or furniture
    nonfoot_slot: torch.Tensor  # (N, S) a body other than the feet (hands, shins, pelvis, ...) touching slot s

    @classmethod
    def none(cls, n: int, num_slots: int, device) -> ContactFlags:
        """No contact in any of ``n`` worlds (``num_slots`` slots)."""
        z = lambda *shape: torch.zeros(*shape, dtype=torch.bool, device=device)  # noqa: E731
        return cls(
            fall=z(n), hand_box=z(n, 2), foot_slot=z(n, 2, num_slots), box_support=z(n), nonfoot_slot=z(n, num_slots)
        )

    @property
    def body_slot(self) -> torch.Tensor:
        """(N, S) any humanoid body touching slot s: a foot or another body."""
        return self.nonfoot_slot | self.foot_slot.any(1)


class ContactClassifier:
    """Static lookup tables for one compiled scene model, on ``device``."""

    def __init__(self, m: mujoco.MjModel, ids: SceneIds, device: str):
        ng = m.ngeom
        cls = np.full(ng, FURNITURE, dtype=np.int64)
        slot = np.full(ng, -1, dtype=np.int64)
        hbody = np.full(ng, -1, dtype=np.int64)  # index into BODY_NAMES
        for s, (g0, k) in enumerate(zip(ids.slot_geom_start, ids.slot_ngeom)):
            slot[g0 : g0 + k] = s
            cls[g0 : g0 + k] = BOX if SLOTS[s] == "box" else FURNITURE
        # imported objects are virtual slots len(SLOTS) + j (scene=front3d; none otherwise)
        for j, (g0, k) in enumerate(zip(ids.object_geom_start, ids.object_ngeom)):
            slot[g0 : g0 + k] = len(SLOTS) + j
        cls[ids.floor_geom] = FLOOR
        cls[ids.extra_floor_geoms] = FLOOR
        cls[ids.wall_geoms] = WALL
        body_index = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b): i for i, b in enumerate(BODY_NAMES)}
        for g in range(ng):
            b = int(m.geom_bodyid[g])
            if b in body_index:
                cls[g], hbody[g] = HUMAN, body_index[b]
        nb = len(BODY_NAMES)
        allowed = np.zeros((nb, 4), dtype=bool)  # body x {floor, wall, furniture, box}
        allowed[:, BOX] = True
        for i, b in enumerate(BODY_NAMES):
            if b in FOOT_BODIES or b in HAND_BODIES:
                allowed[i, [FLOOR, WALL, FURNITURE]] = True
            if b in REST_BODIES:
                allowed[i, FURNITURE] = True
        side = np.full(nb, -1, dtype=np.int64)  # 0 left, 1 right
        for names, tag in ((FOOT_BODIES, "foot"), (HAND_BODIES, "hand")):
            for b in names:
                side[BODY_NAMES.index(b)] = 0 if b.startswith("L_") else 1
        self.device = device
        self.num_slots = len(SLOTS) + len(ids.object_geom_start)
        with wp.ScopedDevice(wp.device_from_torch(torch.device(device))):
            i32 = lambda a: wp.array(np.ascontiguousarray(a, dtype=np.int32))  # noqa: E731
            self._tables = [
                i32(cls),
                i32(slot),
                i32(hbody),
                i32(allowed),
                i32(np.isin(BODY_NAMES, FOOT_BODIES)),
                i32(np.isin(BODY_NAMES, HAND_BODIES)),
                i32(side.clip(min=0)),
            ]
        self._out: dict[int, list] = {}

    def _outputs(self, n: int, wdev) -> list:
        """Per-world output arrays for ``n`` worlds (allocated once per ``n``)."""
        if n not in self._out:
            with wp.ScopedDevice(wdev):
                s = self.num_slots
                self._out[n] = [
                    wp.zeros(n, dtype=wp.int32),
                    wp.zeros((n, 2), dtype=wp.int32),
                    wp.zeros((n, 2, s), dtype=wp.int32),
                    wp.zeros((n, s), dtype=wp.int32),
                    wp.zeros(n, dtype=wp.int32),
                ]
        return self._out[n]

    @torch.compiler.disable  # a warp launch: one clean graph break when the env runs under torch.compile
    def __call__(self, geom: torch.Tensor, world: torch.Tensor, nacon: torch.Tensor, n: int) -> ContactFlags:
        """Flags from contact rows: ``geom`` (R, 2) int, ``world`` (R,) int, ``nacon`` (1,) int (rows >= nacon
        ignored)."""
        wdev = wp.device_from_torch(geom.device)
        geom32 = geom.to(torch.int32).contiguous()
        world32 = world.to(torch.int32).contiguous()
        nacon32 = nacon.to(device=geom.device, dtype=torch.int32).contiguous()
        out = self._outputs(n, wdev)
        with wp.ScopedDevice(wdev):
            for o in out:
                o.zero_()
            wp.launch(
                _classify,
                dim=geom32.shape[0],
                inputs=[wp.from_torch(geom32), wp.from_torch(world32), wp.from_torch(nacon32), *self._tables],
                outputs=out,
            )
        fall, hand_box, foot_slot, nonfoot_slot, box_support = (wp.to_torch(o) > 0 for o in out)
        return ContactFlags(
            fall=fall, hand_box=hand_box, foot_slot=foot_slot, box_support=box_support, nonfoot_slot=nonfoot_slot
        )
