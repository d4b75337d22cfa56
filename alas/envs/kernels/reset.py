"""The masked reset maths in one Warp kernel: the counterpart of ``HSIEnv._reset_worlds`` with ``resets.Resets``
(layout, rotation and start-subtask draws; the standing start state), ``resets.DeviceLayouts.placed``,
``longhorizon.Plan.reset``, ``sizing.WorldSizer`` (``kernels.sizing``) and ``carry_start.CarryStart``
(``kernels.carry_start``) (torch, the reference). World frame, metres, radians, seconds.

One thread per world. Every world draws and builds its start state, as the reference does for all worlds: the
start state (the simulator's reset staging rows), the start subtask, ``held_start`` and the subtree masses are
written for every world;
the episode counters, the placed layout, the plan state, the sizes and the subtask clocks only for reset worlds.
The simulator's masked reset (``BatchedSim.launch_reset``) then reads the staging rows of the reset worlds.
"""

from __future__ import annotations

import warp as wp

from alas.envs import rng
from alas.envs.kernels.carry_start import carry_start
from alas.envs.kernels.rotations import rotate_z, rotate_z2, yaw_quat
from alas.envs.kernels.sizing import box_mass_of, size_world

HALF_PI = wp.constant(wp.float32(1.5707963267948966))  # rad per quarter turn


@wp.func
def _sample_start(
    u: float,
    success_ema: wp.array[float],
    skill_ids: wp.array[wp.int64],
    trained: wp.array[wp.bool],
    mid_plan: bool,
    floor: float,
    first_bonus: float,
) -> int:
    """Start subtask of the uniform ``u`` (``Resets.start_weights`` + ``Plan.sample_start``): weights
    ``1 - ema + floor`` (+ ``first_bonus`` for the first), none for untrained subtasks, inverse CDF."""
    nk = skill_ids.shape[0]
    if nk == 1 or not mid_plan:
        return 0
    total = float(0.0)
    for k in range(nk):
        wk = 1.0 - success_ema[int(skill_ids[k])] + floor
        if k == 0:
            wk = wk + first_bonus
        total += wp.where(trained[k], wk, 0.0)
    cdf = float(0.0)
    last = float(0.0)
    for k in range(nk):  # the CDF's end, for u * cdf[-1]
        wk = 1.0 - success_ema[int(skill_ids[k])] + floor
        if k == 0:
            wk = wk + first_bonus
        last += wp.where(trained[k], wk, 0.0) / total
    v = u * last
    start = nk - 1
    found = bool(False)
    for k in range(nk):
        wk = 1.0 - success_ema[int(skill_ids[k])] + floor
        if k == 0:
            wk = wk + first_bonus
        cdf += wp.where(trained[k], wk, 0.0) / total
        if not found and cdf >= v:  # searchsorted (left): the first bound at or above v
            start = k
            found = True
    return start


