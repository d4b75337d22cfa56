"""Reference motion clips on our humanoid: AMASS-style SMPL loading, the bundled DeepMimic set, FK features.

A :class:`Clip` is a sequence of full poses of the humanoid of :mod:`alas.envs.humanoid` at a fixed frame rate.
Frames and units: world Z up, metres, radians, seconds; quaternions (w, x, y, z). Arrays are numpy float32.

Every clip built here is normalised the same way (:func:`normalise_root`): frame 0's root is at the origin in XY
with heading 0 (:func:`alas.motion.retarget.heading`), and the root height is shifted so that the lowest point of
the humanoid's geoms over the whole clip touches z = 0 (for locomotion that is the lowest foot sole, which is at
z = 0 in the standing pose too). Joint angles are clamped to the model's joint ranges.

SMPL joint -> our body (the same names up to case, PHC's SMPL humanoid): ``SMPL_TO_BODY``. AMASS ``poses`` hold
axis-angle rotations in SMPL's canonical frame (x left, y up, z forward; the global orientation maps it to the
Z-up world), which ``SMPL_TO_OURS`` turns into our body frames (x forward, y left, z up); both rest poses are a
T-pose, so no per-joint offset is needed.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from alas.envs.humanoid import (
    ACTUATED_BODIES,
    BODY_NAMES,
    JOINT_NAMES,
    NUM_DOF,
    HumanoidCfg,
    add_floor_and_options,
    build_humanoid_spec,
    stand_pose,
)
from alas.motion.retarget import (
    axis_angle_to_quat,
    continuous_quats,
    fit_euler_xyz,
    heading,
    mat_to_euler_xyz,
    mat_to_quat,
    quat_conj,
    quat_mul,
    quat_to_axis_angle,
    quat_to_mat,
    resample_linear,
    resample_quat,
    resample_times,
    yaw_quat,
)

DEFAULT_FPS = 30.0  # the policy rate
BUNDLED_PATH = Path(__file__).resolve().parents[2] / "data" / "motions" / "deepmimic" / "clips.npz"

SMPL_JOINTS: tuple[str, ...] = (
    "pelvis",
    "L_hip",
    "R_hip",
    "spine1",
    "L_knee",
    "R_knee",
    "spine2",
    "L_ankle",
    "R_ankle",
    "spine3",
    "L_foot",
    "R_foot",
    "neck",
    "L_collar",
    "R_collar",
    "head",
    "L_shoulder",
    "R_shoulder",
    "L_elbow",
    "R_elbow",
    "L_wrist",
    "R_wrist",
    "L_hand",
    "R_hand",
)
SMPL_TO_BODY: dict[str, str] = dict(
    zip(
        SMPL_JOINTS,
        (
            "Pelvis",
            "L_Hip",
            "R_Hip",
            "Torso",
            "L_Knee",
            "R_Knee",
            "Spine",
            "L_Ankle",
            "R_Ankle",
            "Chest",
            "L_Toe",
            "R_Toe",
            "Neck",
            "L_Thorax",
            "R_Thorax",
            "Head",
            "L_Shoulder",
            "R_Shoulder",
            "L_Elbow",
            "R_Elbow",
            "L_Wrist",
            "R_Wrist",
            "L_Hand",
            "R_Hand",
        ),
    )
)
# v_ours = SMPL_TO_OURS @ v_smpl: SMPL canonical x (left) -> our y, y (up) -> our z, z (forward) -> our x
SMPL_TO_OURS = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

FOOT_GEOM_BODIES = (("L_Ankle", "L_Toe"), ("R_Ankle", "R_Toe"))  # left foot, right foot


def _central_difference(x: np.ndarray, fps: float) -> np.ndarray:
    """(F, ...) -> (F, ...) d/dt by central differences, one-sided at the ends; zeros for F = 1."""
    if len(x) < 2:
        return np.zeros_like(x)
    return np.gradient(x, 1.0 / fps, axis=0)


def angular_velocity(q: np.ndarray, fps: float) -> np.ndarray:
    """(F, 4) orientations -> (F, 3) world-frame angular velocity (rad/s), central differences of the rotation.

    Interior frames: log(q[k+1] q[k-1]^-1) * fps / 2; the end frames use the one-sided difference. World frame,
    unlike MuJoCo's free-joint ``qvel[3:6]``, which is in the body frame."""
    q = np.asarray(q, dtype=np.float64)
    w = np.zeros((len(q), 3))
    if len(q) < 2:
        return w
    w[1:-1] = quat_to_axis_angle(quat_mul(q[2:], quat_conj(q[:-2]))) * fps / 2
    w[0] = quat_to_axis_angle(quat_mul(q[1], quat_conj(q[0]))) * fps
    w[-1] = quat_to_axis_angle(quat_mul(q[-1], quat_conj(q[-2]))) * fps
    return w


