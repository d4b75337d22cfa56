"""Training entry point on CPU with the fake env (tests/fake_env.py) and compose-API configs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import alas.envs
import alas.train
import fake_env
from alas.algos.checkpoint import CheckpointError, load_checkpoint
from alas.algos.export import load_inference
from alas.envs.hsi_env import _plain
from conftest import compose_cfg, train_cfg

REPO = Path(__file__).resolve().parents[1]


pytestmark = pytest.mark.usefixtures("fake_make_env")
make_cfg = train_cfg


def run(run_dir, *overrides) -> dict:
    return alas.train.train(make_cfg(run_dir, *overrides))


def scalars(run_dir: Path) -> dict[str, list[int]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [e.step for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def weights(path: Path) -> dict[str, torch.Tensor]:
    s = load_checkpoint(path)
    out = {f"actor.{k}": v for k, v in s["actor_state_dict"].items()}
    out |= {f"critic.{k}": v for k, v in s["critic_state_dict"].items()}
    for i, st in s["optimizer_state_dict"]["state"].items():
        out |= {f"adam.{i}.{k}": v for k, v in st.items()}
    return out


def assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_smoke_run_writes_everything(tmp_path):
    summary = run(tmp_path, "max_iterations=3", "save_interval=2")
    assert summary["iteration"] == 3 and summary["stop_reason"] == "iterations"
    for name in ("config.yaml", "git.json", "pip_freeze.txt", "device.txt", "summary.json",
                 "model_2.pt", "model_3.pt", "policy_inference.pt"):
        assert (tmp_path / name).is_file(), name
    assert "torch==" in (tmp_path / "pip_freeze.txt").read_text()
    assert (tmp_path / "device.txt").read_text().strip() == "cpu"
    assert set(json.loads((tmp_path / "git.json").read_text())) >= {"commit", "dirty"}
    tags = scalars(tmp_path)
    for tag in ("Loss/value", "Loss/surrogate", "Loss/entropy", "Loss/learning_rate", "/reward/track",
                "/reward/effort", "/success/reach", "/episode_length", "Perf/total_fps", "Perf/collection_fps",
                "Perf/collection_time", "Perf/learning_time"):
        assert tags.get(tag) == [0, 1, 2], tag
    assert (tmp_path / "model_3.pt").stat().st_size < 16 * 2**20
    assert (tmp_path / "policy_inference.pt").stat().st_size < 2 * 2**20
    actor = load_inference(tmp_path / "policy_inference.pt")
    obs = fake_env.FakeEnv(4).get_observations()
    assert actor(obs).shape == (4, 69)
    assert load_checkpoint(tmp_path / "model_3.pt")["config"]["task"]["name"] == "follow"


def test_export_of_a_checkpoint_matches_the_runs_own_export(tmp_path):
    """export_checkpoint (tools/export_policy.py) on the last checkpoint writes the same weights as the export
    ``alas.train`` made at the end of the run, and the training config beside it."""
    from omegaconf import OmegaConf

    from alas.algos.export import export_checkpoint

    run(tmp_path / "run", "max_iterations=2")
    dst = tmp_path / "out" / "policy_inference.pt"
    export_checkpoint(tmp_path / "run" / "model_2.pt", dst)
    ours, theirs = torch.load(dst, weights_only=False), torch.load(tmp_path / "run" / "policy_inference.pt",
                                                                   weights_only=False)
    assert ours["constructor"] == theirs["constructor"]
    assert_same(ours["state_dict"], theirs["state_dict"])
    obs = fake_env.FakeEnv(4).get_observations()
    assert torch.equal(load_inference(dst)(obs), load_inference(tmp_path / "run" / "policy_inference.pt")(obs))
    assert OmegaConf.load(dst.parent / "config.yaml").task.name == "follow"


def test_resume_is_bit_identical_to_a_straight_run(tmp_path):
    run(tmp_path / "a", "max_iterations=4")
    run(tmp_path / "b", "max_iterations=2")
    ck = tmp_path / "b" / "model_2.pt"
    assert load_checkpoint(ck)["iteration"] == 2
    summary = run(tmp_path / "b", "max_iterations=4", f"resume={ck}")
    assert summary["iteration"] == 4
    assert_same(weights(tmp_path / "a" / "model_4.pt"), weights(tmp_path / "b" / "model_4.pt"))
    assert scalars(tmp_path / "b")["Loss/value"] == [0, 1, 2, 3]  # the curve continues, no duplicate steps
    # resuming into a fresh directory keeps the global step
    run(tmp_path / "c", "max_iterations=3", f"resume={ck}")
    assert scalars(tmp_path / "c")["Loss/value"] == [2]


def test_slim_checkpoint_continues_the_run_without_adam_moments(tmp_path):
    """A slim checkpoint (tools/slim_checkpoint.py) drops only the optimizer's state: loaded, the runner has the
    saved weights, iteration and learning rate and an empty Adam state; training from it continues the curve."""
    from alas.algos.checkpoint import slim_checkpoint

    run(tmp_path / "a", "max_iterations=2")
    ck, slim = tmp_path / "a" / "model_2.pt", tmp_path / "slim.pt"
    assert slim_checkpoint(ck, slim) < 0.7 * ck.stat().st_size
    full, small = load_checkpoint(ck), load_checkpoint(slim)
    assert "optimizer_state_dict" not in small
    assert small["learning_rate"] == full["optimizer_state_dict"]["param_groups"][0]["lr"]
    for key in ("actor_state_dict", "critic_state_dict"):
        assert_same(full[key], small[key])
    with pytest.raises(CheckpointError, match="already slim"):
        slim_checkpoint(slim, tmp_path / "again.pt")

    cfg = make_cfg(tmp_path / "b")
    runner = alas.train.make_runner(cfg, alas.envs.make_env(cfg, 4, "cpu", 0), log_dir=None, device="cpu")
    runner.alg.learning_rate = 123.0  # not the saved rate
    runner.load(str(slim))
    assert runner.current_learning_iteration == 2 and runner.alg.optimizer.state_dict()["state"] == {}
    assert {g["lr"] for g in runner.alg.optimizer.param_groups} == {small["learning_rate"]} == {runner.alg.learning_rate}
    assert_same(runner.alg.actor.state_dict(), small["actor_state_dict"])

    summary = run(tmp_path / "c", "max_iterations=4", f"resume={slim}")
    assert summary["iteration"] == 4 and scalars(tmp_path / "c")["Loss/value"] == [2, 3]


def test_time_limit_stops_cleanly_with_a_checkpoint(tmp_path):
    summary = run(tmp_path, "time_limit_s=0")
    assert summary["stop_reason"] == "time_limit" and summary["iteration"] == 1
    assert load_checkpoint(tmp_path / "model_1.pt")["iteration"] == 1
    assert json.loads((tmp_path / "summary.json").read_text())["stop_reason"] == "time_limit"


def test_train_budget_counts_the_training_clock_across_resumes(tmp_path):
    """train_budget_s stops once the logger's training clock (saved in the checkpoint) reaches it; a resume with
    the budget spent does no iteration, one with a larger budget continues."""
    first = run(tmp_path / "a", "train_budget_s=1e-6")
    assert first["stop_reason"] == "train_budget" and first["iteration"] == 1
    ckpt = tmp_path / "a" / "model_1.pt"
    clock = load_checkpoint(ckpt)["logger"]["tot_time"]
    assert clock > 1e-6
    again = run(tmp_path / "b", "train_budget_s=1e-6", f"resume={ckpt}")
    assert again["stop_reason"] == "train_budget" and again["iteration"] == 1
    more = run(tmp_path / "c", f"train_budget_s={clock + 1e-6}", f"resume={ckpt}", "max_iterations=5")
    assert more["stop_reason"] == "train_budget" and more["iteration"] == 2


def test_bad_checkpoints_fail_clearly(tmp_path):
    run(tmp_path / "ok", "max_iterations=1")
    good = (tmp_path / "ok" / "model_1.pt").read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good[: len(good) // 2])
    with pytest.raises(CheckpointError, match=rf"{truncated}.*corrupt"):
        run(tmp_path / "r1", f"resume={truncated}")
    foreign = tmp_path / "foreign.pt"
    torch.save({"iter": 3}, foreign)
    with pytest.raises(CheckpointError, match=rf"{foreign} is not an ALAS checkpoint"):
        run(tmp_path / "r2", f"resume={foreign}")
    with pytest.raises(CheckpointError, match=r"model_1\.pt was written for another model(.|\n)*actor\.hidden_dims"):
        run(tmp_path / "r3", "model.hidden_dims=[64,64]", f"resume={tmp_path / 'ok' / 'model_1.pt'}")


def test_alas_ppo_matches_rsl_rl_ppo_with_symmetry(tmp_path):
    """The refactored update is the upstream one: same seed -> identical weights (mirror loss on)."""
    sym = ("symmetry=true", "algo.symmetry.use_mirror_loss=true", "algo.symmetry.mirror_loss_coeff=0.1")
    ours = run(tmp_path / "ours", "max_iterations=2", *sym)
    run(tmp_path / "rsl", "max_iterations=2", "algo.class_name=rsl_rl.algorithms:PPO", *sym)
    assert_same(weights(Path(ours["checkpoint"])), weights(tmp_path / "rsl" / "model_2.pt"))
    assert "Loss/symmetry" in scalars(tmp_path / "ours")


def test_sim_schema_is_simcfg_plus_the_device_dependent_counts():
    """cfg/sim's schema restates alas.envs.sim.SimCfg's fields (make_env passes them on by name) with the same types,
    and the shipped YAML repeats SimCfg's defaults; it adds the world and iteration counts that depend on the device."""
    import dataclasses
    import typing

    from alas.config import SimConfig, compose_config
    from alas.envs.sim import SimCfg

    own = {"num_envs", "device", "per_world_fields"}  # set by make_env / the task, not by cfg/sim
    sim_types = {f: t for f, t in typing.get_type_hints(SimCfg).items() if f not in own}
    schema_types = typing.get_type_hints(SimConfig)
    assert set(schema_types) == set(sim_types) | {"num_envs_gpu", "num_envs_cpu", "iterations_cpu"}
    for f, t in sim_types.items():  # str | None and Optional[str] alike
        assert (typing.get_args(t) or t) == (typing.get_args(schema_types[f]) or schema_types[f]), f
    sim = compose_config().sim
    for f in dataclasses.fields(SimCfg):
        if f.name not in own:
            assert sim[f.name] == f.default, f.name


