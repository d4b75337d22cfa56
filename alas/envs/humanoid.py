"""The SMPL-topology humanoid, built in code with ``mujoco.MjSpec``.

Topology (fixed): 24 bodies with SMPL names, a free root at ``Pelvis`` and three
hinges ``<Body>_x``, ``<Body>_y``, ``<Body>_z`` about the body's local axes at
every other body: 23 x 3 = 69 hinge DoF, ``nq = 76``, ``nv = 75``, 69 position
actuators in joint order.

Frames and units: Z up, x forward, y left (the SMPL-humanoid convention of
PHC/ProtoMotions); metres, kilograms, radians. Rest pose (``qpos0``) is a
T-pose (arms along +-y) standing with the feet on ``z = 0``.

Geometry comes from anthropometric fractions of body height (segment lengths)
and body mass (segment masses, de Leva 1996 adjusted to SMPL's split of the
trunk), so ``height`` and ``mass`` are parameters. Capsules for limbs and
trunk, boxes for feet and toes, a sphere for the head.

All humanoid geoms live in geom group ``HUMANOID_GEOM_GROUP`` so scene ray casts
can leave them out.

Run ``python -m alas.envs.humanoid --out humanoid.xml [--height H --mass M]`` to
write an MJCF (humanoid on a floor) for MuJoCo's viewer.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

HUMANOID_GEOM_GROUP = 1  # scene geoms use group 0 (static) and 2 (movable objects)

# Kinematic tree: (body, parent). Order = SMPL order used for joints and actuators.
SMPL_TREE: tuple[tuple[str, str | None], ...] = (
    ("Pelvis", None),
    ("L_Hip", "Pelvis"),
    ("L_Knee", "L_Hip"),
    ("L_Ankle", "L_Knee"),
    ("L_Toe", "L_Ankle"),
    ("R_Hip", "Pelvis"),
    ("R_Knee", "R_Hip"),
    ("R_Ankle", "R_Knee"),
    ("R_Toe", "R_Ankle"),
    ("Torso", "Pelvis"),
    ("Spine", "Torso"),
    ("Chest", "Spine"),
    ("Neck", "Chest"),
    ("Head", "Neck"),
    ("L_Thorax", "Chest"),
    ("L_Shoulder", "L_Thorax"),
    ("L_Elbow", "L_Shoulder"),
    ("L_Wrist", "L_Elbow"),
    ("L_Hand", "L_Wrist"),
    ("R_Thorax", "Chest"),
    ("R_Shoulder", "R_Thorax"),
    ("R_Elbow", "R_Shoulder"),
    ("R_Wrist", "R_Elbow"),
    ("R_Hand", "R_Wrist"),
)
BODY_NAMES: tuple[str, ...] = tuple(b for b, _ in SMPL_TREE)
ACTUATED_BODIES: tuple[str, ...] = BODY_NAMES[1:]
AXES = ("x", "y", "z")
JOINT_NAMES: tuple[str, ...] = tuple(f"{b}_{a}" for b in ACTUATED_BODIES for a in AXES)
NUM_DOF = len(JOINT_NAMES)  # 69

# Bodies that may touch the ground/furniture without it counting as a fall.
FOOT_BODIES = ("L_Ankle", "L_Toe", "R_Ankle", "R_Toe")
HAND_BODIES = ("L_Wrist", "L_Hand", "R_Wrist", "R_Hand")

# Joint ranges in degrees for the LEFT side / centre bodies. Right-side ranges
# are mirrored for x and z (roll, yaw flip sign under the sagittal mirror).
# Sign conventions: +y rotation pitches the child forward for the trunk
# (lean forward) and backward for the legs (knee flexion > 0, hip flexion < 0).
_RANGES_DEG: dict[str, tuple[tuple[float, float], ...]] = {
    "Hip": ((-30, 60), (-140, 30), (-45, 45)),
    "Knee": ((-5, 5), (-2, 150), (-10, 10)),
    "Ankle": ((-30, 30), (-50, 45), (-30, 30)),
    "Toe": ((-10, 10), (-45, 45), (-10, 10)),
    "Torso": ((-30, 30), (-30, 60), (-40, 40)),
    "Spine": ((-30, 30), (-30, 60), (-40, 40)),
    "Chest": ((-30, 30), (-30, 60), (-40, 40)),
    "Neck": ((-40, 40), (-50, 70), (-60, 60)),
    "Head": ((-30, 30), (-30, 30), (-40, 40)),
    "Thorax": ((-20, 20), (-20, 20), (-30, 30)),
    "Shoulder": ((-120, 60), (-90, 90), (-120, 60)),
    "Elbow": ((-10, 10), (-90, 90), (-150, 5)),
    "Wrist": ((-60, 60), (-60, 60), (-30, 30)),
    "Hand": ((-20, 20), (-20, 20), (-20, 20)),
}


def _kind(body: str) -> str:
    return body[2:] if body[:2] in ("L_", "R_") else body


def joint_range_rad(body: str) -> np.ndarray:
    """(3, 2) joint range of ``body``'s x, y, z hinges in radians, mirrored for R_ bodies."""
    r = np.deg2rad(np.asarray(_RANGES_DEG[_kind(body)], dtype=np.float64))
    if body.startswith("R_"):
        r[[0, 2]] = -r[[0, 2], ::-1]
    return r


