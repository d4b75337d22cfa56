"""The Follow, Sit and Climb skill steps in Warp kernels: the counterparts of ``alas.envs.tasks.follow.step``,
``alas.envs.tasks.sit.step`` and ``alas.envs.tasks.climb.step`` (torch, the reference), same rules and terms (see those
modules' docstrings). The shared pieces are Warp functions: ``path_at`` (``tasks.context.path_at``, also read by the
observation kernel), ``approach`` (``tasks.approach``; Carry calls the torch one) and ``over_footprint``
(``tasks.climb.over_top``).

One thread per world. A kernel reads the current subtask (``k``, clamped to the plan's last one) of the env's per-world
(N, K) state directly and the sim's state (``qpos`` 0:3 the pelvis, ``qvel`` 0:3 its linear velocity, ``xpos`` the
body positions: Climb's ankles), Climb the step's contact flags too (``alas.envs.contacts.ContactFlags``, staged); it
writes the weighted terms (sum = reward in [0, 1]), the success and failure tests, the trackers it owns and its
metrics. World frame, metres, seconds, m/s.
"""

from __future__ import annotations

import warp as wp

from alas.envs.kernels.rotations import rotate_z

# the names of what each kernel writes, as the torch SkillStep names them (terms in their dict order)
TERMS = {
    "follow": ("pos", "vel"),
    "sit": ("reach", "approach"),
    "climb": ("approach", "reach", "feet", "stand", "progress"),
}
TRACKERS = {"follow": ("follow_ok",), "sit": ("hold_sit",), "climb": ("hold_climb", "climb_best")}
METRICS = {"follow": ("tracking_error",), "sit": (), "climb": ()}


@wp.func
def path_at(path: wp.array3d[wp.vec2], w: int, k: int, t: float, path_dt: float) -> wp.vec2:
    """m, world xy of world ``w``'s subtask-``k`` path (N, K, P) (points ``path_dt`` s apart) at ``t`` s, linearly
    interpolated; times outside the path hold its ends."""
    npts = path.shape[2]
    f = wp.clamp(t / path_dt, 0.0, float(npts - 1))
    i0 = wp.min(int(wp.floor(f)), npts - 2)
    a = f - float(i0)
    return (1.0 - a) * path[w, k, i0] + a * path[w, k, i0 + 1]


@wp.func
def approach(pelvis: wp.vec3, pelvis_vel: wp.vec3, goal: wp.vec2, speed: float) -> float:
    """Planar approach-speed kernel: ``exp(-2 (speed - v)^2)`` for the pelvis speed ``v`` (m/s) towards ``goal`` (xy)
    while below ``speed``, 1 at or above it and within 0.5 m of the goal."""
    to = wp.vec2(goal[0] - pelvis[0], goal[1] - pelvis[1])
    dist = wp.length(to)
    v_to = (pelvis_vel[0] * to[0] + pelvis_vel[1] * to[1]) / wp.max(dist, 1e-6)
    short = wp.max(speed - v_to, 0.0)
    return wp.where(dist < 0.5, 1.0, wp.exp(-2.0 * (short * short)))


@wp.func
def over_footprint(p: wp.vec3, origin: wp.vec3, yaw: float, dims: wp.vec3, margin: float) -> bool:
    """Point ``p`` is inside the footprint (x, y sides ``dims``, shrunk by ``margin``) of a block at ``origin`` turned
    by ``yaw`` rad about +z."""
    rel = rotate_z(p - origin, wp.cos(-yaw), wp.sin(-yaw))
    return wp.abs(rel[0]) <= dims[0] / 2.0 - margin and wp.abs(rel[1]) <= dims[1] / 2.0 - margin


