"""``sim.env_kernels``: the env's stable maths after the physics in Warp kernels (``alas.envs.kernels``), bound to one
``HSIEnv``'s tensors. The torch code the kernels replace stays the reference; with the switch on the env produces the
same observations, rewards, dones and states to float32 tolerance.

Per control step, each a ``Replay`` (one captured graph when ``sim.use_cuda_graph``, on GPU and CPU alike):

- ``skills``: the steps of the plan's skills (``kernels.skills``: reward, terms, success, failure, trackers,
  metrics);
- ``plan``: the current skill's result, the plan state machine, the plan reward, the next subtask's clock and box
  start, dones and time-outs (``kernels.plan``), then the regularisers added to that reward
  (``kernels.regularisers``);
- ``reset``: the masked reset maths (``kernels.reset``: draws, placement, plan restart, sizes, start state, Carry
  starts) then the simulator's masked reset (``BatchedSim.launch_reset``) from the staging rows it wrote (two
  sequences with torch in between where the motion prior's reference starts change the drawn start states);
- ``observe``: ray origins (``kernels.height``) -> the ray cast (``HeightScan.cast``) -> the observation windows
  (``kernels.obs``).

The kernels read and write the env's per-world state through ``Bindings``; while the switch is on nothing re-binds
those tensors (the torch reset, subtask start and window shift are not run). Per-step inputs that torch code creates
afresh (the torch skills' results, the trackers, the actions, the contacts, the reset mask, the curriculum) are copied
into staging tensors first. The tracker dict (owned by the skills) and ``prev_action`` stay torch. Outputs handed to
the caller are copies; the kernel skills' ``SkillStep`` tensors, read within the step, are this object's buffers.
"""

from __future__ import annotations

import torch
import warp as wp
from tensordict import TensorDict

from alas.envs import carry_start as carry_start_ref
from alas.envs.height_scan import RAY_TOP
from alas.envs.kernels import height, obs, plan, regularisers, reset, skills
from alas.envs.kernels.replay import Bindings, Replay
from alas.envs.longhorizon import StepOutcome
from alas.envs.resets import PARKED_X
from alas.envs.scene import SLOT_ID, SLOT_RISE, SLOTS
from alas.envs.tasks import SKILL_ID, SKILLS, TRACKERS, SkillStep
from alas.envs.tasks import climb as climb_ref