@dataclass
class PDGroup:
    """Gains (N m/rad, N m s/rad) and torque limit (N m) of a joint group."""

    kp: float
    kd: float
    torque_limit: float


@dataclass
class HumanoidCfg:
    """Parameters of the built-in humanoid (defaults: a mean adult). ``make_env`` sets the two drive-integration
    fields from ``cfg.sim`` (``pd_natural_freq``, ``joint_damping_frac``)."""

    height: float = 1.72  # m, overall standing height
    mass: float = 70.0  # kg, total mass
    # armature per hinge = kp / (2 pi f)^2, whatever the link's inertia (docs/design/physics_rate.md)
    pd_natural_freq: float = 10.0  # Hz, stable explicit PD at 120 Hz physics; the 60 Hz default env sets 5
    joint_damping_frac: float = 0.0  # passive hinge damping / its PD group's kd; 0: none
    friction: float = 1.0  # sliding friction of every humanoid geom
    hand_friction: float = 1.5  # hands grip boxes harder (carry)
    # kind -> PD group name; gains per group
    pd: dict[str, PDGroup] = field(
        default_factory=lambda: {
            "leg": PDGroup(800.0, 80.0, 1000.0),  # Hip, Knee, Ankle
            "toe": PDGroup(500.0, 50.0, 500.0),
            "trunk": PDGroup(1000.0, 100.0, 500.0),  # Torso, Spine, Chest
            "neck": PDGroup(500.0, 50.0, 250.0),  # Neck, Head
            "shoulder": PDGroup(500.0, 50.0, 1000.0),  # Thorax, Shoulder
            "elbow": PDGroup(500.0, 50.0, 250.0),
            "hand": PDGroup(300.0, 30.0, 250.0),  # Wrist, Hand
        }
    )
    # Default standing pose, degrees, LEFT/centre values; R mirrored like ranges.
    stand_pose_deg: dict[str, tuple[float, float, float]] = field(
        default_factory=lambda: {
            "Shoulder": (-75.0, 0.0, 0.0),  # arms down with 15 deg abduction: clears the trunk
            "Elbow": (0.0, 0.0, -15.0),  # slight flexion
        }
    )
    mjcf_path: str | None = None  # load an external MJCF with SMPL joint names instead


def pd_armature(cfg: HumanoidCfg, body: str) -> float:
    """Armature (kg m^2) of ``body``'s hinges: kp / omega^2 with omega = 2 pi ``cfg.pd_natural_freq``."""
    return cfg.pd[PD_GROUP_OF_KIND[_kind(body)]].kp / (2 * np.pi * cfg.pd_natural_freq) ** 2


def joint_damping(cfg: HumanoidCfg, body: str) -> float:
    """Passive damping (N m s/rad) of ``body``'s hinges: ``cfg.joint_damping_frac`` x its PD group's kd."""
    return cfg.joint_damping_frac * cfg.pd[PD_GROUP_OF_KIND[_kind(body)]].kd


PD_GROUP_OF_KIND = {
    "Hip": "leg",
    "Knee": "leg",
    "Ankle": "leg",
    "Toe": "toe",
    "Torso": "trunk",
    "Spine": "trunk",
    "Chest": "trunk",
    "Neck": "neck",
    "Head": "neck",
    "Thorax": "shoulder",
    "Shoulder": "shoulder",
    "Elbow": "elbow",
    "Wrist": "hand",
    "Hand": "hand",
}

