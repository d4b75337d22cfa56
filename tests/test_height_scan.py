"""The height map's ray cast: ``kernels.height.cast_rays`` (primitive-only scenes) against ``mjw.rays`` (the
reference, called here on the same origins), and the fall back to ``mjw.rays`` where a mesh geom can be hit.
On CPU (MuJoCo-Warp's CPU device)."""

from __future__ import annotations

import mujoco
import mujoco_warp as mjw
import numpy as np
import pytest
import torch
import warp as wp
from conftest import compose_cfg

import alas.envs
from alas.envs.height_scan import RAY_TOP, HeightScan
from alas.envs.humanoid import HUMANOID_GEOM_GROUP
from alas.envs.kernels.height import cast_rays
from alas.envs.rotations import yaw_quat
from alas.envs.scene import ROOM_HALF, SLOT_ID, SLOTS
from alas.envs.sim import BatchedSim, SimCfg

N = 6


def reference(sim: BatchedSim, pnt: wp.array) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``mjw.rays`` straight down from ``pnt`` (N, R), seeing every group but the humanoid's: dist, geom, normal."""
    n, r = pnt.shape
    mask = [1] * 6
    mask[HUMANOID_GEOM_GROUP] = 0
    with wp.ScopedDevice(sim.wp_device):
        vec = wp.array(np.tile(np.float32([0, 0, -1]), (n, r, 1)), dtype=wp.vec3)
        dist, geom = wp.zeros((n, r), dtype=float), wp.zeros((n, r), dtype=int)
        normal = wp.zeros((n, r), dtype=wp.vec3)
        mjw.rays(sim.m, sim.d, pnt, vec, wp.types.vector(6, wp.uint8)(*mask), True, wp.full(r, -1, dtype=int), dist,
                 geom, normal)  # fmt: skip
    return dist.numpy(), geom.numpy(), normal.numpy()


