"""The procedural room: floor, walls and fixed object slots compiled once into the model.

Every model holds every slot; a task's layout moves the slots it does not use
to a parking spot outside the room (``PARK_XY``), where nothing collides with them.

Slot frames: each furniture slot is a mocap body whose origin is the centre of
its footprint on the floor it stands on (z = its support height), +x = the
direction a seated person faces (``facing``), yaw about +z. Its geoms are boxes
whose sizes and offsets are set per world from the slot's ``dims`` (metres):

| slot      | dims (3,)                          | geoms                                      |
|-----------|------------------------------------|--------------------------------------------|
| box       | full side lengths (x, y, z)        | one free box (group 2), 100 kg/m^3         |
| pedestal  | (depth, width, height)             | one block (carry curriculum support)       |
| platform  | (depth, width, height)             | one block (climb target, stool/cabinet)    |
| chair     | (depth, width, seat height)        | seat block, backrest                       |
| armchair  | (depth, width, seat height)        | seat block, backrest, two armrests         |
| sofa      | (depth, length, seat height)       | seat block, backrest, two arms             |
| bed       | (length, width, mattress height)   | mattress block, headboard                  |

Geom groups: 0 = static scene (floor, walls, furniture), 1 = humanoid, 2 = the
movable box. Height-map rays see groups 0 and 2.

Imported houses (``scene=front3d``, see :mod:`alas.envs.imported_scene`): the model
additionally holds every convex OBJ piece of a 3D-FRONT import (``alas.scenes.front3d``)
as a static mesh geom (group 0) on the world body at the identity pose (pieces are
already in world coordinates; MuJoCo collides a mesh as its convex hull, and the
pieces are convex). The procedural room walls are left out (the house has its own,
classified as walls by the contact classifier; the house floor slabs are visual and
seen by the height-map rays but do not collide: the plane floor at z = 0 is the ground). The procedural slots are all
still compiled (the box carries; the rest stay parked beyond the house). Each imported
object is a *virtual slot* ``len(SLOTS) + j``: fixed pose and size (never resized),
described by its oriented bounding box in its facing frame (``ImportedObject``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
import torch

from alas.envs.humanoid import HumanoidCfg, add_floor_and_options, build_humanoid_spec, disable_self_collision
from alas.envs.imported_scene import ImportedScene, read_obj

SCENE_GROUP, BOX_GROUP = 0, 2
ROOM_HALF = 6.0  # m: the room is a 12 x 12 m square centred at the origin
WALL_THICK, WALL_HEIGHT = 0.1, 2.5
PARK_XY = (30.0, 30.0)  # unused slots wait here, 3 m apart
BOX_DENSITY = 100.0  # kg/m^3, light cardboard-like boxes
BACKREST_THICK, BACKREST_HEIGHT = 0.08, 0.45  # above the seat
ARM_THICK, ARM_HEIGHT = 0.10, 0.20  # armrest width / height above the seat
HEADBOARD_THICK, HEADBOARD_HEIGHT = 0.08, 0.45  # above the mattress

FURNITURE = ("pedestal", "platform", "chair", "armchair", "sofa", "bed")
SLOTS = ("box",) + FURNITURE
SLOT_ID = {s: i for i, s in enumerate(SLOTS)}
SLOT_RISE = tuple(  # m a slot reaches above its height dims[2]: the backrests of seats, the headboard of beds
    BACKREST_HEIGHT if s in ("chair", "armchair", "sofa") else HEADBOARD_HEIGHT if s == "bed" else 0.0 for s in SLOTS
)
CATEGORY = {
    "box": "box",
    "pedestal": "pedestal",
    "platform": "platform",
    "chair": "chair",
    "armchair": "armchair",
    "sofa": "sofa",
    "bed": "bed",
}
# geom names of each slot, in the order ``slot_geoms`` lays them out
SLOT_GEOMS = {
    "box": ("box",),
    "pedestal": ("pedestal_block",),
    "platform": ("platform_block",),
    "chair": ("chair_seat", "chair_back"),
    "armchair": ("armchair_seat", "armchair_back", "armchair_arm_l", "armchair_arm_r"),
    "sofa": ("sofa_seat", "sofa_back", "sofa_arm_l", "sofa_arm_r"),
    "bed": ("bed_mattress", "bed_head"),
}


def park_position(slot: str, origin=PARK_XY) -> np.ndarray:
    """(3,) world position where an unused slot waits (outside the room, on the floor)."""
    i = SLOT_ID[slot]
    return np.array([origin[0] + 3.0 * i, origin[1], 0.0])


def slot_geoms(slot: str, dims):
    """Geom centres (N, G, 3) in the slot frame and half sizes (N, G, 3) for ``dims`` (N, 3).

    Accepts a torch tensor (any device) or a numpy array (returned as numpy).
    For the free box the centre is the body origin.
    """
    as_numpy = not isinstance(dims, torch.Tensor)
    d = torch.as_tensor(np.asarray(dims, dtype=np.float64)) if as_numpy else dims
    a, b, h = d[:, 0], d[:, 1], d[:, 2]
    z = torch.zeros_like(a)

    def v(*c):
        parts = [torch.as_tensor(x, dtype=d.dtype, device=d.device) for x in c]
        return torch.stack(torch.broadcast_tensors(*parts), -1)

    if slot == "box":
        pos, size = v(z, z, z)[:, None], (d / 2)[:, None]
    elif slot in ("pedestal", "platform"):
        pos, size = v(z, z, h / 2)[:, None], v(a / 2, b / 2, h / 2)[:, None]
    elif slot == "bed":  # a = length along x (head at -x), b = width
        pos = torch.stack([v(z, z, h / 2), v(-a / 2 - HEADBOARD_THICK / 2, z, (h + HEADBOARD_HEIGHT) / 2)], 1)
        size = torch.stack([v(a / 2, b / 2, h / 2), v(z + HEADBOARD_THICK / 2, b / 2, (h + HEADBOARD_HEIGHT) / 2)], 1)
    else:  # seats: a = depth along x (back at -x), b = width along y, h = seat height
        back_h = h + BACKREST_HEIGHT
        pos = [v(z, z, h / 2), v(-a / 2 + BACKREST_THICK / 2, z, back_h / 2)]
        size = [v(a / 2, b / 2, h / 2), v(z + BACKREST_THICK / 2, b / 2, back_h / 2)]
        if slot in ("armchair", "sofa"):
            arm_h = h + ARM_HEIGHT
            for side in (1.0, -1.0):
                pos.append(v(z, side * (b / 2 + ARM_THICK / 2), arm_h / 2))
                size.append(v(a / 2, z + ARM_THICK / 2, arm_h / 2))
        pos, size = torch.stack(pos, 1), torch.stack(size, 1)
    return (pos.numpy(), size.numpy()) if as_numpy else (pos, size)


def slot_geom_affine() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``slot_geoms`` of every slot as affine maps of the slot's dims, in ``SLOT_GEOMS`` order.

    Returns ``geom_slot`` (G,) slot index of each geom, ``A_pos`` (G, 3, 3), ``b_pos`` (G, 3),
    ``A_size`` (G, 3, 3), ``b_size`` (G, 3) with centre = A_pos @ dims + b_pos and half size
    = A_size @ dims + b_size. Every formula in ``slot_geoms`` is affine in the dims, so
    evaluating it at 0 and at the unit vectors recovers the maps exactly.
    """
    basis = np.concatenate([np.zeros((1, 3)), np.eye(3)])
    slots, a_pos, b_pos, a_size, b_size = [], [], [], [], []
    for s, slot in enumerate(SLOTS):
        pos, size = slot_geoms(slot, basis)  # (4, G_s, 3)
        slots += [s] * pos.shape[1]
        b_pos.append(pos[0]), b_size.append(size[0])
        a_pos.append(np.stack([pos[j + 1] - pos[0] for j in range(3)], -1))  # (G_s, 3, 3)
        a_size.append(np.stack([size[j + 1] - size[0] for j in range(3)], -1))
    return (
        np.array(slots),
        np.concatenate(a_pos),
        np.concatenate(b_pos),
        np.concatenate(a_size),
        np.concatenate(b_size),
    )


