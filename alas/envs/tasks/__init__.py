"""The four skills. Each module has ``step(ctx, cfg) -> SkillStep``: dense reward in [0, 1], its
terms, and the success and failure tests of this step, from a ``SkillContext`` (context.py). Trackers
that a skill owns (``follow_ok``, ``grasped``/``pushed``, ``hold_climb``, ``hold_sit``) are reset by the
env when a subtask starts; reset sampling lives in the layouts and the env.

Every skill of the task's plan is evaluated for every world (batched); the env keeps
the one that is active in each world. Thresholds and weights come from ``cfg.task.skills.<name>``.
"""

from dataclasses import dataclass, field

import torch

SKILLS = ("follow", "carry", "climb", "sit")
SKILL_ID = {s: i for i, s in enumerate(SKILLS)}


@dataclass
class SkillStep:
    reward: torch.Tensor  # (N,) in [0, 1]
    terms: dict  # name -> (N,) weighted reward terms (sum = reward)
    success: torch.Tensor  # (N,) bool: the skill's success test holds this step
    fail: torch.Tensor  # (N,) bool: the skill failed (terminal)
    metrics: dict = field(default_factory=dict)  # name -> (N,) diagnostics the env logs (not rewards)


def weighted(terms: dict, weights: dict) -> tuple[torch.Tensor, dict]:
    """Sum of ``weights[k] * terms[k]`` normalised by the weight total, and the weighted terms."""
    total = sum(weights.values())
    out = {k: weights[k] / total * v for k, v in terms.items()}
    return sum(out.values()), out


def approach(ctx, goal_xy: torch.Tensor, speed: float) -> torch.Tensor:
    """(N,) planar approach-speed kernel: ``exp(-2 (speed - v)^2)`` for the pelvis speed ``v`` (m/s) towards
    ``goal_xy`` (N, 2) (world frame) while below ``speed``, 1 at or above it and within 0.5 m of the goal."""
    to = goal_xy - ctx.pelvis[:, :2]
    dist = torch.linalg.norm(to, dim=-1)
    v_to = (ctx.pelvis_vel[:, :2] * to).sum(-1) / dist.clamp_min(1e-6)
    return torch.where(dist < 0.5, torch.ones_like(dist), torch.exp(-2.0 * (speed - v_to).clamp_min(0) ** 2))