def cast(scan: HeightScan, pnt: torch.Tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``scan.cast()`` from ``pnt`` (N, R, 3): dist, geom, normal."""
    scan._pnt_t.copy_(pnt)
    scan.cast()
    return scan.dist.numpy().copy(), scan._geom.numpy().copy(), scan._normal.numpy().copy()


def check_same(scan: HeightScan, pnt: torch.Tensor) -> np.ndarray:
    """``scan.cast()`` gives ``mjw.rays``' dist, geom and normal from ``pnt`` (N, R, 3); returns the hit geoms."""
    dist, geom, normal = cast(scan, pnt)
    ref_dist, ref_geom, ref_normal = reference(scan.sim, scan.pnt)
    np.testing.assert_array_equal(dist < 0, ref_dist < 0)
    np.testing.assert_allclose(dist, ref_dist, atol=1e-5)
    hit = ref_dist >= 0
    np.testing.assert_array_equal(geom[hit], ref_geom[hit])
    np.testing.assert_array_equal(geom[~hit], -1)
    np.testing.assert_allclose(normal[hit], ref_normal[hit], atol=1e-5)
    return ref_geom


@pytest.fixture(scope="module")
def env_lh1():
    return alas.envs.make_env(compose_cfg("task=lh1"), N, "cpu", seed=0)


def test_candidates_are_the_scene_geoms(env_lh1):
    scan, m = env_lh1.height_map, env_lh1.sim.mj_model
    assert scan.ray_geoms is not None  # boxes and the floor plane only: the fast cast
    np.testing.assert_array_equal(scan.ray_geoms, np.flatnonzero(m.geom_group != HUMANOID_GEOM_GROUP))
    assert len(scan.ray_geoms) < m.ngeom


def test_fast_cast_matches_mjw_rays(env_lh1):
    env = env_lh1
    s, scan, ids = env.sim, env.height_map, env.ids
    r = scan.grid.shape[0]
    g = torch.Generator().manual_seed(0)
    saved = (s.qpos.clone(), s.mocap_pos.clone(), s.mocap_quat.clone(), s.model_field("geom_size").clone())
    try:
        # every furniture slot in the room at a random yaw and resized a little per world; the box tumbled
        slots = list(range(1, len(SLOTS)))  # the furniture
        mocap = torch.as_tensor(ids.slot_mocap[slots])
        xy = (torch.rand(N, len(slots), 2, generator=g) * 2 - 1) * (ROOM_HALF - 1.5)
        s.mocap_pos[:, mocap, :2] = xy
        s.mocap_pos[:, mocap, 2] = 0.0
        s.mocap_quat[:, mocap] = yaw_quat(torch.rand(N, len(slots), generator=g) * 6.3)
        size = s.model_field("geom_size")
        g0 = int(ids.slot_geom_start[1])
        size[:, g0:] *= 1 + 0.2 * (torch.rand(N, size.shape[1] - g0, 1, generator=g) - 0.5)
        bq = ids.box_qpos
        box_xy = (torch.rand(N, 2, generator=g) * 2 - 1) * 3
        s.qpos[:, bq : bq + 2] = box_xy
        s.qpos[:, bq + 2] = 0.3 + torch.rand(N, generator=g)
        q = torch.randn(N, 4, generator=g)
        s.qpos[:, bq + 3 : bq + 7] = q / q.norm(dim=-1, keepdim=True)
        with wp.ScopedDevice(s.wp_device):
            mjw.kinematics(s.m, s.d)
        # origins: a fifth each over the box, over a piece of furniture, anywhere in the room, outside the walls
        # (some beyond the floor's rendered rectangle too), and at random heights (inside geoms, under tops)
        k = r // 5
        over = torch.cat(
            [
                box_xy[:, None] + 0.3 * torch.randn(N, k, 2, generator=g),
                xy[:, torch.randint(len(slots), (k,), generator=g)] + 0.4 * torch.randn(N, k, 2, generator=g),
                (torch.rand(N, k, 2, generator=g) * 2 - 1) * ROOM_HALF,
                (torch.rand(N, k, 2, generator=g) * 2 - 1) * 3 * ROOM_HALF,
                (torch.rand(N, r - 4 * k, 2, generator=g) * 2 - 1) * ROOM_HALF,
            ],
            1,
        )
        z = torch.full((N, r, 1), RAY_TOP)
        z[:, 4 * k :] = torch.rand(N, r - 4 * k, 1, generator=g) * RAY_TOP
        hit = check_same(scan, torch.cat([over, z], -1))
        # the rays did reach the box, the furniture, the walls and the floor
        box_geom = int(ids.slot_geom_start[SLOT_ID["box"]])
        assert (hit == box_geom).sum() > N and (hit == ids.floor_geom).sum() > N
        assert (hit > box_geom).sum() > 2 * N and np.isin(hit, ids.wall_geoms).any()
        # and the height map itself (the torch path) goes through the same cast
        heights = scan(torch.rand(N, generator=g) * 6.3)
        assert torch.isfinite(heights).all()
        check_same(scan, scan._pnt_t.clone())
    finally:
        s.qpos.copy_(saved[0]), s.mocap_pos.copy_(saved[1]), s.mocap_quat.copy_(saved[2])
        s.model_field("geom_size").copy_(saved[3])
        with wp.ScopedDevice(s.wp_device):
            mjw.kinematics(s.m, s.d)


def _sim(spec: mujoco.MjSpec, n: int = 3) -> BatchedSim:
    return BatchedSim(spec.compile(), SimCfg(device="cpu", num_envs=n, use_cuda_graph=False))


def _primitives() -> mujoco.MjSpec:
    """A floor, one free body per primitive type at tilted poses, an invisible box, one of an invisible material and
    one in the humanoid's group (all three over the others' spots: a ray through them must not stop)."""
    spec = mujoco.MjSpec()
    spec.add_material(name="clear", rgba=(1, 1, 1, 0))
    wb = spec.worldbody
    wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=(4, 4, 0.05))
    kinds = [
        (mujoco.mjtGeom.mjGEOM_BOX, (0.3, 0.2, 0.1)),
        (mujoco.mjtGeom.mjGEOM_SPHERE, (0.25, 0, 0)),
        (mujoco.mjtGeom.mjGEOM_CAPSULE, (0.1, 0.3, 0)),
        (mujoco.mjtGeom.mjGEOM_CYLINDER, (0.2, 0.15, 0)),
        (mujoco.mjtGeom.mjGEOM_ELLIPSOID, (0.3, 0.15, 0.2)),
    ]
    for i, (t, size) in enumerate(kinds):
        body = wb.add_body(pos=(i - 2.0, 0, 0.5), quat=(0.9, 0.3, 0.2, 0.1))
        body.add_freejoint()
        body.add_geom(type=t, size=size, group=2)
    box = mujoco.mjtGeom.mjGEOM_BOX
    wb.add_geom(name="clear_geom", type=box, size=(0.5, 0.5, 0.05), pos=(-2, 0, 1.5), rgba=(1, 1, 1, 0))
    wb.add_geom(name="clear_mat", type=box, size=(0.5, 0.5, 0.05), pos=(0, 0, 1.5), material="clear")
    wb.add_geom(name="body", type=box, size=(0.5, 0.5, 0.05), pos=(2, 0, 1.5), group=HUMANOID_GEOM_GROUP)
    return spec


