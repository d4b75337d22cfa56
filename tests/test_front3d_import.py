"""3D-FRONT importer on a tiny house written in the real file format (Y-up, metres)."""

from __future__ import annotations

import importlib.util
import json
import math

import numpy as np
import pytest

trimesh = pytest.importorskip("trimesh")

from alas.envs.imported_scene import load_scene  # noqa: E402
from alas.scenes.front3d import Front3DError, import_house  # noqa: E402

HAS_COACD = importlib.util.find_spec("coacd") is not None

# Chair (local Y-up, front = +Z): seat 0.50 wide (x) x 0.44 deep (z), top at y=0.46;
# backrest on the -Z edge, 0.05 thick, up to y=0.96; four legs.
SEAT_W, SEAT_D, SEAT_TOP, BACK_T, BACK_TOP = 0.50, 0.44, 0.46, 0.05, 0.96
BED_W, BED_L, BED_TOP = 1.6, 2.0, 0.5
STOOL_R, STOOL_H = 0.18, 0.45
Q90_Y = [0.0, math.sin(math.pi / 4), 0.0, math.cos(math.pi / 4)]  # +90 deg about Y-up


def _box(extents, center):
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(center))


def _chair():
    parts = [
        _box([SEAT_W, 0.05, SEAT_D], [0, SEAT_TOP - 0.025, 0]),
        _box([SEAT_W, BACK_TOP - SEAT_TOP, BACK_T], [0, (SEAT_TOP + BACK_TOP) / 2, -SEAT_D / 2 + BACK_T / 2]),
    ]
    for sx in (-1, 1):
        for sz in (-1, 1):
            parts.append(
                _box(
                    [0.04, SEAT_TOP - 0.05, 0.04],
                    [sx * (SEAT_W / 2 - 0.02), (SEAT_TOP - 0.05) / 2, sz * (SEAT_D / 2 - 0.02)],
                )
            )
    return trimesh.util.concatenate(parts)


def _bed():
    return trimesh.util.concatenate(
        [_box([BED_W, BED_TOP, BED_L], [0, BED_TOP / 2, 0]), _box([BED_W, 1.1, 0.08], [0, 0.55, -BED_L / 2 - 0.04])]
    )


def _stool():
    cyl = trimesh.creation.cylinder(radius=STOOL_R, height=STOOL_H, sections=32)
    cyl.apply_transform(trimesh.transformations.rotation_matrix(-math.pi / 2, [1, 0, 0]))
    cyl.apply_translation([0, STOOL_H / 2, 0])
    return cyl


def _flat():
    return trimesh.Trimesh(
        vertices=[[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]], faces=[[0, 1, 2], [0, 2, 3]], process=False
    )


MODELS = {  # jid -> (mesh factory, 3D-FUTURE category, super-category)
    "chair-jid": (_chair, "Dining Chair", "Chair"),
    "bed-jid": (_bed, "King-size Bed", "Bed"),
    "stool-jid": (_stool, "Footstool / Sofastool / Bed End Stool / Stool", "Pier/Stool"),
    "ufo-jid": (lambda: _box([0.5, 0.5, 0.5], [0, 0.25, 0]), "Hover Pod", "Others"),
    "flat-jid": (_flat, "Coffee Table", "Table"),
}


def _write_models(root):
    info = []
    for jid, (make, cat, sup) in MODELS.items():
        (root / jid).mkdir(parents=True)
        make().export(root / jid / "raw_model.obj")
        info.append({"model_id": jid, "super-category": sup, "category": cat, "style": "Modern"})
    (root / "model_info.json").write_text(json.dumps(info))


def _child(ref, iid, pos, rot=(0, 0, 0, 1), scale=(1, 1, 1)):
    return {"ref": ref, "instanceid": iid, "pos": list(pos), "rot": list(rot), "scale": list(scale)}


def _house_dict():
    furniture = [{"uid": f"u-{jid}", "jid": jid, "title": jid} for jid in MODELS]
    furniture.append({"uid": "u-gone", "jid": "gone-jid", "title": "missing chair"})
    floor = {
        "uid": "m-floor",
        "jid": "",
        "type": "Floor",
        "xyz": [-3, 0, -3, -3, 0, 3, 3, 0, 3, 3, 0, -3],
        "faces": [0, 1, 2, 0, 2, 3],
    }
    wall = {
        "uid": "m-wall",
        "jid": "",
        "type": "WallInner",
        "xyz": [-3, 0, -3, 3, 0, -3, 3, 2.8, -3, -3, 2.8, -3],
        "faces": [0, 1, 2, 0, 2, 3],
    }
    children = [
        _child("u-chair-jid", "chair/a", [0, 0, 0]),
        _child("u-chair-jid", "chair/b", [2.0, 0, 1.0], Q90_Y, [1.2, 1.2, 1.2]),
        _child("u-bed-jid", "bed/0", [-2.0, 0, 2.0]),
        _child("u-stool-jid", "stool/0", [1.0, 0, -1.0]),
        _child("u-ufo-jid", "ufo/0", [-1.0, 0, -2.0]),
        _child("u-flat-jid", "flat/0", [0, 0, 2.5]),
        _child("u-gone", "gone/0", [0, 0, -2.5]),
        _child("m-floor", "floor/0", [0, 0, 0]),
        _child("m-wall", "wall/0", [0, 0, 0]),
    ]
    return {
        "uid": "house-test",
        "furniture": furniture,
        "mesh": [floor, wall],
        "scene": {"room": [{"type": "LivingRoom", "instanceid": "LivingRoom-1", "children": children}]},
    }


