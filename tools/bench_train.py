"""Benchmark: end-to-end PPO training throughput per model (env steps/s incl. policy inference and update).

One env (``alas.envs.make_env``) is built for the task and shared by every model; for each ``--model`` a fresh
runner (``alas.algos.runner.Runner``, no log dir) runs ``--warmup`` iterations, then ``--iterations`` timed ones.
Each timed iteration is ``Runner.learn``'s body without logging, with CUDA synchronisation at the phase
boundaries: rollout = ``num_steps_per_env`` x (act + env.step + process_env_step) + compute_returns;
update = ``alg.update()``.

    python tools/bench_train.py --task follow --model mlp alas tokenhsi --num-envs 4096 --out bench_train.json

``--variant NAME OVERRIDE...`` (repeatable) benchmarks every model once per variant, in the same process and on the
same env, e.g. ``--variant fp32 --variant bf16 algo.use_mixed_precision=true --variant tf32 matmul_precision=high``.
A variant may change the model and the algorithm, not the env (task, sim, scene, num_envs, seed): that is an error.
The motion prior's cost: ``--variant none --variant amp prior=amp prior.reference_starts=0`` (reference starts
would change the shared env's resets, so a variant with them is an error).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time

import torch
from omegaconf import DictConfig, OmegaConf

import alas.config
import alas.runinfo
import alas.train


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def timed_iterations(runner, n: int, around_update=contextlib.nullcontext) -> tuple[float, float]:
    """Run ``n`` training iterations; return total (rollout_s, update_s). ``around_update()`` is a context manager
    entered around each ``alg.update()`` (the profiler's)."""
    alg, env, device = runner.alg, runner.env, runner.device
    obs = env.get_observations().to(device)
    rollout = update = 0.0
    for it in range(n):
        _sync(device)
        t0 = time.perf_counter()
        with torch.inference_mode():
            for _ in range(runner.cfg["num_steps_per_env"]):
                obs, rewards, dones, extras = env.step(alg.act(obs).to(env.device))
                obs, rewards, dones = obs.to(device), rewards.to(device), dones.to(device)
                alg.process_env_step(obs, rewards, dones, extras)
            alg.compute_returns(obs)
        _sync(device)
        t1 = time.perf_counter()
        runner.before_update(it)
        with around_update():
            alg.update()
            _sync(device)
        rollout += t1 - t0
        update += time.perf_counter() - t1
    return rollout, update


def profile_update(runner, device: str, path: str, title: str, rows: int = 30) -> None:
    """Run one more iteration, profiling its ``alg.update()`` only; append the top ``rows`` ops by self device time
    (self CPU time on CPU) to ``path``."""
    from torch.profiler import ProfilerActivity, profile

    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device.startswith("cuda") else [])
    prof = profile(activities=activities)
    timed_iterations(runner, 1, around_update=lambda: prof)
    key = "self_cuda_time_total" if device.startswith("cuda") else "self_cpu_time_total"
    with open(path, "a") as f:
        f.write(f"\n=== {title}: one update, top {rows} ops by {key} ===\n")
        f.write(prof.key_averages().table(sort_by=key, row_limit=rows, max_name_column_width=60))
        f.write("\n")


