"""3D-FRONT / 3D-FUTURE scene importer: house JSON + model folders -> ``scene.json`` + convex OBJ pieces.

Frames and units
----------------
* 3D-FRONT / 3D-FUTURE data is **Y-up**, metres, right-handed. A 3D-FUTURE model is authored
  facing its local **+Z** axis (the front of a chair/sofa/bed points to +Z, the backrest or
  headboard is on the -Z side), standing on ``y = 0``.
* A room child places a model with ``v_yup = R(rot) @ (scale * v_local) + pos`` where ``rot``
  is a quaternion ``[x, y, z, w]``; all of this happens in the Y-up frame.
* ALAS is **Z-up**, metres, right-handed. The axis change is the proper rotation of +90 deg about
  X, ``(x, y, z)_yup -> (x, -z, y)_zup`` i.e. ``M = [[1,0,0],[0,0,-1],[0,1,0]]``, ``det M = +1``:
  handedness is preserved, so meshes keep their winding. Everything suffixed ``_w`` below is
  world-frame Z-up.
* ``facing_w`` is the model's local +Z rotated by the child's rotation and mapped to Z-up, projected
  on XY and normalised. An unrotated model faces world **-Y**. ``yaw`` (rad) is the heading about
  world +Z with ``facing_w = (sin yaw, -cos yaw)``; for upright rotations it equals the rotation
  angle about Y-up of the child's quaternion. Chairs/sofas face away from their backrest (checked
  geometrically; a mismatch is reported as a warning).

Outputs (``out_dir``)
---------------------
* ``scene.json`` (written atomically) - see :func:`alas.envs.imported_scene.load_scene` for the validated
  schema.
* ``pieces/*.obj`` - convex pieces in world Z-up coordinates (place them at the identity pose).
  Every piece is a closed convex hull with >= 4 non-coplanar vertices and outward winding.
* ``cache/<sha256>.npz`` (default cache dir) - local-frame decompositions keyed by the content
  hash of the mesh arrays + decomposition settings, so each 3D-FUTURE model is decomposed once.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import re
import warnings as _warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from alas.fileio import atomic_write_bytes
from alas.scenes.convex import (
    HULL_DIRECTIONS,
    HULL_MAX_POINTS,
    MIN_PIECE_VOLUME,
    DegenerateMeshError,
    check_solid,
    hull2d,
    valid_piece,
)

CATEGORIES = ("chair", "armchair", "sofa", "bed", "stool", "table", "cabinet", "other")
SIT_CATEGORIES = frozenset({"chair", "armchair", "sofa", "stool", "bed"})
CLIMB_CATEGORIES = frozenset({"stool", "table", "cabinet", "bed"})
BACKREST_CATEGORIES = frozenset({"chair", "armchair", "sofa"})

# 3D-FUTURE ``category`` -> task category. Keys are normalised with :func:`_norm_category`
# (lower case, single spaces, no spaces around "/").
CATEGORY_MAP = {
    "dining chair": "chair",
    "lounge chair/cafe chair/office chair": "chair",
    "lounge chair/book-chair/computer chair": "chair",
    "dressing chair": "chair",
    "classic chinese chair": "chair",
    "hanging chair": "chair",
    "folding chair": "chair",
    "armchair": "armchair",
    "three-seat/multi-seat sofa": "sofa",
    "three-seat/multi-person sofa": "sofa",
    "two-seat sofa": "sofa",
    "loveseat sofa": "sofa",
    "l-shaped sofa": "sofa",
    "lazy sofa": "sofa",
    "chaise longue sofa": "sofa",
    "u-shaped sofa": "sofa",
    "king-size bed": "bed",
    "single bed": "bed",
    "kids bed": "bed",
    "bunk bed": "bed",
    "bed frame": "bed",
    "couch bed": "bed",
    "footstool/sofastool/bed end stool/stool": "stool",
    "barstool": "stool",
    "bar stool": "stool",
    "dining table": "table",
    "coffee table": "table",
    "corner/side table": "table",
    "round end table": "table",
    "desk": "table",
    "dressing table": "table",
    "tea table": "table",
    "bar": "table",
    "nightstand": "cabinet",
    "wardrobe": "cabinet",
    "children cabinet": "cabinet",
    "drawer chest/corner cabinet": "cabinet",
    "sideboard/side cabinet/console table": "cabinet",
    "bookcase/jewelry armoire": "cabinet",
    "wine cabinet": "cabinet",
    "tv stand": "cabinet",
    "shelf": "cabinet",
    "shoe cabinet": "cabinet",
    "pendant lamp": "other",
    "ceiling lamp": "other",
    "floor lamp": "other",
    "wall lamp": "other",
    "others": "other",
}
# 3D-FUTURE ``super-category`` fallback for categories missing from CATEGORY_MAP (with a warning).
SUPER_CATEGORY_MAP = {
    "chair": "chair",
    "sofa": "sofa",
    "bed": "bed",
    "pier/stool": "stool",
    "table": "table",
    "cabinet/shelf/desk": "cabinet",
    "lighting": "other",
}

DECOMPOSE_METHODS = ("coacd", "hull")
COACD_SETTINGS = {
    "threshold": 0.05,
    "max_convex_hull": 24,
    "preprocess_mode": "auto",
    "resolution": 2000,
    "mcts_iterations": 150,
    "seed": 0,
}
CACHE_FORMAT = 1
SLAB_THICKNESS = 0.05  # m; floor / wall surfaces are extruded into convex slabs this thick
ARCH_TYPES = ("Floor", "Wall")
RAY_SPACING = 0.02  # m; downward ray grid spacing over the footprint (capped, see below)
RAY_MAX_PER_AXIS = 96
SURFACE_BIN = 0.02  # m; height histogram bin for top-surface detection
SEAT_MAX_FRACTION = 0.65  # seat of a backrest category lies in the lower 65% of its height
_YUP_TO_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


class Front3DError(ValueError):
    """Bad 3D-FRONT input or scene.json; the message names the file / item at fault."""


@dataclass
class Summary:
    """What :func:`import_house` wrote; ``counts`` is objects per task category."""

    scene_path: Path
    house: str
    room: str | None
    decompose: str
    counts: dict[str, int] = field(default_factory=dict)
    n_walls: int = 0
    n_floors: int = 0
    n_pieces: int = 0
    n_decomposed: int = 0
    n_cache_hits: int = 0
    skipped: list[dict] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def format(self) -> str:
        """Human-readable multi-line report."""
        lines = [
            f"scene: {self.scene_path}",
            f"house: {self.house}  room: {self.room or 'all'}",
            f"decomposition: {self.decompose} ({self.n_decomposed} decomposed, "
            f"{self.n_cache_hits} from cache), {self.n_pieces} convex pieces",
            f"walls: {self.n_walls}  floors: {self.n_floors}",
            "objects per category:",
        ]
        lines += [f"  {cat:9s} {n}" for cat, n in sorted(self.counts.items())]
        lines.append(f"skipped: {len(self.skipped)}")
        lines += [f"  {s['ref']} ({s.get('jid', '')}): {s['reason']}" for s in self.skipped]
        lines.append(f"warnings: {len(self.warnings)}")
        lines += [f"  {w}" for w in self.warnings]
        return "\n".join(lines)


# ----------------------------------------------------------------------------- file helpers


def read_json(path: Path, what: str):
    """Parse a JSON file; malformed JSON raises :class:`Front3DError` with file and position."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise Front3DError(f"{what} {path}: cannot read ({e})") from e
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise Front3DError(
            f"{what} {path}: malformed JSON at line {e.lineno} column {e.colno} (char {e.pos}): {e.msg}"
        ) from e


