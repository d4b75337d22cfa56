"""The adversarial motion prior (alas.algos.amp, alas.motion.amp_obs, alas.motion.reference_starts): AMP features
against hand computations and MuJoCo, the discriminator's losses against closed forms, the replay buffer and the
expert windows, PPO with and without the prior, checkpoints, and reference-state starts."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch
from conftest import compose_cfg, train_cfg
from omegaconf import OmegaConf

import alas.envs
import alas.train
from alas.algos.amp import AMP, ExpertWindows, ReplayBuffer, gradient_penalty, lsgan_loss, style_reward
from alas.algos.checkpoint import load_checkpoint, slim_checkpoint
from alas.envs.humanoid import BODY_NAMES, NUM_DOF
from alas.motion import reference_starts
from alas.motion.amp_obs import (
    FIELDS,
    FRAME_DIM,
    KEY_BODIES,
    FrameWindow,
    clip_features,
    frame_from_sim,
    moving_features,
)
from alas.motion.clips import bundled_clips, humanoid_model
from alas.motion.retarget import mat_to_quat, quat_conj, quat_mul, quat_to_axis_angle

AMP_CPU = ("prior=amp", "prior.batch_size=64", "prior.hidden_dims=[64,32]")  # a small discriminator for CPU runs


def small_amp(num_envs: int, num_steps: int, **overrides) -> AMP:
    """:class:`AMP` with ``cfg/prior/amp.yaml``'s arguments, bundled clips, no reference starts, and ``overrides``."""
    prior = OmegaConf.to_container(compose_cfg("prior=amp").prior, resolve=True)
    kwargs = {k: v for k, v in prior.items() if k != "name"} | {"clips": "bundled", "reference_starts": 0.0}
    return AMP(num_envs=num_envs, num_steps=num_steps, **(kwargs | overrides))


def _rz(a):
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def _ry(a):
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _field(feat: torch.Tensor, name: str) -> torch.Tensor:
    start = 0
    for n, d in FIELDS:
        if n == name:
            return feat[..., start : start + d]
        start += d
    raise KeyError(name)


