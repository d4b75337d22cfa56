"""tools/train_chunk.py: runs side by side with their own overrides, the resume files it leaves in the output folder
(also when killed mid-training), continuing from them on a fresh machine, stop signals, the evaluation command.

Most runs train the fake env (``--train-cmd "python tests/fake_train.py"``); one slow test uses ``alas.train``."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from alas.algos.checkpoint import load_checkpoint

REPO = Path(__file__).resolve().parents[1]
FAKE = ["model=mlp", "device=cpu", "num_envs=4", "log_interval=1000"]
REAL = ["model=mlp", "device=cpu", "num_envs=2", "task.layout.pool_size=16", "log_interval=1000"]


def tool(root: Path, out: Path, *args: str, fake: bool = True) -> list[str]:
    """The tool's command line, run in ``root`` (the runs go to ``root/runs``)."""
    train = [f"--train-cmd={shlex.quote(sys.executable)} {REPO / 'tests' / 'fake_train.py'}"] if fake else []
    return [
        sys.executable,
        str(REPO / "tools" / "train_chunk.py"),
        str(out),
        "--runs-dir",
        str(root / "runs"),
        *train,
        *args,
    ]


def call(root: Path, out: Path, *args: str, fake: bool = True) -> str:
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    r = subprocess.run(
        tool(root, out, *args, fake=fake), cwd=root, env=env, capture_output=True, text=True, timeout=600
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r.stdout


def steps(folder: Path) -> list[int]:
    """The iterations logged in ``folder``'s TensorBoard events (``Loss/value``)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(folder), size_guidance={"scalars": 0})
    acc.Reload()
    return [e.step for e in acc.Scalars("Loss/value")]


@pytest.mark.slow
def test_runs_side_by_side_with_their_own_overrides_and_continue_on_a_fresh_machine(tmp_path):
    out = tmp_path / "out"
    log = call(
        tmp_path,
        out,
        "--run",
        "sit",
        "--run",
        "climb_b:climb",
        "--args",
        "climb_b=algo.clip_param=0.3 seed=4",
        *FAKE,
        "max_iterations=1",
    )
    assert "sit (task sit): iteration 1/1 (iterations)" in log and "climb_b (task climb): iteration 1/1" in log
    for label, task, own in (("sit", "sit", False), ("climb_b", "climb", True)):
        ck = load_checkpoint(out / f"{label}.pt")
        assert "optimizer_state_dict" not in ck  # the slim resume file
        assert ck["iteration"] == 1 and ck["config"]["task"]["name"] == task and ck["config"]["run"] == label
        assert (ck["config"]["algo"]["clip_param"] == 0.3) == own and (ck["config"]["seed"] == 4) == own
        for name in ("train.log", "config.yaml", "summary.json", "policy_inference.pt"):
            assert (out / label / name).is_file(), (label, name)
        assert steps(out / label) == [0]

    import shutil

    shutil.rmtree(tmp_path / "runs")  # a fresh machine: only the output folder is left
    call(tmp_path, out, "--run", "sit", *FAKE, "max_iterations=2")
    summary = json.loads((out / "sit" / "summary.json").read_text())
    assert summary["resumed_from"] == str(out / "sit.pt") and summary["start_iteration"] == 1
    assert load_checkpoint(out / "sit.pt")["iteration"] == 2
    assert steps(tmp_path / "runs" / "sit") == [1]  # this chunk continued the run rather than starting over
    assert steps(out / "sit") == [0, 1]  # both chunks' events, one curve


def _popen(root: Path, out: Path, *args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(
        tool(root, out, *args),
        cwd=root,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )


def _wait_for(path: Path, iteration: int, p: subprocess.Popen, timeout_s: float = 300) -> None:
    deadline = time.time() + timeout_s
    while time.time() < deadline and p.poll() is None:
        if path.exists() and load_checkpoint(path)["iteration"] >= iteration:
            return
        time.sleep(0.2)
    raise AssertionError(f"{path} did not reach iteration {iteration}; tool exit {p.poll()}")


@pytest.mark.slow
def test_killed_mid_training_leaves_the_newest_checkpoint(tmp_path):
    """A job killed at its limit (SIGKILL to the whole process group, no warning) still leaves a whole, loadable
    resume file in the output folder, written by the last checkpoint before the kill."""
    out = tmp_path / "out"
    p = _popen(tmp_path, out, "--run", "follow", *FAKE, "max_iterations=100000", "save_interval=1")
    try:
        _wait_for(out / "follow.pt", 2, p)
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    ck = load_checkpoint(out / "follow.pt")
    assert ck["iteration"] >= 2 and ck["config"]["task"]["name"] == "follow"
    assert not (out / "follow" / "summary.json").exists()  # killed mid-training: the end-of-chunk copies never came


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGUSR1])
@pytest.mark.slow
def test_a_stop_signal_reaches_every_run_which_checkpoints(tmp_path, sig):
    """The tool passes SIGTERM / SIGUSR1 on; each run checkpoints after its iteration, the outputs are copied, no
    evaluation starts, and the exit status is 0."""
    out = tmp_path / "out"
    p = _popen(
        tmp_path,
        out,
        "--run",
        "follow",
        "--run",
        "b:follow",
        "--eval-trials",
        "3",
        *FAKE,
        "max_iterations=100000",
        "save_interval=2",
    )
    try:
        _wait_for(out / "follow.pt", 2, p)
        _wait_for(out / "b.pt", 2, p)
        p.send_signal(sig)  # the tool only, not its process group
        log = p.communicate(timeout=120)[0]
    finally:
        with contextlib.suppress(ProcessLookupError):  # whatever is left of it after a failure
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 0, log[-3000:]
    for label in ("follow", "b"):
        summary = json.loads((out / label / "summary.json").read_text())
        assert summary["stop_reason"] == sig.name
        assert load_checkpoint(out / f"{label}.pt")["iteration"] == summary["iteration"] >= 2
        assert not (out / label / "eval").exists()
    assert f"{sig.name}: passed on to every run" in log


@pytest.mark.slow
def test_the_evaluation_gets_the_final_checkpoint_of_each_run(tmp_path):
    """``--eval-trials N`` calls the evaluation command with the run's model, final checkpoint and task, N trials
    in N worlds, and ``OUT/<label>/eval`` (a stand-in command records its arguments)."""
    recorder = tmp_path / "record_eval.py"
    recorder.write_text(
        "import json, sys\n"
        "out = next(a.split('=', 1)[1] for a in sys.argv[1:] if a.startswith('out_dir='))\n"
        "import pathlib; pathlib.Path(out).mkdir(parents=True)\n"
        "pathlib.Path(out, 'args.json').write_text(json.dumps(sys.argv[1:]))\n"
    )
    out = tmp_path / "out"
    call(
        tmp_path,
        out,
        "--run",
        "carry",
        "--eval-trials",
        "3",
        f"--eval-cmd={sys.executable} {recorder}",
        *FAKE,
        "max_iterations=1",
    )
    args = json.loads((out / "carry" / "eval" / "args.json").read_text())
    ck = json.loads((out / "carry" / "summary.json").read_text())["checkpoint"]
    assert ck == str(tmp_path / "runs" / "carry" / "model_1.pt")
    assert args == [
        f"methods={{mlp:[{ck}]}}",
        "tasks=[carry]",
        "trials_per_seed=3",
        "num_envs=3",
        f"out_dir={out / 'carry' / 'eval'}",
    ]


def _sleeper(tmp_path: Path) -> str:
    """An evaluation command that marks its start (``eval_started``) and sleeps a minute."""
    script = tmp_path / "sleep_eval.py"
    script.write_text(
        f"import pathlib, time\npathlib.Path({str(tmp_path / 'eval_started')!r}).touch()\ntime.sleep(60)\n"
    )
    return f"--eval-cmd={sys.executable} {script}"


@pytest.mark.slow
def test_a_stop_signal_during_the_evaluation_ends_it(tmp_path):
    p = _popen(
        tmp_path,
        tmp_path / "out",
        "--run",
        "follow",
        "--eval-trials",
        "2",
        _sleeper(tmp_path),
        *FAKE,
        "max_iterations=1",
    )
    try:
        deadline = time.time() + 120
        while not (tmp_path / "eval_started").exists() and time.time() < deadline and p.poll() is None:
            time.sleep(0.2)
        started = time.time()
        p.send_signal(signal.SIGTERM)
        log = p.communicate(timeout=30)[0]
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 0 and time.time() - started < 30, log[-3000:]
    assert "follow: evaluation ended by SIGTERM" in log


@pytest.mark.slow
def test_an_evaluation_past_the_budget_is_stopped_and_named(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    r = subprocess.run(
        tool(
            tmp_path,
            tmp_path / "out",
            "--run",
            "follow",
            "--budget-s",
            "15",
            "--reserve-s",
            "5",
            "--eval-trials",
            "2",
            _sleeper(tmp_path),
            *FAKE,
            "max_iterations=1",
        ),
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 1 and "FAILED follow: evaluation past the budget" in r.stderr, r.stdout + r.stderr
    assert (tmp_path / "eval_started").exists() and (tmp_path / "out" / "follow" / "summary.json").is_file()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--run", "a/b:follow"], r"--run 'a/b:follow': expected TASK or LABEL:TASK"),
        (["--run", "follow", "--run", "follow"], r"label 'follow' appears twice"),
        (
            ["--run", "follow", "--args", "sit=seed=1"],
            r"--args 'sit=seed=1': expected LABEL=OVERRIDES with LABEL one of",
        ),
        (["--run", "follow", "task=sit"], r"task=sit: set per run by this tool"),
        (["--run", "follow", "--args", "follow=run_dir=x"], r"run_dir=x: set per run by this tool"),
        (["--run", "follow", "--budget-s", "100", "time_limit_s=5"], r"time_limit_s=5: set per run by this tool"),
        (["--run", "follow", "--budget-s", "20"], r"--budget-s 20 leaves no training time after --reserve-s 30"),
    ],
)
def test_bad_arguments_fail_before_anything_starts(tmp_path, args, message):
    r = subprocess.run(
        [sys.executable, str(REPO / "tools" / "train_chunk.py"), str(tmp_path / "out"), *args],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode != 0 and re.search(message, r.stderr), r.stderr
    assert not any(tmp_path.iterdir())  # nothing written, nothing started


@pytest.mark.slow
def test_a_chunk_of_the_real_env_continues_in_the_next(tmp_path):
    """``python -m alas.train`` on the real env: a chunk leaves its resume file and the next, on a fresh machine,
    continues it."""
    out = tmp_path / "out"
    call(tmp_path, out, "--run", "sit", "--budget-s", "500", *REAL, "max_iterations=1", fake=False)
    assert load_checkpoint(out / "sit.pt")["iteration"] == 1
    import shutil

    shutil.rmtree(tmp_path / "runs")
    call(tmp_path, out, "--run", "sit", *REAL, "max_iterations=2", fake=False)
    assert load_checkpoint(out / "sit.pt")["iteration"] == 2
    assert json.loads((out / "sit" / "summary.json").read_text())["start_iteration"] == 1