@dataclass
class Clip:
    """A motion clip of our humanoid (numpy float32 arrays, F frames at ``fps``).

    ``root_pos`` (F, 3) m and ``root_quat`` (F, 4) (w, x, y, z): the Pelvis (free joint) in the Z-up world;
    ``dof_pos`` (F, 69) rad in ``JOINT_NAMES`` order (``qpos[7:]``). Derived at construction by central finite
    differences (one-sided at the ends): ``root_lin_vel`` (F, 3) m/s and ``root_ang_vel`` (F, 3) rad/s in the world
    frame, ``dof_vel`` (F, 69) rad/s. ``loop``: the source motion is cyclic (last frame ~ first, displaced)."""

    name: str
    fps: float
    root_pos: np.ndarray
    root_quat: np.ndarray
    dof_pos: np.ndarray
    loop: bool = False
    root_lin_vel: np.ndarray = field(init=False, repr=False)
    root_ang_vel: np.ndarray = field(init=False, repr=False)
    dof_vel: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        self.fps = float(self.fps)
        self.root_pos = np.asarray(self.root_pos, dtype=np.float32)
        q = np.asarray(self.root_quat, dtype=np.float64)
        self.dof_pos = np.asarray(self.dof_pos, dtype=np.float32)
        f = len(self.root_pos)
        if (
            self.root_pos.shape != (f, 3)
            or q.shape != (f, 4)
            or self.dof_pos.shape != (f, NUM_DOF)
            or f < 1
            or self.fps <= 0
        ):
            raise ValueError(
                f"clip '{self.name}': root_pos {self.root_pos.shape}, root_quat {q.shape}, dof_pos "
                f"{self.dof_pos.shape}, fps {self.fps}: expected (F, 3), (F, 4), (F, {NUM_DOF}), F >= 1, "
                f"fps > 0"
            )
        q = continuous_quats(q / np.linalg.norm(q, axis=-1, keepdims=True))
        self.root_quat = q.astype(np.float32)
        self.root_lin_vel = _central_difference(self.root_pos.astype(np.float64), self.fps).astype(np.float32)
        self.root_ang_vel = angular_velocity(q, self.fps).astype(np.float32)
        self.dof_vel = _central_difference(self.dof_pos.astype(np.float64), self.fps).astype(np.float32)

    @property
    def num_frames(self) -> int:
        return len(self.root_pos)

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.num_frames - 1) / self.fps

    def qpos(self) -> np.ndarray:
        """(F, 76) float64 MuJoCo ``qpos`` of our humanoid: root position, root quaternion, 69 hinge angles."""
        return np.concatenate([self.root_pos, self.root_quat, self.dof_pos], -1).astype(np.float64)


# --------------------------------------------------------------------------- model and forward kinematics


@functools.lru_cache(maxsize=1)
def _default_model() -> mujoco.MjModel:
    return add_floor_and_options(build_humanoid_spec(HumanoidCfg())).compile()


def humanoid_model(cfg: HumanoidCfg | None = None) -> mujoco.MjModel:
    """Our humanoid on a floor, compiled as the env and tests do (the default one is cached: do not modify it)."""
    return _default_model() if cfg is None else add_floor_and_options(build_humanoid_spec(cfg)).compile()


def _joint_ranges(model: mujoco.MjModel) -> np.ndarray:
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in JOINT_NAMES]
    return model.jnt_range[ids].copy()  # (69, 2)


def _kinematics(qpos: np.ndarray, model: mujoco.MjModel):
    """Yield MjData after ``mj_kinematics`` for each row of ``qpos`` (F, nq) (the same MjData object each time)."""
    d = mujoco.MjData(model)
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        yield d


