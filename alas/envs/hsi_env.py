"""The ALAS environment: N worlds of the humanoid in a furnished room running a task plan.

An rsl_rl 5.5.1 ``VecEnv``. One control step (1 / 30 s) of :meth:`HSIEnv.step`:

1. actions (N, 69), clipped to ``action_clip`` -> PD targets (``humanoid.ActionMap``) -> ``decimation`` physics steps;
2. contact flags (``contacts``) -> every plan skill's reward, success and failure in every world (``tasks``);
3. the plan's state machine (``longhorizon``): progress reward, subtask switches, episode ends; the regularisers;
4. logs, the per-skill success EMA and the layout curriculum (``env_log``);
5. auto-reset of finished worlds: layout, rotation, start subtask and standing state (``resets``), the Carry start
   phases (``carry_start``), the world's furniture and box sizes (``sizing``); with ``task.skills.carry.grasp=weld``
   the hand-box welds switch on or off (``grasp``);
6. observation windows (``obs_builder``, with the ``height_scan``).

Everything is batched torch on the simulator's device; nothing loops over worlds or syncs with the host. With
``sim.env_kernels`` the skill steps (2), the plan step and the regularisers (3), the resets (5) and the
observations (6) run in Warp kernels instead (``env_kernels``, one captured graph each); the torch code is their
reference.

Returns of ``step``: observations (TensorDict ``self`` (N, T, 220), ``env`` (N, T, d_env), ``critic`` (N, 7), 8 with
``task.obs.plan_progress``),
rewards (N,), dones (N,), extras with ``time_outs`` (N,), ``log`` (scalar tensors: reward terms, per-skill success,
tracking error, falls, unstable resets) and ``records`` (the episode-record tensors of all worlds; rows with
``done`` are finished attempts, see ``longhorizon.EPISODE_KEYS``).
"""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from alas.envs import humanoid_cfg
from alas.envs.carry_start import CarryStart
from alas.envs.contacts import ContactClassifier, ContactFlags
from alas.envs.env_kernels import EnvKernels
from alas.envs.env_log import EnvLog
from alas.envs.grasp import WeldGrasp, box_surface_distance, check_grasp_mode
from alas.envs.height_scan import HeightScan
from alas.envs.house_layouts import front3d_candidates
from alas.envs.humanoid import ACTUATED_BODIES, BODY_NAMES, ActionMap, HumanoidCfg, stand_pose
from alas.envs.imported_scene import load_scene_cfg
from alas.envs.layouts import LayoutCfg
from alas.envs.longhorizon import Plan
from alas.envs.mirror import Mirror
from alas.envs.obs_builder import ObsBuilder
from alas.envs.observations import SELF_FIELDS, critic_fields, env_fields
from alas.envs.resets import DeviceLayouts, Resets, layout_pool
from alas.envs.rotations import yaw_quat
from alas.envs.scene import SLOTS, build_scene_spec, scene_ids
from alas.envs.sim import BatchedSim, SimCfg, yaml_defaults
from alas.envs.sizing import PER_WORLD_FIELDS, WorldSizer
from alas.envs.tasks import SKILL_ID, SKILLS, TRACKERS, carry, climb, follow, sit
from alas.envs.tasks.context import SkillContext
from alas.motion import reference_starts

_SKILL_MODULES = {"follow": follow, "carry": carry, "climb": climb, "sit": sit}


def _plain(node):
    """A config section as nested ``SimpleNamespace`` (mappings named ``weights`` stay dicts)."""
    from omegaconf import OmegaConf

    d = OmegaConf.to_container(node, resolve=True) if not isinstance(node, dict) else node
    return SimpleNamespace(**{k: v if (k == "weights" or not isinstance(v, dict)) else _plain(v) for k, v in d.items()})


