"""Sit: rest the pelvis on the target seat.

Success: the pelvis is inside the seat block's footprint and between
``band[0]`` and ``band[1]`` m above the seat surface, held for ``hold_s``.
Reward terms: ``reach`` exp(-10 |p_target - p_pelvis|^2) (target = sit target
raised by ``band`` mid-point), ``approach`` (planar speed towards the target
while far, 1 within 0.5 m).
With ``sim.env_kernels`` the env runs ``alas.envs.kernels.skills.sit_step`` instead; ``step`` is its reference.
"""

from __future__ import annotations

import torch

from alas.envs.tasks import SkillStep, approach, weighted
from alas.envs.tasks.climb import over_top
from alas.envs.tasks.context import SkillContext


def step(ctx: SkillContext, cfg) -> SkillStep:
    seat = ctx.target_pos[:, 2]
    dz = ctx.pelvis[:, 2] - seat
    ok = over_top(ctx, ctx.pelvis, cfg.margin) & (dz >= cfg.band[0]) & (dz <= cfg.band[1])
    hold = torch.where(ok, ctx.tr["hold_sit"] + ctx.dt, torch.zeros_like(dz))
    goal = torch.cat([ctx.target_pos[:, :2], (seat + 0.5 * (cfg.band[0] + cfg.band[1]))[:, None]], -1)
    d = torch.linalg.norm(goal - ctx.pelvis, dim=-1)
    reward, terms = weighted(
        {"reach": torch.exp(-10.0 * d**2), "approach": approach(ctx, ctx.target_pos[:, :2], cfg.approach_speed)},
        dict(cfg.weights),
    )
    return SkillStep(reward, terms, hold >= cfg.hold_s, torch.zeros_like(ok), {"hold_sit": hold})