def body_positions(clip: Clip, model: mujoco.MjModel | None = None) -> np.ndarray:
    """(F, 24, 3) float32 world positions of the bodies in ``BODY_NAMES`` order (MuJoCo FK, body frame origins,
    i.e. the joint centres)."""
    model = humanoid_model() if model is None else model
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in BODY_NAMES]
    return np.stack([d.xpos[ids].copy() for d in _kinematics(clip.qpos(), model)]).astype(np.float32)


def _geom_bottoms(model: mujoco.MjModel, d: mujoco.MjData, geoms: np.ndarray) -> np.ndarray:
    """(G,) lowest world z of each geom in ``geoms`` (sphere, capsule, cylinder, box, ellipsoid exact; other
    types bounded by their bounding sphere)."""
    z = d.geom_xpos[geoms, 2]
    rz = d.geom_xmat[geoms].reshape(-1, 3, 3)[:, 2, :]  # (G, 3): world z component of each geom axis
    size = model.geom_size[geoms]
    t = model.geom_type[geoms]
    g = mujoco.mjtGeom
    drop = np.select(
        [
            t == g.mjGEOM_SPHERE,
            t == g.mjGEOM_CAPSULE,
            t == g.mjGEOM_CYLINDER,
            t == g.mjGEOM_BOX,
            t == g.mjGEOM_ELLIPSOID,
        ],
        [
            size[:, 0],
            size[:, 0] + np.abs(rz[:, 2]) * size[:, 1],
            size[:, 0] * np.sqrt(np.maximum(1 - rz[:, 2] ** 2, 0)) + np.abs(rz[:, 2]) * size[:, 1],
            np.sum(np.abs(rz) * size, -1),
            np.sqrt(np.sum((rz * size) ** 2, -1)),
        ],
        model.geom_rbound[geoms],
    )
    return z - drop


def _lowest(qpos: np.ndarray, model: mujoco.MjModel, groups: list[np.ndarray]) -> np.ndarray:
    """(F, len(groups)): per frame, the lowest point of each group of geoms."""
    out = np.empty((len(qpos), len(groups)))
    for f, d in enumerate(_kinematics(qpos, model)):
        for k, geoms in enumerate(groups):
            out[f, k] = _geom_bottoms(model, d, geoms).min()
    return out


def _body_geoms(model: mujoco.MjModel, bodies: Iterable[str]) -> np.ndarray:
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in bodies]
    return np.flatnonzero(np.isin(model.geom_bodyid, ids))


def lowest_point(clip: Clip, model: mujoco.MjModel | None = None) -> np.ndarray:
    """(F,) height (m) of the humanoid's lowest geom point per frame."""
    model = humanoid_model() if model is None else model
    return _lowest(clip.qpos(), model, [_body_geoms(model, BODY_NAMES)])[:, 0]


def foot_heights(clip: Clip, model: mujoco.MjModel | None = None) -> np.ndarray:
    """(F, 2) height (m) of the lowest point of the left and right foot (ankle and toe geoms) per frame; 0 in the
    standing pose on the floor."""
    model = humanoid_model() if model is None else model
    return _lowest(clip.qpos(), model, [_body_geoms(model, b) for b in FOOT_GEOM_BODIES])


# --------------------------------------------------------------------------- building clips


