"""Benchmark: control steps/s of the full env vs raw physics of the same scene, same run.

The env runs the LH1 task (every slot, walls, the height-map rays, contact
classification, rewards, the plan state machine, and auto-resets at the rate
random actions produce: falls end episodes quickly, so the reset rate is far
above a trained policy's). "Physics" is ``BatchedSim.step`` of the same
compiled scene with the same worlds, without the env's torch work.

    python tools/bench_env.py --worlds 4096 8192 16384 --out bench_env.json
    python tools/bench_env.py --worlds 4096 --variant ref --variant it5 sim.iterations=5   # same run, two settings
    python tools/bench_env.py --worlds 4096 8192 16384 --variant torch sim.env_kernels=false --variant kernels
    python tools/bench_env.py --worlds 4096 --policy data/checkpoints/follow_mlp/policy_inference.pt

Actions: random (Gaussian, std 0.3, the default), or with ``--policy`` an inference export's deterministic action.
Random actions load the solver and reset far more than a trained policy does. With ``--policy`` each env step is
timed between device syncs (the policy's own inference is outside the timer) and physics is ``BatchedSim.step``
inside those same steps, also between syncs: both see the policy's states and resets.

Every row times the env and its own physics in the same process, so ``env/physics`` is a ratio of the same run.
Physics alone continues the env's worlds without resets, so its states drift from the env's (fallen humanoids
stay down); the ``in env`` overhead compares instead the env step's GPU time with that of the physics inside the
same steps (CUDA events at the phases' boundaries, no sync: ``phase_gpu_times``; random actions only). The
closing table puts them side by side per world count: physics alone, then each variant's env (env ctrl/s, its ratio
to that row's physics, and its speed relative to the first variant's env at that world count).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
import traceback
from pathlib import Path

import torch


def _cfg(task: str, overrides=()):
    import alas.config

    return alas.config.compose_config([f"task={task}", "task.layout.pool_size=256", *overrides])


def bench(task: str, n: int, steps: int, device: str, profile: str | None = None, gpu: str = "", overrides=()) -> dict:
    """One row; with ``profile`` (a path) the same env then writes per-phase times and the top GPU kernels there."""
    from alas.envs import make_env

    env = make_env(_cfg(task, overrides), n, device, seed=0)
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    a = torch.zeros(n, env.num_actions, device=env.device)
    for _ in range(10):
        env.step(a.normal_(0.0, 0.3))
    sync()
    syncs = _sync_points(env, a) if device.startswith("cuda") else {}
    dones = torch.zeros((), device=env.device)
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, d, _ = env.step(a.normal_(0.0, 0.3))
        dones += d.float().sum()
    sync()
    env_sps = n * steps / (time.perf_counter() - t0)
    sim = env.sim
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step()
    sync()
    phys_sps = n * steps / (time.perf_counter() - t0)
    gpu_ms = phase_gpu_times(env, a, steps)
    niter = _solver_iterations(env, a, 5)
    if profile:
        lines = [f"GPU: {gpu}; task {task}; {n} worlds", "", "ms per env step by phase (synced):"]
        lines += [f"  {k:<24}{v:9.2f}" for k, v in phase_times(env, a, 20).items()]
        lines += ["", "GPU ms per env step by phase (CUDA events, unsynced):"]
        lines += [f"  {k:<24}{v:9.2f}" for k, v in gpu_ms.items()]
        lines += ["", "torch ops per env step by phase (views excluded; each launches >= 1 kernel):"]
        lines += [f"  {k:<44}{v:8.0f}" for k, v in phase_ops(env, a, 5).items()]
        if device.startswith("cuda"):
            lines += ["", kernel_table(env, a, 5)]
        text = "\n".join(lines)
        print(text)
        with open(profile, "w") as f:
            f.write(text + "\n")
    return dict(
        worlds=n,
        env_control_sps=env_sps,
        physics_control_sps=phys_sps,
        overhead=phys_sps / env_sps - 1.0,
        physics_in_env_control_sps=1e3 * n / gpu_ms["physics"],
        overhead_in_env=gpu_ms["step"] / gpu_ms["physics"] - 1.0,
        gpu_ms_by_phase=gpu_ms,
        resets_per_step=float(dones) / steps,
        host_syncs_per_step=sum(syncs.values()) / 3,
        sync_sites=syncs,
        **niter,
    )


def bench_policy(task: str, n: int, steps: int, device: str, policy_path: str, overrides=()) -> dict:
    """One row with a trained policy acting (deterministic): env and physics time of the same env steps."""
    import warp as wp

    from alas.algos.export import load_inference
    from alas.envs import make_env

    env = make_env(_cfg(task, overrides), n, device, seed=0)
    policy = load_inference(policy_path, device)
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    physics, started = [0.0], []

    def enter(label: str) -> None:
        sync()
        started.append(time.perf_counter())

    def leave(label: str) -> None:
        sync()
        physics[0] += time.perf_counter() - started.pop()

    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(10):  # warm-up, untimed
            obs, *_ = env.step(policy(obs))
        env_time = dones = mean_it = worst_it = rows = 0.0
        with _phases_wrapped(env, enter, leave, labels=("physics",)):
            for _ in range(steps):
                a = policy(obs)
                sync()
                t = time.perf_counter()
                obs, _, d, _ = env.step(a)
                sync()
                env_time += time.perf_counter() - t
                dones += float(d.float().sum())
                it = wp.to_torch(env.sim.d.solver_niter).float()
                mean_it, worst_it = mean_it + float(it.mean()) / steps, worst_it + float(it.max()) / steps
                rows += float(wp.to_torch(env.sim.d.nefc).float().mean()) / steps
    env_sps, phys_sps = n * steps / env_time, n * steps / physics[0]
    return dict(
        worlds=n,
        env_control_sps=env_sps,
        physics_control_sps=phys_sps,
        overhead=phys_sps / env_sps - 1.0,
        resets_per_step=dones / steps,
        host_syncs_per_step=float("nan"),
        sync_sites={},
        solver_iterations_mean=mean_it,
        solver_iterations_max=worst_it,
        constraint_rows_mean=rows,
        actions=f"policy {policy_path}",
    )


def _solver_iterations(env, a, steps: int) -> dict[str, float]:
    """Newton iterations of the last physics substep over ``steps`` env steps (untimed): the mean over worlds and
    the mean of the per-step maximum. On a GPU the solver loops until every world has converged (a graph-conditional
    while loop), so the maximum, capped by ``sim.iterations``, sets the solver's cost. Also the constraint rows per
    world (contacts, joint limits), the size of each Newton step."""
    import warp as wp

    mean = worst = rows = 0.0
    for _ in range(steps):
        env.step(a.normal_(0.0, 0.3))
        it = wp.to_torch(env.sim.d.solver_niter).float()
        mean, worst = mean + float(it.mean()) / steps, worst + float(it.max()) / steps
        rows += float(wp.to_torch(env.sim.d.nefc).float().mean()) / steps
    return {"solver_iterations_mean": mean, "solver_iterations_max": worst, "constraint_rows_mean": rows}


def _sync_points(env, a) -> dict[str, int]:
    """Host-synchronising CUDA ops during 3 env steps, keyed by the innermost frame in this project (the caller)
    and the line that synchronised (often inside torch, warp or mujoco_warp)."""
    import warnings

    root = str(Path(__file__).resolve().parents[1])
    sites: dict[str, int] = {}

    def record(message, category, filename, lineno, file=None, line=None):
        if "synchroniz" not in str(message):
            return
        own = [f for f in traceback.extract_stack()[:-1] if f.filename.startswith(root)]
        caller = f"{own[-1].filename}:{own[-1].lineno}" if own else "?"
        key = f"{caller} via {filename}:{lineno}"
        sites[key] = sites.get(key, 0) + 1

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        torch.cuda.set_sync_debug_mode("warn")
        warnings.showwarning = record  # from here: the switch above may warn once per process (torch 2.11), no step
        try:
            for _ in range(3):
                env.step(a.normal_(0.0, 0.3))
        finally:
            torch.cuda.set_sync_debug_mode(0)
    return sites


def _phase_targets(env) -> list[tuple[object, str, str]]:
    """(object, attribute, label) of each env phase that ``phase_times`` / ``phase_ops`` attribute work to (with
    ``sim.env_kernels`` the kernel paths nest inside plan, reset and observe)."""
    targets = [
        (env.sim, "step", "physics"),
        (env, "contacts", "contacts"),
        (env, "_context", "context"),
        (env, "_regularisers", "regularisers"),
        (env.plan, "advance", "plan"),
        (env, "_log", "log"),
        (env, "_reset_worlds", "reset"),
        (env, "height_map", "rays"),
        (env, "_observe", "observe"),
    ]
    kernels = getattr(env, "kernels", None)
    if kernels is not None:
        targets += [
            (kernels, "plan_step", "plan (kernels)"),
            (kernels, "reset", "reset (kernels)"),
            (kernels, "observe", "observe (kernels)"),
        ]
    return targets


@contextlib.contextmanager
def _phases_wrapped(env, enter, leave, labels=None):
    """Within the block, every phase of :func:`_phase_targets` (or those named in ``labels``) calls
    ``enter(label)`` / ``leave(label)`` around itself (nested phases nest: observe calls rays)."""
    saved = []  # (object, attribute, its instance-dict entry before wrapping or None)
    for obj, name, label in _phase_targets(env):
        if labels is not None and label not in labels:
            continue
        saved.append((obj, name, obj.__dict__.get(name)))
        fn = getattr(obj, name)  # a bound method, or the env's contact classifier (a callable attribute)

        def wrapped(*args, _fn=fn, _label=label, **kw):
            enter(_label)
            try:
                return _fn(*args, **kw)
            finally:
                leave(_label)

        setattr(obj, name, wrapped)
    try:
        yield
    finally:
        for obj, name, before in reversed(saved):
            if before is None:
                del obj.__dict__[name]
            else:
                setattr(obj, name, before)


def _phase_ms(env, a, steps: int, mark, elapsed) -> dict[str, float]:
    """Mean ms per env step of each phase, exclusive of the phases nested in it (observe calls context and rays;
    each counts once, under its own name), and of the whole ``step``: ``mark()`` stamps a phase boundary, and
    ``elapsed(m0, m1)`` is the ms between two stamps once the steps have run."""
    spans: list[list] = []  # [label, index of the enclosing span or -1, start stamp, end stamp]
    open_spans: list[int] = []

    def enter(label: str) -> None:
        spans.append([label, open_spans[-1] if open_spans else -1, mark(), None])
        open_spans.append(len(spans) - 1)

    def leave(label: str) -> None:
        spans[open_spans.pop()][3] = mark()

    with _phases_wrapped(env, enter, leave):
        start = mark()
        for _ in range(steps):
            env.step(a.normal_(0.0, 0.3))
        end = mark()
    acc: dict[str, float] = {}
    for label, parent, m0, m1 in spans:
        spent = elapsed(m0, m1)
        acc[label] = acc.get(label, 0.0) + spent
        if parent >= 0:  # the enclosing phase does not count it again
            acc[spans[parent][0]] = acc.get(spans[parent][0], 0.0) - spent
    out = {k: v / steps for k, v in acc.items()}
    out["step"] = elapsed(start, end) / steps
    return out


def _host_ms(m0: float, m1: float) -> float:
    return 1e3 * (m1 - m0)


def phase_times(env, a, steps: int) -> dict[str, float]:
    """:func:`_phase_ms` on the host clock with a device sync at every phase boundary (diagnostic only: the syncs
    remove CPU/GPU overlap, so the phases sum to more than an unsynchronised step)."""
    sync = torch.cuda.synchronize if str(env.device).startswith("cuda") else (lambda: None)

    def mark() -> float:
        sync()
        return time.perf_counter()

    out = _phase_ms(env, a, steps, mark, _host_ms)
    out["step (synced)"] = out.pop("step")
    return out


def phase_gpu_times(env, a, steps: int) -> dict[str, float]:
    """:func:`_phase_ms` from CUDA events recorded at the phase boundaries without a sync in between (so CPU and
    GPU overlap as in training). ``physics`` is then the solver's time inside the env's own steps (the same states
    and resets), and the rest is the env's work; a phase whose kernels wait on the CPU's launches also counts that
    wait. The events go on torch's default stream, which Warp's blocking streams order against, so they bracket the
    Warp launches too. On CPU: host times, unsynced."""
    if not str(env.device).startswith("cuda"):
        return _phase_ms(env, a, steps, time.perf_counter, _host_ms)

    def mark() -> torch.cuda.Event:
        e = torch.cuda.Event(enable_timing=True)
        e.record()
        return e

    def elapsed(e0: torch.cuda.Event, e1: torch.cuda.Event) -> float:
        e1.synchronize()  # after the steps: every stamp is recorded by then
        return e0.elapsed_time(e1)

    return _phase_ms(env, a, steps, mark, elapsed)


_VIEW_OPS = {
    "alias",
    "as_strided",
    "chunk",
    "detach",
    "expand",
    "lift_fresh",
    "permute",
    "reshape",
    "select",
    "slice",
    "split",
    "split_with_sizes",
    "squeeze",
    "t",
    "transpose",
    "unbind",
    "unflatten",
    "unsqueeze",
    "view",
    "_reshape_alias",
    "_unsafe_view",
}


def phase_ops(env, a, steps: int) -> dict[str, float]:
    """Torch ops per env step by innermost phase, views excluded: each remaining op launches at least one kernel.

    Device-independent (run it on CPU). At 4,096 worlds most of these kernels touch a few kB each, so on a GPU
    their launch cost, not their arithmetic, sets the env's time outside physics. Warp kernels are not counted.
    """
    from torch.utils._python_dispatch import TorchDispatchMode

    stack = ["step (rewards, terminations, bookkeeping)"]
    counts: dict[str, int] = {}

    class Count(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            if func.overloadpacket.__name__ not in _VIEW_OPS:
                counts[stack[-1]] = counts.get(stack[-1], 0) + 1
            return func(*args, **(kwargs or {}))

    with _phases_wrapped(env, stack.append, lambda label: stack.pop()), Count():
        for _ in range(steps):
            env.step(a.normal_(0.0, 0.3))
    out = {k: v / steps for k, v in sorted(counts.items(), key=lambda kv: -kv[1])}
    out["total"] = sum(counts.values()) / steps
    return out


def kernel_table(env, a, steps: int, rows: int = 30) -> str:
    """The top CUDA kernels by total GPU time over ``steps`` env steps (torch.profiler)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as prof:
        for _ in range(steps):
            env.step(a.normal_(0.0, 0.3))
        torch.cuda.synchronize()
    return prof.key_averages().table(sort_by="cuda_time_total", row_limit=rows, max_name_column_width=70)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="lh1")
    p.add_argument("--worlds", type=int, nargs="+", default=[4096, 8192, 16384])
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--device", default="cuda:0", help="cuda:K (cpu only for a smoke run)")
    p.add_argument("--out", default="bench_env.json")
    p.add_argument("--override", nargs="*", default=[], help="Hydra overrides, e.g. sim.iterations=6")
    p.add_argument(
        "--variant",
        nargs="+",
        action="append",
        metavar=("NAME", "OVERRIDE"),
        help="a named set of extra overrides (e.g. fast sim.iterations=5); repeat for several, each run at "
        "every --worlds in the same process (default: one variant, no overrides)",
    )
    p.add_argument(
        "--policy",
        default=None,
        help="an inference export whose deterministic actions drive the env (default: random actions, std 0.3)",
    )
    p.add_argument(
        "--profile",
        default=None,
        help="also write per-phase times and the top GPU kernels (first --worlds value) to this text file",
    )
    a = p.parse_args()
    if a.device.startswith("cuda") and not torch.cuda.is_available():
        raise SystemExit("bench_env.py needs a CUDA GPU (or --device cpu for a smoke run)")
    gpu = torch.cuda.get_device_name(0) if a.device.startswith("cuda") else "cpu"
    variants = [(v[0], v[1:]) for v in a.variant] if a.variant else [("default", [])]
    header = (
        f"{'variant':<12} {'worlds':>7} {'env ctrl/s':>12} {'physics ctrl/s':>15} {'overhead':>9} {'in env':>7} "
        f"{'resets/step':>12} {'syncs/step':>11} {'solver its mean/max':>20}"
    )
    rows = []
    for j, (name, extra) in enumerate(variants):
        for i, n in enumerate(a.worlds):
            overrides = [*a.override, *extra]
            try:
                if a.policy:
                    row = bench_policy(a.task, n, a.steps, a.device, a.policy, overrides)
                else:
                    row = bench(a.task, n, a.steps, a.device, a.profile if i == j == 0 else None, gpu, overrides)
            except Exception as e:  # one failing variant (e.g. a capture error) keeps the others' rows
                traceback.print_exc()
                row = {"worlds": n, "error": f"{type(e).__name__}: {e}"}
            if a.device.startswith("cuda"):
                torch.cuda.empty_cache()
            rows.append({"variant": name, **row})
            print(f"bench_env row: {_line(rows[-1])}", flush=True)  # each row as soon as measured, and the JSON:
            with open(a.out, "w") as f:  # a run cut short by a time limit keeps what it measured
                json.dump(
                    dict(gpu=gpu, task=a.task, overrides=a.override, variants=dict(variants), rows=rows), f, indent=1
                )
    print(f"\nGPU: {gpu}; task {a.task}")
    print(header)
    for r in rows:
        print(_line(r))
    for site, k in sorted(rows[0].get("sync_sites", {}).items(), key=lambda x: -x[1])[:10]:
        print(f"  sync x{k}: {site}")
    print()
    print(side_by_side(rows, [name for name, _ in variants]))


