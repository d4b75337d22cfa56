"""tools/gpu_skills.sh (and the tools/gpu_job.sh it runs per task) on CPU: the files it promises come back within the
device tool's limits, and a second call resumes each task from its carried checkpoint."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

from alas.algos.checkpoint import load_checkpoint

REPO = Path(__file__).resolve().parents[1]
TINY = ["model=mlp", "device=cpu", "num_envs=2", "task.layout.pool_size=16"]


def _call(root: Path, out: Path, tasks: str, *overrides: str, left: dict | None = None, env: dict | None = None) -> str:
    """One 'device call' in ``root`` (a stand-in for the device's repository copy) with ``$OUT`` = ``out``; ``left``:
    files (name -> text) that the call's earlier commands left in ``$OUT/info``; ``env``: more environment."""
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    for name, text in (left or {}).items():
        (out / "info").mkdir(exist_ok=True)
        (out / "info" / name).write_text(text)
    env = {**os.environ, "OUT": str(out), "PYTHON": sys.executable, "ALAS_TASKS": tasks, "ALAS_JOB_BUDGET_S": "300",
           **(env or {})}
    r = subprocess.run(["bash", "tools/gpu_skills.sh", *TINY, *overrides], cwd=root, env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r.stdout


@pytest.mark.slow
def test_gpu_skills_returns_checkpoints_and_resumes(tmp_path):
    root = tmp_path / "repo"
    root.mkdir()
    for name in ("alas", "cfg", "tools", "data"):
        (root / name).symlink_to(REPO / name)
    out = tmp_path / "out"

    # a LABEL:TASK entry trains its task in its own run with its own overrides (ALAS_ARGS_<label>)
    log = _call(root, out, "sit climb_b:climb", "max_iterations=1", env={"ALAS_ARGS_climb_b": "algo.entropy_coef=0.01"})
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert {"sit/resume.pt", "sit/events.tgz", "climb_b/resume.pt", "climb_b/events.tgz", "info.tgz"} <= set(files)
    assert len(files) <= 8 and all((out / f).stat().st_size <= 16 * 2**20 for f in files)  # the device tool's limits
    assert "=== sit" in log and "=== climb_b (task climb)" in log and "gpu_skills: rc=0" in log
    for label, task, own_args in (("sit", "sit", False), ("climb_b", "climb", True)):
        ck = load_checkpoint(out / label / "resume.pt")
        assert ck["iteration"] == 1 and ck["config"]["task"]["name"] == task
        assert (ck["config"]["algo"]["entropy_coef"] == 0.01) == own_args  # the default is 0

    # the next call carries sit's checkpoint as .gpu/resume_sit.pt and continues it to 2 iterations
    (root / ".gpu").mkdir()
    shutil.copy(out / "sit" / "resume.pt", root / ".gpu" / "resume_sit.pt")
    shutil.rmtree(root / "runs")  # a fresh device machine: only carried files are there
    _call(root, out, "sit", "max_iterations=2", left={"bench_env.json": "{}"})
    assert load_checkpoint(out / "sit" / "resume.pt")["iteration"] == 2
    with tarfile.open(out / "info.tgz") as tar:  # what the caller left in $OUT/info comes back inside info.tgz
        assert {"info/bench_env.json", "info_sit.tgz"} <= set(tar.getnames())
    assert not (out / "info").exists()
    # this call's events start at iteration 1: it continued the carried run rather than starting over
    ev = tmp_path / "events"
    ev.mkdir()
    subprocess.run(["tar", "-xzf", str(out / "sit" / "events.tgz"), "-C", str(ev)], check=True)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(ev), size_guidance={"scalars": 0})
    acc.Reload()
    steps = {e.step for tag in acc.Tags()["scalars"] for e in acc.Scalars(tag)}
    assert steps == {1}, steps


@pytest.mark.slow
def test_gpu_job_killed_mid_training_leaves_a_checkpoint(tmp_path):
    """The device kills a command at its limit (or when the session's device time runs out) and returns what is in
    ``$OUT``: while training runs, ``$OUT/resume.pt`` must already hold a whole checkpoint, not only after training."""
    import signal
    import time

    root = tmp_path / "repo"
    root.mkdir()
    for name in ("alas", "cfg", "tools", "data"):
        (root / name).symlink_to(REPO / name)
    out = tmp_path / "out"
    out.mkdir()
    env = {**os.environ, "OUT": str(out), "PYTHON": sys.executable, "ALAS_JOB_BUDGET_S": "600", "ALAS_SNAPSHOT_S": "1"}
    p = subprocess.Popen(["bash", "tools/gpu_job.sh", "task=follow", *TINY, "max_iterations=500", "save_interval=1"],
                         cwd=root, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True)
    try:
        deadline = time.time() + 400
        while time.time() < deadline and p.poll() is None:
            if (out / "resume.pt").exists() and load_checkpoint(out / "resume.pt")["iteration"] >= 2:
                break
            time.sleep(1)
        assert p.poll() is None, "the job ended before it was killed"
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    ck = load_checkpoint(out / "resume.pt")  # whole and loadable after the kill
    assert ck["iteration"] >= 2 and ck["config"]["task"]["name"] == "follow"
    assert not (out / "events.tgz").exists()  # it was killed mid-training: the end-of-job files never came
