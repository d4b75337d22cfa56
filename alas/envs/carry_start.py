"""Carry starts spread over the phases of a carry, so that training visits every phase from the first iteration.

``reset.carry_phases`` gives the probabilities of ``approach`` (the layout's start), ``at_box`` (standing 0.45-0.6 m
before the box, on the line from the layout's start, facing it), ``reach`` (at the box, facing one of its faces
across the box's y extent, the hands 1 cm off its two y faces: ``tasks.carry.reaching_poses``; the box stays on its
support, so the pick-up starts there), ``held`` (the box in the hands 20-70 % of the way to its destination),
``at_target`` (in the hands, 80-95 % of the way) and ``put_down`` (the box over the target, half the success radius
short of it along the route, 0.05-0.35 m above the height at which the weld grasp lets it go, in the hands of the
reach table's pose for that height: only the lowering is left; weld grasp only, the hands do not squeeze).
Held-out trials always start with ``approach``, as an evaluation does.

A held start faces the destination with the arms in the holding pose of that box's width
(``tasks.carry.holding_poses``) and the box between the hands; the humanoid's footprint must clear the furniture,
the box only the furniture it does not pass over (a destination platform lower than its underside). A phase whose
spot is blocked falls back to ``approach``; a ``reach`` start whose box is too low, too high or too narrow for the
reach table, or whose spot is blocked, falls back to ``at_box``; a ``put_down`` start the table has no pose for, or
whose spot is blocked, falls back to ``at_target`` (so does every ``put_down`` start of the physical grasp, whose
weight joins ``at_target``'s). All positions are world frame, metres.
``alas.envs.kernels.carry_start`` is the Warp counterpart (``sim.env_kernels``); this module is its reference.
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch

from alas.envs import rng
from alas.envs.layouts import BOX_SIDES
from alas.envs.longhorizon import Plan
from alas.envs.rotations import mat_heading, quat_to_mat, rotate_z, yaw_quat
from alas.envs.scene import SLOT_RISE, SLOTS
from alas.envs.tasks import SKILL_ID, carry

HELD_RADIUS = 0.35  # m, humanoid footprint (feet apart, elbows out) that must clear furniture
HELD_TRIES = 8  # spots along the route tried per held start (fractions of the phase's stretch)
PHASES = ("approach", "at_box", "held", "at_target", "reach", "put_down")  # the phase ids, in this order
AT_BOX, HELD, AT_TARGET, REACH, PUT_DOWN = (PHASES.index(k) for k in PHASES[1:])
PUT_DOWN_LIFT = (0.05, 0.35)  # m above the weld's release height: the range a put_down start holds the box at
PUT_DOWN_BACK = 0.5  # of the success radius: a put_down box stands short of its target, the feet off its support


def clear_of_furniture(
    xy: torch.Tensor,
    radius,
    slot_pos: torch.Tensor,
    slot_yaw: torch.Tensor,
    slot_dims: torch.Tensor,
    ignore: torch.Tensor | None = None,
) -> torch.Tensor:
    """(N, F) whether discs at ``xy`` (N, F, 2) of ``radius`` m (float or (N,)) clear every furniture footprint of
    the procedural slots ``slot_pos`` (N, S, 3), ``slot_yaw`` (N, S), ``slot_dims`` (N, S, 3); ``ignore`` (N, S - 1)
    bool: furniture slots (1 ..) that do not count."""
    fur = slice(1, len(SLOTS))  # slot 0 is the box itself
    pos, yaw, dims = slot_pos[:, fur], slot_yaw[:, fur], slot_dims[:, fur]  # (N, S', ...)
    local = rotate_z(xy[:, :, None] - pos[:, None, :, :2], -yaw[:, None])  # (N, F, S', 2) slot frames
    out = (local.abs() - dims[:, None, :, :2] / 2).clamp_min(0).norm(dim=-1)  # distance to each footprint
    r = radius if isinstance(radius, float) else radius[:, None, None]
    ok = out > r  # (N, F, S')
    if ignore is not None:
        ok = ok | ignore[:, None]
    return ok.all(-1)


class CarryStart:
    """Moves the humanoid and the box of Carry starts to their phase's spot (see the module docstring)."""

    def __init__(
        self,
        mjm: mujoco.MjModel,
        stand_q: np.ndarray,
        plan: Plan,
        phases,
        box_kind: torch.Tensor,
        joint_lo: torch.Tensor,
        joint_hi: torch.Tensor,
        box_qpos: int,
        seed: int,
        held_out: bool,
        weld_release: float | None,
        tol: float,
    ):
        """``phases``: ``reset.carry_phases``; ``box_kind`` (L,) which of ``BOX_SIDES`` each layout's box is;
        ``joint_lo`` / ``joint_hi`` (69,) rad joint limits; ``box_qpos`` the box's qpos address; ``weld_release``
        m, ``task.skills.carry.weld_release`` of the weld grasp (None: the physical grasp, no ``put_down`` start);
        ``tol`` m, the transport success radius (``task.skills.carry.tol``)."""
        dev = box_kind.device
        t = lambda a: torch.as_tensor(a, dtype=torch.float32, device=dev)  # noqa: E731
        hold_q, hold_c = carry.holding_poses(mjm, stand_q, BOX_SIDES[:, 1])
        self.hold_q, self.hold_centre = t(hold_q), t(hold_c)  # (B, 69) arm poses, (B, 3) box centre, pelvis frame
        reach_q, reach_c, reach_ok = carry.reaching_poses(mjm, stand_q, BOX_SIDES)
        self.reach_q, self.reach_centre = t(reach_q), t(reach_c)  # (B, R, 69), (B, R, 3) pelvis heading frame
        self.reach_ok = torch.as_tensor(reach_ok, device=dev)  # (B, R) the table has a pose there
        self.reach_rise0 = float(carry.REACH_RISES[0])  # m, the table's first row
        self.reach_step = float(carry.REACH_RISES[1] - carry.REACH_RISES[0])  # m between rows
        self.enabled = "carry" in plan.skills  # static: plans without Carry skip this work every step
        self.plan, self.box_kind, self.seed, self.held_out = plan, box_kind, seed, held_out
        self.lo, self.hi, self.box_qpos = joint_lo, joint_hi, box_qpos
        self._fracs = t(np.arange(HELD_TRIES) / HELD_TRIES)[None]  # (1, F) offsets tried along the phase's stretch
        w = t([float(getattr(phases, k)) for k in PHASES])
        if weld_release is None:  # without the weld nothing holds a put_down start's box: at_target instead
            w[AT_TARGET], w[PUT_DOWN] = w[AT_TARGET] + w[PUT_DOWN], 0.0
        self._cdf = (w.cumsum(0) / w.sum())[:-1]  # (5,) upper bounds of the phases but the last
        rel = 0.0 if weld_release is None else float(weld_release)
        self.put_down_lift = (rel + PUT_DOWN_LIFT[0], rel + PUT_DOWN_LIFT[1])  # m over its rest: lowest, highest
        self.put_down_back = PUT_DOWN_BACK * float(tol)  # m short of the target along the route (XY)
        self._box_r = t(np.linalg.norm(BOX_SIDES[:, :2], axis=1) / 2)  # (B,) m, the box's footprint radius
        self._box_half_z = t(BOX_SIDES[:, 2] / 2)  # (B,) m, half the box's height
        self._rise = t(SLOT_RISE[1:])  # (S - 1,) m each furniture slot reaches above its height

    def _table_row(self, rise: torch.Tensor, kind: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The reach table's row (N,) for a box centre ``rise`` (N,) m above the root, clamped into the table, and
        whether the table has a pose there for box ``kind`` (N,)."""
        row = torch.round((rise - self.reach_rise0) / self.reach_step).long()
        inside = (row >= 0) & (row < self.reach_ok.shape[1])
        row = row.clamp(0, self.reach_ok.shape[1] - 1)
        return row, inside & self.reach_ok[kind, row]

    def __call__(
        self,
        qpos: torch.Tensor,
        start: torch.Tensor,
        episode: torch.Tensor,
        layout: torch.Tensor,
        slot_pos: torch.Tensor,
        slot_yaw: torch.Tensor,
        slot_dims: torch.Tensor,
        target_pos: torch.Tensor,
    ) -> torch.Tensor:
        """Change the start state ``qpos`` (N, nq) in place for worlds whose start subtask ``start`` (N,) is a Carry;
        ``episode`` (N,) and ``layout`` (N,) of each world, its placed slots and ``target_pos`` (N, K, 3).

        Returns (N,) bool: the world starts with the box in its hands."""
        if not self.enabled:
            return torch.zeros_like(start, dtype=torch.bool)
        n = qpos.shape[0]
        idx = torch.arange(n, device=qpos.device)
        u = rng.uniform(self.seed, idx, episode, rng.STREAM_HELD, 3)
        is_carry = self.plan.skill_ids[start] == SKILL_ID["carry"]
        phase = (u[:, 0:1] >= self._cdf).sum(-1)  # (N,) the index in PHASES
        phase = torch.where(is_carry & (not self.held_out), phase, torch.zeros_like(phase))
        b = self.box_qpos
        box0 = qpos[:, b : b + 3]
        goal = target_pos[idx, start]
        kind = self.box_kind[layout]  # (N,) which of the carry boxes
        clear = lambda xy, r, ignore=None: clear_of_furniture(xy, r, slot_pos, slot_yaw, slot_dims, ignore)  # noqa: E731
        to_box = box0[:, :2] - qpos[:, :2]  # from the layout's start
        # reach: facing the box along its x axis (the side nearer the layout's start), the hands around its y faces
        row, in_table = self._table_row(box0[:, 2] - qpos[:, 2], kind)
        box_yaw = mat_heading(quat_to_mat(qpos[:, b + 3 : b + 7]))  # the box turns about z only
        facing = torch.stack([torch.cos(box_yaw), torch.sin(box_yaw)], -1)
        yaw_reach = box_yaw + torch.pi * ((facing * to_box).sum(-1) < 0).float()
        reach_xy = box0[:, :2] - rotate_z(self.reach_centre[kind, row][:, :2], yaw_reach)
        reach = (phase == REACH) & in_table & clear(reach_xy[:, None], 0.15)[:, 0]
        phase = torch.where((phase == REACH) & ~reach, torch.full_like(phase, AT_BOX), phase)  # else at the box
        # put down: the box over the target (short of its centre), lifted, in the reaching pose of its height
        yaw = torch.atan2(goal[:, 1] - box0[:, 1], goal[:, 0] - box0[:, 0])
        lo_lift, hi_lift = self.put_down_lift
        heading = torch.stack([torch.cos(yaw), torch.sin(yaw)], -1)  # (N, 2) along the route
        pd_box_xy = goal[:, :2] - self.put_down_back * heading
        box_pd = torch.cat([pd_box_xy, (goal[:, 2] + lo_lift + (hi_lift - lo_lift) * u[:, 2])[:, None]], -1)
        row_pd, in_table_pd = self._table_row(box_pd[:, 2] - qpos[:, 2], kind)
        pd_xy = pd_box_xy - rotate_z(self.reach_centre[kind, row_pd][:, :2], yaw)
        put_down = (phase == PUT_DOWN) & in_table_pd & clear(pd_xy[:, None], 0.15)[:, 0]
        phase = torch.where((phase == PUT_DOWN) & ~put_down, torch.full_like(phase, AT_TARGET), phase)
        # at the box: on the line from the layout's start to the box, facing it
        yaw_box = torch.atan2(to_box[:, 1], to_box[:, 0])
        standoff = 0.45 + 0.15 * u[:, 2:3]
        near_xy = box0[:, :2] - standoff * to_box / torch.linalg.norm(to_box, dim=-1, keepdim=True).clamp_min(1e-6)
        at_box = (phase == AT_BOX) & clear(near_xy[:, None], 0.15)[:, 0]  # feet clear a pedestal
        qpos[:, 0:2] = torch.where(at_box[:, None], near_xy, qpos[:, 0:2])
        qpos[:, 3:7] = torch.where(at_box[:, None], yaw_quat(yaw_box), qpos[:, 3:7])
        # in the hands: candidate spots along the route (the box, not the pelvis, sits on it); the first whose
        # humanoid footprint and box clear every furniture slot is used
        held = (phase == HELD) | (phase == AT_TARGET)
        centre = self.hold_centre[kind]
        lo = torch.where(phase == AT_TARGET, 0.8, 0.2)[:, None]
        width = torch.where(phase == AT_TARGET, 0.15, 0.5)[:, None]
        frac = lo + width * torch.remainder(u[:, 1:2] + self._fracs, 1.0)  # (N, F)
        route = box0[:, None, :2] + frac[..., None] * (goal[:, None, :2] - box0[:, None, :2])  # (N, F, 2)
        pelvis_c = route - rotate_z(centre[:, :2], yaw)[:, None]
        bottom = qpos[:, 2] + centre[:, 2] - self._box_half_z[kind]  # (N,) m, the held box's underside
        fur = slice(1, len(SLOTS))  # the procedural furniture slots, as clear_of_furniture reads them
        top = slot_pos[:, fur, 2] + slot_dims[:, fur, 2] + self._rise  # (N, S - 1) m, each furniture slot's top
        ok = clear(pelvis_c, HELD_RADIUS) & clear(route, self._box_r[kind], top < bottom[:, None])  # box over lower
        held = held & ok.any(1)
        pelvis_xy = pelvis_c[idx, ok.float().argmax(1)]  # argmax: the first clear spot
        box = torch.cat([pelvis_xy + rotate_z(centre[:, :2], yaw), (qpos[:, 2] + centre[:, 2])[:, None]], -1)
        na = self.hold_q.shape[1]

        def pose(mask, xy, q, joints, box=None):  # the worlds of mask (N,) at xy turned by q, joints (N, 69)
            m = mask[:, None]
            qpos[:, 0:2] = torch.where(m, xy, qpos[:, 0:2])
            qpos[:, 3:7] = torch.where(m, q, qpos[:, 3:7])
            qpos[:, 7 : 7 + na] = torch.where(m, torch.clamp(joints, self.lo, self.hi), qpos[:, 7 : 7 + na])
            if box is not None:  # the box there too, turned like the humanoid
                qpos[:, b : b + 3] = torch.where(m, box, qpos[:, b : b + 3])
                qpos[:, b + 3 : b + 7] = torch.where(m, q, qpos[:, b + 3 : b + 7])

        pose(held, pelvis_xy, yaw_quat(yaw), self.hold_q[kind], box)
        pose(reach, reach_xy, yaw_quat(yaw_reach), self.reach_q[kind, row])
        pose(put_down, pd_xy, yaw_quat(yaw), self.reach_q[kind, row_pd], box_pd)
        return held | put_down
