"""Benchmark: unstable resets per million world-steps under random actions, per physics variant.

A world is unstable when ``alas.envs.sim.BatchedSim`` finds a non-finite ``qpos`` or ``|qvel| > sim.unstable_qvel``
after a control step; the simulator resets it (``sim.unstable``, the env's ``/termination/unstable`` log) and the env
ends its episode. This tool drives W worlds for S control steps with random actions, the way a fresh policy explores,
and counts those resets and the falls (``/termination/fall``) for every (variant, layout, action) cell:

    python tools/bench_stability.py --device cpu --worlds 64 --steps 800 --std 1 3 --uniform \\
        --variant hz60_f5 \\
        --variant hz60 sim.pd_natural_freq=null \\
        --variant hz120 sim.timestep=0.008333333333333333 sim.decimation=4 sim.pd_natural_freq=null

Variants are Hydra overrides of ``cfg/`` (``sim.iterations=5``, ``sim.pd_natural_freq=5``,
``sim.joint_damping_frac=0.5``, ``task.action_clip=3``, ...); ``make_env`` builds every env, exactly as training
does.
Layouts (``--layouts``): ``lh1``, ``follow``, ``carry_held`` (Carry, every training start with the box in the hands
where the route allows it), ``carry``, ``climb``, ``sit``. Actions: Gaussian with each ``--std`` (then clipped to
``task.action_clip`` by the env) and, with ``--uniform``, uniform on [-action_clip, action_clip].

Each (variant, layout) builds one env; each action mode then runs ``--warmup`` uncounted control steps and S counted
ones. Per cell: unstable resets per million world-steps with the exact (Clopper-Pearson) binomial 95 % interval,
falls, episodes, the physics substeps per control step, the Newton iterations of the last substep (mean, mean of the
per-step maximum, fraction of world-steps at the ``sim.iterations`` cap) and the wall time. Rows print as they are
measured; the JSON (``--out``) is rewritten after each.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import torch

LAYOUTS: dict[str, tuple[str, ...]] = {
    "lh1": ("task=lh1",),
    "follow": ("task=follow",),
    "carry": ("task=carry",),
    "carry_held": ("task=carry", "task.reset.carry_phases={approach:0.0,at_box:0.0,held:1.0,at_target:0.0}"),
    "climb": ("task=climb",),
    "sit": ("task=sit",),
}


# ---------------------------------------------------------------------------------------------------- statistics
def _log_binom_pmf(i: int, n: int, p: float) -> float:
    return (
        math.lgamma(n + 1)
        - math.lgamma(i + 1)
        - math.lgamma(n - i + 1)
        + (i * math.log(p) if i else 0.0)
        + ((n - i) * math.log1p(-p) if n - i else 0.0)
    )


def binom_cdf(k: int, n: int, p: float) -> float:
    """P(X <= k) for X ~ Binomial(n, p), summed in log space (exact up to float rounding)."""
    if k < 0:
        return 0.0
    if k >= n or p <= 0.0:
        return 1.0
    if p >= 1.0:
        return 0.0
    logs = [_log_binom_pmf(i, n, p) for i in range(k + 1)]
    top = max(logs)
    return min(1.0, math.exp(top) * sum(math.exp(x - top) for x in logs))


def binomial_interval(k: int, n: int, conf: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) two-sided ``conf`` interval of a binomial proportion from ``k`` events in ``n``
    trials: lo solves P(X >= k | lo) = alpha / 2, hi solves P(X <= k | hi) = alpha / 2 (alpha = 1 - conf).
    Closed forms at the ends: k = 0 gives [0, 1 - (alpha/2)^(1/n)], k = n gives [(alpha/2)^(1/n), 1]."""
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"binomial_interval: k={k}, n={n}; expected 0 <= k <= n, n >= 1")
    a2 = (1.0 - conf) / 2.0
    lo = 0.0 if k == 0 else (a2 ** (1.0 / n) if k == n else _bisect(lambda p: 1.0 - binom_cdf(k - 1, n, p) - a2, k, n))
    hi = 1.0 if k == n else (1.0 - a2 ** (1.0 / n) if k == 0 else _bisect(lambda p: a2 - binom_cdf(k, n, p), k, n))
    return lo, hi


def _bisect(f, k: int, n: int, iters: int = 200) -> float:
    """Root of ``f``, increasing in p on (0, 1), by bisection in log p (rates down to 1e-12 resolve)."""
    lo, hi = math.log(1e-300), 0.0
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if f(math.exp(mid)) < 0.0:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-13:
            break
    return math.exp(0.5 * (lo + hi))


