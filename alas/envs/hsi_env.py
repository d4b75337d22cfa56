"""The ALAS environment: N worlds of the humanoid in a furnished room running a task plan.

An rsl_rl 5.5.1 ``VecEnv``. Per control step (1 / 30 s): actions (N, 69) ->
PD targets -> ``decimation`` physics steps -> contact flags -> every skill's
reward / success for every world -> the plan's state machine (``longhorizon``)
-> auto-reset of finished worlds -> observation windows. Everything is batched
torch on the simulator's device; nothing loops over worlds or syncs with the host.

Returns of ``step``: observations (TensorDict ``self`` (N, T, 220), ``env``
(N, T, d_env), ``critic`` (N, 7)), rewards (N,), dones (N,), extras with
``time_outs`` (N,), ``log`` (scalar tensors: reward terms, per-skill success,
tracking error, falls, unstable resets) and ``records`` (the episode-record
tensors of all worlds; rows with ``done`` are finished attempts, see ``longhorizon.EPISODE_KEYS``).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp
from tensordict import TensorDict

from rsl_rl.env import VecEnv

from alas.envs import rng
from alas.envs.contacts import ContactClassifier
from alas.envs.humanoid import ACTUATED_BODIES, BODY_NAMES, HUMANOID_GEOM_GROUP, ActionMap, HumanoidCfg, stand_pose
from alas.envs.house_layouts import build_front3d_pool, front3d_candidates
from alas.envs.layouts import LayoutCfg, build_pool
from alas.envs.longhorizon import Plan
from alas.envs.mirror import Mirror
from alas.envs.observations import SELF_FIELDS, History, env_fields
from alas.envs.rotations import mat_heading, quat_to_mat, rotate_z, yaw_mat, yaw_quat
from alas.envs.imported_scene import load_scene_cfg
from alas.envs.scene import SLOT_ID, SLOTS, box_mass_inertia, build_scene_spec, scene_ids, slot_geom_affine
from alas.envs.sim import BatchedSim, SimCfg
from alas.envs.tasks import SKILL_ID, SKILLS, TRACKERS, carry, climb, follow, sit
from alas.envs.tasks.context import SkillContext

# random streams (rng.uniform's ``stream``) of one episode
_S_LAYOUT, _S_ROT, _S_START, _S_POSE, _S_HELD = 1, 2, 3, 4, 5
_SKILL_MODULES = {"follow": follow, "carry": carry, "climb": climb, "sit": sit}
_HELD_OUT_SEED_OFFSET = 7_919_000  # eval layout pools use seed + this: training never samples them


def _field(cfg, key, default=None):
    """``cfg.key`` of an OmegaConf node, mapping or namespace, else ``default``."""
    if isinstance(cfg, SimpleNamespace):
        return getattr(cfg, key, default)
    return cfg[key] if key in cfg else default


def _plain(node):
    """A config section as nested ``SimpleNamespace`` (mappings named ``weights`` stay dicts)."""
    from omegaconf import OmegaConf

    d = OmegaConf.to_container(node, resolve=True) if not isinstance(node, dict) else node
    return SimpleNamespace(**{k: v if (k == "weights" or not isinstance(v, dict)) else _plain(v) for k, v in d.items()})


class HSIEnv(VecEnv):
    """See module docstring. ``cfg`` is the task config (``cfg.task`` of the Hydra tree).

    ``scene``: the ``cfg.scene`` node (None or ``name: procedural``: the procedural room;
    ``name: front3d``: an imported house, see ``alas.envs.scene`` and ``house_layouts.build_front3d_pool``).
    In an imported house the layouts are not rotated by quarter turns at reset (the house is fixed).
    """

    def __init__(self, task_cfg, sim_cfg: SimCfg, seed: int = 0, held_out: bool = False,
                 humanoid: HumanoidCfg | None = None, scene=None):
        self.cfg = task_cfg
        self.c = _plain(task_cfg)  # plain copy read on the hot path (OmegaConf attribute access is slow)
        self.task_name = str(task_cfg.name)
        self.seed = int(seed)
        self.held_out = held_out
        self.imported = load_scene_cfg(scene)
        self._max_climb = float(_field(scene, "max_climb_height", 0.6)) if self.imported is not None else 0.6
        if self.imported is not None:  # fail fast, before compiling anything, when the house lacks a target
            front3d_candidates(self.task_name, self.imported, self._max_climb)
        humanoid = humanoid or HumanoidCfg()
        spec = build_scene_spec(humanoid, self.imported, self_collision=sim_cfg.self_collision)
        mjm = spec.compile()
        self._scene_xml = spec.to_xml()
        self.ids = scene_ids(mjm, self.imported)
        self.mj_model = mjm
        per_world = ("geom_size", "geom_pos", "geom_aabb", "geom_rbound", "body_mass", "body_inertia",
                     "body_subtreemass", "body_invweight0", "dof_invweight0")
        sim_cfg = SimCfg(**{**sim_cfg.__dict__, "per_world_fields": per_world})
        self.sim = BatchedSim(mjm, sim_cfg)
        self.device = self.sim.device
        trained = _field(task_cfg, "train_subtasks", None)
        self.plan = Plan(tuple(task_cfg.plan), self.device, None if trained is None else tuple(trained))
        self.num_envs = n = sim_cfg.num_envs
        self.num_actions = len(ACTUATED_BODIES) * 3
        self.dt = sim_cfg.timestep * sim_cfg.decimation
        self.max_episode_length = int(math.ceil(float(task_cfg.episode_s) / self.dt))
        self.episode_length_buf = torch.zeros(n, dtype=torch.long, device=self.device)
        # the plan's own clock: rsl_rl may randomise episode_length_buf at start (init_at_random_ep_len) to
        # desynchronise time-outs; subtask and path timing must still start at 0
        self.episode_steps = torch.zeros(n, dtype=torch.long, device=self.device)
        dev = self.device

        # layouts: CPU pools -> device tensors
        lcfg = LayoutCfg(**dict(task_cfg.layout))
        pool_seed = self.seed + (_HELD_OUT_SEED_OFFSET if held_out else 0)
        if self.imported is None:
            self.pool = build_pool(self.task_name, lcfg, pool_seed)
        else:
            self.pool = build_front3d_pool(self.task_name, lcfg, pool_seed, self.imported,
                                           max_climb_height=self._max_climb)
        if self.pool.plan != self.plan.skills:
            raise ValueError(f"task {self.task_name}: plan {self.plan.skills} does not match the layout's {self.pool.plan}")
        t = lambda a, dt=torch.float32: torch.as_tensor(a, dtype=dt, device=dev)  # noqa: E731
        p = self.pool
        self.p_slot_pos, self.p_slot_yaw, self.p_slot_dims = t(p.slot_pos), t(p.slot_yaw), t(p.slot_dims)
        self.p_start_xy, self.p_start_yaw, self.p_start_z = t(p.start_xy), t(p.start_yaw), t(p.start_z)
        self.p_box_pos, self.p_box_yaw, self.p_target_pos = t(p.box_pos), t(p.box_yaw), t(p.target_pos)
        self.p_target_slot = t(p.target_slot, torch.long)
        self.p_path, self.p_path_duration = t(p.path), t(p.path_duration)
        self.p_density = t(p.box_density)
        self.path_dt = lcfg.path_dt
        self.pool_size = len(p)  # a host int: the step never touches the pool's numpy arrays (torch.compile guards)
        # held-out trial t plays layout _trial_layout[t % L]: a fixed shuffle of the difficulty-sorted pool, so any
        # number of trials samples every difficulty, not the easiest layouts first
        self._trial_layout = t(np.random.default_rng(pool_seed).permutation(len(p)), torch.long)

        # humanoid constants
        self.action_map = ActionMap(mjm, humanoid, scale=float(task_cfg.action_scale))
        self._amap = {k: t(getattr(self.action_map, k)) for k in ("default", "lo", "hi")}
        self.stand_q = t(stand_pose(humanoid))
        self.standing_pelvis_height = float(mjm.body("Pelvis").pos[2])
        from alas.envs.layouts import BOX_SIDES
        hold_q, hold_c = carry.holding_poses(mjm, stand_pose(humanoid), BOX_SIDES[:, 1])
        # which of the carry boxes each layout uses (derived once; a reset looks it up by layout index)
        box_dims = self.p_slot_dims[:, SLOT_ID["box"]]  # (L, 3)
        self.p_box_kind = torch.cdist(box_dims, t(BOX_SIDES)).argmin(-1)  # (L,)
        self._hold_q, self._hold_centre = t(hold_q), t(hold_c)  # (B, 69) arm poses, (B, 3) box centre, pelvis frame
        self._held_fracs = t(np.arange(8) / 8)[None]  # (1, F) offsets (fractions of a phase's stretch) tried
        phases = self.c.reset.carry_phases
        w = t([float(getattr(phases, k)) for k in ("approach", "at_box", "held", "at_target")])
        self._carry_cdf = (w.cumsum(0) / w.sum())[:3]  # (3,) upper bounds of the first three phases
        self._held_radius = 0.35  # m, humanoid footprint (feet apart, elbows out) that must clear furniture
        self._held_box_r = t(np.linalg.norm(BOX_SIDES[:, :2], axis=1) / 2)  # (B,) m, the box's footprint radius
        self.body_ids = t([mjm.body(b).id for b in BODY_NAMES], torch.long)
        self.feet_ids = t([mjm.body("L_Ankle").id, mjm.body("R_Ankle").id], torch.long)
        self.hand_ids = t([mjm.body("L_Hand").id, mjm.body("R_Hand").id], torch.long)
        self.contacts = ContactClassifier(mjm, self.ids, dev)
        self._fields = {f: self.sim.model_field(f) for f in per_world}  # (N, ...) writable views
        g0 = int(self.ids.slot_geom_start[0])
        g1 = int(self.ids.slot_geom_start[len(SLOTS) - 1] + self.ids.slot_ngeom[len(SLOTS) - 1])
        if g1 - g0 != int(self.ids.slot_ngeom[:len(SLOTS)].sum()):
            raise AssertionError("slot geoms are not contiguous in the compiled model")
        self._geom_range = slice(g0, g1)
        self._geom_affine = tuple(torch.as_tensor(x, device=self.device, dtype=torch.long if i == 0 else torch.float32)
                                  for i, x in enumerate(slot_geom_affine()))

        # observation settings and buffers
        o = task_cfg.obs
        self.obs_T, self.num_wp, self.wp_spacing = int(o.history), int(o.waypoints), float(o.waypoint_spacing)
        self.grid, self.grid_spacing = int(o.height_grid), float(o.height_spacing)
        self.history = History(n, self.obs_T, self.num_wp, self.grid, dev)
        self.env_fields = env_fields(self.num_wp, self.grid)
        # field sizes of the self and env frames, in order (stage 1's recon_weighting=field | error weighs by field)
        self.obs_fields = {"self": [n for _, n in SELF_FIELDS], "env": [n for _, n in self.env_fields]}
        self._wp_offsets = self.wp_spacing * torch.arange(self.num_wp, device=dev, dtype=torch.float32)  # (W,) s, from now
        self._init_rays()
        self.mirror = Mirror(self.env_fields, self.grid, dev)

        # per-world episode state
        self.episode = torch.zeros(n, dtype=torch.long, device=dev)
        self._world = torch.arange(n, device=dev)  # (N,) world indices, for gathers
        self.trial = self._world.clone()
        self.layout = torch.zeros(n, dtype=torch.long, device=dev)
        self.rot = torch.zeros(n, device=dev)
        n_slots = self.p_slot_pos.shape[1]  # len(SLOTS) (+ the imported objects: virtual slots)
        self.w_slot_pos = torch.zeros(n, n_slots, 3, device=dev)
        self.w_slot_yaw = torch.zeros(n, n_slots, device=dev)
        self.w_slot_dims = torch.zeros(n, n_slots, 3, device=dev)
        self.box_half = torch.zeros(n, 3, device=dev)
        self.box_mass = torch.zeros(n, device=dev)
        self.state = self.plan.new_state(n, dev)
        self.trackers = self._new_trackers(n)
        self.sub_t0 = torch.zeros(n, device=dev)  # s of episode time at which the current subtask started
        self.box_start = torch.zeros(n, 3, device=dev)  # see SkillContext.box_start
        self.prev_action = torch.zeros(n, self.num_actions, device=dev)
        self.curriculum = torch.tensor(float(_field(task_cfg, "curriculum_start", 1.0)), device=dev)
        self._success_ema = torch.zeros(len(SKILLS), device=dev)
        self._skill_range = torch.arange(len(SKILLS), device=dev)
        # only the plan's skills are evaluated each step; _skill_pos maps a skill id to its column
        self._plan_skills = tuple(name for name in SKILLS if name in self.plan.skills)
        self._skill_pos = torch.tensor([self._plan_skills.index(name) if name in self._plan_skills else 0
                                        for name in SKILLS], device=dev)
        # constants built once: creating small tensors per step would copy from the host every step
        self._first_only = torch.nn.functional.one_hot(torch.tensor(0), self.plan.num_subtasks).float().to(dev)
        self._eye3 = torch.eye(3, device=dev)
        self._alive = torch.tensor(float(self.c.reward.alive), device=dev)  # logged as /reward/alive
        m = self.mj_model
        self.kp = torch.as_tensor(m.actuator_gainprm[:, 0], dtype=torch.float32, device=dev)  # (nu,) PD stiffness
        self.kd = torch.as_tensor(-m.actuator_biasprm[:, 2], dtype=torch.float32, device=dev)  # (nu,) PD damping
        self._half_up = torch.tensor([0.0, 0.0, 0.5], device=dev)
        self._box_body = int(self.ids.slot_body[SLOT_ID["box"]])
        # bodies whose rotation matrices _observe needs (pelvis, box); a device tensor, so no host copy per step
        self._rot_bodies = torch.tensor([1, self._box_body], device=dev)
        self._subtask_time = torch.tensor([float(task_cfg.subtask_time_s[s]) for s in self.plan.skills], device=dev)
        self._follow_slack = float(task_cfg.skills.follow.slack_s)
        self._first_skill = int(self.plan.skill_ids[0])  # host int: reading the device tensor per step would sync
        self.log_buf: dict[str, torch.Tensor] = {}
        everyone = torch.ones(n, dtype=torch.bool, device=dev)
        self._reset_worlds(everyone)
        self._obs = self._observe(everyone)
        if sim_cfg.compile_env:  # after the eager first reset: the compiled graphs see the steady-state tensors
            self._after_physics = torch.compile(self._after_physics, backend=sim_cfg.compile_env)

    # ------------------------------------------------------------------ VecEnv API
    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: torch.Tensor):
        clip = float(self.c.action_clip)
        a = actions.clamp(-clip, clip)
        sim = self.sim
        sim.ctrl.copy_(torch.clamp(self._amap["default"] + self.action_map.scale * a, self._amap["lo"], self._amap["hi"]))
        sim.step()
        return self._after_physics(a)

    def _after_physics(self, a: torch.Tensor):
        """The control step's work after the physics: contacts, skill rewards and success, the plan, regularisers,
        logs, resets and observations, for the clipped actions ``a`` (N, 69). ``sim.compile_env`` compiles it."""
        sim = self.sim
        self.episode_length_buf += 1
        self.episode_steps += 1
        flags = self.contacts(sim.contact_geom, sim.contact_worldid, sim.nacon, self.num_envs)
        ctx = self._context(flags)
        results = {name: _SKILL_MODULES[name].step(ctx, getattr(self.c.skills, name)) for name in self._plan_skills}
        for r in results.values():
            self.trackers.update(r.trackers)
        skill = self.plan.current_skill(self.state)  # (N,) skill id
        stack = lambda key: torch.stack([getattr(results[s], key) for s in self._plan_skills], 1)  # noqa: E731
        pick = lambda x: x.gather(1, self._skill_pos[skill][:, None]).squeeze(1)  # noqa: E731
        r_skill, success, skill_fail = pick(stack("reward")), pick(stack("success")), pick(stack("fail"))
        fall = flags.fall | sim.unstable
        ep_time = self.episode_steps.float() * self.dt
        idx = self._world
        limit = self._subtask_limit()[idx, self.state.k.clamp(max=self.plan.num_subtasks - 1)]
        out = self.plan.advance(self.state, success, skill_fail | fall, self.trackers["grasped"], ep_time,
                                ctx.sub_t, limit, float(self.c.episode_s), training=not self.held_out)
        rew_cfg = self.c.reward
        reward = out.reward(r_skill, float(rew_cfg.task), float(rew_cfg.alive), float(rew_cfg.subtask_bonus),
                            float(rew_cfg.completion_bonus), float(rew_cfg.success_gamma))
        reg = self._regularisers(a)
        reward = reward + sum(reg.values())
        self.prev_action = a
        # subtask switch: reset trackers and load the new subtask's path / target
        self._start_subtask(out.advanced & ~out.done)
        dones = out.done | (self.episode_length_buf >= self.max_episode_length)
        time_outs = out.time_out | ((self.episode_length_buf >= self.max_episode_length) & ~out.done)
        extras = {"time_outs": time_outs, "records": self.plan.episode_extras(self.state, out, dones, fall, self.layout,
                                                                               self.trial, self.episode, ep_time)}
        self._log(results, skill, reg, out, flags, sim.unstable, dones, ctx)
        extras["log"] = self.log_buf
        self._reset_worlds(dones)
        self._obs = self._observe(dones)
        return self._obs, reward, dones, extras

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
        return {"curriculum": self.curriculum.clone(), "success_ema": self._success_ema.clone()}

    def load_state_dict(self, state: dict) -> None:
        self.curriculum.copy_(state["curriculum"].to(self.device))
        self._success_ema.copy_(state["success_ema"].to(self.device))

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
        return {k: torch.full((n,), v, device=self.device, dtype=torch.bool if isinstance(v, bool) else torch.float32)
                for k, v in TRACKERS.items()}

    def _context(self, flags) -> SkillContext:
        s = self.sim
        idx = self._world
        k = self.state.k.clamp(max=self.plan.num_subtasks - 1)
        box_q = s.qpos[:, self.ids.box_qpos:self.ids.box_qpos + 3]
        box_v = s.qvel[:, self.ids.box_qvel:self.ids.box_qvel + 3]
        ep_time = self.episode_steps.float() * self.dt
        return SkillContext(
            dt=self.dt, pelvis=s.qpos[:, :3], pelvis_vel=s.qvel[:, :3], feet=s.xpos[:, self.feet_ids],
            hands=s.xpos[:, self.hand_ids], box=box_q, box_vel=box_v, box_half=self.box_half, contacts=flags,
            target_slot=self.w_target_slot[idx, k], target_pos=self.w_target_pos[idx, k],
            slot_pos=self.w_slot_pos, slot_yaw=self.w_slot_yaw, slot_dims=self.w_slot_dims,
            sub_t=ep_time - self.sub_t0, path=self.w_path[idx, k], path_dt=self.path_dt,
            path_duration=self.w_path_duration[idx, k], standing_pelvis_height=self.standing_pelvis_height,
            box_start=self.box_start, tr=self.trackers)

    def _reset_trackers(self, mask: torch.Tensor) -> None:
        """Skill trackers of worlds in ``mask`` back to their subtask-start values."""
        self.trackers = {k: torch.where(mask, torch.full_like(v, TRACKERS[k]), v) for k, v in self.trackers.items()}

    def _start_subtask(self, mask: torch.Tensor) -> None:
        """Worlds in ``mask`` start their next subtask now: fresh trackers, its clock, the box's start."""
        self._reset_trackers(mask)
        self.sub_t0 = torch.where(mask, self.episode_steps.float() * self.dt, self.sub_t0)
        box = self.sim.qpos[:, self.ids.box_qpos:self.ids.box_qpos + 3]
        self.box_start = torch.where(mask[:, None], box, self.box_start)

    def _regularisers(self, a: torch.Tensor) -> dict[str, torch.Tensor]:
        c = self.c.reward
        s = self.sim
        qd = s.qvel[:, 6:6 + self.num_actions]
        q = s.qpos[:, 7:7 + self.num_actions]
        tau = self.kp * (s.ctrl - q) - self.kd * qd
        lo, hi = self._amap["lo"], self._amap["hi"]
        mid, half = (lo + hi) / 2, (hi - lo) / 2
        excess = ((q - mid).abs() / half - float(c.joint_limit_frac)).clamp_min(0)
        up = 1 - 2 * (s.xquat[:, 1, 1] ** 2 + s.xquat[:, 1, 2] ** 2)  # pelvis z-axis . world z
        return {"energy": -float(c.energy) * (tau * qd).abs().sum(-1),
                "action_rate": -float(c.action_rate) * (a - self.prev_action).pow(2).sum(-1),
                "joint_limit": -float(c.joint_limit) * excess.sum(-1),
                "upright": float(c.upright) * (up - 1.0)}

    # ------------------------------------------------------------------ resets
    def _sample_reset(self, mask: torch.Tensor):
        """Layout index (N,), rotation (N,) in quarter turns, start subtask (N,) for every world."""
        L = self.pool_size
        w = self._world
        turns = 4 if self.imported is None else 1  # an imported house is not rotated
        if self.held_out:
            trial = self.trial
            return self._trial_layout[trial % L], (trial // L) % turns, torch.zeros_like(trial)
        u = rng.uniform(self.seed, w, self.episode, _S_LAYOUT, 3)
        hi = (self.curriculum.clamp(0.05, 1.0) * L).ceil()
        layout = (u[:, 0] * hi).long().clamp(max=L - 1)
        rot = (u[:, 1] * turns).long().clamp(max=turns - 1)
        start = self.plan.sample_start(u[:, 2], self._start_weights())
        return layout, rot, start

    def _start_weights(self) -> torch.Tensor:
        """(K,) probabilities of starting inside subtask k: more where success is low, none in an untrained one."""
        k = self.plan.num_subtasks
        if k == 1 or not bool(_field(self.c, "mid_plan_resets", True)):
            return self._first_only
        ema = self._success_ema[self.plan.skill_ids]
        w = 1.0 - ema + float(self.c.reset.start_weight_floor)
        w[0] = w[0] + float(self.c.reset.first_subtask_bonus)
        w = w * self.plan.trained  # never inside a subtask that training does not visit
        return w / w.sum()

    def _reset_worlds(self, mask: torch.Tensor) -> None:
        n = self.num_envs
        self.episode = torch.where(mask, self.episode + 1, self.episode)
        if self.held_out:
            self.trial = torch.where(mask & (self.episode > 1), self.trial + n, self.trial)
        layout, rot, start = self._sample_reset(mask)
        self.layout = torch.where(mask, layout, self.layout)
        yaw_r = rot.float() * (math.pi / 2)
        self.rot = torch.where(mask, yaw_r, self.rot)
        L = self.layout
        # world-rotated layout of every world (recomputed for all: cheap, keeps the rest untouched)
        sp = self.p_slot_pos[L]
        parked = sp[..., 0] > 20.0
        sp_rot = torch.where(parked[..., None], sp, rotate_z(sp, self.rot[:, None]))
        m3 = mask[:, None, None]
        self.w_slot_pos = torch.where(m3, sp_rot, self.w_slot_pos)
        self.w_slot_yaw = torch.where(mask[:, None], self.p_slot_yaw[L] + self.rot[:, None], self.w_slot_yaw)
        self.w_slot_dims = torch.where(m3, self.p_slot_dims[L], self.w_slot_dims)
        rz = self.rot[:, None]
        if not hasattr(self, "w_target_pos"):
            self.w_target_pos = torch.zeros_like(self.p_target_pos[L])
            self.w_target_slot = torch.zeros_like(self.p_target_slot[L])
            self.w_path = torch.zeros_like(self.p_path[L])
            self.w_path_duration = torch.zeros_like(self.p_path_duration[L])
        self.w_target_pos = torch.where(m3, rotate_z(self.p_target_pos[L], rz), self.w_target_pos)
        self.w_target_slot = torch.where(mask[:, None], self.p_target_slot[L], self.w_target_slot)
        self.w_path = torch.where(mask[:, None, None, None], rotate_z(self.p_path[L], rz[..., None]), self.w_path)
        self.w_path_duration = torch.where(mask[:, None], self.p_path_duration[L], self.w_path_duration)
        # plan state at the start subtask
        self.plan.reset(self.state, mask, start)
        # model fields: furniture sizes and the box's size / mass / inertia
        self._apply_sizes(mask)
        qpos, qvel = self._initial_state(mask, start)
        s = len(SLOTS)  # slots 1..s-1 are the mocap furniture, in mocap id order (imported objects: static)
        mocap_pos = self.w_slot_pos[:, 1:s].clone()
        mocap_quat = yaw_quat(self.w_slot_yaw[:, 1:s])
        self.sim.reset_worlds(mask, qpos, qvel, mocap_pos, mocap_quat)
        self.episode_length_buf = torch.where(mask, torch.zeros_like(self.episode_length_buf), self.episode_length_buf)
        self.episode_steps = torch.where(mask, torch.zeros_like(self.episode_steps), self.episode_steps)
        self._reset_trackers(mask)
        self.sub_t0 = torch.where(mask, torch.zeros_like(self.sub_t0), self.sub_t0)
        # where the box starts, at the height it rests at (a held box counts as already grasped)
        box = torch.cat([qpos[:, self.ids.box_qpos:self.ids.box_qpos + 2],
                         self.p_box_pos[self.layout, start, 2:3]], -1)
        self.box_start = torch.where(mask[:, None], box, self.box_start)
        self.trackers["grasped"] = torch.where(mask, self.held_start, self.trackers["grasped"])
        self.prev_action = torch.where(mask[:, None], torch.zeros_like(self.prev_action), self.prev_action)

    def _apply_sizes(self, mask: torch.Tensor) -> None:
        """Write the masked worlds' slot geom sizes/offsets (+ AABB half sizes, rbound) and the box's mass/inertia
        with every constant ``mj_setConst`` derives from them for a free body: ``body_subtreemass`` (the box's and
        the world body's total), ``body_invweight0`` (1/m, mean 1/I) and ``dof_invweight0`` (1/m x3, mean 1/I x3).
        mujoco_warp takes the subtree centre of mass from ``body_subtreemass``: left at the compiled 6.4 kg
        reference box's, a lighter box's rotation gains energy in free flight (|omega| 14 -> NaN within 1 s). The
        solver scales each contact's regularisation by the inverse weights.

        The slot geoms are contiguous (``_geom_range``); imported objects (virtual slots) keep their compiled geoms.
        """
        gsize, gpos, aabb, rbound = (self._fields[f] for f in ("geom_size", "geom_pos", "geom_aabb", "geom_rbound"))
        geom_slot, a_pos, b_pos, a_size, b_size = self._geom_affine
        d = self.w_slot_dims[:, geom_slot]  # (N, G, 3)
        pos = torch.einsum("gij,ngj->ngi", a_pos, d) + b_pos
        size = torch.einsum("gij,ngj->ngi", a_size, d) + b_size
        sl, m = self._geom_range, mask[:, None, None]
        gsize[:, sl] = torch.where(m, size, gsize[:, sl])
        gpos[:, sl] = torch.where(m, pos, gpos[:, sl])
        aabb[:, sl, 1] = torch.where(m, size, aabb[:, sl, 1])  # box AABBs are centred (centre row stays 0)
        rbound[:, sl] = torch.where(mask[:, None], torch.linalg.norm(size, dim=-1), rbound[:, sl])
        dims = self.w_slot_dims[:, SLOT_ID["box"]]
        self.box_half = torch.where(mask[:, None], dims / 2, self.box_half)
        mass, inertia = box_mass_inertia(dims, self.p_density[self.layout])
        b = self._box_body
        bm, bi = self._fields["body_mass"], self._fields["body_inertia"]
        bm[:, b] = torch.where(mask, mass, bm[:, b])
        bi[:, b] = torch.where(mask[:, None], inertia, bi[:, b])
        sm = self._fields["body_subtreemass"]  # (N, nbody); the box is a leaf, the world body holds the total
        sm[:, b] = bm[:, b]
        sm[:, 0] = bm.sum(-1)
        inv_m, inv_i = 1.0 / mass, (1.0 / inertia).mean(-1)  # (N,), (N,)
        bw = self._fields["body_invweight0"]  # (N, nbody, 2)
        bw[:, b] = torch.where(mask[:, None], torch.stack([inv_m, inv_i], -1), bw[:, b])
        dw, d0 = self._fields["dof_invweight0"], self.ids.box_qvel  # (N, nv)
        dw[:, d0:d0 + 6] = torch.where(mask[:, None], torch.stack([inv_m] * 3 + [inv_i] * 3, -1), dw[:, d0:d0 + 6])
        self.box_mass = torch.where(mask, mass, self.box_mass)

    def _initial_state(self, mask: torch.Tensor, start: torch.Tensor):
        n, dev = self.num_envs, self.device
        idx = self._world
        L, rz = self.layout, self.rot
        rc = self.c.reset
        u = rng.normal(self.seed, idx, self.episode, _S_POSE, self.num_actions + 8)
        xy = rotate_z(self.p_start_xy[L, start], rz)
        yaw = self.p_start_yaw[L, start] + rz + float(rc.yaw_noise) * u[:, 0]
        z = self.p_start_z[L, start] + self.standing_pelvis_height + float(rc.lift)
        qpos = torch.zeros(n, self.sim.qpos.shape[1], device=dev)
        qpos[:, 0:2], qpos[:, 2] = xy, z
        qpos[:, 3:7] = yaw_quat(yaw)
        q = self.stand_q + float(rc.joint_noise) * u[:, 8:]
        qpos[:, 7:7 + self.num_actions] = torch.clamp(q, self._amap["lo"], self._amap["hi"])
        bq = self.ids.box_qpos
        qpos[:, bq:bq + 3] = rotate_z(self.p_box_pos[L, start], rz)
        qpos[:, bq + 3:bq + 7] = yaw_quat(self.p_box_yaw[L, start] + rz)
        self._carry_start(qpos, start)
        qvel = torch.zeros(n, self.sim.qvel.shape[1], device=dev)
        qvel[:, 0:3] = float(rc.vel_noise) * u[:, 1:4]
        return qpos, qvel

    def _carry_start(self, qpos: torch.Tensor, start: torch.Tensor) -> None:
        """Spread the Carry starts over its phases, in place (``reset.carry_phases``: probabilities of ``approach``
        (the layout's start), ``at_box`` (standing 0.45-0.6 m before the box, facing it), ``held`` (the box in the
        hands 20-70 % of the way to its destination) and ``at_target`` (in the hands, 80-95 % of the way)). Held-out
        trials always start with ``approach``, as an evaluation does.

        A held start faces the destination with the arms in the holding pose of that box's width and the box
        between the hands; ``self.held_start`` (N,) flags them. A phase whose spot is blocked by furniture falls back
        to ``approach``.
        """
        idx = self._world
        if "carry" not in self.plan.skills:  # static: plans without Carry skip this work every step
            self.held_start = torch.zeros_like(start, dtype=torch.bool)
            return
        u = rng.uniform(self.seed, idx, self.episode, _S_HELD, 3)
        is_carry = self.plan.skill_ids[start] == SKILL_ID["carry"]
        phase = (u[:, 0:1] >= self._carry_cdf).sum(-1)  # (N,) 0 approach, 1 at_box, 2 held, 3 at_target
        phase = torch.where(is_carry & (not self.held_out), phase, torch.zeros_like(phase))
        box0 = qpos[:, self.ids.box_qpos:self.ids.box_qpos + 3]
        goal = self.w_target_pos[idx, start]
        # at the box: on the line from the layout's start to the box, facing it
        to_box = box0[:, :2] - qpos[:, :2]
        yaw_box = torch.atan2(to_box[:, 1], to_box[:, 0])
        standoff = 0.45 + 0.15 * u[:, 2:3]
        near_xy = box0[:, :2] - standoff * to_box / torch.linalg.norm(to_box, dim=-1, keepdim=True).clamp_min(1e-6)
        at_box = (phase == 1) & self._clear_of_furniture(near_xy[:, None], 0.15)[:, 0]  # feet clear a pedestal
        qpos[:, 0:2] = torch.where(at_box[:, None], near_xy, qpos[:, 0:2])
        qpos[:, 3:7] = torch.where(at_box[:, None], yaw_quat(yaw_box), qpos[:, 3:7])
        # in the hands: candidate spots along the route (the box, not the pelvis, sits on it); the first whose
        # humanoid footprint and box clear every furniture slot is used
        held = phase >= 2
        yaw = torch.atan2(goal[:, 1] - box0[:, 1], goal[:, 0] - box0[:, 0])
        kind = self.p_box_kind[self.layout]  # (N,) which of the carry boxes
        centre = self._hold_centre[kind]
        lo = torch.where(phase == 3, 0.8, 0.2)[:, None]
        width = torch.where(phase == 3, 0.15, 0.5)[:, None]
        frac = lo + width * torch.remainder(u[:, 1:2] + self._held_fracs, 1.0)  # (N, F)
        route = box0[:, None, :2] + frac[..., None] * (goal[:, None, :2] - box0[:, None, :2])  # (N, F, 2)
        pelvis_c = route - rotate_z(centre[:, :2], yaw)[:, None]
        clear = self._clear_of_furniture(pelvis_c, self._held_radius) & self._clear_of_furniture(route, self._held_box_r[kind])
        held = held & clear.any(1)
        pelvis_xy = pelvis_c[idx, clear.float().argmax(1)]  # argmax: the first clear spot
        box = torch.cat([pelvis_xy + rotate_z(centre[:, :2], yaw), (qpos[:, 2] + centre[:, 2])[:, None]], -1)
        h = held[:, None]
        qpos[:, 0:2] = torch.where(h, pelvis_xy, qpos[:, 0:2])
        qpos[:, 3:7] = torch.where(h, yaw_quat(yaw), qpos[:, 3:7])
        joints = torch.clamp(self._hold_q[kind], self._amap["lo"], self._amap["hi"])
        qpos[:, 7:7 + self.num_actions] = torch.where(h, joints, qpos[:, 7:7 + self.num_actions])
        b = self.ids.box_qpos
        qpos[:, b:b + 3] = torch.where(h, box, qpos[:, b:b + 3])
        qpos[:, b + 3:b + 7] = torch.where(h, yaw_quat(yaw), qpos[:, b + 3:b + 7])
        self.held_start = held

    def _clear_of_furniture(self, xy: torch.Tensor, radius) -> torch.Tensor:
        """(N, F) whether discs at ``xy`` (N, F, 2) of ``radius`` m (float or (N,)) clear every furniture footprint."""
        fur = slice(1, len(SLOTS))  # slot 0 is the box itself
        pos, yaw, dims = self.w_slot_pos[:, fur], self.w_slot_yaw[:, fur], self.w_slot_dims[:, fur]  # (N, S', ...)
        local = rotate_z(xy[:, :, None] - pos[:, None, :, :2], -yaw[:, None])  # (N, F, S', 2) slot frames
        out = (local.abs() - dims[:, None, :, :2] / 2).clamp_min(0).norm(dim=-1)  # distance to each footprint
        r = radius if isinstance(radius, float) else radius[:, None, None]
        return (out > r).all(-1)

    # ------------------------------------------------------------------ observations
    def _init_rays(self) -> None:
        g = self.grid
        n = self.num_envs
        c = (torch.arange(g, device=self.device, dtype=torch.float32) - (g - 1) / 2) * self.grid_spacing
        gx, gy = torch.meshgrid(c, c, indexing="ij")
        self._grid_l = torch.stack([gx.flatten(), gy.flatten()], -1)  # (G^2, 2) heading frame
        with wp.ScopedDevice(self.sim.wp_device):
            self._ray_pnt = wp.zeros((n, g * g), dtype=wp.vec3)
            down = np.zeros((n, g * g, 3), dtype=np.float32)
            down[..., 2] = -1.0
            self._ray_vec = wp.array(down, dtype=wp.vec3)
            self._ray_dist = wp.zeros((n, g * g), dtype=float)
            self._ray_geom = wp.zeros((n, g * g), dtype=int)
            self._ray_normal = wp.zeros((n, g * g), dtype=wp.vec3)
            self._ray_exclude = wp.full(g * g, -1, dtype=int)
        mask = [1, 1, 1, 1, 1, 1]
        mask[HUMANOID_GEOM_GROUP] = 0
        self._ray_groups = wp.types.vector(6, wp.uint8)(*mask)
        self._ray_pnt_t = wp.to_torch(self._ray_pnt)
        self._ray_dist_t = wp.to_torch(self._ray_dist)
        self._ray_top = 3.0  # m, rays start above everything in the room

    def height_map(self, yaw: torch.Tensor) -> torch.Tensor:
        """(N, G^2) surface height minus pelvis z on the grid around the pelvis aligned with heading ``yaw`` (N,)."""
        s = self.sim
        pts = rotate_z(self._grid_l[None].expand(self.num_envs, -1, -1), yaw[:, None]) + s.qpos[:, None, :2]
        self._ray_pnt_t[..., :2] = pts
        self._ray_pnt_t[..., 2] = self._ray_top
        self._cast_rays()
        dist = self._ray_dist_t
        surface = torch.where(dist >= 0, self._ray_top - dist, torch.zeros_like(dist))
        return surface - s.qpos[:, 2:3]

    @torch.compiler.disable  # a warp launch: one clean graph break when the env runs under torch.compile
    def _cast_rays(self) -> None:
        """mujoco_warp's ray casts from ``_ray_pnt`` along ``_ray_vec`` into ``_ray_dist`` (-1: no hit)."""
        s = self.sim
        with wp.ScopedDevice(s.wp_device):
            mjw.rays(s.m, s.d, self._ray_pnt, self._ray_vec, self._ray_groups, True, self._ray_exclude,
                     self._ray_dist, self._ray_geom, self._ray_normal)

    def _observe(self, refill: torch.Tensor) -> TensorDict:
        s = self.sim
        n, dev = self.num_envs, self.device
        idx = self._world
        root = s.qpos[:, :3]
        body_rel = s.xpos[:, self.body_ids[1:]] - root[:, None]  # (N, 23, 3)
        rots_w = quat_to_mat(s.xquat[:, self._rot_bodies])  # (N, 2, 3, 3) pelvis and box, world frame
        rot = rots_w[:, 0]  # (N, 3, 3) pelvis
        angvel_w = (rot @ s.qvel[:, 3:6, None]).squeeze(-1)  # free joint: body frame -> world
        self_frame = History.self_frame(root[:, 2], s.qpos[:, 7:7 + self.num_actions],
                                        s.qvel[:, 6:6 + self.num_actions], rot, s.qvel[:, 0:3], angvel_w, body_rel)
        k = self.state.k.clamp(max=self.plan.num_subtasks - 1)
        skill = self.plan.current_skill(self.state)
        one_hot = torch.nn.functional.one_hot(skill, len(SKILLS)).float()
        ep_time = self.episode_steps.float() * self.dt
        ctx_sub_t = ep_time - self.sub_t0
        path = self.w_path[idx, k]
        is_follow = (skill == SKILL_ID["follow"])[:, None, None]
        wp_w = follow.observe(path, ctx_sub_t, self.path_dt, self._wp_offsets)  # (N, W, 2)
        wp_rel = torch.where(is_follow, wp_w - root[:, None, :2], torch.zeros_like(wp_w))  # (N, W, 2)
        tslot = self.w_target_slot[idx, k]
        is_box = tslot == SLOT_ID["box"]
        box_p = s.qpos[:, self.ids.box_qpos:self.ids.box_qpos + 3]
        box_v = s.qvel[:, self.ids.box_qvel:self.ids.box_qvel + 3]
        tsc = tslot.clamp_min(0)
        furn_pos = self.w_slot_pos[idx, tsc] + self.w_slot_dims[idx, tsc] * self._half_up  # centre of the block
        b3 = is_box[:, None]
        obj_pos = torch.where(b3, box_p, furn_pos)
        obj_rot = torch.where(b3[..., None], rots_w[:, 1], yaw_mat(self.w_slot_yaw[idx, tsc]))
        obj_half = torch.where(b3, self.box_half, self.w_slot_dims[idx, tsc] / 2)
        obj_vel = torch.where(b3, box_v, torch.zeros_like(box_v))
        has_obj = (tslot >= 0)[:, None]
        obj_rel = torch.where(has_obj, obj_pos - root, torch.zeros_like(root))
        obj_rot = torch.where(has_obj[..., None], obj_rot, self._eye3)
        obj_half = torch.where(has_obj, obj_half, torch.zeros_like(obj_half))
        tgt_rel = self.w_target_pos[idx, k] - root
        env_frame = History.env_frame(one_hot, self.height_map(mat_heading(rot)), obj_half, wp_rel, obj_rel, obj_rot,
                                      obj_vel, tgt_rel)
        self.history.push(self_frame, env_frame, refill)
        flags = self._last_flags if hasattr(self, "_last_flags") else None
        hand = flags.hand_box.float() if flags is not None else torch.zeros(n, 2, device=dev)
        sub_left = self._subtask_limit()[idx, k] - ctx_sub_t
        critic = torch.cat([self.box_mass[:, None], torch.full((n, 1), 1.0, device=dev), hand, sub_left[:, None],
                            (float(self.c.episode_s) - ep_time)[:, None],
                            (ctx_sub_t / self.w_path_duration[idx, k].clamp_min(1e-3)).clamp(0, 1)[:, None]], -1)
        return TensorDict({"self": self.history.self_obs(), "env": self.history.env_obs(), "critic": critic},
                          batch_size=[n], device=dev)

    def _subtask_limit(self) -> torch.Tensor:
        """(N, K) time limit of each subtask of each world (Follow: path duration + slack)."""
        is_follow = self.plan.skill_ids == SKILL_ID["follow"]
        return torch.where(is_follow[None], self.w_path_duration + self._follow_slack,
                           self._subtask_time[None].expand_as(self.w_path_duration))

    # ------------------------------------------------------------------ logging
    def _log(self, results, skill, reg, out, flags, unstable, dones, ctx) -> None:
        """Scalar tensors for rsl_rl's logger: reward terms (mean over the worlds in that skill), success EMAs, ..."""
        self._last_flags = flags
        log = {}
        active = torch.nn.functional.one_hot(skill, len(SKILLS)).float()  # (N, S)
        count = active.sum(0).clamp_min(1)
        for i, name in enumerate(SKILLS):
            if name not in results:
                continue
            terms = results[name].terms
            means = (torch.stack(list(terms.values()), 1) * active[:, i:i + 1]).sum(0) / count[i]
            log.update({f"/reward/{name}_{t}": v for t, v in zip(terms, means.unbind())})
        regs = torch.stack(list(reg.values()), 1).mean(0)
        log.update({f"/reward/{t}": v for t, v in zip(reg, regs.unbind())})
        log["/reward/alive"] = self._alive
        # per-skill success among finished subtasks (the EMA also drives mid-plan reset weights)
        sel = out.subtask_ended[:, None] & (out.ended_skill[:, None] == self._skill_range)  # (N, S)
        rate = (sel & out.subtask_succeeded[:, None]).float().sum(0) / sel.float().sum(0).clamp_min(1)
        self._success_ema = torch.where(sel.any(0), 0.95 * self._success_ema + 0.05 * rate, self._success_ema)
        log.update({f"/success/{name}": v for name, v in zip(SKILLS, self._success_ema.unbind())})
        log["/success/plan"] = (out.completed.float().sum() / dones.float().sum().clamp_min(1))
        active_f = (skill == SKILL_ID["follow"]).float()
        if "follow" in results:
            err = results["follow"].metrics["tracking_error"]
            log["/follow/tracking_error"] = (err * active_f).sum() / active_f.sum().clamp_min(1)
        log["/termination/fall"] = flags.fall.float().mean()
        log["/termination/unstable"] = unstable.float().mean()
        log["/curriculum"] = self.curriculum
        self.log_buf = log
        self._update_curriculum()

    def _update_curriculum(self) -> None:
        """Raise the layout difficulty cap (fraction of the sorted pool open to resets) by ``curriculum.step``
        per control step while the success EMA of the plan's first skill exceeds ``curriculum.success_up``."""
        c = _field(self.c, "curriculum", None)
        if c is None:
            return
        first = self._first_skill
        up = self._success_ema[first] > float(c.success_up)
        self.curriculum = torch.where(up, (self.curriculum + float(c.step)).clamp(max=1.0), self.curriculum)