@pytest.mark.parametrize("override, message", [
    ("bogus_key=1", "Key 'bogus_key' not in 'TrainConfig'"),
    ("num_envs=abc", "Value 'abc' of type 'str' could not be converted to Integer"),
    ("algo.learning_rat=1", "Key 'learning_rat' not in 'PpoConfig'"),
    ("sim.iterations=oops", "Value 'oops' of type 'str' could not be converted to Integer"),
    ("sim.iteration=5", "Key 'iteration' not in 'SimConfig'"),
    ("task.skills.follow.tube=wide", "Value 'wide' of type 'str' could not be converted to Float"),
    ("model.hidden_dims=abc", "str is not a ListConfig, list or tuple"),
    ("model=alas model.hidden_dims=[64]", "Key 'hidden_dims' not in 'AlasModelConfig'"),
    ("scene=front3d scene.max_climb_height=high", "Value 'high' of type 'str' could not be converted to Float"),
])
def test_cli_rejects_unknown_keys_and_wrong_types(tmp_path, override, message):
    p = subprocess.run([sys.executable, "-m", "alas.train", "--config-dir", str(), *override.split()],
                       cwd=tmp_path, capture_output=True, text=True, timeout=60,
                       env={**os.environ, "PYTHONPATH": str(REPO)})
    assert p.returncode != 0
    assert message in p.stderr
    assert not any(tmp_path.iterdir())  # nothing written, no outputs/ folder


