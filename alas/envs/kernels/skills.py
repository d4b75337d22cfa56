"""The four skill steps in Warp kernels: the counterparts of ``alas.envs.tasks.follow.step``, ``sit.step``,
``climb.step`` and ``carry.step`` (torch, the reference), same rules and terms (see those modules' docstrings). The
shared pieces are Warp functions: ``path_at`` (``tasks.context.path_at``, also read by the observation kernel),
``approach`` (``tasks.approach``), ``ratchet`` (``tasks.ratchet``) and ``over_footprint``
(``tasks.climb.over_top``).

One thread per world. A kernel reads the current subtask (``k``, clamped to the plan's last one) of the env's per-world
(N, K) state directly and the sim's state (``qpos`` 0:3 the pelvis, ``qvel`` 0:3 its linear velocity, ``xpos`` the
body positions: Climb's ankles, Carry's hands; the box's free joint at ``box_qpos`` / ``box_qvel``), Climb and Carry
the step's contact flags too (``alas.envs.contacts.ContactFlags``, staged); it writes the weighted terms (sum = reward
in [0, 1]), the success and failure tests, the trackers it owns and its metrics. World frame, metres, seconds, m/s.
"""

from __future__ import annotations

import warp as wp

from alas.envs.kernels.rotations import rotate_z

# the names of what each kernel writes, as the torch SkillStep names them (terms in their dict order)
TERMS = {
    "follow": ("pos", "vel"),
    "sit": ("reach", "approach"),
    "climb": ("approach", "reach", "feet", "stand", "progress"),
    "carry": ("walk", "approach", "hands", "lift", "carry", "progress", "place"),
}
TRACKERS = {
    "follow": ("follow_ok",),
    "sit": ("hold_sit",),
    "climb": ("hold_climb", "climb_best"),
    "carry": ("grasped", "pushed", "carry_best"),
}
METRICS = {"follow": ("tracking_error",), "sit": (), "climb": (), "carry": ("box_to_target",)}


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
def ratchet(best: float, d: float, step: float) -> wp.vec2:
    """Best-so-far progress for distance ``d`` (m) against the closest distance reached so far ``best`` (inf before
    the first step): (gain, new best), the gain ``best - d`` clamped to [0, ``step``] over ``step``."""
    prev = wp.where(wp.isinf(best), d, best)
    return wp.vec2(wp.clamp((prev - d) / step, 0.0, 1.0), wp.min(prev, d))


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
    sole_offset: float,  # m, the ankle bodies above the sole (tasks.climb.SOLE_OFFSET)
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
    gain_best = ratchet(best_in[w], d, progress_step)
    foot_z = (foot_l[2] + foot_r[2]) / 2.0 - sole_offset
    up = wp.clamp((pelvis[2] - top) / standing_pelvis_height, 0.0, 1.0)
    vel = wp.vec3(qvel_in[w, 0], qvel_in[w, 1], qvel_in[w, 2])
    appr = w_approach * approach(pelvis, vel, wp.vec2(target[0], target[1]), approach_speed)
    reach = w_reach * wp.exp(-10.0 * (d * d))
    dz = foot_z - top
    feet = w_feet * wp.where(only_feet and feet_over, wp.exp(-50.0 * (dz * dz)), 0.0)
    stand = w_stand * wp.where(over and only_feet, up, 0.0)
    progress = w_progress * gain_best[0]
    reward_out[w] = appr + reach + feet + stand + progress
    approach_out[w] = appr
    reach_out[w] = reach
    feet_out[w] = feet
    stand_out[w] = stand
    progress_out[w] = progress
    success_out[w] = hold >= hold_s
    fail_out[w] = crawl_fails and not only_feet
    hold_out[w] = hold
    best_out[w] = gain_best[1]


