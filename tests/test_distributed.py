"""Distributed training (2 CPU ranks over gloo via torchrun) and the seed launcher, with the fake env.

Runs go through ``tests/fake_train.py`` in subprocesses (torchrun needs its own processes); each rank dumps
digests of its state after every update (``ALAS_TEST_DUMP``) for the cross-rank comparisons.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import torch.distributed

from alas.algos.checkpoint import load_checkpoint
from alas.algos.runner import distributed_backend

REPO = Path(__file__).resolve().parents[1]
LAUNCHER = REPO / "tests" / "fake_train.py"
SHARED = (
    "weights",
    "normalizer_counts",
    "optimizer_groups",
    "adam",
    "learning_rate",
    "stage",
    "reference",
    "ema",
    "normalizers_frozen",
)
"""Snapshot fields (tests/fake_train.py) that must be equal on every rank."""

pytestmark = pytest.mark.skipif(
    not (torch.distributed.is_available() and torch.distributed.is_gloo_available()),
    reason="torch.distributed with the gloo backend is not available in this torch build",
)


def overrides(*extra: str) -> list[str]:
    return ["task=follow", "device=cpu", "num_envs=8", "log_interval=1000", *extra]


def train(cwd: Path, dump: Path, args: list[str], nproc: int = 1) -> None:
    """``tests/fake_train.py args`` in ``cwd``: plain python for 1 rank, torchrun (``--standalone``) for more."""
    launch = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={nproc}"]
    cmd = [*(launch if nproc > 1 else [sys.executable]), str(LAUNCHER), *args]
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "ALAS_TEST_DUMP": str(dump)}
    p = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=110)
    assert p.returncode == 0, f"{shlex.join(cmd)} failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"


def records(dump: Path, nproc: int) -> list[list[dict]]:
    """Per rank, the snapshot after each update."""
    return [json.loads((dump / f"rank_{r}.json").read_text()) for r in range(nproc)]


def assert_ranks_agree(ranks: list[list[dict]], updates: int) -> None:
    """Same shared state after every update on every rank; different rollouts (own seed, own worlds)."""
    assert all(len(r) == updates for r in ranks), [len(r) for r in ranks]
    for it, (r0, r1) in enumerate(zip(*ranks)):
        for key in SHARED:
            assert r0.get(key) == r1.get(key), f"update {it}: ranks differ in {key}"
        for key in ("rollout", "first_obs"):  # after a resume too: rank 1 does not restore rank 0's worlds
            assert r0[key] != r1[key], f"update {it}: both ranks simulated the same worlds ({key})"
    for before, after in zip(ranks[0], ranks[0][1:]):  # each update pools the statistics of both ranks' samples
        for key, count in after["normalizer_counts"].items():
            assert (count - before["normalizer_counts"][key]) % (2 * after["samples_per_update"]) == 0, key


def test_backend_follows_the_device():
    assert distributed_backend("cpu", 1) == "gloo"
    assert distributed_backend("cuda:1", 1) == "nccl"
    with pytest.raises(ValueError, match="local rank '1'"):
        distributed_backend("cuda:0", 1)


@pytest.mark.slow
def test_two_ranks_stay_identical_write_once_and_resume_on_one(tmp_path):
    run = tmp_path / "run"
    train(
        tmp_path,
        tmp_path / "dump2",
        overrides("model=mlp", f"run_dir={run}", "max_iterations=3", "save_interval=2"),
        nproc=2,
    )
    ranks = records(tmp_path / "dump2", 2)
    assert_ranks_agree(ranks, updates=3)
    assert ranks[0][0]["normalizer_counts"]["actor.obs_normalizer.count"] == 2 * ranks[0][0]["samples_per_update"]

    assert sorted(p.name for p in tmp_path.iterdir()) == ["dump2", "run"]  # nothing else, e.g. no outputs/
    assert len(list(run.glob("events.out.tfevents.*"))) == 1
    assert sorted(p.name for p in run.glob("model_*.pt")) == ["model_2.pt", "model_3.pt"]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["iteration"] == 3 and summary["env_steps"] == 3 * 2 * ranks[0][0]["samples_per_update"]

    resumed = tmp_path / "resumed"
    train(
        tmp_path,
        tmp_path / "dump1",
        overrides("model=mlp", f"run_dir={resumed}", "max_iterations=5", f"resume={run / 'model_3.pt'}"),
    )
    one = records(tmp_path / "dump1", 1)[0]
    assert len(one) == 2  # iterations 3 and 4
    assert json.loads((resumed / "summary.json").read_text())["iteration"] == 5
    assert load_checkpoint(resumed / "model_5.pt")["iteration"] == 5


@pytest.mark.slow
def test_staged_ranks_identical_across_stage_switches(tmp_path):
    """Offline stage-1 pre-training (own Adam) and the EMA target: the paths with state outside PPO's optimizer."""
    run = tmp_path / "run"
    staged = (
        "model=alas",
        "stages.iterations=[1,1,1]",
        "stages.pretrain.data=offline",
        "stages.pretrain.target=ema",
        "stages.pretrain.offline_epochs=2",
    )
    train(tmp_path, tmp_path / "dump1", overrides(*staged, f"run_dir={run}", "max_iterations=1"))
    train(tmp_path, tmp_path / "dump2", overrides(*staged, f"run_dir={run}", f"resume={run / 'model_1.pt'}"), nproc=2)
    ranks = records(tmp_path / "dump2", 2)
    assert_ranks_agree(ranks, updates=2)
    assert [r["stage"] for r in ranks[0]] == [2, 3]
    assert [len(r["optimizer_groups"]) for r in ranks[0]] == [1, 2]  # encoders out in stage 2, back in stage 3
    assert all(r["normalizers_frozen"] and r["reference"] for r in ranks[0])

    fresh = tmp_path / "fresh"
    train(tmp_path, tmp_path / "dump3", overrides(*staged, f"run_dir={fresh}"), nproc=2)
    ranks = records(tmp_path / "dump3", 2)
    assert_ranks_agree(ranks, updates=3)  # includes the offline pre-training after update 0
    assert [r["stage"] for r in ranks[0]] == [1, 2, 3]
    assert load_checkpoint(fresh / "model_3.pt")["stages"]["stage"] == 3


