"""Train one or several named runs for one wall-clock chunk; everything needed to continue lands in an output folder.

    python tools/train_chunk.py OUT --run follow --budget-s 3600 model=mlp
    python tools/train_chunk.py OUT --run carry --run climb --run climb_ent:climb \
        --args "climb_ent=algo.entropy_coef=0.01" --budget-s 3000 --eval-trials 100 model=mlp train_budget_s=900

Each ``--run`` is a task name or ``LABEL:TASK`` (a second run of one task, e.g. an A/B); run ``L`` trains

    python -m alas.train <overrides> <--args of L> task=TASK run=L resume_dir=OUT run_dir=RUNS_DIR/L time_limit_s=..

in the background, every run at once (on one GPU they share it, so their training clocks count wall time on a
shared card). Each run continues from the further of ``OUT/L.pt`` and ``RUNS_DIR/L``'s newest checkpoint, or
starts; every checkpoint (``save_interval``) refreshes ``OUT/L.pt`` atomically, so a chunk killed at its limit
still leaves it, at most one checkpoint interval old. The same command, requeued, continues every run until done.

Outputs in OUT:
    L.pt                the slim resume file of run L (fp16 weights, no Adam moments; ``resume=`` takes it too)
    L/train.log         its console output
    L/config.yaml, L/summary.json, L/policy_inference.pt, L/events.out.tfevents.*
                        copied from the run directory when training ends (``tensorboard --logdir OUT`` shows every
                        run, each chunk continuing its curve)
    L/eval/, L/eval.log with ``--eval-trials N``: ``python -m alas.eval`` of the final checkpoint on N held-out
                        trials of the task (not after a stop signal: a scheduler's grace time is short)

``--budget-s S``: training stops (checkpoint, exit 0) ``S`` seconds after this tool started less ``--reserve-s``
(default 30, 120 with ``--eval-trials``) kept for the end. SIGTERM and SIGUSR1 are passed on to every run, which
checkpoints after its current iteration; the outputs are copied and the exit status is 0. Exit status 1, naming
the runs, if a run or an evaluation failed.

A run is done when its ``summary.json`` gives ``stop_reason`` ``iterations`` or ``train_budget``; after
``time_limit`` or a signal's name, run the same command again (tools/README.md: a Slurm batch script that requeues
itself). Chunks of different runs can also run side by side as separate processes of this tool, with different OUT
folders or labels.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

LABEL = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")  # alas.train's run names: it names OUT/<label>.pt
PER_RUN_KEYS = ("task", "run", "run_dir", "resume", "resume_dir")
"""Overrides this tool sets for each run; giving them is an error."""


@dataclass
class Run:
    """One named run of the chunk: its label, task, own overrides, run directory and training process."""

    label: str
    task: str
    overrides: list[str] = field(default_factory=list)
    run_dir: Path | None = None
    proc: subprocess.Popen | None = None
    eval_proc: subprocess.Popen | None = None
    returncode: int | None = None
    summary: dict = field(default_factory=dict)
    failed: list[str] = field(default_factory=list)


def _key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def parse_runs(entries: list[str], args: list[str]) -> list[Run]:
    """The runs of ``--run`` entries (``TASK`` or ``LABEL:TASK``) with the ``--args LABEL=OVERRIDES`` of each."""
    runs: dict[str, Run] = {}
    for entry in entries:
        label, _, task = entry.rpartition(":")
        label = label or task
        if not LABEL.fullmatch(label) or not task:
            raise SystemExit(
                f"--run {entry!r}: expected TASK or LABEL:TASK, the label of letters, digits, '.', '_', '-'"
            )
        if label in runs:
            raise SystemExit(f"--run {entry!r}: label {label!r} appears twice")
        runs[label] = Run(label, task)
    for arg in args:
        label, sep, overrides = arg.partition("=")
        if not sep or label not in runs:
            raise SystemExit(f"--args {arg!r}: expected LABEL=OVERRIDES with LABEL one of {', '.join(runs)}")
        runs[label].overrides += shlex.split(overrides)
    return list(runs.values())


def check_overrides(overrides: list[str], budget: bool) -> None:
    """Refuse the overrides this tool sets itself."""
    own = [o for o in overrides if _key(o) in PER_RUN_KEYS + (("time_limit_s",) if budget else ())]
    if own:
        raise SystemExit(
            f"{' '.join(own)}: set per run by this tool (--run, OUT, --runs-dir, --budget-s); leave them out"
        )


def train_command(
    train_cmd: list[str], run: Run, shared: list[str], out: Path, time_limit_s: float | None
) -> list[str]:
    """Run ``run``'s training command line: the shared overrides, its own, then the ones this tool sets."""
    tool = [f"task={run.task}", f"run={run.label}", f"resume_dir={out}", f"run_dir={run.run_dir}"]
    if time_limit_s is not None:
        tool.append(f"time_limit_s={time_limit_s:.0f}")
    return [*train_cmd, *shared, *run.overrides, *tool]