# ---------------------------------------------------------------------------------------------------- envs
def build_env(layout: str, overrides, num_envs: int, device: str, seed: int = 0, pool_size: int = 256):
    """The env of ``layout`` (a key of ``LAYOUTS``) with a variant's Hydra ``overrides``, built as training does."""
    import alas.config
    from alas.envs import make_env

    if layout not in LAYOUTS:
        raise ValueError(f"layout {layout!r}: expected one of {sorted(LAYOUTS)}")
    cfg = alas.config.compose_config([*LAYOUTS[layout], f"task.layout.pool_size={pool_size}", *overrides])
    return make_env(cfg, num_envs, device, seed=seed)


class StabilityCounter:
    """Steps an env and accumulates, on its device, the unstable resets (``sim.unstable``), the falls (the
    contact falls that ``/termination/fall`` averages), the episodes ended, those of them restarted with the box
    held, and the Newton iterations of the last physics substep. :meth:`totals` synchronises once."""

    def __init__(self, env):
        self.env = env
        dev = env.device
        z = lambda dt=torch.long: torch.zeros((), dtype=dt, device=dev)  # noqa: E731
        self.steps = 0
        self.unstable, self.falls, self.episodes, self.held = z(), z(), z(), z()
        self.iters_mean, self.iters_max, self.at_cap = z(torch.float64), z(torch.float64), z(torch.float64)

    def step(self, actions: torch.Tensor):
        import warp as wp

        env = self.env
        out = env.step(actions)
        dones = out[2]
        self.unstable += env.sim.unstable.sum()
        self.falls += env._last_flags.fall.sum()  # the step's contact falls, what /termination/fall averages
        self.episodes += dones.sum()
        self.held += (dones & env.held_start).sum()
        it = wp.to_torch(env.sim.d.solver_niter).double()
        self.iters_mean += it.mean()
        self.iters_max += it.max()
        self.at_cap += (it >= env.sim.cfg.iterations).double().mean()
        self.steps += 1
        return out

    def totals(self) -> dict:
        s = max(self.steps, 1)
        return dict(
            control_steps=self.steps,
            unstable=int(self.unstable),
            falls=int(self.falls),
            episodes=int(self.episodes),
            held_starts=int(self.held),
            solver_iterations_mean=float(self.iters_mean) / s,
            solver_iterations_max=float(self.iters_max) / s,
            solver_at_cap=float(self.at_cap) / s,
        )


def random_actions(mode: str, shape, clip: float, gen: torch.Generator, device) -> torch.Tensor:
    """``std<s>``: Gaussian of std s (the env clips it to ``clip``); ``uniform``: uniform on [-clip, clip]."""
    if mode == "uniform":
        return (torch.rand(shape, generator=gen, device=device) * 2.0 - 1.0) * clip
    if not mode.startswith("std"):
        raise ValueError(f"action mode {mode!r}: expected std<s> or uniform")
    return torch.randn(shape, generator=gen, device=device) * float(mode[3:])


def run_cell(env, mode: str, steps: int, warmup: int, seed: int) -> dict:
    """``warmup`` uncounted then ``steps`` counted control steps of ``mode`` actions in ``env``: one row's counts."""
    gen = torch.Generator(device=env.device)
    gen.manual_seed(seed)
    clip = float(env.cfg.action_clip)
    shape = (env.num_envs, env.num_actions)
    for _ in range(warmup):
        env.step(random_actions(mode, shape, clip, gen, env.device))
    counter = StabilityCounter(env)
    sync = torch.cuda.synchronize if str(env.device).startswith("cuda") else (lambda: None)
    sync()
    t0 = time.perf_counter()
    for _ in range(steps):
        counter.step(random_actions(mode, shape, clip, gen, env.device))
    sync()
    wall = time.perf_counter() - t0
    row = counter.totals()
    world_steps = env.num_envs * steps
    lo, hi = binomial_interval(row["unstable"], world_steps)
    sim = env.sim.cfg
    return dict(
        actions=mode,
        action_clip=clip,
        worlds=env.num_envs,
        world_steps=world_steps,
        substeps_per_control_step=sim.decimation,
        timestep=sim.timestep,
        iterations=sim.iterations,
        **row,
        unstable_per_M=1e6 * row["unstable"] / world_steps,
        unstable_per_M_lo=1e6 * lo,
        unstable_per_M_hi=1e6 * hi,
        falls_per_1k=1e3 * row["falls"] / world_steps,
        wall_s=wall,
        world_steps_per_s=world_steps / wall,
    )


