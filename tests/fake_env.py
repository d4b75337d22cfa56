"""A tiny deterministic rsl_rl VecEnv with the ALAS observation layout.

``FakeEnv``: N point masses in the plane must reach a per-episode target.
Observations (TensorDict, batch [N]): ``self`` (N, T, 6) = history of
(position, velocity, first two actions); ``env`` (N, T, 4) = history of
(target, target - position); ``critic`` (N, 3) = (target - position, distance).
Actions (N, A): the first two are forces, the rest only cost effort, so the
reward (-distance - effort) depends on every action. Episodes end on leaving
the 4 m box (terminal) or after ``max_episode_length`` steps (time-out).
Randomness comes from the env's own ``torch.Generator``, so a run is a pure
function of the seed, and ``state_dict`` captures everything for exact resume.
``mirror_obs`` / ``mirror_actions`` reflect y -> -y. ``amp_frame`` gives the AMP features (``alas.motion.amp_obs``) of
the humanoid standing with its pelvis at the point mass (its XY and velocity), for motion-prior runs.

``EpisodeFakeEnv`` / ``make_eval_env``: the same env plus the evaluation contract of
``alas.envs.make_env(..., held_out=True)`` (``extras["records"]``, trial indices, the play attributes),
with attempts whose results are known in advance (``scheduled_trial``).
"""

from __future__ import annotations

import functools
import types

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

T = 3  # history frames
_DT = 0.1


class FakeEnv(VecEnv):
    def __init__(
        self, num_envs: int, device: str = "cpu", seed: int = 0, num_actions: int = 69, max_episode_length: int = 40
    ) -> None:
        self.num_envs = num_envs
        self.num_actions = num_actions
        self.max_episode_length = max_episode_length
        self.device = device
        self.cfg = {"name": "fake", "num_envs": num_envs, "num_actions": num_actions}
        self.gen = torch.Generator(device=device).manual_seed(seed)
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.pos = torch.zeros(num_envs, 2, device=device)
        self.vel = torch.zeros(num_envs, 2, device=device)
        self.target = torch.zeros(num_envs, 2, device=device)
        self.hist_self = torch.zeros(num_envs, T, 6, device=device)
        self.hist_env = torch.zeros(num_envs, T, 4, device=device)
        self.obs_fields = {"self": [2, 2, 2], "env": [2, 2]}  # pos, vel, action | target, target - pos (see _frames)
        self._reset(torch.ones(num_envs, dtype=torch.bool, device=device))

    def _rand(self, n: int, d: int) -> torch.Tensor:
        return torch.rand(n, d, generator=self.gen, device=self.device) * 2 - 1

    def _reset(self, ids: torch.Tensor) -> None:
        n = int(ids.sum())
        self.pos[ids] = self._rand(n, 2)
        self.vel[ids] = 0.0
        self.target[ids] = self._rand(n, 2) * 2
        self.episode_length_buf[ids] = 0
        self.hist_self[ids] = 0.0
        self.hist_env[ids] = 0.0

    def _frames(self, actions: torch.Tensor) -> None:
        f_self = torch.cat([self.pos, self.vel, actions[:, :2]], dim=-1)
        f_env = torch.cat([self.target, self.target - self.pos], dim=-1)
        self.hist_self = torch.cat([self.hist_self[:, 1:], f_self[:, None]], dim=1)
        self.hist_env = torch.cat([self.hist_env[:, 1:], f_env[:, None]], dim=1)

    def get_observations(self) -> TensorDict:
        d = self.target - self.pos
        critic = torch.cat([d, d.norm(dim=-1, keepdim=True)], dim=-1)
        return TensorDict(
            {"self": self.hist_self.clone(), "env": self.hist_env.clone(), "critic": critic},
            batch_size=[self.num_envs],
            device=self.device,
        )

    def step(self, actions: torch.Tensor):
        a = actions.clamp(-3, 3)
        self.vel = 0.9 * self.vel + _DT * a[:, :2]
        self.pos = self.pos + _DT * self.vel
        dist = (self.target - self.pos).norm(dim=-1)
        effort = 0.01 * a.pow(2).mean(dim=-1)
        reward = -dist - effort
        self.episode_length_buf += 1
        terminated = self.pos.abs().max(dim=-1).values > 4.0
        time_outs = self.episode_length_buf >= self.max_episode_length
        dones = terminated | time_outs
        ended_len = self.episode_length_buf[dones].float()
        log = {
            "/reward/track": -dist.mean(),
            "/reward/effort": -effort.mean(),
            "/success/reach": (dist < 0.2).float().mean(),
            "/episode_length": ended_len.mean() if ended_len.numel() else self.episode_length_buf.float().mean(),
        }
        self._frames(a)
        self._reset(dones)
        return self.get_observations(), reward, dones.long(), {"time_outs": time_outs, "log": log}

    # -- motion prior
    def amp_frame(self) -> torch.Tensor:
        """(N, 166) AMP features of the standing humanoid translated to the point mass and moving with it."""
        from alas.motion.amp_obs import frame_from_sim

        qpos0, body0 = _standing()
        n = self.num_envs
        shift = torch.cat([self.pos, torch.zeros(n, 1, device=self.device)], -1)  # (N, 3)
        qpos = qpos0.to(self.device).repeat(n, 1)
        qpos[:, :3] += shift
        qvel = torch.zeros(n, qpos.shape[1] - 1, device=self.device)
        qvel[:, :2] = self.vel
        return frame_from_sim(qpos, qvel, body0.to(self.device) + shift[:, None])

    # -- exact resume
    def state_dict(self) -> dict:
        return {
            "gen": self.gen.get_state(),
            "pos": self.pos.clone(),
            "vel": self.vel.clone(),
            "target": self.target.clone(),
            "hist_self": self.hist_self.clone(),
            "hist_env": self.hist_env.clone(),
        }

    def load_state_dict(self, s: dict) -> None:
        if s["pos"].shape[0] != self.num_envs:  # per-world state of another world count: keep the fresh worlds
            return
        self.gen.set_state(s["gen"])
        for k in ("pos", "vel", "target", "hist_self", "hist_env"):
            setattr(self, k, s[k].to(self.device).clone())

    # -- symmetry (y -> -y)
    _SELF_FLIP = torch.tensor([1.0, -1, 1, -1, 1, -1])
    _ENV_FLIP = torch.tensor([1.0, -1, 1, -1])

    def mirror_obs(self, obs: TensorDict) -> TensorDict:
        out = obs.clone()
        out["self"] = obs["self"] * self._SELF_FLIP.to(obs.device)
        out["env"] = obs["env"] * self._ENV_FLIP.to(obs.device)
        out["critic"] = obs["critic"] * torch.tensor([1.0, -1, 1], device=obs.device)
        return out

    def mirror_actions(self, actions: torch.Tensor) -> torch.Tensor:
        out = actions.clone()
        out[:, 1] = -out[:, 1]
        return out


