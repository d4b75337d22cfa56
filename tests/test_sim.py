"""BatchedSim against MuJoCo's C engine, and its reset / instability / overflow bookkeeping."""

import mujoco
import numpy as np
import pytest
import torch
import warp as wp

from alas.envs import humanoid_cfg
from alas.envs.humanoid import ActionMap, HumanoidCfg, add_floor_and_options, build_humanoid_spec
from alas.envs.rng import normal, uniform
from alas.envs.rotations import quat_to_mat
from alas.envs.sim import BatchedSim, SimCfg, apply_options, yaml_defaults

N = 4


def _model(contacts: bool = True) -> mujoco.MjModel:
    m = add_floor_and_options(build_humanoid_spec(humanoid_cfg(yaml_defaults()))).compile()  # drives for the defaults
    if not contacts:
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    return m


def _c_control_step(m, d, ctrl, decimation):
    d.ctrl[:] = ctrl
    for _ in range(decimation):
        mujoco.mj_step(m, d)


def _random_ctrl(m, steps, seed):
    """(steps, N, nu) PD targets: stand pose + 0.3 * smooth random actions."""
    amap = ActionMap(m, HumanoidCfg(), scale=0.3)
    rng = np.random.default_rng(seed)
    a = np.cumsum(rng.normal(0, 0.3, (steps, N, m.nu)), axis=0).clip(-1.5, 1.5)
    return amap(a)


def test_open_loop_without_contacts_matches_c_engine():
    """100 physics steps (25 control steps) of a falling, actuated humanoid, per world."""
    m = _model(contacts=False)
    cfg = SimCfg(num_envs=N, device="cpu")
    sim = BatchedSim(m, cfg)
    apply_options(m, cfg)  # C engine gets the very same options
    q0 = np.tile(m.key_qpos[0], (N, 1))
    q0[:, 0] = np.arange(N)  # worlds start apart; and with different actions
    sim.reset_worlds(torch.ones(N, dtype=torch.bool), torch.as_tensor(q0, dtype=torch.float32))
    ctrl = _random_ctrl(m, 25, seed=0)
    ds = [mujoco.MjData(m) for _ in range(N)]
    for w, d in enumerate(ds):
        d.qpos[:] = q0[w]
    for t in range(25):
        sim.ctrl.copy_(torch.as_tensor(ctrl[t], dtype=torch.float32))
        sim.step()
        for w, d in enumerate(ds):
            _c_control_step(m, d, ctrl[t, w], cfg.decimation)
    qpos_c = np.stack([d.qpos for d in ds])
    qvel_c = np.stack([d.qvel for d in ds])
    assert np.abs(qpos_c[:, 7:] - qpos_c[0, 7:]).max() > 0.05  # worlds really differ
    np.testing.assert_allclose(sim.qpos.numpy(), qpos_c, atol=1e-4)
    np.testing.assert_allclose(sim.qvel.numpy(), qvel_c, atol=1e-3)
    # kinematics was refreshed after the last substep: xpos matches the final qpos
    xpos_c = []
    for d in ds:
        mujoco.mj_kinematics(m, d)
        xpos_c.append(d.xpos.copy())
    np.testing.assert_allclose(sim.xpos.numpy(), np.stack(xpos_c), atol=1e-4)
    # body rotations, as the env reads them (quat_to_mat of xquat), against the C engine's xmat
    rot = quat_to_mat(sim.xquat).numpy().reshape(N, m.nbody, 9)
    np.testing.assert_allclose(rot, np.stack([d.xmat for d in ds]), atol=1e-4)


def _contact_pairs(d) -> frozenset:
    return frozenset(tuple(sorted(c.geom)) for c in d.contact[: d.ncon])


