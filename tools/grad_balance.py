"""Which loss term moves which parameters: per-term gradient norms of a checkpoint's PPO mini-batches, on CPU.

Loads a training checkpoint (any model; ALAS models in the checkpoint's stage), rolls its own stochastic policy
for one rollout (``num_steps_per_env`` steps) in the training env on ``--num-envs`` worlds, computes returns, and
for each of the rollout's mini-batches takes the gradient of every weighted loss term separately (surrogate,
value_loss_coef * value, -entropy_coef * entropy, and the stage's auxiliary terms) with respect to parameter groups:

- ``actor:<child>``: the actor's top-level submodules (ALAS: encoders, projections, fusion, transformer, heads);
- ``critic``: the critic's own parameters.

It prints, per group, the norm of each term's gradient (mean over mini-batches), the cosine between the surrogate's
and the value's gradients where both reach the group, and the factor by which PPO's ``clip_grad_norm_`` on the
actor's parameters scales that mini-batch's whole actor gradient (1 = no clipping).

    python tools/grad_balance.py runs/follow_alas/model_711.pt --num-envs 64

Why: with ``model.critic=shared`` the value loss back-propagates into the actor's trunk, and the actor's gradient
is clipped as one vector (rsl_rl clips the actor's and critic's parameters separately); if the value term dominates
the trunk's gradient, the trunk follows the critic and the policy term barely moves it.
"""

from __future__ import annotations

import argparse
import copy
import json
from collections import defaultdict

import torch


def param_groups(alg) -> dict[str, list[tuple[str, torch.nn.Parameter]]]:
    """Trainable parameters by group: actor children, then the critic's own (shared trunk counted once, in actor)."""
    groups: dict[str, list] = defaultdict(list)
    actor_ids = set()
    for name, p in alg.actor.named_parameters():
        if p.requires_grad:
            groups[f"actor:{name.split('.')[0]}"].append((name, p))
            actor_ids.add(id(p))
    for name, p in alg.critic.named_parameters():
        if p.requires_grad and id(p) not in actor_ids:
            groups["critic"].append((name, p))
    return dict(groups)


def std_parameter(actor) -> tuple[str | None, torch.nn.Parameter | None]:
    """The actor's learnable Gaussian std parameter (rsl_rl ``GaussianDistribution``), or (None, None)."""
    for name, p in actor.named_parameters():
        if name.endswith(("std_param", "log_std_param")) and p.requires_grad:
            return name, p
    return None, None


def std_value(actor) -> torch.Tensor:
    """The action std per dimension, (A,), whichever space the parameter lives in."""
    name, p = std_parameter(actor)
    return p.detach().exp() if name.endswith("log_std_param") else p.detach()


def term_weights(alg) -> dict[str, float]:
    """How each named term of ``_minibatch_loss`` enters the loss (extras are added already weighted)."""
    return {"surrogate": 1.0, "value": float(alg.value_loss_coef), "entropy": -float(alg.entropy_coef)}