def _origins(n: int, r: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(n, r, 2, generator=g) * torch.tensor([6.0, 1.0]) - torch.tensor([3.0, 0.5])
    return torch.cat([xy, torch.full((n, r, 1), RAY_TOP)], -1)


def test_every_primitive_type_and_the_eliminated_geoms():
    sim = _sim(_primitives())
    scan = HeightScan(sim, 7, 0.1)
    m = sim.mj_model
    seen = [i for i in range(m.ngeom) if m.geom(i).name not in ("clear_geom", "clear_mat", "body")]
    np.testing.assert_array_equal(scan.ray_geoms, seen)  # the floor and the five bodies; not the three above them
    hit = check_same(scan, _origins(sim.num_envs, 49, 1))
    assert set(np.unique(hit[hit >= 0])) == set(seen), np.unique(hit)


def test_a_mesh_geom_keeps_mjw_rays():
    spec = _primitives()
    v = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0, 0.5, 0], [0, 0, 0.8]], dtype=np.float64)
    f = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3]])
    spec.add_mesh(name="tet", uservert=v.flatten().tolist(), userface=f.flatten().tolist())
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="tet", pos=(1, 0, 1.0))
    sim = _sim(spec)
    scan = HeightScan(sim, 7, 0.1)
    assert scan.ray_geoms is None
    hit = check_same(scan, _origins(sim.num_envs, 49, 2))
    assert (hit == sim.mj_model.ngeom - 1).any()  # the mesh was hit


def test_rotation_matrices_give_the_same_hits_as_quaternions():
    """mujoco_warp 4.0 keeps a geom's orientation as ``geom_xmat``, 4.1 as ``geom_xquat``: the cast takes either."""
    sim = _sim(_primitives())
    scan = HeightScan(sim, 7, 0.1)
    scan._pnt_t.copy_(_origins(sim.num_envs, 49, 3))
    shape = sim.d.geom_xpos.shape  # (N, ngeom)
    xquat, xmat = np.zeros((*shape, 4)), np.zeros((*shape, 9))
    if hasattr(sim.d, "geom_xquat"):
        xquat[:] = sim.d.geom_xquat.numpy()
        for idx in np.ndindex(shape):
            mujoco.mju_quat2Mat(xmat[idx], xquat[idx])
    else:
        xmat[:] = sim.d.geom_xmat.numpy().reshape(*shape, 9)
        for idx in np.ndindex(shape):
            mujoco.mju_mat2Quat(xquat[idx], xmat[idx])
    rotations = (wp.array(xquat, dtype=wp.quat), wp.array(xmat.reshape(*shape, 3, 3), dtype=wp.mat33))
    out = []
    for rot in rotations:
        dist, geom, normal = (wp.zeros_like(a) for a in (scan._dist, scan._geom, scan._normal))
        wp.launch(
            cast_rays,
            dim=dist.shape,
            inputs=[
                sim.m.geom_type,
                sim.m.geom_size,
                sim.d.geom_xpos,
                rot,
                scan._pnt,
                wp.vec3(0, 0, -1),
                scan._ray_geoms,
            ],  # fmt: skip
            outputs=[dist, geom, normal],
        )
        out.append((dist.numpy(), geom.numpy(), normal.numpy()))
    assert (out[0][0] >= 0).sum() > 20  # the rays hit the bodies and the floor
    np.testing.assert_allclose(out[1][0], out[0][0], atol=1e-5)
    np.testing.assert_array_equal(out[1][1], out[0][1])
    np.testing.assert_allclose(out[1][2], out[0][2], atol=1e-4)  # float32 rotations converted one way