def side_by_side(rows: list[dict], names: list[str]) -> str:
    """Per world count: physics ctrl/s (the first variant's row), then for each variant its env ctrl/s, env/physics
    (both of that variant's row, one run) and env speed relative to the first variant's env."""
    head = f"{'worlds':>7} {'physics ctrl/s':>15}" + "".join(
        f" | {name[:12] + ' env/s':>18} {'env/phys':>8} {'vs ' + names[0][:8]:>11}" for name in names
    )
    lines = [head]
    for n in dict.fromkeys(r["worlds"] for r in rows):
        got = {r["variant"]: r for r in rows if r["worlds"] == n and "error" not in r}
        first = got.get(names[0])
        phys = f"{first['physics_control_sps']:>15,.0f}" if first else f"{'-':>15}"
        cells = []
        for name in names:
            r = got.get(name)
            if r is None:
                cells.append(f" | {'failed':>18} {'':>8} {'':>11}")
                continue
            ratio = r["env_control_sps"] / r["physics_control_sps"]
            rel = f"{r['env_control_sps'] / first['env_control_sps']:>10.2f}x" if first else f"{'-':>11}"
            cells.append(f" | {r['env_control_sps']:>18,.0f} {ratio:>8.2f} {rel}")
        lines.append(f"{n:>7} {phys}" + "".join(cells))
    return "\n".join(lines)


def _line(r: dict) -> str:
    if "error" in r:
        return f"{r['variant']:<12} {r['worlds']:>7} failed: {r['error']}"
    return (
        f"{r['variant']:<12} {r['worlds']:>7} {r['env_control_sps']:>12,.0f} {r['physics_control_sps']:>15,.0f} "
        f"{r['overhead']:>8.1%} {r.get('overhead_in_env', float('nan')):>7.1%} "
        f"{r['resets_per_step']:>12.1f} {r['host_syncs_per_step']:>11.1f} "
        f"{r['solver_iterations_mean']:>13.1f} / {r['solver_iterations_max']:>4.1f}"
    )


if __name__ == "__main__":
    main()