def local_rotations_to_dof(
    local_rot: dict[str, np.ndarray], model: mujoco.MjModel, default: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Hinge angles from per-body rotations relative to the parent body.

    ``local_rot``: body name (an ``ACTUATED_BODIES`` entry) -> (F, 3, 3) rotation in our body frames; bodies left
    out keep ``default`` (69,) (e.g. the standing pose). Returns (dof, raw), both (F, 69): ``dof`` inside the
    model's joint ranges, the closest hinge rotation to each target (:func:`fit_euler_xyz`; the exact
    decomposition where it fits), ``raw`` the exact decomposition ``Rx Ry Rz`` on the Euler branch that best fits
    the ranges (:func:`mat_to_euler_xyz`), not limited."""
    unknown = set(local_rot) - set(ACTUATED_BODIES)
    if unknown:
        raise ValueError(f"local rotations for unknown bodies {sorted(unknown)}; expected names from ACTUATED_BODIES")
    f = len(next(iter(local_rot.values())))
    rng = _joint_ranges(model)  # (69, 2)
    raw = np.tile(np.asarray(default, dtype=np.float64), (f, 1))  # (F, 69)
    dof = np.clip(raw, rng[:, 0], rng[:, 1])
    for body, rot in local_rot.items():
        i = 3 * ACTUATED_BODIES.index(body)
        raw[:, i : i + 3] = mat_to_euler_xyz(rot, rng[i : i + 3, 0], rng[i : i + 3, 1])
        dof[:, i : i + 3] = fit_euler_xyz(rot, rng[i : i + 3, 0], rng[i : i + 3, 1])
    return dof, raw


def normalise_root(
    root_pos: np.ndarray, root_quat: np.ndarray, dof_pos: np.ndarray, model: mujoco.MjModel
) -> tuple[np.ndarray, np.ndarray]:
    """Rotate and translate a clip so that frame 0's root is at XY = 0 with heading 0, and shift it vertically so
    that the humanoid's lowest geom point over the whole clip is at z = 0. Returns (root_pos (F, 3),
    root_quat (F, 4)), float64; ``dof_pos`` (F, 69) is unchanged."""
    root_pos = np.asarray(root_pos, dtype=np.float64)
    root_quat = np.asarray(root_quat, dtype=np.float64)
    yaw0 = heading(root_quat[0])
    c, s = np.cos(-yaw0), np.sin(-yaw0)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    pos = (root_pos - np.array([root_pos[0, 0], root_pos[0, 1], 0.0])) @ rz.T
    quat = quat_mul(yaw_quat(-yaw0), root_quat)
    qpos = np.concatenate([pos, quat, dof_pos], -1)
    pos[:, 2] -= _lowest(qpos, model, [_body_geoms(model, BODY_NAMES)]).min()
    return pos, quat


def make_clip(
    name: str,
    fps: float,
    root_pos: np.ndarray,
    root_rot: np.ndarray,
    local_rot: dict[str, np.ndarray],
    cfg: HumanoidCfg | None = None,
    loop: bool = False,
) -> Clip:
    """A normalised :class:`Clip` from root poses and per-body local rotations (all in our frames, at ``fps``).

    ``root_pos`` (F, 3) and ``root_rot`` (F, 3, 3) are the Pelvis in a Z-up world; ``local_rot`` as in
    :func:`local_rotations_to_dof` (bodies left out take the standing pose of ``cfg``). Joint angles are clamped
    to the joint ranges, then the root is normalised (:func:`normalise_root`)."""
    model = humanoid_model(cfg)
    dof, _ = local_rotations_to_dof(local_rot, model, stand_pose(cfg or HumanoidCfg()))
    pos, quat = normalise_root(root_pos, mat_to_quat(root_rot), dof, model)
    return Clip(name, fps, pos, quat, dof, loop=loop)


# --------------------------------------------------------------------------- AMASS


def _amass_field(z, path: Path, key: str) -> np.ndarray:
    if key not in z.files:
        raise ValueError(
            f"{path}: missing field '{key}' (an AMASS clip needs 'poses' (F, 72 or 156), "
            f"'trans' (F, 3) and 'mocap_framerate'); fields present: {sorted(z.files)}"
        )
    return np.asarray(z[key], dtype=np.float64)


def _open_npz(path: Path):
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise ValueError(f"{path}: not a readable .npz archive ({e})") from e
    if not hasattr(z, "files"):
        raise ValueError(f"{path}: a single array, not an .npz archive of named fields")
    return z


def load_amass(
    path: str | Path, fps: float = DEFAULT_FPS, cfg: HumanoidCfg | None = None, name: str | None = None
) -> Clip:
    """Load an AMASS-style SMPL / SMPL-H ``.npz`` onto our humanoid, resampled to ``fps``.

    Fields: ``poses`` (F, 72) (SMPL, 24 joints) or (F, 156) (SMPL-H: the first 22 body joints are used, our hands
    stay at the standing pose), axis-angle per joint in ``SMPL_JOINTS`` order, the first 3 the global root
    orientation; ``trans`` (F, 3) m, Z-up world; ``mocap_framerate`` (or ``mocap_frame_rate``) Hz. Rotations are
    slerped and translations interpolated linearly to ``fps``; then as :func:`make_clip` (clamped to the joint
    ranges, root normalised). ``trans`` is used as the pelvis position: SMPL's pelvis is ``trans`` plus a constant
    (shape-dependent) offset, which the normalisation removes. No scaling to our body size. ``name`` defaults to
    the file stem. Raises ``ValueError`` naming the file and field on malformed input."""
    path = Path(path)
    with _open_npz(path) as z:
        poses = _amass_field(z, path, "poses")
        trans = _amass_field(z, path, "trans")
        rate_key = next((k for k in ("mocap_framerate", "mocap_frame_rate") if k in z.files), None)
        if rate_key is None:
            raise ValueError(
                f"{path}: no frame rate: neither field 'mocap_framerate' nor 'mocap_frame_rate' "
                f"(fields present: {sorted(z.files)})"
            )
        rate = np.asarray(z[rate_key], dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] not in (72, 156) or len(poses) < 1:
        raise ValueError(
            f"{path}: field 'poses' has shape {poses.shape}; expected (F, 72) (SMPL) or (F, 156) (SMPL-H) with F >= 1"
        )
    if trans.shape != (len(poses), 3):
        raise ValueError(
            f"{path}: field 'trans' has shape {trans.shape}; expected ({len(poses)}, 3) to match 'poses' {poses.shape}"
        )
    if rate.size != 1 or not np.isfinite(rate).all() or float(rate.reshape(())) <= 0:
        raise ValueError(f"{path}: field '{rate_key}' = {rate!r}; expected one positive frame rate in Hz")
    for key, arr in (("poses", poses), ("trans", trans)):
        if not np.isfinite(arr).all():
            raise ValueError(f"{path}: field '{key}' has non-finite values")
    aa = poses[:, :66].reshape(len(poses), 22, 3) if poses.shape[1] == 156 else poses.reshape(len(poses), 24, 3)
    u = resample_times(len(poses), float(rate.reshape(())), fps)
    quats = resample_quat(axis_angle_to_quat(aa), u)  # (F', J, 4)
    rot = quat_to_mat(quats)  # (F', J, 3, 3), SMPL canonical frames
    m = SMPL_TO_OURS
    root_rot = rot[:, 0] @ m.T  # world <- SMPL pelvis frame <- our pelvis frame
    local = {SMPL_TO_BODY[SMPL_JOINTS[j]]: m @ rot[:, j] @ m.T for j in range(1, aa.shape[1])}
    return make_clip(name or path.stem, fps, resample_linear(trans, u), root_rot, local, cfg)


# --------------------------------------------------------------------------- clip sets and the bundled set

BUNDLE_KEYS = ("clip_names", "fps", "loop", "frame_counts", "joint_names", "root_pos", "root_quat", "dof_pos")


def save_bundle(path: str | Path, clips: list[Clip]) -> None:
    """Write ``clips`` (one frame rate) as one compressed ``.npz``: ``clip_names`` (C,), ``fps`` (), ``loop`` (C,),
    ``frame_counts`` (C,), ``joint_names`` (69,), and the clips' frames concatenated in order: ``root_pos``
    (N, 3), ``root_quat`` (N, 4) wxyz, ``dof_pos`` (N, 69), float32."""
    fps = {c.fps for c in clips}
    if len(fps) != 1:
        raise ValueError(f"save_bundle: clips have frame rates {sorted(fps)}; expected one")
    np.savez_compressed(
        path,
        clip_names=np.array([c.name for c in clips]),
        fps=np.float32(fps.pop()),
        loop=np.array([c.loop for c in clips]),
        frame_counts=np.array([c.num_frames for c in clips], dtype=np.int32),
        joint_names=np.array(JOINT_NAMES),
        root_pos=np.concatenate([c.root_pos for c in clips]),
        root_quat=np.concatenate([c.root_quat for c in clips]),
        dof_pos=np.concatenate([c.dof_pos for c in clips]),
    )


def load_bundle(path: str | Path) -> list[Clip]:
    """The clips of a file written by :func:`save_bundle` (already normalised; not resampled)."""
    path = Path(path)
    with _open_npz(path) as z:
        missing = [k for k in BUNDLE_KEYS if k not in z.files]
        if missing:
            raise ValueError(f"{path}: clip bundle lacks fields {missing}")
        if list(z["joint_names"]) != list(JOINT_NAMES):
            raise ValueError(f"{path}: field 'joint_names' differs from alas.envs.humanoid.JOINT_NAMES")
        counts = z["frame_counts"].astype(np.int64)
        ends = np.cumsum(counts)
        if ends[-1] != len(z["root_pos"]):
            raise ValueError(f"{path}: field 'frame_counts' sums to {ends[-1]}, 'root_pos' has {len(z['root_pos'])}")
        fps = float(z["fps"])
        arrays = {k: z[k] for k in ("root_pos", "root_quat", "dof_pos")}
        return [
            Clip(str(n), fps, *(arrays[k][e - c : e] for k in ("root_pos", "root_quat", "dof_pos")), loop=bool(lp))
            for n, lp, c, e in zip(z["clip_names"], z["loop"], counts, ends)
        ]


def bundled_clips() -> list[Clip]:
    """The DeepMimic clips retargeted onto the default humanoid, 30 Hz (``data/motions/deepmimic/``, see its
    PROVENANCE.md). The file lives in the repository's ``data/`` folder beside the ``alas`` package."""
    if not BUNDLED_PATH.is_file():
        raise FileNotFoundError(
            f"bundled motion clips {BUNDLED_PATH} not found (they live in the repository's "
            f"data/ folder, which a non-editable install does not include)"
        )
    return load_bundle(BUNDLED_PATH)


