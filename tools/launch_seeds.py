"""Train K seeds of one config, one run per visible GPU: ``python tools/launch_seeds.py --name NAME -k 3 [overrides]``.

Seed ``s`` trains ``python -m alas.train <overrides> seed=s run_dir=<runs-dir>/<name>/seed_<s>`` with its console
output in ``<run_dir>/train.log``. GPUs (``CUDA_VISIBLE_DEVICES`` if set, else ``torch.cuda.device_count()``) are
slots: seed i starts on slot i (round-robin while seeds outnumber GPUs: each GPU runs its next seed when one
finishes), with ``CUDA_VISIBLE_DEVICES`` set to that GPU alone and ``device=cuda``. Without a GPU the seeds run on
the CPU, ``--parallel`` at a time (default 1), with ``device=cpu``. An explicit ``device=`` override is kept.

When all have finished, each run's ``summary.json`` goes into a table (printed and written to
``<runs-dir>/<name>/seeds.json``), followed by the ``methods=`` override that evaluates the K final checkpoints
with ``python -m alas.eval``. Exit status 1, naming the seeds, if any seed failed (non-zero exit or no summary).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path


@dataclass
class Job:
    """One seed's run: where it writes, which slot (GPU token or None for CPU) it runs on, its process."""

    seed: int
    run_dir: Path
    slot: str | None = None
    proc: subprocess.Popen | None = None
    returncode: int | None = None


def visible_gpus() -> list[str]:
    """``CUDA_VISIBLE_DEVICES`` tokens (indices or UUIDs) if set, else ``0 .. torch.cuda.device_count() - 1``."""
    env = os.environ.get("CUDA_VISIBLE_DEVICES")
    if env is not None:
        return [t.strip() for t in env.split(",") if t.strip() and t.strip() != "-1"]
    import torch

    return [str(i) for i in range(torch.cuda.device_count())]


def slots(gpus: list[str], parallel: int | None) -> list[str | None]:
    """Concurrent run slots: one per GPU (``parallel`` cycles over the GPUs), else ``parallel`` CPU slots (1)."""
    if gpus:
        return [gpus[i % len(gpus)] for i in range(parallel or len(gpus))]
    return [None] * (parallel or 1)


def command(train_cmd: list[str], overrides: list[str], job: Job) -> list[str]:
    """The seed's training command line: user overrides, then ``seed``, ``run_dir`` and (unless given) ``device``."""
    extra = [f"seed={job.seed}", f"run_dir={job.run_dir}"]
    if not any(o.split("=", 1)[0].lstrip("+~") == "device" for o in overrides):
        extra.append("device=cpu" if job.slot is None else "device=cuda")
    return [*train_cmd, *overrides, *extra]


def start(job: Job, cmd: list[str]) -> None:
    """Launch ``cmd`` for ``job`` on its slot, output to ``<run_dir>/train.log``."""
    env = dict(os.environ)
    if job.slot is None:
        env.setdefault("OMP_NUM_THREADS", "1")
    else:
        env["CUDA_VISIBLE_DEVICES"] = job.slot
    job.run_dir.mkdir(parents=True, exist_ok=True)
    with open(job.run_dir / "train.log", "w") as log:
        job.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
    print(
        f"[seeds] seed {job.seed} on {'cpu' if job.slot is None else 'GPU ' + job.slot}: {shlex.join(cmd)}", flush=True
    )


def run_all(jobs: list[Job], free: list[str | None], train_cmd: list[str], overrides: list[str]) -> None:
    """Run ``jobs`` in order, each on the first free slot, until all have exited (``returncode`` set)."""
    pending, running = list(jobs), []
    try:
        while pending or running:
            while pending and free:
                job = pending.pop(0)
                job.slot = free.pop(0)
                start(job, command(train_cmd, overrides, job))
                running.append(job)
            time.sleep(0.2)
            for job in [j for j in running if j.proc.poll() is not None]:
                job.returncode = job.proc.returncode
                running.remove(job)
                free.append(job.slot)
                print(f"[seeds] seed {job.seed} exited with {job.returncode}", flush=True)
    except KeyboardInterrupt:
        for job in running:
            job.proc.terminate()
        raise


