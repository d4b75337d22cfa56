"""Model-side tests: shapes, the rsl_rl PPO interface, shared critic, fusion, MI estimator, budget, export."""

from __future__ import annotations

import copy
import functools
import importlib.util
import math
import os
from pathlib import Path

import pytest
import torch
from rsl_rl.algorithms import PPO
from rsl_rl.utils import resolve_class
from tensordict import TensorDict

from alas.algos.export import export_inference, load_inference, rsl_rl_constructor
from alas.models import MODELS, ALASActor, ALASSharedCritic, WindowMLPModel, build_model_cfg
from alas.models.attention import ATTENTION_IMPLS, multihead_attention, unrolled_bidirectional_gru
from alas.models.base import ReadoutTransformer
from alas.models.export import export_onnx, export_torchscript
from alas.models.fusion import AdaptiveFusion, MoEFusion
from alas.models.mutual_info import gaussian_mutual_information, paired_mutual_information

N, T, D_SELF, D_ENV, D_CRITIC, N_ACT = 6, 8, 100, 40, 10, 69
OBS_GROUPS = {"actor": ["self", "env"], "critic": ["self", "env", "critic"]}
CFG_DIR = Path(__file__).resolve().parents[1] / "cfg" / "model"
ALAS_NAMES = ["alas", "alas_a1", "alas_a2", "alas_a3"]


def make_obs(n: int = N, t: int = T, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "self": torch.randn(n, t, D_SELF, generator=g),
            "env": torch.randn(n, t, D_ENV, generator=g),
            "critic": torch.randn(n, D_CRITIC, generator=g),
        },
        batch_size=[n],
    )


@functools.cache
def _model_yaml(model: str) -> dict:
    from conftest import compose_cfg
    from omegaconf import OmegaConf

    cfg = OmegaConf.to_container(compose_cfg(f"model={model}").model)  # as the trainer composes it
    cfg.pop("obs_groups")  # the trainer pops obs_groups
    return cfg


def flat_cfg(model: str, **cfg) -> dict:
    """The flat config of ``cfg/model/<model>.yaml`` with ``cfg`` replaced."""
    return {**copy.deepcopy(_model_yaml(model)), **cfg}


def build(model: str, obs: TensorDict | None = None, **cfg):
    obs = make_obs() if obs is None else obs
    model_cfg = build_model_cfg(model, flat_cfg(model, **cfg))
    actor_class, actor_kw = resolve_class(model_cfg["actor"])
    critic_class, critic_kw = resolve_class(model_cfg["critic"])
    actor = actor_class(obs, OBS_GROUPS, "actor", N_ACT, **actor_kw)
    if model_cfg["algorithm"]["share_cnn_encoders"]:
        critic_kw["cnns"] = actor.cnns  # what PPO.construct_algorithm does
    critic = critic_class(obs, OBS_GROUPS, "critic", 1, **critic_kw)
    return actor, critic


@pytest.mark.parametrize("name", list(MODELS))
def test_shapes(name):
    obs = make_obs()
    actor, critic = build(name, obs)
    mean = actor(obs)
    sample = actor(obs, stochastic_output=True)
    assert mean.shape == sample.shape == (N, N_ACT)
    assert actor.get_output_log_prob(sample).shape == (N,)
    assert actor.output_entropy.shape == (N,)
    assert torch.allclose(actor.output_mean, mean)
    assert critic(obs).shape == (N, 1)
    assert not actor.is_recurrent and actor.get_hidden_state() is None


