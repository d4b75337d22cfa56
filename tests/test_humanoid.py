"""The SMPL humanoid's structure, checked against MuJoCo's C engine."""

import mujoco
import numpy as np
import pytest

from alas.envs.humanoid import (
    ACTUATED_BODIES,
    BODY_NAMES,
    HUMANOID_GEOM_GROUP,
    JOINT_NAMES,
    ActionMap,
    HumanoidCfg,
    add_floor_and_options,
    build_humanoid_spec,
    disable_self_collision,
    load_humanoid_spec,
    stand_pose,
)


def _compile(**kw):
    return add_floor_and_options(build_humanoid_spec(HumanoidCfg(**kw))).compile()


def test_topology_and_names(humanoid_model):
    m = humanoid_model
    assert m.nbody == 25  # world + 24 SMPL bodies
    assert [m.body(i).name for i in range(1, 25)] == list(BODY_NAMES)
    assert (m.nq, m.nv, m.nu) == (76, 75, 69)
    assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert [m.joint(i).name for i in range(1, m.njnt)] == list(JOINT_NAMES)
    assert [m.actuator(i).name for i in range(m.nu)] == list(JOINT_NAMES)
    # each hinge is about its body's local x, y, z in that order, at the body origin
    for i, body in enumerate(ACTUATED_BODIES):
        for k in range(3):
            j = m.joint(f"{body}_{'xyz'[k]}")
            assert m.body(j.bodyid[0]).name == body
            np.testing.assert_allclose(j.axis, np.eye(3)[k])
            np.testing.assert_allclose(j.pos, 0.0)
    # actuators drive their own joint with a position servo and a torque limit
    for a in range(m.nu):
        assert m.actuator_trnid[a, 0] == a + 1
        assert m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE
        assert m.actuator_forcelimited[a]
    body_groups = {m.geom_group[g] for g in range(m.ngeom) if m.geom_bodyid[g] > 0}
    assert body_groups == {HUMANOID_GEOM_GROUP}
    assert set(m.geom_condim[m.geom_bodyid > 0]) == {3}


def test_pd_gains_follow_groups(humanoid_model):
    m = humanoid_model
    kp = {m.actuator(a).name: m.actuator_gainprm[a, 0] for a in range(m.nu)}
    kd = {m.actuator(a).name: -m.actuator_biasprm[a, 2] for a in range(m.nu)}
    assert kp["L_Knee_y"] == 800 and kd["L_Knee_y"] == 80
    assert kp["Chest_x"] == 1000 and kp["R_Toe_z"] == 500 and kp["L_Wrist_y"] == 300
    assert m.actuator_forcerange[m.actuator("L_Hip_x").id, 1] == 1000
    assert m.actuator_forcerange[m.actuator("Head_z").id, 1] == 250
    # armature = kp / (2 pi 10 Hz)^2 per hinge
    arm = {m.joint(j).name: m.dof_armature[m.jnt_dofadr[j]] for j in range(1, m.njnt)}
    assert arm["L_Knee_y"] == pytest.approx(800 / (20 * np.pi) ** 2)
    assert arm["L_Wrist_y"] == pytest.approx(300 / (20 * np.pi) ** 2)


@pytest.mark.parametrize("height,mass", [(1.72, 70.0), (1.55, 55.0), (1.90, 90.0)])
def test_dimensions_scale_with_parameters(height, mass):
    m = _compile(height=height, mass=mass)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    assert m.body_subtreemass[1] == pytest.approx(mass, rel=1e-6)
    pelvis_z = d.xpos[m.body("Pelvis").id, 2]
    assert pelvis_z == pytest.approx(0.94 * height / 1.72, abs=1e-6)
    if height == 1.72:
        assert 0.93 <= pelvis_z <= 0.95
    # head top at the body height, feet on the floor
    head = m.geom("Head_geom").id
    assert d.geom_xpos[head, 2] + m.geom_size[head, 0] == pytest.approx(height, abs=0.01)
    lowest = min(_geom_bottom(m, d, g) for g in range(m.ngeom) if m.geom_bodyid[g] > 0)
    assert lowest == pytest.approx(0.0, abs=1e-9)


def _geom_bottom(m, d, g):
    """Lowest world z of geom g (boxes: exact corner, capsules/spheres: sphere-swept)."""
    c, rot, s = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3), m.geom_size[g]
    if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
        return c[2] - np.abs(rot[2]) @ s
    if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return c[2] - abs(rot[2, 2]) * s[1] - s[0]
    return c[2] - s[0]


@pytest.mark.parametrize("pose", ["rest", "stand"])
def test_no_self_contacts_in_rest_and_stand_pose(humanoid_model, pose):
    m = humanoid_model
    d = mujoco.MjData(m)
    if pose == "stand":
        mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    mujoco.mj_forward(m, d)
    self_contacts = [
        (m.geom(c.geom1).name, m.geom(c.geom2).name)
        for c in d.contact[: d.ncon]
        if m.geom_bodyid[c.geom1] > 0 and m.geom_bodyid[c.geom2] > 0
    ]
    assert self_contacts == []


def test_stands_under_pd_for_two_seconds(humanoid_model):
    m = humanoid_model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    amap = ActionMap(m, HumanoidCfg(), scale=0.3)
    d.ctrl[:] = amap(np.zeros(69))
    for _ in range(240):
        mujoco.mj_step(m, d)
    assert d.qpos[2] == pytest.approx(0.94, abs=0.02)
    assert np.all(np.isfinite(d.qpos))


