"""Retarget DeepMimic's humanoid3d clips (shipped in pybullet_data) onto the ALAS humanoid, once.

Needs ``pip install pybullet`` (tested with 3.2.7): the clip files come from ``pybullet_data`` and pybullet's forward
kinematics of DeepMimic's own character grounds the get-up clips. pybullet is no dependency of alas. Writes
``<out>/clips.npz`` (:func:`alas.motion.clips.save_bundle`, 30 Hz) and prints the per-clip table that
``data/motions/deepmimic/PROVENANCE.md`` quotes:

    python tools/retarget_deepmimic.py --out data/motions/deepmimic

DeepMimic format (JSON): ``Loop`` ("wrap" or "none"), ``Frames``: each frame = [duration (s), root position (3),
root quaternion (4, w x y z), then per joint in ``DM_JOINTS`` order a quaternion (w x y z) for spherical joints or
one angle for the revolute knees and elbows]; the order and layout are those of pybullet's
``pybullet_envs/deep_mimic/env/humanoid_pose_interpolator.py``. The humanoid3d character is Y-up with x forward and
z to its right; every link frame is aligned with the root in its rest pose (arms hanging down), the knee and elbow
hinges turn about the link's z axis.

Conversion to our frames (x forward, y left, z up): ``v_ours = C v_dm`` with ``C = DM_TO_OURS``, rotations
``C R C^T``. Our rest pose has the arms out sideways (T-pose), so the upper arm and everything below it carry a
fixed rest offset ``A = ARM_REST`` (DeepMimic's hanging arm = our arm along +-y turned by ``A``): shoulder
``R A``, elbow ``A^T R A``. DeepMimic's chest rotation is split evenly over Torso, Spine, Chest (cube root), its
neck over Neck, Head (square root); collars, wrists, hands and toes keep our standing pose. Joint angles are fitted
into our joint ranges (:func:`alas.motion.clips.local_rotations_to_dof`). DeepMimic's root sits at its hip centre:
our hip centre is placed on it, the root translation scaled by the ratio of our leg length (hip to ankle) to
DeepMimic's so that steps fit our legs; then heading and height are normalised
(:func:`alas.motion.clips.normalise_root`, or per frame for the get-ups: :func:`ground_per_frame`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from alas.envs.humanoid import ACTUATED_BODIES, BODY_NAMES, JOINT_NAMES, HumanoidCfg, stand_pose
from alas.motion.clips import (
    DEFAULT_FPS,
    Clip,
    body_positions,
    foot_heights,
    humanoid_model,
    local_rotations_to_dof,
    lowest_point,
    normalise_root,
    save_bundle,
)
from alas.motion.retarget import (
    euler_xyz_to_mat,
    mat_power,
    mat_to_quat,
    quat_to_axis_angle,
    quat_to_mat,
    resample_linear,
    resample_quat,
)

# clip name -> (file under pybullet_data/data/motions, grounding): the humanoid3d clips of walking, turning, running
# and getting up. Grounding "clip": one vertical shift per clip (:func:`alas.motion.clips.normalise_root`);
# "frame": per frame, our lowest point at DeepMimic's lowest point's height (see :func:`ground_per_frame`).
CLIPS = {
    "walk": ("humanoid3d_walk.txt", "clip"),
    "run": ("humanoid3d_run.txt", "clip"),
    "walk_forward": ("walker/0walk_forward.txt", "clip"),
    "turn_left0": ("walker/turn_left0.txt", "clip"),
    "turn_left1": ("walker/turn_left1.txt", "clip"),
    "turn_right0": ("walker/turn_right0.txt", "clip"),
    "turn_right1": ("walker/turn_right1.txt", "clip"),
    "getup_faceup": ("humanoid3d_getup_faceup.txt", "frame"),
    "getup_facedown": ("humanoid3d_getup_facedown.txt", "frame"),
}

# (name, number of values) after the root, in frame order
DM_JOINTS = (
    ("chest", 4),
    ("neck", 4),
    ("right_hip", 4),
    ("right_knee", 1),
    ("right_ankle", 4),
    ("right_shoulder", 4),
    ("right_elbow", 1),
    ("left_hip", 4),
    ("left_knee", 1),
    ("left_ankle", 4),
    ("left_shoulder", 4),
    ("left_elbow", 1),
)
FRAME_SIZE = 1 + 3 + 4 + sum(n for _, n in DM_JOINTS)  # 44

DM_TO_OURS = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # x -> x, y (up) -> z, z (right) -> -y
# Leg segments of pybullet_data/humanoid/humanoid.urdf (joint origins 1.686184 and 1.639480) at the
# globalScaling 0.25 that pybullet's DeepMimic env loads it with: hip -> knee -> ankle, m.
DM_THIGH, DM_SHIN = 1.686184 * 0.25, 1.639480 * 0.25
FOOT_CONTACT = 0.03  # m: a foot "on the floor" for the sanity numbers


def _rx(deg: float) -> np.ndarray:
    return euler_xyz_to_mat(np.array([np.deg2rad(deg), 0.0, 0.0]))


# our upper-arm rest frame -> DeepMimic's: turns our arm axis (+y left, -y right) to hanging down (-z)
ARM_REST = {"L": _rx(-90.0), "R": _rx(90.0)}


def read_deepmimic(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray], bool]:
    """(times (N,), root_pos (N, 3), root_quat (N, 4), joints name -> (N, 4) quats or (N,) angles, loop) of a
    DeepMimic clip, in DeepMimic's Y-up frame."""
    data = json.loads(Path(path).read_text())
    frames = np.asarray(data["Frames"], dtype=np.float64)
    if frames.ndim != 2 or frames.shape[1] != FRAME_SIZE:
        raise ValueError(f"{path}: 'Frames' has shape {frames.shape}; expected (N, {FRAME_SIZE}) (humanoid3d)")
    times = np.concatenate([[0.0], np.cumsum(frames[:-1, 0])])
    joints, i = {}, 8
    for name, n in DM_JOINTS:
        joints[name] = frames[:, i] if n == 1 else frames[:, i : i + 4]
        i += n
    return times, frames[:, 1:4], frames[:, 4:8], joints, data.get("Loop", "none") == "wrap"


