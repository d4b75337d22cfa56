"""A trained teacher bootstraps the policy: kickstarting (Schmitt et al. 2018) or distillation, then PPO alone.

``algo.teacher`` (``cfg/algo/ppo.yaml``) names inference exports (``policy_inference.pt`` of any model, e.g. the
MLP skill experts) that read this run's observations: ``path`` one teacher for every observation, ``skills.<skill>``
one per skill (null: none) for the rows whose current skill (the ``skill`` one-hot of the newest ``env``
frame) is that skill, e.g. an LH plan learning from its skills' experts; ``path`` then covers the other skills, and
without it their rows imitate nothing. The imitation term of a PPO mini-batch is

    L_teacher = w_u * mean_{covered rows, action dims} (mu(o) - a_T(o))^2

where mu is the policy's mean action, a_T the row's teacher's deterministic action on the same (un-augmented)
observations, and u the run's PPO update count (from 0; a resumed run continues it). ``mode``:

- ``kickstart``: L_teacher is added to PPO's loss with w_u = ``weight`` x max(0, 1 - u / ``iterations``).
- ``distill``: for u < ``iterations`` the update is a DAgger step, the update of rsl_rl's ``Distillation`` (the
  rollouts are the student's own stochastic actions, the loss the MSE of its mean action to the teacher's) with
  w_u = ``weight``, run inside this PPO update rather than by that class: rsl_rl's ``Distillation`` has no critic,
  and here PPO's value loss trains alongside so that the critic has learnt the student's returns when PPO takes
  over. No surrogate, no entropy bonus, and the learning rate stays put (the KL-adaptive schedule resumes with
  PPO).

After ``iterations`` updates the term is gone and the update is PPO's alone. The bootstrap lives in the algorithm,
so every model (MLP, TokenHSI-style, ALAS and its ablations) can get the same one; ALAS's ``stages.policy_init:
distill`` starts the count at stage 2 (:mod:`alas.algos.stages`).
"""

from __future__ import annotations

import os

import torch
import torch.nn as nn
from tensordict import TensorDict

from alas.envs.observations import env_fields, field_slices
from alas.envs.tasks import SKILL_ID

MODES = ("kickstart", "distill")
SKILL_COLUMNS = field_slices(env_fields(1, 1))["skill"]  # the one-hot's columns of an env frame (it comes first)


def _load(key: str, path: str, obs: TensorDict, num_actions: int, device: str) -> nn.Module:
    """The export at ``path`` (config key ``key``), checked to read ``obs``'s groups and shapes and to output
    ``num_actions``, frozen."""
    from alas.algos.export import load_inference

    if not os.path.isfile(path):
        raise FileNotFoundError(f"{key}={path}: no such file (expected an inference export)")
    blob = torch.load(path, map_location="cpu", weights_only=False)
    c = blob.get("constructor", {}) if isinstance(blob, dict) else {}
    groups = c.get("obs_groups", {}).get("actor", [])
    wrong = {
        g: (c["obs_shapes"][g], list(obs[g].shape[1:]) if g in obs.keys() else None)
        for g in groups
        if g not in obs.keys() or list(obs[g].shape[1:]) != c["obs_shapes"][g]
    }
    if wrong or c.get("output_dim") != num_actions:
        raise ValueError(
            f"{key}={path}: the teacher reads {groups} with shapes {c.get('obs_shapes')} and outputs "
            f"{c.get('output_dim')} actions; this run has {num_actions} actions and differs in {wrong}"
        )
    policy = load_inference(path, device)
    for p in policy.parameters():
        p.requires_grad_(False)
    return policy


class Teacher:
    """Frozen exported policies and the weight schedule of their imitation term (module docstring)."""

    def __init__(
        self,
        path: str | None,
        weight: float,
        iterations: int,
        obs: TensorDict,
        num_actions: int,
        device: str,
        skills: dict[str, str] | None = None,
        mode: str = "kickstart",
    ):
        """``obs``: one step of this run's observations (N, ...) per group, to check the teachers read them."""
        if mode not in MODES:
            raise ValueError(f"algo.teacher.mode={mode!r}: expected one of {', '.join(MODES)}")
        skills = {k: v for k, v in (skills or {}).items() if v is not None}
        if path is None and not skills:
            raise ValueError("algo.teacher: give a path or at least one skills.<name> export")
        if weight < 0 or iterations < 0:
            raise ValueError(f"algo.teacher.weight and .iterations must be >= 0, got {weight} and {iterations}")
        unknown = sorted(set(skills) - set(SKILL_ID))
        if unknown:
            raise ValueError(f"algo.teacher.skills: {unknown} are not skills ({sorted(SKILL_ID)})")
        if skills and "env" not in obs.keys():
            raise ValueError("algo.teacher.skills needs the env observation group (its skill one-hot)")
        self.default = None if path is None else _load("algo.teacher.path", path, obs, num_actions, device)
        self.per_skill = {
            SKILL_ID[name]: _load(f"algo.teacher.skills.{name}", p, obs, num_actions, device)
            for name, p in skills.items()
        }
        self.weight, self.iterations, self.mode = float(weight), int(iterations), mode
        self.updates = 0  # updates counted so far (while active)
        self.active = True  # False: no term and no count (ALAS's stage 1 under stages.policy_init=distill)

    def weight_now(self) -> float:
        """w_u of the current update (module docstring); 0 while inactive and from update ``iterations`` on."""
        if not self.active or self.updates >= self.iterations:
            return 0.0
        if self.mode == "distill":
            return self.weight
        return self.weight * (1.0 - self.updates / self.iterations)

    def distilling(self) -> bool:
        """Whether the current update is a distillation update (``mode=distill``, active, u < ``iterations``)."""
        return self.mode == "distill" and self.active and self.updates < self.iterations

    @torch.no_grad()
    def targets(self, obs: TensorDict) -> tuple[torch.Tensor | None, torch.Tensor]:
        """The teachers' actions (B, A) on ``obs`` (B) and which rows have a teacher (B,) bool (all, with a
        ``path`` teacher)."""
        n = obs.batch_size[0]
        target = None if self.default is None else self.default(obs).float()
        covered = torch.full((n,), self.default is not None, dtype=torch.bool, device=obs.device)
        if self.per_skill:
            skill = obs["env"][:, -1, SKILL_COLUMNS].argmax(-1)  # (B,) the newest frame's skill
            for sid, policy in self.per_skill.items():
                rows = skill == sid
                action = policy(obs).float()
                target = action if target is None else torch.where(rows[:, None], action, target)
                covered |= rows
        return target, covered

    def loss(self, obs: TensorDict, mean_actions: torch.Tensor) -> torch.Tensor:
        """Unweighted mean squared distance of ``mean_actions`` (B, A) from the teachers' actions on ``obs``, over
        the rows that have a teacher (0 when none has)."""
        target, covered = self.targets(obs)
        sq = (mean_actions.float() - target).pow(2) * covered[:, None]
        return sq.sum() / (covered.sum() * mean_actions.shape[-1]).clamp_min(1)