# Segment mass fractions of total body mass (de Leva 1996, male; trunk split
# over SMPL's Pelvis/Torso/Spine/Chest/Thorax, head+neck over Neck/Head). Sum = 1.
_MASS_FRAC: dict[str, float] = {
    "Pelvis": 0.1117,
    "Torso": 0.0800,
    "Spine": 0.0833,
    "Chest": 0.1200,
    "Thorax": 0.0198,
    "Neck": 0.0150,
    "Head": 0.0544,
    "Hip": 0.1416,
    "Knee": 0.0433,
    "Ankle": 0.0100,
    "Toe": 0.0037,
    "Shoulder": 0.0271,
    "Elbow": 0.0162,
    "Wrist": 0.0030,
    "Hand": 0.0031,
}


def _segment_layout(h: float) -> dict[str, dict]:
    """Body offsets from parent and geoms for a body of height ``h`` (m), left side.

    Fractions of height reproduce, at h = 1.72 m: pelvis 0.94 m, thigh 0.38,
    shin 0.40, ankle height 0.08, ankle-to-toe 0.13, hip half-width 0.07,
    pelvis-to-neck 0.51, shoulder width 0.35, upper arm 0.26, forearm 0.25, hand 0.08.
    """
    f = h / 1.72
    thigh, shin, ankle_h = 0.38 * f, 0.40 * f, 0.08 * f
    hip_drop, hip_w = 0.08 * f, 0.07 * f
    up_arm, fore_arm, hand = 0.26 * f, 0.25 * f, 0.08 * f
    return {
        # pos: offset from parent (left side); geoms: list of (type, params)
        "Pelvis": dict(
            pos=(0, 0, ankle_h + shin + thigh + hip_drop),
            geoms=[("capsule", dict(fromto=(0, -0.06 * f, -0.005 * f, 0, 0.06 * f, -0.005 * f), r=0.09 * f))],
        ),
        "Hip": dict(
            pos=(0, hip_w, -hip_drop),
            geoms=[("capsule", dict(fromto=(0, 0, -0.06 * f, 0, 0, -(thigh - 0.04 * f)), r=0.062 * f))],
        ),
        "Knee": dict(
            pos=(0, 0, -thigh),
            geoms=[("capsule", dict(fromto=(0, 0, -0.05 * f, 0, 0, -(shin - 0.05 * f)), r=0.045 * f))],
        ),
        "Ankle": dict(
            pos=(0, 0, -shin), geoms=[("box", dict(pos=(0.03 * f, 0, -0.05 * f), size=(0.08 * f, 0.045 * f, 0.03 * f)))]
        ),
        "Toe": dict(
            pos=(0.13 * f, 0, -0.05 * f),
            geoms=[("box", dict(pos=(0.025 * f, 0, -0.01 * f), size=(0.025 * f, 0.045 * f, 0.02 * f)))],
        ),
        "Torso": dict(
            pos=(0, 0, 0.10 * f),
            geoms=[("capsule", dict(fromto=(0, -0.05 * f, 0.06 * f, 0, 0.05 * f, 0.06 * f), r=0.085 * f))],
        ),
        "Spine": dict(
            pos=(0, 0, 0.13 * f),
            geoms=[("capsule", dict(fromto=(0, -0.055 * f, 0.03 * f, 0, 0.055 * f, 0.03 * f), r=0.09 * f))],
        ),
        "Chest": dict(
            pos=(0, 0, 0.06 * f),
            geoms=[
                ("capsule", dict(fromto=(-0.01 * f, -0.065 * f, 0.09 * f, -0.01 * f, 0.065 * f, 0.09 * f), r=0.10 * f))
            ],
        ),
        "Neck": dict(pos=(0, 0, 0.22 * f), geoms=[("capsule", dict(fromto=(0, 0, 0.0, 0, 0, 0.06 * f), r=0.04 * f))]),
        "Head": dict(pos=(0, 0, 0.08 * f), geoms=[("sphere", dict(pos=(0.01 * f, 0, 0.09 * f), r=0.10 * f))]),
        "Thorax": dict(
            pos=(0, 0.07 * f, 0.13 * f),
            geoms=[("capsule", dict(fromto=(0, 0.025 * f, 0, 0, 0.08 * f, 0), r=0.045 * f))],
        ),
        "Shoulder": dict(
            pos=(0, 0.105 * f, 0),
            geoms=[("capsule", dict(fromto=(0, 0.05 * f, 0, 0, up_arm - 0.045 * f, 0), r=0.042 * f))],
        ),
        "Elbow": dict(
            pos=(0, up_arm, 0),
            geoms=[("capsule", dict(fromto=(0, 0.04 * f, 0, 0, fore_arm - 0.04 * f, 0), r=0.034 * f))],
        ),
        "Wrist": dict(pos=(0, fore_arm, 0), geoms=[("capsule", dict(fromto=(0, 0.0, 0, 0, 0.02 * f, 0), r=0.028 * f))]),
        "Hand": dict(
            pos=(0, 0.04 * f, 0), geoms=[("box", dict(pos=(0, hand / 2, 0), size=(0.045 * f, hand / 2, 0.018 * f)))]
        ),
    }


