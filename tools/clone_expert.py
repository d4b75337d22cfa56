"""Behaviour cloning of a fixed expert by the ALAS network and the MLP: how fast each fits the same actions, on CPU.

1. Roll ``--expert`` (a checkpoint or inference export trained on ``--task``; Gaussian action noise ``--noise``)
   for ``--rollout-steps`` control steps in ``--num-envs`` worlds of the training pool; the target of every
   observation is the expert's deterministic action on it. Held-out: as many worlds of the held-out layouts
   (seed + 1), ``--heldout-steps`` steps.
2. Each ``--variants`` entry fits those targets with Adam (``--lr``, ``--steps`` steps of ``--batch`` windows, MSE):

   - ``scratch``: a fresh ALAS actor (``cfg/model/alas.yaml`` plus ``--override``s), everything trained;
   - ``frozen_stage1``: the same network with the encoders (and observation normalisers) of ``--checkpoint``'s
     stage-1 reference weights, frozen, and everything after them fresh: what stage 2 starts from;
   - ``mlp``: a fresh ``cfg/model/mlp.yaml`` actor;
   - ``tokenhsi``: a fresh ``cfg/model/tokenhsi.yaml`` actor.

   Normalisers of fresh actors are fitted to the training data once and then stay fixed.
3. Reports the action MSE on a slice of the training data and on the held-out data, against the targets' variance.

    python tools/clone_expert.py --expert data/checkpoints/follow_mlp/policy_inference.pt \\
        --checkpoint runs/follow_alas/model_653.pt --variants frozen_stage1 scratch mlp

Supervised, so not PPO: it separates "can this network represent and quickly fit the policy from these inputs"
from what PPO's noisy gradients add.
"""

from __future__ import annotations

import argparse
import copy
import json
import time

import torch

VARIANTS = ("scratch", "frozen_stage1", "mlp", "tokenhsi")
MODEL_OF = {"scratch": "alas", "frozen_stage1": "alas", "mlp": "mlp", "tokenhsi": "tokenhsi"}
"""The model config (``cfg/model/<name>.yaml``) each variant builds."""


def roll(env, expert, steps: int, noise: float):
    """Observations (steps * N rows) and the expert's deterministic actions on them, the expert acting with
    Gaussian noise ``noise`` (:func:`alas.algos.ppo.noisy_rollout`)."""
    from alas.algos.ppo import noisy_rollout

    seen, targets, _, _ = noisy_rollout(env, expert, steps, noise)
    return seen.flatten(0, 1), targets.flatten(0, 1)


def mse(actor, obs, target, chunk: int = 1024) -> float:
    """Mean over rows and action dimensions of (actor(obs) - target)^2, in chunks."""
    with torch.no_grad():
        err = [(actor(obs[i:i + chunk]) - target[i:i + chunk]).pow(2).mean(-1) for i in range(0, len(target), chunk)]
    return float(torch.cat(err).mean())


def fit(actor, obs, target, steps: int, batch: int, lr: float, log=print) -> None:
    """Adam on the MSE of ``actor``'s trainable parameters."""
    opt = torch.optim.Adam([p for p in actor.parameters() if p.requires_grad], lr=lr)
    for k in range(steps):
        idx = torch.randint(0, len(target), (batch,))
        loss = (actor(obs[idx]) - target[idx]).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if k % 200 == 0:
            log(f"  step {k}: train mse {loss.item():.4f}")


