"""An imported 3D-FRONT house at run time: the ``scene.json`` loader and the ``ImportedScene`` the env builds from.

``tools/import_3dfront.py`` (``alas.scenes.front3d``) writes ``DIR/scene.json`` and convex OBJ pieces under
``DIR/pieces``; :func:`load_scene` validates the file, :func:`load_imported_scene` turns it into an
:class:`ImportedScene` (one room or the whole house) and :func:`load_scene_cfg` does that for a ``cfg.scene`` node.

All coordinates are world frame, Z up, metres; piece paths in ``scene.json`` are relative to ``DIR``. Each imported
object becomes a virtual slot (see ``alas.envs.scene``) described by its oriented bounding box in its facing frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from alas.scenes.convex import hull2d
from alas.scenes.front3d import CATEGORIES, Front3DError, read_json

SIT_CATEGORIES = ("chair", "armchair", "sofa", "bed")  # objects a Sit subtask may target (need a sit_target)
CLIMB_CATEGORIES = ("stool", "table", "cabinet", "bed")  # objects a Climb subtask may target (need a climb_target)


# ----------------------------------------------------------------------------- scene.json


def _check(cond: bool, path: Path, where: str, msg: str) -> None:
    if not cond:
        raise Front3DError(f"{path}: {where}: {msg}")


def _is_vec(x, n: int) -> bool:
    return (
        isinstance(x, list)
        and len(x) == n
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in x)
    )


def _check_pieces(entry: dict, root: Path, path: Path, where: str) -> None:
    pieces = entry.get("pieces")
    _check(
        isinstance(pieces, list) and len(pieces) > 0 and all(isinstance(p, str) for p in pieces),
        path,
        f"{where}.pieces",
        "expected a non-empty list of relative paths",
    )
    for k, p in enumerate(pieces):
        _check((root / p).is_file(), path, f"{where}.pieces[{k}]", f"file not found: {root / p}")


def _check_object(o, root: Path, path: Path, where: str) -> None:
    _check(isinstance(o, dict), path, where, "expected an object")
    _check(isinstance(o.get("jid"), str), path, f"{where}.jid", "expected a string")
    _check(o.get("category") in CATEGORIES, path, f"{where}.category", f"must be one of {CATEGORIES}")
    for key, n in (("bbox_min", 3), ("bbox_max", 3), ("facing", 2), ("pos", 3), ("scale", 3)):
        _check(_is_vec(o.get(key), n), path, f"{where}.{key}", f"expected {n} finite numbers, got {o.get(key)!r}")
    _check(all(a <= b for a, b in zip(o["bbox_min"], o["bbox_max"])), path, f"{where}.bbox_max", "must be >= bbox_min")
    _check(abs(math.hypot(*o["facing"]) - 1.0) < 1e-3, path, f"{where}.facing", "must be a unit XY vector")
    _check(_is_vec([o.get("yaw")], 1), path, f"{where}.yaw", "expected a finite number")
    for key in ("sit_target", "climb_target"):
        _check(o.get(key) is None or _is_vec(o.get(key), 3), path, f"{where}.{key}", "expected null or 3 numbers")
    _check_pieces(o, root, path, where)


def load_scene(scene_dir) -> dict:
    """Load and validate ``scene_dir/scene.json``; errors (:class:`Front3DError`) name the file and the field.

    All coordinates are world Z-up metres; piece paths are relative to ``scene_dir``.
    """
    root = Path(scene_dir)
    path = root / "scene.json"
    scene = read_json(path, "scene")
    _check(isinstance(scene, dict), path, "top level", "expected an object")
    for key in ("objects", "walls", "floor", "skipped", "warnings"):
        _check(isinstance(scene.get(key), list), path, key, "expected a list")
    _check("house" in scene, path, "house", "missing")
    for i, o in enumerate(scene["objects"]):
        _check_object(o, root, path, f"objects[{i}]")
    for key in ("walls", "floor"):
        for i, e in enumerate(scene[key]):
            _check(isinstance(e, dict), path, f"{key}[{i}]", "expected an object")
            _check_pieces(e, root, path, f"{key}[{i}]")
    return scene


# ----------------------------------------------------------------------------- the env's view of a house


def read_obj(path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float and triangle faces (F, 3) int of a plain OBJ file (``v`` / ``f`` lines)."""
    verts, faces = [], []
    for line in Path(path).read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            idx = [int(t.split("/")[0]) - 1 for t in line.split()[1:]]
            faces += [[idx[0], idx[i], idx[i + 1]] for i in range(1, len(idx) - 1)]
    return np.asarray(verts, dtype=np.float64).reshape(-1, 3), np.asarray(faces, dtype=np.int64).reshape(-1, 3)


def _pca_rect(xy: np.ndarray) -> np.ndarray:
    """(4, 2) tight rectangle around points (M, 2) along their principal axes (walls are thin slabs)."""
    c = xy.mean(0)
    _, vec = np.linalg.eigh(np.cov((xy - c).T) + 1e-12 * np.eye(2))
    loc = (xy - c) @ vec
    lo, hi = loc.min(0), loc.max(0)
    corners = np.array([[hi[0], hi[1]], [hi[0], lo[1]], [lo[0], lo[1]], [lo[0], hi[1]]])
    return corners @ vec.T + c


@dataclass
class ImportedObject:
    """One imported object as a virtual slot: its oriented bounding box in its facing frame.

    ``pos`` = centre of the box's bottom face (world), ``yaw`` = heading of +x = ``facing``
    (the procedural slot convention), ``dims`` = (depth along facing, width, height).
    """

    name: str
    category: str
    pos: np.ndarray  # (3,)
    yaw: float
    dims: np.ndarray  # (3,)
    sit_target: np.ndarray | None  # (3,) world, from scene.json
    climb_target: np.ndarray | None
    pieces: list  # absolute OBJ paths
    rect: np.ndarray  # (4, 2) floor footprint (the oriented box's)


