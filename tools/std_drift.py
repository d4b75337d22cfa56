"""Which way PPO moves the action noise: a checkpoint's std over a few updates, per entropy coefficient, on CPU.

For each ``--entropy-coef`` the checkpoint's run is rebuilt from scratch (same seed, so the same worlds and the same
warm-up), its stochastic policy plays ``--warmup-rollouts`` rollouts on ``--num-envs`` worlds (discarded, so that
the worlds are spread over their episodes), and then ``--updates`` training iterations run as training runs them: a
rollout, its returns, one ``update()`` (epochs x mini-batches, the KL-adaptive step size). It prints the mean std
after each update and in how many action dimensions that update grew it.

    python tools/std_drift.py runs/skills_follow/model_1028.pt --num-envs 256 --warmup-rollouts 10 --updates 3 \
        --entropy-coef 0.005 0

Why several updates: the checkpoint's Adam moments remember the coefficient it was trained with. With beta1 = 0.9
the first moment forgets it within a few dozen mini-batch steps, so the first update after a change of coefficient
still moves partly the old way. With Adam, a push of steady sign moves each std by about the step size per
mini-batch step, whatever its size, so the sign of the push decides where the noise goes.
``tools/grad_balance.py`` gives each loss term's push on the std at the rollout's own policy.

An inference export (``data/checkpoints/<name>/policy_inference.pt``, actor only) works too, with its
``config.yaml`` beside it: the run is rebuilt from that config (keys added to ``cfg/`` since then take today's
defaults, listed when it starts) with the whole layout pool open
(``task.curriculum_start=1``, where a finished run's curriculum stands), the export's actor is loaded, and the
critic is fitted first for ``--critic-fit`` iterations with the actor frozen (fixed step size). That state is saved
as a training checkpoint next to ``--out`` (or in the working directory) and used as above; Adam's moments of the
actor start at zero, the same for every coefficient.

    python tools/std_drift.py data/checkpoints/follow_mlp_it1028/policy_inference.pt --critic-fit 15 \
        --entropy-coef 0.005 0
"""

from __future__ import annotations

import argparse
import json

import torch


def std_of(alg) -> torch.Tensor:
    """The action std per dimension, (A,), of rsl_rl's GaussianDistribution (scalar or log parameter)."""
    dist = alg.actor.distribution
    if hasattr(dist, "std_param"):
        return dist.std_param.detach().clone()
    if hasattr(dist, "log_std_param"):
        return dist.log_std_param.detach().exp()
    raise ValueError(f"the actor's distribution {type(dist).__name__} has no learnable std parameter")


def drift(alg, env, obs, steps: int, updates: int) -> list[dict[str, float]]:
    """``updates`` training iterations of ``alg`` on ``env`` from ``obs`` (each: ``steps`` control steps of its
    stochastic policy, the returns, one ``update()``); per update the mean std after it, the mean change and the
    number of dimensions it grew."""
    from alas.algos.ppo import collect_rollout

    rows = []
    for _ in range(updates):
        obs = collect_rollout(alg, env, obs, steps)
        before = std_of(alg)
        alg.update()
        d = std_of(alg) - before
        rows.append({"std": float((before + d).mean()), "mean_change": float(d.mean()),
                     "dims_grown": int((d > 0).sum()), "dims": int(d.numel()),
                     "learning_rate": float(alg.learning_rate)})
    return rows