def seat_top(slot: str, dims: np.ndarray) -> np.ndarray:
    """Height (...,) of the sitting / standing surface above the slot origin."""
    return np.asarray(dims, dtype=np.float64)[..., 2]


# Reference dims (median furniture sizes) used to compile the model; worlds override them.
DEFAULT_DIMS = {
    "box": (0.4, 0.4, 0.4),
    "pedestal": (0.5, 0.5, 0.4),
    "platform": (1.2, 1.2, 0.3),
    "chair": (0.5, 0.5, 0.46),
    "armchair": (0.6, 0.6, 0.45),
    "sofa": (0.9, 2.1, 0.42),
    "bed": (2.05, 1.4, 0.5),
}


@dataclass
class SceneIds:
    """Ids into the compiled model that envs need (all numpy int arrays)."""

    slot_body: np.ndarray  # (S,) body id of each slot
    slot_mocap: np.ndarray  # (S,) mocap id of each slot (-1 for the free box)
    slot_geom_start: np.ndarray  # (S,) first geom id of each slot (geoms are contiguous)
    slot_ngeom: np.ndarray  # (S,) geoms per slot
    box_qpos: int  # qpos address of the box's free joint
    box_qvel: int
    floor_geom: int
    wall_geoms: np.ndarray  # (4,) procedural room walls; an imported house: its wall pieces
    # imported houses only (empty otherwise): house floor pieces, and the geoms of each imported
    # object (virtual slot len(SLOTS) + j owns geoms [object_geom_start[j], + object_ngeom[j]))
    extra_floor_geoms: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    object_geom_start: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    object_ngeom: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