@pytest.fixture
def dataset(tmp_path):
    models = tmp_path / "3D-FUTURE-model"
    _write_models(models)
    house = tmp_path / "house.json"
    house.write_text(json.dumps(_house_dict()))
    return house, models, tmp_path / "out"


@pytest.fixture
def imported(dataset):
    house, models, out = dataset
    summary = import_house(house, models, out, room_id="LivingRoom-1", decompose="hull")
    scene = load_scene(out)
    return summary, scene, {o["instanceid"]: o for o in scene["objects"]}, dataset


def _centre(o):
    return (np.array(o["bbox_min"]) + np.array(o["bbox_max"])) / 2


def test_positions_yaw_and_seat_heights(imported):
    summary, scene, objs, _ = imported
    assert summary.counts == {"chair": 2, "bed": 1, "stool": 1, "other": 1}
    a, b = objs["chair/a"], objs["chair/b"]
    # (x, y, z)_yup -> (x, -z, y)_zup; chair bbox spans y in [0, 0.96] (scaled by 1.2 for chair b)
    np.testing.assert_allclose(_centre(a), [0, 0, BACK_TOP / 2], atol=0.01)
    np.testing.assert_allclose(_centre(b), [2.0, -1.0, 1.2 * BACK_TOP / 2], atol=0.01)
    np.testing.assert_allclose(
        np.array(b["bbox_max"]) - b["bbox_min"], [1.2 * SEAT_D, 1.2 * SEAT_W, 1.2 * BACK_TOP], atol=0.01
    )
    assert a["yaw"] == pytest.approx(0.0, abs=1e-6)
    assert b["yaw"] == pytest.approx(math.pi / 2, abs=1e-6)
    np.testing.assert_allclose(b["pos"], [2.0, -1.0, 0.0])
    assert a["sit_target"][2] == pytest.approx(SEAT_TOP, abs=0.01)
    assert b["sit_target"][2] == pytest.approx(1.2 * SEAT_TOP, abs=0.01)
    # Seat area not under the backrest: local z in [-D/2 + T, D/2] -> centre 0.025 m forward.
    fwd = (BACK_T / 2) * 1.2
    np.testing.assert_allclose(b["sit_target"][:2], [2.0 + fwd, -1.0], atol=0.015)
    assert a["climb_target"] is None and b["climb_target"] is None
    bed = objs["bed/0"]
    np.testing.assert_allclose(bed["climb_target"], [-2.0, -2.0, BED_TOP], atol=0.02)
    assert bed["sit_target"][2] == pytest.approx(BED_TOP, abs=0.01)


def test_facing_of_rotated_chair(imported):
    _, _, objs, _ = imported
    np.testing.assert_allclose(objs["chair/a"]["facing"], [0.0, -1.0], atol=1e-6)  # local +Z -> world -Y
    np.testing.assert_allclose(objs["chair/b"]["facing"], [1.0, 0.0], atol=1e-6)  # rotated 90 deg
    b = objs["chair/b"]
    # chairs face away from the backrest: the backrest lies on the -X side of chair b
    assert _centre(b)[0] < b["sit_target"][0]


def test_stool_climb_target_at_top(imported):
    _, _, objs, _ = imported
    stool = objs["stool/0"]
    np.testing.assert_allclose(stool["climb_target"], [1.0, 1.0, STOOL_H], atol=0.015)
    np.testing.assert_allclose(stool["sit_target"], stool["climb_target"], atol=1e-9)
    np.testing.assert_allclose(stool["bbox_max"], [1 + STOOL_R, 1 + STOOL_R, STOOL_H], atol=0.005)


def test_bad_items_skipped_or_warned(imported):
    summary, scene, objs, _ = imported
    ufo = objs["ufo/0"]
    assert ufo["category"] == "other" and ufo["raw_category"] == "Hover Pod"
    assert any("Hover Pod" in w and "'other'" in w for w in scene["warnings"])
    skipped = {s["jid"]: s["reason"] for s in summary.skipped}
    assert "degenerate" in skipped["flat-jid"] and "gone-jid" in skipped
    assert "raw_model.obj" in skipped["gone-jid"]
    assert any("flat-jid" in w and "degenerate" in w for w in summary.warnings)
    assert "flat/0" not in objs and "gone/0" not in objs


