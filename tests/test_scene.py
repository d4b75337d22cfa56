"""Scene slots: the affine form of the slot geoms, and per-world sizes written into the simulator."""

import numpy as np
import torch
from conftest import compose_cfg

import alas.envs
from alas.envs.scene import SLOT_GEOMS, SLOTS, slot_geom_affine, slot_geoms


def test_affine_slot_geoms_match_the_formulas():
    geom_slot, a_pos, b_pos, a_size, b_size = slot_geom_affine()
    assert len(geom_slot) == sum(len(SLOT_GEOMS[s]) for s in SLOTS)
    dims = np.random.default_rng(0).uniform(0.1, 2.5, (5, len(SLOTS), 3))
    for s, slot in enumerate(SLOTS):
        sel = geom_slot == s
        pos, size = slot_geoms(slot, dims[:, s])  # (5, G_s, 3)
        np.testing.assert_allclose(np.einsum("gij,nj->ngi", a_pos[sel], dims[:, s]) + b_pos[sel], pos, atol=1e-12)
        np.testing.assert_allclose(np.einsum("gij,nj->ngi", a_size[sel], dims[:, s]) + b_size[sel], size, atol=1e-12)


def test_reset_writes_each_worlds_furniture_sizes_into_the_model():
    env = alas.envs.make_env(compose_cfg("task=lh2"), 3, "cpu", seed=1)
    gsize, gpos = env.sim.model_field("geom_size"), env.sim.model_field("geom_pos")
    rbound = env.sim.model_field("geom_rbound")
    for s, slot in enumerate(SLOTS):
        g0, k = int(env.ids.slot_geom_start[s]), int(env.ids.slot_ngeom[s])
        pos, size = slot_geoms(slot, env.w_slot_dims[:, s].numpy())
        torch.testing.assert_close(gsize[:, g0 : g0 + k], torch.as_tensor(size, dtype=torch.float32))
        torch.testing.assert_close(gpos[:, g0 : g0 + k], torch.as_tensor(pos, dtype=torch.float32))
        torch.testing.assert_close(
            rbound[:, g0 : g0 + k], torch.linalg.norm(torch.as_tensor(size, dtype=torch.float32), dim=-1)
        )
    # the box's mass and inertia follow its per-world size
    b = int(env.ids.slot_body[0])
    dims = env.w_slot_dims[:, 0]
    mass = env.sim.model_field("body_mass")[:, b]
    assert torch.allclose(mass, env.layouts.density[env.layout] * dims.prod(-1))
    assert len(set(mass.tolist())) > 1  # worlds differ


def test_scene_without_self_collision_keeps_every_pair_with_the_room():
    """``build_scene_spec(self_collision=False)`` (``sim.self_collision``): mujoco_warp's broadphase visits the same
    humanoid-furniture, humanoid-box, humanoid-wall and object pairs as with self-collision, and no pair of two
    humanoid geoms."""
    import mujoco_warp as mjw

    from alas.envs.humanoid import HUMANOID_GEOM_GROUP
    from alas.envs.scene import build_scene_spec

    on, off = build_scene_spec().compile(), build_scene_spec(self_collision=False).compile()
    hum = on.geom_group == HUMANOID_GEOM_GROUP
    pairs_on = mjw.put_model(on).nxn_geom_pair_filtered.numpy()  # (P, 2) geom ids
    pairs_off = mjw.put_model(off).nxn_geom_pair_filtered.numpy()
    self_pair = hum[pairs_on[:, 0]] & hum[pairs_on[:, 1]]
    assert self_pair.sum() > 0 and (hum[pairs_on[:, 0]] != hum[pairs_on[:, 1]]).sum() > 0
    assert sorted(map(tuple, pairs_off)) == sorted(map(tuple, pairs_on[~self_pair]))