def test_logger_episode_windows_match_rsl_rl(tmp_path):
    """The sync-free ring holds the same last-100 finished-episode returns and lengths as rsl_rl's deques."""
    from rsl_rl.utils.logger import Logger

    from alas.algos.logger import RunLogger

    n, steps = 16, 120
    kw = dict(cfg={"num_steps_per_env": 1, "algorithm": {}}, env_cfg={}, num_envs=n, is_distributed=False, gpu_world_size=1,
              gpu_global_rank=0, device="cpu")
    ours, ref = RunLogger(log_dir=None, **kw), Logger(log_dir=None, **kw)
    for lg in (ours, ref):
        lg.writer = object()  # a writer only gates the bookkeeping; nothing is written here
    g = torch.Generator().manual_seed(0)
    for t in range(steps):
        rewards = torch.rand(n, generator=g)
        dones = (torch.rand(n, generator=g) < 0.15).float()
        for lg in (ours, ref):
            lg.process_env_step(rewards, dones, {"log": {}})
        if t in (10, steps - 1):  # partly filled, then wrapped (> 100 episodes finished)
            k = int(ours._filled)
            assert k == len(ref.rewbuffer)
            got_r, got_l = sorted(ours._ring[0, :k].tolist()), sorted(ours._ring[1, :k].tolist())
            assert got_r == pytest.approx(sorted(ref.rewbuffer)) and got_l == sorted(ref.lenbuffer)
    assert int(ours._filled) == 100
    torch.testing.assert_close(ours.cur_reward_sum, ref.cur_reward_sum)
    torch.testing.assert_close(ours.cur_episode_length, ref.cur_episode_length)