def _mirror_y(v):
    v = list(v)
    for i in range(1, len(v), 3):
        v[i] = -v[i]
    return tuple(v)


# Pairs whose geoms overlap or touch in the rest / standing poses beyond MuJoCo's
# automatic parent-child filter.
SELF_COLLISION_EXCLUDES: tuple[tuple[str, str], ...] = (
    ("L_Hip", "R_Hip"),
    ("Pelvis", "Spine"),
    ("Torso", "Chest"),
    ("Spine", "Neck"),
    ("Chest", "Head"),
    ("Chest", "L_Shoulder"),
    ("Chest", "R_Shoulder"),
    ("Spine", "L_Thorax"),
    ("Spine", "R_Thorax"),
    ("Neck", "L_Thorax"),
    ("Neck", "R_Thorax"),
    ("L_Thorax", "R_Thorax"),
    ("L_Knee", "L_Toe"),
    ("R_Knee", "R_Toe"),
    ("L_Elbow", "L_Hand"),
    ("R_Elbow", "R_Hand"),
    ("Torso", "L_Hip"),
    ("Torso", "R_Hip"),
)


def stand_pose(cfg: HumanoidCfg) -> np.ndarray:
    """(69,) default standing joint angles in radians, in ``JOINT_NAMES`` order."""
    q = np.zeros(NUM_DOF)
    for i, body in enumerate(ACTUATED_BODIES):
        deg = cfg.stand_pose_deg.get(_kind(body))
        if deg is None:
            continue
        d = np.deg2rad(np.asarray(deg, dtype=np.float64))
        if body.startswith("R_"):
            d[[0, 2]] *= -1.0
        q[3 * i : 3 * i + 3] = d
    return q


