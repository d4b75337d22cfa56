"""Motion clips: hinge Euler angles, AMASS loading, the bundled DeepMimic set, checked against closed forms and
MuJoCo's forward kinematics."""

import mujoco
import numpy as np
import pytest
from conftest import load_tool

from alas.envs.humanoid import ACTUATED_BODIES, BODY_NAMES, JOINT_NAMES
from alas.motion import clips as mc
from alas.motion.retarget import (
    axis_angle_to_quat,
    euler_xyz_to_mat,
    fit_euler_xyz,
    mat_to_euler_xyz,
    quat_mul,
    quat_to_axis_angle,
    quat_to_mat,
    resample_linear,
    resample_times,
)

MODEL = mc.humanoid_model()
RANGES = MODEL.jnt_range[1:]  # (69, 2): hinges in JOINT_NAMES order after the free joint
PELVIS_Z = 0.94  # pelvis height with the feet flat on z = 0 at 1.72 m (alas.envs.humanoid._segment_layout)


def _rx(a):
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def _ry(a):
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _rz(a):
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def _random_dof(rng, n):
    """(n, 69) angles strictly inside the joint ranges (2 % margin: off the two-branch boundaries)."""
    lo, hi = RANGES[:, 0], RANGES[:, 1]
    return lo + (hi - lo) * rng.uniform(0.02, 0.98, size=(n, 69))


def test_hinge_composition_matches_mujoco_and_decomposition_round_trips():
    rng = np.random.default_rng(0)
    dof = _random_dof(rng, 20)
    d = mujoco.MjData(MODEL)
    parent = {b: MODEL.body(MODEL.body(b).parentid[0]).name for b in ACTUATED_BODIES}
    for q in dof:
        d.qpos[:] = np.concatenate([[0, 0, 1, 1, 0, 0, 0], q])
        mujoco.mj_kinematics(MODEL, d)
        for i, body in enumerate(ACTUATED_BODIES):
            a, b, c = q[3 * i : 3 * i + 3]
            closed = _rx(a) @ _ry(b) @ _rz(c)
            local = d.body(parent[body]).xmat.reshape(3, 3).T @ d.body(body).xmat.reshape(3, 3)
            np.testing.assert_allclose(local, closed, atol=1e-9)  # MuJoCo composes the hinges x, then y, then z
            np.testing.assert_allclose(euler_xyz_to_mat(q[3 * i : 3 * i + 3]), closed, atol=1e-12)
            # the limits pick the branch: hip flexion past -90 deg and knee flexion past 90 deg come back too
            back = mat_to_euler_xyz(closed, RANGES[3 * i : 3 * i + 3, 0], RANGES[3 * i : 3 * i + 3, 1])
            np.testing.assert_allclose(back, q[3 * i : 3 * i + 3], atol=1e-9, err_msg=body)
            np.testing.assert_allclose(
                fit_euler_xyz(closed, RANGES[3 * i : 3 * i + 3, 0], RANGES[3 * i : 3 * i + 3, 1]),
                q[3 * i : 3 * i + 3],
                atol=1e-9,
            )


def test_unlimited_decomposition_is_exact_for_any_rotation():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(500, 4))
    m = quat_to_mat(q)
    e = mat_to_euler_xyz(m)
    assert np.all(np.abs(e[:, 1]) <= np.pi / 2 + 1e-12)
    np.testing.assert_allclose(euler_xyz_to_mat(e), m, atol=1e-12)
    # gimbal lock: b = +-90 deg, only a +- c is defined
    for b in (np.pi / 2, -np.pi / 2):
        lock = _rx(0.3) @ _ry(b) @ _rz(-0.7)
        np.testing.assert_allclose(euler_xyz_to_mat(mat_to_euler_xyz(lock)), lock, atol=1e-9)


def test_fit_stays_inside_limits_and_beats_clamping():
    rng = np.random.default_rng(2)
    i = 3 * ACTUATED_BODIES.index("L_Hip")
    lo, hi = RANGES[i : i + 3, 0], RANGES[i : i + 3, 1]
    m = quat_to_mat(rng.normal(size=(300, 4)))  # mostly outside the hip's range
    fit = fit_euler_xyz(m, lo, hi)
    clamped = np.clip(mat_to_euler_xyz(m, lo, hi), lo, hi)
    assert np.all(fit >= lo - 1e-12) and np.all(fit <= hi + 1e-12)
    err_fit = np.linalg.norm(euler_xyz_to_mat(fit) - m, axis=(1, 2))
    err_clamp = np.linalg.norm(euler_xyz_to_mat(clamped) - m, axis=(1, 2))
    assert np.all(err_fit <= err_clamp + 1e-9)
    assert np.mean(err_fit) < 0.9 * np.mean(err_clamp)


