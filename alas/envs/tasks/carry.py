"""Carry: walk to the box, lift it with both hands, carry it to the target, put it down.

Grasp: the box is off every support, both hands touch it and its centre rose
``lift`` m above its start: latched in ``ctx.grasped``. Transport succeeds when,
after a grasp, the box rests (on a support, slower than ``rest_speed``) within
``tol`` m (XY) of the target and it was not pushed: its travel while resting on
a support after the grasp (``ctx.pushed``) stays below ``max_push``. A carry
subtask that ends with a grasp but no transport scores 0.5 (decided by the env).
Reward terms: ``walk`` (pelvis to box), ``hands`` (hands to the box's sides),
``lift`` (box height gain, only while both hands touch it), ``carry`` (box to
target, only after the grasp), ``place`` (box near the target and resting).
"""

from __future__ import annotations

import torch

from alas.envs.tasks import SkillStep, weighted
from alas.envs.tasks.context import SkillContext


def step(ctx: SkillContext, cfg) -> SkillStep:
    c = ctx.contacts
    both = c.hand_box.all(-1)
    lifted = ctx.box[:, 2] - ctx.box_start_z
    held = both & ~c.box_support & (lifted >= cfg.lift)
    ctx.grasped |= held
    resting = c.box_support & (torch.linalg.norm(ctx.box_vel, dim=-1) < cfg.rest_speed)
    ctx.pushed += torch.where(ctx.grasped & c.box_support & ~both,
                              torch.linalg.norm(ctx.box_vel[:, :2], dim=-1) * ctx.dt, torch.zeros_like(lifted))
    to_target = torch.linalg.norm(ctx.box[:, :2] - ctx.target_pos[:, :2], dim=-1)
    success = ctx.grasped & resting & (to_target <= cfg.tol) & (ctx.pushed < cfg.max_push)
    to_box = torch.linalg.norm(ctx.pelvis[:, :2] - ctx.box[:, :2], dim=-1)
    hand_d = torch.linalg.norm(ctx.hands - ctx.box[:, None], dim=-1) - ctx.box_half[:, None, 1]
    terms = {
        "walk": torch.where(ctx.grasped, torch.ones_like(to_box), torch.exp(-0.5 * to_box ** 2)),
        "hands": torch.exp(-5.0 * hand_d.clamp_min(0).pow(2).mean(-1)),
        "lift": torch.where(both | ctx.grasped, (lifted / cfg.lift_target).clamp(0, 1), torch.zeros_like(lifted)),
        "carry": torch.where(ctx.grasped, torch.exp(-0.5 * to_target ** 2), torch.zeros_like(lifted)),
        "place": torch.where(ctx.grasped & c.box_support, torch.exp(-10.0 * to_target ** 2), torch.zeros_like(lifted)),
    }
    reward, terms = weighted(terms, dict(cfg.weights))
    fail = ctx.pushed >= cfg.max_push
    return SkillStep(reward, terms, success, fail)