@pytest.mark.parametrize("qacc_smooth,contact_forces", [(True, False), (False, False), (True, True)])
def test_one_control_step_with_contacts_matches_c_engine(qacc_smooth, contact_forces):
    """From states taken along a C trajectory with floor contacts, one control step each. ``sim.qacc_smooth=false``
    (mujoco_warp skips the unconstrained acceleration and M's factorisation; Newton starts from the warm start) must
    reach the same step: it changes where the solver starts, not what it solves. ``sim.contact_forces=true`` gives
    the last substep's contact wrenches (C: ``mj_rnePostConstraint`` at the state before that substep), else zeros.

    Sampled states are ones whose contact set stays the same over the step's substeps: a contact that starts
    or ends inside the step switches on in one engine a substep before the other (float32 vs float64 at the
    contact margin) and then the trajectories differ by more than any rounding."""
    m = _model(contacts=True)
    cfg = SimCfg(num_envs=N, device="cpu", qacc_smooth=qacc_smooth, contact_forces=contact_forces)
    apply_options(m, cfg)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    ctrl = _random_ctrl(m, 120, seed=1)[:, 0]
    states, ctrls, taken = [], [], -10
    for t in range(120):  # ~4 s of random motion on the floor
        start = (d.qpos.copy(), d.qvel.copy(), d.qacc_warmstart.copy())
        pairs = {_contact_pairs(d)}
        d.ctrl[:] = ctrl[t]
        for _ in range(cfg.decimation):
            mujoco.mj_step(m, d)
            pairs.add(_contact_pairs(d))
        if t >= 5 and t >= taken + 5 and len(states) < N and len(pairs) == 1 and d.ncon > 0:
            states.append(start)
            taken = t
            ctrls.append(ctrl[t])
    assert len(states) == N
    sim = BatchedSim(m, cfg)
    qpos = torch.as_tensor(np.stack([s[0] for s in states]), dtype=torch.float32)
    qvel = torch.as_tensor(np.stack([s[1] for s in states]), dtype=torch.float32)
    sim.reset_worlds(torch.ones(N, dtype=torch.bool), qpos, qvel)
    sim.ctrl.copy_(torch.as_tensor(np.stack(ctrls), dtype=torch.float32))
    sim.d.qacc_smooth.zero_()
    sim.step()
    # the switch reached mujoco_warp: the unconstrained acceleration is computed, or left untouched
    assert (wp.to_torch(sim.d.qacc_smooth).abs().max().item() > 0) == qacc_smooth
    ncontact = 0
    for w, (q, v, warm) in enumerate(states):
        dc = mujoco.MjData(m)
        dc.qpos[:], dc.qvel[:], dc.qacc_warmstart[:] = q, v, warm
        mujoco.mj_forward(m, dc)
        ncontact += dc.ncon
        _c_control_step(m, dc, ctrls[w], cfg.decimation - 1)
        mujoco.mj_forward(m, dc)
        mujoco.mj_rnePostConstraint(m, dc)
        cfrc_ext = dc.cfrc_ext.copy()
        mujoco.mj_step(m, dc)
        np.testing.assert_allclose(sim.qpos[w].numpy(), dc.qpos, atol=5e-4, err_msg=f"world {w}")
        np.testing.assert_allclose(sim.qvel[w].numpy(), dc.qvel, atol=2e-2, err_msg=f"world {w}")
        if contact_forces:
            assert np.abs(cfrc_ext).max() > 10.0  # the floor really pushes (N, N m)
            np.testing.assert_allclose(
                sim.cfrc_ext[w].numpy(), cfrc_ext, atol=1e-2 * np.abs(cfrc_ext).max(), err_msg=f"world {w}"
            )
    if not contact_forces:
        assert not sim.cfrc_ext.any()
    assert ncontact >= N and int(sim.nacon[0]) >= N  # both engines really had floor contacts
    assert not sim.unstable.any()