def prepare(variant: str, fresh, obs, env, checkpoint: str | None):
    """The actor ``variant`` starts from: a copy of ``fresh`` (a new actor of the variant's model), with
    ``frozen_stage1`` the encoders and normalisers of ``checkpoint``'s stage-1 reference, frozen; otherwise its
    normalisers fitted to ``obs``. Normalisers stay fixed afterwards."""
    from alas.eval.probes import stage1_encoders
    from alas.eval.run import inspect_policy, load_policy

    actor = copy.deepcopy(fresh).train()
    if variant == "frozen_stage1":
        src = load_policy(inspect_policy(checkpoint), env.get_observations(), env.num_actions, "cpu")
        ref = stage1_encoders(src, checkpoint, "cpu")
        actor.normalizer.load_state_dict(ref.normalizer.state_dict())
        for key, enc in actor.encoders().items():
            enc.load_state_dict(ref.encoders()[key].state_dict())
            enc.requires_grad_(False)
    else:
        actor.update_normalization(obs)
    if hasattr(actor, "freeze_normalizers"):  # (rsl_rl's MLP normaliser updates only in update_normalization)
        actor.freeze_normalizers(True)
    return actor


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--expert", required=True, help="policy whose deterministic actions are the targets")
    p.add_argument("--checkpoint", default=None, help="ALAS training checkpoint past stage 1 (frozen_stage1)")
    p.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    p.add_argument("--task", default="follow")
    p.add_argument("--lr", type=float, default=5e-4)
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--batch", type=int, default=512)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--rollout-steps", type=int, default=300)
    p.add_argument("--heldout-steps", type=int, default=200)
    p.add_argument("--noise", type=float, default=0.3)
    p.add_argument("--override", nargs="*", default=[], help="Hydra overrides of the ALAS model config")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="write the results as JSON here")
    a = p.parse_args(argv)
    if "frozen_stage1" in a.variants and a.checkpoint is None:
        raise SystemExit("--variants frozen_stage1 needs --checkpoint (an ALAS training checkpoint past stage 1)")

    import alas.config
    import alas.train
    from alas.envs import make_env
    from alas.eval.run import inspect_policy, load_policy

    torch.manual_seed(a.seed)
    results = {}
    for model in dict.fromkeys(MODEL_OF.values()):
        wanted = [v for v in a.variants if MODEL_OF[v] == model]
        if not wanted:
            continue
        cfg = alas.config.compose_config([f"task={a.task}", f"model={model}", "device=cpu", f"num_envs={a.num_envs}",
                                         *(a.override if model == "alas" else [])])
        env = make_env(cfg, a.num_envs, "cpu", a.seed)
        torch.manual_seed(a.seed)  # the same action noise, so both models' variants fit the same data
        expert = load_policy(inspect_policy(a.expert), env.get_observations(), env.num_actions, "cpu")
        obs, target = roll(env, expert, a.rollout_steps, a.noise)
        held = make_env(cfg, a.num_envs, "cpu", a.seed + 1, held_out=True)
        obs_h, target_h = roll(held, expert, a.heldout_steps, a.noise)
        fresh = alas.train.make_runner(cfg, env, log_dir=None, device="cpu").alg.actor
        for v in wanted:
            torch.manual_seed(a.seed)
            actor = prepare(v, fresh, obs, env, a.checkpoint)
            print(f"{v}:")
            t0 = time.time()
            fit(actor, obs, target, a.steps, a.batch, a.lr)
            results[v] = {"train_mse": mse(actor, obs[:8192], target[:8192]),
                          "heldout_mse": mse(actor, obs_h, target_h),
                          "target_var": float(target_h.var(0).mean()), "fit_s": round(time.time() - t0, 1),
                          "trainable_params": sum(q.numel() for q in actor.parameters() if q.requires_grad)}
    print(f"\nbehaviour cloning, {a.steps} Adam steps of {a.batch} windows at lr {a.lr:g}; action MSE "
          f"(held-out target variance {next(iter(results.values()))['target_var']:.3f})")
    print(f"{'variant':<16}{'trainable':>11}{'train MSE':>11}{'held-out MSE':>14}{'fit s':>8}")
    for v, r in results.items():
        print(f"{v:<16}{r['trainable_params']:>11}{r['train_mse']:>11.4f}{r['heldout_mse']:>14.4f}{r['fit_s']:>8.0f}")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"args": vars(a), "results": results}, f, indent=2)


if __name__ == "__main__":
    main()
