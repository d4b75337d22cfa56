"""How much one PPO update improves its own objective per unit of policy change, at fixed step sizes, on CPU.

Loads a training checkpoint (any model; ALAS models in the checkpoint's stage), rolls its own stochastic policy for
one rollout in the training env on ``--num-envs`` worlds and computes the returns, as ``tools/grad_balance.py``
does. Then, for each ``--lr``, from the checkpoint's weights and Adam state every time and on that same rollout,
it runs one ``update()`` (epochs x mini-batches, KL-adaptive schedule off) and measures on the whole rollout:

- ``kl``: mean KL(old || new) of the action distributions;
- ``gain``: mean ``ratio * A`` minus mean ``A`` (the unclipped surrogate's improvement, advantage units);
- ``clipped_gain``: the same for PPO's clipped objective; ``clip_frac``: share of samples with ``|ratio - 1| > clip``.

The actor's normaliser statistics are not updated (``update()`` would): the change measured is the gradient step's.

Two policies whose updates reach the same KL can gain very differently: the gain per KL says how much of a step's
policy change goes where the advantages point. ``--train`` restricts the update to some of the actor's top-level
submodules (the others keep their weights) to see which parts spend the KL.

    python tools/update_gain.py runs/follow_alas/model_653.pt --lr 1e-5 3e-5 [--train head distribution]
"""

from __future__ import annotations

import argparse
import copy
import json

import torch


def measure(alg) -> dict[str, float]:
    """KL, gain, clipped gain and clip fraction of ``alg``'s current actor against its storage's rollout."""
    batch = next(alg.storage.mini_batch_generator(1, 1))
    with torch.inference_mode(), alg._autocast():
        alg.actor(batch.observations, stochastic_output=True)
        log_prob = alg.actor.get_output_log_prob(batch.actions)
        kl = alg.actor.get_kl_divergence(batch.old_distribution_params, alg.actor.output_distribution_params).mean()
    alg.take_actor_features()  # release what the forward kept
    adv = batch.advantages.squeeze(-1)
    ratio = torch.exp(log_prob - batch.old_actions_log_prob.squeeze(-1))
    clipped = torch.min(ratio * adv, ratio.clamp(1 - alg.clip_param, 1 + alg.clip_param) * adv)
    return {"kl": float(kl), "gain": float((ratio * adv).mean() - adv.mean()),
            "clipped_gain": float(clipped.mean() - adv.mean()),
            "clip_frac": float(((ratio - 1).abs() > alg.clip_param).float().mean())}


def update_gain(alg, lrs: list[float], train: list[str] | None = None, seed: int = 0) -> dict[float, dict]:
    """For each step size: one update from the same weights / Adam state / rollout, then :func:`measure`.

    ``train``: the actor's top-level submodule names the update may change (None: all that the stage trains).
    The actor's observation-normaliser update at the end of ``update()`` is skipped, so the measured change is the
    gradient step's alone. The actor, critic and optimizer states are restored afterwards; the storage keeps the
    rollout."""
    saved = {k: copy.deepcopy(getattr(alg, k).state_dict()) for k in ("actor", "critic", "optimizer")}
    saved_grad = {id(p): p.requires_grad for p in alg.actor.parameters()}
    schedule = alg.schedule
    if train is not None:
        names = dict(alg.actor.named_children())
        unknown = sorted(set(train) - set(names))
        if unknown:
            raise SystemExit(f"--train: {unknown} are not submodules of the actor (have {sorted(names)})")
        for n, m in names.items():
            if n not in train:
                m.requires_grad_(False)
    out = {}
    alg.actor.update_normalization = lambda obs: None  # instance attribute: shadows the method until deleted
    try:
        alg.schedule = "fixed"
        for lr in lrs:
            for k, v in saved.items():
                getattr(alg, k).load_state_dict(v)
            alg.learning_rate = lr
            alg.apply_learning_rate()  # StagePPO: stage 1's encoder group keeps its own step
            torch.manual_seed(seed)  # the same mini-batch order for every step size
            stats = alg.update()  # rewinds the storage's write cursor; the rollout's data stay
            out[lr] = measure(alg) | {"surrogate_logged": float(stats.get("surrogate", float("nan")))}
    finally:
        del alg.actor.update_normalization
        alg.schedule = schedule
        for k, v in saved.items():
            getattr(alg, k).load_state_dict(v)
        for p in alg.actor.parameters():
            p.requires_grad_(saved_grad[id(p)])
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", help="training checkpoint (model_<it>.pt or a gpu_job resume.pt)")
    p.add_argument("--num-envs", type=int, default=256)
    p.add_argument("--lr", type=float, nargs="+", default=[1e-5, 3e-5, 1e-4])
    p.add_argument("--train", nargs="+", default=None, help="actor submodules the update may change (default: all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--warmup-rollouts", type=int, default=2, help="rollouts played first (not measured)")
    p.add_argument("--bf16", action="store_true", help="bf16 autocast as in algo.use_mixed_precision (default fp32)")
    p.add_argument("--out", default=None, help="write the report as JSON here")
    a = p.parse_args(argv)

    import alas.train
    from alas.algos.ppo import collect_rollout

    cfg, env, runner = alas.train.runner_from_checkpoint(a.checkpoint, a.num_envs, a.seed, a.bf16)
    alg = runner.alg
    collect_rollout(alg, env, env.get_observations(), runner.cfg["num_steps_per_env"], a.warmup_rollouts)
    report = update_gain(alg, a.lr, a.train, a.seed)
    print(f"\n{a.checkpoint}: {cfg.model.name}, stage {getattr(alg, 'stage', None)}, iteration "
          f"{runner.current_learning_iteration}, {a.num_envs} worlds x {runner.cfg['num_steps_per_env']} steps, "
          f"trained: {a.train or 'all'}")
    print(f"{'lr':>9}{'KL':>10}{'gain':>10}{'clipped':>10}{'clip frac':>11}{'gain/KL':>10}")
    for lr, r in report.items():
        print(f"{lr:>9.1e}{r['kl']:>10.4f}{r['gain']:>10.4f}{r['clipped_gain']:>10.4f}{r['clip_frac']:>11.3f}"
              f"{r['gain'] / max(r['kl'], 1e-12):>10.2f}")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"checkpoint": a.checkpoint, "model": cfg.model.name, "train": a.train, "num_envs": a.num_envs,
                       "results": {str(k): v for k, v in report.items()}}, f, indent=2)


if __name__ == "__main__":
    main()