def build_scene_spec(
    humanoid: HumanoidCfg | None = None,
    imported: ImportedScene | None = None,
    self_collision: bool = True,
    grasp_welds: bool = False,
) -> mujoco.MjSpec:
    """Humanoid + room + every slot, with ALAS's physics options.

    ``self_collision=False``: the humanoid's geoms do not collide with each other (``disable_self_collision``).
    ``grasp_welds``: the two inactive hand-box welds of Carry's weld grasp (``alas.envs.grasp``).

    With ``imported`` the room walls are replaced by the house's pieces (see the module docstring)
    and unused slots park at ``imported.park_xy``.
    """
    spec = add_floor_and_options(build_humanoid_spec(humanoid))
    if not self_collision:
        disable_self_collision(spec)
    wb = spec.worldbody
    walls = (
        []
        if imported is not None
        else [
            (ROOM_HALF, 0, WALL_THICK / 2, ROOM_HALF),
            (-ROOM_HALF, 0, WALL_THICK / 2, ROOM_HALF),
            (0, ROOM_HALF, ROOM_HALF, WALL_THICK / 2),
            (0, -ROOM_HALF, ROOM_HALF, WALL_THICK / 2),
        ]
    )
    for i, (x, y, sx, sy) in enumerate(walls):
        wb.add_geom(
            name=f"wall{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=(x, y, WALL_HEIGHT / 2),
            size=(sx, sy, WALL_HEIGHT / 2),
            group=SCENE_GROUP,
            rgba=(0.85, 0.82, 0.75, 0.25),
        )  # translucent: cameras outside the room still see in
    colors = {
        "pedestal": (0.5, 0.5, 0.55, 1),
        "platform": (0.45, 0.35, 0.25, 1),
        "chair": (0.6, 0.3, 0.2, 1),
        "armchair": (0.3, 0.45, 0.6, 1),
        "sofa": (0.35, 0.5, 0.35, 1),
        "bed": (0.7, 0.7, 0.85, 1),
    }
    park = PARK_XY if imported is None else imported.park_xy
    for slot in SLOTS:
        pos, size = slot_geoms(slot, np.asarray([DEFAULT_DIMS[slot]]))
        pos, size = pos[0], size[0]
        if slot == "box":
            body = wb.add_body(name="box", pos=park_position("box", park) + (0, 0, DEFAULT_DIMS["box"][2] / 2))
            body.add_freejoint(name="box_root")
            body.add_geom(
                name="box",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=size[0],
                group=BOX_GROUP,
                density=BOX_DENSITY,
                condim=3,
                friction=(1.0, 0.005, 0.0001),
                rgba=(0.8, 0.6, 0.3, 1),
            )
            continue
        body = wb.add_body(name=slot, pos=park_position(slot, park), mocap=True)
        for name, p, s in zip(SLOT_GEOMS[slot], pos, size):
            body.add_geom(
                name=name,
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=p,
                size=s,
                group=SCENE_GROUP,
                condim=3,
                friction=(1.0, 0.005, 0.0001),
                rgba=colors[slot],
            )
    if imported is not None:
        _add_imported(spec, imported)
    if grasp_welds:
        from alas.envs.grasp import add_grasp_welds

        add_grasp_welds(spec)
    return spec