def test_matmul_precision_override(tmp_path):
    """matmul_precision reaches torch; a wrong value names the override and the choices."""
    before = torch.get_float32_matmul_precision()
    try:
        alas.train.set_matmul_precision(train_cfg(tmp_path, "matmul_precision=high"))
        assert torch.get_float32_matmul_precision() == "high"
        with pytest.raises(ValueError, match=r"matmul_precision='fast': expected one of highest \| high \| medium"):
            alas.train.set_matmul_precision(train_cfg(tmp_path, "matmul_precision=fast"))
    finally:
        torch.set_float32_matmul_precision(before)


def test_success_value_follows_the_ppo_discount():
    """The completion reward's discount is algo.gamma's (an interpolation), also after an override and in the env."""
    assert compose_cfg().task.reward.success_gamma == compose_cfg().algo.gamma == 0.99
    cfg = compose_cfg("task=sit", "algo.gamma=0.98")
    assert cfg.task.reward.success_gamma == 0.98
    assert _plain(cfg.task).reward.success_gamma == 0.98


def test_completed_config_fills_only_what_an_older_run_lacks(capsys):
    """A run's config that predates a key (here ``task.reward.alive``) gets today's value for it, named on stdout;
    the run's own values win over today's; a config of today's code comes back silent."""
    from omegaconf import OmegaConf

    from alas.config import completed_config, compose_config

    today = OmegaConf.to_container(compose_config(["task=follow"]), resolve=True)
    old = OmegaConf.to_container(compose_config(["task=follow"]), resolve=True)
    del old["task"]["reward"]["alive"]
    old["task"]["reward"]["action_rate"] = 0.123
    cfg = completed_config(old)
    assert cfg.task.reward.alive == today["task"]["reward"]["alive"]
    assert cfg.task.reward.action_rate == 0.123 and cfg.task.name == "follow"
    assert capsys.readouterr().out.strip() == "not in the run's config, taken from today's cfg/: task.reward.alive"
    assert OmegaConf.to_container(completed_config(today), resolve=True) == today
    assert capsys.readouterr().out == ""
