"""Does one PPO update grow the action noise? A checkpoint's std before and after one ``update()``, on CPU.

Loads a training checkpoint (any model with rsl_rl's Gaussian std parameter), rolls its own stochastic policy in
the training env on ``--num-envs`` worlds (``--warmup-rollouts`` discarded first, so that the worlds are spread over
their episodes), then, from the same weights, optimiser state and rollout each time, runs one ``update()`` exactly
as training does (epochs x mini-batches, the KL-adaptive step size) once per ``--entropy-coef`` and prints the mean
std before and after and in how many action dimensions it grew.

    python tools/std_drift.py runs/skills_follow/model_1028.pt --num-envs 256 --warmup-rollouts 10 \
        --entropy-coef 0.005 0

Why: ``tools/grad_balance.py`` gives the push of each term on the std at the rollout's own policy (the first
mini-batch); the update's later epochs see a moved policy and PPO's clipping, so the update itself says which way
the noise goes. With Adam a push of steady sign moves each std at about the learning rate, so the sign matters more
than the size.
"""

from __future__ import annotations

import argparse
import copy
import json

import torch


def std_change(alg, entropy_coefs: list[float]) -> dict[float, dict[str, float]]:
    """For each coefficient, one ``update()`` of a copy of ``alg`` (its storage holds a rollout with returns):
    mean std before and after, mean change and the number of dimensions that grew. Every update draws the same
    mini-batches (torch's RNG is rewound before each and restored after). ``alg`` is left as it was."""
    out = {}
    rng = torch.get_rng_state()
    for c in entropy_coefs:
        torch.set_rng_state(rng)
        a = copy.deepcopy(alg)
        a.entropy_coef = float(c)
        before = _std(a)
        a.update()
        after = _std(a)
        d = after - before
        out[float(c)] = {"std_before": float(before.mean()), "std_after": float(after.mean()),
                         "mean_change": float(d.mean()), "dims_grown": int((d > 0).sum()), "dims": int(d.numel()),
                         "learning_rate_after": float(a.learning_rate)}
    torch.set_rng_state(rng)
    return out


def _std(alg) -> torch.Tensor:
    """The action std per dimension, (A,), of rsl_rl's GaussianDistribution (scalar or log parameter)."""
    dist = alg.actor.distribution
    if hasattr(dist, "std_param"):
        return dist.std_param.detach().clone()
    if hasattr(dist, "log_std_param"):
        return dist.log_std_param.detach().exp()
    raise ValueError(f"the actor's distribution {type(dist).__name__} has no learnable std parameter")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", help="training checkpoint (model_<it>.pt or a gpu_job resume.pt)")
    p.add_argument("--num-envs", type=int, default=256)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--warmup-rollouts", type=int, default=10)
    p.add_argument("--entropy-coef", type=float, nargs="+", default=None,
                   help="coefficients to update with (default: the checkpoint's, then 0)")
    p.add_argument("--out", default=None, help="write the report as JSON here")
    a = p.parse_args(argv)

    import alas.train
    from alas.algos.ppo import collect_rollout

    cfg, env, runner = alas.train.runner_from_checkpoint(a.checkpoint, a.num_envs, a.seed)
    alg = runner.alg
    coefs = a.entropy_coef if a.entropy_coef is not None else [float(alg.entropy_coef), 0.0]
    collect_rollout(alg, env, env.get_observations(), runner.cfg["num_steps_per_env"], a.warmup_rollouts)
    report = std_change(alg, coefs)
    print(f"\n{a.checkpoint}: {cfg.model.name}, iteration {runner.current_learning_iteration}, {a.num_envs} worlds, "
          f"{a.warmup_rollouts} warm-up rollouts; one update")
    for c, r in report.items():
        print(f"entropy_coef {c:g}: std {r['std_before']:.4f} -> {r['std_after']:.4f} (mean change "
              f"{r['mean_change']:+.2e}, grew in {r['dims_grown']} of {r['dims']}), step size after "
              f"{r['learning_rate_after']:.2e}")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"checkpoint": a.checkpoint, "iteration": runner.current_learning_iteration,
                       "num_envs": a.num_envs, "warmup_rollouts": a.warmup_rollouts,
                       "updates": {str(c): r for c, r in report.items()}}, f, indent=2)


if __name__ == "__main__":
    main()