# ---------------------------------------------------------------------------------------------------- CLI
def _line(r: dict) -> str:
    if "error" in r:
        return f"{r['variant']:<16} {r['layout']:<11} {r.get('actions', ''):<8} failed: {r['error']}"
    ci = f"[{r['unstable_per_M_lo']:.0f}, {r['unstable_per_M_hi']:.0f}]"
    return (
        f"{r['variant']:<16} {r['layout']:<11} {r['actions']:<8} {r['substeps_per_control_step']:>3} "
        f"{r['world_steps']:>9,} {r['unstable']:>7} {r['unstable_per_M']:>10.0f} {ci:>17} {r['falls']:>7} "
        f"{r['falls_per_1k']:>7.1f} {r['solver_iterations_mean']:>5.1f}/{r['solver_iterations_max']:>4.1f} "
        f"{r['solver_at_cap']:>6.1%} {r['wall_s']:>7.0f}"
    )


HEADER = (
    f"{'variant':<16} {'layout':<11} {'actions':<8} {'sub':>3} {'world-st':>9} {'unstab':>7} {'per 1M':>10} "
    f"{'95% CI per 1M':>17} {'falls':>7} {'per 1k':>7} {'its mean/max':>10} {'at cap':>6} {'wall s':>7}"
)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--layouts", nargs="+", default=["lh1", "follow", "carry_held", "climb", "sit"], choices=sorted(LAYOUTS)
    )
    p.add_argument("--worlds", type=int, default=64)
    p.add_argument("--steps", type=int, default=800, help="counted control steps per cell")
    p.add_argument("--warmup", type=int, default=30, help="uncounted control steps before each cell")
    p.add_argument("--std", type=float, nargs="*", default=[1.0, 3.0], help="Gaussian action stds")
    p.add_argument("--uniform", action="store_true", help="also uniform actions on [-action_clip, action_clip]")
    p.add_argument(
        "--variant",
        nargs="+",
        action="append",
        metavar=("NAME", "OVERRIDE"),
        help="a named set of Hydra overrides; repeat for several (default: one variant, no overrides)",
    )
    p.add_argument("--override", nargs="*", default=[], help="overrides for every variant")
    p.add_argument("--device", default="auto", help="cpu | cuda | cuda:K | auto")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (Warp's CPU kernels use one)")
    p.add_argument("--out", default="bench_stability.json")
    a = p.parse_args(argv)
    from alas.runinfo import resolve_device

    torch.set_num_threads(a.threads)
    device = resolve_device(a.device)
    hw = torch.cuda.get_device_name(device) if device.startswith("cuda") else "cpu"
    modes = [f"std{s:g}" for s in a.std] + (["uniform"] if a.uniform else [])
    variants = [(v[0], v[1:]) for v in a.variant] if a.variant else [("default", [])]
    rows = []
    print(HEADER, flush=True)
    for name, extra in variants:
        overrides = [*a.override, *extra]
        for layout in a.layouts:
            t0 = time.perf_counter()
            try:
                env = build_env(layout, overrides, a.worlds, device, seed=a.seed)
            except Exception as e:  # a variant that fails to build keeps the others' rows
                rows.append(dict(variant=name, layout=layout, error=f"{type(e).__name__}: {e}"))
                print(_line(rows[-1]), flush=True)
                continue
            build_s = time.perf_counter() - t0
            for j, mode in enumerate(modes):
                row = run_cell(env, mode, a.steps, a.warmup, a.seed + 1000 * j)
                rows.append(dict(variant=name, overrides=overrides, layout=layout, build_s=build_s, **row))
                print(_line(rows[-1]), flush=True)
                with open(a.out, "w") as f:
                    json.dump(
                        dict(
                            device=hw,
                            worlds=a.worlds,
                            steps=a.steps,
                            warmup=a.warmup,
                            seed=a.seed,
                            variants=dict(variants),
                            rows=rows,
                        ),
                        f,
                        indent=1,
                    )
            del env
            if device.startswith("cuda"):
                torch.cuda.empty_cache()
    print(f"\ndevice: {hw}; unstable resets per million world-steps, exact binomial 95 % interval")


if __name__ == "__main__":
    main()