def _obj_bytes(verts: np.ndarray, faces: np.ndarray) -> bytes:
    """Minimal Wavefront OBJ (1-based faces) for a triangle mesh."""
    out = io.StringIO()
    np.savetxt(out, verts, fmt="v %.6f %.6f %.6f")
    np.savetxt(out, faces + 1, fmt="f %d %d %d")
    return out.getvalue().encode()


# ----------------------------------------------------------------------------- geometry


def quat_xyzw_to_matrix(q) -> np.ndarray:
    """Rotation matrix of a quaternion ``[x, y, z, w]`` (normalised here; zero norm raises)."""
    x, y, z, w = np.asarray(q, dtype=float)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not np.isfinite(n) or n < 1e-9:
        raise Front3DError(f"invalid rotation quaternion {list(q)}")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def yup_to_zup(v_yup: np.ndarray) -> np.ndarray:
    """Map points/vectors ``(..., 3)`` from Y-up to Z-up: ``(x, y, z) -> (x, -z, y)``."""
    return np.asarray(v_yup, dtype=float) @ _YUP_TO_ZUP.T


def child_transform_w(pos, rot, scale) -> np.ndarray:
    """4x4 affine taking 3D-FUTURE local (Y-up) model coordinates to world Z-up coordinates."""
    lin = np.asarray(_YUP_TO_ZUP @ quat_xyzw_to_matrix(rot) @ np.diag(np.asarray(scale, float)))
    T = np.eye(4)
    T[:3, :3] = lin
    T[:3, 3] = yup_to_zup(np.asarray(pos, dtype=float))
    return T


