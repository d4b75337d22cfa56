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
``mirror_obs`` / ``mirror_actions`` reflect y -> -y.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from rsl_rl.env import VecEnv

T = 3  # history frames
_DT = 0.1


class FakeEnv(VecEnv):
    def __init__(self, num_envs: int, device: str = "cpu", seed: int = 0, num_actions: int = 69,
                 max_episode_length: int = 40) -> None:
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
        return TensorDict({"self": self.hist_self.clone(), "env": self.hist_env.clone(), "critic": critic},
                          batch_size=[self.num_envs], device=self.device)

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

    # -- exact resume
    def state_dict(self) -> dict:
        return {"gen": self.gen.get_state(), "pos": self.pos.clone(), "vel": self.vel.clone(),
                "target": self.target.clone(), "hist_self": self.hist_self.clone(), "hist_env": self.hist_env.clone()}

    def load_state_dict(self, s: dict) -> None:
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


def make_env(cfg, num_envs: int, device: str, seed: int) -> FakeEnv:
    """Stand-in for ``alas.envs.make_env``."""
    return FakeEnv(num_envs, device=device, seed=seed)
