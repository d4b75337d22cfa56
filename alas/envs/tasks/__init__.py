"""The four skills. Each module has ``step(ctx, cfg) -> SkillStep``: dense reward in [0, 1], its
terms, the success and failure tests of this step and the new values of the trackers it owns, from a
``SkillContext`` (context.py) that it only reads. Trackers (``TRACKERS``) are per-world state that
lives for one subtask: the env resets them to their start value when a subtask starts and stores what
the skill returns; start states are sampled in ``alas.envs.resets`` and ``alas.envs.layouts``.

Every skill of the task's plan is evaluated for every world (batched); the env keeps
the one that is active in each world. Thresholds and weights come from ``cfg.task.skills.<name>``.
"""

from dataclasses import dataclass, field

import torch

SKILLS = ("follow", "carry", "climb", "sit")
SKILL_ID = {s: i for i, s in enumerate(SKILLS)}

# tracker -> value when a subtask starts; (N,) each, owned (returned) by one skill
TRACKERS = {
    "follow_ok": True,  # never left the Follow tube
    "grasped": False,  # the box was held clear of its support (latched; a held start begins True)
    "pushed": 0.0,  # m the box slid on a support without both hands after the grasp
    "carry_best": float("inf"),  # m, closest box-to-target XY distance reached while carrying (ratchet)
    "hold_climb": 0.0,  # s the climb success test has held
    "climb_best": float("inf"),  # m, closest pelvis-to-climb-goal distance reached (ratchet)
    "hold_sit": 0.0,  # s the sit success test has held
}


@dataclass
class SkillStep:
    reward: torch.Tensor  # (N,) in [0, 1]
    terms: dict  # name -> (N,) weighted reward terms (sum = reward)
    success: torch.Tensor  # (N,) bool: the skill's success test holds this step
    fail: torch.Tensor  # (N,) bool: the skill failed (terminal)
    trackers: dict = field(default_factory=dict)  # name -> (N,) new value of each tracker this skill owns
    metrics: dict = field(default_factory=dict)  # name -> (N,) diagnostics the env logs (not rewards)


def weighted(terms: dict, weights: dict) -> tuple[torch.Tensor, dict]:
    """Sum of ``weights[k] * terms[k]`` normalised by the weight total, and the weighted terms."""
    total = sum(weights.values())
    out = {k: weights[k] / total * v for k, v in terms.items()}
    return sum(out.values()), out


def approach(ctx, goal_xy: torch.Tensor, speed: float) -> torch.Tensor:
    """(N,) planar approach-speed kernel: ``exp(-2 (speed - v)^2)`` for the pelvis speed ``v`` (m/s) towards
    ``goal_xy`` (N, 2) (world frame) while below ``speed``, 1 at or above it and within 0.5 m of the goal. The
    reference of ``alas.envs.kernels.skills.approach``."""
    to = goal_xy - ctx.pelvis[:, :2]
    dist = torch.linalg.norm(to, dim=-1)
    v_to = (ctx.pelvis_vel[:, :2] * to).sum(-1) / dist.clamp_min(1e-6)
    return torch.where(dist < 0.5, torch.ones_like(dist), torch.exp(-2.0 * (speed - v_to).clamp_min(0) ** 2))


def ratchet(best: torch.Tensor, d: torch.Tensor, step: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Best-so-far progress: ``(reward, new_best)`` for distance ``d`` (N,) against the closest distance reached
    so far ``best`` (N,; inf before the first step). The reward is the new ground gained, ``best - d`` clamped to
    [0, ``step``] and divided by ``step`` (m per control step that earns 1), so pacing back and forth earns nothing.
    The reference of ``alas.envs.kernels.skills.ratchet``.
    """
    prev = torch.where(torch.isinf(best), d, best)
    return ((prev - d) / step).clamp(0.0, 1.0), torch.minimum(prev, d)
