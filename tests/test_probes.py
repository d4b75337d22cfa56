"""Linear probes on frozen encoders (alas.eval.probes): the regression against closed forms, the CLI end to end."""

from __future__ import annotations

import json
import math

import pytest
import torch
from conftest import train_cfg

import alas.train
from alas.eval import probes


def test_ridge_recovers_a_linear_map_and_r2_matches_its_definition():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(400, 6, generator=g)
    a, b = torch.randn(6, 3, generator=g), torch.tensor([1.0, -2.0, 0.5])
    y = x @ a + b
    w = probes.ridge_fit(x, y, lam=0.0)
    torch.testing.assert_close(w[:-1].float(), a, atol=1e-5, rtol=0)
    torch.testing.assert_close(w[-1].float(), b, atol=1e-5, rtol=0)
    assert probes.r2(probes.ridge_predict(w, x), y) == pytest.approx(1.0, abs=1e-9)
    # R^2 = 1 - SSE / SST, by hand for a constant prediction (the mean: 0) and a shifted one
    assert probes.r2(y.mean(0).expand_as(y), y) == pytest.approx(0.0, abs=1e-9)
    sst = float(((y - y.mean(0)) ** 2).sum())
    assert probes.r2(y + 1.0, y) == pytest.approx(1.0 - y.numel() / sst, rel=1e-6)
    noise = torch.randn(400, 3, generator=g)
    data = probes.ProbeData(
        {"z_self": x, "z_env": x},
        {k: noise for k in probes.PROBES},
        {k: noise for k in probes.PROBES},
        torch.arange(400) % 8,
    )
    report = probes.probe(data)
    assert all(r["r2_probe"] < 0.1 for r in report.values())  # nothing to find in independent noise
    assert all(r["r2_copy_current_frame"] == pytest.approx(1.0) for r in report.values())
    assert all(r["r2_probe_current_frame"] < 0.1 for r in report.values())
    assert all("r2_raw_frame" not in r for r in report.values())  # no raw frames collected: no reference
    # the raw-frame reference is the same ridge probe on the stream's raw frame: equal when the frame is the latent
    target = {k: y + 0.1 * noise for k in probes.PROBES}
    data = probes.ProbeData(
        {"z_self": x, "z_env": noise, "x_self": x, "x_env": x}, target, target, torch.arange(400) % 8
    )
    report = probes.probe(data)
    for r in report.values():
        assert r["r2_raw_frame"] > 0.95
    assert report["root_height"]["r2_raw_frame"] == pytest.approx(report["root_height"]["r2_probe"], abs=1e-12)
    assert report["target_position"]["r2_probe"] < 0.1  # z_env is noise here, its raw frame is not
    # the current-frame diagnostic fits frame t: a latent that holds x_t exactly but says nothing about t+1
    data = probes.ProbeData(
        {"z_self": x, "z_env": x},
        {k: y for k in probes.PROBES},
        {k: noise for k in probes.PROBES},
        torch.arange(400) % 8,
    )
    for r in probes.probe(data, lam=1e-9).values():  # not 0: [z_self, z_env] = [x, x] is singular unshrunk
        assert r["r2_probe_current_frame"] == pytest.approx(1.0, abs=1e-9) and r["r2_probe"] < 0.1
    # both latents side by side: a target that needs the two halves of x is exact from both, partial from either
    data = probes.ProbeData(
        {"z_self": x[:, :3], "z_env": x[:, 3:]},
        {k: y for k in probes.PROBES},
        {k: y for k in probes.PROBES},
        torch.arange(400) % 8,
    )
    for r in probes.probe(data, lam=0.0).values():
        assert r["r2_both_latents"] == pytest.approx(1.0, abs=1e-9) and r["r2_probe"] < 0.95