def test_resampling_keeps_every_fourth_frame_of_120_hz():
    u = resample_times(121, 120.0, 30.0)
    np.testing.assert_array_equal(u, np.arange(0, 121, 4))
    x = np.linspace(-1.0, 2.0, 121)[:, None] * np.array([1.0, -0.5, 0.25])  # (121, 3), linear in time
    np.testing.assert_array_equal(resample_linear(x, u), x[::4])
    # 50 Hz -> 30 Hz lands between frames: linear interpolation of a linear trajectory is exact
    u = resample_times(51, 50.0, 30.0)
    t = np.arange(51) / 50.0
    np.testing.assert_allclose(resample_linear(t, u), np.arange(len(u)) / 30.0, atol=1e-12)
    assert len(u) == 31


def _aa(q):
    return quat_to_axis_angle(q)


def _synthetic_amass(
    path,
    rate=120.0,
    seconds=1.0,
    speed=1.2,
    direction=0.4,
    yaw0=0.7,
    yaw_rate=0.5,
    knee=0.8,
    elbow=-0.6,
    width=72,
    rate_key="mocap_framerate",
):
    """An AMASS-like clip: upright SMPL body (global orientation Rz(yaw) Rx(90 deg), SMPL's canonical Y-up to
    Z-up), translating at ``speed`` m/s along world ``direction``, turning at ``yaw_rate``, left knee and left
    elbow rotated about SMPL's x and y axes."""
    f = int(round(rate * seconds)) + 1
    t = np.arange(f) / rate
    yaw = yaw0 + yaw_rate * t
    up = axis_angle_to_quat(np.array([np.pi / 2, 0, 0]))
    root = quat_mul(np.stack([np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)], -1), up)
    poses = np.zeros((f, width))
    poses[:, :3] = _aa(root)
    poses[:, 3 * 4] = knee  # L_knee about SMPL x (left): shin swings backward
    poses[:, 3 * 18 + 1] = elbow  # L_elbow about SMPL y (up)
    trans = np.stack([speed * t * np.cos(direction), speed * t * np.sin(direction), 0.3 + 0 * t], -1)
    np.savez(path, poses=poses, trans=trans, betas=np.zeros(10), **{rate_key: np.array(rate)})
    return dict(speed=speed, direction=direction, yaw0=yaw0, yaw_rate=yaw_rate, knee=knee, elbow=elbow)


@pytest.mark.parametrize("width,rate_key", [(72, "mocap_framerate"), (156, "mocap_frame_rate")])
def test_amass_clip_loads_resampled_and_normalised(tmp_path, width, rate_key):
    spec = _synthetic_amass(tmp_path / "walk.npz", width=width, rate_key=rate_key)
    clip = mc.load_amass(tmp_path / "walk.npz")
    assert clip.name == "walk" and clip.fps == 30.0 and clip.num_frames == 31
    assert clip.root_pos.shape == (31, 3) and clip.root_quat.shape == (31, 4) and clip.dof_pos.shape == (31, 69)
    assert clip.root_lin_vel.shape == (31, 3) and clip.root_ang_vel.shape == (31, 3) and clip.dof_vel.shape == (31, 69)
    t = np.arange(31) / 30.0
    # our pelvis x axis (forward) is SMPL's z; Rx(90 deg) turns it to world -y: heading yaw0 - 90 deg at frame 0.
    # Normalised: frame 0 at the origin with heading 0, so the path turns by -(yaw0 - 90 deg)
    rel = spec["direction"] - (spec["yaw0"] - np.pi / 2)
    expect_xy = spec["speed"] * t[:, None] * np.array([np.cos(rel), np.sin(rel)])
    np.testing.assert_allclose(clip.root_pos[:, :2], expect_xy, atol=1e-5)
    # the right leg stays straight: its sole (the lowest point) on the floor puts the pelvis at the standing height
    np.testing.assert_allclose(clip.root_pos[:, 2], PELVIS_Z, atol=1e-5)
    yaw = spec["yaw_rate"] * t
    expect_q = np.stack([np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)], -1)
    np.testing.assert_allclose(np.abs(np.sum(clip.root_quat * expect_q, -1)), 1.0, atol=1e-6)
    # velocities by finite differences: the known speed along the (rotated) direction, the known yaw rate
    np.testing.assert_allclose(
        clip.root_lin_vel[:, :2], spec["speed"] * np.array([np.cos(rel), np.sin(rel)])[None] + 0 * t[:, None], atol=1e-4
    )
    np.testing.assert_allclose(clip.root_lin_vel[:, 2], 0.0, atol=1e-4)
    np.testing.assert_allclose(clip.root_ang_vel, np.array([[0, 0, spec["yaw_rate"]]]).repeat(31, 0), atol=1e-4)
    # SMPL x (left) is our y: knee flexion; SMPL y (up) is our z: the elbow's z hinge
    expect = np.zeros(69)
    expect[JOINT_NAMES.index("L_Knee_y")] = spec["knee"]
    expect[JOINT_NAMES.index("L_Elbow_z")] = spec["elbow"]
    np.testing.assert_allclose(clip.dof_pos, expect[None].repeat(31, 0), atol=1e-5)
    np.testing.assert_allclose(clip.dof_vel, 0.0, atol=1e-3)


