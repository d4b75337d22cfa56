"""The weld grasp assist of Carry (``task.skills.carry.grasp: weld``): MuJoCo weld equalities between each hand and
the box, switched on and off per world.

``add_grasp_welds`` adds two inactive welds (``L_Hand`` - box, ``R_Hand`` - box) to the scene spec. ``WeldGrasp``
switches both on in a world when, in its Carry subtask, both hands touch the box (wherever it rests: the policy
still has to lift it off its support, which the grasp test needs), or, with ``weld_reach`` > 0, both hand bodies'
origins (the wrists) come within ``weld_reach`` m of its surface (:func:`box_surface_distance`; the box is then held
where it was, off the hands by up to that distance), or when the episode starts with the box held;
each weld then keeps the box at the pose relative to its hand that it had at that moment (written into the world's
``eq_data``: the relative position in the hand's frame and the relative quaternion, anchor at the box origin).
Both switch off when the box is over its target (within ``tol`` m, XY) and at most ``weld_release`` m above its
resting height there (the target is the centre of the box resting there: the box is set down, or let go just above
it), when the hands spread more than ``weld_open`` m beyond their distance at the grasp (the policy opens its
hands), or when the world leaves its Carry subtask; a reset switches them off (``eq_active0``) before a held start
switches them on again. No new grasp starts while the box is over its target (within ``tol``, XY, at any height:
a box let go just above its rest stays where the arms hug it, and a weld that came back as it rose over
``weld_release`` would never let it go) or while the hands are still spread from the last one.

``eq_active`` is per world in mujoco_warp's data and ``eq_data`` a per-world model field
(``sim.per_world_fields``); every update is masked torch maths on their views, with no host synchronisation.
"""

from __future__ import annotations

import mujoco
import torch
import warp as wp

from alas.envs.rotations import quat_conj, quat_mul, quat_to_mat
from alas.envs.sim import BatchedSim

GRASP_MODES = ("physical", "weld")
WELD_HANDS = ("L_Hand", "R_Hand")
BOX_BODY = "box"


def check_grasp_mode(mode: str) -> bool:
    """True for ``weld``, False for ``physical``; a clear error for anything else."""
    if mode not in GRASP_MODES:
        raise ValueError(f"task.skills.carry.grasp={mode!r}: expected one of {' | '.join(GRASP_MODES)}")
    return mode == "weld"


def box_surface_distance(
    points: torch.Tensor, box_pos: torch.Tensor, box_quat: torch.Tensor, half: torch.Tensor
) -> torch.Tensor:
    """(N, K) m from each of ``points`` (N, K, 3) to the surface of a box at ``box_pos`` (N, 3), ``box_quat`` (N, 4)
    (w, x, y, z) with half extents ``half`` (N, 3), all in the world frame; 0 inside the box."""
    local = ((points - box_pos[:, None])[..., None, :] @ quat_to_mat(box_quat)[:, None]).squeeze(-2)  # (N, K, 3)
    return torch.linalg.norm((local.abs() - half[:, None]).clamp_min(0.0), dim=-1)


def add_grasp_welds(spec: mujoco.MjSpec) -> None:
    """Two inactive weld equalities ``grasp_<hand>`` (body1 = the hand, body2 = the box) in ``spec``."""
    for hand in WELD_HANDS:
        spec.add_equality(
            name=f"grasp_{hand}",
            type=mujoco.mjtEq.mjEQ_WELD,
            objtype=mujoco.mjtObj.mjOBJ_BODY,
            name1=hand,
            name2=BOX_BODY,
            active=False,
        )


class WeldGrasp:
    """Both grasp welds of ``n`` worlds (module docstring). ``sim`` must hold ``eq_data`` per world."""

    def __init__(self, sim: BatchedSim, mjm: mujoco.MjModel, release: float, open_dist: float, tol: float):
        self.sim = sim
        dev = sim.device
        eq = [mjm.equality(f"grasp_{h}").id for h in WELD_HANDS]
        self.eq_ids = torch.tensor(eq, device=dev)  # (2,) the welds' equality ids
        self._first = eq[0]  # a host int: indexing with it needs no device read
        self.hand_ids = torch.tensor([mjm.body(h).id for h in WELD_HANDS], device=dev)  # (2,)
        self.box_id = mjm.body(BOX_BODY).id
        self.release, self.open_dist, self.tol = float(release), float(open_dist), float(tol)
        self.eq_active = wp.to_torch(sim.d.eq_active)  # (N, neq) bool, the data's own
        self.eq_data = sim.model_field("eq_data")  # (N, neq, >= 11) the model's per-world weld data
        # m between the hands at the last grasp of the episode (inf: none yet)
        self.gap0 = torch.full((sim.num_envs,), float("inf"), device=dev)

    @property
    def engaged(self) -> torch.Tensor:
        """(N,) bool: the welds hold the box."""
        return self.eq_active[:, self._first]

    def _hand_gap(self) -> torch.Tensor:
        h = self.sim.xpos[:, self.hand_ids]  # (N, 2, 3)
        return torch.linalg.norm(h[:, 0] - h[:, 1], dim=-1)

    def relative_pose(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The box's pose in each hand's frame now: position (N, 2, 3) m and quaternion (N, 2, 4) (w, x, y, z)."""
        s = self.sim
        xh, qh = s.xpos[:, self.hand_ids], s.xquat[:, self.hand_ids]  # (N, 2, 3), (N, 2, 4)
        xb, qb = s.xpos[:, self.box_id], s.xquat[:, self.box_id]  # (N, 3), (N, 4)
        rel_pos = (quat_to_mat(qh).transpose(-1, -2) @ (xb[:, None] - xh)[..., None]).squeeze(-1)
        rel_quat = quat_mul(quat_conj(qh), qb[:, None].expand_as(qh))
        return rel_pos, rel_quat

    def update(
        self,
        in_carry: torch.Tensor,
        both_hands: torch.Tensor,
        box_offset: torch.Tensor,
        reset: torch.Tensor,
        held_start: torch.Tensor,
    ) -> None:
        """After a control step and its resets: ``in_carry`` (N,) the world's current subtask is Carry,
        ``both_hands`` (N,) both hands touch the box this step, ``box_offset`` (N, 3) m the box centre minus its
        target's, ``reset`` (N,) the worlds this step reset (their welds are already off) and ``held_start`` (N,)
        the episodes that started with the box held. Switches the welds on and off as the module docstring says."""
        self.gap0 = torch.where(reset, torch.full_like(self.gap0, float("inf")), self.gap0)
        on = self.engaged
        gap = self._hand_gap()
        over = torch.linalg.norm(box_offset[:, :2], dim=-1) <= self.tol
        near, opened = over & (box_offset[:, 2] <= self.release), gap - self.gap0 > self.open_dist
        # no new grasp over the target or with the hands still spread from the last one; a held start always grasps
        start = in_carry & ~on & ~near & ((both_hands & ~opened & ~over) | (reset & held_start))
        off = ~in_carry | near | opened
        rel_pos, rel_quat = self.relative_pose()
        ids = self.eq_ids
        data = self.eq_data[:, ids]  # (N, 2, D) copy
        data[..., 0:3] = 0.0  # anchor: the box origin (the compiled welds' anchor is not)
        data[..., 3:6] = rel_pos
        data[..., 6:10] = rel_quat
        self.eq_data[:, ids] = torch.where(start[:, None, None], data, self.eq_data[:, ids])
        self.gap0 = torch.where(start, gap, self.gap0)
        now = (on & ~off) | start
        self.eq_active[:, ids] = now[:, None].expand(-1, len(ids))