@dataclass
class ImportedScene:
    """A loaded ``scene.json`` (one room or the whole house), ready for the env and the layout pools."""

    path: Path  # the scene.json file
    room: str | None
    objects: list[ImportedObject]
    floor_pieces: list
    wall_pieces: list
    floor_polys: list  # (H, 2) CCW convex XY outlines of the floor pieces
    wall_rects: list  # (4, 2) XY rectangles of the wall pieces
    bounds: np.ndarray  # (2, 2) XY min / max of the floor
    park_xy: tuple  # where unused procedural slots wait (beyond the house)

    def candidates(self, categories, target: str) -> list[int]:
        """Indices of objects of ``categories`` that have ``target`` (``sit_target`` / ``climb_target``)."""
        return [j for j, o in enumerate(self.objects) if o.category in categories and getattr(o, target) is not None]

    def counts(self) -> dict:
        out: dict = {}
        for o in self.objects:
            out[o.category] = out.get(o.category, 0) + 1
        return out


def load_imported_scene(path, room: str | None = None) -> ImportedScene:
    """Load ``path/scene.json`` (written by ``tools/import_3dfront.py``) for ``scene=front3d``.

    ``room`` keeps only the objects, walls and floors whose ``room`` field matches it. The
    house floor must be at z = 0 (3D-FRONT floors are at y = 0), where the plane floor is.
    """
    root = Path(path)
    data = load_scene(root)
    file = root / "scene.json"
    if room is not None:
        rooms = sorted({str(e.get("room")) for key in ("objects", "walls", "floor") for e in data[key]})
        if str(room) not in rooms:
            raise Front3DError(f"{file}: scene.room={room!r} not in the scene's rooms {rooms}")
        for key in ("objects", "walls", "floor"):
            data[key] = [e for e in data[key] if str(e.get("room")) == str(room)]
    if not data["floor"]:
        raise Front3DError(f"{file}: no floor pieces{f' in room {room!r}' if room else ''}: free floor is undefined")
    objects = []
    for i, o in enumerate(data["objects"]):
        pieces = [str(root / p) for p in o["pieces"]]
        v = np.concatenate([read_obj(p)[0] for p in pieces])
        yaw = float(np.arctan2(o["facing"][1], o["facing"][0]))
        c, s = np.cos(yaw), np.sin(yaw)
        loc = v[:, :2] @ np.array([[c, -s], [s, c]])  # world -> facing frame (rotate by -yaw)
        lo, hi = loc.min(0), loc.max(0)
        mid = (lo + hi) / 2
        xy = np.array([c * mid[0] - s * mid[1], s * mid[0] + c * mid[1]])
        dims = np.array([hi[0] - lo[0], hi[1] - lo[1], v[:, 2].max() - v[:, 2].min()])
        half = dims[:2] / 2
        corners = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * half
        rect = corners @ np.array([[c, s], [-s, c]]) + xy
        tgt = {
            k: (None if o.get(k) is None else np.asarray(o[k], dtype=np.float64))
            for k in ("sit_target", "climb_target")
        }
        objects.append(
            ImportedObject(
                name=str(o.get("instanceid") or o["jid"]),
                category=o["category"],
                pos=np.array([xy[0], xy[1], v[:, 2].min()]),
                yaw=yaw,
                dims=dims,
                sit_target=tgt["sit_target"],
                climb_target=tgt["climb_target"],
                pieces=pieces,
                rect=rect,
            )
        )
    floor_pieces = [str(root / p) for e in data["floor"] for p in e["pieces"]]
    wall_pieces = [str(root / p) for e in data["walls"] for p in e["pieces"]]
    floor_v = [read_obj(p)[0] for p in floor_pieces]
    top = max(float(v[:, 2].max()) for v in floor_v)
    if abs(top) > 0.05:
        raise Front3DError(f"{file}: the floor's top is at z = {top:.3f} m; scene=front3d expects it at z = 0")
    floor_polys = [v[hull2d(v[:, :2]), :2] for v in floor_v]
    wall_rects = [_pca_rect(read_obj(p)[0][:, :2]) for p in wall_pieces]
    floor_xy = np.concatenate([v[:, :2] for v in floor_v])
    bounds = np.stack([floor_xy.min(0), floor_xy.max(0)])
    hi = np.concatenate([floor_xy] + [r for r in wall_rects] + [o.rect for o in objects]).max(0)
    return ImportedScene(
        path=file,
        room=room,
        objects=objects,
        floor_pieces=floor_pieces,
        wall_pieces=wall_pieces,
        floor_polys=floor_polys,
        wall_rects=wall_rects,
        bounds=bounds,
        park_xy=(float(hi[0]) + 10.0, float(hi[1]) + 10.0),
    )


def load_scene_cfg(scene_cfg) -> ImportedScene | None:
    """The ``ImportedScene`` of a ``cfg.scene`` node (``name: front3d``), or None for the procedural room (``name:
    procedural``, or no node at all)."""
    name = "procedural" if scene_cfg is None else str(scene_cfg.name)
    if name == "procedural":
        return None
    if name != "front3d":
        raise ValueError(f"scene.name={name!r}: expected 'procedural' or 'front3d'")
    if not scene_cfg.path:
        raise ValueError(
            "scene=front3d needs scene.path=DIR (a folder holding scene.json from tools/import_3dfront.py)"
        )
    room = scene_cfg.room
    return load_imported_scene(scene_cfg.path, None if room is None else str(room))