def test_amass_joint_outside_the_range_is_fitted_inside(tmp_path):
    _synthetic_amass(tmp_path / "bend.npz", knee=2.9)  # 166 deg: our knee stops at 150 deg
    clip = mc.load_amass(tmp_path / "bend.npz")
    assert clip.dof_pos[:, JOINT_NAMES.index("L_Knee_y")] == pytest.approx(np.deg2rad(150.0), abs=1e-6)


def _bad(path, **fields):
    np.savez(path, **fields)
    return path


@pytest.mark.parametrize(
    "fields,needle",
    [
        (dict(trans=np.zeros((5, 3)), mocap_framerate=60.0), "'poses'"),
        (dict(poses=np.zeros((5, 70)), trans=np.zeros((5, 3)), mocap_framerate=60.0), "'poses'"),
        (dict(poses=np.zeros((5, 72)), mocap_framerate=60.0), "'trans'"),
        (dict(poses=np.zeros((5, 72)), trans=np.zeros((4, 3)), mocap_framerate=60.0), "'trans'"),
        (dict(poses=np.zeros((5, 72)), trans=np.zeros((5, 3))), "mocap_framerate"),
        (dict(poses=np.zeros((5, 72)), trans=np.zeros((5, 3)), mocap_framerate=0.0), "'mocap_framerate'"),
        (dict(poses=np.full((5, 72), np.nan), trans=np.zeros((5, 3)), mocap_framerate=60.0), "'poses'"),
    ],
)
def test_bad_amass_input_names_file_and_field(tmp_path, fields, needle):
    path = _bad(tmp_path / "bad.npz", **fields)
    with pytest.raises(ValueError, match=needle) as e:
        mc.load_amass(path)
    assert str(path) in str(e.value)


def test_not_an_npz_is_reported(tmp_path):
    path = tmp_path / "notes.npz"
    path.write_text("not an archive")
    with pytest.raises(ValueError, match="notes.npz"):
        mc.load_amass(path)


def test_clip_set_from_a_directory(tmp_path):
    (tmp_path / "subject").mkdir()
    _synthetic_amass(tmp_path / "subject" / "a.npz")
    _synthetic_amass(tmp_path / "subject" / "b.npz", rate=60.0)
    np.savez(tmp_path / "subject" / "shape.npz", betas=np.zeros(16))  # AMASS's per-subject shape file
    clips = mc.load_clip_set(tmp_path)
    assert [c.name for c in clips] == ["subject/a", "subject/b"]
    assert all(c.fps == 30.0 and c.num_frames == 31 for c in clips)
    np.testing.assert_allclose(clips[0].dof_pos, clips[1].dof_pos, atol=1e-6)
    # a bundle written and read back is the same clips
    mc.save_bundle(tmp_path / "bundle.npz", clips)
    again = mc.load_clip_set([tmp_path / "bundle.npz"])
    assert [c.name for c in again] == ["subject/a", "subject/b"]
    np.testing.assert_array_equal(again[1].dof_pos, clips[1].dof_pos)
    with pytest.raises(ValueError, match="fps"):
        mc.load_clip_set(tmp_path / "bundle.npz", fps=60.0)


def test_forward_kinematics_of_the_rest_pose():
    clip = mc.Clip("rest", 30, [[0, 0, PELVIS_Z]] * 2, [[1, 0, 0, 0]] * 2, np.zeros((2, 69)))
    pos = mc.body_positions(clip)
    assert pos.shape == (2, 24, 3)
    # T-pose: pelvis 0.94 + torso 0.10 + spine 0.13 + chest 0.06 + thorax 0.13 = 1.36 m; out along +y by
    # thorax 0.07 + shoulder 0.105 + upper arm 0.26 + forearm 0.25 + wrist 0.04
    np.testing.assert_allclose(pos[0, BODY_NAMES.index("L_Hand")], [0, 0.725, 1.36], atol=1e-6)
    np.testing.assert_allclose(pos[0, BODY_NAMES.index("R_Ankle")], [0, -0.07, 0.08], atol=1e-6)
    np.testing.assert_allclose(mc.foot_heights(clip), 0.0, atol=1e-6)
    np.testing.assert_allclose(mc.lowest_point(clip), 0.0, atol=1e-6)