def test_walls_floor_and_pieces_are_mujoco_meshes(imported):
    mujoco = pytest.importorskip("mujoco")
    summary, scene, objs, (_, _, out) = imported
    (floor,), (wall,) = scene["floor"], scene["walls"]
    assert len(floor["pieces"]) == 1 and len(wall["pieces"]) == 1
    fl = trimesh.load(out / floor["pieces"][0], force="mesh")
    np.testing.assert_allclose(fl.bounds, [[-3, -3, -0.05], [3, 3, 0]], atol=1e-6)
    wl = trimesh.load(out / wall["pieces"][0], force="mesh")  # wall at z=-3 (Y-up) -> y=+3
    np.testing.assert_allclose(wl.bounds, [[-3, 3, 0], [3, 3.05, 2.8]], atol=1e-6)
    pieces = [p for e in scene["objects"] + scene["floor"] + scene["walls"] for p in e["pieces"]]
    assert len(pieces) == summary.n_pieces
    assets = "".join(f'<mesh name="m{i}" file="{p}"/>' for i, p in enumerate(pieces))
    geoms = "".join(f'<geom type="mesh" mesh="m{i}"/>' for i in range(len(pieces)))
    xml = f'<mujoco><compiler meshdir="{out}"/><asset>{assets}</asset><worldbody>{geoms}</worldbody></mujoco>'
    model = mujoco.MjModel.from_xml_string(xml)
    assert model.nmesh == len(pieces)
    for p in pieces:
        m = trimesh.load(out / p, force="mesh")
        assert m.is_watertight and m.volume > 0 and len(m.vertices) >= 4


def test_cache_reused_on_second_import(imported):
    summary, _, _, (house, models, out) = imported
    assert summary.n_decomposed == 4 and summary.n_cache_hits == 1  # two chairs share one model
    cache = sorted((out / "cache").glob("*.npz"))
    mtimes = [c.stat().st_mtime_ns for c in cache]
    again = import_house(house, models, out, room_id="LivingRoom-1", decompose="hull")
    assert again.n_decomposed == 0 and again.n_cache_hits == 5
    assert [c.stat().st_mtime_ns for c in cache] == mtimes
    assert not [p for p in out.rglob("*.tmp")]


def test_malformed_json_names_file_and_position(tmp_path):
    bad = tmp_path / "house.json"
    bad.write_text('{"furniture": [,]}')
    with pytest.raises(Front3DError, match=r"house\.json.*line 1 column 16"):
        import_house(bad, tmp_path, tmp_path / "out", decompose="hull")


def test_missing_obj_strict_raises(dataset):
    house, models, out = dataset
    with pytest.raises(Front3DError, match=r"gone-jid.*raw_model\.obj"):
        import_house(house, models, out, decompose="hull", strict=True)


def test_nothing_usable_raises(dataset):
    house, models, out = dataset
    data = json.loads(house.read_text())
    data["scene"]["room"][0]["children"] = [
        c for c in data["scene"]["room"][0]["children"] if c["ref"] in ("u-gone", "m-floor")
    ]
    house.write_text(json.dumps(data))
    with pytest.raises(Front3DError, match="no usable furniture.*gone-jid"):
        import_house(house, models, out, decompose="hull")


def test_unknown_room_and_bad_scene_json(imported):
    _, _, _, (house, models, out) = imported
    with pytest.raises(Front3DError, match="Bedroom-9.*LivingRoom-1"):
        import_house(house, models, out, room_id="Bedroom-9", decompose="hull")
    scene = json.loads((out / "scene.json").read_text())
    scene["objects"][1]["bbox_min"] = [0, "x", 0]
    (out / "scene.json").write_text(json.dumps(scene))
    with pytest.raises(Front3DError, match=r"scene\.json: objects\[1\]\.bbox_min"):
        load_scene(out)


@pytest.mark.skipif(not HAS_COACD, reason="coacd not installed")
@pytest.mark.slow
def test_coacd_decomposition_of_chair(dataset):
    house, models, out = dataset
    data = json.loads(house.read_text())
    data["scene"]["room"][0]["children"] = [
        c for c in data["scene"]["room"][0]["children"] if c["instanceid"] == "chair/b"
    ]
    house.write_text(json.dumps(data))
    summary = import_house(house, models, out, decompose="coacd")
    assert summary.decompose == "coacd" and summary.n_decomposed == 1
    (chair,) = load_scene(out)["objects"]
    assert len(chair["pieces"]) >= 2  # seat and backrest are not one hull
    assert chair["sit_target"][2] == pytest.approx(1.2 * SEAT_TOP, abs=0.01)
    for p in chair["pieces"]:
        m = trimesh.load(out / p, force="mesh")
        assert m.is_watertight and m.volume > 0


def test_backwards_authored_chair_is_flagged():
    from alas.scenes.front3d import _apply, child_transform_w, object_metadata_w

    mesh = _chair()
    mesh.apply_transform(trimesh.transformations.rotation_matrix(math.pi, [0, 1, 0]))  # backrest at +Z
    T = child_transform_w([0, 0, 0], [0, 0, 0, 1], [1, 1, 1])
    meta = object_metadata_w(_apply(T, np.asarray(mesh.vertices)), np.asarray(mesh.faces), T, "chair")
    assert meta["backrest_ahead"]
    assert meta["sit_target"][2] == pytest.approx(SEAT_TOP, abs=0.01)
