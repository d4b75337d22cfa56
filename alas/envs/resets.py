"""Resets: the layout pool on the device, what a reset draws (layout, rotation, start subtask) and the start state.

Every draw is a function of (seed, world, episode, stream) (``alas.envs.rng``): a world's resets do not depend on
the other worlds or on when they happen, and nothing syncs with the host. Training draws a layout among the open
``curriculum`` fraction of the difficulty-sorted pool, a quarter-turn rotation about the room's centre (none in an
imported house) and a start subtask with probabilities ``start_weights``. Held-out trial ``t`` plays layout
``trial_layout[t % L]`` at rotation ``(t // L) % 4`` from the plan's first subtask. Positions are world frame,
metres; yaws radians about +z. With ``sim.env_kernels`` the Warp kernel ``alas.envs.kernels.reset`` draws and builds
the same resets in place; this module is its reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from alas.envs import rng
from alas.envs.house_layouts import build_front3d_pool
from alas.envs.imported_scene import ImportedScene
from alas.envs.layouts import BOX_SIDES, LayoutCfg, LayoutPool, build_pool
from alas.envs.longhorizon import Plan
from alas.envs.rotations import rotate_z, yaw_quat
from alas.envs.scene import SLOT_ID

HELD_OUT_SEED_OFFSET = 7_919_000  # held-out pools use seed + this: training never samples them
PARKED_X = 20.0  # m, slots beyond this x are parked (never rotated with the room)


def layout_pool(
    task: str, cfg: LayoutCfg, seed: int, held_out: bool, imported: ImportedScene | None, max_climb_height: float | None
) -> LayoutPool:
    """The task's pool of the procedural room or of the ``imported`` house (``max_climb_height`` m: its highest
    climb target), seeded by ``seed`` (held-out pools by ``seed + HELD_OUT_SEED_OFFSET``)."""
    pool_seed = seed + (HELD_OUT_SEED_OFFSET if held_out else 0)
    if imported is None:
        return build_pool(task, cfg, pool_seed)
    return build_front3d_pool(task, cfg, pool_seed, imported, max_climb_height=max_climb_height)


@dataclass
class DeviceLayouts:
    """A ``LayoutPool`` of L layouts (K subtasks, S slots) as device tensors; see ``alas.envs.layouts.LayoutPool``."""

    slot_pos: torch.Tensor  # (L, S, 3)
    slot_yaw: torch.Tensor  # (L, S)
    slot_dims: torch.Tensor  # (L, S, 3)
    start_xy: torch.Tensor  # (L, K, 2)
    start_yaw: torch.Tensor  # (L, K)
    start_z: torch.Tensor  # (L, K)
    box_pos: torch.Tensor  # (L, K, 3)
    box_yaw: torch.Tensor  # (L, K)
    target_pos: torch.Tensor  # (L, K, 3)
    target_slot: torch.Tensor  # (L, K) long
    path: torch.Tensor  # (L, K, P, 2)
    path_duration: torch.Tensor  # (L, K)
    density: torch.Tensor  # (L,) kg/m^3 of the box
    box_kind: torch.Tensor  # (L,) long, which of ``BOX_SIDES`` the box is
    trial_layout: torch.Tensor  # (L,) long, the layout of held-out trial t % L
    size: int  # L, a host int: the step never touches the pool's numpy arrays

    @classmethod
    def from_pool(cls, pool: LayoutPool, device) -> DeviceLayouts:
        """``trial_layout`` is a fixed shuffle of the difficulty-sorted pool (seeded by ``pool.seed``), so any number
        of held-out trials samples every difficulty, not the easiest layouts first."""
        t = lambda a, dt=torch.float32: torch.as_tensor(a, dtype=dt, device=device)  # noqa: E731
        slot_dims = t(pool.slot_dims)
        box_dims = slot_dims[:, SLOT_ID["box"]]  # (L, 3)
        return cls(
            slot_pos=t(pool.slot_pos),
            slot_yaw=t(pool.slot_yaw),
            slot_dims=slot_dims,
            start_xy=t(pool.start_xy),
            start_yaw=t(pool.start_yaw),
            start_z=t(pool.start_z),
            box_pos=t(pool.box_pos),
            box_yaw=t(pool.box_yaw),
            target_pos=t(pool.target_pos),
            target_slot=t(pool.target_slot, torch.long),
            path=t(pool.path),
            path_duration=t(pool.path_duration),
            density=t(pool.box_density),
            box_kind=torch.cdist(box_dims, t(BOX_SIDES)).argmin(-1),
            trial_layout=t(np.random.default_rng(pool.seed).permutation(len(pool)), torch.long),
            size=len(pool),
        )

    def placed(self, layout: torch.Tensor, rot: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per world (N, ...): the slots, targets and paths of layout ``layout`` (N,) turned by ``rot`` (N,) rad about
        the room's centre (parked slots stay where they wait)."""
        sp = self.slot_pos[layout]
        parked = sp[..., 0] > PARKED_X
        rz = rot[:, None]
        return {
            "slot_pos": torch.where(parked[..., None], sp, rotate_z(sp, rz)),
            "slot_yaw": self.slot_yaw[layout] + rz,
            "slot_dims": self.slot_dims[layout],
            "target_pos": rotate_z(self.target_pos[layout], rz),
            "target_slot": self.target_slot[layout],
            "path": rotate_z(self.path[layout], rz[..., None]),
            "path_duration": self.path_duration[layout],
        }