@functools.cache
def _standing() -> tuple[torch.Tensor, torch.Tensor]:
    """The humanoid's standing ``qpos`` (76,) and its 24 body positions (24, 3) by MuJoCo FK."""
    import mujoco

    from alas.envs.humanoid import BODY_NAMES
    from alas.motion.clips import humanoid_model

    model = humanoid_model()
    d = mujoco.MjData(model)
    d.qpos[:] = model.key_qpos[0] if model.nkey else model.qpos0
    mujoco.mj_kinematics(model, d)
    ids = [model.body(b).id for b in BODY_NAMES]
    return torch.tensor(d.qpos, dtype=torch.float32), torch.tensor(d.xpos[ids], dtype=torch.float32)


def make_env(cfg, num_envs: int, device: str, seed: int) -> FakeEnv:
    """Stand-in for ``alas.envs.make_env``."""
    return FakeEnv(num_envs, device=device, seed=seed)


# ----------------------------------------------------------------------------- evaluation contract

PLANS = {
    "lh1": ("follow", "carry", "climb", "sit"),
    "lh2": ("follow", "carry", "follow", "sit"),
    "lh3": ("follow", "carry", "follow", "climb", "sit"),
    "follow": ("follow",),
    "carry": ("carry",),
    "climb": ("climb",),
    "sit": ("sit",),
}
TRAIN_TRIAL_OFFSET = 1_000_000  # non-held-out trial indices start here (never the evaluated ones)


def scheduled_trial(trial: int, plan: tuple[str, ...]) -> dict:
    """The known result of ``trial``: it lasts 2 + trial % 3 steps and succeeds in its first trial % (K + 1)
    subtasks; the next one scores 0.5 if it is a carry and the trial is odd; unfinished trials fall when even,
    time out when odd; success i happens at (i + 1) / K of the attempt; the layout is 100 + trial % 7."""
    k_plan = len(plan)
    steps = 2 + trial % 3
    total = steps * _DT
    k = trial % (k_plan + 1)
    outcome = [1.0] * k + [0.0] * (k_plan - k)
    if k < k_plan and plan[k] == "carry" and trial % 2:
        outcome[k] = 0.5
    times = [total * (i + 1) / k_plan if i < k else None for i in range(k_plan)]
    return {
        "steps": steps,
        "outcome": outcome,
        "success_time_s": times,
        "fall": k < k_plan and trial % 2 == 0,
        "timeout": k < k_plan and trial % 2 == 1,
        "total_time_s": total,
        "layout": 100 + trial % 7,
    }


