"""Climb: get both feet on top of the target object and stand up there.

Success (the paper's "pelvis at or above the target elevation on the target object"): the pelvis and both feet
(ankle bodies) are over the top block's footprint, at least one foot (ankle or toe) touches the target slot, and
the pelvis is at or above top + ``height_frac`` x standing pelvis height, held for ``hold_s``. One foot on the top
is enough: standing there includes shifting weight or stepping in place, and a jump (no foot on it) resets the hold.
Failure (with ``crawl_fails``): any body other than the feet touches the target (hands, knees, shins, pelvis): a
crawl onto the top ends the attempt instead of earning most of the reward.

Reward terms (TokenHSI's three, plus ``stand`` and ``progress``; ``docs/design/rewards.md``):
``approach`` (planar pelvis speed towards the target, 1 within 0.5 m); ``reach`` exp(-10 d^2) of the
pelvis to the goal at the target's XY and top + standing pelvis height; ``feet`` exp(-50 (mean foot z -
top)^2), only while both feet are over the top's footprint; ``stand`` the pelvis height above the top as
a fraction of the standing pelvis height, only with the pelvis over the top; ``progress`` a best-so-far
ratchet on the pelvis-to-goal distance (1 for ``progress_speed`` m/s of new ground). ``feet`` and
``stand`` pay only while nothing but the feet touches the target.
With ``sim.env_kernels`` the env runs ``alas.envs.kernels.skills.climb_step`` instead; ``step`` is its reference.
"""

from __future__ import annotations

import torch

from alas.envs.tasks import SkillStep, approach, ratchet, weighted
from alas.envs.tasks.context import SkillContext

SOLE_OFFSET = 0.08  # m, the ankle bodies sit this far above the sole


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
    foot_on = ctx.contacts.foot_slot[idx, :, slot].any(-1)  # (N,) a foot touches the target
    only_feet = ~ctx.contacts.nonfoot_slot[idx, slot]  # (N,) nothing but the feet touches the target
    high = ctx.pelvis[:, 2] >= top + cfg.height_frac * ctx.standing_pelvis_height
    over = over_top(ctx, ctx.pelvis)
    feet_over = over_top(ctx, ctx.feet[:, 0]) & over_top(ctx, ctx.feet[:, 1])
    ok = foot_on & feet_over & over & high
    hold = torch.where(ok, ctx.tr["hold_climb"] + ctx.dt, torch.zeros_like(top))
    goal = torch.cat([ctx.target_pos[:, :2], (top + ctx.standing_pelvis_height)[:, None]], -1)
    d = torch.linalg.norm(goal - ctx.pelvis, dim=-1)
    gain, best = ratchet(ctx.tr["climb_best"], d, cfg.progress_speed * ctx.dt)
    foot_z = ctx.feet[:, :, 2].mean(-1) - SOLE_OFFSET
    up = ((ctx.pelvis[:, 2] - top) / ctx.standing_pelvis_height).clamp(0.0, 1.0)
    zero = torch.zeros_like(up)
    reward, terms = weighted(
        {
            "approach": approach(ctx, ctx.target_pos[:, :2], cfg.approach_speed),
            "reach": torch.exp(-10.0 * d**2),
            "feet": torch.where(only_feet & feet_over, torch.exp(-50.0 * (foot_z - top) ** 2), zero),
            "stand": torch.where(over & only_feet, up, zero),
            "progress": gain,
        },
        dict(cfg.weights),
    )
    fail = ~only_feet if cfg.crawl_fails else torch.zeros_like(ok)
    return SkillStep(reward, terms, hold >= cfg.hold_s, fail, {"hold_climb": hold, "climb_best": best})
