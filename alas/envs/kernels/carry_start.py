"""Carry starts spread over a carry's phases, as Warp functions of the reset kernel: the counterpart of
``alas.envs.carry_start`` (torch, the reference; its module docstring gives the phases). World frame, metres, radians.
"""

from __future__ import annotations

import warp as wp

from alas.envs import rng
from alas.envs.carry_start import AT_BOX, AT_TARGET, HELD, PUT_DOWN, REACH
from alas.envs.kernels.rotations import heading, rotate_z2, yaw_quat


@wp.func
def clear_of_furniture(
    xy: wp.vec2,
    radius: float,
    below: float,  # m: a slot whose top is lower does not count (a held box passes over it); -1e9: every slot
    w: int,
    slot_pos: wp.array2d[wp.vec3],
    slot_yaw: wp.array2d[float],
    slot_dims: wp.array2d[wp.vec3],
    slot_rise: wp.array[float],  # (S,) m a slot reaches above its height dims[2] (scene.SLOT_RISE)
    num_slots: int,
) -> bool:
    """Whether a disc at ``xy`` of ``radius`` m clears the footprint of every furniture slot (1 .. ``num_slots`` - 1,
    slot 0 is the box) of world ``w`` whose top is not below ``below``."""
    clear = bool(True)
    for s in range(1, num_slots):
        p, d = slot_pos[w, s], slot_dims[w, s]
        c, sn = wp.cos(-slot_yaw[w, s]), wp.sin(-slot_yaw[w, s])
        dx, dy = xy[0] - p[0], xy[1] - p[1]
        lx, ly = c * dx - sn * dy, sn * dx + c * dy  # the slot's frame
        ox = wp.max(wp.abs(lx) - d[0] / 2.0, 0.0)
        oy = wp.max(wp.abs(ly) - d[1] / 2.0, 0.0)
        under = p[2] + d[2] + slot_rise[s] < below
        if not (wp.sqrt(ox * ox + oy * oy) > radius) and not under:
            clear = False
    return clear


@wp.func
def _set_pose(qpos: wp.array2d[float], w: int, xy: wp.vec2, q: wp.quat):
    qpos[w, 0] = xy[0]
    qpos[w, 1] = xy[1]
    for i in range(4):
        qpos[w, 3 + i] = q[i]


@wp.func
def _pose(
    qpos: wp.array2d[float],
    w: int,
    xy: wp.vec2,
    q: wp.quat,
    poses: wp.array2d[float],  # (P, 69) rad joint poses
    row: int,  # the pose of world w
    joint_lo: wp.array[float],
    joint_hi: wp.array[float],
):
    """World ``w``'s root at ``xy`` turned by ``q``, its joints at ``poses[row]`` within their limits."""
    _set_pose(qpos, w, xy, q)
    for j in range(poses.shape[1]):
        qpos[w, 7 + j] = wp.clamp(poses[row, j], joint_lo[j], joint_hi[j])


@wp.func
def _place_box(qpos: wp.array2d[float], w: int, box_qpos: int, pos: wp.vec3, q: wp.quat):
    for i in range(3):
        qpos[w, box_qpos + i] = pos[i]
    for i in range(4):
        qpos[w, box_qpos + 3 + i] = q[i]


@wp.func
def _table_cell(
    rise: float,  # m, the box centre above the root
    kind: int,
    rows: int,
    reach_rise0: float,
    reach_step: float,
    reach_ok: wp.array[wp.bool],  # (B R,)
):
    """The reach table's cell (row clamped into the table) for box ``kind`` at ``rise``, and whether the table has a
    pose there."""
    row = int(wp.round((rise - reach_rise0) / reach_step))
    cell = kind * rows + wp.clamp(row, 0, rows - 1)
    return cell, row >= 0 and row < rows and reach_ok[cell]