def _apply(T: np.ndarray, v: np.ndarray) -> np.ndarray:
    return v @ T[:3, :3].T + T[:3, 3]


# ----------------------------------------------------------------------------- ray casting


def first_hits_down_w(verts_w: np.ndarray, faces: np.ndarray, xy_w: np.ndarray) -> np.ndarray:
    """Height (m) of the highest surface hit by a vertical downward ray at each ``xy_w (R,2)``.

    Exact vertical ray casting (2D point-in-triangle on the XY projection + barycentric z);
    misses are NaN. Only triangles whose XY bounding box covers a ray are tested.
    """
    tri = verts_w[faces]
    grid_x, grid_y = np.unique(xy_w[:, 0]), np.unique(xy_w[:, 1])
    ix0 = np.searchsorted(grid_x, tri[:, :, 0].min(1) - 1e-9)
    ix1 = np.searchsorted(grid_x, tri[:, :, 0].max(1) + 1e-9)
    iy0 = np.searchsorted(grid_y, tri[:, :, 1].min(1) - 1e-9)
    iy1 = np.searchsorted(grid_y, tri[:, :, 1].max(1) + 1e-9)
    nx, ny = ix1 - ix0, iy1 - iy0
    count = nx * ny
    t = np.repeat(np.arange(len(tri)), count)
    k = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    gx, gy = ix0[t] + k % np.maximum(nx[t], 1), iy0[t] + k // np.maximum(nx[t], 1)
    px, py = grid_x[gx], grid_y[gy]
    a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    ok = np.abs(det) > 1e-14
    det = np.where(ok, det, 1.0)
    u = ((px - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (py - a[:, 1])) / det
    v = ((b[:, 0] - a[:, 0]) * (py - a[:, 1]) - (px - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
    hit = ok & (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9)
    z = a[:, 2] + u * (b[:, 2] - a[:, 2]) + v * (c[:, 2] - a[:, 2])
    grid = np.full((len(grid_y), len(grid_x)), -np.inf)
    np.maximum.at(grid, (gy[hit], gx[hit]), z[hit])
    lookup = grid[np.searchsorted(grid_y, xy_w[:, 1]), np.searchsorted(grid_x, xy_w[:, 0])]
    return np.where(np.isfinite(lookup), lookup, np.nan)


def _ray_grid_w(bmin_w: np.ndarray, bmax_w: np.ndarray) -> np.ndarray:
    """Cell-centre XY ray origins over the footprint, spacing ~RAY_SPACING (world, m)."""
    axes = []
    for lo, hi in zip(bmin_w[:2], bmax_w[:2]):
        n = int(np.clip(math.ceil((hi - lo) / RAY_SPACING), 8, RAY_MAX_PER_AXIS))
        axes.append(lo + (np.arange(n) + 0.5) * (hi - lo) / n)
    gx, gy = np.meshgrid(*axes)
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def dominant_surface(z: np.ndarray, z_max: float) -> tuple[float, np.ndarray] | None:
    """Most populated horizontal surface among hit heights ``z <= z_max`` (NaN = miss).

    Returns ``(height_m, mask of rays on that surface)``: the SURFACE_BIN histogram mode,
    refined as the median of the hits in that bin; ``None`` when no ray qualifies.
    """
    ok = np.isfinite(z) & (z <= z_max + 1e-9)
    if not ok.any():
        return None
    zs = z[ok]
    bins = np.floor((zs - zs.min()) / SURFACE_BIN).astype(int)
    counts = np.bincount(bins)
    mode = int(np.flatnonzero(counts == counts.max())[-1])  # ties -> the higher surface
    height = float(np.median(zs[bins == mode]))
    mask = ok & (np.abs(np.nan_to_num(z, nan=np.inf) - height) <= SURFACE_BIN)
    return height, mask


def _surface_point_w(xy_w: np.ndarray, mask: np.ndarray, height: float) -> list[float]:
    """Surface sample nearest to the centroid of the masked rays, at ``height`` (world, m)."""
    pts = xy_w[mask]
    c = pts[np.argmin(np.linalg.norm(pts - pts.mean(0), axis=1))]
    return [float(c[0]), float(c[1]), height]


# ----------------------------------------------------------------------------- categories


def _norm_category(name: str) -> str:
    return re.sub(r"\s*/\s*", "/", re.sub(r"\s+", " ", str(name).strip().lower()))


def map_category(raw: str | None, super_category: str | None = None) -> tuple[str, str | None]:
    """3D-FUTURE category (+ super-category fallback) -> ``(task category, warning or None)``."""
    key = _norm_category(raw or "")
    if key in CATEGORY_MAP:
        return CATEGORY_MAP[key], None
    sup = SUPER_CATEGORY_MAP.get(_norm_category(super_category or ""))
    if sup is not None:
        return sup, f"unknown category {raw!r}: mapped to {sup!r} by super-category {super_category!r}"
    return "other", f"unknown category {raw!r}: mapped to 'other'"


def load_model_info(models_dir: Path) -> dict[str, dict]:
    """``<models_dir>/model_info.json`` as ``{model_id: entry}`` ({} when the file is absent)."""
    path = Path(models_dir) / "model_info.json"
    if not path.exists():
        return {}
    data = read_json(path, "model_info")
    if not isinstance(data, list):
        raise Front3DError(f"model_info {path}: expected a list of entries, got {type(data).__name__}")
    return {str(e["model_id"]): e for e in data if isinstance(e, dict) and "model_id" in e}


def _model_entry(jid: str, models_dir: Path, info: dict[str, dict], furniture: dict) -> dict:
    """Category info for ``jid``: global model_info, else ``<jid>/model_info.json``, else furniture."""
    if jid in info:
        return info[jid]
    local = Path(models_dir) / jid / "model_info.json"
    if local.exists():
        data = read_json(local, "model_info")
        data = data[0] if isinstance(data, list) and data else data
        if isinstance(data, dict):
            return data
    return {
        "category": furniture.get("category") or furniture.get("title"),
        "super-category": furniture.get("super-category"),
    }


# ----------------------------------------------------------------------------- decomposition


def _decompose_local(verts: np.ndarray, faces: np.ndarray, method: str) -> list[np.ndarray]:
    """Convex piece vertex arrays of a local-frame mesh (``coacd`` or a single ``hull``)."""
    if method == "hull":
        return [verts]
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(verts, faces), **COACD_SETTINGS)
    return [np.asarray(v, dtype=float) for v, _ in parts]


def _cache_key(verts: np.ndarray, faces: np.ndarray, method: str) -> str:
    settings = {
        "method": method,
        "format": CACHE_FORMAT,
        "min_volume": MIN_PIECE_VOLUME,
        "hull_max_points": HULL_MAX_POINTS,
        "hull_directions": HULL_DIRECTIONS,
        **(COACD_SETTINGS if method == "coacd" else {}),
    }
    h = hashlib.sha256(np.ascontiguousarray(verts, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(faces, dtype="<i8").tobytes())
    h.update(json.dumps(settings, sort_keys=True).encode())
    return h.hexdigest()


def cached_pieces(verts, faces, method: str, cache_dir: Path, stats: dict) -> list[tuple]:
    """Local-frame convex pieces ``[(verts, faces)]``, decomposed once and cached on disk.

    ``stats`` counts ``decomposed`` / ``cache_hits``. The cache file is written atomically.
    """
    path = Path(cache_dir) / f"{_cache_key(verts, faces, method)}.npz"
    if path.exists():
        with np.load(path) as z:
            stats["cache_hits"] += 1
            return [(z[f"v{i}"], z[f"f{i}"]) for i in range(int(z["n"]))]
    pieces = []
    for pv in _decompose_local(verts, faces, method):
        try:
            pieces.append(valid_piece(pv))
        except DegenerateMeshError:
            continue
    buf = io.BytesIO()
    arrays = {f"v{i}": v for i, (v, _) in enumerate(pieces)} | {f"f{i}": f for i, (_, f) in enumerate(pieces)}
    np.savez(buf, n=len(pieces), **arrays)
    atomic_write_bytes(path, buf.getvalue())
    stats["decomposed"] += 1
    return pieces


def _transform_piece(T: np.ndarray, v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Apply the affine ``T`` to a convex piece, flipping winding for mirroring scales."""
    return _apply(T, v), (f[:, ::-1] if np.linalg.det(T[:3, :3]) < 0 else f)


def slab_pieces_w(verts_w: np.ndarray, faces: np.ndarray, down: bool) -> list[tuple]:
    """Convex slabs for an architectural surface mesh (floor / wall), world frame, metres.

    Triangles are grouped by plane; a plane group whose union is convex becomes one prism,
    otherwise each triangle does. Prisms extend SLAB_THICKNESS behind the surface (along
    -normal), or straight down (-Z) when ``down`` (floors).
    """
    tri = verts_w[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    keep = area2 > 2e-6
    tri, n, area2 = tri[keep], n[keep] / area2[keep, None], area2[keep]
    if down:
        n = np.where(n[:, 2:3] < 0, -n, n)
    keys = np.column_stack([np.round(n, 2), np.round(np.einsum("ij,ij->i", n, tri[:, 0]) / 0.005)])
    _, group = np.unique(keys, axis=0, return_inverse=True)
    pieces = []
    for g in np.unique(group):
        sel = np.flatnonzero(group.ravel() == g)
        extrude = np.array([0.0, 0.0, -SLAB_THICKNESS]) if down else -n[sel[0]] * SLAB_THICKNESS
        for poly in _convex_polygons(tri[sel], n[sel[0]], area2[sel].sum() / 2):
            try:
                pieces.append(valid_piece(np.vstack([poly, poly + extrude])))
            except DegenerateMeshError:
                continue
    return pieces


def _convex_polygons(tri: np.ndarray, normal: np.ndarray, area: float) -> list[np.ndarray]:
    """One convex polygon for coplanar triangles whose union is convex, else the triangles."""
    u = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(normal, u)
    pts = tri.reshape(-1, 3)
    p2 = np.column_stack([pts @ u, pts @ w])
    hull = hull2d(p2)
    if len(hull) >= 3:
        q = p2[hull]
        hull_area = 0.5 * abs(np.dot(q[:, 0], np.roll(q[:, 1], -1)) - np.dot(q[:, 1], np.roll(q[:, 0], -1)))
        if abs(hull_area - area) <= 1e-3 * area + 1e-6:
            return [pts[hull]]
    return list(tri)


# ----------------------------------------------------------------------------- metadata


def object_metadata_w(verts_w: np.ndarray, faces: np.ndarray, T: np.ndarray, category: str) -> dict:
    """bbox, facing, yaw, sit/climb targets (world Z-up, metres / rad) of a placed model mesh."""
    bmin, bmax = verts_w.min(0), verts_w.max(0)
    f3 = T[:3, :3] @ np.array([0.0, 0.0, 1.0])
    if np.linalg.norm(f3[:2]) < 1e-6:
        raise DegenerateMeshError("model +Z axis is vertical: facing undefined")
    facing = f3[:2] / np.linalg.norm(f3[:2])
    xy = _ray_grid_w(bmin, bmax)
    z = first_hits_down_w(verts_w, faces, xy)
    top = dominant_surface(z, float(bmax[2]))
    seat = top
    if category in BACKREST_CATEGORIES:
        seat = dominant_surface(z, float(bmin[2] + SEAT_MAX_FRACTION * (bmax[2] - bmin[2])))
    meta = {
        "bbox_min": bmin.tolist(),
        "bbox_max": bmax.tolist(),
        "facing": facing.tolist(),
        "yaw": float(math.atan2(facing[0], -facing[1])),
        "sit_target": None,
        "climb_target": None,
        "backrest_ahead": False,
    }
    if category in SIT_CATEGORIES and seat is not None:
        meta["sit_target"] = _surface_point_w(xy, seat[1], seat[0])
        meta["backrest_ahead"] = _backrest_ahead(xy, z, seat, facing)
    if category in CLIMB_CATEGORIES and top is not None:
        meta["climb_target"] = _surface_point_w(xy, top[1], top[0])
    return meta


def _backrest_ahead(xy: np.ndarray, z: np.ndarray, seat: tuple, facing: np.ndarray) -> bool:
    """True when geometry above the seat (the backrest) lies in front of it along ``facing``."""
    high = np.isfinite(z) & (z > seat[0] + 0.15)
    if high.sum() < 3:
        return False
    offset = xy[high].mean(0) - xy[seat[1]].mean(0)
    return bool(offset @ facing > 0.02)


# ----------------------------------------------------------------------------- house parsing


def _rooms(house: dict, house_path: Path, room_id: str | None) -> list[dict]:
    rooms = (house.get("scene") or {}).get("room")
    if not isinstance(rooms, list):
        raise Front3DError(f"house {house_path}: missing list scene.room[]")
    if room_id is None:
        return rooms
    chosen = [r for r in rooms if room_id in (r.get("instanceid"), r.get("type"))]
    if not chosen:
        ids = [r.get("instanceid") for r in rooms]
        raise Front3DError(f"house {house_path}: room {room_id!r} not found (rooms: {ids})")
    return chosen[:1]


def _child_pose(child: dict) -> tuple[list, list, list]:
    """``(pos, rot xyzw, scale)`` of a room child (Y-up), validated; raises on bad values."""
    pos = child.get("pos", [0.0, 0.0, 0.0])
    rot = child.get("rot", [0.0, 0.0, 0.0, 1.0])
    scale = child.get("scale", [1.0, 1.0, 1.0])
    for name, val, n in (("pos", pos, 3), ("rot", rot, 4), ("scale", scale, 3)):
        arr = np.asarray(val, dtype=float) if isinstance(val, list) else None
        if (
            arr is None
            or arr.shape != (n,)
            or not np.isfinite(arr).all()
            or (name == "rot" and np.linalg.norm(arr) < 1e-9)
        ):
            raise Front3DError(f"room child {child.get('instanceid')!r}: bad {name} {val!r}")
    return [float(x) for x in pos], [float(x) for x in rot], [float(x) for x in scale]


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", str(name)).strip("._") or "item"


def _load_model_mesh(obj_path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices/faces of a raw_model.obj (local Y-up, metres); degenerate meshes raise."""
    import trimesh

    with _warnings.catch_warnings():
        _warnings.simplefilter("ignore")
        mesh = trimesh.load(obj_path, force="mesh", skip_materials=True)
    verts = np.asarray(mesh.vertices, dtype=float)
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    if len(verts) < 4 or len(faces) == 0:
        raise DegenerateMeshError(f"{len(verts)} vertices / {len(faces)} faces")
    if not np.isfinite(verts).all():
        raise DegenerateMeshError("non-finite vertex coordinates")
    return verts, faces


def _arch_mesh_yup(mesh: dict) -> tuple[np.ndarray, np.ndarray]:
    """Vertices/faces of a house ``mesh[]`` entry (flat xyz / faces lists, Y-up world)."""
    verts = np.asarray(mesh.get("xyz", []), dtype=float)
    faces = np.asarray(mesh.get("faces", []), dtype=np.int64)
    if verts.size % 3 or faces.size % 3 or faces.size == 0 or verts.size == 0:
        raise DegenerateMeshError("xyz / faces lengths are not non-empty multiples of 3")
    verts, faces = verts.reshape(-1, 3), faces.reshape(-1, 3)
    if faces.min() < 0 or faces.max() >= len(verts) or not np.isfinite(verts).all():
        raise DegenerateMeshError("face index out of range or non-finite vertex")
    return verts, faces


class _Importer:
    """One import run: shared state (outputs, cache stats, warnings) for the helpers below."""

    def __init__(self, models_dir, out_dir, cache_dir, method, strict):
        self.models_dir, self.out_dir = Path(models_dir), Path(out_dir)
        self.cache_dir, self.method, self.strict = Path(cache_dir), method, strict
        self.stats = {"decomposed": 0, "cache_hits": 0}
        self.skipped, self.warnings, self.names = [], [], set()
        self.info = load_model_info(self.models_dir)
        self.n_pieces = 0

    def skip(self, child: dict, jid: str, reason: str) -> None:
        self.skipped.append(
            {"ref": child.get("ref"), "instanceid": child.get("instanceid"), "jid": jid, "reason": reason}
        )
        self.warnings.append(f"skipped {child.get('instanceid')!r} (jid={jid}): {reason}")

    def write_pieces(self, stem: str, pieces: list[tuple]) -> list[str]:
        """Write world-frame convex pieces as ``pieces/<stem>_<k>.obj``; returns relative paths."""
        name, k = _safe_name(stem), 1
        while name in self.names:
            name, k = f"{_safe_name(stem)}-{k}", k + 1
        self.names.add(name)
        rels = []
        for i, (v, f) in enumerate(pieces):
            rel = f"pieces/{name}_{i:02d}.obj"
            atomic_write_bytes(self.out_dir / rel, _obj_bytes(v, f))
            rels.append(rel)
        self.n_pieces += len(rels)
        return rels

    def furniture(self, child: dict, furn: dict, room: str) -> dict | None:
        """scene.json object entry for one furniture child, or None (skipped with a warning)."""
        jid = str(furn.get("jid") or "")
        obj_path = self.models_dir / jid / "raw_model.obj"
        if not jid or not obj_path.is_file():
            reason = f"model OBJ not found: {obj_path}"
            if self.strict:
                raise Front3DError(f"furniture jid={jid!r} (uid={furn.get('uid')!r}): {reason}")
            self.skip(child, jid, reason)
            return None
        entry = _model_entry(jid, self.models_dir, self.info, furn)
        raw = entry.get("category")
        category, warn = map_category(raw, entry.get("super-category"))
        try:
            pos, rot, scale = _child_pose(child)
            T = child_transform_w(pos, rot, scale)
            verts, faces = _load_model_mesh(obj_path)
            check_solid(_apply(T, verts))
            meta = object_metadata_w(_apply(T, verts), faces, T, category)
            pieces = [
                _transform_piece(T, v, f)
                for v, f in cached_pieces(verts, faces, self.method, self.cache_dir, self.stats)
            ]
            if not pieces:
                raise DegenerateMeshError("decomposition produced no valid convex piece")
        except DegenerateMeshError as e:
            self.skip(child, jid, f"degenerate mesh {obj_path}: {e}")
            return None
        if warn:
            self.warnings.append(f"jid={jid}: {warn}")
        if meta.pop("backrest_ahead"):
            self.warnings.append(
                f"jid={jid} ({category}): backrest is in front of the seat along "
                "+Z facing; model may not follow the 3D-FUTURE +Z-front convention"
            )
        return {
            "jid": jid,
            "uid": furn.get("uid"),
            "instanceid": child.get("instanceid"),
            "room": room,
            "category": category,
            "raw_category": raw,
            **meta,
            "pos": yup_to_zup(np.array(pos)).tolist(),
            "scale": scale,
            "pieces": self.write_pieces(str(child.get("instanceid") or jid), pieces),
        }

    def arch(self, child: dict, mesh: dict, room: str) -> dict | None:
        """scene.json wall / floor entry for a house mesh child (None when degenerate)."""
        uid = str(mesh.get("uid"))
        try:
            verts, faces = _arch_mesh_yup(mesh)
            T = child_transform_w(*_child_pose(child))
            verts_w = _apply(T, verts)
            pieces = slab_pieces_w(verts_w, faces, down="Floor" in str(mesh.get("type")))
        except DegenerateMeshError as e:
            self.skip(child, uid, f"degenerate {mesh.get('type')} mesh: {e}")
            return None
        if not pieces:
            self.skip(child, uid, f"{mesh.get('type')} mesh has no non-degenerate triangles")
            return None
        return {
            "uid": uid,
            "type": mesh.get("type"),
            "room": room,
            "bbox_min": verts_w.min(0).tolist(),
            "bbox_max": verts_w.max(0).tolist(),
            "pieces": self.write_pieces(f"{mesh.get('type')}_{uid}", pieces),
        }


def _resolve_method(decompose: str, warnings_out: list[str]) -> str:
    if decompose not in DECOMPOSE_METHODS:
        raise Front3DError(f"decompose must be one of {DECOMPOSE_METHODS}, got {decompose!r}")
    if decompose == "coacd":
        try:
            import coacd  # noqa: F401
        except ImportError:
            warnings_out.append("coacd is not installed: using a single convex hull per model")
            return "hull"
    return decompose


def import_house(
    house_json,
    models_dir,
    out_dir,
    room_id: str | None = None,
    decompose: str = "coacd",
    strict: bool = False,
    cache_dir=None,
) -> Summary:
    """Import a 3D-FRONT house (one room, or all rooms when ``room_id`` is None) into ``out_dir``.

    ``room_id`` matches a room's ``instanceid`` (or ``type``). ``strict=True`` turns a missing
    model folder / OBJ into an error; by default such furniture is skipped with a warning, and
    an error is raised only when no furniture is usable. ``cache_dir`` defaults to
    ``out_dir/cache``. Returns a :class:`Summary`; writes ``out_dir/scene.json`` atomically.
    """
    house_path, out_dir = Path(house_json), Path(out_dir)
    house = read_json(house_path, "house")
    if not isinstance(house, dict):
        raise Front3DError(f"house {house_path}: expected a JSON object at top level")
    pre_warnings: list[str] = []
    method = _resolve_method(decompose, pre_warnings)
    imp = _Importer(models_dir, out_dir, cache_dir or out_dir / "cache", method, strict)
    imp.warnings += pre_warnings
    furniture = {f.get("uid"): f for f in house.get("furniture", []) if isinstance(f, dict)}
    meshes = {m.get("uid"): m for m in house.get("mesh", []) if isinstance(m, dict)}
    objects, walls, floor = [], [], []
    for room in _rooms(house, house_path, room_id):
        rid = room.get("instanceid")
        for child in room.get("children", []):
            ref = child.get("ref")
            if ref in furniture:
                obj = imp.furniture(child, furniture[ref], rid)
                objects += [obj] if obj else []
            elif ref in meshes and any(t in str(meshes[ref].get("type")) for t in ARCH_TYPES):
                entry = imp.arch(child, meshes[ref], rid)
                target = floor if "Floor" in str(meshes[ref].get("type")) else walls
                target += [entry] if entry else []
            elif ref not in meshes:
                imp.skip(child, "", "ref not found in furniture[] or mesh[]")
    if not objects:
        reasons = "; ".join(f"{s['jid'] or s['ref']}: {s['reason']}" for s in imp.skipped) or "none"
        raise Front3DError(f"house {house_path}: no usable furniture (skipped: {reasons})")
    house_id = house.get("uid") or house_path.stem
    scene = {
        "house": house_id,
        "room": room_id,
        "decompose": method,
        "objects": objects,
        "walls": walls,
        "floor": floor,
        "skipped": imp.skipped,
        "warnings": imp.warnings,
    }
    scene_path = out_dir / "scene.json"
    atomic_write_bytes(scene_path, json.dumps(scene, indent=1).encode())
    counts: dict[str, int] = {}
    for o in objects:
        counts[o["category"]] = counts.get(o["category"], 0) + 1
    return Summary(
        scene_path=scene_path,
        house=house_id,
        room=room_id,
        decompose=method,
        counts=counts,
        n_walls=len(walls),
        n_floors=len(floor),
        n_pieces=imp.n_pieces,
        n_decomposed=imp.stats["decomposed"],
        n_cache_hits=imp.stats["cache_hits"],
        skipped=imp.skipped,
        warnings=imp.warnings,
    )