def build_humanoid_spec(cfg: HumanoidCfg | None = None) -> mujoco.MjSpec:
    """An ``MjSpec`` holding only the humanoid (root body ``Pelvis`` under the world).

    Invariants: ``JOINT_NAMES`` order for joints and actuators; position actuators
    with ``kp``/``kd`` per PD group, ``forcerange`` = torque limit, ``ctrlrange``
    = joint range; every geom in ``HUMANOID_GEOM_GROUP``, ``condim = 3``.
    """
    cfg = cfg or HumanoidCfg()
    if cfg.mjcf_path:
        return load_humanoid_spec(cfg.mjcf_path)
    if not (1.0 <= cfg.height <= 2.3) or not (20.0 <= cfg.mass <= 200.0):
        raise ValueError(f"humanoid height {cfg.height} m / mass {cfg.mass} kg outside 1.0-2.3 m / 20-200 kg")
    spec = mujoco.MjSpec()
    spec.modelname = "smpl_humanoid"
    spec.compiler.degree = False  # every angle in this module is in radians
    layout = _segment_layout(cfg.height)
    bodies: dict[str, mujoco.MjsBody] = {}
    for name, parent in SMPL_TREE:
        kind = _kind(name)
        lay = layout[kind]
        right = name.startswith("R_")
        pos = _mirror_y(lay["pos"]) if right else lay["pos"]
        parent_body = spec.worldbody if parent is None else bodies[parent]
        body = parent_body.add_body(name=name, pos=pos)
        bodies[name] = body
        if parent is None:
            body.add_freejoint(name="root")
        else:
            rng = joint_range_rad(name)
            for k, axis in enumerate(np.eye(3)):
                body.add_joint(
                    name=f"{name}_{AXES[k]}",
                    type=mujoco.mjtJoint.mjJNT_HINGE,
                    axis=axis,
                    range=rng[k],
                    limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                    armature=pd_armature(cfg, name),
                    damping=(joint_damping(cfg, name), 0.0, 0.0),
                )
        seg_mass = _MASS_FRAC[kind] * cfg.mass
        for gtype, p in lay["geoms"]:
            fr = cfg.hand_friction if kind == "Hand" else cfg.friction
            g = body.add_geom(
                name=f"{name}_geom",
                group=HUMANOID_GEOM_GROUP,
                condim=3,
                friction=(fr, 0.005, 0.0001),
                mass=seg_mass / len(lay["geoms"]),
                rgba=(0.55, 0.62, 0.75, 1.0),
            )
            if gtype == "capsule":
                g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
                g.fromto = _mirror_y(p["fromto"]) if right else p["fromto"]
                g.size = (p["r"], 0, 0)
            elif gtype == "box":
                g.type = mujoco.mjtGeom.mjGEOM_BOX
                g.pos = _mirror_y(p["pos"]) if right else p["pos"]
                g.size = p["size"]
            else:
                g.type = mujoco.mjtGeom.mjGEOM_SPHERE
                g.pos = p["pos"]
                g.size = (p["r"], 0, 0)
    for a, b in SELF_COLLISION_EXCLUDES:
        spec.add_exclude(bodyname1=a, bodyname2=b)
    add_actuators(spec, cfg)
    q = np.concatenate([[0, 0, 0, 1, 0, 0, 0], stand_pose(cfg)])
    q[:3] = layout["Pelvis"]["pos"]
    spec.add_key(name="stand", qpos=q)
    return spec


def validate_humanoid_spec(spec: mujoco.MjSpec, source: str = "<spec>") -> None:
    """Raise ``ValueError`` listing every SMPL body/joint missing from ``spec``."""
    have_bodies = {b.name for b in spec.bodies}
    have_joints = {j.name for j in spec.joints}
    missing_b = [b for b in BODY_NAMES if b not in have_bodies]
    missing_j = [j for j in JOINT_NAMES if j not in have_joints]
    if missing_b or missing_j:
        raise ValueError(
            f"humanoid MJCF {source}: missing {len(missing_b)} SMPL bodies {missing_b} and "
            f"{len(missing_j)} hinge joints {missing_j}; expected bodies {list(BODY_NAMES)} and "
            f"joints named <Body>_x/_y/_z"
        )