def bench_model(
    cfg: DictConfig,
    env,
    device: str,
    warmup: int,
    iterations: int,
    variant: str = "default",
    stage: int = 1,
    profile_path: str | None = None,
) -> dict:
    from alas.algos.runner import Runner

    run_cfg = OmegaConf.to_container(cfg, resolve=True)  # the runner reads the motion prior (prior=amp) from it
    runner = Runner(env, alas.train.build_train_cfg(cfg, env), log_dir=None, device=device, run_cfg=run_cfg)
    alas.train.compile_trunk(cfg, runner.alg.actor)  # --override compile=inductor
    if hasattr(runner.alg, "set_stage"):  # ALAS models: the stage's trainable set, losses and normaliser freeze
        runner.alg.set_stage(stage)
    runner.alg.train_mode()
    timed_iterations(runner, warmup)
    rollout, update = timed_iterations(runner, iterations)
    if profile_path:
        profile_update(runner, device, profile_path, f"{cfg.model.name}/{variant}, stage {stage}")
    steps = iterations * runner.cfg["num_steps_per_env"] * env.num_envs
    count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    return {
        "model": cfg.model.name,
        "variant": variant,
        "stage": getattr(runner.alg, "stage", None),
        "env_steps_per_s": steps / (rollout + update),
        "rollout_steps_per_s": steps / rollout,
        "rollout_s_per_it": rollout / iterations,
        "update_s_per_it": update / iterations,
        "update_fraction": update / (rollout + update),
        "actor_params": count(runner.alg.actor),
        "critic_params": count(runner.alg.critic),
        "peak_gpu_mem_gib": torch.cuda.max_memory_allocated() / 2**30 if device.startswith("cuda") else None,
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="follow")
    p.add_argument("--model", nargs="+", default=["mlp"], help="one or more cfg/model names")
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--warmup", type=int, default=3, help="untimed iterations per model (compilation, allocator)")
    p.add_argument("--iterations", type=int, default=10, help="timed iterations per model")
    p.add_argument("--device", default="auto")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--override", nargs="*", default=[], help="extra Hydra overrides, e.g. algo.num_mini_batches=8")
    p.add_argument("--stage", type=int, default=1, choices=(1, 2, 3), help="ALAS models: benchmark this stage")
    p.add_argument(
        "--variant",
        nargs="+",
        action="append",
        metavar=("NAME", "OVERRIDE"),
        help="a named set of extra overrides; repeat for several (default: one variant, no overrides)",
    )
    p.add_argument(
        "--profile",
        default=None,
        metavar="TXT",
        help="after timing, profile one more update per model/variant; append its op table to TXT",
    )
    p.add_argument("--out", default=None, help="write the results as JSON here")
    a = p.parse_args(argv)
    variants = [(v[0], v[1:]) for v in a.variant] if a.variant else [("default", [])]

    device = alas.runinfo.resolve_device(a.device)
    torch.manual_seed(a.seed)
    results, env, env_cfg = [], None, None
    for name, extra in variants:
        for model in a.model:
            cfg = alas.config.compose_config(
                [
                    f"task={a.task}",
                    f"model={model}",
                    f"device={device}",
                    f"num_envs={a.num_envs}",
                    f"seed={a.seed}",
                    *a.override,
                    *extra,
                ]
            )
            shared = {
                k: OmegaConf.to_container(cfg[k], resolve=True) if OmegaConf.is_config(cfg[k]) else cfg[k]
                for k in ("task", "sim", "scene", "num_envs", "seed")
            }
            if env is None:
                from alas.envs import make_env

                env, env_cfg = make_env(cfg, a.num_envs, device, a.seed), shared
            elif shared != env_cfg:
                changed = [k for k in shared if shared[k] != env_cfg[k]]
                raise SystemExit(
                    f"--variant {name} {' '.join(extra)}: changes {changed}, which the shared env "
                    "was built from; benchmark it in its own run"
                )
            prior = cfg.get("prior")
            if prior is not None and prior.name == "amp" and float(prior.reference_starts) > 0:
                raise SystemExit(
                    f"--variant {name}: prior=amp with prior.reference_starts={prior.reference_starts} changes the "
                    "shared env's resets; add prior.reference_starts=0"
                )
            alas.train.set_matmul_precision(cfg)  # a variant with matmul_precision=high compares TF32
            if device.startswith("cuda"):
                torch.cuda.reset_peak_memory_stats()
            results.append(bench_model(cfg, env, device, a.warmup, a.iterations, name, a.stage, a.profile))
            r = results[-1]  # each result as soon as measured (a run cut short keeps what it measured)
            print(
                f"bench_train result: {r['model']}/{r['variant']}: {r['env_steps_per_s']:,.0f} env steps/s, "
                f"update {r['update_s_per_it']:.3f} s/it, rollout {r['rollout_steps_per_s']:,.0f} steps/s",
                flush=True,
            )
            if a.out:
                _write(a.out, _report(a, device, cfg, variants, results))

    report = _report(a, device, cfg, variants, results)
    print(
        f"\nPPO training throughput: task={a.task}, {a.num_envs} worlds, {report['num_steps_per_env']} steps/iter, "
        f"ALAS stage {a.stage}, "
        f"{a.iterations} iterations after {a.warmup} warm-up, on {report['device']}"
    )
    print(
        f"{'model':<20}{'env steps/s':>14}{'rollout st/s':>14}{'rollout s/it':>14}{'update s/it':>13}"
        f"{'update %':>10}{'actor params':>14}{'peak GiB':>10}"
    )
    for r in results:
        mem = f"{r['peak_gpu_mem_gib']:.1f}" if r["peak_gpu_mem_gib"] is not None else "-"
        label = r["model"] if len(variants) == 1 else f"{r['model']}/{r['variant']}"
        print(
            f"{label:<20}{r['env_steps_per_s']:>14,.0f}{r['rollout_steps_per_s']:>14,.0f}"
            f"{r['rollout_s_per_it']:>14.3f}{r['update_s_per_it']:>13.3f}{100 * r['update_fraction']:>9.1f}%"
            f"{r['actor_params']:>14,}{mem:>10}"
        )


def _report(a, device: str, cfg: DictConfig, variants, results: list[dict]) -> dict:
    return {
        "device": alas.runinfo.device_name(device),
        "task": a.task,
        "num_envs": a.num_envs,
        "num_steps_per_env": int(cfg.algo.num_steps_per_env),
        "warmup": a.warmup,
        "iterations": a.iterations,
        "stage": a.stage,
        "overrides": a.override,
        "variants": {n: e for n, e in variants},
        "results": results,
    }


def _write(path: str, report: dict) -> None:
    with open(path, "w") as f:
        json.dump(report, f, indent=2)
        f.write("\n")


if __name__ == "__main__":
    main()