@pytest.mark.parametrize("name", ALAS_NAMES)
def test_alas_features(name):
    obs = make_obs()
    actor, _ = build(name, obs)
    f = actor.features(obs)
    assert f["h"].shape == (N, 128)
    assert f["f_fused"].shape == (N, T, 128)
    if "z_env" in f:
        assert f["z_env"].shape == (N, T, 96) and f["f_env"].shape == (N, T, 128)
        assert f["env_recon"].shape == f["env_input"].shape
    if "z_self" in f:
        assert f["z_self"].shape == (N, T, 128) and f["self_pred"].shape == (N, T, 128)
    expected = {
        "alas": {"z_env", "z_self", "f_cross", "f_gate", "f_moe"},
        "alas_a1": {"z_self"},
        "alas_a2": {"z_env"},
        "alas_a3": {"z_env", "z_self"},
    }[name]
    assert expected <= set(f)
    assert not ({"f_cross", "f_gate", "f_moe"} & set(f)) or name == "alas"
    if name == "alas_a1":
        assert "z_env" not in f and f["self_input"].shape == (N, T, D_SELF + D_ENV)
    if name == "alas_a2":
        assert "z_self" not in f and f["env_input"].shape == (N, T, D_ENV + D_SELF)


def test_alas_readout_at_the_last_token():
    """readout=last: no CLS token, T positional embeddings, h is the transformer read out at the current frame's
    token of f_fused + positions; another frame's token gives another read-out. A bad value names the choices."""
    obs = make_obs()
    actor, _ = build("alas", obs, readout="last")
    assert not hasattr(actor, "cls_token") and actor.pos_embedding.shape == (1, T, 128)
    with torch.no_grad():
        f = actor.features(obs)
        tokens = f["f_fused"] + actor.pos_embedding
        torch.testing.assert_close(f["h"], actor.transformer(tokens, T - 1))
        assert not torch.allclose(f["h"], actor.transformer(tokens, 0))
    with pytest.raises(ValueError, match="readout must be one of"):
        build("alas", obs, readout="mean")


@pytest.mark.parametrize("name", list(MODELS))
def test_max_std_caps_the_action_noise(name):
    """``+model.max_std``: an init_std above the cap samples with the cap's std; without it, the init_std's."""
    capped, _ = build(name, init_std=0.9, max_std=0.4)
    free, _ = build(name, init_std=0.9)
    obs = make_obs()
    for actor, std in ((capped, 0.4), (free, 0.9)):
        actor(obs, stochastic_output=True)
        torch.testing.assert_close(actor.distribution.std, torch.full((N, N_ACT), std))
    with pytest.raises(ValueError, match="model.max_std=0.0: expected a positive"):
        build_model_cfg(name, flat_cfg(name, max_std=0.0))


class _Env:
    num_envs, num_actions = N, N_ACT


@pytest.mark.parametrize("name", list(MODELS))
def test_ppo_update(name):
    """Builds through PPO.construct_algorithm, rolls out random data and runs one update."""
    torch.manual_seed(0)
    model_cfg = build_model_cfg(name, flat_cfg(name))
    cfg = {
        "algorithm": {"class_name": "PPO", "num_learning_epochs": 1, "num_mini_batches": 2, **model_cfg["algorithm"]},
        "actor": model_cfg["actor"],
        "critic": model_cfg["critic"],
        "obs_groups": copy.deepcopy(OBS_GROUPS),
        "num_steps_per_env": 4,
        "multi_gpu": None,
    }
    obs = make_obs()
    alg = PPO.construct_algorithm(obs, _Env(), cfg, "cpu")
    before = [p.detach().clone() for p in alg.actor.parameters()]
    for step in range(4):
        alg.act(obs)
        obs = make_obs(seed=step + 1)
        alg.process_env_step(obs, torch.randn(N), torch.zeros(N, dtype=torch.long), {})
    alg.compute_returns(obs)
    losses = alg.update()
    assert all(math.isfinite(v) for v in losses.values())
    assert any(not torch.equal(b, p) for b, p in zip(before, alg.actor.parameters()))


def test_shared_critic_parameters_once():
    actor, critic = build("alas", critic="shared")
    ids = [id(p) for g in PPO_optimizer(actor, critic).param_groups for p in g["params"]]
    assert len(ids) == len(set(ids))
    assert set(ids) == {id(p) for p in actor.parameters()} | {id(p) for p in critic.parameters()}
    assert not {id(p) for p in actor.parameters()} & {id(p) for p in critic.parameters()}
    assert all(k.startswith(("value_head.", "normalizer.")) for k in critic.state_dict())
    # the value loss reaches the shared transformer (and the encoders) through the critic
    critic(make_obs()).sum().backward()
    assert actor.transformer.layers[0].self_attn.in_proj_weight.grad is not None
    assert actor.env_encoder.convs[0].weight.grad is not None