def load_clips(source: str | Path, fps: float = DEFAULT_FPS, cfg: HumanoidCfg | None = None) -> list[Clip]:
    """A clip set by name: ``bundled`` (:func:`bundled_clips`; their frame rate must be ``fps``) or a folder / file
    of clips for :func:`load_clip_set` (AMASS files are resampled to ``fps``)."""
    if str(source) == "bundled":
        bundled_clips()  # names the missing file
        return load_clip_set(BUNDLED_PATH, fps, cfg)
    return load_clip_set(source, fps, cfg)


def feet_only_on_floor(clip: Clip, clearance: float, model: mujoco.MjModel | None = None) -> np.ndarray:
    """(F,) bool: the frames in which every geom of the bodies other than the feet (``FOOT_GEOM_BODIES``) is at
    least ``clearance`` m above z = 0, i.e. nothing but the feet can touch the floor."""
    model = humanoid_model() if model is None else model
    feet = {b for pair in FOOT_GEOM_BODIES for b in pair}
    rest = _body_geoms(model, [b for b in BODY_NAMES if b not in feet])
    return _lowest(clip.qpos(), model, [rest])[:, 0] >= clearance


def load_clip_set(
    dir_or_files: str | Path | Iterable[str | Path], fps: float = DEFAULT_FPS, cfg: HumanoidCfg | None = None
) -> list[Clip]:
    """Clips from a directory (every ``*.npz`` below it, sorted, except AMASS's per-subject ``shape.npz``), one
    file, or a list of files. A file with ``clip_names`` is a bundle (:func:`load_bundle`; its frame rate must be
    ``fps``), any other is an AMASS clip (:func:`load_amass`), named by its path relative to the directory
    without the suffix."""
    if isinstance(dir_or_files, (str, Path)):
        root = Path(dir_or_files)
        if root.is_dir():
            files = [
                (p, p.relative_to(root).with_suffix("").as_posix())
                for p in sorted(root.rglob("*.npz"))
                if p.name != "shape.npz"
            ]
            if not files:
                raise ValueError(f"{root}: no .npz motion clips found")
        else:
            files = [(root, root.stem)]
    else:
        files = [(Path(p), Path(p).stem) for p in dir_or_files]
    clips: list[Clip] = []
    for path, name in files:
        if not path.is_file():
            raise FileNotFoundError(f"motion clip {path} does not exist")
        with _open_npz(path) as z:
            is_bundle = "clip_names" in z.files
        if is_bundle:
            bundle = load_bundle(path)
            if bundle and abs(bundle[0].fps - fps) > 1e-6:
                raise ValueError(f"{path}: bundle field 'fps' is {bundle[0].fps} Hz; requested {fps} Hz")
            clips += bundle
        else:
            clips.append(load_amass(path, fps, cfg, name=name))
    return clips