def balance(alg, batches, max_grad_norm: float) -> dict:
    """Per group and term: mean gradient norm over ``batches``; surrogate/value cosine; actor clip factors."""
    groups = param_groups(alg)
    names = list(groups)
    flat = [p for g in names for _, p in groups[g]]
    sizes = [len(groups[g]) for g in names]
    norms: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    cosines: dict[str, list[float]] = defaultdict(list)
    clip = []
    actor_params = [p for p in alg.actor.parameters() if p.requires_grad]
    std_name, std_p = std_parameter(alg.actor)
    std_at = next((k for k, q in enumerate(flat) if q is std_p), None)
    push: dict[str, list[torch.Tensor]] = defaultdict(list)  # per term: -grad of the std parameter, (A,) per batch
    for batch in batches:
        loss, terms = alg._minibatch_loss(copy.copy(batch))
        weights = term_weights(alg)
        per_term = {}
        for t, v in terms.items():
            w = weights.get(t, 1.0)  # extra_losses terms are already weighted
            if not v.requires_grad or w == 0.0:
                continue
            grads = torch.autograd.grad(w * v, flat, retain_graph=True, allow_unused=True)
            per_term[t] = grads
            if std_at is not None and grads[std_at] is not None:
                push[t].append(-grads[std_at].detach().clone())
        # the actor's clipped vector: the gradient of the whole loss restricted to the actor's parameters
        total = torch.autograd.grad(loss, actor_params, allow_unused=True)
        tn = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in total if g is not None]))
        clip.append(min(1.0, max_grad_norm / (float(tn) + 1e-6)))
        i = 0
        for g, n in zip(names, sizes):
            sl = slice(i, i + n)
            i += n
            vecs = {}
            for t, grads in per_term.items():
                gs = [x.flatten() for x in grads[sl] if x is not None]
                if gs:
                    vecs[t] = torch.cat(gs)
                    norms[g][t].append(float(torch.linalg.vector_norm(vecs[t])))
            if "surrogate" in vecs and "value" in vecs:
                cosines[g].append(float(torch.nn.functional.cosine_similarity(vecs["surrogate"], vecs["value"], 0)))
    mean = lambda xs: sum(xs) / len(xs)  # noqa: E731
    std_report = None
    if push:
        per_term_mean = {t: torch.stack(v).mean(0) for t, v in push.items()}  # (A,) mean over mini-batches
        total = sum(per_term_mean.values())
        std_report = {"param": std_name, "std_mean": float(std_value(alg.actor).mean()),
                      "push_mean": {t: float(v.mean()) for t, v in per_term_mean.items()},
                      "push_total_mean": float(total.mean()),
                      "dims_growing": int((total > 0).sum()), "dims": int(total.numel())}
    return {
        "std_drift": std_report,
        "groups": {g: {"params": sum(p.numel() for _, p in groups[g]),
                       "grad_norm": {t: mean(v) for t, v in norms[g].items()},
                       "cos_surrogate_value": mean(cosines[g]) if cosines[g] else None} for g in names},
        "actor_clip_factor": {"mean": mean(clip), "min": min(clip), "max": max(clip)},
        "mini_batches": len(clip),
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", help="training checkpoint (model_<it>.pt or a gpu_job resume.pt)")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--warmup-rollouts", type=int, default=2,
                   help="rollouts played first (not measured), so that the worlds are past their reset states")
    p.add_argument("--out", default=None, help="write the report as JSON here")
    a = p.parse_args(argv)

    import alas.train
    from alas.algos.ppo import collect_rollout
    from alas.algos.stages import StagePPO

    # CPU, fp32: the gradients' directions, not bf16's rounding, are asked
    cfg, env, runner = alas.train.runner_from_checkpoint(a.checkpoint, a.num_envs, a.seed)
    alg = runner.alg
    collect_rollout(alg, env, env.get_observations(), runner.cfg["num_steps_per_env"], a.warmup_rollouts)
    if isinstance(alg, StagePPO):
        alg.attach_self_targets()  # what StagePPO.update adds before PPO's loop
    batches = list(alg.storage.mini_batch_generator(alg.num_mini_batches, 1))
    report = balance(alg, batches, float(alg.max_grad_norm))
    report.update(checkpoint=a.checkpoint, model=cfg.model.name, stage=getattr(alg, "stage", None),
                  iteration=runner.current_learning_iteration, num_envs=a.num_envs)
    terms = sorted({t for g in report["groups"].values() for t in g["grad_norm"]},
                   key=lambda t: ("surrogate", "value", "entropy").index(t) if t in ("surrogate", "value", "entropy")
                   else 3)
    print(f"\n{a.checkpoint}: {cfg.model.name}, stage {report['stage']}, iteration {report['iteration']}, "
          f"{a.num_envs} worlds, {report['mini_batches']} mini-batches; gradient norm of each weighted term")
    print(f"{'group':<26}{'params':>9}" + "".join(f"{t[:12]:>13}" for t in terms) + f"{'cos(surr,val)':>15}")
    for g, r in report["groups"].items():
        cos = r["cos_surrogate_value"]
        print(f"{g:<26}{r['params']:>9}" + "".join(f"{r['grad_norm'].get(t, float('nan')):>13.2e}" for t in terms)
              + (f"{cos:>15.3f}" if cos is not None else f"{'-':>15}"))
    c = report["actor_clip_factor"]
    print(f"actor clip factor (max_grad_norm {alg.max_grad_norm}): mean {c['mean']:.3f}, min {c['min']:.3f}, "
          f"max {c['max']:.3f}")
    d = report["std_drift"]
    if d:
        print(f"std drift ({d['param']}, mean std {d['std_mean']:.3f}): mean push per dimension (-grad, > 0 grows it) "
              + ", ".join(f"{t} {v:+.2e}" for t, v in d["push_mean"].items())
              + f"; total {d['push_total_mean']:+.2e}, growing in {d['dims_growing']} of {d['dims']} dimensions")
    if a.out:
        with open(a.out, "w") as f:
            json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
