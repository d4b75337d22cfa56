"""Training entry point on CPU with the fake env (tests/fake_env.py) and compose-API configs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import fake_env
import pytest
import torch
from conftest import compose_cfg, train_cfg
from omegaconf import OmegaConf

import alas.envs
import alas.train
from alas.algos.checkpoint import CheckpointError, load_checkpoint
from alas.algos.export import load_inference
from alas.envs.hsi_env import _plain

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
    for name in (
        "config.yaml",
        "git.json",
        "pip_freeze.txt",
        "device.txt",
        "summary.json",
        "model_2.pt",
        "model_3.pt",
        "policy_inference.pt",
    ):
        assert (tmp_path / name).is_file(), name
    assert "torch==" in (tmp_path / "pip_freeze.txt").read_text()
    assert (tmp_path / "device.txt").read_text().strip() == "cpu"
    assert set(json.loads((tmp_path / "git.json").read_text())) >= {"commit", "dirty"}
    tags = scalars(tmp_path)
    for tag in (
        "Loss/value",
        "Loss/surrogate",
        "Loss/entropy",
        "Loss/learning_rate",
        "/reward/track",
        "/reward/effort",
        "/success/reach",
        "/episode_length",
        "Perf/total_fps",
        "Perf/collection_fps",
        "Perf/collection_time",
        "Perf/learning_time",
    ):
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
    ours, theirs = (
        torch.load(dst, weights_only=False),
        torch.load(tmp_path / "run" / "policy_inference.pt", weights_only=False),
    )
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


class ShapeEnv(fake_env.FakeEnv):
    """The fake env with the real env's observation layout (``alas.envs.observations``: the self and env windows of
    ``cfg.task.obs``, the privileged critic frame), so that models get their default sizes; observations are
    random."""

    def __init__(self, num_envs: int, cfg) -> None:
        from alas.envs.observations import SELF_FIELDS, critic_fields, env_fields

        super().__init__(num_envs)
        o = cfg.task.obs
        self.obs_fields = {
            "self": [d for _, d in SELF_FIELDS],
            "env": [d for _, d in env_fields(o.waypoints, o.height_grid)],
        }
        self.dims = {
            "self": (o.history, sum(self.obs_fields["self"])),
            "env": (o.history, sum(self.obs_fields["env"])),
            "critic": (sum(d for _, d in critic_fields(bool(o.plan_progress))),),
        }

    def get_observations(self):
        from tensordict import TensorDict

        return TensorDict(
            {k: torch.randn(self.num_envs, *d, generator=self.gen) for k, d in self.dims.items()},
            batch_size=[self.num_envs],
        )


def assert_slim_of(full: dict, slim: dict) -> None:
    """``slim`` is ``full`` less the optimizer, with the parameters (and theta*) rounded to fp16 and every other
    tensor (normaliser statistics and counts, env state, RNG) and value unchanged."""
    assert "optimizer_state_dict" not in slim
    assert slim["learning_rate"] == full["optimizer_state_dict"]["param_groups"][0]["lr"]
    for entry in ("actor_state_dict", "critic_state_dict"):
        params = set(full["parameter_keys"][entry])
        assert full[entry].keys() == slim[entry].keys() and params < full[entry].keys()
        for k, v in full[entry].items():
            if k in params:
                assert slim[entry][k].dtype == torch.float16 and torch.equal(slim[entry][k], v.half()), k
            else:  # normaliser mean / var / std (fp32) and count (int64)
                assert slim[entry][k].dtype == v.dtype and torch.equal(slim[entry][k], v), k
    assert any("count" in k and v.dtype == torch.int64 for k, v in slim["actor_state_dict"].items())
    for key in ("iteration", "logger", "signature", "config", "extra"):
        assert slim[key] == full[key], key
    assert_same(slim["env"]["state"], full["env"]["state"])
    assert torch.equal(slim["env"]["episode_length_buf"], full["env"]["episode_length_buf"])
    assert torch.equal(slim["rng"]["torch"], full["rng"]["torch"])
    if "stages" in full:
        for key in ("stage", "normalizers_frozen"):
            assert slim["stages"][key] == full["stages"][key]
        for enc, ref in full["stages"]["reference"].items():
            assert_same(slim["stages"]["reference"][enc], {n: t.half() for n, t in ref.items()})
        if full["stages"]["ema_encoder"] is not None:
            assert_same(slim["stages"]["ema_encoder"], {n: t.half() for n, t in full["stages"]["ema_encoder"].items()})


@pytest.mark.parametrize(
    "overrides",
    [
        ("model=mlp",),
        ("model=alas", "stages.iterations=[1,1,1]"),
        ("model=alas", "stages.iterations=[1,1,1]", "stages.pretrain.target=ema"),
    ],
)
def test_slim_file_drops_adam_and_rounds_only_the_weights(tmp_path, overrides):
    """slim_checkpoint (tools/slim_checkpoint.py): no optimizer, fp16 parameters (theta* and the EMA target too),
    everything else exact; a second slimming is refused."""
    from alas.algos.checkpoint import slim_checkpoint

    run(tmp_path / "a", "max_iterations=2", *overrides)
    ck, slim = tmp_path / "a" / "model_2.pt", tmp_path / "slim.pt"
    assert slim_checkpoint(ck, slim) < 0.4 * ck.stat().st_size  # Adam's 2 moments and half of the weights' bytes
    full = load_checkpoint(ck)
    assert_slim_of(full, load_checkpoint(slim))
    if "model=alas" in overrides:
        assert full["stages"]["stage"] == 2 and full["stages"]["reference"]
        assert (full["stages"]["ema_encoder"] is not None) == ("stages.pretrain.target=ema" in overrides)
    with pytest.raises(CheckpointError, match=rf"{slim} is already slim"):
        slim_checkpoint(slim, tmp_path / "again.pt")


@pytest.mark.parametrize("model", ["mlp", "alas"])
def test_slim_file_fits_3_mib_at_the_default_model_sizes(tmp_path, model):
    """At the real observation layout and the default widths (cfg/model/*.yaml), after an update (Adam has moments)
    and, for ALAS, in stage 3 (theta* stored beside the encoders): the slim file is at most 3 MiB."""
    from alas.algos.checkpoint import slim_checkpoint

    cfg = make_cfg(
        tmp_path, f"model={model}", "algo.num_steps_per_env=2", "algo.num_mini_batches=1", "algo.num_learning_epochs=1"
    )
    runner = alas.train.make_runner(
        cfg, ShapeEnv(4, cfg), log_dir=str(tmp_path), device="cpu", run_cfg=OmegaConf.to_container(cfg, resolve=True)
    )
    if model == "alas":
        runner.alg.set_stage(3)
        runner.before_update = lambda it: None  # stay in stage 3 (the schedule would say stage 1 at iteration 0)
    runner.learn(1)
    full, slim = tmp_path / "model_1.pt", tmp_path / "slim.pt"
    size = slim_checkpoint(full, slim)
    print(f"{model}: full {full.stat().st_size / 2**20:.2f} MiB, slim {size / 2**20:.2f} MiB")
    assert size <= 3 * 2**20
    state = load_checkpoint(slim)
    n_params = sum(
        v.numel()
        for e in ("actor_state_dict", "critic_state_dict")
        for k, v in state[e].items()
        if k in state["parameter_keys"][e]
    )
    assert n_params > (1_300_000 if model == "alas" else 600_000)  # the default sizes, not a shrunken model
    if model == "alas":
        assert state["stages"]["stage"] == 3 and state["stages"]["reference"]


@pytest.mark.parametrize("model", ["mlp", "alas"])
@pytest.mark.slow
def test_resume_from_a_slim_file_continues_the_run(tmp_path, model):
    """Loaded, a slim file gives the runner the saved iteration, weights (fp16-rounded, back in fp32), normaliser
    statistics, env state (the curriculum of the real env), stage and theta*, the saved learning rate and an empty
    Adam state; ``resume=<slim file>`` continues the curve at the next iteration."""
    from alas.algos.checkpoint import slim_checkpoint

    staged = ("stages.iterations=[1,1,2]",) if model == "alas" else ()
    run(tmp_path / "a", f"model={model}", "max_iterations=2", *staged)
    ck, slim = tmp_path / "a" / "model_2.pt", tmp_path / "slim.pt"
    slim_checkpoint(ck, slim)
    full = load_checkpoint(ck)

    cfg = make_cfg(tmp_path / "b", f"model={model}", *staged)
    runner = alas.train.make_runner(cfg, alas.envs.make_env(cfg, 16, "cpu", 1), log_dir=None, device="cpu")
    runner.alg.learning_rate = 123.0  # not the saved rate
    runner.load(str(slim))
    assert runner.current_learning_iteration == 2 and runner.alg.optimizer.state_dict()["state"] == {}
    lr = full["optimizer_state_dict"]["param_groups"][0]["lr"]
    assert runner.alg.learning_rate == lr and runner.alg.optimizer.param_groups[0]["lr"] == lr
    params = set(full["parameter_keys"]["actor_state_dict"])
    for k, v in runner.alg.actor.state_dict().items():
        want = full["actor_state_dict"][k]
        assert v.dtype == want.dtype, k  # fp32 again
        assert torch.equal(v, want.half().float() if k in params else want), k
    assert_same(runner.env.state_dict(), full["env"]["state"])
    if model == "alas":
        assert runner.alg.stage == full["stages"]["stage"] == 2
        assert runner.alg.actor.normalizer.frozen == full["stages"]["normalizers_frozen"]
        for enc, ref in full["stages"]["reference"].items():
            assert_same(runner.alg.reference[enc], {n: t.half().float() for n, t in ref.items()})

    summary = run(tmp_path / "c", f"model={model}", "max_iterations=4", f"resume={slim}", *staged)
    assert summary["iteration"] == 4 and summary["start_iteration"] == 2 and summary["resumed_from"] == str(slim)
    assert scalars(tmp_path / "c")["Loss/value"] == [2, 3]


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


def test_named_run_continues_the_further_of_its_two_checkpoints(tmp_path):
    """``run=<name>`` starts fresh, then each chunk continues from whichever of the slim resume file and the run
    directory's newest checkpoint has the higher iteration (the full one on a tie), and every checkpoint refreshes
    the resume file."""
    from alas.algos.checkpoint import slim_checkpoint

    runs, resume = tmp_path / "runs" / "foo", tmp_path / "resume"
    named = ("run=foo", f"resume_dir={resume}", "save_interval=1")
    first = run(runs, *named, "max_iterations=3")
    slim = resume / "foo.pt"
    assert first["resumed_from"] is None and first["start_iteration"] == 0 and first["resume_file"] == str(slim)
    assert_slim_of(load_checkpoint(runs / "model_3.pt"), load_checkpoint(slim))

    (runs / "model_3.pt").unlink()  # the run directory is behind (a machine whose last checkpoint was lost)
    second = run(runs, *named, "max_iterations=4")
    assert second["resumed_from"] == str(slim) and second["start_iteration"] == 3 and second["iteration"] == 4
    assert load_checkpoint(slim)["iteration"] == 4

    slim_checkpoint(runs / "model_2.pt", slim)  # now the resume file is behind
    third = run(runs, *named, "max_iterations=5")
    assert third["resumed_from"] == str(runs / "model_4.pt") and third["start_iteration"] == 4
    assert load_checkpoint(slim)["iteration"] == 5

    fourth = run(runs, *named, "max_iterations=6")  # a tie at 5: the full checkpoint keeps Adam's moments
    assert fourth["resumed_from"] == str(runs / "model_5.pt")
    assert scalars(runs)["Loss/value"] == [0, 1, 2, 3, 4, 5]  # one curve across the chunks


def test_named_run_defaults_to_runs_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    summary = alas.train.train(
        compose_cfg(
            "task=follow", "model=mlp", "device=cpu", "num_envs=4", "log_interval=1000", "run=bar", "max_iterations=1"
        )
    )
    assert summary["checkpoint"] == os.path.join("runs", "bar", "model_1.pt")
    assert load_checkpoint(tmp_path / "data" / "resume" / "bar.pt")["iteration"] == 1


def test_named_run_refuses_another_config_and_bad_names(tmp_path):
    """A chunk's config must be the run's, except where, how long and how fast it trains (CHUNK_KEYS); the error
    names the file and each differing key with both values."""
    runs, resume = tmp_path / "runs" / "foo", tmp_path / "resume"
    named = ("run=foo", f"resume_dir={resume}")
    run(runs, *named, "max_iterations=1")
    with pytest.raises(
        CheckpointError,
        match=rf"run=foo: {runs / 'model_1.pt'} was trained with another config(.|\n)*"
        r"algo.clip_param: the run has 0.2, this command 0.3",
    ):
        run(runs, *named, "max_iterations=2", "algo.clip_param=0.3")
    with pytest.raises(CheckpointError, match=r"model.name: the run has 'mlp', this command 'alas'"):
        run(runs, *named, "model=alas")
    with pytest.raises(CheckpointError, match=r"task.skills.follow.tube: the run has 0.3, this command 0.4"):
        run(runs, *named, "max_iterations=2", "task.skills.follow.tube=0.4")
    # settings this Follow run never reads (another skill's reward, Carry's starts, the stage protocol) may differ
    summary = run(
        runs,
        *named,
        "max_iterations=2",
        "num_envs=8",
        "save_interval=7",
        "log_interval=3",  # chunk keys
        "init_from=never_read.pt",  # a continued run does not warm-start
        "task.skills.carry.weights.place=0.5",
        "task.reset.carry_phases.held=0.9",
        "task.subtask_time_s.climb=3.0",
        "stages.mutual_info=0.5",
    )
    assert summary["start_iteration"] == 1 and summary["iteration"] == 2
    with pytest.raises(ValueError, match=r"run='a/b': expected a plain name"):
        run(tmp_path / "x", "run=a/b")
    with pytest.raises(ValueError, match=r"run=foo and resume=.*pass one of the two"):
        run(runs, *named, f"resume={runs / 'model_2.pt'}")
    (resume / "foo.pt").write_bytes(b"ALASCKP1 not zlib")
    with pytest.raises(CheckpointError, match=rf"{resume / 'foo.pt'} is corrupt"):
        run(runs, *named, "max_iterations=3")


def test_resume_names_a_missing_file_or_another_model_before_building_the_env(tmp_path, monkeypatch):
    run(tmp_path / "ok", "max_iterations=1")
    monkeypatch.setattr(alas.envs, "make_env", lambda *a, **k: pytest.fail("the env was built"))
    missing = tmp_path / "nope.pt"
    with pytest.raises(CheckpointError, match=rf"cannot read checkpoint {missing}"):
        run(tmp_path / "r1", f"resume={missing}")
    with pytest.raises(
        CheckpointError,
        match=rf"resume={tmp_path / 'ok' / 'model_1.pt'}: a model=mlp checkpoint, "
        r"but this command trains model=alas",
    ):
        run(tmp_path / "r2", "model=alas", f"resume={tmp_path / 'ok' / 'model_1.pt'}")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGUSR1])
@pytest.mark.slow
def test_a_stop_signal_checkpoints_and_exits_0(tmp_path, sig):
    """SIGTERM / SIGUSR1 (a scheduler's notice before it stops the job) during training: the iteration finishes,
    the checkpoint and the named run's resume file are written, the export and summary too, and the exit code is
    0."""
    run_dir, resume = tmp_path / "runs" / "sig", tmp_path / "resume"
    cmd = [
        sys.executable,
        str(REPO / "tests" / "fake_train.py"),
        "task=follow",
        "model=mlp",
        "device=cpu",
        "num_envs=4",
        f"run_dir={run_dir}",
        "run=sig",
        f"resume_dir={resume}",
        "max_iterations=100000",
        "save_interval=100000",
        "log_interval=1",
    ]
    p = subprocess.Popen(
        cmd,
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"},
    )
    try:
        for line in p.stdout:  # the console table of iteration 0 is printed inside the training loop
            if "Learning iteration" in line:
                break
        p.send_signal(sig)
        out = p.communicate(timeout=120)[0]
    finally:
        p.kill()
    assert p.returncode == 0, out[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["stop_reason"] == sig.name and 1 <= summary["iteration"] < 100000
    ck = load_checkpoint(summary["checkpoint"])
    assert ck["iteration"] == summary["iteration"] and summary["checkpoint"].endswith(f"model_{ck['iteration']}.pt")
    assert load_checkpoint(resume / "sig.pt")["iteration"] == ck["iteration"]
    assert (run_dir / "policy_inference.pt").is_file()


@pytest.mark.slow
def test_a_stop_signal_during_set_up_stops_before_the_first_iteration(tmp_path):
    """A SIGTERM while the env is being built (minutes on a fresh GPU machine): no iteration, a checkpoint at the
    start iteration, exit code 0."""
    run_dir = tmp_path / "run"
    cmd = [
        sys.executable,
        str(REPO / "tests" / "fake_train.py"),
        "task=follow",
        "model=mlp",
        "device=cpu",
        "num_envs=4",
        f"run_dir={run_dir}",
        "run=early",
        f"resume_dir={tmp_path}",
        "max_iterations=5",
    ]
    p = subprocess.Popen(
        cmd,
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO), "ALAS_TEST_ENV_DELAY_S": "5"},
    )
    try:
        for line in p.stdout:
            if "run early: no" in line:  # resume_source ran: train() has its handler, the env is being built
                break
        p.send_signal(signal.SIGTERM)
        out = p.communicate(timeout=120)[0]
    finally:
        p.kill()
    assert p.returncode == 0, out[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["stop_reason"] == "SIGTERM" and summary["iteration"] == 0
    assert load_checkpoint(run_dir / "model_0.pt")["iteration"] == 0
    assert load_checkpoint(tmp_path / "early.pt")["iteration"] == 0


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
    """cfg/sim's schema restates alas.envs.sim.SimCfg's fields (make_env passes them on by name) with the same types;
    it adds the world and iteration counts that depend on the device and the HumanoidCfg fields of the drives."""
    import typing
    from typing import Optional

    from alas.config import SimConfig
    from alas.envs import HUMANOID_SIM_KEYS
    from alas.envs.humanoid import HumanoidCfg
    from alas.envs.sim import SimCfg

    own = {"num_envs", "device", "per_world_fields"}  # set by make_env / the task, not by cfg/sim
    sim_types = {f: t for f, t in typing.get_type_hints(SimCfg).items() if f not in own}
    sim_types |= {f: Optional[typing.get_type_hints(HumanoidCfg)[f]] for f in HUMANOID_SIM_KEYS}  # null: its own
    schema_types = typing.get_type_hints(SimConfig)
    assert set(schema_types) == set(sim_types) | {"num_envs_gpu", "num_envs_cpu", "iterations_cpu"}
    for f, t in sim_types.items():  # str | None and Optional[str] alike
        assert (typing.get_args(t) or t) == (typing.get_args(schema_types[f]) or schema_types[f]), f


@pytest.mark.parametrize(
    "override, message",
    [
        ("bogus_key=1", "Key 'bogus_key' not in 'TrainConfig'"),
        ("num_envs=abc", "Value 'abc' of type 'str' could not be converted to Integer"),
        ("algo.learning_rat=1", "Key 'learning_rat' not in 'PpoConfig'"),
        ("sim.iterations=oops", "Value 'oops' of type 'str' could not be converted to Integer"),
        ("sim.iteration=5", "Key 'iteration' not in 'SimConfig'"),
        ("task.skills.follow.tube=wide", "Value 'wide' of type 'str' could not be converted to Float"),
        ("model.hidden_dims=abc", "str is not a ListConfig, list or tuple"),
        ("model=alas model.hidden_dims=[64]", "Key 'hidden_dims' not in 'AlasModelConfig'"),
        ("scene=front3d scene.max_climb_height=high", "Value 'high' of type 'str' could not be converted to Float"),
    ],
)
@pytest.mark.slow
def test_cli_rejects_unknown_keys_and_wrong_types(tmp_path, override, message):
    p = subprocess.run(
        [sys.executable, "-m", "alas.train", "--config-dir", str(), *override.split()],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    assert p.returncode != 0
    assert message in p.stderr
    assert not any(tmp_path.iterdir())  # nothing written, no outputs/ folder


def test_logger_episode_windows_match_rsl_rl(tmp_path):
    """The sync-free ring holds the same last-100 finished-episode returns and lengths as rsl_rl's deques."""
    from rsl_rl.utils.logger import Logger

    from alas.algos.logger import RunLogger

    n, steps = 16, 120
    kw = dict(
        cfg={"num_steps_per_env": 1, "algorithm": {}},
        env_cfg={},
        num_envs=n,
        is_distributed=False,
        gpu_world_size=1,
        gpu_global_rank=0,
        device="cpu",
    )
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