def copy_atomic(src: Path, dst: Path) -> None:
    """``dst`` := a copy of ``src``, written beside it and renamed, so a reader never sees half of it."""
    tmp = dst.with_name(f".{dst.name}.part")
    shutil.copy2(src, tmp)
    os.replace(tmp, dst)


def collect(run: Run, out: Path) -> None:
    """Copy the run directory's config, summary, export and TensorBoard events into ``OUT/<label>/``."""
    dst = out / run.label
    names = ["config.yaml", "summary.json", "policy_inference.pt"]
    names += sorted(p.name for p in run.run_dir.glob("events.out.tfevents.*"))
    for name in names:
        if (run.run_dir / name).is_file():
            copy_atomic(run.run_dir / name, dst / name)
    path = run.run_dir / "summary.json"
    run.summary = json.loads(path.read_text()) if path.is_file() else {}


def evaluate(
    eval_cmd: list[str], run: Run, out: Path, trials: int, timeout_s: float | None, signalled: list[str]
) -> None:
    """``python -m alas.eval`` of the run's final checkpoint on ``trials`` held-out trials of its task (ended
    early by a stop signal, which ``signalled`` then names)."""
    checkpoint = run.summary.get("checkpoint")
    if not checkpoint:
        run.failed.append("no checkpoint to evaluate")
        return
    from omegaconf import OmegaConf

    model = OmegaConf.load(run.run_dir / "config.yaml").model.name
    cmd = [
        *eval_cmd,
        f"methods={{{model}:[{checkpoint}]}}",
        f"tasks=[{run.task}]",
        f"trials_per_seed={trials}",
        f"num_envs={trials}",
        f"out_dir={out / run.label / 'eval'}",
    ]
    print(f"[chunk] {run.label}: {shlex.join(cmd)}", flush=True)
    with open(out / run.label / "eval.log", "w") as log:
        run.eval_proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    try:
        rc = run.eval_proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        run.eval_proc.kill()
        run.eval_proc.wait()
        run.failed.append(f"evaluation past the budget (see {out / run.label / 'eval.log'})")
        return
    if signalled and rc != 0:
        print(f"[chunk] {run.label}: evaluation ended by {signalled[0]}", flush=True)
    elif rc != 0:
        run.failed.append(f"evaluation exited with {rc} (see {out / run.label / 'eval.log'})")