def PPO_optimizer(actor, critic):
    from itertools import chain

    return torch.optim.Adam(chain(actor.parameters(), critic.parameters()))


def test_shared_critic_needs_trunk():
    with pytest.raises(ValueError, match="share_cnn_encoders"):
        ALASSharedCritic(make_obs(), OBS_GROUPS, "critic", 1)


def test_privileged_critic_uses_current_frame():
    obs = make_obs()
    actor, critic = build("alas", obs, critic="privileged")
    assert isinstance(critic, WindowMLPModel) and critic.obs_dim == D_SELF + D_ENV + D_CRITIC
    obs2 = obs.clone()
    obs2["self"][:, 0] += 1.0  # an old frame: the current-frame critic ignores it
    assert torch.allclose(critic(obs), critic(obs2))


def test_cross_attention_depends_on_query_and_each_env_token():
    torch.manual_seed(0)
    fusion = AdaptiveFusion(128).eval()
    f_env, f_self = torch.randn(N, T, 128), torch.randn(N, T, 128)
    base = fusion(f_env, f_self)["f_cross"]
    f_self2 = f_self.clone()
    f_self2[:, 3] += 1.0
    changed = fusion(f_env, f_self2)["f_cross"]
    assert not torch.allclose(changed[:, 3], base[:, 3], atol=1e-4)  # query changed -> its output changes
    assert torch.allclose(changed[:, 0], base[:, 0])  # other queries untouched (same keys/values)
    f_env2 = f_env.clone()
    f_env2[:, 5] += 1.0
    changed = fusion(f_env2, f_self)["f_cross"]
    assert all(not torch.allclose(changed[:, t], base[:, t], atol=1e-4) for t in range(T))  # every query sees it


def test_moe_is_the_routed_sum_of_separate_expert_mlps():
    """The batched MoE equals sum_i w_i E_i(x) with each expert an ELU MLP built from its own weight slices, and
    its initialisation has each expert layer's nn.Linear bounds (|W| <= 1/sqrt(fan_in))."""
    torch.manual_seed(0)
    moe = MoEFusion(16, num_experts=3, hidden_dim=8)
    f_env, f_self = torch.randn(5, 4, 16), torch.randn(5, 4, 16)
    out, w = moe(f_env, f_self)
    x = torch.cat([f_env, f_self], dim=-1)
    expect = torch.zeros(5, 4, 16)
    for i in range(3):
        w1, b1 = moe.w1[8 * i : 8 * (i + 1)], moe.b1[8 * i : 8 * (i + 1)]
        w2, b2 = moe.w2[:, 8 * i : 8 * (i + 1)], moe.b2[i]
        hidden = torch.nn.functional.elu(x @ w1.T + b1)
        expect += w[..., i : i + 1] * (hidden @ w2.T + b2)
    torch.testing.assert_close(out, expect)
    torch.testing.assert_close(w, torch.softmax(x @ moe.router.weight.T + moe.router.bias, dim=-1))
    torch.testing.assert_close(w.sum(-1), torch.ones(5, 4))
    assert moe.w1.abs().max() <= 1 / math.sqrt(32) and moe.w2.abs().max() <= 1 / math.sqrt(8)
    assert sum(p.numel() for p in moe.parameters()) == 3 * (32 * 8 + 8 + 8 * 16 + 16) + 32 * 3 + 3


