"""End to end on the real env (CPU, 2 worlds): train 1 iteration, evaluate it, record and render a rollout."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import alas.config
import alas.train


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.set_num_threads(1)
    run = tmp_path_factory.mktemp("run")
    cfg = alas.config.compose_config(
        [
            "task=follow",
            "model=mlp",
            "device=cpu",
            "num_envs=2",
            f"run_dir={run}",
            "log_interval=1000",
            "max_iterations=1",
            "task.layout.pool_size=16",
            "algo.num_steps_per_env=8",
        ]
    )
    alas.train.train(cfg)
    return run / "model_1.pt"


def _run(args, cwd):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    p = subprocess.run([sys.executable, "-m", *args], cwd=cwd, capture_output=True, text=True, timeout=600, env=env)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return p


@pytest.mark.slow
def test_eval_of_a_fresh_policy_writes_every_output(checkpoint, tmp_path):
    out = tmp_path / "res"
    _run(
        [
            "alas.eval",
            f"methods={{MLP:[{checkpoint}]}}",
            "tasks=[follow,sit]",
            "trials_per_seed=2",
            "num_envs=2",
            f"out_dir={out}",
            "+env_overrides={task:{layout:{pool_size:16}}}",
            "device=cpu",
        ],
        tmp_path,
    )
    for name in (
        "episodes.jsonl",
        "cells.csv",
        "table1.md",
        "table1.tex",
        "table2.md",
        "summary.md",
        "success_bars.png",
    ):
        assert (out / name).is_file(), name
    recs = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert sorted((r["task"], r["trial"]) for r in recs) == [("follow", 0), ("follow", 1), ("sit", 0), ("sit", 1)]
    for r in recs:
        assert r["method"] == "MLP" and len(r["outcome"]) == 1 and 0 < r["total_time_s"] <= 12.0 + 1e-6


@pytest.mark.slow
def test_play_records_and_renders_a_real_rollout(checkpoint, tmp_path):
    video = tmp_path / "lh1.mp4"
    p = _run(
        [
            "alas.play",
            f"checkpoint={checkpoint}",
            "task=lh1",
            "num_frames=3",
            f"out={video}",
            "width=160",
            "height=120",
        ],
        tmp_path,
    )
    if "no GL backend" in p.stdout + p.stderr:
        pytest.skip("no offscreen GL backend (install libosmesa6)")
    assert video.is_file() and video.stat().st_size > 0
    rec = video.with_suffix(".npz")
    assert rec.is_file() and video.with_suffix(".xml").is_file()


@pytest.mark.parametrize("model", ["mlp", "alas", "tokenhsi"])
@pytest.mark.slow
def test_default_checkpoints_and_exports_stay_small(model, tmp_path):
    """Real observation shapes: full checkpoints (written every save_interval) <= 16 MiB, exports (committed) <= 2 MiB.
    ALAS saves one checkpoint per stage: stage 3's also holds the stage-1 reference weights."""
    stages = (
        ["max_iterations=3", "stages.iterations=[1,1,1]", "save_interval=1"]
        if model == "alas"
        else ["max_iterations=1"]
    )
    cfg = alas.config.compose_config(
        [
            "task=follow",
            f"model={model}",
            "device=cpu",
            "num_envs=2",
            f"run_dir={tmp_path}",
            "log_interval=1000",
            "task.layout.pool_size=16",
            "algo.num_steps_per_env=4",
            *stages,
        ]
    )
    alas.train.train(cfg)
    checkpoints = sorted(tmp_path.glob("model_*.pt"))
    assert len(checkpoints) == (3 if model == "alas" else 1)
    for ckpt in checkpoints:
        assert ckpt.stat().st_size <= 16 * 2**20, f"{ckpt.name}: {ckpt.stat().st_size} bytes"
    assert (tmp_path / "policy_inference.pt").stat().st_size <= 2 * 2**20


COMMITTED = sorted(Path(__file__).resolve().parents[1].glob("data/checkpoints/*/policy_inference.pt"))


@pytest.mark.parametrize("export", COMMITTED, ids=lambda p: p.parent.name)
def test_committed_exports_load_and_act(export):
    """Every committed policy (data/checkpoints/<name>/): an export <= 2 MiB with its config.yaml and PROVENANCE.md
    beside it, whose model is the config's and which maps observations of its recorded shapes to finite actions."""
    import yaml
    from tensordict import TensorDict

    from alas.algos.export import load_inference

    assert export.stat().st_size <= 2 * 1024 * 1024, f"{export}: {export.stat().st_size} bytes"
    assert (export.parent / "PROVENANCE.md").is_file() and (export.parent / "config.yaml").is_file()
    blob = torch.load(export, map_location="cpu", weights_only=False)
    c = blob["constructor"]
    cfg = yaml.safe_load((export.parent / "config.yaml").read_text())
    assert c["output_dim"] == 69
    assert cfg["model"]["name"] in {"mlp", "alas", "tokenhsi", "alas_a1", "alas_a2", "alas_a3"}
    actor = load_inference(export)
    obs = TensorDict({k: torch.randn(3, *s) for k, s in c["obs_shapes"].items()}, batch_size=[3])
    with torch.no_grad():
        act = actor(obs)
    assert act.shape == (3, 69) and torch.isfinite(act).all()
