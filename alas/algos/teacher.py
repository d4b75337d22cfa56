"""Kickstarting: the policy imitates a trained teacher's actions while PPO starts (Schmitt et al. 2018).

``algo.teacher.path`` (``cfg/algo/ppo.yaml``) names an inference export (``policy_inference.pt`` of any model; e.g.
an MLP skill expert) that reads this run's observations. Every PPO mini-batch then adds

    L_teacher = w_u * mean_{batch, action dims} (mu(o) - a_T(o))^2

where mu is the policy's mean action, a_T the teacher's deterministic action on the same (un-augmented)
observations, and w_u = ``weight`` x max(0, 1 - u / ``iterations``) at the run's u-th PPO update (u from 0; a
resumed run continues its count). After ``iterations`` updates the term is gone and the update is PPO's alone. The
bootstrap lives in the algorithm, so every model (MLP, TokenHSI-style, ALAS and its ablations) can get the same one.
"""

from __future__ import annotations

import os

import torch
import torch.nn as nn
from tensordict import TensorDict


class Teacher:
    """A frozen exported policy and the weight schedule of its imitation term (module docstring)."""

    def __init__(self, path: str, weight: float, iterations: int, obs: TensorDict, num_actions: int, device: str):
        """``obs``: one step of this run's observations (N, ...) per group, to check the teacher reads them."""
        from alas.algos.export import load_inference

        if not os.path.isfile(path):
            raise FileNotFoundError(f"algo.teacher.path={path}: no such file (expected an inference export)")
        if weight < 0 or iterations < 0:
            raise ValueError(f"algo.teacher.weight and .iterations must be >= 0, got {weight} and {iterations}")
        blob = torch.load(path, map_location="cpu", weights_only=False)
        c = blob.get("constructor", {}) if isinstance(blob, dict) else {}
        groups = c.get("obs_groups", {}).get("actor", [])
        wrong = {
            g: (c["obs_shapes"][g], list(obs[g].shape[1:]))
            for g in groups
            if g not in obs.keys() or list(obs[g].shape[1:]) != c["obs_shapes"][g]
        }
        if wrong or c.get("output_dim") != num_actions:
            raise ValueError(
                f"algo.teacher.path={path}: the teacher reads {groups} with shapes {c.get('obs_shapes')} and outputs "
                f"{c.get('output_dim')} actions; this run has {num_actions} actions and differs in {wrong}"
            )
        self.policy: nn.Module = load_inference(path, device)
        for p in self.policy.parameters():
            p.requires_grad_(False)
        self.path, self.weight, self.iterations = path, float(weight), int(iterations)
        self.updates = 0  # PPO updates done in this run so far

    def weight_now(self) -> float:
        """w_u of the current update (module docstring)."""
        if self.iterations == 0:
            return 0.0
        return self.weight * max(0.0, 1.0 - self.updates / self.iterations)

    def loss(self, obs: TensorDict, mean_actions: torch.Tensor) -> torch.Tensor:
        """Unweighted mean squared distance of ``mean_actions`` (B, A) from the teacher's actions on ``obs`` (B)."""
        with torch.no_grad():
            target = self.policy(obs)
        return (mean_actions.float() - target.float()).pow(2).mean()