def scalars(run_dir: Path) -> dict[str, list[float]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [e.value for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


NEW_TAGS = (
    "Loss/amp_discriminator",
    "Loss/amp_grad_penalty",
    "Reward/style",
    "Reward/task",
    "AMP/expert_output",
    "AMP/policy_output",
)


# --------------------------------------------------------------------------- features


def test_features_of_a_hand_built_state():
    """Pelvis at heading 2.3 rad pitched by 0.4 rad, known velocities and key-body offsets: every field is the hand
    computation in the heading frame (rotation matrices built here, not by the code under test)."""
    yaw, pitch = 2.3, 0.4
    rot = _rz(yaw) @ _ry(pitch)
    root = np.array([1.0, -2.0, 0.9])
    v_heading = np.array([1.2, -0.3, 0.1])  # m/s in the heading frame
    w_body = np.array([0.2, -0.5, 0.7])  # rad/s in the pelvis frame (MuJoCo's qvel[3:6])
    rng = np.random.default_rng(0)
    offsets = rng.uniform(-1, 1, (len(KEY_BODIES), 3))  # key bodies relative to the pelvis, heading frame
    dof, dof_vel = rng.uniform(-1, 1, NUM_DOF), rng.uniform(-3, 3, NUM_DOF)
    qpos = np.concatenate([root, mat_to_quat(rot), dof])
    qvel = np.concatenate([_rz(yaw) @ v_heading, w_body, dof_vel])
    xpos = rng.uniform(-3, 3, (len(BODY_NAMES), 3))  # other bodies: anything
    for name, off in zip(KEY_BODIES, offsets):
        xpos[BODY_NAMES.index(name)] = root + _rz(yaw) @ off
    t = lambda a: torch.tensor(a, dtype=torch.float32)[None]  # noqa: E731
    feat = frame_from_sim(t(qpos), t(qvel), t(xpos))[0]
    assert feat.shape == (FRAME_DIM,) == (166,)
    expected = np.concatenate(
        [[0.9], _ry(pitch)[:, 0], _ry(pitch)[:, 2], v_heading, _ry(pitch) @ w_body, dof, dof_vel, offsets.reshape(-1)]
    )
    np.testing.assert_allclose(feat.numpy(), expected, atol=2e-6)


def test_simulator_angular_velocity_is_the_world_rate_of_mujocos_integration():
    """qvel[3:6] as MuJoCo integrates it (mj_integratePos): the feature's angular velocity, turned back from the
    heading frame, is the world-frame rate log(q(t + dt) q(t)^-1) / dt."""
    model = humanoid_model()
    rng = np.random.default_rng(1)
    for _ in range(5):
        qpos = model.qpos0.copy()
        q = rng.normal(size=4)
        qpos[3:7] = q / np.linalg.norm(q)
        qvel = np.zeros(model.nv)
        qvel[3:6] = rng.uniform(-2, 2, 3)
        dt = 1e-5
        after = qpos.copy()
        mujoco.mj_integratePos(model, after, qvel, dt)
        w_world = quat_to_axis_angle(quat_mul(after[3:7], quat_conj(qpos[3:7]))) / dt
        rot = _quat_mat(qpos[3:7])
        yaw = np.arctan2(rot[1, 0], rot[0, 0])
        t = lambda a: torch.tensor(a, dtype=torch.float32)[None]  # noqa: E731
        feat = frame_from_sim(t(qpos), t(qvel), torch.zeros(1, len(BODY_NAMES), 3))[0]
        np.testing.assert_allclose(_rz(yaw) @ _field(feat, "root_ang_vel").numpy(), w_world, atol=1e-3)


@pytest.fixture(scope="module")
def env_follow():
    return alas.envs.make_env(compose_cfg("task=follow"), 3, "cpu", seed=0)


def test_a_clip_frame_has_the_same_features_in_the_env_and_in_the_clip(env_follow):
    """Three frames of the run clip set as the env's state (the full scene, so the env's body ids and MuJoCo-Warp's
    kinematics): ``HSIEnv.amp_frame`` equals the clip path's features (MuJoCo's FK on the bare humanoid)."""
    env = env_follow
    clip = bundled_clips()[1]
    frames = [3, 10, 20]
    qpos, qvel = env.sim.qpos.clone(), env.sim.qvel.clone()
    cq = torch.tensor(clip.qpos()[frames], dtype=torch.float32)
    mats = np.stack([_quat_mat(q) for q in clip.qpos()[frames, 3:7]])
    w_body = np.einsum("nji,nj->ni", mats, clip.root_ang_vel[frames])  # R^T w_world
    qpos[:, :76] = cq
    qvel[:, 0:3] = torch.tensor(clip.root_lin_vel[frames])
    qvel[:, 3:6] = torch.tensor(w_body, dtype=torch.float32)
    qvel[:, 6 : 6 + NUM_DOF] = torch.tensor(clip.dof_vel[frames])
    saved = env.sim.qpos.clone(), env.sim.qvel.clone()
    try:
        env.sim.reset_worlds(torch.ones(3, dtype=torch.bool), qpos, qvel)
        got = env.amp_frame()
    finally:
        env.sim.reset_worlds(torch.ones(3, dtype=torch.bool), *saved)
    want = clip_features(clip)[frames]
    for name, _ in FIELDS:
        torch.testing.assert_close(_field(got, name), _field(want, name), atol=2e-5, rtol=0, msg=name)


def test_windows_stack_oldest_first_and_restart_at_resets():
    win = FrameWindow(2, 3, dim=1)
    f = lambda *v: torch.tensor(v, dtype=torch.float32)[:, None]  # noqa: E731
    assert win.reset(f(1, 10))[:, :, 0].tolist() == [[1, 1, 1], [10, 10, 10]]
    win.push(f(2, 20), torch.tensor([False, False]))
    out = win.push(f(3, 30), torch.tensor([False, True]))
    assert out[:, :, 0].tolist() == [[1, 2, 3], [30, 30, 30]]


def _feature_names() -> list[str]:
    from alas.envs.humanoid import JOINT_NAMES

    names = []
    for field, dim in FIELDS:
        names += [f"{field}:{JOINT_NAMES[i] if field.startswith('dof') else i}" for i in range(dim)]
    return names


# DeepMimic's humanoid3d has spherical hips, ankles, shoulders, chest and neck, hinge knees and elbows, and no toes,
# thorax, wrists or hands; the heading frame zeroes the root tangent's y. Those features never move in the clips.
_STILL_JOINTS = [f"{s}_{b}_{a}" for s in "LR" for b in ("Toe", "Thorax", "Wrist", "Hand") for a in "xyz"] + [
    f"{s}_{j}" for s in "LR" for j in ("Knee_x", "Knee_z", "Elbow_x", "Elbow_y")
]
BUNDLED_STILL = {"root_rot:1"} | {f"{f}:{j}" for f in ("dof_pos", "dof_vel") for j in _STILL_JOINTS}
BUNDLED_MOVING = [n for n in _feature_names() if n not in BUNDLED_STILL]


def test_moving_features_leave_out_what_no_clip_moves():
    frames = torch.zeros(6, FRAME_DIM)
    frames[:3, 0] = torch.tensor([0.9, 0.8, 0.7])  # moves in the first clip only
    frames[:, 5] = 0.3  # constant, not zero
    frames[4, 100] = 1e-7  # below the tolerance
    frames[2, 165] = -0.2
    assert moving_features(frames).tolist() == [0, 165]
    names = _feature_names()
    frames = torch.cat([clip_features(c) for c in bundled_clips()])
    assert [names[i] for i in moving_features(frames)] == BUNDLED_MOVING  # 101 features


def test_the_discriminator_ignores_features_no_clip_moves():
    """Env frames (all 166 features, through ``attach`` and ``observe``) that differ only in features the clips never
    move (toes, wrists, a knee's side axes) get the same style reward; one moved feature changes it."""
    torch.manual_seed(0)
    amp = small_amp(2, 3, window=2, hidden_dims=[16])
    names = _feature_names()
    assert [names[i] for i in amp.features] == BUNDLED_MOVING
    frame = clip_features(bundled_clips()[0])[:2]  # (2, FRAME_DIM)
    still = torch.tensor([n in BUNDLED_STILL for n in names])
    other = frame.clone()
    other[:, still] += torch.randn(2, int(still.sum()))
    moved = frame.clone()
    moved[:, names.index("dof_pos:L_Knee_y")] += 0.5
    no = torch.zeros(2, dtype=torch.bool)

    def style(f):  # the style part of observe's reward after two steps of the env frame f
        env = type("FrameEnv", (), {"dt": 1.0 / 30.0, "amp_frame": lambda self: f})()
        amp.attach(env)
        amp.observe(torch.zeros(2), no)
        return amp.observe(torch.zeros(2), no) / amp.style_weight

    s = [style(f) for f in (frame, other, moved)]
    torch.testing.assert_close(s[0], s[1])
    assert (s[0] - s[2]).abs().min() > 1e-4


# --------------------------------------------------------------------------- discriminator terms


def test_gradient_penalty_of_linear_and_quadratic_discriminators():
    """D(x) = w.x + b: the penalty is |w|^2 and its gradient w.r.t. w is 2 w; D(x) = x A x / 2: mean |A x|^2."""
    torch.manual_seed(0)
    lin = torch.nn.Linear(7, 1)
    x = torch.randn(32, 7, requires_grad=True)
    gp = gradient_penalty(lin(x), x)
    torch.testing.assert_close(gp, lin.weight.square().sum())
    gp.backward()
    torch.testing.assert_close(lin.weight.grad, 2 * lin.weight.detach())
    a = torch.randn(7, 7)
    a = a + a.T
    x = torch.randn(64, 7, requires_grad=True)
    gp = gradient_penalty(0.5 * ((x @ a) * x).sum(-1), x)
    torch.testing.assert_close(gp, (x.detach() @ a).square().sum(-1).mean())


def test_least_squares_loss_and_style_reward_closed_forms():
    d_e, d_p = torch.tensor([1.0, 0.0, 2.0]), torch.tensor([-1.0, 1.0])
    assert lsgan_loss(d_e, d_p).item() == pytest.approx((0 + 1 + 1) / 3 + (0 + 4) / 2)
    d = torch.tensor([1.0, 0.0, 2.0, -1.0, 3.0, 5.0, 1.5])
    assert style_reward(d).tolist() == pytest.approx([1.0, 0.75, 0.75, 0.0, 0.0, 0.0, 1 - 0.25 * 0.25])


def test_a_discriminator_step_is_the_gradient_of_the_documented_loss():
    """With a linear discriminator, a frozen normaliser, SGD and constant samples, one step moves the weights by
    the closed-form gradient of E_e[(D-1)^2] + E_p[(D+1)^2] + (grad_penalty + logit_reg + weight_decay) |w|^2."""
    torch.manual_seed(0)
    amp = small_amp(
        2,
        3,
        window=2,
        hidden_dims=[8],
        learning_rate=0.1,
        batch_size=4,
        grad_penalty=5.0,
        logit_reg=0.05,
        weight_decay=1e-4,
        replay_size=8,
        replay_keep=0.5,
    )
    dim = amp.rollout.shape[-1]  # 2 frames of the features the clips move
    amp.discriminator = torch.nn.Sequential(torch.nn.Linear(dim, 1))
    amp.optimizer = torch.optim.SGD(amp.discriminator.parameters(), lr=0.01)
    amp.eval()  # the normaliser does not update: mean 0, std 1
    p, e = torch.randn(dim) * 0.1, torch.randn(dim) * 0.1
    amp.rollout[:] = p
    amp.expert = type("Const", (), {"sample": lambda self, n: e.expand(n, dim)})()
    w0, b0 = amp.discriminator[0].weight.detach().clone()[0], amp.discriminator[0].bias.detach().clone()[0]
    xp, xe = p / 1.01, e / 1.01  # (x - 0) / (1 + eps)
    dp, de = w0 @ xp + b0, w0 @ xe + b0
    grad_w = 2 * (de - 1) * xe + 2 * (dp + 1) * xp + 2 * (5.0 + 0.05 + 1e-4) * w0
    grad_b = 2 * (de - 1) + 2 * (dp + 1)
    terms = amp.discriminator_step(mini_batch_size=100)
    torch.testing.assert_close(amp.discriminator[0].weight.detach()[0], w0 - 0.01 * grad_w)
    torch.testing.assert_close(amp.discriminator[0].bias.detach()[0], b0 - 0.01 * grad_b)
    torch.testing.assert_close(terms["amp_grad_penalty"], w0.square().sum())
    torch.testing.assert_close(terms["amp_discriminator"], (de - 1) ** 2 + (dp + 1) ** 2)
    torch.testing.assert_close(terms["AMP/expert_output"], de)
    torch.testing.assert_close(terms["AMP/policy_output"], dp)


# --------------------------------------------------------------------------- buffers


def test_replay_buffer_keeps_the_newest_rows_and_samples_them_uniformly():
    buf = ReplayBuffer(100, 1)
    for chunk in torch.arange(350.0).split(37):
        buf.insert(chunk[:, None])
    assert len(buf) == 100 and sorted(buf.data[:, 0].tolist()) == list(range(250, 350))
    buf.insert(torch.arange(1000.0, 1250.0)[:, None])  # more than the capacity at once: its newest 100
    assert sorted(buf.data[:, 0].tolist()) == list(range(1150, 1250))
    small = ReplayBuffer(100, 1)
    small.insert(torch.arange(40.0)[:, None])
    assert len(small) == 40
    g = torch.Generator().manual_seed(0)
    n = 200_000
    counts = torch.bincount(small.sample(n, generator=g)[:, 0].long(), minlength=40)
    assert counts.shape == (40,)  # only the filled rows are drawn
    chi2 = ((counts - n / 40) ** 2 / (n / 40)).sum().item()
    assert chi2 < 77.0  # the chi-square 0.9999 quantile at 39 degrees of freedom is ~77
    with pytest.raises(ValueError, match="empty replay buffer"):
        ReplayBuffer(4, 1).sample(1)


def test_expert_windows_stay_inside_one_clip_and_weigh_clips_by_their_windows():
    """Frames encode (clip, frame index); a window is K consecutive frames of one clip, clips come in proportion to
    their F - K + 1 windows, and a clip shorter than K is never drawn."""
    k, lengths = 4, [10, 30, 3, 20]
    clips = [
        torch.stack([torch.full((f,), float(c)), torch.arange(f, dtype=torch.float32)], -1)
        for c, f in enumerate(lengths)
    ]
    ex = ExpertWindows(clips, k, ["a", "b", "short", "d"])
    assert ex.num_windows == 7 + 27 + 17 and ex.names == ["a", "b", "d"]
    w = ex.sample(60_000, generator=torch.Generator().manual_seed(0)).view(-1, k, 2)
    assert torch.equal(w[:, :, 0], w[:, :1, 0].expand(-1, k))  # one clip per window
    assert torch.equal(w[:, 1:, 1] - w[:, :-1, 1], torch.ones(len(w), k - 1))  # consecutive frames
    counts = torch.bincount(w[:, 0, 0].long(), minlength=4).float()
    assert counts[2] == 0
    for c, windows in ((0, 7), (1, 27), (3, 17)):
        assert counts[c].item() == pytest.approx(60_000 * windows / 51, rel=0.05)
    with pytest.raises(ValueError, match="no motion clip has the 40 frames"):
        ExpertWindows(clips, 40)


# --------------------------------------------------------------------------- training


@pytest.mark.usefixtures("fake_make_env")
def test_without_the_prior_the_update_is_rsl_rls(tmp_path):
    """prior=none (the default): ALAS's PPO trains exactly as rsl_rl's (same seed: identical weights and Adam
    moments), and the checkpoint has no discriminator."""
    from test_train import assert_same, weights

    ours = alas.train.train(train_cfg(tmp_path / "ours", "max_iterations=2", "prior=none"))
    alas.train.train(train_cfg(tmp_path / "rsl", "max_iterations=2", "algo.class_name=rsl_rl.algorithms:PPO"))
    assert_same(weights(Path(ours["checkpoint"])), weights(tmp_path / "rsl" / "model_2.pt"))
    state = load_checkpoint(ours["checkpoint"])
    assert "amp_state_dict" not in state and "amp_optimizer_state_dict" not in state
    assert not any(t.startswith(("Reward/", "AMP/", "Loss/amp")) for t in scalars(tmp_path / "ours"))


@pytest.mark.usefixtures("fake_make_env")
def test_the_prior_needs_alas_ppo(tmp_path):
    with pytest.raises(ValueError, match=r"prior=amp needs algo.class_name=alas.algos.ppo:PPO"):
        alas.train.train(
            train_cfg(
                tmp_path,
                "max_iterations=1",
                "algo.class_name=rsl_rl.algorithms:PPO",
                *AMP_CPU,
                "prior.reference_starts=0",
            )
        )


@pytest.mark.usefixtures("fake_make_env")
@pytest.mark.parametrize(
    "overrides", [("model=mlp",), ("model=alas", "stages.iterations=[1,1,1]"), ("model=tokenhsi",)]
)
def test_every_model_trains_with_the_prior_and_logs_it(tmp_path, overrides):
    """mlp, tokenhsi and the staged ALAS model (one iteration in each stage) train with the prior on the fake env;
    every iteration logs the discriminator's losses and outputs and both rewards."""
    iters = 3 if "model=alas" in overrides else 1
    summary = alas.train.train(
        train_cfg(
            tmp_path,
            f"max_iterations={iters}",
            "algo.num_steps_per_env=8",
            *AMP_CPU,
            "prior.reference_starts=0",
            *overrides,
        )
    )
    assert summary["iteration"] == iters
    tags = scalars(tmp_path)
    for tag in NEW_TAGS:
        assert len(tags.get(tag, [])) == iters, tag
        assert all(np.isfinite(tags[tag])), tag
    assert all(0.0 <= r <= 1.0 for r in tags["Reward/style"])
    if "model=alas" in overrides:
        assert tags["Train/stage"] == [1, 2, 3]


@pytest.mark.slow
def test_one_training_iteration_on_the_real_env_with_the_prior(tmp_path):
    """Follow on the real env with the default prior config (reference starts on): one iteration runs and logs
    the new scalars; the discriminator's state is in the checkpoint."""
    summary = alas.train.train(
        train_cfg(
            tmp_path,
            "num_envs=2",
            "max_iterations=1",
            "task.layout.pool_size=16",
            "algo.num_steps_per_env=8",
            "prior=amp",
        )
    )
    assert summary["iteration"] == 1
    tags = scalars(tmp_path)
    for tag in NEW_TAGS:
        assert len(tags.get(tag, [])) == 1 and np.isfinite(tags[tag][0]), tag
    assert 0.0 <= tags["Reward/style"][0] <= 1.0
    state = load_checkpoint(tmp_path / "model_1.pt")
    amp_state = state["amp_state_dict"]
    assert amp_state["discriminator.0.weight"].shape == (1024, 10 * amp_state["features"].numel())
    size = slim_checkpoint(tmp_path / "model_1.pt", tmp_path / "slim.pt")  # the default discriminator and MLP
    assert size <= 3 * 2**20, size / 2**20


@pytest.mark.usefixtures("fake_make_env")
@pytest.mark.slow
def test_checkpoints_restore_the_discriminator(tmp_path):
    """A full checkpoint restores the discriminator, its normaliser and its Adam state; the slim resume file keeps
    its weights in fp16 (normaliser exact) and no Adam state, and loads as fp32 with Adam restarting."""
    from test_train import assert_same

    cfg = train_cfg(
        tmp_path / "a", "max_iterations=2", "algo.num_steps_per_env=8", *AMP_CPU, "prior.reference_starts=0"
    )
    alas.train.train(cfg)
    ck, slim = tmp_path / "a" / "model_2.pt", tmp_path / "slim.pt"
    full = load_checkpoint(ck)
    assert full["amp_optimizer_state_dict"]["state"]  # Adam has moments after two updates
    assert int(full["amp_state_dict"]["normalizer.count"]) > 0

    def fresh():
        return alas.train.make_runner(
            cfg,
            alas.envs.make_env(cfg, 16, "cpu", 1),
            log_dir=None,
            device="cpu",
            run_cfg=OmegaConf.to_container(cfg, resolve=True),
        )

    runner = fresh()
    assert not torch.equal(
        runner.alg.amp.state_dict()["discriminator.0.weight"], full["amp_state_dict"]["discriminator.0.weight"]
    )
    runner.load(str(ck))
    assert_same(runner.alg.amp.state_dict(), full["amp_state_dict"])
    saved, now = full["amp_optimizer_state_dict"], runner.alg.amp.optimizer.state_dict()
    assert saved["param_groups"] == now["param_groups"]
    for i, st in saved["state"].items():
        assert_same(st, now["state"][i])

    slim_checkpoint(ck, slim)
    small = load_checkpoint(slim)
    assert "amp_optimizer_state_dict" not in small
    params = set(full["parameter_keys"]["amp_state_dict"])
    assert params == {k for k in full["amp_state_dict"] if k.startswith("discriminator.")}

    def rows8(w):  # int8 rows, one fp16 scale per row: the row's largest |w| / 127
        scale = (w.abs().amax(1, keepdim=True) / 127).half().float()
        return torch.round(w / scale).clamp(-127, 127) * scale

    widened = {}
    for k, v in full["amp_state_dict"].items():
        got = small["amp_state_dict"][k]
        if k in params and v.ndim == 2:  # a weight matrix: int8 rows, each off by at most half its row's step
            assert got["rows8"].dtype == torch.int8 and got["scale"].dtype == torch.float16, k
            widened[k] = rows8(v)
            assert (widened[k] - v).abs().max() <= 0.5 * v.abs().max() / 127 * 1.01, k
        else:
            want = v.half() if k in params else v
            assert got.dtype == want.dtype and torch.equal(got, want), k
            widened[k] = want.float() if k in params else want
    runner = fresh()
    runner.load(str(slim))
    assert runner.alg.amp.optimizer.state_dict()["state"] == {}
    for k, v in runner.alg.amp.state_dict().items():
        want = widened[k]
        assert v.dtype == full["amp_state_dict"][k].dtype, k
        torch.testing.assert_close(v, want, rtol=0, atol=1e-7, msg=k)


def _amp_weights(path: Path) -> dict[str, torch.Tensor]:
    """The PPO weights and Adam moments of a checkpoint plus the discriminator's, its normaliser's and its Adam's."""
    from test_train import weights

    s = load_checkpoint(path)
    out = weights(path) | {f"amp.{k}": v for k, v in s["amp_state_dict"].items()}
    for i, st in s["amp_optimizer_state_dict"]["state"].items():
        out |= {f"amp_adam.{i}.{k}": v for k, v in st.items()}
    return out


@pytest.mark.usefixtures("fake_make_env")
@pytest.mark.slow
def test_a_resumed_run_with_the_prior_is_bit_identical_with_exact_resume(tmp_path):
    """4 iterations straight against 2 + a resume to 4 (fake env, whose state the checkpoint keeps): with
    prior.exact_resume every weight, Adam moment and discriminator value is the same; without it the resumed run
    refills its windows and replay buffer and drifts (so the saved runtime state is what makes it exact)."""
    from test_train import assert_same

    base = ("algo.num_steps_per_env=8", *AMP_CPU, "prior.reference_starts=0", "prior.replay_size=300")

    def resumed(name: str, *extra: str) -> Path:
        alas.train.train(train_cfg(tmp_path / name, "max_iterations=2", *base, *extra))
        ck = tmp_path / name / "model_2.pt"
        alas.train.train(train_cfg(tmp_path / name, "max_iterations=4", f"resume={ck}", *base, *extra))
        return tmp_path / name / "model_4.pt"

    alas.train.train(train_cfg(tmp_path / "straight", "max_iterations=4", *base))
    straight = _amp_weights(tmp_path / "straight" / "model_4.pt")
    exact = resumed("exact", "prior.exact_resume=true")
    state = load_checkpoint(tmp_path / "exact" / "model_2.pt")["amp_runtime"]
    assert state["windows"].shape == (16, 10, len(BUNDLED_MOVING))  # one window per world
    assert state["replay"].shape[0] == 2 * 13  # ceil(0.1 x 16 worlds x 8 steps) kept per update
    assert_same(_amp_weights(exact), straight)
    refilled = _amp_weights(resumed("refilled"))
    assert "amp_runtime" not in load_checkpoint(tmp_path / "refilled" / "model_2.pt")
    assert any(not torch.equal(refilled[k], straight[k]) for k in straight if k.startswith("amp."))


@pytest.mark.slow
def test_the_discriminator_tells_clip_windows_from_random_action_windows(env_follow):
    """After four updates of 30 discriminator steps, each on a new rollout of random actions (Gaussian, std 1) in the
    real env and the replay of the earlier ones, >= 90 % of fresh clip windows score above 0 and >= 80 % of the
    windows of a fifth rollout below (targets +1 / -1), the mean outputs more than 1 apart (1.56-1.90 over env and
    torch seeds 1-3)."""
    env = env_follow
    torch.manual_seed(0)
    amp = small_amp(
        env.num_envs,
        32,
        window=10,
        hidden_dims=[64, 32],
        learning_rate=1e-3,
        batch_size=128,
        replay_size=1024,
        replay_keep=0.5,
    )
    amp.attach(env)

    def rollout():
        for _ in range(amp.num_steps):
            _, rewards, dones, _ = env.step(torch.randn(env.num_envs, env.num_actions))
            amp.observe(rewards, dones)

    for _ in range(4):
        rollout()
        amp.update_normalization(amp.num_steps * env.num_envs)
        for _ in range(30):
            amp.discriminator_step(128)
        amp.finish_update()
    rollout()  # windows the discriminator has not seen
    with torch.no_grad():
        d_policy = amp.discriminate(amp.rollout.flatten(0, 1))
        d_clip = amp.discriminate(amp.expert.sample(512))
    assert (d_clip > 0).float().mean() >= 0.9
    assert (d_policy < 0).float().mean() >= 0.8
    assert d_clip.mean() - d_policy.mean() > 1.0


@pytest.mark.usefixtures("fake_make_env")
def test_a_checkpoint_without_the_prior_loads_into_a_run_with_it(tmp_path, capsys):
    alas.train.train(train_cfg(tmp_path / "plain", "max_iterations=1"))
    summary = alas.train.train(
        train_cfg(
            tmp_path / "amp",
            "max_iterations=2",
            *AMP_CPU,
            "prior.reference_starts=0",
            f"resume={tmp_path / 'plain' / 'model_1.pt'}",
        )
    )
    assert summary["iteration"] == 2
    assert "has no AMP discriminator: it starts untrained" in capsys.readouterr().out


def test_a_rollout_step_with_the_prior_does_not_sync_with_the_host(tmp_path):
    """The style reward, the windows and the reference starts add no host sync to a training step (resets
    included)."""
    from test_env import _SyncRecorder

    cfg = train_cfg(
        tmp_path, "task=follow", "num_envs=4", "task.layout.pool_size=16", *AMP_CPU, "prior.reference_starts=1.0"
    )
    env = alas.envs.make_env(cfg, 4, "cpu", seed=0)
    runner = alas.train.make_runner(
        cfg, env, log_dir=None, device="cpu", run_cfg=OmegaConf.to_container(cfg, resolve=True)
    )
    assert runner.alg.amp is not None and env.reference_starts is not None
    runner.alg.train_mode()
    obs = env.get_observations()
    with torch.inference_mode():
        for t in range(6):
            if t == 3:
                env.episode_length_buf[:2] = env.max_episode_length  # time-outs: two worlds reset next step
            with _SyncRecorder() as rec:
                actions = runner.alg.act(obs)
                obs, rewards, dones, extras = env.step(actions)
                runner.alg.process_env_step(obs, rewards, dones, extras)
            assert rec.found == [], rec.found
    assert env.episode.max() > 1


def test_an_update_with_the_prior_syncs_with_the_host_once(tmp_path):
    """The discriminator steps, the normaliser update and the replay insertion add no host sync to the update
    (apart from rsl_rl's adaptive learning rate and torch's CPU Adam, as without the prior)."""
    from test_env import _SyncRecorder

    cfg = train_cfg(
        tmp_path, "task=follow", "num_envs=4", "task.layout.pool_size=16", "algo.num_steps_per_env=4", *AMP_CPU
    )
    env = alas.envs.make_env(cfg, 4, "cpu", seed=0)
    runner = alas.train.make_runner(
        cfg, env, log_dir=None, device="cpu", run_cfg=OmegaConf.to_container(cfg, resolve=True)
    )
    runner.alg.train_mode()
    obs = env.get_observations()
    for _ in range(2):  # the second update also samples the replay buffer
        with torch.inference_mode():
            for _ in range(4):
                obs, rewards, dones, extras = env.step(runner.alg.act(obs))
                runner.alg.process_env_step(obs, rewards, dones, extras)
            runner.alg.compute_returns(obs)
        with _SyncRecorder() as rec:
            losses = runner.alg.update()
        rest = [f for f in rec.found if "via torch.optim" not in f and "in _adapt_learning_rate" not in f]
        assert len(rest) <= 1, rest
    assert len(runner.alg.amp.replay) == 2 * 2  # 10 % of 16 windows, rounded up, per update
    assert {"amp_discriminator", "Reward/style"} <= losses.keys() and all(isinstance(v, float) for v in losses.values())


# --------------------------------------------------------------------------- reference starts


def test_reference_starts_take_a_clip_frame_at_the_layouts_start():
    """With fraction 1 every fresh Follow start is a clip frame: its joint angles and rates, its root height above
    the start's floor (plus the standing start's lift), its root velocities turned with its heading to the start's
    yaw; the XY and yaw are the standing start's."""
    n = 8
    env = alas.envs.make_env(compose_cfg("task=follow"), n, "cpu", seed=0)
    clips = bundled_clips()
    reference_starts.attach(env, clips, 1.0)
    ref = env.reference_starts
    assert ref.num_frames == 39 + 25 + 5 * 38 + 50 + 24  # the frames with only the feet near the floor
    everyone = torch.ones(n, dtype=torch.bool)
    env._reset_worlds(everyone)
    stand_q, _ = env.resets.standing_state(
        env._world, env.episode, env.layout, env.rot, torch.zeros(n, dtype=torch.long)
    )
    q, v = env.sim.qpos[:, :76], env.sim.qvel[:, :75]
    dist = (q[:, None, 7:] - ref.dof_pos[None]).abs().amax(-1)  # (n, M)
    frame = dist.argmin(1)
    assert bool((dist.min(1).values < 1e-6).all())  # the clip's joint angles, not the standing pose's
    torch.testing.assert_close(v[:, 6:], ref.dof_vel[frame])
    xy = torch.stack([reference_starts_xy(env, w) for w in range(n)])
    torch.testing.assert_close(q[:, :2], xy)
    torch.testing.assert_close(q[:, :2], stand_q[:, :2])
    floor = env.layouts.start_z[env.layout, 0] + float(env.cfg.reset.lift)
    torch.testing.assert_close(q[:, 2], floor + ref.root_z[frame])
    yaw = reference_starts.twist_heading(stand_q[:, 3:7])
    turn = yaw - reference_starts.twist_heading(ref.root_quat[frame])
    torch.testing.assert_close(
        torch.remainder(reference_starts.twist_heading(q[:, 3:7]) - yaw + np.pi, 2 * np.pi),
        torch.full((n,), np.pi),
        atol=1e-5,
        rtol=0,
    )
    c, s = torch.cos(turn), torch.sin(turn)
    lin = ref.lin_vel[frame]
    torch.testing.assert_close(
        v[:, :2], torch.stack([c * lin[:, 0] - s * lin[:, 1], s * lin[:, 0] + c * lin[:, 1]], -1)
    )
    # the world-frame angular velocity (pelvis frame in qvel) is the clip's, turned by the same yaw
    mats = torch.tensor(np.stack([_quat_mat(x) for x in q[:, 3:7].double().numpy()]), dtype=torch.float32)
    w_world = (mats @ v[:, 3:6, None])[..., 0]
    ang = ref.ang_vel[frame]
    torch.testing.assert_close(
        w_world[:, :2],
        torch.stack([c * ang[:, 0] - s * ang[:, 1], s * ang[:, 0] + c * ang[:, 1]], -1),
        atol=1e-5,
        rtol=0,
    )
    torch.testing.assert_close(w_world[:, 2], ang[:, 2], atol=1e-5, rtol=0)


def reference_starts_xy(env, w: int) -> torch.Tensor:
    """World ``w``'s start XY computed from the layout pool: the layout's first start turned by the world's
    rotation about the room's centre (the origin)."""
    xy = env.layouts.start_xy[env.layout[w], 0]
    a = env.rot[w]
    return torch.stack([torch.cos(a) * xy[0] - torch.sin(a) * xy[1], torch.sin(a) * xy[0] + torch.cos(a) * xy[1]])


def _quat_mat(q: np.ndarray) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, q)
    return m.reshape(3, 3)


def test_held_out_trials_never_start_from_a_clip_frame():
    """attach gives a held-out env nothing, and the hook leaves a held-out env's starts standing even with
    reference starts forced onto it."""
    n = 4
    env = alas.envs.make_env(compose_cfg("task=follow"), n, "cpu", seed=0, held_out=True)
    clips = bundled_clips()
    reference_starts.attach(env, clips, 1.0)
    assert getattr(env, "reference_starts", None) is None
    lo, hi = (torch.as_tensor(x, dtype=torch.float32) for x in (env.action_map.lo, env.action_map.hi))
    env.reference_starts = reference_starts.ReferenceStarts(clips, 1.0, 0, env.standing_pelvis_height, lo, hi)
    env._reset_worlds(torch.ones(n, dtype=torch.bool))
    stand_q, stand_v = env.resets.standing_state(
        env._world, env.episode, env.layout, env.rot, torch.zeros(n, dtype=torch.long)
    )
    torch.testing.assert_close(env.sim.qpos[:, :76], stand_q[:, :76])


def test_reference_starts_are_the_same_through_the_warp_kernel_resets():
    """sim.env_kernels: EnvKernels.reset applies the reference starts between its draws and the simulator's reset;
    the start states equal the torch path's."""
    clips = bundled_clips()
    sims = []
    for kernels in ("false", "true"):
        env = alas.envs.make_env(compose_cfg("task=follow", f"sim.env_kernels={kernels}"), 6, "cpu", seed=0)
        reference_starts.attach(env, clips, 1.0)
        env._reset_worlds(torch.ones(6, dtype=torch.bool))
        sims.append(env.sim)
    ref = env.reference_starts
    assert bool(((sims[1].qpos[:, None, 7:76] - ref.dof_pos[None]).abs().amax(-1).min(1).values < 1e-6).all())
    torch.testing.assert_close(sims[1].qpos, sims[0].qpos, atol=1e-6, rtol=0)
    torch.testing.assert_close(sims[1].qvel, sims[0].qvel, atol=1e-6, rtol=0)


def test_reference_starts_need_an_hsi_env():
    import fake_env

    with pytest.raises(ValueError, match="needs an HSIEnv"):
        reference_starts.attach(fake_env.FakeEnv(2), bundled_clips(), 0.5)


def test_reference_starts_use_the_configured_fraction_of_eligible_starts_only():
    clips = bundled_clips()
    lo, hi = torch.full((NUM_DOF,), -10.0), torch.full((NUM_DOF,), 10.0)
    ref = reference_starts.ReferenceStarts(clips, 0.5, seed=3, pelvis_height=0.94, joint_lo=lo, joint_hi=hi)
    n = 4000
    qpos = torch.zeros(n, 83)
    qpos[:, 3] = 1.0
    qpos[:, 2] = 0.96
    qvel = torch.zeros(n, 81)
    eligible = torch.arange(n) % 4 != 0
    world, episode = torch.arange(n), torch.ones(n, dtype=torch.long)
    q, v = ref(qpos, qvel, world, episode, eligible)
    used = (q[:, 7:76] != 0).any(-1)
    assert not bool(used[~eligible].any())
    assert int(used.sum()) == pytest.approx(0.5 * int(eligible.sum()), abs=4 * (0.25 * int(eligible.sum())) ** 0.5)
    torch.testing.assert_close(q[:, 76:], qpos[:, 76:])  # the box (qpos past the humanoid) is untouched
    q2, _ = ref(qpos, qvel, world, episode, eligible)
    assert torch.equal(q, q2)  # a function of (seed, world, episode)
    frame = (q[used, None, 7:76] - ref.dof_pos[None]).abs().amax(-1).argmin(1)
    torch.testing.assert_close(q[used, 2], 0.02 + ref.root_z[frame])  # the floor 0.96 - 0.94 plus the clip's height


def test_the_prior_config_is_off_by_default_and_typed():
    assert compose_cfg().prior.name == "none"
    cfg = compose_cfg("prior=amp")
    assert cfg.prior.window == 10 and list(cfg.prior.hidden_dims) == [1024, 512]
    assert (cfg.prior.task_weight, cfg.prior.style_weight) == (0.5, 0.5)
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException, match="Error merging override prior.window=many") as err:
        compose_cfg("prior=amp", "prior.window=many")
    assert "could not be converted to Integer" in str(err.value.__cause__)
    with pytest.raises(ConfigCompositionException, match="Could not override 'prior.window'"):
        compose_cfg("prior.window=10")  # prior=none has no window
