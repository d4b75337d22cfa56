"""Per-world contact flags from mujoco_warp's pooled contact rows, without host syncs.

Contact rows are pooled over worlds: rows ``[0, nacon)`` are valid, each with two
geom ids and a world id. Every geom of the scene gets a *class*; every humanoid
geom the index of its SMPL body. Flags are built with scatter-adds into an
``(N + 1, ...)`` buffer whose last row collects the invalid rows.

Fall rule: a humanoid body touching the floor, a wall or furniture is a fall
unless that body may touch it: feet on anything; hands on furniture, walls and
the box; pelvis, thighs and shins on furniture (sitting, climbing). The box may
touch any body (carrying). Height thresholds are never used, so picking a box
off the floor is not a fall.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from alas.envs.humanoid import BODY_NAMES, FOOT_BODIES, HAND_BODIES
from alas.envs.scene import SLOTS, SceneIds

FLOOR, WALL, FURNITURE, BOX, HUMAN = 0, 1, 2, 3, 4
SEAT_BODIES = ("Pelvis", "L_Hip", "R_Hip", "L_Knee", "R_Knee")


@dataclass
class ContactFlags:
    """Per-world flags of the current step (all (N,) bool unless noted)."""

    fall: torch.Tensor
    hand_box: torch.Tensor  # (N, 2) left, right hand (wrist or hand body) touching the box
    foot_slot: torch.Tensor  # (N, 2, S) left, right foot (ankle or toe) touching slot s
    box_support: torch.Tensor  # box touching the floor or furniture
    body_slot: torch.Tensor  # (N, S) any humanoid body touching slot s


class ContactClassifier:
    """Static lookup tables for one compiled scene model, on ``device``."""

    def __init__(self, m: mujoco.MjModel, ids: SceneIds, device: str):
        ng = m.ngeom
        cls = np.full(ng, FURNITURE, dtype=np.int64)
        slot = np.full(ng, -1, dtype=np.int64)
        hbody = np.full(ng, -1, dtype=np.int64)  # index into BODY_NAMES
        for s, (g0, k) in enumerate(zip(ids.slot_geom_start, ids.slot_ngeom)):
            slot[g0:g0 + k] = s
            cls[g0:g0 + k] = BOX if SLOTS[s] == "box" else FURNITURE
        # imported objects are virtual slots len(SLOTS) + j (scene=front3d; none otherwise)
        for j, (g0, k) in enumerate(zip(ids.object_geom_start, ids.object_ngeom)):
            slot[g0:g0 + k] = len(SLOTS) + j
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
            if b in FOOT_BODIES:
                allowed[i, [FLOOR, WALL, FURNITURE]] = True
            if b in HAND_BODIES:
                allowed[i, [WALL, FURNITURE]] = True
            if b in SEAT_BODIES:
                allowed[i, FURNITURE] = True
        side = np.full(nb, -1, dtype=np.int64)  # 0 left, 1 right
        for names, tag in ((FOOT_BODIES, "foot"), (HAND_BODIES, "hand")):
            for b in names:
                side[BODY_NAMES.index(b)] = 0 if b.startswith("L_") else 1
        t = lambda a: torch.as_tensor(a, device=device)  # noqa: E731
        self.cls, self.slot, self.hbody = t(cls), t(slot), t(hbody)
        self.allowed = t(allowed)
        self.is_foot = t(np.isin(BODY_NAMES, FOOT_BODIES))
        self.is_hand = t(np.isin(BODY_NAMES, HAND_BODIES))
        self.side = t(side)
        self.num_slots = len(SLOTS) + len(ids.object_geom_start)

    def __call__(self, geom: torch.Tensor, world: torch.Tensor, nacon: torch.Tensor, n: int) -> ContactFlags:
        """Flags from contact rows: ``geom`` (R, 2) int, ``world`` (R,) int, ``nacon`` (1,) int."""
        r = geom.shape[0]
        dev = geom.device
        valid = torch.arange(r, device=dev) < nacon.to(dev)
        g = geom.long().clamp_min(0)
        w = torch.where(valid, world.long(), torch.full_like(world.long(), n))
        flags_fall = torch.zeros(n + 1, device=dev)
        hand_box = torch.zeros(n + 1, 2, device=dev)
        foot_slot = torch.zeros(n + 1, 2, self.num_slots, device=dev)
        body_slot = torch.zeros(n + 1, self.num_slots, device=dev)
        box_support = torch.zeros(n + 1, device=dev)
        for a, b in ((0, 1), (1, 0)):
            ca, cb = self.cls[g[:, a]], self.cls[g[:, b]]
            hb = self.hbody[g[:, a]].clamp_min(0)
            human = ca == HUMAN
            env_other = cb < HUMAN
            ok = self.allowed[hb, cb.clamp(max=BOX)]
            flags_fall.index_add_(0, w, (human & env_other & ~ok).float())
            sb = self.slot[g[:, b]]
            side = self.side[hb].clamp_min(0)
            hit_box = human & (cb == BOX) & self.is_hand[hb]
            hand_box.index_put_((w, side), hit_box.float(), accumulate=True)
            on_slot = human & (sb >= 0)
            foot_hit = on_slot & self.is_foot[hb]
            foot_slot.index_put_((w, side, sb.clamp_min(0)), foot_hit.float(), accumulate=True)
            body_slot.index_put_((w, sb.clamp_min(0)), on_slot.float(), accumulate=True)
            box_support.index_add_(0, w, ((ca == BOX) & ((cb == FLOOR) | (cb == FURNITURE))).float())
        return ContactFlags(fall=flags_fall[:n] > 0, hand_box=hand_box[:n] > 0, foot_slot=foot_slot[:n] > 0,
                            box_support=box_support[:n] > 0, body_slot=body_slot[:n] > 0)
