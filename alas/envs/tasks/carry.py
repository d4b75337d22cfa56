"""Carry: walk to the box, lift it with both hands, carry it to the target, put it down.

Grasp: the box is off every support, both hands touch it and its centre rose
``lift`` m above its start: latched in ``ctx.grasped``. Transport succeeds when,
after a grasp, the box rests (on a support, slower than ``rest_speed``) within
``tol`` m (XY) of the target and it was not pushed: its travel while resting on
a support after the grasp (``ctx.pushed``) stays below ``max_push``. A carry
subtask that ends with a grasp but no transport scores 0.5 (decided by the env).
Reward terms: ``walk`` (pelvis to box) and ``approach`` (pelvis speed towards the box), both 1 while the
box is carried (grasped and off every support); ``hands`` (hands to the box's sides); ``lift`` (box
height gain, only while both hands touch it or after the grasp); ``carry`` (box to target, only while
carried); ``place`` (box near the target, after the grasp, on a support). "While carried", not "once
grasped": with the latch, the session-32 MLP dropped the box in every start that began with it in the
hands and stood still, and walk, approach and carry kept paying for the rest of the episode.
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch

from alas.envs.tasks import SkillStep, approach, weighted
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
    carried = ctx.grasped & ~c.box_support
    to_box = torch.linalg.norm(ctx.pelvis[:, :2] - ctx.box[:, :2], dim=-1)
    hand_d = torch.linalg.norm(ctx.hands - ctx.box[:, None], dim=-1) - ctx.box_half[:, None, 1]
    terms = {
        "walk": torch.where(carried, torch.ones_like(to_box), torch.exp(-0.5 * to_box ** 2)),
        "approach": torch.where(carried, torch.ones_like(to_box), approach(ctx, ctx.box[:, :2], cfg.approach_speed)),
        "hands": torch.exp(-cfg.hands_k * hand_d.clamp_min(0).pow(2).mean(-1)),
        "lift": torch.where(both | ctx.grasped, (lifted / cfg.lift_target).clamp(0, 1), torch.zeros_like(lifted)),
        "carry": torch.where(carried, torch.exp(-0.5 * to_target ** 2), torch.zeros_like(lifted)),
        "place": torch.where(ctx.grasped & c.box_support, torch.exp(-10.0 * to_target ** 2), torch.zeros_like(lifted)),
    }
    reward, terms = weighted(terms, dict(cfg.weights))
    fail = ctx.pushed >= cfg.max_push
    return SkillStep(reward, terms, success, fail)


def holding_poses(m: mujoco.MjModel, stand_q: np.ndarray, widths: np.ndarray, squeeze: float = 0.08):
    """Arm poses that hold boxes of the given widths (y extent, m) in front of the chest, by bisection on FK.

    Both shoulders swing forward by the same angle (with the arms lowered 60 deg and the elbows bent
    30 deg) until the inner faces of the two hand geoms are ``width - squeeze`` apart, so a box placed
    between them is pressed from both sides. ``squeeze`` 0.08 m: with 0.03 a held 3.8 kg box slid out of
    the hands within 1 s of holding the pose; with 0.08 it stays within a few cm of them. Runs once at start-up with MuJoCo's C engine on the
    humanoid at the origin facing +x. Returns joint angles (B, 69) and the box centre (the midpoint of
    the hand geoms) relative to the pelvis in its heading frame (B, 3).
    """
    d = mujoco.MjData(m)
    adr = {n: m.jnt_qposadr[m.joint(n).id] - 7 for n in ("L_Shoulder_x", "R_Shoulder_x", "L_Shoulder_z",
                                                          "R_Shoulder_z", "L_Elbow_z", "R_Elbow_z")}
    gl, gr = m.geom("L_Hand_geom").id, m.geom("R_Hand_geom").id
    pelvis_z = m.body("Pelvis").pos[2]

    def fk(swing):
        q = stand_q.copy()
        q[adr["L_Shoulder_x"]], q[adr["R_Shoulder_x"]] = -np.deg2rad(60), np.deg2rad(60)
        q[adr["L_Elbow_z"]], q[adr["R_Elbow_z"]] = -np.deg2rad(30), np.deg2rad(30)
        q[adr["L_Shoulder_z"]], q[adr["R_Shoulder_z"]] = -swing, swing
        d.qpos[:] = 0.0
        d.qpos[2], d.qpos[3] = pelvis_z, 1.0
        d.qpos[7:7 + len(q)] = q
        mujoco.mj_kinematics(m, d)
        half_y = [np.abs(d.geom_xmat[g].reshape(3, 3)[1]) @ m.geom_size[g] for g in (gl, gr)]
        gap = (d.geom_xpos[gl, 1] - half_y[0]) - (d.geom_xpos[gr, 1] + half_y[1])
        return q, gap, 0.5 * (d.geom_xpos[gl] + d.geom_xpos[gr])

    poses, centres = [], []
    for w in np.asarray(widths, dtype=np.float64):
        lo, hi = np.deg2rad(20.0), np.deg2rad(110.0)  # the gap shrinks as the swing grows
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if fk(mid)[1] > w - squeeze else (lo, mid)
        q, _, centre = fk(0.5 * (lo + hi))
        poses.append(q)
        centres.append(centre - np.array([0.0, 0.0, pelvis_z]))
    return np.stack(poses), np.stack(centres)