def load_humanoid_spec(path: str | Path) -> mujoco.MjSpec:
    """Load a user MJCF whose bodies and joints carry the SMPL names.

    The file must contain the 24 SMPL bodies and 69 hinges ``<Body>_{x,y,z}``;
    actuators are (re)built as position actuators named like the joints if
    absent. Its geoms are moved into ``HUMANOID_GEOM_GROUP``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"humanoid MJCF {path} (humanoid.mjcf_path) does not exist")
    spec = mujoco.MjSpec.from_file(str(path))
    validate_humanoid_spec(spec, str(path))
    for g in spec.geoms:
        g.group = HUMANOID_GEOM_GROUP
    have_act = {a.name for a in spec.actuators}
    if not set(JOINT_NAMES) <= have_act:
        for a in list(spec.actuators):
            spec.delete(a)
        ranges = {j.name: np.asarray(j.range, dtype=np.float64) for j in spec.joints}
        add_actuators(spec, HumanoidCfg(), ranges)
    return spec


def add_actuators(spec: mujoco.MjSpec, cfg: HumanoidCfg, ranges: dict[str, np.ndarray] | None = None) -> None:
    """One position actuator per hinge in ``JOINT_NAMES`` order: kp/kd and torque limit of its PD group,
    ``ctrlrange`` = the joint range (``ranges`` by joint name, else the built-in ranges)."""
    for body in ACTUATED_BODIES:
        grp = cfg.pd[PD_GROUP_OF_KIND[_kind(body)]]
        for k in range(3):
            jn = f"{body}_{AXES[k]}"
            act = spec.add_actuator(name=jn, target=jn, trntype=mujoco.mjtTrn.mjTRN_JOINT)
            act.set_to_position(kp=grp.kp, kv=grp.kd)
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.forcerange = (-grp.torque_limit, grp.torque_limit)
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.ctrlrange = joint_range_rad(body)[k] if ranges is None else ranges[jn]


# contype / conaffinity of humanoid geoms without self-collision. Every other geom keeps MuJoCo's (1, 1), so
# (2 & 1) | (1 & 1) = 1 with them and (2 & 1) | (2 & 1) = 0 between two humanoid geoms.
NO_SELF_COLLISION_BITS = (2, 1)


def disable_self_collision(spec: mujoco.MjSpec) -> mujoco.MjSpec:
    """Let the geoms in ``HUMANOID_GEOM_GROUP`` pass through each other while they still collide with the floor,
    walls, furniture and box (every geom with contype = conaffinity = 1). Returns ``spec`` (changed in place).

    MuJoCo's collision filter drops such pairs when the model is compiled, so mujoco_warp's broadphase never
    visits them."""
    contype, conaffinity = NO_SELF_COLLISION_BITS
    for g in spec.geoms:
        if g.group == HUMANOID_GEOM_GROUP:
            g.contype, g.conaffinity = contype, conaffinity
    return spec


def add_floor_and_options(spec: mujoco.MjSpec, timestep: float = 1.0 / 120.0) -> mujoco.MjSpec:
    """Add a ground plane, a light and the simulation options ALAS uses.

    ``implicitfast`` integration (explicit Euler diverged with these PD gains at
    120 Hz), sparse Jacobian (``put_model`` needs it for nv > 60).
    """
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.jacobian = mujoco.mjtJacobian.mjJAC_SPARSE
    spec.add_texture(
        name="grid",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=(0.55, 0.58, 0.62),
        rgb2=(0.45, 0.48, 0.52),
        width=256,
        height=256,
    )
    spec.add_material(name="grid", textures=["", "grid"], texrepeat=(1, 1), texuniform=True)
    spec.worldbody.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=(0, 0, 0.05),
        material="grid",
        group=0,
        condim=3,
        friction=(1.0, 0.005, 0.0001),
    )
    spec.worldbody.add_light(
        name="sun",
        pos=(0, 0, 4),
        dir=(-0.3, -0.2, -1),
        diffuse=(0.6, 0.6, 0.6),
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
    )
    return spec


class ActionMap:
    """PD target = stand pose + ``scale`` * action, clipped to the joint ranges.

    Shapes: ``default`` (69,), ``lo``/``hi`` (69,), radians. Zero action holds the
    standing pose. Works on numpy arrays and torch tensors of shape (..., 69).
    """

    def __init__(self, model: mujoco.MjModel, cfg: HumanoidCfg, scale: float):
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in JOINT_NAMES]
        self.default = stand_pose(cfg)
        self.lo = model.jnt_range[ids, 0].copy()
        self.hi = model.jnt_range[ids, 1].copy()
        if scale <= 0 or scale > math.pi:
            raise ValueError(f"action_scale={scale} rad: expected 0 < scale <= pi")
        self.scale = float(scale)

    def __call__(self, action):
        if isinstance(action, np.ndarray):
            return np.clip(self.default + self.scale * action, self.lo, self.hi)
        import torch

        kw = dict(dtype=action.dtype, device=action.device)
        default, lo, hi = (torch.as_tensor(x, **kw) for x in (self.default, self.lo, self.hi))
        return torch.clamp(default + self.scale * action, lo, hi)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="Write the ALAS SMPL humanoid (on a floor) as MJCF.")
    p.add_argument("--out", required=True, help="output .xml path")
    p.add_argument("--height", type=float, default=HumanoidCfg.height, help="body height, m")
    p.add_argument("--mass", type=float, default=HumanoidCfg.mass, help="body mass, kg")
    a = p.parse_args(argv)
    spec = add_floor_and_options(build_humanoid_spec(HumanoidCfg(height=a.height, mass=a.mass)))
    model = spec.compile()
    Path(a.out).write_text(spec.to_xml())
    print(
        f"wrote {a.out}: {model.nbody - 1} bodies, nq={model.nq}, nv={model.nv}, nu={model.nu}, "
        f"mass={model.body_subtreemass[1]:.1f} kg"
    )


if __name__ == "__main__":
    main()