def test_field_window_reference_extrapolates_where_copying_cannot():
    """The own-window reference fits the quantity's values over the window: a target that moves linearly in time
    (x_{t+1} = 2 x_t - x_{t-1}) is exact from the last two frames, while copying frame t misses by the step."""
    g = torch.Generator().manual_seed(1)
    prev, step = torch.randn(800, 3, generator=g), 0.5 * torch.randn(800, 3, generator=g)
    cur = prev + step
    nxt = cur + step
    noise = torch.randn(800, 8, generator=g)
    data = probes.ProbeData(
        {"z_self": noise[:, :4], "z_env": noise[:, 4:]},
        {k: cur for k in probes.PROBES},
        {k: nxt for k in probes.PROBES},
        torch.arange(800) % 8,
        {k: torch.cat([prev, cur], 1) for k in probes.PROBES},
    )
    for r in probes.probe(data, lam=0.0).values():
        assert r["r2_field_window"] == pytest.approx(1.0, abs=1e-9)
        assert r["r2_probe_current_frame"] < 0.1  # noise latents hold nothing of frame t either
        assert r["r2_copy_current_frame"] < 0.9 and r["r2_probe"] < 0.1 and not r["accepted"]


@pytest.mark.slow
def test_probe_cli_on_an_alas_checkpoint(tmp_path):
    cfg = train_cfg(
        tmp_path,
        "model=alas",
        "num_envs=4",
        "max_iterations=1",
        "stages.iterations=[1,1,1]",
        "task.layout.pool_size=16",
        "algo.num_steps_per_env=4",
    )
    alas.train.train(cfg)
    out = tmp_path / "probes.json"
    rows = {}
    for tokens in ("last", "all"):
        probes.main(
            [
                str(tmp_path / "model_1.pt"),
                "--steps",
                "12",
                "--num-envs",
                "4",
                "--device",
                "cpu",
                "--tokens",
                tokens,
                "--out",
                str(out),
            ]
        )
        saved = json.loads(out.read_text())
        report = saved["probes"]
        assert saved["tokens"] == tokens and set(report) == set(probes.PROBES)
        for r in report.values():
            assert math.isfinite(r["r2_probe"]) and math.isfinite(r["r2_copy_current_frame"])
            assert math.isfinite(r["r2_field_window"])
            assert r["train_rows"] > 0 and r["test_rows"] > 0
        rows[tokens] = {t: (r["train_rows"], r["test_rows"]) for t, r in report.items()}
    assert rows["last"] == rows["all"]  # the same transitions, only the latent's width differs


def test_collect_keeps_the_last_token_or_the_whole_window():
    class Env:  # one world, observations of the probed fields only; never done
        num_envs, num_wp, grid = 1, 1, 1

        def get_observations(self):
            return self.obs

        def step(self, action):
            return self.obs, None, torch.zeros(1), None

    class Actor:
        def __call__(self, obs):
            self.last_features = {"z_self": torch.arange(6.0).view(1, 3, 2), "z_env": torch.ones(1, 3, 4)}
            return torch.zeros(1, 1)

    from tensordict import TensorDict

    from alas.envs.observations import SELF_FIELDS, env_fields, field_slices

    d_self = max(s.stop for s in field_slices(SELF_FIELDS).values())
    d_env = max(s.stop for s in field_slices(env_fields(1, 1)).values())
    env = Env()
    env.obs = TensorDict({"self": torch.zeros(1, 3, d_self), "env": torch.zeros(1, 3, d_env)}, batch_size=[1])
    last = probes.collect(env, Actor(), 2, tokens="last")
    assert torch.equal(last.latents["z_self"], torch.tensor([[4.0, 5.0], [4.0, 5.0]]))
    full = probes.collect(env, Actor(), 2, tokens="all")
    assert torch.equal(full.latents["z_self"], torch.arange(6.0).repeat(2, 1))
    assert full.latents["z_env"].shape == (2, 12)
    assert last.latents["x_self"].shape == (2, d_self) and last.latents["x_env"].shape == (2, d_env)  # raw frames
    with pytest.raises(ValueError, match="tokens"):
        probes.collect(env, Actor(), 1, tokens="first")


