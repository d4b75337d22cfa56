"""scene=front3d: the env on a tiny imported house (real 3D-FRONT file format, imported with decompose="hull").

The house (Y-up in the files, Z-up in ALAS): a 10 x 10 m floor, one wall, a chair at the origin
(facing world -Y), a bed at (-2.5, -2.5) and a desk (a climbable table) at (2.5, 2.5).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

trimesh = pytest.importorskip("trimesh")

from hydra import compose, initialize_config_dir  # noqa: E402
from test_front3d_import import _bed, _box, _chair  # noqa: E402

import alas.envs  # noqa: E402
import alas.train  # noqa: E402,F401 (registers the config schemas)
from alas.envs.geometry import point_rect_dist  # noqa: E402
from alas.envs.house_layouts import MissingCategoryError  # noqa: E402
from alas.envs.imported_scene import load_imported_scene, load_scene  # noqa: E402
from alas.envs.scene import SLOTS  # noqa: E402
from alas.scenes.front3d import import_house  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
N = 2
HALF = 5.0  # m, half side of the floor


def _write_house(root: Path, with_seats: bool = True) -> Path:
    models = {
        "chair-jid": (_chair, "Dining Chair", "Chair"),
        "bed-jid": (_bed, "King-size Bed", "Bed"),
        "desk-jid": (lambda: _box([1.2, 0.5, 0.6], [0, 0.25, 0]), "Desk", "Table"),
    }
    mdir = root / "3D-FUTURE-model"
    info = []
    for jid, (make, cat, sup) in models.items():
        (mdir / jid).mkdir(parents=True)
        make().export(mdir / jid / "raw_model.obj")
        info.append({"model_id": jid, "super-category": sup, "category": cat, "style": "Modern"})
    (mdir / "model_info.json").write_text(json.dumps(info))
    h = HALF
    floor = {
        "uid": "m-floor",
        "jid": "",
        "type": "Floor",
        "xyz": [-h, 0, -h, -h, 0, h, h, 0, h, h, 0, -h],
        "faces": [0, 1, 2, 0, 2, 3],
    }
    wall = {
        "uid": "m-wall",
        "jid": "",
        "type": "WallInner",
        "xyz": [-h, 0, -h, h, 0, -h, h, 2.8, -h, -h, 2.8, -h],
        "faces": [0, 1, 2, 0, 2, 3],
    }

    def child(ref, iid, pos):
        return {"ref": ref, "instanceid": iid, "pos": pos, "rot": [0, 0, 0, 1], "scale": [1, 1, 1]}

    children = [
        child("u-desk-jid", "desk/0", [2.5, 0, -2.5]),
        child("m-floor", "floor/0", [0, 0, 0]),
        child("m-wall", "wall/0", [0, 0, 0]),
    ]
    if with_seats:
        children += [child("u-chair-jid", "chair/0", [0, 0, 0]), child("u-bed-jid", "bed/0", [-2.5, 0, 2.5])]
    house = {
        "uid": "house-env",
        "furniture": [{"uid": f"u-{j}", "jid": j, "title": j} for j in models],
        "mesh": [floor, wall],
        "scene": {"room": [{"type": "Bedroom", "instanceid": "Bedroom-1", "children": children}]},
    }
    (root / "house.json").write_text(json.dumps(house))
    out = root / "scene"
    import_house(root / "house.json", mdir, out, room_id="Bedroom-1", decompose="hull")
    return out


@pytest.fixture(scope="module")
def house(tmp_path_factory):
    return _write_house(tmp_path_factory.mktemp("house"))


def compose_cfg(*overrides):
    with initialize_config_dir(config_dir=str(REPO / "cfg"), version_base=None):
        return compose("config", overrides=["task.layout.pool_size=8", *overrides])


def _env(task, path):
    return alas.envs.make_env(compose_cfg(f"task={task}", "scene=front3d", f"scene.path={path}"), N, "cpu", seed=0)


@pytest.fixture(scope="module")
def env_sit(house):
    return _env("sit", house)


@pytest.fixture(scope="module")
def env_follow(house):
    return _env("follow", house)


def test_default_scene_is_procedural():
    cfg = compose_cfg("task=sit")
    assert cfg.scene.name == "procedural"


@pytest.mark.parametrize("name", ["env_sit", "env_follow"])
@pytest.mark.slow
def test_steps_finite(name, request):
    env = request.getfixturevalue(name)
    scene = env.imported
    assert env.mj_model.nmesh == len(scene.floor_pieces) + len(scene.wall_pieces) + sum(
        len(o.pieces) for o in scene.objects
    )
    assert env.w_slot_pos.shape[1] == len(SLOTS) + len(scene.objects)
    assert env.contacts.num_slots == len(SLOTS) + len(scene.objects)
    g = torch.Generator().manual_seed(0)
    obs = env.get_observations()
    for _ in range(10):
        obs, rew, dones, extras = env.step(0.5 * torch.randn(N, env.num_actions, generator=g))
        for k in ("self", "env", "critic"):
            assert bool(torch.isfinite(obs[k]).all()), k
        assert bool(torch.isfinite(rew).all())
    assert not bool(env.rot.any())  # an imported house is never rotated


def test_sit_target_is_the_imported_seat(env_sit, house):
    objs = load_scene(house)["objects"]
    seats = {len(SLOTS) + j: o["sit_target"] for j, o in enumerate(objs) if o["category"] in ("chair", "bed")}
    assert len(seats) == 2
    p = env_sit.pool
    assert set(p.target_slot[:, 0].tolist()) <= set(seats)
    for slot, tgt in zip(p.target_slot[:, 0], p.target_pos[:, 0]):
        np.testing.assert_allclose(tgt, seats[int(slot)], atol=1e-5)
    # per world: the env's current target is its seat's sit_target
    for w in range(N):
        slot = int(env_sit.w_target_slot[w, 0])
        np.testing.assert_allclose(env_sit.w_target_pos[w, 0].numpy(), seats[slot], atol=1e-5)
    # the virtual slot carries the seat's oriented box: the sit target lies inside its footprint
    chair = next(len(SLOTS) + j for j, o in enumerate(objs) if o["category"] == "chair")
    dims = env_sit.w_slot_dims[0, chair].numpy()
    np.testing.assert_allclose(sorted(dims[:2]), sorted([0.44, 0.50]), atol=0.01)
    assert dims[2] == pytest.approx(0.96, abs=0.01)


def test_follow_paths_keep_clearance(env_follow):
    scene = env_follow.imported
    clearance = float(env_follow.cfg.layout.clearance)
    p = env_follow.pool
    for path in p.path[:, 0]:
        assert np.abs(path).max() < HALF
        for o in scene.objects:
            assert point_rect_dist(path.astype(np.float64), o.rect).min() >= clearance - 1e-6
    assert not bool(env_follow.w_path.isnan().any())


def test_scene_without_seat_raises(tmp_path):
    out = _write_house(tmp_path, with_seats=False)
    with pytest.raises(MissingCategoryError, match=r"task=sit.*scene\.json.*chair/armchair/sofa/bed"):
        _env("sit", out)


def test_unknown_room_and_climb_target(house):
    from alas.scenes.front3d import Front3DError

    with pytest.raises(Front3DError, match="Kitchen-2"):
        load_imported_scene(house, room="Kitchen-2")
    scene = load_imported_scene(house, room="Bedroom-1")
    desk = next(o for o in scene.objects if o.category == "table")
    np.testing.assert_allclose(desk.climb_target, [2.5, 2.5, 0.5], atol=0.02)
    np.testing.assert_allclose(desk.pos[:2], [2.5, 2.5], atol=1e-6)