@pytest.mark.slow
def test_launch_seeds_collects_summaries_and_names_failures(tmp_path):
    train_cmd = f"{shlex.quote(sys.executable)} {shlex.quote(str(LAUNCHER))}"
    cmd = [
        sys.executable,
        str(REPO / "tools" / "launch_seeds.py"),
        "--name",
        "demo",
        "--seeds",
        "0",
        "1",
        "--train-cmd",
        train_cmd,
        *overrides("model=mlp", "max_iterations=1"),
    ]
    env = {**os.environ, "PYTHONPATH": str(REPO), "CUDA_VISIBLE_DEVICES": ""}
    p = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=110)
    assert p.returncode == 0, p.stdout + p.stderr
    report = json.loads((tmp_path / "runs" / "demo" / "seeds.json").read_text())
    assert [(r["seed"], r["status"], r["iteration"]) for r in report["seeds"]] == [(0, "ok", 1), (1, "ok", 1)]
    assert "methods={demo:[runs/demo/seed_0/model_1.pt,runs/demo/seed_1/model_1.pt]}" in p.stdout
    assert load_checkpoint(tmp_path / "runs" / "demo" / "seed_1" / "model_1.pt")["config"]["seed"] == 1

    failing = f"{shlex.quote(sys.executable)} -c \"import sys; sys.exit(int('seed=1' in sys.argv))\""
    cmd[cmd.index("--train-cmd") + 1] = failing
    p = subprocess.run([*cmd[:3], "fails", *cmd[4:]], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 1
    assert "seed 0 (exit 0" in p.stderr and "seed 1 (exit 1" in p.stderr  # seed 0 wrote no summary.json