@wp.kernel
def follow_step(
    # Config (task.skills.follow):
    tube: float,  # m (XY), the success radius
    max_dev: float,  # m (XY), a deviation above it fails
    k_pos: float,  # 1/m^2 of the position kernel
    k_vel: float,  # s^2/m^2 of the velocity kernel
    w_pos: float,  # term weights over their total
    w_vel: float,
    dt: float,  # s per control step
    path_dt: float,  # s between stored path points
    # Sim:
    qpos_in: wp.array2d[float],  # (N, nq)
    qvel_in: wp.array2d[float],  # (N, nv)
    # Env state:
    k_in: wp.array[wp.int64],  # (N,) current subtask (K once complete)
    episode_steps_in: wp.array[wp.int64],  # (N,) control steps since the episode started
    sub_t0_in: wp.array[float],  # (N,) s of episode time at which the subtask started
    path_in: wp.array3d[wp.vec2],  # (N, K, P) m, time-indexed Follow paths, world xy
    path_duration_in: wp.array2d[float],  # (N, K) s
    follow_ok_in: wp.array[wp.bool],  # (N,) the tracker before the step: never left the tube
    # Out:
    reward_out: wp.array[float],  # (N,)
    pos_out: wp.array[float],  # (N,) weighted exp(-k_pos d^2), d the XY distance to the path's point now
    vel_out: wp.array[float],  # (N,) weighted exp(-k_vel |v - v_path|^2) on the planar velocity
    success_out: wp.array[wp.bool],  # (N,) in the tube throughout and at the end once the duration elapsed
    fail_out: wp.array[wp.bool],  # (N,) d > max_dev
    follow_ok_out: wp.array[wp.bool],  # (N,) the tracker after the step
    tracking_error_out: wp.array[float],  # (N,) m, d
):
    """Launch dim N: see the module docstring."""
    w = wp.tid()
    kc = wp.min(int(k_in[w]), path_duration_in.shape[1] - 1)
    sub_t = float(episode_steps_in[w]) * dt - sub_t0_in[w]
    duration = path_duration_in[w, kc]
    now = path_at(path_in, w, kc, sub_t, path_dt)
    ahead = path_at(path_in, w, kc, sub_t + dt, path_dt)
    end = path_at(path_in, w, kc, duration, path_dt)
    pelvis = wp.vec2(qpos_in[w, 0], qpos_in[w, 1])
    d = wp.length(pelvis - now)
    ok = follow_ok_in[w] and d <= tube
    dv = wp.length(wp.vec2(qvel_in[w, 0], qvel_in[w, 1]) - (ahead - now) / dt)
    pos = w_pos * wp.exp(-k_pos * (d * d))
    vel = w_vel * wp.exp(-k_vel * (dv * dv))
    reward_out[w] = pos + vel
    pos_out[w] = pos
    vel_out[w] = vel
    success_out[w] = ok and sub_t >= duration and wp.length(pelvis - end) <= tube
    fail_out[w] = d > max_dev
    follow_ok_out[w] = ok
    tracking_error_out[w] = d


@wp.kernel
def sit_step(
    # Config (task.skills.sit):
    band_lo: float,  # m above the seat surface, the pelvis band
    band_hi: float,
    band_mid: float,  # m, (band_lo + band_hi) / 2: the reach goal's height above the seat
    margin: float,  # m inside the seat's footprint
    hold_s: float,  # s the test must hold
    approach_speed: float,  # m/s
    w_reach: float,  # term weights over their total
    w_approach: float,
    dt: float,  # s per control step
    # Sim:
    qpos_in: wp.array2d[float],  # (N, nq)
    qvel_in: wp.array2d[float],  # (N, nv)
    # Env state:
    k_in: wp.array[wp.int64],  # (N,) current subtask (K once complete)
    target_slot_in: wp.array2d[wp.int64],  # (N, K) the seat's slot (-1: none, read as slot 0)
    target_pos_in: wp.array2d[wp.vec3],  # (N, K) m, the sit target on the seat surface
    slot_pos_in: wp.array2d[wp.vec3],  # (N, S) m, slot origins (on their floor)
    slot_yaw_in: wp.array2d[float],  # (N, S) rad
    slot_dims_in: wp.array2d[wp.vec3],  # (N, S) m, full sides
    hold_in: wp.array[float],  # (N,) s, the tracker before the step
    # Out:
    reward_out: wp.array[float],  # (N,)
    reach_out: wp.array[float],  # (N,) weighted exp(-10 |goal - pelvis|^2), goal band_mid above the target
    approach_out: wp.array[float],  # (N,) weighted approach kernel towards the target's xy
    success_out: wp.array[wp.bool],  # (N,) the test held for hold_s
    fail_out: wp.array[wp.bool],  # (N,) never (Sit has no failure test)
    hold_out: wp.array[float],  # (N,) s, the tracker after the step
):
    """Launch dim N: see the module docstring."""
    w = wp.tid()
    kc = wp.min(int(k_in[w]), target_slot_in.shape[1] - 1)
    slot = wp.max(int(target_slot_in[w, kc]), 0)
    target = target_pos_in[w, kc]
    pelvis = wp.vec3(qpos_in[w, 0], qpos_in[w, 1], qpos_in[w, 2])
    dz = pelvis[2] - target[2]
    over = over_footprint(pelvis, slot_pos_in[w, slot], slot_yaw_in[w, slot], slot_dims_in[w, slot], margin)
    ok = over and dz >= band_lo and dz <= band_hi
    hold = wp.where(ok, hold_in[w] + dt, 0.0)
    d = wp.length(wp.vec3(target[0], target[1], target[2] + band_mid) - pelvis)
    vel = wp.vec3(qvel_in[w, 0], qvel_in[w, 1], qvel_in[w, 2])
    reach = w_reach * wp.exp(-10.0 * (d * d))
    appr = w_approach * approach(pelvis, vel, wp.vec2(target[0], target[1]), approach_speed)
    reward_out[w] = reach + appr
    reach_out[w] = reach
    approach_out[w] = appr
    success_out[w] = hold >= hold_s
    fail_out[w] = False
    hold_out[w] = hold