def test_masked_reset_changes_only_selected_worlds():
    m = _model()
    sim = BatchedSim(m, SimCfg(num_envs=N, device="cpu"))
    q = torch.as_tensor(np.tile(m.key_qpos[0], (N, 1)), dtype=torch.float32)
    sim.reset_worlds(torch.ones(N, dtype=torch.bool), q)
    sim.ctrl.copy_(torch.as_tensor(_random_ctrl(m, 1, seed=2)[0], dtype=torch.float32))
    for _ in range(3):
        sim.step()
    before = {k: getattr(sim, k).clone() for k in ("qpos", "qvel", "xpos", "xquat", "ctrl")}
    mask = torch.tensor([False, True, False, True])
    q_new = q.clone()
    q_new[:, 0] += 2.0
    q_new[:, 2] += 0.1
    v_new = torch.zeros(N, m.nv)
    v_new[:, 0] = 0.5
    sim.reset_worlds(mask, q_new, v_new)
    for k, v in before.items():
        torch.testing.assert_close(getattr(sim, k)[~mask], v[~mask], rtol=0, atol=0, msg=k)
    torch.testing.assert_close(sim.qpos[mask], q_new[mask])
    torch.testing.assert_close(sim.qvel[mask], v_new[mask])
    assert (sim.ctrl[mask] == 0).all()
    # forward kinematics of the reset worlds was recomputed: pelvis body at the new root
    torch.testing.assert_close(sim.xpos[mask, 1], q_new[mask, :3])


def test_nan_world_is_reset_and_counted_while_others_continue():
    m = _model()
    cfg = SimCfg(num_envs=N, device="cpu")
    q = torch.as_tensor(np.tile(m.key_qpos[0], (N, 1)), dtype=torch.float32)
    ctrl = torch.as_tensor(_random_ctrl(m, 1, seed=3)[0], dtype=torch.float32)
    runs = []
    for poison in (False, True):
        sim = BatchedSim(m, cfg)
        sim.reset_worlds(torch.ones(N, dtype=torch.bool), q)
        sim.ctrl.copy_(ctrl)
        sim.step()
        if poison:
            sim.qvel[2, 10] = float("nan")
        sim.step()
        flagged = sim.unstable.clone()
        sim.step()
        runs.append((sim.qpos.clone(), flagged, sim.unstable_count.clone(), sim))
    (q_ref, f_ref, c_ref, _), (q_bad, f_bad, c_bad, sim) = runs
    assert not f_ref.any() and c_ref.sum() == 0
    assert f_bad.tolist() == [False, False, True, False]
    assert c_bad.tolist() == [0, 0, 1, 0]
    assert torch.isfinite(q_bad).all()
    keep = torch.tensor([True, True, False, True])
    torch.testing.assert_close(q_bad[keep], q_ref[keep], rtol=0, atol=1e-5)
    # the poisoned world restarted from qpos0 (rest pose at its initial height)
    assert abs(q_bad[2, 2].item() - m.qpos0[2]) < 0.05


def test_too_few_contacts_are_reported_not_silently_dropped():
    m = _model()
    sim = BatchedSim(m, SimCfg(num_envs=N, device="cpu", nconmax=2))
    q = torch.as_tensor(np.tile(m.key_qpos[0], (N, 1)), dtype=torch.float32)
    sim.reset_worlds(torch.ones(N, dtype=torch.bool), q)
    for _ in range(2):
        sim.step()
    rep = sim.overflow_report()
    assert rep["worlds_lost_contacts"] > 0 and rep["lossy_steps"] > 0
    assert {"BROADPHASE", "NARROWPHASE"} & set(rep["types"])
    ok = BatchedSim(m, SimCfg(num_envs=N, device="cpu"))
    ok.reset_worlds(torch.ones(N, dtype=torch.bool), q)
    ok.step()
    assert ok.overflow_report()["worlds_lost_contacts"] == 0


def test_per_world_model_field():
    m = _model(contacts=False)
    sim = BatchedSim(m, SimCfg(num_envs=N, device="cpu", per_world_fields=("body_mass",)))
    mass = sim.model_field("body_mass")
    assert mass.shape == (N, m.nbody)
    mass[1] *= 2.0  # heavier world 1 (inertia left as is: only the field view is under test)
    assert torch.allclose(mass[0], torch.as_tensor(m.body_mass, dtype=mass.dtype))
    with pytest.raises(KeyError, match="per_world_fields"):
        sim.model_field("geom_size")
    with pytest.raises(ValueError, match="not MjModel fields"):
        BatchedSim(m, SimCfg(num_envs=N, device="cpu", per_world_fields=("no_such_field",)))


