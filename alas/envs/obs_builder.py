"""The observation groups of one control step, built from the simulator and the state the skills read.

``self`` and ``env`` are T-frame windows (``History``, current heading frame), ``critic`` the current frame only.
Every frame is a field name -> tensor dict that the field tables of ``alas.envs.observations`` order
(``SELF_FIELDS``, ``env_fields``, ``critic_fields``; units and frames are listed there). With ``sim.env_kernels`` the
Warp kernel ``alas.envs.kernels.obs`` builds the same windows; this module is its reference.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDict

from alas.envs.observations import PLAN_PROGRESS_FIELD, History, ordered
from alas.envs.rotations import mat_heading, mat_to_6d, quat_to_mat, yaw_mat
from alas.envs.scene import SLOT_ID, SceneIds
from alas.envs.sim import BatchedSim
from alas.envs.tasks import SKILL_ID, SKILLS, follow
from alas.envs.tasks.context import SkillContext


class ObsBuilder:
    """Observation windows of ``n`` worlds: ``history`` frames, ``waypoints`` path points ``waypoint_spacing`` s
    apart, a ``grid`` x ``grid`` height map. ``body_ids`` (24,) the SMPL bodies (pelvis first), ``num_joints`` the
    hinges (qpos from 7, qvel from 6), ``path_dt`` s between stored path points; ``critic`` the critic frame's fields
    (``observations.critic_fields``: ``CRITIC_FIELDS``, with ``plan_progress`` or without)."""

    def __init__(
        self,
        n: int,
        history: int,
        waypoints: int,
        waypoint_spacing: float,
        grid: int,
        body_ids: torch.Tensor,
        num_joints: int,
        ids: SceneIds,
        path_dt: float,
        device,
        critic: tuple,
    ):
        self.critic_fields = tuple(critic)
        self._plan_progress = PLAN_PROGRESS_FIELD in self.critic_fields
        self.history = History(n, history, waypoints, grid, device)
        self.body_ids, self.num_joints, self.path_dt = body_ids, num_joints, path_dt
        # bodies whose rotation matrices are read (pelvis, box); a device tensor, so no host copy per step
        self._rot_bodies = torch.tensor([1, int(ids.slot_body[SLOT_ID["box"]])], device=device)
        self._wp_offsets = waypoint_spacing * torch.arange(waypoints, device=device, dtype=torch.float32)  # (W,) s
        self._world = torch.arange(n, device=device)
        self._eye3 = torch.eye(3, device=device)
        self._half_up = torch.tensor([0.0, 0.0, 0.5], device=device)
        self._friction = torch.ones(n, 1, device=device)  # every object's friction coefficient

    def __call__(
        self,
        sim: BatchedSim,
        ctx: SkillContext,
        skill: torch.Tensor,
        subtask_left: torch.Tensor,
        episode_left: torch.Tensor,
        box_mass: torch.Tensor,
        height_map: Callable[[torch.Tensor], torch.Tensor],
        refill: torch.Tensor,
        plan_progress: torch.Tensor,
    ) -> TensorDict:
        """The observations after this step: ``ctx`` the current subtask's state, ``skill`` (N,) its skill id,
        ``subtask_left`` / ``episode_left`` (N,) s of time left, ``box_mass`` (N,) kg, ``height_map(yaw)`` -> (N, G^2);
        worlds in ``refill`` (N,) (just reset) fill their windows with the current frame; ``plan_progress`` (N,) k / K,
        the current subtask's index (clamped to K - 1) over the plan length, read when the critic has that field."""
        s, n = sim, sim.num_envs
        na = self.num_joints
        root = ctx.pelvis
        rots_w = quat_to_mat(s.xquat[:, self._rot_bodies])  # (N, 2, 3, 3) pelvis and box, world frame
        rot = rots_w[:, 0]  # (N, 3, 3) pelvis
        self_frame = self.history.self_frame(
            {
                "root_height": root[:, 2:3],
                "joint_pos": s.qpos[:, 7 : 7 + na],
                "joint_vel": s.qvel[:, 6 : 6 + na],
                "root_rot": mat_to_6d(rot),
                "root_linvel": s.qvel[:, 0:3],
                "root_angvel": (rot @ s.qvel[:, 3:6, None]).squeeze(-1),  # free joint: body frame -> world
                "body_pos": (s.xpos[:, self.body_ids[1:]] - root[:, None]).flatten(1),  # (N, 23 x 3)
            }
        )
        idx = self._world
        wp_w = follow.observe(ctx.path, ctx.sub_t, self.path_dt, self._wp_offsets)  # (N, W, 2)
        is_follow = (skill == SKILL_ID["follow"])[:, None, None]
        wp_rel = torch.where(is_follow, wp_w - root[:, None, :2], torch.zeros_like(wp_w))  # (N, W, 2)
        tslot = ctx.target_slot
        tsc = tslot.clamp_min(0)
        furn_pos = ctx.slot_pos[idx, tsc] + ctx.slot_dims[idx, tsc] * self._half_up  # centre of the block
        b3 = (tslot == SLOT_ID["box"])[:, None]
        obj_pos = torch.where(b3, ctx.box, furn_pos)
        obj_rot = torch.where(b3[..., None], rots_w[:, 1], yaw_mat(ctx.slot_yaw[idx, tsc]))
        obj_half = torch.where(b3, ctx.box_half, ctx.slot_dims[idx, tsc] / 2)
        obj_vel = torch.where(b3, ctx.box_vel, torch.zeros_like(ctx.box_vel))
        has_obj = (tslot >= 0)[:, None]
        env_frame = self.history.env_frame(
            {
                "skill": torch.nn.functional.one_hot(skill, len(SKILLS)).float(),
                "waypoints": wp_rel.flatten(1),
                "object_pos": torch.where(has_obj, obj_pos - root, torch.zeros_like(root)),
                "object_rot": mat_to_6d(torch.where(has_obj[..., None], obj_rot, self._eye3)),
                "object_size": torch.where(has_obj, obj_half, torch.zeros_like(obj_half)),
                "object_vel": obj_vel,
                "target_pos": ctx.target_pos - root,
                "height_map": height_map(mat_heading(rot)),
            }
        )
        self.history.push(self_frame, env_frame, refill)
        crit = {
            "object_mass": box_mass[:, None],
            "object_friction": self._friction,
            "hand_box": ctx.contacts.hand_box.float(),
            "subtask_time_left": subtask_left[:, None],
            "episode_time_left": episode_left[:, None],
            "path_progress": (ctx.sub_t / ctx.path_duration.clamp_min(1e-3)).clamp(0, 1)[:, None],
        }
        if self._plan_progress:
            crit["plan_progress"] = plan_progress[:, None]
        critic = ordered(self.critic_fields, crit)
        return TensorDict(
            {"self": self.history.self_obs(), "env": self.history.env_obs(), "critic": critic},
            batch_size=[n],
            device=s.device,
        )
