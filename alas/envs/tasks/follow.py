"""Follow: track a time-indexed path with the pelvis.

Success: the pelvis stayed within ``tube`` m (XY) of the path's time-indexed
target for the whole segment and is within ``tube`` of the end once the path's
duration has elapsed (the subtask's time limit is duration + ``slack_s``).
Failure: deviation above ``max_dev`` m (early termination).
Metric ``tracking_error``: that XY distance (m).
Reward: ``pos`` exp(-k_pos |d|^2) on the XY error to the target point, ``vel``
exp(-k_vel |v - v_path|^2) on the planar velocity error.
With ``sim.env_kernels`` the env runs ``alas.envs.kernels.skills.follow_step`` instead; ``step`` is its reference.
"""

from __future__ import annotations

import torch

from alas.envs.tasks import SkillStep, weighted
from alas.envs.tasks.context import SkillContext, path_at


def step(ctx: SkillContext, cfg) -> SkillStep:
    t = torch.stack([ctx.sub_t, ctx.sub_t + ctx.dt, ctx.path_duration], 1)  # (N, 3): now, next step, end
    pts = path_at(ctx.path, t, ctx.path_dt)  # (N, 3, 2), one gather
    d = torch.linalg.norm(ctx.pelvis[:, :2] - pts[:, 0], dim=-1)
    ok = ctx.tr["follow_ok"] & (d <= cfg.tube)
    v_path = (pts[:, 1] - pts[:, 0]) / ctx.dt
    dv = torch.linalg.norm(ctx.pelvis_vel[:, :2] - v_path, dim=-1)
    reward, terms = weighted(
        {"pos": torch.exp(-cfg.k_pos * d**2), "vel": torch.exp(-cfg.k_vel * dv**2)},
        {"pos": cfg.w_pos, "vel": cfg.w_vel},
    )
    at_end = torch.linalg.norm(ctx.pelvis[:, :2] - pts[:, 2], dim=-1) <= cfg.tube
    success = ok & (ctx.sub_t >= ctx.path_duration) & at_end
    return SkillStep(reward, terms, success, d > cfg.max_dev, {"follow_ok": ok}, {"tracking_error": d})


def observe(path: torch.Tensor, sub_t: torch.Tensor, path_dt: float, offsets: torch.Tensor) -> torch.Tensor:
    """(N, W, 2) world XY of the path ``offsets`` (W,) s ahead of ``sub_t`` (N,) on ``path`` (N, P, 2)."""
    return path_at(path, sub_t[:, None] + offsets, path_dt)