@pytest.mark.parametrize("index", [0, -1, 4])
@pytest.mark.parametrize("layers", [1, 2, 3])
@pytest.mark.parametrize("attention", ATTENTION_IMPLS)
def test_readout_transformer_is_the_full_encoder_at_its_token(layers, attention, index):
    """Computing only the read-out token in the last layer gives nn.TransformerEncoder's output at that token and
    its gradients."""
    torch.manual_seed(layers)
    rt = ReadoutTransformer(32, layers, 4, 64, 0.0, attention)
    ref = torch.nn.TransformerEncoder(
        copy.deepcopy(rt.layers[0]), layers, norm=copy.deepcopy(rt.norm), enable_nested_tensor=False
    )
    ref.layers = copy.deepcopy(rt.layers)
    tokens = torch.randn(7, 9, 32, requires_grad=True)
    for train in (True, False):  # eval: nn.TransformerEncoderLayer may take its fused fast path
        rt.train(train), ref.train(train)
        with torch.set_grad_enabled(train):
            torch.testing.assert_close(rt(tokens, index), ref(tokens)[:, index], rtol=1e-5, atol=1e-5)
    g, g_ref = (
        torch.autograd.grad(
            m(tokens, index).square().sum() if m is rt else m(tokens)[:, index].square().sum(),
            [tokens, *m.parameters()],
        )
        for m in (rt, ref)
    )
    for a, b in zip(g, g_ref):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    assert [n for n, _ in rt.named_parameters()] == [n for n, _ in ref.named_parameters()]


@pytest.mark.parametrize("cross", [False, True])
def test_math_attention_is_nn_multihead_attention(cross):
    """impl="math" gives nn.MultiheadAttention's output and gradients (self- and cross-attention)."""
    torch.manual_seed(1)
    mha = torch.nn.MultiheadAttention(32, 4, batch_first=True)
    q = torch.randn(5, 9, 32, requires_grad=True)
    kv = torch.randn(5, 8, 32, requires_grad=True) if cross else q
    outs = {impl: multihead_attention(mha, q, kv, impl) for impl in ATTENTION_IMPLS}
    torch.testing.assert_close(outs["math"], mha(q, kv, kv)[0], rtol=1e-5, atol=1e-6)
    grads = {impl: torch.autograd.grad(o.square().sum(), [q, kv, *mha.parameters()]) for impl, o in outs.items()}
    for a, b in zip(grads["math"], grads["sdpa"]):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="attention must be one of"):
        multihead_attention(mha, q, kv, "flash")


def test_unrolled_gru_is_nn_gru():
    """The unrolled bidirectional GRU gives nn.GRU's outputs and gradients from nn.GRU's own parameters."""
    torch.manual_seed(2)
    gru = torch.nn.GRU(20, 16, batch_first=True, bidirectional=True)
    x = torch.randn(6, 8, 20, requires_grad=True)
    ours, ref = unrolled_bidirectional_gru(gru, x), gru(x)[0]
    torch.testing.assert_close(ours, ref, rtol=1e-5, atol=1e-6)
    for a, b in zip(
        torch.autograd.grad(ours.square().sum(), [x, *gru.parameters()]),
        torch.autograd.grad(ref.square().sum(), [x, *gru.parameters()]),
    ):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="one-layer GRU only"):
        build("alas", rnn_type="lstm", rnn_impl="unrolled")