@functools.cache
def _humanoid_xml() -> str:
    from alas.envs.humanoid import add_floor_and_options, build_humanoid_spec

    return add_floor_and_options(build_humanoid_spec()).to_xml()


class EpisodeFakeEnv(FakeEnv):
    """``FakeEnv`` dynamics and observations plus the evaluation contract of ``alas.envs.make_env``.

    Attempts follow ``scheduled_trial`` (independent of the actions): world w's j-th attempt is trial
    ``w + j * N`` when ``held_out`` (else offset by ``TRAIN_TRIAL_OFFSET``); ``extras["records"]`` reports the
    finished ones. ``extra_env_dims`` > 0 pads the ``env`` group (an observation layout another checkpoint
    does not fit). For ``alas.play``: ``mj_model`` is the humanoid (loaded from XML, so ``mj_saveLastXML``
    works), ``sim.qpos`` its standing pose with the pelvis moving 1 cm in x per step, ``current_subtask`` the
    scheduled subtask and ``per_world_fields`` a per-world geom colour.
    """

    def __init__(
        self,
        num_envs: int,
        task: str,
        device: str = "cpu",
        seed: int = 0,
        held_out: bool = False,
        num_actions: int = 69,
        extra_env_dims: int = 0,
    ) -> None:
        super().__init__(num_envs, device=device, seed=seed, num_actions=num_actions)
        import mujoco

        self.task_name, self.plan, self.seed, self.dt = task, PLANS[task], seed, _DT
        self.extra_env_dims = extra_env_dims
        self.trial = torch.arange(num_envs, device=device) + (0 if held_out else TRAIN_TRIAL_OFFSET)
        self.attempt = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.t_in = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.mj_model = mujoco.MjModel.from_xml_string(_humanoid_xml())
        stand = torch.as_tensor(self.mj_model.key_qpos[0], dtype=torch.float32, device=device)
        self.sim = types.SimpleNamespace(
            qpos=stand.repeat(num_envs, 1),
            mocap_pos=torch.zeros(num_envs, 0, 3, device=device),
            mocap_quat=torch.zeros(num_envs, 0, 4, device=device),
        )
        self.current_subtask = torch.zeros(num_envs, dtype=torch.long, device=device)

    def get_observations(self) -> TensorDict:
        obs = super().get_observations()
        if self.extra_env_dims:
            obs["env"] = torch.cat([obs["env"], obs["env"].new_zeros(self.num_envs, T, self.extra_env_dims)], -1)
        return obs

    def per_world_fields(self, w: int) -> dict:
        rgba = self.mj_model.geom_rgba.copy()
        rgba[:, 0] = (w % 4) / 4
        return {"geom_rgba": rgba}

    def step(self, actions: torch.Tensor):
        _, reward, dones, extras = super().step(actions)
        k_plan = len(self.plan)
        self.t_in += 1
        sched = [scheduled_trial(int(t), self.plan) for t in self.trial.tolist()]
        done = torch.tensor([self.t_in[w] >= s["steps"] for w, s in enumerate(sched)], device=self.device)
        f = lambda key, dtype: torch.tensor([s[key] for s in sched], dtype=dtype, device=self.device)  # noqa: E731
        nan = float("nan")
        extras["records"] = {
            "done": done,
            "outcome": f("outcome", torch.float32),
            "success_time": torch.tensor(
                [[nan if t is None else t for t in s["success_time_s"]] for s in sched], device=self.device
            ),
            "fall": f("fall", torch.bool),
            "timeout": f("timeout", torch.bool),
            "total_time": f("total_time_s", torch.float32),
            "layout": f("layout", torch.long),
            "trial": self.trial.clone(),
            "episode": self.attempt.clone(),
        }
        self._reset(done)
        self.sim.qpos[:, 0] = torch.where(done, 0.0, self.sim.qpos[:, 0] + 0.01)
        self.trial = torch.where(done, self.trial + self.num_envs, self.trial)
        self.attempt += done.long()
        self.t_in = torch.where(done, 0, self.t_in)
        steps = f("steps", torch.long)
        self.current_subtask = torch.clamp(self.t_in * k_plan // steps, max=k_plan - 1)
        return self.get_observations(), reward, dones | done.long(), extras


def make_eval_env(cfg, num_envs: int, device: str, seed: int, held_out: bool = False) -> EpisodeFakeEnv:
    """Stand-in for ``alas.envs.make_env`` with the evaluation contract; ``cfg.task.name`` picks the plan,
    ``cfg.fake_num_actions`` / ``cfg.fake_extra_env_dims`` (optional) change the action / observation layout."""
    return EpisodeFakeEnv(
        num_envs,
        str(cfg.task.name),
        device=device,
        seed=seed,
        held_out=held_out,
        num_actions=int(cfg.get("fake_num_actions", 69)),
        extra_env_dims=int(cfg.get("fake_extra_env_dims", 0)),
    )
