"""Three-stage ALAS protocol (alas.algos.stages) on CPU with the fake env (tests/fake_env.py)."""

from __future__ import annotations

import math
from pathlib import Path

import fake_env
import pytest
import torch
from conftest import train_cfg
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict

import alas.envs
import alas.train
from alas.algos import stage_losses as L
from alas.algos.checkpoint import load_checkpoint
from alas.algos.stages import StagePPO, StageRunner, pretrained_modules, stage_of, stream_inputs

pytestmark = pytest.mark.usefixtures("fake_make_env")


def make_cfg(run_dir: Path, *overrides: str):
    return train_cfg(run_dir, "model=alas", "stages.iterations=[2,2,2]", "sim.iterations_cpu=null", *overrides)


def make_runner(*overrides: str) -> StageRunner:
    """A StageRunner without a log dir (nothing written) on a fresh fake env."""
    torch.manual_seed(0)
    cfg = make_cfg(Path("unused"), *overrides)
    env = fake_env.FakeEnv(16)
    return StageRunner(env, alas.train.build_train_cfg(cfg, env), log_dir=None, device="cpu")


def collect_rollout(runner: StageRunner, returns: bool = True) -> TensorDict:
    """One rollout of ``runner``'s PPO on its env into storage (``num_steps_per_env`` steps), then (``returns``) the
    returns; gives the observation after the last step."""
    alg, env = runner.alg, runner.env
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(runner.cfg["num_steps_per_env"]):
            obs, rewards, dones, extras = env.step(alg.act(obs))
            alg.process_env_step(obs, rewards, dones, extras)
    if returns:
        alg.compute_returns(obs)
    return obs


def grads_of(alg: StagePPO) -> dict[str, torch.Tensor]:
    """Gradients of every actor and critic parameter that has one, by name."""
    named = list(alg.actor.named_parameters()) + list(alg.critic.named_parameters())
    return {k: p.grad.clone() for k, p in named if p.grad is not None}


def pretrained_state(alg: StagePPO) -> dict[str, torch.Tensor]:
    return {
        f"{m}.{k}": v.detach().clone()
        for m, mod in pretrained_modules(alg.actor).items()
        for k, v in mod.state_dict().items()
    }


def normalizer_state(alg: StagePPO) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in alg.actor.normalizer.state_dict().items()}


def same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def optimizer_ids(alg: StagePPO) -> set[int]:
    return {id(p) for g in alg.optimizer.param_groups for p in g["params"]}