def parse_args(argv: list[str] | None = None) -> tuple[argparse.Namespace, list[str]]:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], epilog="Every other argument is a Hydra override passed to each run."
    )
    p.add_argument("out", type=Path, help="output folder: OUT/<label>.pt resume files, OUT/<label>/ logs and results")
    p.add_argument(
        "--run",
        dest="runs",
        action="append",
        required=True,
        metavar="TASK|LABEL:TASK",
        help="a run of this chunk (repeatable: the runs train side by side)",
    )
    p.add_argument(
        "--args",
        action="append",
        default=[],
        metavar="LABEL=OVERRIDES",
        help="space-separated Hydra overrides for run LABEL only (repeatable)",
    )
    p.add_argument("--budget-s", type=float, default=None, help="wall-clock seconds for the whole chunk")
    p.add_argument(
        "--reserve-s",
        type=float,
        default=None,
        help="seconds of the budget kept for evaluation and copying (default 30; 120 with --eval-trials)",
    )
    p.add_argument("--eval-trials", type=int, default=None, help="evaluate each run on this many held-out trials")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="run L trains in RUNS_DIR/L (default runs)")
    p.add_argument(
        "--train-cmd",
        default=f"{shlex.quote(sys.executable)} -m alas.train",
        help="training command the overrides are appended to (default: this python -m alas.train)",
    )
    p.add_argument(
        "--eval-cmd",
        default=f"{shlex.quote(sys.executable)} -m alas.eval",
        help="evaluation command (default: this python -m alas.eval)",
    )
    return p.parse_known_args(argv)


def main(argv: list[str] | None = None) -> int:
    start = time.time()
    a, shared = parse_args(argv)
    runs = parse_runs(a.runs, a.args)
    check_overrides(shared + [o for r in runs for o in r.overrides], a.budget_s is not None)
    if a.eval_trials is not None and a.eval_trials < 1:
        raise SystemExit(f"--eval-trials {a.eval_trials}: expected >= 1")
    reserve = a.reserve_s if a.reserve_s is not None else 120.0 if a.eval_trials else 30.0
    deadline = None if a.budget_s is None else start + a.budget_s
    time_limit = None if deadline is None else deadline - reserve - time.time()
    if time_limit is not None and time_limit <= 0:
        raise SystemExit(f"--budget-s {a.budget_s:g} leaves no training time after --reserve-s {reserve:g}")

    signalled: list[str] = []

    def forward(signum, frame) -> None:
        signalled.append(signal.Signals(signum).name)
        print(f"[chunk] {signalled[-1]}: passed on to every run", flush=True)
        for proc in (p for r in runs for p in (r.proc, r.eval_proc)):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signum)

    for s in (signal.SIGTERM, signal.SIGUSR1):
        signal.signal(s, forward)
    train_cmd = shlex.split(a.train_cmd)
    for r in runs:
        r.run_dir = a.runs_dir / r.label
        (a.out / r.label).mkdir(parents=True, exist_ok=True)
        cmd = train_command(train_cmd, r, shared, a.out, time_limit)
        with open(a.out / r.label / "train.log", "w") as log:
            r.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        print(f"[chunk] {r.label}: {shlex.join(cmd)}", flush=True)
    for r in runs:
        r.returncode = r.proc.wait()
        if r.returncode != 0 and not (signalled and -r.returncode in (signal.SIGTERM, signal.SIGUSR1)):
            r.failed.append(f"training exited with {r.returncode} (see {a.out / r.label / 'train.log'})")
        elif r.returncode != 0:  # the signal came before alas.train could take it: nothing to checkpoint yet
            print(f"[chunk] {r.label}: ended by {signalled[0]} while starting", flush=True)
        collect(r, a.out)

    for r in runs:
        if a.eval_trials and not signalled and r.returncode == 0:
            left = None if deadline is None else max(1.0, deadline - time.time())
            evaluate(shlex.split(a.eval_cmd), r, a.out, a.eval_trials, left, signalled)
        s = r.summary
        print(
            f"[chunk] {r.label} (task {r.task}): iteration {s.get('iteration')}/{s.get('total_iterations')} "
            f"({s.get('stop_reason')}), resume file {a.out / (r.label + '.pt')}",
            flush=True,
        )
    failed = [r for r in runs if r.failed]
    for r in failed:
        print(f"[chunk] FAILED {r.label}: {'; '.join(r.failed)}", file=sys.stderr)
    print(f"[chunk] done after {time.time() - start:.0f} s", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