@wp.func
def carry_start(
    w: int,
    start: int,  # the world's start subtask
    episode: wp.int64,
    layout: int,
    seed: wp.uint64,
    held_out: bool,  # held-out trials always start at the layout's start (approach)
    is_carry: bool,  # the start subtask is a Carry
    phase_cdf: wp.array[float],  # (5,) upper bounds of the phases of carry_start.PHASES but the last
    box_kind: wp.array[wp.int64],  # (L,) which carry box each layout's box is
    hold_q: wp.array2d[float],  # (B, 69) rad, the arms' holding pose per box
    hold_centre: wp.array[wp.vec3],  # (B,) m, the held box's centre, pelvis heading frame
    reach_q: wp.array2d[float],  # (B R, 69) rad, the reaching pose per box and table row (row-major)
    reach_centre: wp.array[wp.vec3],  # (B R,) m, the box centre in the pelvis heading frame
    reach_ok: wp.array[wp.bool],  # (B R,) the table has a pose there
    reach_rise0: float,  # m, the box centre above the root of the table's first row
    reach_step: float,  # m between rows
    put_down_lo: float,  # m, the lowest a put_down start holds the box above its resting spot
    put_down_hi: float,  # m, the highest
    put_down_back: float,  # m (XY) the box stands short of the target along the route
    box_extent: wp.array[wp.vec2],  # (B,) m, the box's footprint radius and half height
    joint_lo: wp.array[float],  # (69,) rad
    joint_hi: wp.array[float],
    held_tries: int,  # spots along the route tried
    held_radius: float,  # m, the humanoid's footprint that must clear furniture
    box_qpos: int,
    target_pos: wp.array2d[wp.vec3],  # (N, K) m, the placed goal points
    slot_pos: wp.array2d[wp.vec3],  # (N, S) placed slots
    slot_yaw: wp.array2d[float],
    slot_dims: wp.array2d[wp.vec3],
    slot_rise: wp.array[float],  # (S,) m a slot reaches above its height dims[2]
    num_slots: int,  # procedural slots (imported objects are no furniture footprint here)
    qpos: wp.array2d[float],  # (N, nq) the standing start state, changed in place
) -> bool:
    """Move world ``w``'s humanoid and box to its Carry phase's spot (``carry_start.CarryStart``); True: the world
    starts with the box in its hands."""
    key = rng.stream_key(seed, wp.uint64(rng.STREAM_HELD), wp.int64(w), episode)
    u0, u1, u2 = rng.uniform_at(key, 0), rng.uniform_at(key, 1), rng.uniform_at(key, 2)
    phase = int(0)
    for i in range(phase_cdf.shape[0]):
        if u0 >= phase_cdf[i]:
            phase += 1
    if not (is_carry and not held_out):
        phase = 0
    box0 = wp.vec3(qpos[w, box_qpos], qpos[w, box_qpos + 1], qpos[w, box_qpos + 2])
    goal = target_pos[w, start]
    kind = int(box_kind[layout])
    to_box = wp.vec2(box0[0] - qpos[w, 0], box0[1] - qpos[w, 1])  # from the layout's start
    # reach: facing the box along its x axis (the side nearer the layout's start), the hands around its y faces
    rows = reach_ok.shape[0] // hold_q.shape[0]
    cell, in_table = _table_cell(box0[2] - qpos[w, 2], kind, rows, reach_rise0, reach_step, reach_ok)
    box_q = wp.quat(qpos[w, box_qpos + 3], qpos[w, box_qpos + 4], qpos[w, box_qpos + 5], qpos[w, box_qpos + 6])
    box_yaw = heading(box_q)  # the box turns about z only
    yaw_reach = box_yaw
    if wp.cos(box_yaw) * to_box[0] + wp.sin(box_yaw) * to_box[1] < 0.0:
        yaw_reach = box_yaw + wp.pi
    rc = reach_centre[cell]
    reach_xy = wp.vec2(box0[0], box0[1]) - rotate_z2(wp.vec2(rc[0], rc[1]), wp.cos(yaw_reach), wp.sin(yaw_reach))
    reach = bool(False)
    if phase == REACH:
        if in_table:
            reach = clear_of_furniture(reach_xy, 0.15, -1.0e9, w, slot_pos, slot_yaw, slot_dims, slot_rise, num_slots)
        if not reach:
            phase = AT_BOX  # else at the box
    # put down: the box over the target (short of its centre), lifted, in the reaching pose of its height
    yaw = wp.atan2(goal[1] - box0[1], goal[0] - box0[0])
    cy, sy = wp.cos(yaw), wp.sin(yaw)
    pd_box_xy = wp.vec2(goal[0] - put_down_back * cy, goal[1] - put_down_back * sy)
    box_pd = wp.vec3(pd_box_xy[0], pd_box_xy[1], goal[2] + put_down_lo + (put_down_hi - put_down_lo) * u2)
    cell_pd, in_table_pd = _table_cell(box_pd[2] - qpos[w, 2], kind, rows, reach_rise0, reach_step, reach_ok)
    rc_pd = reach_centre[cell_pd]
    pd_xy = pd_box_xy - rotate_z2(wp.vec2(rc_pd[0], rc_pd[1]), cy, sy)
    put_down = bool(False)
    if phase == PUT_DOWN:
        if in_table_pd:
            put_down = clear_of_furniture(pd_xy, 0.15, -1.0e9, w, slot_pos, slot_yaw, slot_dims, slot_rise, num_slots)
        if not put_down:
            phase = AT_TARGET  # else in the hands near the target
    # at the box: on the line from the layout's start to the box, facing it
    yaw_box = wp.atan2(to_box[1], to_box[0])
    standoff = 0.45 + 0.15 * u2
    norm = wp.max(wp.sqrt(to_box[0] * to_box[0] + to_box[1] * to_box[1]), 1e-6)
    near = wp.vec2(box0[0] - standoff * to_box[0] / norm, box0[1] - standoff * to_box[1] / norm)
    if phase == AT_BOX:  # the feet clear a pedestal
        if clear_of_furniture(near, 0.15, -1.0e9, w, slot_pos, slot_yaw, slot_dims, slot_rise, num_slots):
            _set_pose(qpos, w, near, yaw_quat(yaw_box))
    # in the hands: the first spot along the route whose footprint clears every furniture slot and whose box clears
    # every slot it does not pass over
    centre = hold_centre[kind]
    offset = rotate_z2(wp.vec2(centre[0], centre[1]), cy, sy)  # centre turned by yaw
    lo, width = 0.2, 0.5
    if phase == AT_TARGET:
        lo, width = 0.8, 0.15
    held = bool(False)
    pelvis = wp.vec2(0.0, 0.0)
    found = bool(False)
    ext = box_extent[kind]  # footprint radius, half height
    bottom = qpos[w, 2] + centre[2] - ext[1]  # m, the held box's underside
    for f in range(held_tries):
        x = u1 + float(f) / float(held_tries)
        frac = lo + width * (x - wp.floor(x))
        route = wp.vec2(box0[0] + frac * (goal[0] - box0[0]), box0[1] + frac * (goal[1] - box0[1]))
        pelvis_c = route - offset
        ok = clear_of_furniture(pelvis_c, held_radius, -1.0e9, w, slot_pos, slot_yaw, slot_dims, slot_rise, num_slots)
        ok = ok and clear_of_furniture(route, ext[0], bottom, w, slot_pos, slot_yaw, slot_dims, slot_rise, num_slots)
        if f == 0 or (ok and not found):  # argmax: the first clear spot, else the first spot
            pelvis = pelvis_c
        if ok:
            found = True
    held = (phase == HELD or phase == AT_TARGET) and found
    q = yaw_quat(yaw)
    if held:
        _pose(qpos, w, pelvis, q, hold_q, kind, joint_lo, joint_hi)
        _place_box(qpos, w, box_qpos, wp.vec3(pelvis[0] + offset[0], pelvis[1] + offset[1], qpos[w, 2] + centre[2]), q)
    if reach:
        _pose(qpos, w, reach_xy, yaw_quat(yaw_reach), reach_q, cell, joint_lo, joint_hi)
    if put_down:
        _pose(qpos, w, pd_xy, q, reach_q, cell_pd, joint_lo, joint_hi)
        _place_box(qpos, w, box_qpos, box_pd, q)
    return held or put_down