class Resets:
    """What a reset draws and the standing state it starts from (constants only; the env keeps the per-world state).

    ``reset``: the ``task.reset`` config; ``rotate``: quarter turns of the room (false in an imported house);
    ``stand_q`` / ``joint_lo`` / ``joint_hi`` (69,) rad; ``pelvis_height`` m of the standing pose on flat ground.
    """

    def __init__(
        self,
        seed: int,
        plan: Plan,
        layouts: DeviceLayouts,
        held_out: bool,
        rotate: bool,
        reset,
        mid_plan_resets: bool,
        stand_q: torch.Tensor,
        joint_lo: torch.Tensor,
        joint_hi: torch.Tensor,
        pelvis_height: float,
        box_qpos: int,
        nq: int,
        nv: int,
    ):
        self.seed, self.plan, self.layouts, self.held_out = seed, plan, layouts, held_out
        self.turns = 4 if rotate else 1
        self.mid_plan_resets = bool(mid_plan_resets)
        self.floor, self.first_bonus = float(reset.start_weight_floor), float(reset.first_subtask_bonus)
        self.yaw_noise, self.joint_noise = float(reset.yaw_noise), float(reset.joint_noise)  # rad std
        self.vel_noise, self.lift = float(reset.vel_noise), float(reset.lift)  # m/s std, m
        self.pelvis_height = pelvis_height
        self.stand_q, self.lo, self.hi = stand_q, joint_lo, joint_hi
        self.box_qpos, self.nq, self.nv = box_qpos, nq, nv
        dev = stand_q.device
        # a constant built once: creating small tensors per step would copy from the host every step
        self._first_only = torch.nn.functional.one_hot(torch.tensor(0), plan.num_subtasks).float().to(dev)

    def sample(
        self,
        world: torch.Tensor,
        episode: torch.Tensor,
        trial: torch.Tensor,
        curriculum: torch.Tensor,
        success_ema: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Layout index (N,), rotation (N,) in quarter turns and start subtask (N,) for every world ``world`` (N,) at
        its ``episode`` (N,) (held-out: its ``trial`` (N,)); ``curriculum`` () the open fraction of the pool."""
        n_layouts, turns = self.layouts.size, self.turns
        if self.held_out:
            return self.layouts.trial_layout[trial % n_layouts], (trial // n_layouts) % turns, torch.zeros_like(trial)
        u = rng.uniform(self.seed, world, episode, rng.STREAM_LAYOUT, 3)
        hi = (curriculum.clamp(0.05, 1.0) * n_layouts).ceil()
        layout = (u[:, 0] * hi).long().clamp(max=n_layouts - 1)
        rot = (u[:, 1] * turns).long().clamp(max=turns - 1)
        start = self.plan.sample_start(u[:, 2], self.start_weights(success_ema))
        return layout, rot, start

    def start_weights(self, success_ema: torch.Tensor) -> torch.Tensor:
        """(K,) probabilities of starting inside subtask k: more where the skill's ``success_ema`` (len(SKILLS),) is
        low, none in a subtask that training does not visit."""
        plan = self.plan
        if plan.num_subtasks == 1 or not self.mid_plan_resets:
            return self._first_only
        ema = success_ema[plan.skill_ids]
        w = 1.0 - ema + self.floor
        w[0] = w[0] + self.first_bonus
        w = w * plan.trained
        return w / w.sum()

    def standing_state(
        self, world: torch.Tensor, episode: torch.Tensor, layout: torch.Tensor, rot: torch.Tensor, start: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """qpos (N, nq), qvel (N, nv) at the start of subtask ``start`` (N,) of ``layout`` (N,) turned by ``rot``
        (N,) rad: the humanoid standing at the layout's start (noisy heading, joints and root velocity), the box
        where the layout puts it."""
        lay = self.layouts
        n, dev = world.shape[0], world.device
        u = rng.normal(self.seed, world, episode, rng.STREAM_POSE, self.stand_q.shape[0] + 8)
        xy = rotate_z(lay.start_xy[layout, start], rot)
        yaw = lay.start_yaw[layout, start] + rot + self.yaw_noise * u[:, 0]
        z = lay.start_z[layout, start] + self.pelvis_height + self.lift
        qpos = torch.zeros(n, self.nq, device=dev)
        qpos[:, 0:2], qpos[:, 2] = xy, z
        qpos[:, 3:7] = yaw_quat(yaw)
        q = self.stand_q + self.joint_noise * u[:, 8:]
        qpos[:, 7 : 7 + q.shape[1]] = torch.clamp(q, self.lo, self.hi)
        bq = self.box_qpos
        qpos[:, bq : bq + 3] = rotate_z(lay.box_pos[layout, start], rot)
        qpos[:, bq + 3 : bq + 7] = yaw_quat(lay.box_yaw[layout, start] + rot)
        qvel = torch.zeros(n, self.nv, device=dev)
        qvel[:, 0:3] = self.vel_noise * u[:, 1:4]
        return qpos, qvel