def fitted_checkpoint(export: str, config: dict, num_envs: int, seed: int, iterations: int, path: str) -> str:
    """A training checkpoint at ``path`` made from an inference ``export`` and its training ``config`` (completed
    from today's ``cfg/``, ``alas.config.completed_config``): the run rebuilt on CPU with ``num_envs`` worlds and the whole
    layout pool, the export's actor, and a critic fitted for ``iterations`` rollouts + updates while the actor gets
    no gradient (fixed step size). Returns ``path``."""
    import tempfile

    from omegaconf import OmegaConf

    import alas.train
    from alas.algos.export import load_inference
    from alas.config import completed_config
    from alas.algos.ppo import collect_rollout
    from alas.envs import make_env

    cfg = completed_config(config)
    cfg.device, cfg.num_envs, cfg.task.curriculum_start = "cpu", num_envs, 1.0
    torch.manual_seed(seed)
    env = make_env(cfg, num_envs, "cpu", seed)
    with tempfile.TemporaryDirectory() as log_dir:
        runner = alas.train.make_runner(cfg, env, log_dir=log_dir, device="cpu",
                                        run_cfg=OmegaConf.to_container(cfg, resolve=True))
        alg = runner.alg
        alg.actor.load_state_dict(load_inference(export).state_dict())
        schedule = alg.schedule
        alg.schedule = "fixed"
        alg.actor.requires_grad_(False)
        steps, obs = runner.cfg["num_steps_per_env"], env.get_observations()
        for i in range(iterations):
            obs = collect_rollout(alg, env, obs, steps)
            losses = alg.update()
            print(f"critic fit {i + 1}/{iterations}: value loss {losses['value']:.4g}")
        alg.actor.requires_grad_(True)
        alg.schedule = schedule
        runner.save(path)
    return path


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", help="training checkpoint (model_<it>.pt or a gpu_job resume.pt)")
    p.add_argument("--num-envs", type=int, default=256)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--warmup-rollouts", type=int, default=10)
    p.add_argument("--updates", type=int, default=3)
    p.add_argument("--entropy-coef", type=float, nargs="+", default=None,
                   help="coefficients to train with (default: the checkpoint's, then 0)")
    p.add_argument("--critic-fit", type=int, default=15,
                   help="iterations fitting the critic first when the checkpoint is an inference export")
    p.add_argument("--out", default=None, help="write the report as JSON here")
    a = p.parse_args(argv)
    from alas.eval.run import inspect_policy

    source = inspect_policy(a.checkpoint)
    if source.kind == "export":
        a.checkpoint = fitted_checkpoint(a.checkpoint, source.config, a.num_envs, a.seed, a.critic_fit,
                                         (a.out or "std_drift") + ".fitted.pt")

    import alas.train
    from alas.algos.ppo import collect_rollout

    report = {}
    coefs = a.entropy_coef
    for i in range(len(coefs) if coefs else 2):
        cfg, env, runner = alas.train.runner_from_checkpoint(a.checkpoint, a.num_envs, a.seed)
        alg = runner.alg
        if coefs is None:
            coefs = [float(alg.entropy_coef), 0.0]
        c = float(coefs[i])
        alg.entropy_coef = c
        steps = runner.cfg["num_steps_per_env"]
        obs = env.get_observations()
        if a.warmup_rollouts:
            obs = collect_rollout(alg, env, obs, steps, a.warmup_rollouts - 1)
            alg.storage.clear()
        start = float(std_of(alg).mean())
        report[c] = {"std_start": start, "updates": drift(alg, env, obs, steps, a.updates)}
        print(f"\n{a.checkpoint}: {cfg.model.name}, iteration {runner.current_learning_iteration}, {a.num_envs} worlds, "
              f"{a.warmup_rollouts} warm-up rollouts; entropy_coef {c:g}, std {start:.4f} at the start")
        for k, r in enumerate(report[c]["updates"], 1):
            print(f"  update {k}: std {r['std']:.4f} (mean change {r['mean_change']:+.2e}, grew in {r['dims_grown']} "
                  f"of {r['dims']}), step size {r['learning_rate']:.2e}")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"checkpoint": a.checkpoint, "num_envs": a.num_envs, "warmup_rollouts": a.warmup_rollouts,
                       "by_entropy_coef": {str(c): r for c, r in report.items()}}, f, indent=2)


if __name__ == "__main__":
    main()