@wp.kernel
def climb_step(
    # Config (task.skills.climb):
    rise: float,  # m, the success test's pelvis height above the top (height_frac x standing pelvis height)
    hold_s: float,  # s the test must hold
    approach_speed: float,  # m/s
    progress_step: float,  # m of new ground per control step that earns the full progress term (progress_speed dt)
    crawl_fails: bool,  # a body other than the feet touching the target fails
    w_approach: float,  # term weights over their total
    w_reach: float,
    w_feet: float,
    w_stand: float,
    w_progress: float,
    standing_pelvis_height: float,  # m, pelvis z of the standing pose on flat ground
    dt: float,  # s per control step
    left_foot: int,  # body ids of the ankles
    right_foot: int,
    # Sim:
    qpos_in: wp.array2d[float],  # (N, nq)
    qvel_in: wp.array2d[float],  # (N, nv)
    xpos_in: wp.array2d[wp.vec3],  # (N, nbody) m
    # Env state:
    k_in: wp.array[wp.int64],  # (N,) current subtask (K once complete)
    target_slot_in: wp.array2d[wp.int64],  # (N, K) the platform's slot (-1: none, read as slot 0)
    target_pos_in: wp.array2d[wp.vec3],  # (N, K) m, the climb target on the top's surface
    slot_pos_in: wp.array2d[wp.vec3],  # (N, S) m, slot origins (on their floor)
    slot_yaw_in: wp.array2d[float],  # (N, S) rad
    slot_dims_in: wp.array2d[wp.vec3],  # (N, S) m, full sides
    foot_slot_in: wp.array3d[wp.bool],  # (N, 2, S') left, right foot (ankle or toe) touching slot s (S' >= S)
    nonfoot_slot_in: wp.array2d[wp.bool],  # (N, S') a body other than the feet touching slot s
    hold_in: wp.array[float],  # (N,) s, the hold tracker before the step
    best_in: wp.array[float],  # (N,) m, the progress ratchet before the step (inf before its first step)
    # Out:
    reward_out: wp.array[float],  # (N,)
    approach_out: wp.array[float],  # (N,) weighted approach kernel towards the target's xy
    reach_out: wp.array[float],  # (N,) weighted exp(-10 d^2), d the pelvis to the goal standing_pelvis_height up
    feet_out: wp.array[float],  # (N,) weighted exp(-50 (mean sole z - top)^2) with both feet over, only feet on it
    stand_out: wp.array[float],  # (N,) weighted pelvis height above the top / standing_pelvis_height in [0, 1]
    progress_out: wp.array[float],  # (N,) weighted new ground on d (the ratchet)
    success_out: wp.array[wp.bool],  # (N,) the test held for hold_s
    fail_out: wp.array[wp.bool],  # (N,) with crawl_fails, a body other than the feet touches the target
    hold_out: wp.array[float],  # (N,) s, the hold tracker after the step
    best_out: wp.array[float],  # (N,) m, the ratchet after the step
):
    """Launch dim N: see the module docstring."""
    w = wp.tid()
    kc = wp.min(int(k_in[w]), target_slot_in.shape[1] - 1)
    slot = wp.max(int(target_slot_in[w, kc]), 0)
    target = target_pos_in[w, kc]
    top = target[2]
    origin, yaw, dims = slot_pos_in[w, slot], slot_yaw_in[w, slot], slot_dims_in[w, slot]
    pelvis = wp.vec3(qpos_in[w, 0], qpos_in[w, 1], qpos_in[w, 2])
    foot_l, foot_r = xpos_in[w, left_foot], xpos_in[w, right_foot]
    foot_on = foot_slot_in[w, 0, slot] or foot_slot_in[w, 1, slot]
    only_feet = not nonfoot_slot_in[w, slot]
    high = pelvis[2] >= top + rise
    over = over_footprint(pelvis, origin, yaw, dims, 0.0)
    feet_over = over_footprint(foot_l, origin, yaw, dims, 0.0) and over_footprint(foot_r, origin, yaw, dims, 0.0)
    ok = foot_on and feet_over and over and high
    hold = wp.where(ok, hold_in[w] + dt, 0.0)
    d = wp.length(wp.vec3(target[0], target[1], top + standing_pelvis_height) - pelvis)
    prev = wp.where(wp.isinf(best_in[w]), d, best_in[w])
    gain = wp.clamp((prev - d) / progress_step, 0.0, 1.0)
    foot_z = (foot_l[2] + foot_r[2]) / 2.0 - 0.08  # ankle bodies sit ~8 cm above the sole
    up = wp.clamp((pelvis[2] - top) / standing_pelvis_height, 0.0, 1.0)
    vel = wp.vec3(qvel_in[w, 0], qvel_in[w, 1], qvel_in[w, 2])
    appr = w_approach * approach(pelvis, vel, wp.vec2(target[0], target[1]), approach_speed)
    reach = w_reach * wp.exp(-10.0 * (d * d))
    dz = foot_z - top
    feet = w_feet * wp.where(only_feet and feet_over, wp.exp(-50.0 * (dz * dz)), 0.0)
    stand = w_stand * wp.where(over and only_feet, up, 0.0)
    progress = w_progress * gain
    reward_out[w] = appr + reach + feet + stand + progress
    approach_out[w] = appr
    reach_out[w] = reach
    feet_out[w] = feet
    stand_out[w] = stand
    progress_out[w] = progress
    success_out[w] = hold >= hold_s
    fail_out[w] = crawl_fails and not only_feet
    hold_out[w] = hold
    best_out[w] = wp.min(prev, d)