@pytest.mark.parametrize("std", [0.5, 1.0])
def test_exploration_noise_does_not_diverge(humanoid_model, std):
    """Gaussian actions (the policy's initial exploration, std 0.5; 1.0 later) at 30 Hz for 2 s in the C engine:
    no world diverges. With a flat 0.02 kg m^2 armature, 15 of 16 such worlds reached |qvel| > 500."""
    m = humanoid_model
    amap = ActionMap(m, HumanoidCfg(), scale=0.3)
    rng = np.random.default_rng(0)
    peak = []
    for _ in range(6):
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
        for _ in range(60):
            d.ctrl[:] = amap(rng.normal(0.0, std, 69))
            for _ in range(4):
                mujoco.mj_step(m, d)
            peak.append(np.abs(d.qvel[6:]).max())
    assert np.all(np.isfinite(peak)) and max(peak) < 100.0


def test_action_map_zero_is_stand_and_clips_to_ranges(humanoid_model):
    import torch

    m = humanoid_model
    amap = ActionMap(m, HumanoidCfg(), scale=0.3)
    np.testing.assert_allclose(amap(np.zeros(69)), stand_pose(HumanoidCfg()))
    big = amap(np.full(69, 100.0))
    np.testing.assert_allclose(big, amap.hi)
    t = amap(torch.full((5, 69), -100.0, dtype=torch.float64))
    np.testing.assert_allclose(t.numpy(), np.broadcast_to(amap.lo, (5, 69)))
    with pytest.raises(ValueError, match="action_scale"):
        ActionMap(m, HumanoidCfg(), scale=4.0)


def test_right_side_mirrors_left(humanoid_model):
    m = humanoid_model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    for body in BODY_NAMES:
        if body.startswith("L_"):
            left, right = d.xpos[m.body(body).id], d.xpos[m.body("R_" + body[2:]).id]
            np.testing.assert_allclose(right, left * [1, -1, 1], atol=1e-12)
            lr = m.jnt_range[m.joint(body + "_x").id]
            rr = m.jnt_range[m.joint("R_" + body[2:] + "_x").id]
            np.testing.assert_allclose(rr, -lr[::-1])


def test_external_mjcf_round_trip_and_missing_joint_error(tmp_path):
    xml = build_humanoid_spec().to_xml()
    good = tmp_path / "good.xml"
    good.write_text(xml)
    m = load_humanoid_spec(good).compile()
    assert m.nu == 69
    bad = tmp_path / "bad.xml"
    bad.write_text(xml.replace('name="L_Knee_y"', 'name="knee_renamed"'))
    with pytest.raises(ValueError, match=r"missing 0 SMPL bodies \[\] and 1 hinge joints \['L_Knee_y'\]") as e:
        load_humanoid_spec(bad)
    assert str(bad) in str(e.value)
    with pytest.raises(FileNotFoundError, match="mjcf_path"):
        load_humanoid_spec(tmp_path / "nope.xml")


def test_cli_writes_viewer_mjcf(tmp_path):
    from alas.envs import humanoid

    out = tmp_path / "h.xml"
    humanoid.main(["--out", str(out), "--height", "1.8", "--mass", "80"])
    m = mujoco.MjModel.from_xml_path(str(out))
    assert m.nu == 69 and m.body_subtreemass[1] == pytest.approx(80.0)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def _contact_pairs(m, qpos):
    """Geom-name pairs of MuJoCo's contacts at ``qpos``: (humanoid-humanoid, humanoid-other)."""
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    hum = m.geom_group == HUMANOID_GEOM_GROUP
    pairs = [(c.geom1, c.geom2) for c in d.contact[: d.ncon]]
    names = lambda ps: sorted((m.geom(a).name, m.geom(b).name) for a, b in ps)  # noqa: E731
    return names([p for p in pairs if hum[p[0]] and hum[p[1]]]), names([p for p in pairs if hum[p[0]] != hum[p[1]]])


def test_disable_self_collision_keeps_every_other_contact():
    """MuJoCo's C engine at 30 random joint configurations, pelvis at 0.85 m (so some limbs reach the floor): with
    self-collision the limbs touch each other, without it none do, and the contacts with the floor are the same
    (mujoco_warp's pair list: ``tests/test_scene.py``)."""
    on = add_floor_and_options(build_humanoid_spec()).compile()
    off = disable_self_collision(add_floor_and_options(build_humanoid_spec())).compile()
    assert on.ngeom == off.ngeom
    rng = np.random.default_rng(0)
    lo, hi = on.jnt_range[1:, 0], on.jnt_range[1:, 1]
    n_self = n_floor = 0
    for _ in range(30):
        q = np.concatenate([[0.0, 0.0, 0.85, 1.0, 0.0, 0.0, 0.0], rng.uniform(lo, hi)])
        self_on, other_on = _contact_pairs(on, q)
        self_off, other_off = _contact_pairs(off, q)
        assert self_off == [] and other_off == other_on
        n_self, n_floor = n_self + len(self_on), n_floor + len(other_on)
    assert n_self > 0 and n_floor > 0  # the configurations do make limbs overlap and touch the floor