@pytest.mark.parametrize("name", ["alas", "tokenhsi"])
def test_attention_and_rnn_impls_give_the_same_policy(name):
    """Switching attention=math (and rnn_impl=unrolled for ALAS) changes no parameter and no output."""
    obs = make_obs()
    torch.manual_seed(3)
    ref, _ = build(name, obs)
    fast_cfg = {"attention": "math", **({"rnn_impl": "unrolled"} if name == "alas" else {})}
    torch.manual_seed(3)
    fast, _ = build(name, obs, **fast_cfg)
    assert ref.state_dict().keys() == fast.state_dict().keys()
    fast.load_state_dict(ref.state_dict())
    torch.testing.assert_close(fast(obs), ref(obs), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("name", list(MODELS))
def test_mixed_precision_keeps_outputs_fp32(name):
    """Under bf16 autocast every model's action mean and value are float32 (heads in fp32); the MLP models run
    entirely in fp32 (bit-identical to no autocast)."""
    obs = make_obs()
    actor, critic = build(name, obs)
    with torch.no_grad():
        ref = actor(obs), critic(obs)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = actor(obs), critic(obs)
    assert all(o.dtype == torch.float32 for o in out)
    if name == "mlp":
        assert all(torch.equal(o, r) for o, r in zip(out, ref))


def test_alas_rejects_single_frame_window():
    with pytest.raises(ValueError, match="T >= 2"):
        build("alas", make_obs(t=1))


def test_mutual_information_independent_is_zero():
    g = torch.Generator().manual_seed(0)
    x, y = torch.randn(4096, 8, generator=g), torch.randn(4096, 6, generator=g)
    assert abs(gaussian_mutual_information(x, y, shrinkage=0.0).item()) < 0.02
    assert abs(paired_mutual_information(x[:, :6], y).item()) < 0.02


def test_mutual_information_matches_closed_form():
    g = torch.Generator().manual_seed(1)
    rho = torch.tensor([0.9, 0.6, 0.3, 0.0])
    x = torch.randn(200_000, 4, generator=g)
    y = rho * x + torch.sqrt(1 - rho**2) * torch.randn(200_000, 4, generator=g)
    # mix y's dimensions: canonical correlations (and the MI) are invariant to invertible linear maps of y
    mix = torch.tensor([[1.0, 0.5, 0.0, 0.0], [0.0, 1.0, 0.3, 0.0], [0.2, 0.0, 1.0, 0.0], [0.0, 0.0, 0.1, 2.0]])
    closed = -0.5 * torch.log(1 - rho**2).sum().item()
    assert gaussian_mutual_information(x, y @ mix, shrinkage=0.0).item() == pytest.approx(closed, rel=0.02)
    assert paired_mutual_information(x, y).item() == pytest.approx(closed, rel=0.02)
    assert gaussian_mutual_information(x, y, shrinkage=0.2).item() < closed  # shrinkage biases toward 0
    x.requires_grad_(True)
    gaussian_mutual_information(x[:4096], y[:4096], shrinkage=0.1).backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


def test_alas_parameter_budget():
    """The issue's budget, <= 1.5M actor parameters, for the shipped config at the env's real observation widths."""
    from conftest import compose_cfg
    from omegaconf import OmegaConf

    from alas.envs.observations import SELF_FIELDS, critic_fields, env_fields

    cfg = compose_cfg("model=alas")
    obs_cfg = cfg.task.obs
    width = lambda fields: sum(d for _, d in fields)  # noqa: E731
    d_env = width(env_fields(obs_cfg.waypoints, obs_cfg.height_grid))
    assert (width(SELF_FIELDS), d_env) == (220, 91)  # the widths the README's diagram states
    model = OmegaConf.to_container(cfg.model)
    model.pop("obs_groups")
    obs = TensorDict(
        {
            "self": torch.zeros(N, obs_cfg.history, width(SELF_FIELDS)),
            "env": torch.zeros(N, obs_cfg.history, d_env),
            "critic": torch.zeros(N, width(critic_fields(bool(obs_cfg.plan_progress)))),
        },
        batch_size=[N],
    )
    actor, _ = build("alas", obs, **model)
    assert actor.env_skip is not None and actor.self_decoder is not None  # the shipped config's extras are counted
    assert sum(p.numel() for p in actor.parameters()) <= 1_500_000


def test_freeze_normalizers():
    obs = make_obs()
    actor, critic = build("alas", obs)
    actor.train()
    actor.update_normalization(obs)
    assert actor.normalizer.norms["env"].count == N * T
    actor.freeze_normalizers()
    actor.update_normalization(make_obs(seed=3))
    assert actor.normalizer.norms["env"].count == N * T
    mlp_actor, _ = build("mlp", obs, obs_normalization=True)
    mlp_actor.freeze_normalizers()
    mlp_actor.update_normalization(obs)
    assert mlp_actor.obs_normalizer.count == 0


def _trained_normalizers(actor):
    actor.train()
    for seed in range(3):
        o = make_obs(seed=seed)
        actor.update_normalization(TensorDict({k: 3.0 * v + 1.0 for k, v in o.items()}, batch_size=[N]))
    return actor.eval()


@pytest.mark.parametrize("name,kw", [("alas", {}), ("alas", {"readout": "last"}), ("tokenhsi", {})])
def test_torchscript_parity(name, kw, tmp_path):
    obs = make_obs(seed=7)
    actor = _trained_normalizers(build(name, obs, **kw)[0])
    with torch.no_grad():
        ref = actor(obs)
        export_torchscript(actor, str(tmp_path / "policy.pt"))
        loaded = torch.jit.load(str(tmp_path / "policy.pt"))
        assert torch.allclose(loaded(obs["self"], obs["env"]), ref, atol=1e-5)
        assert torch.jit.script(actor.as_jit())(obs["self"], obs["env"]).shape == (N, N_ACT)  # runner path


@pytest.mark.skipif(
    importlib.util.find_spec("onnx") is None or importlib.util.find_spec("onnxruntime") is None,
    reason="onnx / onnxruntime not installed",
)
def test_onnx_parity(tmp_path):
    import onnxruntime

    obs = make_obs(seed=7)
    actor = _trained_normalizers(build("alas", obs)[0])
    path = str(tmp_path / "policy.onnx")
    export_onnx(actor, path)
    session = onnxruntime.InferenceSession(path)
    out = session.run(None, {"self": obs["self"].numpy(), "env": obs["env"].numpy()})[0]
    with torch.no_grad():
        assert torch.allclose(torch.from_numpy(out), actor(obs), atol=1e-5)


def test_inference_export_round_trip(tmp_path):
    obs = make_obs(seed=7)
    actor = _trained_normalizers(build("alas", obs, input_skip=True)[0])
    path = str(tmp_path / "policy_inference.pt")
    actor_cfg = build_model_cfg("alas", flat_cfg("alas", input_skip=True))["actor"]
    export_inference(actor, path, rsl_rl_constructor(actor_cfg, obs, OBS_GROUPS, N_ACT))
    assert os.path.getsize(path) <= 2 * 1024 * 1024
    saved = torch.load(path, weights_only=False)["state_dict"]
    assert not any(k.split(".")[0] in ALASActor.training_only for k in saved)  # decoders, predictor left out
    assert "self_skip.weight" in saved and "head.0.weight" in saved
    loaded = load_inference(path)
    assert isinstance(loaded, ALASActor)
    assert torch.equal(loaded.normalizer.norms["env"]._mean, actor.normalizer.norms["env"]._mean)
    rounded = copy.deepcopy(actor)
    with torch.no_grad():
        for p in rounded.parameters():
            p.copy_(p.half().float())
        assert torch.allclose(loaded(obs), rounded(obs), atol=1e-5)  # exactly the fp16-rounded model
        assert torch.allclose(loaded(obs), actor(obs), atol=1e-2)


def test_inference_export_missing_weights_is_an_error(tmp_path):
    obs = make_obs(seed=7)
    actor = build("alas", obs)[0]
    path = tmp_path / "policy_inference.pt"
    actor_cfg = build_model_cfg("alas", flat_cfg("alas"))["actor"]
    export_inference(actor, path, rsl_rl_constructor(actor_cfg, obs, OBS_GROUPS, N_ACT))
    blob = torch.load(path, weights_only=False)
    del blob["state_dict"]["head.0.weight"]
    torch.save(blob, path)
    with pytest.raises(ValueError, match=r"policy_inference.pt does not fit .*missing weights \['head.0.weight'\]"):
        load_inference(path)


@pytest.mark.parametrize("input_skip", [True, False])
def test_input_skip_reads_the_current_frame_past_the_encoders(input_skip):
    """With the self encoder's output gated to zero (z_self = 0), the action still depends on the self window only
    through the skip; the env window likewise with a zero env latent's projection."""
    obs = make_obs(seed=3)
    actor = build("alas", obs, input_skip=input_skip)[0].eval()
    with torch.no_grad():
        actor.self_encoder.gate.weight.zero_()
        actor.self_encoder.gate.bias.fill_(-1e4)  # sigmoid -> 0: z_self = 0
        actor.env_proj.weight.zero_()  # P_env(z_env) = bias only
    x_self = obs["self"].clone().requires_grad_(True)
    x_env = obs["env"].clone().requires_grad_(True)
    f = actor.encode(x_self, x_env)
    assert torch.count_nonzero(f["z_self"]) == 0
    g_self, g_env = torch.autograd.grad(actor.head(f["h"]).sum(), (x_self, x_env), allow_unused=True)
    if input_skip:
        assert g_self[:, -1].abs().sum() > 0 and g_env[:, -1].abs().sum() > 0
    else:
        assert g_self is None or g_self.abs().sum() == 0
        assert g_env is None or g_env.abs().sum() == 0


def test_linear_token_decoder():
    """Empty hidden dims: the decoder is the affine map z W^T + b per token (a linearly readable latent)."""
    from alas.models.encoders import TokenDecoder

    dec = TokenDecoder(12, 5, hidden_dims=[])
    z = torch.randn(3, T, 12)
    w, b = dec.mlp.weight, dec.mlp.bias
    torch.testing.assert_close(dec(z), torch.einsum("ntd,kd->ntk", z, w) + b)
    assert sum(p.numel() for p in dec.parameters()) == 12 * 5 + 5


def test_build_model_cfg_mlp_keys():
    cfg = build_model_cfg(
        "mlp",
        {"hidden_dims": [64, 32], "activation": "elu", "obs_normalization": True, "init_std": 0.5, "critic": "window"},
    )
    assert cfg["actor"]["class_name"] == "alas.models.mlp:WindowMLPModel"
    assert cfg["critic"]["hidden_dims"] == [64, 32] and cfg["critic"]["window"] == "flatten"
    assert cfg["actor"]["distribution_cfg"]["init_std"] == 0.5
    actor, critic = build("mlp", hidden_dims=[64, 32], init_std=0.5, critic="window", window="flatten")
    assert actor.obs_dim == T * (D_SELF + D_ENV) and critic.obs_dim == T * (D_SELF + D_ENV) + D_CRITIC
    with pytest.raises(ValueError, match="Unknown actor keys"):
        build_model_cfg("alas", flat_cfg("alas", d_modle=64))
    with pytest.raises(ValueError, match="not available"):
        build_model_cfg("tokenhsi", flat_cfg("tokenhsi", critic="shared"))
    with pytest.raises(ValueError, match=r"lacks \['critic'\]"):
        build_model_cfg("mlp", {"init_std": 0.5})


@pytest.mark.parametrize("name", ["mlp", "alas", "tokenhsi", "alas_a1", "alas_a2", "alas_a3"])
def test_config_files(name):
    from conftest import compose_cfg
    from omegaconf import OmegaConf

    text = (CFG_DIR / f"{name}.yaml").read_text()
    for line in text.splitlines():  # every value carries its reason
        if line and not line.startswith(("#", "name:", "defaults:")):
            assert "#" in line, line
    cfg = OmegaConf.to_container(compose_cfg(f"model={name}").model)  # as the trainer composes it
    assert cfg["name"] == name and cfg.pop("obs_groups") == OBS_GROUPS  # the trainer pops obs_groups
    build(name, **cfg)
    if name.startswith("alas_"):  # an ablation is the full model with its branches/fusion switched
        base = OmegaConf.to_container(compose_cfg("model=alas").model)
        base.pop("obs_groups")
        diff = {k for k in set(base) | set(cfg) if base.get(k) != cfg.get(k)}
        assert diff == {"name", "branches", "fusion"} - ({"branches"} if name == "alas_a3" else set())