@wp.kernel
def carry_step(
    # Config (task.skills.carry):
    lift: float,  # m of rise off the support, both hands on the box, that counts as a grasp
    lift_target: float,  # m of rise that earns the full lift term
    carry_height: float,  # m of rise above which the carry and progress terms pay
    progress_step: float,  # m of new box ground per control step that earns the full progress term (carry_speed dt)
    rest_speed: float,  # m/s, the box rests below it
    tol: float,  # m (XY), the transport success radius
    max_push: float,  # m a grasped box may slide on a support without both hands (a push)
    max_kick: float,  # m the box may travel before a grasp (a kick)
    drop_radius: float,  # m (XY) from the target beyond which a loose grasped box is dropped
    near_box: float,  # m (XY, pelvis to box) within which the hands term pays
    approach_speed: float,  # m/s
    hands_k: float,  # 1/m^2 of the hands kernel
    aim_k: float,  # 1/m^2 of the sharp half of the carry kernel
    place_k: float,  # 1/m^2 of the wide half of the put-down kernel
    settle_k: float,  # 1/m^2 of its sharp half
    w_walk: float,  # term weights over their total
    w_approach: float,
    w_hands: float,
    w_lift: float,
    w_carry: float,
    w_progress: float,
    w_place: float,
    dt: float,  # s per control step
    box_qpos: int,  # qpos / qvel addresses of the box's free joint
    box_qvel: int,
    left_hand: int,  # body ids of the hands
    right_hand: int,
    # Sim:
    qpos_in: wp.array2d[float],  # (N, nq)
    qvel_in: wp.array2d[float],  # (N, nv)
    xpos_in: wp.array2d[wp.vec3],  # (N, nbody) m
    # Env state:
    k_in: wp.array[wp.int64],  # (N,) current subtask (K once complete)
    target_pos_in: wp.array2d[wp.vec3],  # (N, K) m, the box centre resting at the target
    box_start_in: wp.array[wp.vec3],  # (N,) m, the box centre when the subtask started (z: the height it rested at)
    hand_box_in: wp.array2d[wp.bool],  # (N, 2) left, right hand touching the box
    box_support_in: wp.array[wp.bool],  # (N,) the box touching the floor or furniture
    grasped_in: wp.array[wp.bool],  # (N,) the trackers before the step
    pushed_in: wp.array[float],  # (N,) m
    best_in: wp.array[float],  # (N,) m, the progress ratchet (inf before its first carried step)
    # Out:
    reward_out: wp.array[float],  # (N,)
    walk_out: wp.array[float],  # (N,) weighted exp(-0.5 d^2) pelvis to box (XY), 1 once grasped
    approach_out: wp.array[float],  # (N,) weighted approach kernel towards the box, 1 once grasped
    hands_out: wp.array[float],  # (N,) weighted exp(-hands_k d^2) hands' midpoint to box centre, pelvis near the box
    lift_out: wp.array[float],  # (N,) weighted rise over lift_target while held or carried, 1 grasped near the target
    carry_out: wp.array[float],  # (N,) weighted two-scale kernel box to target (XY) while carried or grasped near it
    progress_out: wp.array[float],  # (N,) weighted new box ground (the ratchet) while carried
    place_out: wp.array[float],  # (N,) weighted two-scale kernel of |box - target| (3D) once grasped
    success_out: wp.array[wp.bool],  # (N,) grasped, resting within tol of the target, not failed
    fail_out: wp.array[wp.bool],  # (N,) kicked, dropped or pushed
    grasped_out: wp.array[wp.bool],  # (N,) the trackers after the step
    pushed_out: wp.array[float],  # (N,) m
    best_out: wp.array[float],  # (N,) m
    box_to_target_out: wp.array[float],  # (N,) m (XY)
):
    """Launch dim N: see the module docstring."""
    w = wp.tid()
    kc = wp.min(int(k_in[w]), target_pos_in.shape[1] - 1)
    target = target_pos_in[w, kc]
    start = box_start_in[w]
    box = wp.vec3(qpos_in[w, box_qpos], qpos_in[w, box_qpos + 1], qpos_in[w, box_qpos + 2])
    box_vel = wp.vec3(qvel_in[w, box_qvel], qvel_in[w, box_qvel + 1], qvel_in[w, box_qvel + 2])
    pelvis = wp.vec3(qpos_in[w, 0], qpos_in[w, 1], qpos_in[w, 2])
    pelvis_vel = wp.vec3(qvel_in[w, 0], qvel_in[w, 1], qvel_in[w, 2])
    support = box_support_in[w]
    both = hand_box_in[w, 0] and hand_box_in[w, 1]
    lifted = box[2] - start[2]
    grasped = grasped_in[w] or (both and not support and lifted >= lift)
    loose = grasped and support and not both  # back on a support, not held
    pushed = pushed_in[w] + wp.where(loose, wp.length(wp.vec2(box_vel[0], box_vel[1])) * dt, 0.0)
    to_target = wp.length(wp.vec2(box[0] - target[0], box[1] - target[1]))
    kicked = not grasped and wp.length(wp.vec2(box[0] - start[0], box[1] - start[1])) > max_kick
    dropped = loose and to_target > drop_radius
    fail = kicked or dropped or pushed >= max_push
    resting = support and wp.length(box_vel) < rest_speed

    carried = grasped and not support and lifted >= carry_height
    near_target = grasped and to_target <= 0.5
    gain_best = ratchet(best_in[w], to_target, progress_step)
    to_box = wp.length(wp.vec2(pelvis[0] - box[0], pelvis[1] - box[1]))
    mid = wp.length(0.5 * (xpos_in[w, left_hand] + xpos_in[w, right_hand]) - box)
    appr = approach(pelvis, pelvis_vel, wp.vec2(box[0], box[1]), approach_speed)
    rise = wp.where(both or carried, wp.clamp(lifted / lift_target, 0.0, 1.0), 0.0)
    off = box - target
    t_walk = w_walk * wp.where(grasped, 1.0, wp.exp(-0.5 * (to_box * to_box)))
    t_approach = w_approach * wp.where(grasped, 1.0, appr)
    t_hands = w_hands * wp.where(to_box <= near_box, wp.exp(-hands_k * (mid * mid)), 0.0)
    t_lift = w_lift * wp.where(near_target, 1.0, rise)
    d2 = to_target * to_target
    t_carry = w_carry * wp.where(carried or near_target, 0.5 * wp.exp(-0.5 * d2) + 0.5 * wp.exp(-aim_k * d2), 0.0)
    t_progress = w_progress * wp.where(carried, gain_best[0], 0.0)
    d3 = wp.dot(off, off)
    t_place = w_place * wp.where(grasped, 0.5 * wp.exp(-place_k * d3) + 0.5 * wp.exp(-settle_k * d3), 0.0)
    reward_out[w] = t_walk + t_approach + t_hands + t_lift + t_carry + t_progress + t_place
    walk_out[w] = t_walk
    approach_out[w] = t_approach
    hands_out[w] = t_hands
    lift_out[w] = t_lift
    carry_out[w] = t_carry
    progress_out[w] = t_progress
    place_out[w] = t_place
    success_out[w] = grasped and resting and to_target <= tol and not fail
    fail_out[w] = fail
    grasped_out[w] = grasped
    pushed_out[w] = pushed
    best_out[w] = wp.where(carried, gain_best[1], best_in[w])
    box_to_target_out[w] = to_target