def dm_local_rotations(joints: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Our bodies' local rotations (F, 3, 3) from DeepMimic joint rotations (F, 4) / hinge angles (F,)."""
    c = DM_TO_OURS

    def sph(name):  # a spherical joint's rotation in our axes
        return c @ quat_to_mat(joints[name]) @ c.T

    def hinge(name):  # rotation about the link's z axis, in our axes
        th = joints[name]
        return c @ quat_to_mat(np.stack([np.cos(th / 2), 0 * th, 0 * th, np.sin(th / 2)], -1)) @ c.T

    chest, neck = mat_power(sph("chest"), 1 / 3), mat_power(sph("neck"), 1 / 2)
    out = {"Torso": chest, "Spine": chest, "Chest": chest, "Neck": neck, "Head": neck}
    for side, dm in (("L", "left"), ("R", "right")):
        a = ARM_REST[side]
        out[f"{side}_Hip"] = sph(f"{dm}_hip")
        out[f"{side}_Knee"] = hinge(f"{dm}_knee")
        out[f"{side}_Ankle"] = sph(f"{dm}_ankle")
        out[f"{side}_Shoulder"] = sph(f"{dm}_shoulder") @ a
        out[f"{side}_Elbow"] = a.T @ hinge(f"{dm}_elbow") @ a
    return out


def dm_lowest_heights(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(times (N,), height (N,)) of the lowest point of DeepMimic's own character (pybullet_data's humanoid.urdf,
    collision shapes, at pybullet's DeepMimic scale 0.25) above DeepMimic's floor y = 0, per source frame; by
    pybullet's forward kinematics and closest points to a plane."""
    import pybullet as pb  # only this one-off script needs pybullet
    import pybullet_data

    times, pos, quat, joints, _ = read_deepmimic(path)
    client = pb.connect(pb.DIRECT)
    try:
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
        h = pb.loadURDF(
            "humanoid/humanoid.urdf", globalScaling=0.25, flags=pb.URDF_MAINTAIN_LINK_ORDER, physicsClientId=client
        )
        plane = pb.createMultiBody(
            0,
            pb.createCollisionShape(pb.GEOM_PLANE, planeNormal=[0, 1, 0], physicsClientId=client),
            basePosition=[0, -2, 0],
            physicsClientId=client,
        )
        ids = {
            pb.getJointInfo(h, j, physicsClientId=client)[1].decode(): j
            for j in range(pb.getNumJoints(h, physicsClientId=client))
        }
        low = np.empty(len(times))
        for f in range(len(times)):
            pb.resetBasePositionAndOrientation(h, pos[f], np.roll(quat[f], -1), physicsClientId=client)  # xyzw
            for name, n in DM_JOINTS:
                if n == 1:
                    pb.resetJointState(h, ids[name], joints[name][f], physicsClientId=client)
                else:
                    pb.resetJointStateMultiDof(h, ids[name], np.roll(joints[name][f], -1), physicsClientId=client)
            pts = pb.getClosestPoints(h, plane, 5.0, physicsClientId=client)
            low[f] = min(p[8] for p in pts) - 2.0  # signed distance to the plane at y = -2
    finally:
        pb.disconnect(client)
    return times, low


def ground_per_frame(clip: Clip, times: np.ndarray, dm_low: np.ndarray, model, sigma: float = 1.0) -> Clip:
    """``clip`` moved vertically per frame so that its lowest geom point is at DeepMimic's lowest point's height
    (``dm_low`` (N,) at source ``times``; below DeepMimic's floor counts as on it), the correction smoothed with a
    Gaussian of ``sigma`` frames. For clips whose support changes between body parts of different size on the two
    characters (hands, back, feet in a get-up), where no single shift keeps every support on the floor."""
    target = np.maximum(np.interp(np.arange(clip.num_frames) / clip.fps, times, dm_low), 0.0)  # (F,)
    corr = target - lowest_point(clip, model)
    k = np.arange(-3 * int(np.ceil(sigma)), 3 * int(np.ceil(sigma)) + 1)
    w = np.exp(-0.5 * (k / sigma) ** 2)
    corr = np.convolve(np.pad(corr, len(k) // 2, mode="edge"), w / w.sum(), mode="valid")
    pos = clip.root_pos.astype(np.float64)
    pos[:, 2] += corr
    return Clip(clip.name, clip.fps, pos, clip.root_quat, clip.dof_pos, loop=clip.loop)


def retarget(
    name: str, path: Path, ground: str = "clip", fps: float = DEFAULT_FPS, cfg: HumanoidCfg | None = None
) -> tuple[Clip, dict]:
    """One DeepMimic clip as a normalised :class:`Clip` at ``fps``, and its conversion numbers (joint limits, fit).

    ``ground``: "clip" (one vertical shift, :func:`alas.motion.clips.normalise_root`) or "frame"
    (:func:`ground_per_frame`, needs pybullet)."""
    cfg = cfg or HumanoidCfg()
    model = humanoid_model(cfg)
    times, pos, quat, joints, loop = read_deepmimic(path)
    t = np.arange(int(np.floor(times[-1] * fps + 1e-2)) + 1) / fps
    u = np.interp(np.minimum(t, times[-1]), times, np.arange(len(times)))  # (F,) fractional source frames
    pos, quat = resample_linear(pos, u), resample_quat(quat, u)
    joints = {k: resample_linear(v, u) if v.ndim == 1 else resample_quat(v, u) for k, v in joints.items()}
    body = model.body
    scale = (np.linalg.norm(body("L_Knee").pos) + np.linalg.norm(body("L_Ankle").pos)) / (DM_THIGH + DM_SHIN)
    c = DM_TO_OURS
    local = dm_local_rotations(joints)
    dof, raw = local_rotations_to_dof(local, model, stand_pose(cfg))
    root_rot = c @ quat_to_mat(quat) @ c.T  # (F, 3, 3)
    # DeepMimic's root is at its hips; ours is above them: put our hip centre on the scaled DeepMimic root
    hip_mid = 0.5 * (body("L_Hip").pos + body("R_Hip").pos)  # (3,) in the pelvis frame
    root_pos, root_quat = normalise_root(scale * pos @ c.T - root_rot @ hip_mid, mat_to_quat(root_rot), dof, model)
    clip = Clip(name, fps, root_pos, root_quat, dof, loop=loop)
    info = dict(source_frames=len(times), source_duration=float(times[-1]), leg_scale=float(scale))
    if ground == "frame":
        dm_times, dm_low = dm_lowest_heights(path)
        clip = ground_per_frame(clip, dm_times, dm_low, model)
        target = np.maximum(np.interp(np.arange(clip.num_frames) / fps, dm_times, dm_low), 0.0)
        gap = lowest_point(clip, model) - target
        info["ground_gap"] = (float(gap.min()), float(gap.max()))
    # joint ranges: how far the exact decomposition lies outside; fit: angle between each target local rotation
    # and the rotation of the hinge angles kept
    out = np.maximum(raw - model.jnt_range[1:, 1], 0) + np.maximum(model.jnt_range[1:, 0] - raw, 0)  # (F, 69)
    fit = {}
    for b, rot in local.items():
        i = 3 * ACTUATED_BODIES.index(b)
        err = quat_to_axis_angle(mat_to_quat(np.swapaxes(rot, -1, -2) @ euler_xyz_to_mat(dof[:, i : i + 3])))
        fit[b] = np.rad2deg(np.linalg.norm(err, axis=-1))  # (F,)
    worst = max(fit, key=lambda b: fit[b].max())
    info.update(
        max_outside_deg=float(np.rad2deg(out.max())),
        max_outside_joint=JOINT_NAMES[int(np.argmax(out.max(0)))],
        frames_outside=float((out.max(1) > 1e-6).mean()),
        worst_fit_deg=float(fit[worst].max()),
        worst_fit_body=worst,
        mean_fit_deg=float(np.mean([f.mean() for f in fit.values()])),
    )
    return clip, info


def sanity(clip: Clip, model=None) -> dict:
    """Foot contact numbers of a clip (m, m/s): per frame the lower foot's height (sole above the floor), the
    lowest points of feet and body, and the median slide of the lower foot while it is within ``FOOT_CONTACT`` of the
    floor (the slower of its ankle and toe, horizontal)."""
    model = humanoid_model() if model is None else model
    feet = foot_heights(clip, model)  # (F, 2)
    low, lower = feet.min(1), feet.argmin(1)  # (F,)
    idx = [[BODY_NAMES.index(f"{s}_Ankle"), BODY_NAMES.index(f"{s}_Toe")] for s in "LR"]
    xy = body_positions(clip, model)[:, idx, :2]  # (F, 2 feet, 2 bodies, 2)
    speed = np.linalg.norm(np.gradient(xy, 1.0 / clip.fps, axis=0), axis=-1).min(-1)  # (F, 2)
    slide = speed[np.arange(clip.num_frames), lower][low < FOOT_CONTACT]
    return dict(
        frames=clip.num_frames,
        duration=clip.duration,
        lower_foot_max=float(low.max()),
        frames_foot_down=float((low < FOOT_CONTACT).mean()),
        foot_min=float(feet.min()),
        body_min=float(lowest_point(clip, model).min()),
        slide=float(np.median(slide)) if slide.size else float("nan"),
        root_speed=float(np.linalg.norm(clip.root_lin_vel[:, :2], axis=-1).mean()),
        pelvis_z=(float(clip.root_pos[:, 2].min()), float(clip.root_pos[:, 2].max())),
    )


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="data/motions/deepmimic", help="output folder for clips.npz")
    p.add_argument("--fps", type=float, default=DEFAULT_FPS)
    a = p.parse_args(argv)
    import pybullet_data  # only this one-off script needs pybullet

    src = Path(pybullet_data.getDataPath()) / "data" / "motions"
    clips = []
    print(
        "| clip | source frames | frames | s | lower foot max cm | frames with a foot < 3 cm | foot min cm "
        "| body min cm | slide m/s | root speed m/s | pelvis z m | ground gap cm | max outside range deg (joint) "
        "| frames outside | worst fit deg (body) | mean fit deg |"
    )
    print("|---" * 16 + "|")
    for name, (rel, ground) in CLIPS.items():
        clip, info = retarget(name, src / rel, ground, a.fps)
        s = sanity(clip)
        clips.append(clip)
        gap = info.get("ground_gap")
        gap = f"{100 * gap[0]:.1f} to {100 * gap[1]:.1f}" if gap else "-"
        print(
            f"| {name} | {info['source_frames']} | {s['frames']} | {s['duration']:.2f} | "
            f"{100 * s['lower_foot_max']:.1f} | {100 * s['frames_foot_down']:.0f} % | {100 * s['foot_min']:.1f} | "
            f"{100 * s['body_min']:.1f} | {s['slide']:.2f} | {s['root_speed']:.2f} | "
            f"{s['pelvis_z'][0]:.2f}-{s['pelvis_z'][1]:.2f} | {gap} | {info['max_outside_deg']:.0f} "
            f"({info['max_outside_joint']}) | {100 * info['frames_outside']:.0f} % | {info['worst_fit_deg']:.0f} "
            f"({info['worst_fit_body']}) | {info['mean_fit_deg']:.2f} |"
        )
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    save_bundle(out / "clips.npz", clips)
    print(
        f"leg scale {info['leg_scale']:.4f}; wrote {out / 'clips.npz'} ({(out / 'clips.npz').stat().st_size} bytes, "
        f"{sum(c.num_frames for c in clips)} frames)"
    )


if __name__ == "__main__":
    main()
