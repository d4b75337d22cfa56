"""Stage-1 encoder pre-training on a fixed policy's data, then the linear probes: the stage-1 design loop on CPU.

1. Roll ``--expert`` (a checkpoint or inference export of any model trained on ``--task``; Gaussian action noise
   ``--noise``) for ``--rollout-steps`` control steps in ``--num-envs`` worlds of the training pool.
2. For each ``--lr``: a fresh ALAS actor (``cfg/model/alas.yaml`` plus ``--override``s) whose normalisers are fitted
   to that data and frozen trains its pre-trained modules (encoders, decoder, predictor) with StagePPO's stage-1
   terms (L_env, L_self with the stop-gradient target re-encoded every ``--target-every`` steps, VICReg) for
   ``--steps`` Adam steps of ``--batch`` windows.
3. Probes (``alas.eval.probes``) on the expert's rollouts in held-out worlds, the same episodes for every ``--lr``
   (the env is rebuilt with the same seed and the expert acts deterministically).

    python tools/stage1_offline.py --expert data/checkpoints/follow_mlp/policy_inference.pt --lr 7.5e-5 1e-3

Not the training protocol (there the data come from the learning ALAS policy and PPO shares the update): a cheap
comparison of stage-1 settings on the same data.
"""

from __future__ import annotations

import argparse
import copy
import json
import time

import torch


def pretrain(alg, seq, last, dones, lr: float, steps: int, batch: int, target_every: int, log=print) -> dict:
    """Adam on the stage-1 terms of ``alg`` (a StagePPO in stage 1) over the windows of ``seq``; last terms."""
    from alas.algos.stages import pretrained_modules

    params = [p for m in pretrained_modules(alg.actor).values() for p in m.parameters()]
    opt = torch.optim.Adam(params, lr=lr)
    flat = seq.flatten(0, 1)
    terms = {}
    for k in range(steps):
        if k % target_every == 0:
            aux = alg._self_targets(seq, last, dones).flatten(0, 1)
        idx = torch.randint(0, flat.batch_size[0], (batch,))
        terms = alg._pretrain_terms(flat[idx], aux[idx])
        opt.zero_grad()
        sum(terms.values()).backward()
        opt.step()
        if k % 200 == 0 or k == steps - 1:
            log(f"  lr {lr:g} step {k}: " + ", ".join(f"{n} {v.item():.4f}" for n, v in terms.items()))
    return {n: v.item() for n, v in terms.items()}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--expert", required=True, help="policy whose rollouts are the data")
    p.add_argument("--task", default="follow")
    p.add_argument("--lr", type=float, nargs="+", default=[1e-3])
    p.add_argument("--steps", type=int, default=1000, help="Adam steps per --lr")
    p.add_argument("--batch", type=int, default=1024, help="windows per step")
    p.add_argument("--target-every", type=int, default=20, help="steps between L_self target re-encodings "
                   "(one PPO iteration's mini-batch steps at 5 epochs x 4 mini-batches)")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--rollout-steps", type=int, default=300)
    p.add_argument("--probe-steps", type=int, default=200)
    p.add_argument("--noise", type=float, default=0.3, help="std of the Gaussian noise on the expert's actions")
    p.add_argument("--tokens", choices=("last", "all"), default="last", help="latent tokens probed (alas.eval.probes)")
    p.add_argument("--override", nargs="*", default=[], help="Hydra overrides of the ALAS model / stages config")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="write the results as JSON here")
    a = p.parse_args(argv)

    import alas.config
    import alas.train
    from alas.algos.ppo import noisy_rollout
    from alas.envs import make_env
    from alas.eval import probes
    from alas.eval.run import inspect_policy, load_policy

    torch.manual_seed(a.seed)
    cfg = alas.config.compose_config([f"task={a.task}", "model=alas", "device=cpu", f"num_envs={a.num_envs}",
                                     *a.override])
    env = make_env(cfg, a.num_envs, "cpu", a.seed)
    expert = load_policy(inspect_policy(a.expert), env.get_observations(), env.num_actions, "cpu")
    t0 = time.time()
    seq, _, last, dones = noisy_rollout(env, expert, a.rollout_steps, a.noise)
    print(f"data: {a.rollout_steps} steps x {a.num_envs} worlds in {time.time() - t0:.0f} s, "
          f"{float(dones.float().mean()):.4f} of steps end an episode")
    base = alas.train.make_runner(cfg, env, log_dir=None, device="cpu").alg
    base.actor.update_normalization(seq.flatten(0, 1))
    base.actor.freeze_normalizers(True)
    results = {}
    for lr in a.lr:
        alg = copy.deepcopy(base)
        t0 = time.time()
        terms = pretrain(alg, seq, last, dones, lr, a.steps, a.batch, a.target_every)
        held = make_env(cfg, a.num_envs, "cpu", a.seed + 1, held_out=True)  # the same episodes for every lr
        report = probes.probe(probes.collect(held, expert, a.probe_steps, alg.actor, a.tokens))
        results[str(lr)] = {"terms": terms, "train_s": round(time.time() - t0, 1), "probes": report}
    nan = float("nan")
    print(f"\nstage-1 terms after {a.steps} steps of {a.batch} windows; probe R^2 on held-out worlds (in brackets: "
          + " / ".join(lab for _, lab in probes.REFERENCES) + ")")
    names = list(next(iter(results.values()))["terms"])
    cell = 12 + 8 * len(probes.REFERENCES)  # the probe (12), " (", n values of 5 with n - 1 " / ", ")"
    print(f"{'lr':>9}" + "".join(f"{t:>{len(t) + 2}}" for t in names) + "".join(f"{t:>{cell}}" for t in probes.PROBES))
    for lr, r in results.items():
        print(f"{float(lr):>9.1e}" + "".join(f"{r['terms'][t]:>{len(t) + 2}.4f}" for t in names)
              + "".join(f"{r['probes'][t]['r2_probe']:>12.3f} ("
                        + " / ".join(f"{r['probes'][t].get(k, nan):.3f}" for k, _ in probes.REFERENCES) + ")"
                        for t in probes.PROBES))
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"args": vars(a), "results": results}, f, indent=2)


if __name__ == "__main__":
    main()