def _add_imported(spec: mujoco.MjSpec, imp: ImportedScene) -> None:
    """Every piece of the house as a static mesh geom on the world body (names: see ``scene_ids``)."""
    groups = [("hfloor", imp.floor_pieces, (0.75, 0.72, 0.68, 1)), ("hwall", imp.wall_pieces, (0.85, 0.82, 0.75, 1))]
    groups += [(f"obj{j}_", o.pieces, (0.55, 0.45, 0.4, 1)) for j, o in enumerate(imp.objects)]
    for prefix, pieces, rgba in groups:
        for k, piece in enumerate(pieces):
            v, f = read_obj(piece)
            name = f"{prefix}{k}"
            spec.add_mesh(name=name, uservert=v.flatten().tolist(), userface=f.flatten().tolist())
            # the house floor is seen by the height-map rays but does not collide: the plane floor (z = 0) is the
            # ground, and a second coplanar floor would double every foot contact
            solid = 0 if prefix == "hfloor" else 1
            spec.worldbody.add_geom(
                name=name,
                type=mujoco.mjtGeom.mjGEOM_MESH,
                meshname=name,
                group=SCENE_GROUP,
                condim=3,
                friction=(1.0, 0.005, 0.0001),
                rgba=rgba,
                contype=solid,
                conaffinity=solid,
            )


def scene_ids(m: mujoco.MjModel, imported: ImportedScene | None = None) -> SceneIds:
    """Look up every id ``SceneIds`` holds; raises if the model lacks a slot."""
    body = np.array([m.body(s).id for s in SLOTS])
    start = np.array([m.geom(SLOT_GEOMS[s][0]).id for s in SLOTS])
    n = np.array([len(SLOT_GEOMS[s]) for s in SLOTS])
    for s, g0, k in zip(SLOTS, start, n):
        assert [m.geom(g0 + j).name for j in range(k)] == list(SLOT_GEOMS[s]), f"slot {s} geoms not contiguous"
    jnt = m.joint("box_root").id
    extra = {}
    if imported is None:
        walls = np.array([m.geom(f"wall{i}").id for i in range(4)])
    else:
        walls = np.array([m.geom(f"hwall{k}").id for k in range(len(imported.wall_pieces))], dtype=np.int64)
        extra["extra_floor_geoms"] = np.array(
            [m.geom(f"hfloor{k}").id for k in range(len(imported.floor_pieces))], dtype=np.int64
        )
        extra["object_geom_start"] = np.array(
            [m.geom(f"obj{j}_0").id for j in range(len(imported.objects))], dtype=np.int64
        )
        extra["object_ngeom"] = np.array([len(o.pieces) for o in imported.objects], dtype=np.int64)
    return SceneIds(
        slot_body=body,
        slot_mocap=m.body_mocapid[body].copy(),
        slot_geom_start=start,
        slot_ngeom=n,
        box_qpos=int(m.jnt_qposadr[jnt]),
        box_qvel=int(m.jnt_dofadr[jnt]),
        floor_geom=m.geom("floor").id,
        wall_geoms=walls,
        **extra,
    )


def box_mass_inertia(dims: torch.Tensor, density: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mass (N,) kg and principal inertia (N, 3) of solid boxes with full sides ``dims`` (N, 3) m and ``density``
    (N,) kg/m^3."""
    mass = density * dims.prod(-1)
    sq = dims**2
    inertia = mass[:, None] / 12.0 * torch.stack([sq[:, 1] + sq[:, 2], sq[:, 0] + sq[:, 2], sq[:, 0] + sq[:, 1]], -1)
    return mass, inertia
