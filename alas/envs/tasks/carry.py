"""Carry: walk to the box, lift it with both hands, carry it to the target, put it down.

Grasp: the box is off every support, both hands touch it and its centre rose ``lift`` m above the
height it rested at when the subtask started: latched in the ``grasped`` tracker. Transport succeeds
when, after a grasp, the box rests (on a support, slower than ``rest_speed``) within ``tol`` m (XY) of
the target and it was not pushed there.

The attempt fails (episode or plan ends) when the box is kicked (it travelled more than ``max_kick`` m
(XY) from its start before a grasp), pushed (after the grasp it slid more than ``max_push`` m on a
support without both hands) or dropped (after the grasp it is back on a support without both hands,
farther than ``drop_radius`` m from the target). A carry subtask that ends with a grasp but no
transport scores 0.5 (decided by the plan).

Reward terms, each in [0, 1], phase-gated (see ``docs/design/rewards.md``):
``walk`` exp(-0.5 d^2) pelvis to box and ``approach`` (pelvis speed towards the box): 1 once grasped;
``hands`` exp(-k d^2) of the hands' midpoint to the box centre, only while the pelvis is within
``near_box`` m (XY) of the box; ``lift`` the box's rise over ``lift_target`` while both hands touch it
or it is carried, 1 once grasped near the target; ``carry`` (exp(-0.5 d^2) + exp(-aim_k d^2)) / 2 box to
target (XY), the wide half leading the box there and the sharp half aiming it, and ``progress`` (a
best-so-far ratchet on that distance, 1 for ``carry_speed`` m/s of new ground), only while the box is
carried (grasped, off every support) at least ``carry_height`` m up, ``carry`` also while it is lowered
within 0.5 m of the target; ``place`` (exp(-place_k d^2) + exp(-settle_k d^2)) / 2 of the 3D distance d to the
target (the box centre resting there), once grasped: the wide half pays for bringing the box down from chest
height, the sharp half for the last decimetres onto the target.

With ``sim.env_kernels`` the env runs ``alas.envs.kernels.skills.carry_step`` instead; ``step`` is its reference.
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch

from alas.envs.tasks import SkillStep, approach, ratchet, weighted
from alas.envs.tasks.context import SkillContext


def step(ctx: SkillContext, cfg) -> SkillStep:
    c = ctx.contacts
    zero = torch.zeros_like(ctx.box[:, 0])
    both = c.hand_box.all(-1)
    lifted = ctx.box[:, 2] - ctx.box_start[:, 2]
    grasped = ctx.tr["grasped"] | (both & ~c.box_support & (lifted >= cfg.lift))
    box_speed = torch.linalg.norm(ctx.box_vel, dim=-1)
    loose = grasped & c.box_support & ~both  # back on a support, not held
    pushed = ctx.tr["pushed"] + torch.where(loose, torch.linalg.norm(ctx.box_vel[:, :2], dim=-1) * ctx.dt, zero)
    to_target = torch.linalg.norm(ctx.box[:, :2] - ctx.target_pos[:, :2], dim=-1)
    kicked = ~grasped & (torch.linalg.norm(ctx.box[:, :2] - ctx.box_start[:, :2], dim=-1) > cfg.max_kick)
    dropped = loose & (to_target > cfg.drop_radius)
    fail = kicked | dropped | (pushed >= cfg.max_push)
    resting = c.box_support & (box_speed < cfg.rest_speed)
    success = grasped & resting & (to_target <= cfg.tol) & ~fail

    carried = grasped & ~c.box_support & (lifted >= cfg.carry_height)
    near_target = grasped & (to_target <= 0.5)
    gain, best = ratchet(ctx.tr["carry_best"], to_target, cfg.carry_speed * ctx.dt)
    to_box = torch.linalg.norm(ctx.pelvis[:, :2] - ctx.box[:, :2], dim=-1)
    mid = torch.linalg.norm(ctx.hands.mean(1) - ctx.box, dim=-1)  # hands' midpoint to the box centre
    one = torch.ones_like(zero)
    aimed = 0.5 * torch.exp(-0.5 * to_target**2) + 0.5 * torch.exp(-cfg.aim_k * to_target**2)  # two-scale XY kernel
    d3 = (ctx.box - ctx.target_pos).pow(2).sum(-1)  # (N,) m^2, box centre to its resting spot at the target
    terms = {
        "walk": torch.where(grasped, one, torch.exp(-0.5 * to_box**2)),
        "approach": torch.where(grasped, one, approach(ctx, ctx.box[:, :2], cfg.approach_speed)),
        "hands": torch.where(to_box <= cfg.near_box, torch.exp(-cfg.hands_k * mid**2), zero),
        "lift": torch.where(
            near_target, one, torch.where(both | carried, (lifted / cfg.lift_target).clamp(0, 1), zero)
        ),
        "carry": torch.where(carried | near_target, aimed, zero),
        "progress": torch.where(carried, gain, zero),
        "place": torch.where(grasped, 0.5 * torch.exp(-cfg.place_k * d3) + 0.5 * torch.exp(-cfg.settle_k * d3), zero),
    }
    reward, terms = weighted(terms, dict(cfg.weights))
    trackers = {"grasped": grasped, "pushed": pushed, "carry_best": torch.where(carried, best, ctx.tr["carry_best"])}
    return SkillStep(reward, terms, success, fail, trackers, {"box_to_target": to_target})


def _arm_fk(m: mujoco.MjModel, stand_q: np.ndarray):
    """FK of symmetric arm poses on the humanoid at the origin facing +x (MuJoCo's C engine): ``fk(lower, swing,
    elbow)`` (rad) returns the joint angles (69,), the hand geoms' midpoint relative to the pelvis (3,) m and the gap
    between their inner faces (m). ``lower`` turns both shoulders' x joints, ``swing`` their z joints (forward),
    ``elbow`` bends both elbows."""
    d = mujoco.MjData(m)
    adr = {
        n: m.jnt_qposadr[m.joint(n).id] - 7
        for n in ("L_Shoulder_x", "R_Shoulder_x", "L_Shoulder_z", "R_Shoulder_z", "L_Elbow_z", "R_Elbow_z")
    }
    gl, gr = m.geom("L_Hand_geom").id, m.geom("R_Hand_geom").id
    pelvis_z = m.body("Pelvis").pos[2]

    def fk(lower, swing, elbow):
        q = stand_q.copy()
        q[adr["L_Shoulder_x"]], q[adr["R_Shoulder_x"]] = -lower, lower
        q[adr["L_Elbow_z"]], q[adr["R_Elbow_z"]] = -elbow, elbow
        q[adr["L_Shoulder_z"]], q[adr["R_Shoulder_z"]] = -swing, swing
        d.qpos[:] = 0.0
        d.qpos[2], d.qpos[3] = pelvis_z, 1.0
        d.qpos[7 : 7 + len(q)] = q
        mujoco.mj_kinematics(m, d)
        half_y = [np.abs(d.geom_xmat[g].reshape(3, 3)[1]) @ m.geom_size[g] for g in (gl, gr)]
        gap = (d.geom_xpos[gl, 1] - half_y[0]) - (d.geom_xpos[gr, 1] + half_y[1])
        return q, 0.5 * (d.geom_xpos[gl] + d.geom_xpos[gr]) - np.array([0.0, 0.0, pelvis_z]), gap

    return fk


def holding_poses(m: mujoco.MjModel, stand_q: np.ndarray, widths: np.ndarray, squeeze: float = 0.08):
    """Arm poses that hold boxes of the given widths (y extent, m) in front of the chest, by bisection on FK.

    Both shoulders swing forward by the same angle (with the arms lowered 60 deg and the elbows bent
    30 deg) until the inner faces of the two hand geoms are ``width - squeeze`` apart, so a box placed
    between them is pressed from both sides. ``squeeze`` 0.08 m: with 0.03 a held 3.8 kg box slid out of
    the hands within 1 s of holding the pose; with 0.08 it stays within a few cm of them. Runs once at start-up
    with MuJoCo's C engine on the humanoid at the origin facing +x. Returns joint angles (B, 69) and the box
    centre (the midpoint of the hand geoms) relative to the pelvis in its heading frame (B, 3).
    """
    fk = _arm_fk(m, stand_q)
    lower, elbow = np.deg2rad(60.0), np.deg2rad(30.0)
    poses, centres = [], []
    for w in np.asarray(widths, dtype=np.float64):
        lo, hi = np.deg2rad(20.0), np.deg2rad(110.0)  # the gap shrinks as the swing grows
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if fk(lower, mid, elbow)[2] > w - squeeze else (lo, mid)
        q, centre, _ = fk(lower, 0.5 * (lo + hi), elbow)
        poses.append(q)
        centres.append(centre)
    return np.stack(poses), np.stack(centres)


REACH_RISES = np.round(np.arange(-0.15, 0.501, 0.05), 3)  # m, box centre above the standing root: the reach table


def reaching_poses(
    m: mujoco.MjModel,
    stand_q: np.ndarray,
    sides: np.ndarray,
    rises: np.ndarray = REACH_RISES,
    clearance: float = 0.02,
    torso: float = 0.12,
    tol: float = 0.03,
):
    """Arm poses with the hands just off two opposite faces of a box resting in front of the humanoid: the start of
    a pick-up, one per box (``sides`` (B, 3) m, x the depth in front of the humanoid, y the width between the hands)
    and box centre height ``rises`` (R,) m above the pelvis. Picked from a grid of symmetric poses (shoulders
    lowered 0-90 deg, swung forward 0-110 deg in steps of 2.5 deg, elbows bent 10 / 30 / 60 deg; ``_arm_fk``) as
    the one closest to the hands' midpoint at that height with their inner faces ``width + clearance`` apart;
    usable where both are within ``tol`` m in sum and the box's near face is at least ``torso`` m in front of the
    pelvis. Returns joint angles (B, R, 69), the box centre relative to the pelvis in its heading frame (B, R, 3)
    and usable (B, R) bool."""
    fk = _arm_fk(m, stand_q)
    grid = [
        fk(lo, sw, el)
        for el in np.deg2rad([10.0, 30.0, 60.0])
        for lo in np.deg2rad(np.arange(0.0, 90.01, 2.5))
        for sw in np.deg2rad(np.arange(0.0, 110.01, 2.5))
    ]
    qs = np.stack([g[0] for g in grid])  # (P, 69)
    centre = np.stack([g[1] for g in grid])  # (P, 3)
    gap = np.array([g[2] for g in grid])  # (P,)
    sides, rises = np.asarray(sides, dtype=np.float64), np.asarray(rises, dtype=np.float64)
    err = np.abs(centre[None, None, :, 2] - rises[None, :, None]) + np.abs(
        gap[None, None] - (sides[:, 1, None, None] + clearance)
    )  # (B, R, P)
    fits = centre[None, None, :, 0] - sides[:, 0, None, None] / 2 >= torso  # (B, 1, P) the box clears the trunk
    err = np.where(fits, err, np.inf)
    best = err.argmin(-1)  # (B, R)
    usable = np.take_along_axis(err, best[..., None], -1)[..., 0] <= tol
    out = centre[best].copy()
    out[..., 2] = rises[None]  # the table's height: the box stands there
    return qs[best], out, usable