def scalars(run_dir: Path) -> dict[str, list[float]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [e.value for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


# ---------------------------------------------------------------------------------------------- selection
def test_stage_schedule_and_model_selection(tmp_path):
    assert [stage_of(i, [2, 1, 3]) for i in range(7)] == [1, 1, 2, 3, 3, 3, 3]
    assert [stage_of(i, [0, 2, 1]) for i in range(3)] == [2, 2, 3]
    for model, staged in (("alas", True), ("alas_a1", True), ("alas_a3", True), ("mlp", False), ("tokenhsi", False)):
        cfg = make_cfg(tmp_path, f"model={model}")
        assert alas.train.uses_stages(cfg) is staged
        assert alas.train.total_iterations(cfg) == (6 if staged else cfg.task.iterations)
    assert not alas.train.uses_stages(make_cfg(tmp_path, "stages.enabled=false"))
    assert alas.train.total_iterations(make_cfg(tmp_path, "max_iterations=4")) == 4


@pytest.mark.parametrize(
    "model,routing",
    [
        ("alas", {"env_input": ["env"], "self_input": ["self"]}),
        ("alas_a1", {"self_input": ["self", "env"]}),
        ("alas_a2", {"env_input": ["env", "self"]}),
    ],
)
def test_stream_inputs_route_the_normalised_groups_as_the_variant_says(model, routing):
    """A1 reads [self, env] in its one stream, A2 [env, self]; the actor's forward encodes the same inputs."""
    alg = make_runner(f"model={model}").alg
    a = alg.actor
    obs = fake_env.FakeEnv(4, seed=1).get_observations()
    obs["self"] += torch.randn_like(obs["self"])
    norm = {g: a.normalizer(getattr(a, f"{g}_group"), obs[getattr(a, f"{g}_group")]) for g in ("self", "env")}
    ours, feats = stream_inputs(a, obs), a.features(obs)
    assert ours.keys() == routing.keys() == {k for k in feats if k.endswith("_input")}
    for k, groups in routing.items():
        expect = torch.cat([norm[g] for g in groups], dim=-1)
        assert torch.equal(ours[k], expect) and torch.equal(feats[k], expect), k


# ---------------------------------------------------------------------------------------------- stage 1
def test_stage1_encoders_learn_only_from_the_pretraining_losses():
    off = (
        "stages.pretrain.env_recon=0",
        "stages.pretrain.self_pred=0",
        "stages.pretrain.variance=0",
        "stages.pretrain.covariance=0",
        "stages.pretrain.self_recon=0",
        "stages.pretrain.env_delta=0",
    )
    runner = make_runner("stages.iterations=[5,0,0]", *off)
    enc, fusion = pretrained_state(runner.alg), runner.alg.actor.fusion.weights.detach().clone()
    runner.learn(1)
    assert same(enc, pretrained_state(runner.alg))  # no PPO gradient reaches the encoders
    assert not torch.equal(fusion, runner.alg.actor.fusion.weights)  # while PPO trains the fusion

    runner = make_runner("stages.iterations=[5,0,0]")
    enc = pretrained_state(runner.alg)
    runner.learn(1)
    after = pretrained_state(runner.alg)
    for m in ("env_encoder", "env_decoder", "env_delta_decoder", "self_encoder", "self_predictor", "self_decoder"):
        assert any(not torch.equal(enc[k], after[k]) for k in enc if k.startswith(m)), m


@pytest.mark.parametrize("pretrain_lr", [None, 3e-3])
def test_stage1_encoder_step_size(pretrain_lr):
    """Stage 1: the encoder group steps with ``pretrain.learning_rate`` whatever PPO's KL schedule does to the
    rest (null: PPO's); from stage 3 on every group has PPO's step size. Checked on the weights: Adam's first step
    with fresh moments moves every weight that has a gradient by lr (up to eps / |g|)."""
    lr = "null" if pretrain_lr is None else pretrain_lr
    runner = make_runner(
        "stages.iterations=[2,1,1]",
        f"stages.pretrain.learning_rate={lr}",
        "algo.num_learning_epochs=1",
        "algo.num_mini_batches=2",
        "algo.desired_kl=1e-9",
    )  # the 2nd mini-batch's KL: LR / 1.5
    alg = runner.alg
    enc = alg.actor.env_encoder.convs[0].weight
    snapshots = [enc.detach().clone()]
    alg.optimizer.register_step_post_hook(lambda *_: snapshots.append(enc.detach().clone()))
    collect_rollout(runner)
    runner.before_update(0)
    alg.update()
    assert alg.learning_rate == pytest.approx(1e-3 / 1.5)  # the schedule acted on PPO's step size
    groups = alg.optimizer.param_groups
    assert groups[0]["lr"] == alg.learning_rate
    assert groups[1]["lr"] == pytest.approx(alg.learning_rate if pretrain_lr is None else pretrain_lr)
    first = (snapshots[1] - snapshots[0]).abs()
    torch.testing.assert_close(
        first[first > 0].max(), torch.tensor(1e-3 if pretrain_lr is None else pretrain_lr), rtol=1e-3, atol=0
    )
    alg.set_stage(2)
    alg.set_stage(3)
    assert [g["lr"] for g in alg.optimizer.param_groups] == [alg.learning_rate] * 2


def test_self_prediction_targets_are_the_next_window():
    alg = make_runner().alg
    env = fake_env.FakeEnv(16, seed=2)
    obs = torch.stack([env.get_observations() for _ in range(3)])  # (S=3, N)
    for s in range(3):
        obs[s]["self"] += s
    last = env.get_observations()
    dones = torch.zeros(3, 16, 1, dtype=torch.uint8)
    dones[1, :4] = 1
    aux = alg._self_targets(obs, last, dones)
    with torch.no_grad():
        expect = alg.actor.self_encoder(stream_inputs(alg.actor, obs[2])["self_input"])[:, -1]
        expect_last = alg.actor.self_encoder(stream_inputs(alg.actor, last)["self_input"])[:, -1]
    assert torch.allclose(aux["target"][1], expect) and torch.allclose(aux["target"][2], expect_last)
    assert aux["valid"].sum() == 3 * 16 - 4 and not aux["valid"][1, :4].any()


def test_self_reconstruction_term():
    """``pretrain.self_recon``: weight x the mean squared error of the self decoder on the normalised self window
    (``recon_weighting=feature``), computed here from the modules directly; no decoder with a positive weight is a
    configuration error."""
    alg = make_runner("stages.pretrain.self_recon=0.5", "stages.pretrain.recon_weighting=feature").alg
    obs = fake_env.FakeEnv(16, seed=3).get_observations()
    terms = alg._pretrain_terms(obs, None)
    a = alg.actor
    x = a.normalizer(a.self_group, obs[a.self_group])  # (N, T, d_self)
    expect = 0.5 * (a.self_decoder(a.self_encoder(x)) - x).pow(2).mean()
    torch.testing.assert_close(terms["self_recon"], expect)
    assert "self_recon" not in make_runner("stages.pretrain.self_recon=0").alg._pretrain_terms(obs, None)
    with pytest.raises(ValueError, match="self_decoder_hidden_dims"):
        make_runner("model.self_decoder_hidden_dims=null")


def test_env_delta_term():
    """``pretrain.env_delta``: weight x the MSE of the env delta decoder at tokens 1..T-1 against the normalised env
    window's frame-to-frame change x[t] - x[t-1] (``recon_weighting=feature``), from the modules directly; it trains
    in stage 1 and is frozen with the encoders; no decoder with a positive weight is a configuration error."""
    alg = make_runner(
        "stages.pretrain.env_delta=0.5",
        "model.env_delta_decoder_hidden_dims=[16]",
        "stages.pretrain.recon_weighting=feature",
    ).alg
    obs = fake_env.FakeEnv(16, seed=3).get_observations()
    terms = alg._pretrain_terms(obs, None)
    a = alg.actor
    x = a.normalizer(a.env_group, obs[a.env_group])  # (N, T, d_env)
    z = a.env_encoder(x)
    expect = 0.5 * (a.env_delta_decoder(z[:, 1:]) - (x[:, 1:] - x[:, :-1])).pow(2).mean()
    torch.testing.assert_close(terms["env_delta"], expect)
    assert "env_delta_decoder" in pretrained_modules(a) and "env_delta_decoder" in a.training_only
    terms["env_delta"].backward()
    for m in (a.env_delta_decoder, a.env_encoder):  # the term trains the decoder and the encoder
        assert sum(p.grad.abs().sum() for p in m.parameters() if p.grad is not None) > 0
    assert "env_delta" not in make_runner("stages.pretrain.env_delta=0").alg._pretrain_terms(obs, None)
    with pytest.raises(ValueError, match="env_delta_decoder_hidden_dims"):
        make_runner("model.env_delta_decoder_hidden_dims=null")


def test_reconstruction_modes_closed_form():
    """``field``: every field's MSE weighs the same; ``error``: sum_f e_f^2 / sum_f e_f with gradient weights
    sg(e_f) / sum sg(e) (hand-computed on a 1 + 3 split); equal fields give the plain MSE under both."""
    m = L.field_average([1, 3])
    torch.testing.assert_close(m, torch.tensor([[1.0, 0], [0, 1 / 3], [0, 1 / 3], [0, 1 / 3]]))
    r, x = torch.randn(5, 3, 4), torch.randn(5, 3, 4)
    sq = (r - x) ** 2
    e1, e2 = sq[..., 0].mean(), sq[..., 1:].mean()  # the two fields' MSEs
    torch.testing.assert_close(L.reconstruction_loss(r, x, "field", m), (e1 + e2) / 2)
    torch.testing.assert_close(L.reconstruction_loss(r, x, "feature"), sq.mean())
    r.requires_grad_(True)
    loss = L.reconstruction_loss(r, x, "error", m)
    torch.testing.assert_close(loss, (e1**2 + e2**2) / (e1 + e2))
    loss.backward()  # d loss / d r = w_f * d e_f / d r, with w_f = e_f / (e1 + e2) held constant
    n = sq[..., 0].numel()
    w1, w2 = e1 / (e1 + e2), e2 / (e1 + e2)
    torch.testing.assert_close(r.grad[..., 0], w1 * 2 * (r - x)[..., 0].detach() / n)
    torch.testing.assert_close(r.grad[..., 1:], w2 * 2 * (r - x)[..., 1:].detach() / (3 * n))
    eq = L.field_average([2, 2])
    for mode in ("field", "error"):
        r2 = x + torch.full_like(x, 0.5)  # every feature off by 0.5: equal field errors
        torch.testing.assert_close(L.reconstruction_loss(r2, x, mode, eq), torch.tensor(0.25))
    with pytest.raises(ValueError, match="must be one of"):
        L.reconstruction_loss(r, x, "fields", m)


@pytest.mark.parametrize("model, weighted", [("alas", ("env_input", "self_input")), ("alas_a1", ("self_input",))])
def test_field_balanced_reconstruction(model, weighted):
    """``recon_weighting=field``: each stream's reconstruction weighs the env's fields alike, in the stream's routing
    (A1 reads [self, env] in its one stream); an env without field sizes is a configuration error."""
    cfg = make_cfg(
        Path("unused"), f"model={model}", "stages.pretrain.recon_weighting=field", "stages.pretrain.self_recon=1.0"
    )
    env = fake_env.FakeEnv(16)
    env.obs_fields = {"self": [1, 2, 3], "env": [1, 3]}  # uneven splits of the fake 6-wide self / 4-wide env frames
    alg = StageRunner(env, alas.train.build_train_cfg(cfg, env), log_dir=None, device="cpu").alg
    assert set(alg._recon_fields) == set(weighted)
    a, obs = alg.actor, env.get_observations()
    x = stream_inputs(a, obs)
    terms = alg._pretrain_terms(obs, None)
    if "env_input" in weighted:
        w = torch.tensor([2.0, 2 / 3, 2 / 3, 2 / 3])
        expect = ((a.env_decoder(a.env_encoder(x["env_input"])) - x["env_input"]) ** 2 * w).mean()
        torch.testing.assert_close(terms["env_recon"], expect)
    # self stream: 3 fields of 1, 2, 3 (dual) or, for A1, self then env fields, 5 fields of 1, 2, 3, 1, 3
    w = (
        torch.tensor([2.0, 1.0, 1.0, 2 / 3, 2 / 3, 2 / 3])
        if model == "alas"
        else torch.tensor([2.0, 1.0, 1.0, 2 / 3, 2 / 3, 2 / 3, 2.0, 2 / 3, 2 / 3, 2 / 3])
    )
    expect = ((a.self_decoder(a.self_encoder(x["self_input"])) - x["self_input"]) ** 2 * w).mean()
    torch.testing.assert_close(terms["self_recon"], expect)
    # recon_weighting=error: the same fields, each weighed by its share of the error (sum_f e_f^2 / sum_f e_f)
    cfg.stages.pretrain.recon_weighting = "error"
    alg = StageRunner(env, alas.train.build_train_cfg(cfg, env), log_dir=None, device="cpu").alg
    a = alg.actor
    sizes = [1, 2, 3] if model == "alas" else [1, 2, 3, 1, 3]
    sq = (a.self_decoder(a.self_encoder(x["self_input"])) - x["self_input"]) ** 2
    e = torch.stack([c.mean() for c in sq.split(sizes, dim=-1)])
    torch.testing.assert_close(alg._pretrain_terms(obs, None)["self_recon"], (e**2).sum() / e.sum())
    env.obs_fields = {"self": [1, 2, 2], "env": [1, 3]}  # sums to 5, the frame is 6 wide
    with pytest.raises(ValueError, match="self: fields sum to 5, frame has 6"):
        StageRunner(env, alas.train.build_train_cfg(cfg, env), log_dir=None, device="cpu")
    env.obs_fields = None
    with pytest.raises(ValueError, match="recon_weighting=error needs"):
        StageRunner(env, alas.train.build_train_cfg(cfg, env), log_dir=None, device="cpu")


def test_config_saved_before_the_stage1_options_means_them_off():
    """A run's stored config from before ``pretrain.self_recon`` / ``learning_rate`` / ``env_delta`` existed builds
    with them off: no self or delta decoder needed, PPO's step size for the encoders."""
    cfg = make_cfg(Path("unused"), "model.self_decoder_hidden_dims=null", "model.env_delta_decoder_hidden_dims=null")
    env = fake_env.FakeEnv(16)
    train_cfg = alas.train.build_train_cfg(cfg, env)
    for key in ("self_recon", "learning_rate", "env_delta"):
        del train_cfg["algorithm"]["stage_cfg"]["pretrain"][key]
    alg = StageRunner(env, train_cfg, log_dir=None, device="cpu").alg
    terms = alg._pretrain_terms(env.get_observations(), None)
    assert "self_recon" not in terms and "env_delta" not in terms
    assert alg.encoder_learning_rate() == alg.learning_rate


def test_constant_self_encoder_is_penalised_by_the_variance_term():
    z = torch.full((64, 3, 8), 0.3)
    assert L.prediction_loss(z[:, -1], z[:, -1], torch.ones(64, dtype=torch.bool)) == 0
    assert L.variance_loss(z, 0.5) > 0.45 and L.covariance_loss(z) == 0
    assert L.variance_loss(torch.randn(4096, 8), 0.5) == 0

    alg = make_runner("stages.pretrain.variance_target=0.5").alg  # the hinge of a constant encoder is then 0.5
    width = alg.actor.self_encoder.latent_dim
    alg.actor.self_encoder.forward = lambda x: torch.zeros(*x.shape[:2], width)  # a constant encoder
    obs = fake_env.FakeEnv(16).get_observations()
    target = alg.actor.self_predictor(torch.zeros(16, width)).detach()  # the prediction is then exact
    aux = {"target": target, "valid": torch.ones(16, dtype=torch.bool)}
    terms = alg._pretrain_terms(obs, aux)
    assert terms["self_pred"] < 1e-12
    assert terms["self_pred"] + terms["self_variance"] + terms["self_covariance"] > 0.45


def test_offline_pretraining_runs_after_the_last_stage1_rollout():
    runner = make_runner(
        "stages.iterations=[2,1,0]",
        "stages.pretrain.data=offline",
        "stages.pretrain.offline_rollouts=2",
        "stages.pretrain.offline_epochs=1",
    )
    enc = pretrained_state(runner.alg)
    runner.learn(1)  # first rollout buffered, encoders untouched
    assert same(enc, pretrained_state(runner.alg)) and len(runner.alg._offline_buffer) == 1
    runner.learn(1)  # last stage-1 iteration: encoder epochs on the 2 rollouts
    assert not same(enc, pretrained_state(runner.alg)) and not runner.alg._offline_buffer
    trained = pretrained_state(runner.alg)
    runner.learn(1)  # stage 2: frozen
    assert same(trained, pretrained_state(runner.alg))
    ref = runner.alg.reference["self"]
    assert all(torch.equal(ref[n], trained[f"self_encoder.{n}"]) for n in ref)  # theta* = after offline epochs


# ---------------------------------------------------------------------------------------------- stage 2
def test_stage2_freezes_encoders_and_normalizers():
    runner = make_runner("stages.iterations=[1,3,0]")
    alg = runner.alg
    runner.learn(1)  # stage 1: normalisers and encoders move
    assert alg.actor.normalizer.norms["env"].count > 0
    enc, norm = pretrained_state(alg), normalizer_state(alg)
    fusion = {k: v.clone() for k, v in alg.actor.fusion.state_dict().items()}
    runner.learn(1)  # stage 2
    assert alg.stage == 2 and alg.actor.normalizer.frozen
    assert same(enc, pretrained_state(alg))
    assert same(norm, normalizer_state(alg))
    assert not torch.equal(fusion["weights"], alg.actor.fusion.weights)
    assert sum(not torch.equal(v, alg.actor.fusion.state_dict()[k]) for k, v in fusion.items()) > len(fusion) // 2
    frozen = {id(p) for m in pretrained_modules(alg.actor).values() for p in m.parameters()}
    assert not frozen & optimizer_ids(alg)
    assert not frozen & {id(p) for p in alg.optimizer.state}
    assert all(not p.requires_grad for m in pretrained_modules(alg.actor).values() for p in m.parameters())
    assert len(alg.optimizer.param_groups) == 1

    alg.set_stage(3)
    assert frozen <= optimizer_ids(alg) and len(alg.optimizer.param_groups) == 2
    assert all(p.requires_grad for p in alg.actor.parameters())
    with pytest.raises(ValueError, match="only advance"):
        alg.set_stage(2)


# ---------------------------------------------------------------------------------------------- stage 3
def test_preservation_is_zero_at_the_reference_and_pulls_back():
    alg = make_runner().alg
    alg.set_stage(3)
    r = alg.regularizers()
    assert set(r) == {"preserve_env", "preserve_self"} and all(v == 0 for v in r.values())
    lam = alg.stage_cfg["preserve_env"]
    enc = alg.actor.env_encoder
    with torch.no_grad():
        for p in enc.parameters():
            p.add_(0.01 * torch.randn_like(p))
    r = alg.regularizers()
    assert r["preserve_env"] > 0 and r["preserve_self"] == 0
    r["preserve_env"].backward()
    ref = alg.reference["env"]
    for name, p in enc.named_parameters():
        assert torch.allclose(p.grad, 2 * lam * (p - ref[name]))  # -grad points from theta back to theta*
    assert all(p.grad is None for p in alg.actor.self_encoder.parameters())


def test_diversity_modes():
    g = torch.Generator().manual_seed(0)
    f = torch.randn(8, 3, 16, generator=g)
    assert L.diversity_loss([f, f, f], "as_written") == 0
    assert L.diversity_loss([f, f + 1, f - 1], "as_written") == pytest.approx(2 * 16 * (1 + 4 + 1), rel=1e-5)
    assert L.diversity_loss([f, f, f], "cosine") == pytest.approx(1.0, abs=1e-5)
    assert L.diversity_loss([f, -f, 2 * f], "cosine") == pytest.approx(1.0, abs=1e-5)  # anti-parallel: no reward
    eye = torch.eye(16)[:3].expand(8, 3, 3, 16).unbind(dim=2)  # three orthogonal directions per token
    assert L.diversity_loss(list(eye), "cosine") == pytest.approx(0.0, abs=1e-7)
    with pytest.raises(ValueError):
        L.diversity_loss([f, f, f], "off")


@pytest.mark.parametrize(
    "model, stage, expect",
    [
        ("alas", 1, {"env_recon", "env_delta", "self_variance", "self_covariance", "self_recon"}),
        ("alas", 2, {"fusion_consistency", "mutual_info"}),
        ("alas", 3, {"mutual_info", "preserve_env", "preserve_self", "diversity"}),
        ("alas_a1", 1, {"self_variance", "self_covariance", "self_recon"}),
        ("alas_a1", 2, set()),
        ("alas_a1", 3, {"preserve_self"}),
        ("alas_a2", 1, {"env_recon", "env_delta"}),
        ("alas_a2", 3, {"preserve_env"}),
        ("alas_a3", 2, {"mutual_info"}),
        ("alas_a3", 3, {"mutual_info", "preserve_env", "preserve_self"}),
    ],
)
def test_terms_per_variant_and_stage(model, stage, expect):
    """Terms without their inputs (one branch: no MI, no fusion terms; concat fusion: no f_cross) are skipped."""
    alg = make_runner(f"model={model}").alg
    alg.set_stage(stage)
    batch = RolloutStorage.Batch(observations=fake_env.FakeEnv(32).get_observations())
    assert set(alg.extra_losses(batch, 32)) == expect  # (stage 1 here without targets: no self_pred)


@pytest.mark.parametrize("stage", [1, 2, 3])
def test_one_trunk_pass_per_batch_gives_the_same_loss_and_gradients(stage):
    """The shared critic and the stage losses reuse the actor's trunk pass: one pass per rollout step and per
    mini-batch (stage 1's L_env / L_self included: each encoder runs once), with the loss and gradients of running
    the trunk and encoders separately for each (reuse switched off)."""
    import copy

    from alas.algos.ppo import PPO

    runner = make_runner("stages.iterations=[1,1,1]", "model.critic=shared", "model.critic_hidden_dims=[256,128]")
    alg = runner.alg
    alg.set_stage(stage)
    calls = [0]
    encode = alg.actor.encode

    def counted(*a, **k):
        calls[0] += 1
        return encode(*a, **k)

    alg.actor.encode = counted
    encoder_calls = [0]
    for enc in alg.actor.encoders().values():
        enc.register_forward_hook(lambda *_: encoder_calls.__setitem__(0, encoder_calls[0] + 1))
    obs = collect_rollout(runner, returns=False)
    assert calls[0] == runner.cfg["num_steps_per_env"]  # act: the critic read the actor's pass
    alg.compute_returns(obs)
    batch = next(alg.storage.mini_batch_generator(alg.num_mini_batches, 1))

    def loss_and_grads(reuse: bool):
        alg.take_actor_features = PPO.take_actor_features.__get__(alg) if reuse else (lambda: None)
        alg.optimizer.zero_grad()
        calls[0] = encoder_calls[0] = 0
        loss, terms = alg._minibatch_loss(copy.copy(batch))
        loss.backward()
        return loss.detach(), terms, (calls[0], encoder_calls[0]), grads_of(alg)

    loss, terms, n, grads = loss_and_grads(True)
    ref_loss, ref_terms, ref_n, ref_grads = loss_and_grads(False)
    assert n == (1, 2)  # one trunk pass, each of the two encoders once
    assert ref_n == ((2, 6) if stage == 1 else (3, 6))  # stage 1: the critic's pass, then L_env and L_self's own
    assert set(terms) == set(ref_terms) and len(terms) > 3
    torch.testing.assert_close(loss, ref_loss, rtol=1e-5, atol=1e-6)
    assert grads.keys() == ref_grads.keys()
    for k in grads:
        torch.testing.assert_close(grads[k], ref_grads[k], rtol=1e-4, atol=1e-6, msg=lambda m, k=k: f"{k}: {m}")


# ---------------------------------------------------------------------------------------------- end to end
@pytest.mark.slow
def test_three_stage_run_and_mid_stage_resume(tmp_path):
    full = alas.train.train(make_cfg(tmp_path / "full", "save_interval=3"))
    assert full["iteration"] == full["total_iterations"] == 6
    tags = scalars(tmp_path / "full")
    assert tags["Train/stage"] == [1, 1, 2, 2, 3, 3]
    assert all(len(tags[f"Fusion/{w}"]) == 6 for w in ("alpha", "beta", "gamma"))
    for term, n in (
        ("env_recon", 2),
        ("self_pred", 2),
        ("self_variance", 2),
        ("fusion_consistency", 2),
        ("mutual_info", 4),
        ("preserve_env", 2),
        ("preserve_self", 2),
        ("diversity", 2),
    ):
        assert len(tags[f"Loss/{term}"]) == n, term

    mid = load_checkpoint(tmp_path / "full" / "model_3.pt")  # after iterations 0, 1 (stage 1) and 2 (stage 2)
    assert mid["stages"]["stage"] == 2 and mid["stages"]["normalizers_frozen"]
    assert set(mid["stages"]["reference"]) == {"env", "self"}
    assert len(mid["optimizer_state_dict"]["param_groups"]) == 1

    resumed = alas.train.train(
        make_cfg(tmp_path / "resumed", "save_interval=1", f"resume={tmp_path / 'full' / 'model_3.pt'}")
    )
    assert resumed["iteration"] == 6
    end, end_resumed = load_checkpoint(full["checkpoint"]), load_checkpoint(resumed["checkpoint"])
    for key in ("actor_state_dict", "critic_state_dict"):  # resuming mid-stage 2 is bit-identical to the straight run
        assert same(end[key], end_resumed[key]), key
    after = load_checkpoint(tmp_path / "resumed" / "model_4.pt")
    assert after["stages"]["stage"] == 2 and after["stages"]["normalizers_frozen"]
    for k in ("env", "self"):
        assert same(mid["stages"]["reference"][k], after["stages"]["reference"][k])
    frozen = [
        k
        for k in mid["actor_state_dict"]
        if k.split(".")[0] in ("env_encoder", "self_encoder", "env_decoder", "self_predictor")
    ]
    frozen += [k for k in mid["actor_state_dict"] if k.startswith("normalizer.")]
    assert frozen and all(torch.equal(mid["actor_state_dict"][k], after["actor_state_dict"][k]) for k in frozen)

    # resumed into stage 3: the reference survives and the encoders are trainable again
    runner = make_runner()
    runner.load(str(tmp_path / "resumed" / "model_4.pt"))
    assert runner.alg.stage == 2 and runner.alg.actor.normalizer.frozen
    runner.learn(1)
    assert runner.alg.stage == 3 and len(runner.alg.optimizer.param_groups) == 2
    for k in ("env", "self"):
        assert same(mid["stages"]["reference"][k], runner.alg.reference[k])


@pytest.mark.parametrize("stage,impls", [(1, ()), (3, ()), (1, ("model.attention=math", "model.rnn_impl=unrolled"))])
@pytest.mark.slow
def test_compiled_trunk_gives_the_eager_loss_and_gradients(stage, impls):
    """compile=<backend> swaps actor.encode for its torch.compile; aot_eager (no C compiler needed) traces the same
    graphs inductor would compile. Same weights, same batch: the same loss and gradients as eager (also with the
    plain-matmul attention and the unrolled GRU, whose loops Dynamo unrolls)."""
    import copy

    def loss_and_grads(backend):
        runner = make_runner("stages.iterations=[1,1,1]", *impls)  # seeded: identical weights and env
        alas.train.compile_trunk(make_cfg(Path("unused"), f"compile={backend}"), runner.alg.actor)
        alg = runner.alg
        alg.set_stage(stage)
        collect_rollout(runner)
        torch.manual_seed(1)
        batch = next(alg.storage.mini_batch_generator(alg.num_mini_batches, 1))
        alg.optimizer.zero_grad()
        loss, _ = alg._minibatch_loss(copy.copy(batch))
        loss.backward()
        return loss.detach(), grads_of(alg)

    from torch._dynamo.utils import counters

    torch._dynamo.reset()  # earlier tests' actors fill encode's cache; past its size limit Dynamo runs it eagerly
    before = counters["stats"]["unique_graphs"]
    loss, grads = loss_and_grads("aot_eager")
    assert counters["stats"]["unique_graphs"] > before  # the trunk really went through torch.compile
    ref_loss, ref_grads = loss_and_grads("null")
    torch.testing.assert_close(loss, ref_loss, rtol=1e-5, atol=1e-6)
    assert grads.keys() == ref_grads.keys() and len(grads) > 50
    for k in grads:
        torch.testing.assert_close(grads[k], ref_grads[k], rtol=1e-4, atol=1e-6, msg=lambda m, k=k: f"{k}: {m}")


def test_compile_needs_a_trunk(tmp_path):
    runner_cfg = train_cfg(tmp_path, "model=mlp", "compile=inductor")
    env = fake_env.FakeEnv(4)
    from alas.algos.runner import Runner

    runner = Runner(env, alas.train.build_train_cfg(runner_cfg, env), log_dir=None, device="cpu")
    with pytest.raises(ValueError, match=r"compile=inductor: model=mlp has no trunk to compile"):
        alas.train.compile_trunk(runner_cfg, runner.alg.actor)
    alas_runner = make_runner("stages.iterations=[1,1,1]")
    with pytest.raises(
        ValueError, match=r"compile=fast: not a torch.compile backend; expected null or one of .*inductor"
    ):
        alas.train.compile_trunk(make_cfg(Path("unused"), "compile=fast"), alas_runner.alg.actor)


@pytest.mark.parametrize("stage", [1, 2, 3])
def test_mixed_precision_in_every_stage(stage):
    """algo.use_mixed_precision=true (bf16 autocast of the update's forward): every loss term of a mini-batch stays
    within bf16 rounding of fp32's (the MI estimate's Cholesky runs in float64 whatever the autocast dtype), and a
    whole update runs with finite terms."""
    import copy

    runner = make_runner("stages.iterations=[1,1,1]")
    alg = runner.alg
    alg.set_stage(stage)
    collect_rollout(runner)
    st = alg.storage
    alg.attach_self_targets()  # stage 1 only: a no-op in stages 2 and 3
    batch = next(st.mini_batch_generator(1, 1))
    terms = {}
    for mixed in (False, True):
        alg.use_mixed_precision = mixed
        terms[mixed] = {k: float(v.detach()) for k, v in alg._minibatch_loss(copy.copy(batch))[1].items()}
    assert terms[True].keys() == terms[False].keys() and len(terms[True]) >= 5
    for k, v in terms[True].items():
        assert v == pytest.approx(terms[False][k], rel=2e-2, abs=2e-3), k
    stats = alg.update()  # still in bf16 (it attaches the stage-1 targets afresh)
    assert all(math.isfinite(v) for v in stats.values()), stats


def test_mixed_precision_rollout_matches_the_update():
    """With bf16 autocast the rollout's forward uses the update's numerics: recomputing the stored actions'
    log-probabilities and values step by step (the rollout's batches: bf16 kernels may round differently at another
    batch size) gives what ``act`` stored (an fp32 rollout differs by bf16 rounding of the trunk), and the values
    stay float32. Both critics: the shared one reads the actor's bf16 trunk."""
    for critic in ("privileged", "shared"):
        runner = make_runner("stages.iterations=[1,1,1]", f"model.critic={critic}")
        alg = runner.alg
        errors = {}
        for rollout_bf16 in (True, False):
            alg.use_mixed_precision = rollout_bf16
            collect_rollout(runner)
            alg.use_mixed_precision = True
            st, err = alg.storage, [0.0, 0.0]
            for t in range(st.observations.shape[0]):
                with torch.no_grad(), alg._autocast():
                    alg.actor(st.observations[t], stochastic_output=True)
                    log_prob = alg.actor.get_output_log_prob(st.actions[t])
                    values = alg._values(st.observations[t], alg.take_actor_features())
                assert st.values.dtype == values.dtype == torch.float32
                err[0] = max(err[0], (log_prob - st.actions_log_prob[t].squeeze(-1)).abs().max().item())
                err[1] = max(err[1], (values - st.values[t]).abs().max().item())
            errors[rollout_bf16] = err
            st.clear()
        assert errors[True][0] < 1e-4 and errors[True][1] < 1e-4, (critic, errors)
        assert errors[False][0] > 1e-3, (critic, errors)


@pytest.mark.slow
def test_compiled_trunk_follows_the_stage_switch():
    """A trunk compiled in stage 1 recompiles when stage 2 freezes the encoders: no gradient reaches them (a stale
    graph would still compute their gradients, and clip_grad_norm would count them)."""
    import copy

    runner = make_runner("stages.iterations=[1,1,1]")
    alas.train.compile_trunk(make_cfg(Path("unused"), "compile=aot_eager"), runner.alg.actor)
    alg = runner.alg
    collect_rollout(runner)
    runner.before_update(0)
    alg.update()
    alg.set_stage(2)
    collect_rollout(runner)
    alg.optimizer.zero_grad()
    loss, _ = alg._minibatch_loss(copy.copy(next(alg.storage.mini_batch_generator(1, 1))))
    loss.backward()
    frozen = [p for m in pretrained_modules(alg.actor).values() for p in m.parameters()]
    assert frozen and all(p.grad is None for p in frozen)
    assert any(p.grad is not None for p in alg.actor.fusion.parameters())