def test_bad_config_errors():
    m = _model()
    with pytest.raises(ValueError, match="sim.cone"):
        BatchedSim(m, SimCfg(num_envs=1, device="cpu", cone="round"))
    with pytest.raises(ValueError, match="num_envs"):
        BatchedSim(m, SimCfg(num_envs=0, device="cpu"))
    with pytest.raises(ValueError, match="device="):
        BatchedSim(m, SimCfg(num_envs=1, device="tpu"))


def test_random_streams_are_keyed_per_world_and_episode():
    w = torch.arange(6)
    e = torch.tensor([0, 0, 1, 1, 2, 2])
    u = uniform(7, w, e, stream=3, count=5)
    # the same (seed, world, episode, stream) gives the same numbers in any batch
    torch.testing.assert_close(uniform(7, w[4:5], e[4:5], 3, 5), u[4:5], rtol=0, atol=0)
    assert not torch.equal(uniform(7, w, e + 1, 3, 5), u)  # next episode differs
    assert not torch.equal(uniform(7, w, e, 4, 5), u)  # other stream differs
    assert not torch.equal(uniform(8, w, e, 3, 5), u)  # other seed differs
    big = uniform(0, torch.arange(8), torch.zeros(8, dtype=torch.long), 0, 50_000)
    assert ((big >= 0) & (big < 1)).all()
    assert abs(big.mean().item() - 0.5) < 0.005 and abs(big.var().item() - 1 / 12) < 0.002
    g = normal(0, torch.arange(8), torch.zeros(8, dtype=torch.long), 1, 50_000)
    assert abs(g.mean().item()) < 0.01 and abs(g.std().item() - 1) < 0.01


def _ref_unit(seed, world, episode, stream, j):
    """SplitMix64 streams in Python integers (the reference for alas.envs.rng's Warp kernels)."""
    from alas.envs.rng import GOLDEN, M1, M2

    mask = 2**64 - 1

    def mix(x):
        x = ((x ^ (x >> 30)) * M1) & mask
        x = ((x ^ (x >> 27)) * M2) & mask
        return x ^ (x >> 31)

    k = mix((seed * GOLDEN + stream) & mask)
    k = mix(k ^ ((world * GOLDEN) & mask))
    k = mix(k ^ ((episode * M1) & mask))
    bits = mix(k ^ mix((j * GOLDEN + 1) & mask))
    return (bits >> 11) * 2.0**-53


def test_random_streams_match_a_python_reference():
    import math

    w, e = torch.tensor([0, 3, 1_000_000]), torch.tensor([0, 7, 2**40])
    u = uniform(11, w, e, stream=5, count=4)
    ref = np.array([[_ref_unit(11, int(wi), int(ei), 5, j) for j in range(4)] for wi, ei in zip(w, e)])
    np.testing.assert_array_equal(u.numpy(), np.minimum(ref.astype(np.float32), np.float32(1 - 2**-24)))
    g = normal(11, w, e, stream=5, count=3)
    ref_g = [
        [
            math.sqrt(-2 * math.log(_ref_unit(11, int(wi), int(ei), 5, j)))
            * math.cos(2 * math.pi * _ref_unit(11, int(wi), int(ei), 5, 3 + j))
            for j in range(3)
        ]
        for wi, ei in zip(w, e)
    ]
    np.testing.assert_allclose(g.numpy(), np.array(ref_g, dtype=np.float32), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-12), (torch.float32, 1e-6)])
def test_quat_to_mat_matches_mju_quat2mat(dtype, tol):
    q = torch.randn(200, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    q = q / q.norm(dim=-1, keepdim=True)
    ref = np.zeros((len(q), 9))
    for i, qi in enumerate(q.numpy()):
        mujoco.mju_quat2Mat(ref[i], qi)
    got = quat_to_mat(q.to(dtype).reshape(50, 4, 4))  # any leading dims
    assert got.shape == (50, 4, 3, 3) and got.dtype == dtype
    np.testing.assert_allclose(got.reshape(-1, 9).double().numpy(), ref, atol=tol)