def test_decoder_diagnostic_reads_the_streams_own_decoder_on_the_last_token():
    """collect() keeps, for the full model, each probed field of the decoder's output on the last token and of the
    normalised frame t; probe() scores it on the held-out worlds with nothing fitted (exact decoder: 1, mean: 0)."""
    from tensordict import TensorDict

    from alas.envs.observations import SELF_FIELDS, env_fields, field_slices

    s_sl, e_sl = field_slices(SELF_FIELDS), field_slices(env_fields(1, 1))
    d_self, d_env = max(v.stop for v in s_sl.values()), max(v.stop for v in e_sl.values())
    g = torch.Generator().manual_seed(0)

    class Env:  # 8 worlds; a fresh random frame every step; never done
        num_envs, num_wp, grid = 8, 1, 1

        def get_observations(self):
            return TensorDict(
                {"self": torch.randn(8, 3, d_self, generator=g), "env": torch.randn(8, 3, d_env, generator=g)},
                batch_size=[8],
            )

        def step(self, action):
            return self.get_observations(), None, torch.zeros(8), None

    class Actor:  # latents = the normalised input (2 x the obs); the self decoder halves it back, exactly
        branches = "dual"

        def __init__(self, exact):
            self.self_decoder = (lambda z: z / 2) if exact else (lambda z: torch.zeros_like(z))

        def __call__(self, obs):
            x = 2 * obs["self"]
            self.last_features = {"z_self": x, "self_input": obs["self"], "z_env": obs["env"]}
            return torch.zeros(8, 1)

    exact = probes.collect(Env(), Actor(exact=True), 6)
    assert set(exact.decoded) == {"root_height", "root_velocity", "joint_angles"}  # no env decoder: no goal row
    torch.testing.assert_close(exact.decoded["joint_angles"], exact.decoded_target["joint_angles"])
    assert exact.decoded_target["root_height"].shape == (48, s_sl["root_height"].stop - s_sl["root_height"].start)
    report = probes.probe(exact)
    assert report["root_height"]["r2_decoder_current_frame"] == pytest.approx(1.0)
    assert "r2_decoder_current_frame" not in report["target_position"]
    data = probes.collect(Env(), Actor(exact=False), 6)  # predicts 0: R^2 = 1 - sum y^2 / sum (y - mean)^2
    y = data.decoded_target["joint_angles"][data.world >= 6].double()  # worlds 6, 7 are the held-out quarter
    expect = 1 - float((y**2).sum() / ((y - y.mean(0)) ** 2).sum())
    assert probes.probe(data)["joint_angles"]["r2_decoder_current_frame"] == pytest.approx(expect, rel=1e-9)
    assert expect < 0  # any constant but the held-out mean scores below 0
    a1 = Actor(exact=True)
    a1.branches = "self"  # A1 routes [self, env] into one stream: the field slices would not apply
    assert not probes.collect(Env(), a1, 2).decoded


@pytest.mark.slow
def test_stage1_encoders_come_from_the_checkpoint_reference(tmp_path):
    from alas.algos.checkpoint import load_checkpoint
    from alas.envs import make_env
    from alas.eval.run import inspect_policy, load_policy

    cfg = train_cfg(
        tmp_path,
        "model=alas",
        "num_envs=4",
        "max_iterations=2",
        "stages.iterations=[1,1,1]",
        "task.layout.pool_size=16",
        "algo.num_steps_per_env=4",
        "save_interval=1",
    )
    alas.train.train(cfg)
    with pytest.raises(SystemExit, match="has not left stage 1"):  # saved after stage 1's only iteration
        probes.stage1_encoders(None, str(tmp_path / "model_1.pt"), "cpu")
    ckpt = str(tmp_path / "model_2.pt")
    env = make_env(cfg, 4, "cpu", 0, held_out=True)
    actor = load_policy(inspect_policy(ckpt), env.get_observations(), env.num_actions, "cpu")
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(1.0)  # the copy must take the reference, not these weights
    probed = probes.stage1_encoders(actor, ckpt, "cpu")
    ref = load_checkpoint(ckpt)["stages"]["reference"]
    assert set(ref) == {"env", "self"}
    for key, enc in probed.encoders().items():
        for name, p in enc.named_parameters():
            assert torch.equal(p, ref[key][name]), f"{key}.{name}"
    assert not torch.equal(probed.encoders()["env"].convs[0].weight, actor.encoders()["env"].convs[0].weight)
    assert torch.equal(probed.head[0].weight, actor.head[0].weight)  # the rest is the checkpoint's actor
