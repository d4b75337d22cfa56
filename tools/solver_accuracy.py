"""What a cheaper solver setting costs: Newton iterations and one-step error against a reference setting.

Each variant is an env of the same task and seed. Every control step, every variant's physics state (qpos, qvel,
warm start, mocap, ctrl, per-world model fields) is set to the reference env's, all take the same random action,
and the state right after the physics (before resets) is compared with the reference's. The error is one control
step's (no drift accumulates); the iteration counts and constraint rows per world (``rows``: contacts, joint
limits) are those of the last physics substep, as in bench_env.py.

    python tools/solver_accuracy.py --worlds 64 --steps 40 --variant it10 sim.iterations=10 --variant it5 sim.iterations=5

The first variant is the reference. Runs on CPU (a few worlds) or GPU.
"""

from __future__ import annotations

import argparse
import json

import torch

_STATE = ("qpos", "qvel", "qacc_warmstart", "mocap_pos", "mocap_quat", "ctrl")


def compare(task: str, n: int, steps: int, device: str, variants: list[tuple[str, list[str]]]) -> dict:
    import warp as wp

    import alas.config
    from alas.envs import make_env

    envs = {name: make_env(alas.config.compose_config([f"task={task}", "task.layout.pool_size=256", *extra]), n,
                           device, seed=0) for name, extra in variants}
    ref_name = variants[0][0]
    ref = envs[ref_name]
    after: dict[str, tuple] = {}
    for name, env in envs.items():
        physics = env.sim.step

        def after_physics(physics=physics, name=name, env=env):
            physics()
            after[name] = (env.sim.qpos.clone(), env.sim.qvel.clone(),
                           wp.to_torch(env.sim.d.solver_niter).float().clone(),
                           wp.to_torch(env.sim.d.nefc).float().clone())

        env.sim.step = after_physics
    acc = {name: {"niter": [], "nefc": [], "dqvel": [], "dqpos": []} for name in envs}
    gen = torch.Generator(device=device).manual_seed(0)
    for _ in range(steps):
        for name, env in envs.items():
            if env is ref:
                continue
            for f in _STATE:
                getattr(env.sim.d, f).assign(getattr(ref.sim.d, f))
            for f, v in ref._fields.items():
                env._fields[f].copy_(v)
        a = 0.3 * torch.randn(n, ref.num_actions, device=device, generator=gen)
        with torch.inference_mode():
            for env in envs.values():
                env.step(a)
        for name in envs:
            qpos, qvel, it, nefc = after[name]
            acc[name]["niter"].append(it)
            acc[name]["nefc"].append(nefc)
            acc[name]["dqvel"].append((qvel - after[ref_name][1]).abs().amax(1))
            acc[name]["dqpos"].append((qpos - after[ref_name][0]).abs().amax(1))
    rows = {}
    for name, (_, extra) in zip(envs, variants):
        it, nefc, dv, dq = (torch.stack(acc[name][k]) for k in ("niter", "nefc", "dqvel", "dqpos"))  # (steps, N) each
        cap = int(envs[name].sim.cfg.iterations)
        rows[name] = dict(overrides=extra, iterations_cap=cap, niter_mean=float(it.mean()),
                          niter_p99=float(it.quantile(0.99)), niter_step_max_mean=float(it.amax(1).mean()),
                          frac_at_cap=float((it >= cap).float().mean()),
                          nefc_mean=float(nefc.mean()), nefc_max=float(nefc.max()),
                          niter_hist=torch.bincount(it.long().flatten(), minlength=cap + 1).tolist(),
                          dqvel_median=float(dv.median()), dqvel_p99=float(dv.flatten().quantile(0.99)),
                          dqvel_max=float(dv.max()), dqpos_max=float(dq.max()))
    return dict(task=task, worlds=n, steps=steps, device=device, reference=ref_name, rows=rows)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="lh1")
    p.add_argument("--worlds", type=int, default=64)
    p.add_argument("--steps", type=int, default=40)
    p.add_argument("--device", default="cpu")
    p.add_argument("--variant", nargs="+", action="append", metavar=("NAME", "OVERRIDE"), required=True,
                   help="a named set of overrides; the first is the reference")
    p.add_argument("--out", default="solver_accuracy.json")
    a = p.parse_args()
    res = compare(a.task, a.worlds, a.steps, a.device, [(v[0], v[1:]) for v in a.variant])
    with open(a.out, "w") as f:
        json.dump(res, f, indent=1)
    print(f"{'variant':<10} {'its mean':>9} {'p99':>5} {'step max':>9} {'at cap':>7} "
          f"{'rows mean':>10} {'max':>5} {'|dqvel| median':>15} {'p99':>8} {'max':>8}")
    for name, r in res["rows"].items():
        print(f"{name:<10} {r['niter_mean']:>9.2f} {r['niter_p99']:>5.0f} {r['niter_step_max_mean']:>9.2f} "
              f"{r['frac_at_cap']:>7.1%} {r['nefc_mean']:>10.1f} {r['nefc_max']:>5.0f} {r['dqvel_median']:>15.5f} {r['dqvel_p99']:>8.4f} {r['dqvel_max']:>8.3f}")


if __name__ == "__main__":
    main()