def test_deepmimic_conversion_of_known_poses():
    rd = load_tool("retarget_deepmimic")
    f = 3
    ident = np.tile([1.0, 0, 0, 0], (f, 1))
    joints = {name: (np.zeros(f) if n == 1 else ident.copy()) for name, n in rd.DM_JOINTS}
    joints["left_knee"] = np.full(f, -1.0)  # DeepMimic knees flex to negative angles about the link's z (right)
    joints["right_elbow"] = np.full(f, 0.5)  # elbows to positive ones
    chest = 0.3  # about DeepMimic's z (to its right): leans back
    joints["chest"] = np.tile([np.cos(chest / 2), 0, 0, np.sin(chest / 2)], (f, 1))
    raise_arm = np.pi / 2  # left arm about z: from hanging down to pointing forward
    joints["left_shoulder"] = np.tile([np.cos(raise_arm / 2), 0, 0, np.sin(raise_arm / 2)], (f, 1))
    local = rd.dm_local_rotations(joints)
    dof, raw = mc.local_rotations_to_dof(local, MODEL, np.zeros(69))
    np.testing.assert_allclose(dof, raw, atol=1e-12)  # all inside the ranges
    d = {j: dof[0, i] for i, j in enumerate(JOINT_NAMES)}
    assert d["L_Knee_y"] == pytest.approx(1.0) and d["R_Knee_y"] == pytest.approx(0.0)
    assert d["R_Elbow_z"] == pytest.approx(0.5)  # right elbow flexion is +z on our right arm
    for b in ("Torso", "Spine", "Chest"):
        assert d[f"{b}_y"] == pytest.approx(-chest / 3)  # +y leans forward on our trunk
    assert d["R_Shoulder_x"] == pytest.approx(np.pi / 2)  # our T-pose arm turned down
    # geometry by MuJoCo FK: the raised left arm points forward from the shoulder, the right one hangs down
    clip = mc.Clip("dm", 30, [[0, 0, 1.0]] * f, [[1, 0, 0, 0]] * f, dof)
    p = mc.body_positions(clip)[0]
    left = p[BODY_NAMES.index("L_Wrist")] - p[BODY_NAMES.index("L_Shoulder")]
    right = p[BODY_NAMES.index("R_Wrist")] - p[BODY_NAMES.index("R_Shoulder")]
    np.testing.assert_allclose(left / np.linalg.norm(left), [np.cos(chest), 0, np.sin(chest)], atol=1e-6)  # tilted up
    np.testing.assert_allclose(right[[1]], 0.0, atol=1e-6)
    assert right[2] < -0.4 and right[0] > 0.05  # hanging, forearm bent forward by the flexed elbow


EXPECTED = {
    "walk": 39,
    "run": 25,
    "walk_forward": 38,
    "turn_left0": 38,
    "turn_left1": 38,
    "turn_right0": 38,
    "turn_right1": 38,
    "getup_faceup": 114,
    "getup_facedown": 92,
}
WALKING = ("walk", "walk_forward", "turn_left0", "turn_left1", "turn_right0", "turn_right1")


def test_bundled_clips_are_sane():
    clips = {c.name: c for c in mc.bundled_clips()}
    assert {n: c.num_frames for n, c in clips.items()} == EXPECTED
    for name, c in clips.items():
        assert c.fps == 30.0
        assert np.all(c.dof_pos >= RANGES[:, 0] - 1e-6) and np.all(c.dof_pos <= RANGES[:, 1] + 1e-6), name
        np.testing.assert_allclose(np.linalg.norm(c.root_quat, axis=-1), 1.0, atol=1e-6)
        np.testing.assert_allclose(c.root_pos[0, :2], 0.0, atol=1e-6)
        q = c.root_quat[0].astype(np.float64)
        assert 2 * np.arctan2(q[3], q[0]) == pytest.approx(0.0, abs=1e-6)  # heading 0 at frame 0
        feet = mc.foot_heights(c)  # (F, 2), MuJoCo FK
        assert feet.min() > -0.02, name  # no foot more than 2 cm under the floor
        if name in WALKING:
            assert feet.min(1).max() < 0.03, name  # a foot on the floor (within 3 cm) at every frame
            assert feet.min() == pytest.approx(0.0, abs=1e-4)
            assert 0.5 < np.linalg.norm(c.root_lin_vel[:, :2], axis=-1).mean() < 1.5, name
    assert np.linalg.norm(clips["run"].root_lin_vel[:, :2], axis=-1).mean() > 2.5
    assert (mc.foot_heights(clips["run"]).min(1) > 0.05).any()  # the run has a flight phase
    for name in ("getup_faceup", "getup_facedown"):
        assert clips[name].root_pos[0, 2] < 0.35 and clips[name].root_pos[-1, 2] > 0.85  # lying -> standing
