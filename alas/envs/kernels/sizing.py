"""Per-world sizes as a Warp function of the reset kernel: the counterpart of ``alas.envs.sizing.WorldSizer.apply``
(torch, the reference). Writes one world's slot geom sizes / offsets (+ AABB half sizes, bounding radii) and the box's
mass / inertia (+ the constants mujoco_warp derives from them) into mujoco_warp's per-world model fields. Metres,
kilograms, kg m^2.
"""

from __future__ import annotations

import warp as wp


@wp.func
def box_mass_of(dims: wp.vec3, density: float) -> float:
    """kg, a solid box of full sides ``dims`` m and ``density`` kg/m^3 (``scene.box_mass_inertia``)."""
    return density * (dims[0] * dims[1] * dims[2])


@wp.func
def size_world(
    w: int,
    masked: bool,  # the world is reset: its slot geoms, box mass, inertia and inverse weights change
    slot_dims: wp.array2d[wp.vec3],  # (N, S) m, full sides of the world's slots
    density: float,  # kg/m^3 of its box
    geom_slot: wp.array[int],  # (G,) slot of each slot geom
    a_pos: wp.array[wp.mat33],  # (G,) geom centre = a_pos @ dims + b_pos (slot frame)
    b_pos: wp.array[wp.vec3],
    a_size: wp.array[wp.mat33],  # (G,) geom half size = a_size @ dims + b_size
    b_size: wp.array[wp.vec3],
    geom0: int,  # model id of the first slot geom (slot geoms are contiguous)
    box_body: int,
    box_dof: int,  # qvel address of the box's free joint
    box_slot: int,
    geom_size_io: wp.array2d[wp.vec3],  # (N, ngeom)
    geom_pos_io: wp.array2d[wp.vec3],  # (N, ngeom)
    geom_aabb_io: wp.array3d[wp.vec3],  # (N, ngeom, 2) centre, half size
    geom_rbound_io: wp.array2d[float],  # (N, ngeom)
    body_mass_io: wp.array2d[float],  # (N, nbody)
    body_inertia_io: wp.array2d[wp.vec3],  # (N, nbody)
    body_subtreemass_io: wp.array2d[float],  # (N, nbody)
    body_invweight0_io: wp.array2d[wp.vec2],  # (N, nbody) 1/m, mean 1/I
    dof_invweight0_io: wp.array2d[float],  # (N, nv)
):
    """Size world ``w`` where ``masked``; every world's subtree masses follow its body masses (the box is a leaf,
    the world body holds the total), as the reference writes them for all worlds."""
    if masked:
        for g in range(geom_slot.shape[0]):
            d = slot_dims[w, geom_slot[g]]
            size = a_size[g] * d + b_size[g]
            geom_size_io[w, geom0 + g] = size
            geom_pos_io[w, geom0 + g] = a_pos[g] * d + b_pos[g]
            geom_aabb_io[w, geom0 + g, 1] = size  # box AABBs are centred (centre row stays 0)
            geom_rbound_io[w, geom0 + g] = wp.length(size)
        dims = slot_dims[w, box_slot]
        mass = box_mass_of(dims, density)
        sq = wp.cw_mul(dims, dims)
        inertia = mass / 12.0 * wp.vec3(sq[1] + sq[2], sq[0] + sq[2], sq[0] + sq[1])
        body_mass_io[w, box_body] = mass
        body_inertia_io[w, box_body] = inertia
        inv_m = 1.0 / mass
        inv_i = (1.0 / inertia[0] + 1.0 / inertia[1] + 1.0 / inertia[2]) / 3.0
        body_invweight0_io[w, box_body] = wp.vec2(inv_m, inv_i)
        for i in range(3):
            dof_invweight0_io[w, box_dof + i] = inv_m
            dof_invweight0_io[w, box_dof + 3 + i] = inv_i
    body_subtreemass_io[w, box_body] = body_mass_io[w, box_body]
    total = float(0.0)
    for b in range(body_mass_io.shape[1]):
        total += body_mass_io[w, b]
    body_subtreemass_io[w, 0] = total
