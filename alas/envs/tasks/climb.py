"""Climb: get both feet on top of the target object and stand up there.

Success: both feet (ankle or toe) touch the target slot, the pelvis is over its
top block's footprint and at or above top + ``height_frac`` x standing pelvis
height, held for ``hold_s``. Reward terms (TokenHSI's climb reward):
``approach`` (planar pelvis speed towards the climb target, 1 within 0.5 m),
``reach`` exp(-10 |p_goal - p_pelvis|^2) with the goal at the target's XY and
top + standing pelvis height, ``feet`` exp(-50 (mean foot z - top)^2); and ``stand``, the pelvis
height above the top as a fraction of the standing pelvis height (clamped to [0, 1]), paid only while
the pelvis is over the top's footprint: once up, standing up pays. ``feet`` and ``stand`` pay only while
nothing but the feet touches the target (not while kneeling, crawling or sitting on it). Without ``stand``
the MLP crawled onto 0.1-0.2 m platforms on hands and knees and stayed there (pelvis 0.22-0.32 m above
the top, where ``reach`` paid 0.01 and ``feet`` 0.91 on average). With ``stand`` (session 33) it still
did: hands on the top, shins almost flat on it and the ankles 3-12 cm above it, so ``feet`` paid 0.88-1.0;
the pose earned 0.46 of 1 (0.16 with nothing but the feet allowed on the target).
"""

from __future__ import annotations

import torch

from alas.envs.tasks import SkillStep, approach, weighted
from alas.envs.tasks.context import SkillContext


def over_top(ctx: SkillContext, p: torch.Tensor, margin: float = 0.0) -> torch.Tensor:
    """(N,) point ``p`` (N, 3) is inside the target's top block footprint (shrunk by ``margin``)."""
    rel = ctx.slot_frame(p)
    dims = ctx.target_dims()
    return (rel[:, 0].abs() <= dims[:, 0] / 2 - margin) & (rel[:, 1].abs() <= dims[:, 1] / 2 - margin)


def step(ctx: SkillContext, cfg) -> SkillStep:
    n = ctx.pelvis.shape[0]
    idx = torch.arange(n, device=ctx.pelvis.device)
    top = ctx.target_pos[:, 2]
    slot = ctx.target_slot.clamp_min(0)
    feet_on = ctx.contacts.foot_slot[idx, :, slot].all(-1)
    only_feet = ~ctx.contacts.nonfoot_slot[idx, slot]  # (N,) nothing but the feet touches the target
    high = ctx.pelvis[:, 2] >= top + cfg.height_frac * ctx.standing_pelvis_height
    over = over_top(ctx, ctx.pelvis)
    ok = feet_on & over & high
    ctx.hold_climb = torch.where(ok, ctx.hold_climb + ctx.dt, torch.zeros_like(ctx.hold_climb))
    goal = torch.cat([ctx.target_pos[:, :2], (top + ctx.standing_pelvis_height)[:, None]], -1)
    d = torch.linalg.norm(goal - ctx.pelvis, dim=-1)
    foot_z = ctx.feet[:, :, 2].mean(-1) - 0.08  # ankle bodies sit ~8 cm above the sole
    up = ((ctx.pelvis[:, 2] - top) / ctx.standing_pelvis_height).clamp(0.0, 1.0)
    zero = torch.zeros_like(up)
    reward, terms = weighted({"approach": approach(ctx, ctx.target_pos[:, :2], cfg.approach_speed),
                              "reach": torch.exp(-10.0 * d ** 2),
                              "feet": torch.where(only_feet, torch.exp(-50.0 * (foot_z - top) ** 2), zero),
                              "stand": torch.where(over & only_feet, up, zero)},
                             dict(cfg.weights))
    return SkillStep(reward, terms, ctx.hold_climb >= cfg.hold_s, torch.zeros_like(ok))