class EnvKernels:
    """The kernel path of ``env`` (an ``HSIEnv`` built up to its first reset); see the module docstring."""

    PELVIS_BODY = 1  # the humanoid's root body (its free joint opens qpos)
    TARGET_FURNITURE = ("w_target_slot", "w_target_pos", "w_slot_pos", "w_slot_yaw", "w_slot_dims")  # Sit's, Climb's

    def __init__(self, env):
        self.env = env
        sim, dev, n = env.sim, env.device, env.num_envs
        self.device = sim.wp_device
        graph = bool(sim.cfg.use_cuda_graph)
        hist = env.obs_builder.history
        zeros = lambda *shape, dtype=torch.float32: torch.zeros(*shape, dtype=dtype, device=dev)  # noqa: E731
        ns = len(env._plan_skills)
        # staged per-step inputs
        self.skill_reward, self.skill_success = zeros(n, ns), zeros(n, ns, dtype=torch.bool)  # (N, S)
        self.skill_fail = zeros(n, ns, dtype=torch.bool)  # (N, S)
        self.fall, self.plan_grasped = zeros(n, dtype=torch.bool), zeros(n, dtype=torch.bool)  # (N,)
        self.curriculum, self.success_ema = zeros(1), zeros(len(SKILLS))  # (1,), (len(SKILLS),)
        self.refill = zeros(n, dtype=torch.bool)  # (N,)
        self.hand_box = zeros(n, 2, dtype=torch.bool)  # (N, 2)
        self.box_support = zeros(n, dtype=torch.bool)  # (N,), Carry's contacts
        self.foot_slot = zeros(n, 2, env.contacts.num_slots, dtype=torch.bool)  # (N, 2, S'), Climb's contacts
        self.nonfoot_slot = zeros(n, env.contacts.num_slots, dtype=torch.bool)  # (N, S')
        self.action, self.last_action = zeros(n, env.num_actions), zeros(n, env.num_actions)  # (N, 69)
        self.reset_mask = wp.to_torch(sim.reset_staging[0])  # (N,) bool, the simulator's reset mask
        self.start_qpos, self.start_qvel = (wp.to_torch(x) for x in sim.reset_staging[1:3])  # (N, nq), (N, nv)
        # outputs, read or copied out each step
        self.skill, self.k_before = zeros(n, dtype=torch.long), zeros(n, dtype=torch.long)  # (N,)
        self.start = zeros(n, dtype=torch.long)  # (N,) the start subtask drawn at the last reset
        flags = (
            "advanced",
            "completed",
            "failed",
            "time_out",
            "done",
            "subtask_ended",
            "started",
            "dones",
            "time_outs",
        )
        for name in flags:
            setattr(self, name, zeros(n, dtype=torch.bool))  # (N,)
        self.plan_reward, self.reward = zeros(n), zeros(n)  # (N,) the plan's, and with the regularisers
        self.reg = {name: zeros(n) for name in regularisers.TERMS}  # (N,) each
        self.self_obs = torch.zeros_like(hist.self_raw)  # (N, T, 220)
        self.env_obs = torch.zeros_like(hist.env_raw)  # (N, T, d_env)
        self.critic = zeros(n, sum(d for _, d in env.critic_fields))  # (N, 7), 8 with task.obs.plan_progress
        # the kernel skills' SkillSteps over buffers, and the trackers they read (staged)
        self.kernel_skills = tuple(env._plan_skills)  # every skill has a kernel
        self.foot_bodies = tuple(env.feet_ids.tolist())  # the ankles' body ids (Climb reads their xpos)
        self.hand_bodies = tuple(env.hand_ids.tolist())  # the hands' body ids (Carry reads their xpos)
        self.buf: dict[str, torch.Tensor] = {}
        self.steps: dict[str, SkillStep] = {}

        def buffer(key: str, dtype=torch.float32) -> torch.Tensor:
            self.buf[key] = zeros(n, dtype=dtype)  # (N,)
            return self.buf[key]

        for name in self.kernel_skills:
            dtype = {t: torch.bool if isinstance(TRACKERS[t], bool) else torch.float32 for t in skills.TRACKERS[name]}
            for t in dtype:
                buffer(f"{t}.in", dtype[t])
            self.steps[name] = SkillStep(
                buffer(f"{name}.reward"),
                {t: buffer(f"{name}.{t}") for t in skills.TERMS[name]},
                buffer(f"{name}.success", torch.bool),
                buffer(f"{name}.fail", torch.bool),
                {t: buffer(t, dtype[t]) for t in dtype},
                {t: buffer(t) for t in skills.METRICS[name]},
            )

        b = self.bindings = Bindings()
        own = (
            "skill_reward",
            "skill_success",
            "skill_fail",
            "fall",
            "plan_grasped",
            "curriculum",
            "success_ema",
            "refill",
            "hand_box",
            "box_support",
            "foot_slot",
            "nonfoot_slot",
            "skill",
            "k_before",
            "start",
            *flags,
            "plan_reward",
            "reward",
            "action",
            "last_action",
            "self_obs",
            "env_obs",
            "critic",
        )
        for name in own:
            b.add(name, lambda name=name: getattr(self, name))
        for group in (self.reg, self.buf):
            for name in group:
                b.add(name, lambda group=group, name=name: group[name])
        st = lambda: env.state  # noqa: E731
        b.add("k", lambda: st().k)
        b.add("outcome", lambda: st().outcome)
        b.add("success_time", lambda: st().success_time)
        for name, dtype in (
            ("episode", None),
            ("trial", None),
            ("layout", None),
            ("rot", None),
            ("episode_length_buf", None),
            ("episode_steps", None),
            ("sub_t0", None),
            ("box_start", wp.vec3),
            ("box_half", wp.vec3),
            ("box_mass", None),
            ("held_start", None),
            ("w_slot_pos", wp.vec3),
            ("w_slot_yaw", None),
            ("w_slot_dims", wp.vec3),
            ("w_target_pos", wp.vec3),
            ("w_target_slot", None),
            ("w_path", wp.vec2),
            ("w_path_duration", None),
        ):
            b.add(name, lambda name=name: getattr(env, name), dtype)
        b.add("self_raw", lambda: hist.self_raw)
        b.add("env_raw", lambda: hist.env_raw)
        self._constants(env)
        self.skills_replay = Replay(self.device, self._issue_skills, b, graph)
        self.plan_replay = Replay(self.device, self._issue_plan, b, graph)
        self.reset_replay = Replay(self.device, self._issue_reset, b, graph)
        self.draw_replay = Replay(self.device, self._issue_draws, b, graph)  # with reference starts: the draws,
        self.sim_reset_replay = Replay(self.device, lambda a: sim.launch_reset(), b, graph)  # then the sim's reset
        self.observe_replay = Replay(self.device, self._issue_observe, b, graph)

    def _constants(self, env) -> None:
        """Warp copies of the constant tables the kernels read (plan, layout pool, reset, sizes, observations)."""
        dev = env.device
        i32 = lambda t: torch.as_tensor(t, device=dev).to(torch.int32).contiguous()  # noqa: E731
        f32 = lambda t: torch.as_tensor(t, device=dev).to(torch.float32).contiguous()  # noqa: E731
        lay, res, cs, sz, pl = env.layouts, env.resets, env.carry_start, env.sizer, env.plan
        geom_slot, a_pos, b_pos, a_size, b_size = sz._geom_affine
        lo, hi = env._amap["lo"], env._amap["hi"]
        # torch tensors kept alive with their views: (name, tensor, Warp vector type)
        tables = [
            ("skill_ids", pl.skill_ids, None),
            ("trained", pl.trained, None),
            ("last_trained", pl.last_trained, None),
            ("skill_col", env._skill_pos, None),
            ("subtask_time", env._subtask_time, None),
            ("pool_slot_pos", lay.slot_pos, wp.vec3),
            ("pool_slot_yaw", lay.slot_yaw, None),
            ("pool_slot_dims", lay.slot_dims, wp.vec3),
            ("pool_start_xy", lay.start_xy, wp.vec2),
            ("pool_start_yaw", lay.start_yaw, None),
            ("pool_start_z", lay.start_z, None),
            ("pool_box_pos", lay.box_pos, wp.vec3),
            ("pool_box_yaw", lay.box_yaw, None),
            ("pool_target_pos", lay.target_pos, wp.vec3),
            ("pool_target_slot", lay.target_slot, None),
            ("pool_path", lay.path, wp.vec2),
            ("pool_path_duration", lay.path_duration, None),
            ("pool_density", lay.density, None),
            ("trial_layout", lay.trial_layout, None),
            ("box_kind", lay.box_kind, None),
            ("stand_q", res.stand_q, None),
            ("joint_lo", res.lo, None),
            ("joint_hi", res.hi, None),
            ("phase_cdf", cs._cdf, None),
            ("hold_q", cs.hold_q, None),
            ("hold_centre", cs.hold_centre, wp.vec3),
            ("reach_q", cs.reach_q.flatten(0, 1), None),
            ("reach_centre", cs.reach_centre.flatten(0, 1), wp.vec3),
            ("reach_ok", cs.reach_ok.flatten(), None),
            ("box_extent", torch.stack([cs._box_r, cs._box_half_z], -1), wp.vec2),
            ("slot_rise", f32(SLOT_RISE), None),
            ("geom_slot", i32(geom_slot), None),
            ("a_pos", f32(a_pos), wp.mat33),
            ("b_pos", f32(b_pos), wp.vec3),
            ("a_size", f32(a_size), wp.mat33),
            ("b_size", f32(b_size), wp.vec3),
            ("items", i32(obs.item_table(env.num_wp, env.grid, env.critic_fields)), None),
            ("body_ids", i32(env.body_ids[1:]), None),
            ("kp", env.kp, None),
            ("kd", env.kd, None),
            ("joint_mid", (lo + hi) / 2, None),
            ("joint_half", (hi - lo) / 2, None),
        ]
        self._tables = {name: t.contiguous() for name, t, _ in tables}
        self.c = {name: wp.from_torch(self._tables[name], dtype=dtype) for name, _, dtype in tables}

    # ------------------------------------------------------------------ the kernel skills
    def _issue_skills(self, a: dict) -> None:
        env, s, n = self.env, self.env.sim.d, self.env.num_envs
        dt = float(env.dt)
        if "follow" in self.kernel_skills:
            cfg = env.cfg.skills.follow
            total = cfg.w_pos + cfg.w_vel  # as tasks.weighted normalises them
            wp.launch(
                skills.follow_step,
                dim=n,
                inputs=[
                    float(cfg.tube),
                    float(cfg.max_dev),
                    float(cfg.k_pos),
                    float(cfg.k_vel),
                    cfg.w_pos / total,
                    cfg.w_vel / total,
                    dt,
                    float(env.path_dt),
                    s.qpos,
                    s.qvel,
                    a["k"],
                    a["episode_steps"],
                    a["sub_t0"],
                    a["w_path"],
                    a["w_path_duration"],
                    *(a[f"{t}.in"] for t in skills.TRACKERS["follow"]),
                ],
                outputs=self._outputs(a, "follow"),
            )
        if "sit" in self.kernel_skills:
            cfg = env.cfg.skills.sit
            lo, hi = (float(x) for x in cfg.band)
            wp.launch(
                skills.sit_step,
                dim=n,
                inputs=[
                    lo,
                    hi,
                    0.5 * (lo + hi),
                    float(cfg.margin),
                    float(cfg.hold_s),
                    float(cfg.approach_speed),
                    *self._weights("sit"),
                    dt,
                    s.qpos,
                    s.qvel,
                    a["k"],
                    *(a[name] for name in self.TARGET_FURNITURE),
                    *(a[f"{t}.in"] for t in skills.TRACKERS["sit"]),
                ],
                outputs=self._outputs(a, "sit"),
            )
        if "climb" in self.kernel_skills:
            cfg = env.cfg.skills.climb
            h = float(env.standing_pelvis_height)
            wp.launch(
                skills.climb_step,
                dim=n,
                inputs=[
                    float(cfg.height_frac) * h,
                    float(cfg.hold_s),
                    float(cfg.approach_speed),
                    float(cfg.progress_speed) * dt,
                    bool(cfg.crawl_fails),
                    *self._weights("climb"),
                    h,
                    climb_ref.SOLE_OFFSET,
                    dt,
                    *self.foot_bodies,
                    s.qpos,
                    s.qvel,
                    s.xpos,
                    a["k"],
                    *(a[name] for name in self.TARGET_FURNITURE),
                    a["foot_slot"],
                    a["nonfoot_slot"],
                    *(a[f"{t}.in"] for t in skills.TRACKERS["climb"]),
                ],
                outputs=self._outputs(a, "climb"),
            )
        if "carry" in self.kernel_skills:
            cfg = env.cfg.skills.carry
            wp.launch(
                skills.carry_step,
                dim=n,
                inputs=[
                    float(cfg.lift),
                    float(cfg.lift_target),
                    float(cfg.carry_height),
                    float(cfg.carry_speed) * dt,
                    float(cfg.rest_speed),
                    float(cfg.tol),
                    float(cfg.max_push),
                    float(cfg.max_kick),
                    float(cfg.drop_radius),
                    float(cfg.near_box),
                    float(cfg.approach_speed),
                    float(cfg.hands_k),
                    float(cfg.aim_k),
                    float(cfg.place_k),
                    float(cfg.settle_k),
                    *self._weights("carry"),
                    dt,
                    int(env.ids.box_qpos),
                    int(env.ids.box_qvel),
                    *self.hand_bodies,
                    s.qpos,
                    s.qvel,
                    s.xpos,
                    a["k"],
                    a["w_target_pos"],
                    a["box_start"],
                    a["hand_box"],
                    a["box_support"],
                    *(a[f"{t}.in"] for t in skills.TRACKERS["carry"]),
                ],
                outputs=self._outputs(a, "carry"),
            )

    def _weights(self, name: str) -> list[float]:
        """``task.skills.<name>.weights`` over their total in the kernel's term order (as ``tasks.weighted``)."""
        w = dict(getattr(self.env.cfg.skills, name).weights)
        return [w[t] / sum(w.values()) for t in skills.TERMS[name]]

    @staticmethod
    def _outputs(a: dict, name: str) -> list:
        """A skill kernel's outputs in its order: reward, terms, success, failure, trackers, metrics."""
        return [
            a[f"{name}.reward"],
            *(a[f"{name}.{t}"] for t in skills.TERMS[name]),
            a[f"{name}.success"],
            a[f"{name}.fail"],
            *(a[t] for t in skills.TRACKERS[name]),
            *(a[t] for t in skills.METRICS[name]),
        ]

    def skill_steps(self) -> dict[str, SkillStep]:
        """The ``SkillStep`` of each plan skill (name -> step, plan order), as their torch ``step`` computes it from the
        env's current state, trackers and last contact flags. Its tensors are this object's buffers, rewritten by the
        next call."""
        for name in self.kernel_skills:
            for t in skills.TRACKERS[name]:
                self.buf[f"{t}.in"].copy_(self.env.trackers[t])
        flags = self.env._last_flags
        if "climb" in self.kernel_skills:
            self.foot_slot.copy_(flags.foot_slot)
            self.nonfoot_slot.copy_(flags.nonfoot_slot)
        if "carry" in self.kernel_skills:
            self.hand_box.copy_(flags.hand_box)
            self.box_support.copy_(flags.box_support)
        self.skills_replay()
        return dict(self.steps)

    # ------------------------------------------------------------------ the plan and the regularisers
    def _issue_plan(self, a: dict) -> None:
        env, c = self.env, self.c
        rew = env.cfg.reward
        task, alive = float(rew.task), float(rew.alive)
        completion_pay = float(rew.completion_bonus) + (task + alive) / (1.0 - float(rew.success_gamma))
        wp.launch(
            plan.plan_step,
            dim=env.num_envs,
            inputs=[
                c["skill_ids"],
                c["skill_col"],
                c["last_trained"],
                c["subtask_time"],
                SKILL_ID["follow"],
                SKILL_ID["carry"],
                float(env._follow_slack),
                not env.held_out,
                float(env.dt),
                float(env.episode_s),
                int(env.max_episode_length),
                task,
                alive,
                float(rew.subtask_bonus),
                completion_pay,
                a["skill_reward"],
                a["skill_success"],
                a["skill_fail"],
                a["fall"],
                a["plan_grasped"],
                a["episode_steps"],
                a["episode_length_buf"],
                a["w_path_duration"],
                env.sim.d.qpos,
                int(env.ids.box_qpos),
                a["k"],
                a["outcome"],
                a["success_time"],
                a["sub_t0"],
                a["box_start"],
            ],
            outputs=[
                a["skill"],
                a["k_before"],
                a["advanced"],
                a["completed"],
                a["failed"],
                a["time_out"],
                a["done"],
                a["subtask_ended"],
                a["started"],
                a["plan_reward"],
                a["dones"],
                a["time_outs"],
            ],
        )
        s = env.sim.d
        wp.launch(
            regularisers.regularisers,
            dim=env.num_envs,
            inputs=[
                float(rew.energy),
                float(rew.action_rate),
                float(rew.joint_limit),
                float(rew.joint_limit_frac),
                float(rew.upright),
                bool(rew.only_positive),
                c["kp"],
                c["kd"],
                c["joint_mid"],
                c["joint_half"],
                self.PELVIS_BODY,
                s.qpos,
                s.qvel,
                s.ctrl,
                s.xquat,
                a["action"],
                a["last_action"],
                a["plan_reward"],
            ],
            outputs=[*(a[name] for name in regularisers.TERMS), a["reward"]],
        )

    def plan_step(self, results: dict, fall: torch.Tensor, action: torch.Tensor):
        """The plan's step after the skills' ``results`` (name -> ``SkillStep``) with ``fall`` (N,) bool and the
        clipped actions ``action`` (N, 69): returns the active skill (N,), the ``StepOutcome``, the reward (N,: the
        plan's plus the regularisers), the regularisers (name -> (N,), as ``HSIEnv._regularisers`` names them),
        dones (N,) and time-outs (N,); starts the next subtask (fresh trackers, its clock and box start) where one
        succeeded without ending the attempt."""
        env = self.env
        names = env._plan_skills
        torch.stack([results[s].reward for s in names], 1, out=self.skill_reward)
        torch.stack([results[s].success for s in names], 1, out=self.skill_success)
        torch.stack([results[s].fail for s in names], 1, out=self.skill_fail)
        self.fall.copy_(fall)
        self.plan_grasped.copy_(env.trackers["grasped"])
        self.action.copy_(action)
        self.last_action.copy_(env.prev_action)
        self.plan_replay()
        out = StepOutcome(
            advanced=self.advanced,
            completed=self.completed,
            failed=self.failed,
            time_out=self.time_out,
            done=self.done,
            subtask_ended=self.subtask_ended,
            subtask_succeeded=self.advanced,
            ended_skill=self.skill,
            k_before=self.k_before,
            num_subtasks=env.plan.num_subtasks,
        )
        env._reset_trackers(self.started)
        return self.skill, out, self.reward.clone(), dict(self.reg), self.dones.clone(), self.time_outs.clone()

    # ------------------------------------------------------------------ resets
    def _issue_draws(self, a: dict) -> None:
        env, c, sim = self.env, self.c, self.env.sim
        res, cs, sz = env.resets, env.carry_start, env.sizer
        m = sim.m
        mask, qpos, qvel, mpos, mquat = sim.reset_staging
        wp.launch(
            reset.reset_worlds,
            dim=env.num_envs,
            inputs=[
                wp.uint64(res.seed % 2**64),
                bool(res.held_out),
                int(res.turns),
                bool(res.mid_plan_resets),
                float(res.floor),
                float(res.first_bonus),
                float(res.yaw_noise),
                float(res.joint_noise),
                float(res.vel_noise),
                float(res.pelvis_height),
                float(res.lift),
                float(PARKED_X),
                c["stand_q"],
                c["joint_lo"],
                c["joint_hi"],
                int(res.box_qpos),
                c["skill_ids"],
                c["trained"],
                c["pool_slot_pos"],
                c["pool_slot_yaw"],
                c["pool_slot_dims"],
                c["pool_start_xy"],
                c["pool_start_yaw"],
                c["pool_start_z"],
                c["pool_box_pos"],
                c["pool_box_yaw"],
                c["pool_target_pos"],
                c["pool_target_slot"],
                c["pool_path"],
                c["pool_path_duration"],
                c["pool_density"],
                c["trial_layout"],
                bool(cs.enabled),
                SKILL_ID["carry"],
                c["phase_cdf"],
                c["box_kind"],
                c["hold_q"],
                c["hold_centre"],
                c["reach_q"],
                c["reach_centre"],
                c["reach_ok"],
                float(cs.reach_rise0),
                float(cs.reach_step),
                *cs.put_down_lift,
                float(cs.put_down_back),
                c["box_extent"],
                int(carry_start_ref.HELD_TRIES),
                float(carry_start_ref.HELD_RADIUS),
                c["slot_rise"],
                len(SLOTS),
                c["geom_slot"],
                c["a_pos"],
                c["b_pos"],
                c["a_size"],
                c["b_size"],
                int(sz._geom_range.start),
                int(sz.box_body),
                int(sz._box_dof),
                SLOT_ID["box"],
                mask,
                a["curriculum"],
                a["success_ema"],
            ],
            outputs=[
                a["episode"],
                a["trial"],
                a["layout"],
                a["rot"],
                a["w_slot_pos"],
                a["w_slot_yaw"],
                a["w_slot_dims"],
                a["w_target_pos"],
                a["w_target_slot"],
                a["w_path"],
                a["w_path_duration"],
                a["k"],
                a["outcome"],
                a["success_time"],
                a["box_half"],
                a["box_mass"],
                a["episode_length_buf"],
                a["episode_steps"],
                a["sub_t0"],
                a["box_start"],
                m.geom_size,
                m.geom_pos,
                m.geom_aabb,
                m.geom_rbound,
                m.body_mass,
                m.body_inertia,
                m.body_subtreemass,
                m.body_invweight0,
                m.dof_invweight0,
                a["start"],
                a["held_start"],
                qpos,
                qvel,
                mpos,
                mquat,
            ],
        )

    def _issue_reset(self, a: dict) -> None:
        self._issue_draws(a)
        self.env.sim.launch_reset()

    def reset(self, mask: torch.Tensor) -> None:
        """Worlds in ``mask`` (N,) start a new episode, as ``HSIEnv._reset_worlds`` (the reference) starts them.
        Reference starts (``alas.motion.reference_starts``, attached to the env by the motion prior) change the drawn
        start states in torch between the draws and the simulator's reset: they touch only Follow starts
        (subtask 0), which Carry starts never are, so their order with the Carry start does not matter."""
        env = self.env
        self.reset_mask.copy_(mask)
        self.curriculum.copy_(env.logs.curriculum)
        self.success_ema.copy_(env.logs.success_ema)
        ref = getattr(env, "reference_starts", None)
        if ref is None or env.held_out:
            self.reset_replay()
        else:
            from alas.motion import reference_starts

            self.draw_replay()
            qpos, qvel = reference_starts.apply(env, self.start_qpos, self.start_qvel, self.start)
            self.start_qpos.copy_(qpos)
            self.start_qvel.copy_(qvel)
            self.sim_reset_replay()
        env._reset_trackers(mask)
        env.trackers["grasped"] = torch.where(mask, env.held_start, env.trackers["grasped"])
        env.prev_action = env.prev_action.masked_fill(mask[:, None], 0.0)

    # ------------------------------------------------------------------ observations
    def _issue_observe(self, a: dict) -> None:
        env, c = self.env, self.c
        s, scan = env.sim, env.height_map
        n = env.num_envs
        wp.launch(
            height.ray_origins,
            dim=(n, scan.grid.shape[0]),
            inputs=[s.d.qpos, s.d.xquat, scan.grid, self.PELVIS_BODY, RAY_TOP],
            outputs=[scan.pnt],
        )
        scan.cast()
        wp.launch(
            obs.observe,
            dim=(n, c["items"].shape[0]),
            inputs=[
                c["items"],
                s.d.qpos,
                s.d.qvel,
                s.d.xpos,
                s.d.xquat,
                scan.dist,
                c["body_ids"],
                self.PELVIS_BODY,
                int(env.sizer.box_body),
                int(env.ids.box_qpos),
                int(env.ids.box_qvel),
                SLOT_ID["box"],
                SKILL_ID["follow"],
                c["skill_ids"],
                c["subtask_time"],
                float(env._follow_slack),
                float(env.dt),
                float(env.episode_s),
                float(env.path_dt),
                float(env.wp_spacing),
                RAY_TOP,
                a["k"],
                a["episode_steps"],
                a["sub_t0"],
                a["w_path"],
                a["w_path_duration"],
                a["w_target_slot"],
                a["w_target_pos"],
                a["w_slot_pos"],
                a["w_slot_yaw"],
                a["w_slot_dims"],
                a["box_half"],
                a["box_mass"],
                a["hand_box"],
                a["refill"],
            ],
            outputs=[a["self_raw"], a["env_raw"], a["self_obs"], a["env_obs"], a["critic"]],
        )

    def observe(self, refill: torch.Tensor) -> TensorDict:
        """The observations of the current state, as ``ObsBuilder`` builds them; worlds in ``refill`` (N,) fill their
        windows with the current frame."""
        env = self.env
        self.refill.copy_(refill)
        self.hand_box.copy_(env._last_flags.hand_box)
        self.observe_replay()
        return TensorDict(
            {"self": self.self_obs.clone(), "env": self.env_obs.clone(), "critic": self.critic.clone()},
            batch_size=[env.num_envs],
            device=env.device,
        )