class HSIEnv(VecEnv):
    """See the module docstring.

    ``task_cfg``: the complete task config (``cfg.task`` of the Hydra tree, every key of ``alas.config.TaskConfig``),
    kept as ``cfg``, a plain ``SimpleNamespace`` copy: OmegaConf attribute access is slow on the hot path.
    ``scene``: the ``cfg.scene`` node (None or ``name: procedural``: the procedural room; ``name: front3d``: an
    imported house, see ``alas.envs.imported_scene``). An imported house is not rotated by quarter turns at reset.
    """

    def __init__(
        self,
        task_cfg,
        sim_cfg: SimCfg,
        seed: int = 0,
        held_out: bool = False,
        humanoid: HumanoidCfg | None = None,
        scene=None,
    ):
        self.cfg = c = _plain(task_cfg)
        self.task_name = str(c.name)
        self.seed = int(seed)
        self.held_out = held_out
        self.imported = load_scene_cfg(scene)
        max_climb = None
        if self.imported is not None:  # fail fast, before compiling anything, when the house lacks a target
            max_climb = float(scene.max_climb_height)
            front3d_candidates(self.task_name, self.imported, max_climb)
        humanoid = humanoid or humanoid_cfg(yaml_defaults())  # the drives of the default physics
        weld = "carry" in tuple(c.plan) and check_grasp_mode(str(c.skills.carry.grasp))
        spec = build_scene_spec(humanoid, self.imported, self_collision=sim_cfg.self_collision, grasp_welds=weld)
        self.mj_model = mjm = spec.compile()
        self._scene_xml = spec.to_xml()
        self.ids = scene_ids(mjm, self.imported)
        per_world = PER_WORLD_FIELDS + (("eq_data",) if weld else ())  # weld grasp: each world's own weld poses
        self.sim = BatchedSim(mjm, dataclasses.replace(sim_cfg, per_world_fields=per_world))
        self.device = dev = self.sim.device
        self.plan = Plan(tuple(c.plan), dev, None if c.train_subtasks is None else tuple(c.train_subtasks))
        self.num_envs = n = sim_cfg.num_envs
        self.num_actions = len(ACTUATED_BODIES) * 3
        self.dt = sim_cfg.timestep * sim_cfg.decimation
        self.episode_s = float(c.episode_s)
        self.max_episode_length = int(math.ceil(self.episode_s / self.dt))
        self.episode_length_buf = torch.zeros(n, dtype=torch.long, device=dev)
        # the plan's own clock: rsl_rl may randomise episode_length_buf at start (init_at_random_ep_len) to
        # desynchronise time-outs; subtask and path timing must still start at 0
        self.episode_steps = torch.zeros(n, dtype=torch.long, device=dev)
        t = lambda a, dt=torch.float32: torch.as_tensor(a, dtype=dt, device=dev)  # noqa: E731

        # layouts: a CPU pool, copied to the device once
        layout_cfg = LayoutCfg(**vars(c.layout))
        self.pool = layout_pool(self.task_name, layout_cfg, self.seed, held_out, self.imported, max_climb)
        if self.pool.plan != self.plan.skills:
            raise ValueError(
                f"task {self.task_name}: plan {self.plan.skills} does not match the layout's {self.pool.plan}"
            )
        self.layouts = DeviceLayouts.from_pool(self.pool, dev)
        self.path_dt = layout_cfg.path_dt

        # the humanoid, its contacts and the per-world sizes
        self.action_map = ActionMap(mjm, humanoid, scale=float(c.action_scale))
        self._amap = {k: t(getattr(self.action_map, k)) for k in ("default", "lo", "hi")}
        self.stand_q = t(stand_pose(humanoid))
        self.standing_pelvis_height = float(mjm.body("Pelvis").pos[2])
        self.body_ids = t([mjm.body(b).id for b in BODY_NAMES], torch.long)
        self.feet_ids = t([mjm.body("L_Ankle").id, mjm.body("R_Ankle").id], torch.long)
        self.hand_ids = t([mjm.body("L_Hand").id, mjm.body("R_Hand").id], torch.long)
        self.kp = t(mjm.actuator_gainprm[:, 0])  # (nu,) PD stiffness
        self.kd = t(-mjm.actuator_biasprm[:, 2])  # (nu,) PD damping
        self.contacts = ContactClassifier(mjm, self.ids, dev)
        self.sizer = WorldSizer(self.sim, self.ids)
        lo, hi = self._amap["lo"], self._amap["hi"]
        self.resets = Resets(
            self.seed,
            self.plan,
            self.layouts,
            held_out,
            self.imported is None,
            c.reset,
            c.mid_plan_resets,
            self.stand_q,
            lo,
            hi,
            self.standing_pelvis_height,
            int(self.ids.box_qpos),
            self.sim.qpos.shape[1],
            self.sim.qvel.shape[1],
        )
        self.carry_start = CarryStart(
            mjm,
            stand_pose(humanoid),
            self.plan,
            c.reset.carry_phases,
            self.layouts.box_kind,
            lo,
            hi,
            int(self.ids.box_qpos),
            self.seed,
            held_out,
            float(c.skills.carry.weld_release) if weld else None,
            float(c.skills.carry.tol),
        )

        # observations
        o = c.obs
        self.obs_T, self.num_wp, self.wp_spacing = int(o.history), int(o.waypoints), float(o.waypoint_spacing)
        self.grid, self.grid_spacing = int(o.height_grid), float(o.height_spacing)
        self.env_fields = env_fields(self.num_wp, self.grid)
        self.critic_fields = critic_fields(bool(o.plan_progress))  # 7 fields, plan_progress (k / K) as an 8th
        # field sizes of the self and env frames, in order (stage 1's recon_weighting=field | error weighs by field)
        self.obs_fields = {"self": [d for _, d in SELF_FIELDS], "env": [d for _, d in self.env_fields]}
        self.height_map = HeightScan(self.sim, self.grid, self.grid_spacing)
        self.obs_builder = ObsBuilder(
            n,
            self.obs_T,
            self.num_wp,
            self.wp_spacing,
            self.grid,
            self.body_ids,
            self.num_actions,
            self.ids,
            self.path_dt,
            dev,
            self.critic_fields,
        )
        self.mirror = Mirror(self.env_fields, self.grid, dev, self.critic_fields)
        if int(c.log_every) < 1:
            raise ValueError(f"task.log_every={c.log_every}: expected an integer >= 1 (control steps between logs)")
        self.logs = EnvLog(
            self.plan,
            c.curriculum,
            c.curriculum_start,
            c.reward.alive,
            n,
            dev,
            warmup_steps=self.max_episode_length,
            log_every=int(c.log_every),
        )
        self.log_buf: dict[str, torch.Tensor] = {}  # the last logged step's scalars (env_log)

        # per-world episode state
        lay = self.layouts
        self.episode = torch.zeros(n, dtype=torch.long, device=dev)
        self._world = torch.arange(n, device=dev)  # (N,) world indices, for gathers
        self.trial = self._world.clone()
        self.layout = torch.zeros(n, dtype=torch.long, device=dev)
        self.rot = torch.zeros(n, device=dev)  # rad about the room's centre
        # the world's placed layout (``DeviceLayouts.placed``); S = len(SLOTS) (+ the imported objects: virtual slots)
        self.w_slot_pos = torch.zeros(n, *lay.slot_pos.shape[1:], device=dev)  # (N, S, 3)
        self.w_slot_yaw = torch.zeros(n, *lay.slot_yaw.shape[1:], device=dev)  # (N, S)
        self.w_slot_dims = torch.zeros(n, *lay.slot_dims.shape[1:], device=dev)  # (N, S, 3)
        self.w_target_pos = torch.zeros(n, *lay.target_pos.shape[1:], device=dev)  # (N, K, 3)
        self.w_target_slot = torch.zeros(n, *lay.target_slot.shape[1:], dtype=torch.long, device=dev)  # (N, K)
        self.w_path = torch.zeros(n, *lay.path.shape[1:], device=dev)  # (N, K, P, 2)
        self.w_path_duration = torch.zeros(n, *lay.path_duration.shape[1:], device=dev)  # (N, K) s
        self.box_half = torch.zeros(n, 3, device=dev)  # m
        self.box_mass = torch.zeros(n, device=dev)  # kg
        self.held_start = torch.zeros(n, dtype=torch.bool, device=dev)  # the episode started with the box in hand
        self.state = self.plan.new_state(n, dev)
        self.trackers = self._new_trackers(n)
        self.sub_t0 = torch.zeros(n, device=dev)  # s of episode time at which the current subtask started
        self.box_start = torch.zeros(n, 3, device=dev)  # see SkillContext.box_start
        self.prev_action = torch.zeros(n, self.num_actions, device=dev)
        self._last_flags = ContactFlags.none(n, self.contacts.num_slots, dev)  # the last step's contacts
        # only the plan's skills are evaluated each step; _skill_pos maps a skill id to its column
        self._plan_skills = tuple(name for name in SKILLS if name in self.plan.skills)
        self._skill_pos = torch.tensor(
            [self._plan_skills.index(name) if name in self._plan_skills else 0 for name in SKILLS], device=dev
        )
        self._subtask_time = t([float(getattr(c.subtask_time_s, s)) for s in self.plan.skills])  # (K,) s
        self._follow_slack = float(c.skills.follow.slack_s)
        carry = c.skills.carry
        self.grasp = WeldGrasp(self.sim, mjm, carry.weld_release, carry.weld_open, carry.tol) if weld else None
        self._weld_reach = float(carry.weld_reach)  # m, 0: a weld starts on contact only
        self._only_positive = bool(c.reward.only_positive)  # a step's total reward clipped at 0
        # sim.env_kernels: the stable maths below in Warp kernels bound to this env's state
        self.kernels = EnvKernels(self) if sim_cfg.env_kernels else None
        everyone = torch.ones(n, dtype=torch.bool, device=dev)
        self._reset_worlds(everyone)
        self._update_grasp(everyone)
        self._obs = self._observe(everyone)
        if sim_cfg.compile_env:  # after the eager first reset: the compiled graphs see the steady-state tensors
            self._after_physics = torch.compile(self._after_physics, backend=sim_cfg.compile_env)

    # ------------------------------------------------------------------ VecEnv API
    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: torch.Tensor):
        clip = float(self.cfg.action_clip)
        a = actions.clamp(-clip, clip)
        sim = self.sim
        amap = self._amap
        sim.ctrl.copy_(torch.clamp(amap["default"] + self.action_map.scale * a, amap["lo"], amap["hi"]))
        sim.step()
        return self._after_physics(a)

    def _after_physics(self, a: torch.Tensor):
        """The control step's work after the physics for the clipped actions ``a`` (N, 69): steps 2-6 of the module
        docstring. ``sim.compile_env`` compiles it."""
        sim = self.sim
        self.episode_length_buf += 1
        self.episode_steps += 1
        flags = self._last_flags = self.contacts(sim.contact_geom, sim.contact_worldid, sim.nacon, self.num_envs)
        if self.kernels is not None:
            results = self.kernels.skill_steps()  # the skills in Warp
        else:
            ctx = self._context(flags)
            results = {
                name: _SKILL_MODULES[name].step(ctx, getattr(self.cfg.skills, name)) for name in self._plan_skills
            }
        for r in results.values():
            self.trackers.update(r.trackers)
        fall = flags.fall | sim.unstable
        ep_time = self.episode_steps.float() * self.dt
        if self.kernels is not None:
            skill, out, reward, reg, dones, time_outs = self.kernels.plan_step(results, fall, a)
        else:
            skill, out, reward, dones, time_outs = self._plan_step(results, ctx, fall, ep_time)
            reg = self._regularisers(a)
            reward = self._total_reward(reward, reg)
        self.prev_action = a
        extras = {
            "time_outs": time_outs,
            "records": self.plan.episode_extras(
                self.state, out, dones, fall, self.layout, self.trial, self.episode, ep_time
            ),
        }
        self._log(results, skill, reg, out, flags, sim.unstable, dones, extras)
        self._reset_worlds(dones)
        self._update_grasp(dones)
        self._obs = self._observe(dones)
        return self._obs, reward, dones, extras

    def _update_grasp(self, reset: torch.Tensor) -> None:
        """The weld grasp (``task.skills.carry.grasp=weld``; else nothing) after this step's resets ``reset`` (N,):
        the contacts of worlds that were reset belong to their last episode and are not used."""
        if self.grasp is None:
            return
        k = self.state.k.clamp(max=self.plan.num_subtasks - 1)
        qpos = self.sim.qpos[:, self.ids.box_qpos : self.ids.box_qpos + 7]
        box = qpos[:, :3]
        hands = self._last_flags.hand_box.all(-1)  # (N,) both hands touch the box
        if self._weld_reach > 0:
            near = box_surface_distance(self.sim.xpos[:, self.hand_ids], box, qpos[:, 3:7], self.box_half)
            hands = hands | (near <= self._weld_reach).all(-1)
        self.grasp.update(
            self.plan.current_skill(self.state) == SKILL_ID["carry"],
            hands & ~reset,
            box - self.w_target_pos[self._world, k],
            reset,
            self.held_start,
        )

    def amp_frame(self) -> torch.Tensor:
        """(N, 166) AMP features of every world's current state (``alas.motion.amp_obs.frame_from_sim``)."""
        from alas.motion.amp_obs import frame_from_sim

        return frame_from_sim(self.sim.qpos, self.sim.qvel, self.sim.xpos[:, self.body_ids])

    def mirror_obs(self, obs: TensorDict) -> TensorDict:
        """Left/right mirror image of an observation batch (rsl_rl symmetry extension)."""
        return self.mirror.obs(obs)

    def mirror_actions(self, actions: torch.Tensor) -> torch.Tensor:
        return self.mirror.actions(actions)

    # ------------------------------------------------------------------ resume
    def state_dict(self) -> dict:
        """What a resumed run needs to carry on where it stopped: the curriculum's difficulty cap and the per-skill
        success EMA (which drives the curriculum and the mid-plan start weights). Both are independent of the world
        count; the worlds themselves restart from fresh resets."""
        return self.logs.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.logs.load_state_dict(state)

    # ------------------------------------------------------------------ helpers
    def scene_xml(self) -> str:
        """MJCF of the scene (parked slots at their reference size) for rendering."""
        return self._scene_xml

    def per_world_fields(self, w: int) -> dict[str, np.ndarray]:
        """Model-field overrides of world ``w`` (host copies), e.g. for rendering its furniture sizes."""
        return {f: self.sim.model_field(f)[w].cpu().numpy() for f in ("geom_size", "geom_pos")}

    @property
    def current_subtask(self) -> torch.Tensor:
        return self.state.k

    def _new_trackers(self, n):
        """Skill trackers at their subtask-start values (``TRACKERS``), (N,) each."""
        return {
            k: torch.full((n,), v, device=self.device, dtype=torch.bool if isinstance(v, bool) else torch.float32)
            for k, v in TRACKERS.items()
        }

    def _context(self, flags: ContactFlags) -> SkillContext:
        """The state of every world's current subtask that the skills and the observations read."""
        s = self.sim
        idx = self._world
        k = self.state.k.clamp(max=self.plan.num_subtasks - 1)
        box_q = s.qpos[:, self.ids.box_qpos : self.ids.box_qpos + 3]
        box_v = s.qvel[:, self.ids.box_qvel : self.ids.box_qvel + 3]
        ep_time = self.episode_steps.float() * self.dt
        return SkillContext(
            dt=self.dt,
            pelvis=s.qpos[:, :3],
            pelvis_vel=s.qvel[:, :3],
            feet=s.xpos[:, self.feet_ids],
            hands=s.xpos[:, self.hand_ids],
            box=box_q,
            box_vel=box_v,
            box_half=self.box_half,
            contacts=flags,
            target_slot=self.w_target_slot[idx, k],
            target_pos=self.w_target_pos[idx, k],
            slot_pos=self.w_slot_pos,
            slot_yaw=self.w_slot_yaw,
            slot_dims=self.w_slot_dims,
            sub_t=ep_time - self.sub_t0,
            path=self.w_path[idx, k],
            path_dt=self.path_dt,
            path_duration=self.w_path_duration[idx, k],
            standing_pelvis_height=self.standing_pelvis_height,
            box_start=self.box_start,
            tr=self.trackers,
        )

    def _subtask_limit(self) -> torch.Tensor:
        """(N, K) s, time limit of each subtask of each world (Follow: path duration + slack)."""
        is_follow = self.plan.skill_ids == SKILL_ID["follow"]
        return torch.where(
            is_follow[None],
            self.w_path_duration + self._follow_slack,
            self._subtask_time[None].expand_as(self.w_path_duration),
        )

    def _plan_step(self, results: dict, ctx: SkillContext, fall: torch.Tensor, ep_time: torch.Tensor):
        """The plan's step after the skills' ``results`` (name -> ``SkillStep``), with ``fall`` (N,) bool and the
        episode time ``ep_time`` (N,) s: the active skill (N,), the ``StepOutcome``, the plan reward (N,), dones (N,)
        and time-outs (N,); the next subtask starts where one succeeded without ending the attempt. The reference of
        ``EnvKernels.plan_step``."""
        skill = self.plan.current_skill(self.state)  # (N,) skill id
        stack = lambda key: torch.stack([getattr(results[s], key) for s in self._plan_skills], 1)  # noqa: E731
        pick = lambda x: x.gather(1, self._skill_pos[skill][:, None]).squeeze(1)  # noqa: E731
        r_skill, success, skill_fail = pick(stack("reward")), pick(stack("success")), pick(stack("fail"))
        limit = self._subtask_limit()[self._world, self.state.k.clamp(max=self.plan.num_subtasks - 1)]
        out = self.plan.advance(
            self.state,
            success,
            skill_fail | fall,
            self.trackers["grasped"],
            ep_time,
            ctx.sub_t,
            limit,
            self.episode_s,
            training=not self.held_out,
        )
        rew = self.cfg.reward
        reward = out.reward(
            r_skill,
            float(rew.task),
            float(rew.alive),
            float(rew.subtask_bonus),
            float(rew.completion_bonus),
            float(rew.success_gamma),
        )
        self._start_subtask(out.advanced & ~out.done)  # fresh trackers, the new subtask's clock and box start
        dones = out.done | (self.episode_length_buf >= self.max_episode_length)
        time_outs = out.time_out | ((self.episode_length_buf >= self.max_episode_length) & ~out.done)
        return skill, out, reward, dones, time_outs

    def _regularisers(self, a: torch.Tensor) -> dict[str, torch.Tensor]:
        """(N,) reward of each regulariser of ``task.reward`` for the clipped actions ``a`` (N, 69). The reference of
        ``kernels.regularisers``."""
        c = self.cfg.reward
        s = self.sim
        qd = s.qvel[:, 6 : 6 + self.num_actions]
        q = s.qpos[:, 7 : 7 + self.num_actions]
        tau = self.kp * (s.ctrl - q) - self.kd * qd
        lo, hi = self._amap["lo"], self._amap["hi"]
        mid, half = (lo + hi) / 2, (hi - lo) / 2
        excess = ((q - mid).abs() / half - float(c.joint_limit_frac)).clamp_min(0)
        up = 1 - 2 * (s.xquat[:, 1, 1] ** 2 + s.xquat[:, 1, 2] ** 2)  # pelvis z-axis . world z
        return {
            "energy": -float(c.energy) * (tau * qd).abs().sum(-1),
            "action_rate": -float(c.action_rate) * (a - self.prev_action).pow(2).sum(-1),
            "joint_limit": -float(c.joint_limit) * excess.sum(-1),
            "upright": float(c.upright) * (up - 1.0),
        }

    def _total_reward(self, plan_reward: torch.Tensor, reg: dict[str, torch.Tensor]) -> torch.Tensor:
        """(N,) the step's reward: the plan's ``plan_reward`` (N,) plus the regularisers ``reg`` (name -> (N,)),
        clipped at 0 with ``task.reward.only_positive``. The reference of ``kernels.regularisers``' sum."""
        total = plan_reward + sum(reg.values())
        return total.clamp_min(0.0) if self._only_positive else total

    def _log(self, results, skill, reg, out, flags: ContactFlags, unstable, dones, extras: dict) -> None:
        """Advance the success EMA and the curriculum (``env_log.EnvLog``); every ``task.log_every`` control steps
        also this step's scalar logs into ``log_buf`` and ``extras["log"]``."""
        self.logs.update(out, dones)
        if self.logs.due:
            self.log_buf = self.logs.scalars(results, skill, reg, out, flags.fall, unstable, dones)
            extras["log"] = self.log_buf

    # ------------------------------------------------------------------ subtasks and resets
    def _reset_trackers(self, mask: torch.Tensor) -> None:
        """Skill trackers of worlds in ``mask`` back to their subtask-start values."""
        self.trackers = {k: v.masked_fill(mask, TRACKERS[k]) for k, v in self.trackers.items()}

    def _start_subtask(self, mask: torch.Tensor) -> None:
        """Worlds in ``mask`` start their next subtask now: fresh trackers, its clock, the box's start."""
        self._reset_trackers(mask)
        self.sub_t0 = torch.where(mask, self.episode_steps.float() * self.dt, self.sub_t0)
        box = self.sim.qpos[:, self.ids.box_qpos : self.ids.box_qpos + 3]
        self.box_start = torch.where(mask[:, None], box, self.box_start)

    def _reset_worlds(self, mask: torch.Tensor) -> None:
        """Worlds in ``mask`` (N,) start a new episode: a layout, rotation and start subtask (``Resets.sample``), that
        layout placed and sized in the world, the standing (or Carry phase) start state, fresh subtask state. The
        reference of ``EnvKernels.reset``."""
        if self.kernels is not None:
            return self.kernels.reset(mask)
        n = self.num_envs
        m2, m3 = mask[:, None], mask[:, None, None]
        self.episode = torch.where(mask, self.episode + 1, self.episode)
        if self.held_out:
            self.trial = torch.where(mask & (self.episode > 1), self.trial + n, self.trial)
        layout, turns, start = self.resets.sample(
            self._world, self.episode, self.trial, self.logs.curriculum, self.logs.success_ema
        )
        self.layout = torch.where(mask, layout, self.layout)
        self.rot = torch.where(mask, turns.float() * (math.pi / 2), self.rot)
        placed = self.layouts.placed(self.layout, self.rot)  # recomputed for all: cheap, keeps the rest untouched
        self.w_slot_pos = torch.where(m3, placed["slot_pos"], self.w_slot_pos)
        self.w_slot_yaw = torch.where(m2, placed["slot_yaw"], self.w_slot_yaw)
        self.w_slot_dims = torch.where(m3, placed["slot_dims"], self.w_slot_dims)
        self.w_target_pos = torch.where(m3, placed["target_pos"], self.w_target_pos)
        self.w_target_slot = torch.where(m2, placed["target_slot"], self.w_target_slot)
        self.w_path = torch.where(mask[:, None, None, None], placed["path"], self.w_path)
        self.w_path_duration = torch.where(m2, placed["path_duration"], self.w_path_duration)
        self.plan.reset(self.state, mask, start)
        box_half, box_mass = self.sizer.apply(mask, self.w_slot_dims, self.layouts.density[self.layout])
        self.box_half = torch.where(m2, box_half, self.box_half)
        self.box_mass = torch.where(mask, box_mass, self.box_mass)
        qpos, qvel = self.resets.standing_state(self._world, self.episode, self.layout, self.rot, start)
        qpos, qvel = reference_starts.apply(self, qpos, qvel, start)  # clip-frame starts with prior=amp (else none)
        self.held_start = self.carry_start(
            qpos,
            start,
            self.episode,
            self.layout,
            self.w_slot_pos,
            self.w_slot_yaw,
            self.w_slot_dims,
            self.w_target_pos,
        )
        s = len(SLOTS)  # slots 1..s-1 are the mocap furniture, in mocap id order (imported objects: static)
        self.sim.reset_worlds(mask, qpos, qvel, self.w_slot_pos[:, 1:s].clone(), yaw_quat(self.w_slot_yaw[:, 1:s]))
        self.episode_length_buf = torch.where(mask, torch.zeros_like(self.episode_length_buf), self.episode_length_buf)
        self.episode_steps = torch.where(mask, torch.zeros_like(self.episode_steps), self.episode_steps)
        self._reset_trackers(mask)
        self.sub_t0 = torch.where(mask, torch.zeros_like(self.sub_t0), self.sub_t0)
        # where the box starts, at the height it rests at (a held box counts as already grasped)
        box = torch.cat(
            [qpos[:, self.ids.box_qpos : self.ids.box_qpos + 2], self.layouts.box_pos[self.layout, start, 2:3]], -1
        )
        self.box_start = torch.where(m2, box, self.box_start)
        self.trackers["grasped"] = torch.where(mask, self.held_start, self.trackers["grasped"])
        self.prev_action = torch.where(m2, torch.zeros_like(self.prev_action), self.prev_action)

    # ------------------------------------------------------------------ observations
    def _observe(self, refill: torch.Tensor) -> TensorDict:
        """The observations of the current state (``obs_builder.ObsBuilder``); worlds in ``refill`` (N,) fill their
        windows with the current frame."""
        if self.kernels is not None:
            return self.kernels.observe(refill)
        ctx = self._context(self._last_flags)
        k = self.state.k.clamp(max=self.plan.num_subtasks - 1)
        ep_time = self.episode_steps.float() * self.dt
        subtask_left = self._subtask_limit()[self._world, k] - ctx.sub_t
        return self.obs_builder(
            self.sim,
            ctx,
            self.plan.current_skill(self.state),
            subtask_left,
            self.episode_s - ep_time,
            self.box_mass,
            self.height_map,
            refill,
            k.float() / self.plan.num_subtasks,
        )