def collect(jobs: list[Job]) -> list[dict]:
    """One row per seed: ``status`` (ok / failed), exit code and the run's ``summary.json`` fields."""
    rows = []
    for job in jobs:
        path = job.run_dir / "summary.json"
        summary = json.loads(path.read_text()) if path.is_file() else {}
        ok = job.returncode == 0 and bool(summary)
        rows.append(
            {
                "seed": job.seed,
                "status": "ok" if ok else "failed",
                "returncode": job.returncode,
                "run_dir": str(job.run_dir),
                **summary,
            }
        )
    return rows


def table(rows: list[dict]) -> str:
    """Fixed-width summary table, with mean +- std of the rewards over the successful seeds."""
    cols = ("seed", "status", "iteration", "stop_reason", "mean_reward", "mean_episode_length", "wall_s", "checkpoint")

    def fmt(v) -> str:
        return f"{v:.3f}" if isinstance(v, float) else "-" if v is None else str(v)

    cells = [list(cols)] + [[fmt(r.get(c)) for c in cols] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(cols))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths)) for row in cells]
    rewards = [r["mean_reward"] for r in rows if r["status"] == "ok" and r.get("mean_reward") is not None]
    if rewards:
        std = statistics.stdev(rewards) if len(rewards) > 1 else 0.0
        lines.append(f"mean_reward over {len(rewards)} seeds: {statistics.mean(rewards):.3f} +- {std:.3f}")
    return "\n".join(lines)


def eval_override(method: str, rows: list[dict]) -> str:
    """``methods={<method>:[ck_1,...,ck_K]}`` for ``python -m alas.eval`` (the successful seeds' final checkpoints)."""
    paths = [r["checkpoint"] for r in rows if r["status"] == "ok" and r.get("checkpoint")]
    return f"methods={{{method}:[{','.join(paths)}]}}"


def parse_args(argv: list[str] | None = None) -> tuple[argparse.Namespace, list[str]]:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], epilog="Every other argument is a Hydra override passed to each run."
    )
    p.add_argument("--name", required=True, help="runs go to <runs-dir>/<name>/seed_<s>")
    seeds = p.add_mutually_exclusive_group()
    seeds.add_argument("-k", "--num-seeds", type=int, default=3, help="seeds 0 .. K-1 (default 3)")
    seeds.add_argument("--seeds", type=int, nargs="+", help="explicit seeds (e.g. to re-run failed ones)")
    p.add_argument("--parallel", type=int, default=None, help="concurrent runs (default: one per GPU; 1 on CPU)")
    p.add_argument("--runs-dir", default="runs", type=Path)
    p.add_argument("--method", default=None, help="method name in the printed eval override (default: --name)")
    p.add_argument(
        "--train-cmd",
        default=f"{shlex.quote(sys.executable)} -m alas.train",
        help="training command the overrides are appended to (default: this python -m alas.train)",
    )
    return p.parse_known_args(argv)


def main(argv: list[str] | None = None) -> int:
    args, overrides = parse_args(argv)
    seeds = args.seeds if args.seeds is not None else list(range(args.num_seeds))
    if len(set(seeds)) != len(seeds) or not seeds:
        raise SystemExit(f"seeds must be distinct and non-empty, got {seeds}")
    if any(o.split("=", 1)[0] in ("seed", "run_dir") for o in overrides):
        raise SystemExit("seed= and run_dir= are set per seed by this launcher; leave them out")
    root = args.runs_dir / args.name
    jobs = [Job(s, root / f"seed_{s}") for s in seeds]
    run_all(jobs, slots(visible_gpus(), args.parallel), shlex.split(args.train_cmd), overrides)

    rows = collect(jobs)
    report = {"name": args.name, "overrides": overrides, "seeds": rows}
    root.mkdir(parents=True, exist_ok=True)
    (root / "seeds.json").write_text(json.dumps(report, indent=2) + "\n")
    print(table(rows))
    print(f"[seeds] summary: {root / 'seeds.json'}")
    print(f"[seeds] evaluate: python -m alas.eval '{eval_override(args.method or args.name, rows)}'")
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        print(
            "[seeds] FAILED: "
            + ", ".join(f"seed {r['seed']} (exit {r['returncode']}, log {r['run_dir']}/train.log)" for r in failed),
            file=sys.stderr,
        )
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