@wp.kernel
def reset_worlds(
    # Reset constants:
    seed: wp.uint64,
    held_out: bool,  # held-out trials: layout and rotation by trial, the plan's first subtask
    turns: int,  # quarter turns of the room drawn from (1: none)
    mid_plan: bool,  # training starts inside the plan
    start_floor: float,  # start weight floor
    first_bonus: float,  # extra start weight of the first subtask
    yaw_noise: float,  # rad std of the start heading
    joint_noise: float,  # rad std of the start joint angles
    vel_noise: float,  # m/s std of the start root velocity
    pelvis_height: float,  # m, pelvis z of the standing pose on flat ground
    lift: float,  # m the start pose is raised
    parked_x: float,  # m, slots beyond this x are parked (never turned)
    stand_q: wp.array[float],  # (69,) rad, standing joint angles
    joint_lo: wp.array[float],  # (69,) rad
    joint_hi: wp.array[float],  # (69,) rad
    box_qpos: int,
    skill_ids: wp.array[wp.int64],  # (K,) skill id of each subtask
    trained: wp.array[wp.bool],  # (K,) training visits the subtask
    # Layout pool (L layouts):
    pool_slot_pos: wp.array2d[wp.vec3],  # (L, S)
    pool_slot_yaw: wp.array2d[float],  # (L, S)
    pool_slot_dims: wp.array2d[wp.vec3],  # (L, S)
    pool_start_xy: wp.array2d[wp.vec2],  # (L, K)
    pool_start_yaw: wp.array2d[float],  # (L, K)
    pool_start_z: wp.array2d[float],  # (L, K)
    pool_box_pos: wp.array2d[wp.vec3],  # (L, K)
    pool_box_yaw: wp.array2d[float],  # (L, K)
    pool_target_pos: wp.array2d[wp.vec3],  # (L, K)
    pool_target_slot: wp.array2d[wp.int64],  # (L, K)
    pool_path: wp.array3d[wp.vec2],  # (L, K, P)
    pool_path_duration: wp.array2d[float],  # (L, K)
    pool_density: wp.array[float],  # (L,) kg/m^3
    trial_layout: wp.array[wp.int64],  # (L,) layout of held-out trial t % L
    # Carry starts:
    carry_enabled: bool,
    carry_skill: int,
    phase_cdf: wp.array[float],  # (4,)
    box_kind: wp.array[wp.int64],  # (L,)
    hold_q: wp.array2d[float],  # (B, 69)
    hold_centre: wp.array[wp.vec3],  # (B,)
    reach_q: wp.array2d[float],  # (B R, 69)
    reach_centre: wp.array[wp.vec3],  # (B R,)
    reach_ok: wp.array[wp.bool],  # (B R,)
    reach_rise0: float,  # m
    reach_step: float,  # m
    put_down_lo: float,  # m, a put_down start's box above its resting spot: lowest
    put_down_hi: float,  # m, highest
    put_down_back: float,  # m short of the target
    box_extent: wp.array[wp.vec2],  # (B,) footprint radius, half height
    held_tries: int,
    held_radius: float,
    slot_rise: wp.array[float],  # (S,) m a slot reaches above its height dims[2]
    num_slots: int,  # procedural slots; 1 .. num_slots - 1 are the mocap furniture, in mocap order
    # Sizes:
    geom_slot: wp.array[int],
    a_pos: wp.array[wp.mat33],
    b_pos: wp.array[wp.vec3],
    a_size: wp.array[wp.mat33],
    b_size: wp.array[wp.vec3],
    geom0: int,
    box_body: int,
    box_dof: int,
    box_slot: int,
    # Staged inputs:
    mask_in: wp.array[wp.bool],  # (N,) the worlds that reset
    curriculum_in: wp.array[float],  # (1,) the open fraction of the difficulty-sorted pool
    success_ema_in: wp.array[float],  # (len(SKILLS),)
    # Env state, in place:
    episode_io: wp.array[wp.int64],  # (N,)
    trial_io: wp.array[wp.int64],  # (N,)
    layout_io: wp.array[wp.int64],  # (N,)
    rot_io: wp.array[float],  # (N,) rad about the room's centre
    slot_pos_io: wp.array2d[wp.vec3],  # (N, S)
    slot_yaw_io: wp.array2d[float],  # (N, S)
    slot_dims_io: wp.array2d[wp.vec3],  # (N, S)
    target_pos_io: wp.array2d[wp.vec3],  # (N, K)
    target_slot_io: wp.array2d[wp.int64],  # (N, K)
    path_io: wp.array3d[wp.vec2],  # (N, K, P)
    path_duration_io: wp.array2d[float],  # (N, K)
    k_io: wp.array[wp.int64],  # (N,)
    outcome_io: wp.array2d[float],  # (N, K)
    success_time_io: wp.array2d[float],  # (N, K)
    box_half_io: wp.array[wp.vec3],  # (N,)
    box_mass_io: wp.array[float],  # (N,)
    episode_length_io: wp.array[wp.int64],  # (N,) rsl_rl's episode length counter
    episode_steps_io: wp.array[wp.int64],  # (N,) the plan's clock
    sub_t0_io: wp.array[float],  # (N,)
    box_start_io: wp.array[wp.vec3],  # (N,)
    # Model fields, in place:
    geom_size_io: wp.array2d[wp.vec3],
    geom_pos_io: wp.array2d[wp.vec3],
    geom_aabb_io: wp.array3d[wp.vec3],
    geom_rbound_io: wp.array2d[float],
    body_mass_io: wp.array2d[float],
    body_inertia_io: wp.array2d[wp.vec3],
    body_subtreemass_io: wp.array2d[float],
    body_invweight0_io: wp.array2d[wp.vec2],
    dof_invweight0_io: wp.array2d[float],
    # Out:
    start_out: wp.array[wp.int64],  # (N,) the drawn start subtask
    held_start_out: wp.array[wp.bool],  # (N,) the start has the box in the hands
    qpos_out: wp.array2d[float],  # (N, nq) start states (the simulator's reset staging)
    qvel_out: wp.array2d[float],  # (N, nv)
    mocap_pos_out: wp.array2d[wp.vec3],  # (N, nmocap) furniture poses
    mocap_quat_out: wp.array2d[wp.quat],  # (N, nmocap)
):
    """Launch dim N; see the module docstring."""
    w = wp.tid()
    m = mask_in[w]
    nl = trial_layout.shape[0]
    nk = skill_ids.shape[0]
    # episode counters
    episode = episode_io[w]
    if m:
        episode = episode + wp.int64(1)
        episode_io[w] = episode
        if held_out and episode > wp.int64(1):
            trial_io[w] = trial_io[w] + wp.int64(mask_in.shape[0])
    trial = trial_io[w]
    # draws: layout, quarter turns, start subtask
    layout_d = int(0)
    turn = int(0)
    start = int(0)
    if held_out:
        layout_d = int(trial_layout[int(trial % wp.int64(nl))])
        turn = int((trial // wp.int64(nl)) % wp.int64(turns))
    else:
        key = rng.stream_key(seed, wp.uint64(rng.STREAM_LAYOUT), wp.int64(w), episode)
        hi = wp.ceil(wp.clamp(curriculum_in[0], 0.05, 1.0) * float(nl))
        layout_d = wp.min(int(rng.uniform_at(key, 0) * hi), nl - 1)
        turn = wp.min(int(rng.uniform_at(key, 1) * float(turns)), turns - 1)
        start = _sample_start(
            rng.uniform_at(key, 2), success_ema_in, skill_ids, trained, mid_plan, start_floor, first_bonus
        )
    if m:
        layout_io[w] = wp.int64(layout_d)
        rot_io[w] = float(turn) * HALF_PI
    layout = int(layout_io[w])
    rot = rot_io[w]
    c, s = wp.cos(rot), wp.sin(rot)
    if m:
        # the layout placed in the world, turned about the room's centre (parked slots stay where they wait)
        for i in range(slot_pos_io.shape[1]):
            sp = pool_slot_pos[layout, i]
            if not (sp[0] > parked_x):
                sp = rotate_z(sp, c, s)
            slot_pos_io[w, i] = sp
            slot_yaw_io[w, i] = pool_slot_yaw[layout, i] + rot
            slot_dims_io[w, i] = pool_slot_dims[layout, i]
        for k in range(nk):
            target_pos_io[w, k] = rotate_z(pool_target_pos[layout, k], c, s)
            target_slot_io[w, k] = pool_target_slot[layout, k]
            path_duration_io[w, k] = pool_path_duration[layout, k]
            for p in range(path_io.shape[2]):
                path_io[w, k, p] = rotate_z2(pool_path[layout, k, p], c, s)
            # the plan restarts at `start`: earlier subtasks count as done at time 0
            before = k < start
            outcome_io[w, k] = wp.where(before, 1.0, 0.0)
            success_time_io[w, k] = wp.where(before, 0.0, wp.nan)
        k_io[w] = wp.int64(start)
        dims = slot_dims_io[w, box_slot]
        box_half_io[w] = dims / 2.0
        box_mass_io[w] = box_mass_of(dims, pool_density[layout])
        episode_length_io[w] = wp.int64(0)
        episode_steps_io[w] = wp.int64(0)
        sub_t0_io[w] = 0.0
    size_world(
        w,
        m,
        slot_dims_io,
        pool_density[layout],
        geom_slot,
        a_pos,
        b_pos,
        a_size,
        b_size,
        geom0,
        box_body,
        box_dof,
        box_slot,
        geom_size_io,
        geom_pos_io,
        geom_aabb_io,
        geom_rbound_io,
        body_mass_io,
        body_inertia_io,
        body_subtreemass_io,
        body_invweight0_io,
        dof_invweight0_io,
    )
    # the standing start state: noisy heading, joints and root velocity; the box where the layout puts it
    nj = stand_q.shape[0]
    count = nj + 8
    key_pose = rng.stream_key(seed, wp.uint64(rng.STREAM_POSE), wp.int64(w), episode)
    for i in range(qpos_out.shape[1]):
        qpos_out[w, i] = 0.0
    for i in range(qvel_out.shape[1]):
        qvel_out[w, i] = 0.0
    xy = rotate_z2(pool_start_xy[layout, start], c, s)
    yaw = pool_start_yaw[layout, start] + rot + yaw_noise * rng.normal_at(key_pose, 0, count)
    q = yaw_quat(yaw)
    qpos_out[w, 0] = xy[0]
    qpos_out[w, 1] = xy[1]
    qpos_out[w, 2] = pool_start_z[layout, start] + pelvis_height + lift
    for i in range(4):
        qpos_out[w, 3 + i] = q[i]
    for j in range(nj):
        qj = stand_q[j] + joint_noise * rng.normal_at(key_pose, 8 + j, count)
        qpos_out[w, 7 + j] = wp.clamp(qj, joint_lo[j], joint_hi[j])
    box = rotate_z(pool_box_pos[layout, start], c, s)
    qb = yaw_quat(pool_box_yaw[layout, start] + rot)
    for i in range(3):
        qpos_out[w, box_qpos + i] = box[i]
        qvel_out[w, i] = vel_noise * rng.normal_at(key_pose, 1 + i, count)
    for i in range(4):
        qpos_out[w, box_qpos + 3 + i] = qb[i]
    held = bool(False)
    if carry_enabled:
        is_carry = int(skill_ids[start]) == carry_skill
        held = carry_start(
            w,
            start,
            episode,
            layout,
            seed,
            held_out,
            is_carry,
            phase_cdf,
            box_kind,
            hold_q,
            hold_centre,
            reach_q,
            reach_centre,
            reach_ok,
            reach_rise0,
            reach_step,
            put_down_lo,
            put_down_hi,
            put_down_back,
            box_extent,
            joint_lo,
            joint_hi,
            held_tries,
            held_radius,
            box_qpos,
            target_pos_io,
            slot_pos_io,
            slot_yaw_io,
            slot_dims_io,
            slot_rise,
            num_slots,
            qpos_out,
        )
    start_out[w] = wp.int64(start)
    held_start_out[w] = held
    for i in range(wp.min(mocap_pos_out.shape[1], num_slots - 1)):
        mocap_pos_out[w, i] = slot_pos_io[w, 1 + i]
        mocap_quat_out[w, i] = yaw_quat(slot_yaw_io[w, 1 + i])
    if m:
        # where the box starts, at the height it rests at
        box_start_io[w] = wp.vec3(qpos_out[w, box_qpos], qpos_out[w, box_qpos + 1], pool_box_pos[layout, start][2])
