"""The observation windows in one Warp kernel: the counterpart of ``alas.envs.obs_builder.ObsBuilder`` with
``alas.envs.observations.History`` (torch, the reference), same fields, frames and units (``observations``' tables).

One thread per (world, item). An *item* is one scalar of a field, or one 2- or 3-vector that the heading rotation
turns as a whole; ``item_table`` lists them for the field tables (``SELF_RAW_FIELDS`` / ``SELF_FIELDS``,
``env_raw_fields`` / ``env_fields``, ``critic_fields``). A thread computes its item of the current raw frame (world
orientation, relative to the pelvis), shifts that item's column of the (N, T, D) raw window one frame back (all T
frames take the current one where the world refills), and writes its T entries of the output window turned into the
current heading frame (yaw of the pelvis x axis). Critic items are the current frame only: 7 values, 8 with
``task.obs.plan_progress`` (k / K, the current subtask's index clamped to K - 1 over the plan length).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from alas.envs.kernels.height import surface_above_pelvis
from alas.envs.kernels.rotations import heading, quat_axis_x, quat_axis_y, quat_rotate
from alas.envs.kernels.skills import path_at
from alas.envs.observations import SELF_FIELDS, SELF_RAW_FIELDS, env_fields, env_raw_fields, field_slices

# item kinds (the arg column: joint, body, skill, grid cell, component, waypoint or hand index)
ROOT_HEIGHT, JOINT_POS, JOINT_VEL, ROOT_ROT_X, ROOT_ROT_Y, ROOT_LINVEL, ROOT_ANGVEL, BODY_POS = range(8)
SKILL, HEIGHT, OBJECT_SIZE, WAYPOINT, OBJECT_POS, OBJECT_ROT_X, OBJECT_ROT_Y, OBJECT_VEL, TARGET_POS = range(8, 17)
OBJECT_MASS, OBJECT_FRICTION, HAND_BOX, SUBTASK_LEFT, EPISODE_LEFT, PATH_PROGRESS, PLAN_PROGRESS = range(17, 24)
SELF_GROUP, ENV_GROUP, CRITIC_GROUP = 0, 1, 2
# item table columns
KIND, ARG, GROUP, RAW_COL, OUT_COL, WIDTH = range(6)

_SELF_KINDS = {
    "root_height": (ROOT_HEIGHT, 1),
    "joint_pos": (JOINT_POS, 1),
    "joint_vel": (JOINT_VEL, 1),
    "root_rot": ((ROOT_ROT_X, ROOT_ROT_Y), 3),
    "root_linvel": (ROOT_LINVEL, 3),
    "root_angvel": (ROOT_ANGVEL, 3),
    "body_pos": (BODY_POS, 3),
}
_ENV_KINDS = {
    "skill": (SKILL, 1),
    "height_map": (HEIGHT, 1),
    "object_size": (OBJECT_SIZE, 1),
    "waypoints": (WAYPOINT, 2),
    "object_pos": (OBJECT_POS, 3),
    "object_rot": ((OBJECT_ROT_X, OBJECT_ROT_Y), 3),
    "object_vel": (OBJECT_VEL, 3),
    "target_pos": (TARGET_POS, 3),
}
_CRITIC_KINDS = {
    "object_mass": OBJECT_MASS,
    "object_friction": OBJECT_FRICTION,
    "hand_box": HAND_BOX,
    "subtask_time_left": SUBTASK_LEFT,
    "episode_time_left": EPISODE_LEFT,
    "path_progress": PATH_PROGRESS,
    "plan_progress": PLAN_PROGRESS,
}


def item_table(num_waypoints: int, grid: int, critic) -> np.ndarray:
    """(J, 6) int32 items of the self, env and critic groups (``critic`` the critic frame's fields,
    ``observations.critic_fields``): kind, arg, group, column in the raw frame, column in the output frame, width
    (1, 2 or 3 values; 2 and 3 are turned by the heading)."""
    rows = []

    def group(raw_fields, out_fields, kinds, g):
        raw, out = field_slices(raw_fields), field_slices(out_fields)
        if set(raw) != set(kinds) or set(out) != set(kinds):
            raise KeyError(f"observation fields {sorted(out)} have no kernel items {sorted(kinds)}")
        for name, (kind, width) in kinds.items():
            r, o = raw[name], out[name]
            per = kind if isinstance(kind, tuple) else (kind,)
            step = width * len(per)
            if (r.stop - r.start) % step:
                raise ValueError(f"field {name}: {r.stop - r.start} values are not items of {step}")
            for i in range((r.stop - r.start) // step):
                for p, kd in enumerate(per):
                    at = i * step + p * width
                    rows.append((kd, i, g, r.start + at, o.start + at, width))

    group(SELF_RAW_FIELDS, SELF_FIELDS, _SELF_KINDS, SELF_GROUP)
    group(env_raw_fields(num_waypoints, grid), env_fields(num_waypoints, grid), _ENV_KINDS, ENV_GROUP)
    crit = field_slices(critic)
    if not set(crit) <= set(_CRITIC_KINDS):
        raise KeyError(f"critic fields {sorted(crit)} have no kernel items {sorted(_CRITIC_KINDS)}")
    for name, sl in crit.items():
        for i in range(sl.stop - sl.start):
            rows.append((_CRITIC_KINDS[name], i, CRITIC_GROUP, -1, sl.start + i, 1))
    return np.asarray(rows, dtype=np.int32)


@wp.func
def _push(
    raw: wp.array3d[float],
    obs: wp.array3d[float],
    w: int,
    rc: int,
    oc: int,
    width: int,
    v: wp.vec3,
    refill: bool,
    c: float,
    s: float,
):
    """Shift the item's raw column (N, T, rc : rc + width) one frame back and put ``v`` last (every frame where
    ``refill``); write its T output entries turned by (c, s) about +z when the item is a vector."""
    nt = raw.shape[1]
    for t in range(nt):
        x = v
        if not refill and t < nt - 1:
            x1 = float(0.0)
            x2 = float(0.0)
            if width > 1:
                x1 = raw[w, t + 1, rc + 1]
            if width > 2:
                x2 = raw[w, t + 1, rc + 2]
            x = wp.vec3(raw[w, t + 1, rc], x1, x2)
        raw[w, t, rc] = x[0]
        if width == 1:
            obs[w, t, oc] = x[0]
        else:
            raw[w, t, rc + 1] = x[1]
            obs[w, t, oc] = c * x[0] - s * x[1]
            obs[w, t, oc + 1] = s * x[0] + c * x[1]
            if width > 2:
                raw[w, t, rc + 2] = x[2]
                obs[w, t, oc + 2] = x[2]


@wp.kernel
def observe(
    # Items:
    items: wp.array2d[int],  # (J, 6) item_table
    # Sim:
    qpos_in: wp.array2d[float],  # (N, nq)
    qvel_in: wp.array2d[float],  # (N, nv)
    xpos_in: wp.array2d[wp.vec3],  # (N, nbody) m, world frame
    xquat_in: wp.array2d[wp.quat],  # (N, nbody) (w, x, y, z)
    ray_dist_in: wp.array2d[float],  # (N, G^2) m from the ray top to the hit, -1: none
    # Constants:
    body_ids: wp.array[int],  # (23,) the non-root SMPL bodies, BODY_NAMES order
    pelvis_body: int,
    box_body: int,
    box_qpos: int,
    box_qvel: int,
    box_slot: int,
    follow_skill: int,
    skill_ids: wp.array[wp.int64],  # (K,) skill id of each subtask
    subtask_time: wp.array[float],  # (K,) s, time limit of each non-Follow subtask
    follow_slack: float,  # s past the path's duration
    dt: float,  # s per control step
    episode_s: float,  # s per episode
    path_dt: float,  # s between stored path points
    waypoint_spacing: float,  # s between observed waypoints
    ray_top: float,  # m
    # Env state:
    k_in: wp.array[wp.int64],  # (N,) current subtask (K once complete)
    episode_steps_in: wp.array[wp.int64],  # (N,) control steps since the episode started
    sub_t0_in: wp.array[float],  # (N,) s of episode time at which the subtask started
    path_in: wp.array3d[wp.vec2],  # (N, K, P) m, time-indexed Follow paths, world xy
    path_duration_in: wp.array2d[float],  # (N, K) s
    target_slot_in: wp.array2d[wp.int64],  # (N, K) slot of each subtask, -1: none
    target_pos_in: wp.array2d[wp.vec3],  # (N, K) m, goal point of each subtask
    slot_pos_in: wp.array2d[wp.vec3],  # (N, S) m, slot origins (box: its centre)
    slot_yaw_in: wp.array2d[float],  # (N, S) rad
    slot_dims_in: wp.array2d[wp.vec3],  # (N, S) m, full sides
    box_half_in: wp.array[wp.vec3],  # (N,) m, box half sides
    box_mass_in: wp.array[float],  # (N,) kg
    hand_box_in: wp.array2d[wp.bool],  # (N, 2) left / right hand touching the box
    refill_in: wp.array[wp.bool],  # (N,) windows take T copies of the current frame
    # Out:
    self_raw_out: wp.array3d[float],  # (N, T, 220) raw self window, SELF_RAW_FIELDS, shifted in place
    env_raw_out: wp.array3d[float],  # (N, T, d_env) raw env window, env_raw_fields, shifted in place
    self_obs_out: wp.array3d[float],  # (N, T, 220) self window, SELF_FIELDS, current heading frame
    env_obs_out: wp.array3d[float],  # (N, T, d_env) env window, env_fields, current heading frame
    critic_out: wp.array2d[float],  # (N, 7) CRITIC_FIELDS, (N, 8) with plan_progress (critic_fields)
):
    """Launch dim (N, J): see the module docstring. Positions m, velocities m/s and rad/s, times s."""
    w, j = wp.tid()
    kind, arg, grp = items[j, KIND], items[j, ARG], items[j, GROUP]
    rc, oc, width = items[j, RAW_COL], items[j, OUT_COL], items[j, WIDTH]
    q_pelvis = xquat_in[w, pelvis_body]
    yaw = heading(q_pelvis)
    c, s = wp.cos(-yaw), wp.sin(-yaw)  # read: minus the current heading
    root = wp.vec3(qpos_in[w, 0], qpos_in[w, 1], qpos_in[w, 2])
    nk = skill_ids.shape[0]
    kc = wp.min(int(k_in[w]), nk - 1)
    skill = int(skill_ids[kc])
    ep_time = float(episode_steps_in[w]) * dt
    sub_t = ep_time - sub_t0_in[w]
    tslot = int(target_slot_in[w, kc])
    has_obj = tslot >= 0
    tsc = wp.max(tslot, 0)
    is_box = tslot == box_slot
    zero = wp.vec3(0.0, 0.0, 0.0)
    v = zero
    if kind == ROOT_HEIGHT:
        v = wp.vec3(root[2], 0.0, 0.0)
    elif kind == JOINT_POS:
        v = wp.vec3(qpos_in[w, 7 + arg], 0.0, 0.0)
    elif kind == JOINT_VEL:
        v = wp.vec3(qvel_in[w, 6 + arg], 0.0, 0.0)
    elif kind == ROOT_ROT_X:
        v = quat_axis_x(q_pelvis)
    elif kind == ROOT_ROT_Y:
        v = quat_axis_y(q_pelvis)
    elif kind == ROOT_LINVEL:
        v = wp.vec3(qvel_in[w, 0], qvel_in[w, 1], qvel_in[w, 2])
    elif kind == ROOT_ANGVEL:  # free joint: body frame -> world
        v = quat_rotate(q_pelvis, wp.vec3(qvel_in[w, 3], qvel_in[w, 4], qvel_in[w, 5]))
    elif kind == BODY_POS:
        v = xpos_in[w, body_ids[arg]] - root
    elif kind == SKILL:
        v = wp.vec3(wp.where(skill == arg, 1.0, 0.0), 0.0, 0.0)
    elif kind == HEIGHT:
        v = wp.vec3(surface_above_pelvis(ray_dist_in[w, arg], root[2], ray_top), 0.0, 0.0)
    elif kind == OBJECT_SIZE:
        half = slot_dims_in[w, tsc][arg] / 2.0
        if is_box:
            half = box_half_in[w][arg]
        v = wp.vec3(wp.where(has_obj, half, 0.0), 0.0, 0.0)
    elif kind == WAYPOINT:
        if skill == follow_skill:
            p = path_at(path_in, w, kc, sub_t + waypoint_spacing * float(arg), path_dt)
            v = wp.vec3(p[0] - root[0], p[1] - root[1], 0.0)
    elif kind == OBJECT_POS:
        if has_obj:
            obj = slot_pos_in[w, tsc] + wp.cw_mul(slot_dims_in[w, tsc], wp.vec3(0.0, 0.0, 0.5))  # block centre
            if is_box:
                obj = wp.vec3(qpos_in[w, box_qpos], qpos_in[w, box_qpos + 1], qpos_in[w, box_qpos + 2])
            v = obj - root
    elif kind == OBJECT_ROT_X or kind == OBJECT_ROT_Y:
        axis = wp.vec3(1.0, 0.0, 0.0)
        if kind == OBJECT_ROT_Y:
            axis = wp.vec3(0.0, 1.0, 0.0)
        if has_obj:
            if is_box:
                axis = quat_axis_x(xquat_in[w, box_body])
                if kind == OBJECT_ROT_Y:
                    axis = quat_axis_y(xquat_in[w, box_body])
            else:  # furniture turned by its yaw
                cy, sy = wp.cos(slot_yaw_in[w, tsc]), wp.sin(slot_yaw_in[w, tsc])
                axis = wp.vec3(cy, sy, 0.0)
                if kind == OBJECT_ROT_Y:
                    axis = wp.vec3(-sy, cy, 0.0)
        v = axis
    elif kind == OBJECT_VEL:
        if is_box:
            v = wp.vec3(qvel_in[w, box_qvel], qvel_in[w, box_qvel + 1], qvel_in[w, box_qvel + 2])
    elif kind == TARGET_POS:
        v = target_pos_in[w, kc] - root
    elif kind == OBJECT_MASS:
        v = wp.vec3(box_mass_in[w], 0.0, 0.0)
    elif kind == OBJECT_FRICTION:
        v = wp.vec3(1.0, 0.0, 0.0)
    elif kind == HAND_BOX:
        v = wp.vec3(wp.where(hand_box_in[w, arg], 1.0, 0.0), 0.0, 0.0)
    elif kind == SUBTASK_LEFT:
        limit = subtask_time[kc]
        if skill == follow_skill:
            limit = path_duration_in[w, kc] + follow_slack
        v = wp.vec3(limit - sub_t, 0.0, 0.0)
    elif kind == EPISODE_LEFT:
        v = wp.vec3(episode_s - ep_time, 0.0, 0.0)
    elif kind == PATH_PROGRESS:
        v = wp.vec3(wp.clamp(sub_t / wp.max(path_duration_in[w, kc], 1e-3), 0.0, 1.0), 0.0, 0.0)
    elif kind == PLAN_PROGRESS:
        v = wp.vec3(float(kc) / float(nk), 0.0, 0.0)
    if grp == SELF_GROUP:
        _push(self_raw_out, self_obs_out, w, rc, oc, width, v, refill_in[w], c, s)
    elif grp == ENV_GROUP:
        _push(env_raw_out, env_obs_out, w, rc, oc, width, v, refill_in[w], c, s)
    else:
        critic_out[w, oc] = v[0]
