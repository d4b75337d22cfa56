"""Hardware-independent cost of one PPO mini-batch (forward + backward) per model, on CPU.

Collects one rollout of the real env (``--task``, ``--num-envs`` worlds, untrained policy), then runs one mini-batch
of the model's loss (stage ``--stage`` for the ALAS models, with its auxiliary terms) and its backward under
``torch.utils.flop_counter`` and a saved-tensor hook, and reports per window:

- MFLOP (matmuls, convolutions and attention, as counted by PyTorch's flop counter);
- aten ops dispatched (on a GPU each is at least one kernel, except cuDNN's fused GRU: on CPU the GRU is
  decomposed per time step, so this count over-states the GPU's);
- kB of tensors saved for the backward (an upper bound: a tensor saved twice counts twice).

    python tools/update_cost.py --model alas mlp --stage 1 [--override model.rnn_hidden_size=128]

These counts compare versions of the code or models without a GPU; the GPU's time per update is
``tools/bench_train.py``'s.
"""

from __future__ import annotations

import argparse
import copy

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import FlopCounterMode

import alas.config
import alas.train


class _OpCount(TorchDispatchMode):
    def __init__(self) -> None:
        super().__init__()
        self.count = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.count += 1
        return func(*args, **(kwargs or {}))


def cost(model: str, task: str, env, stage: int, seed: int, overrides: list[str] | tuple[str, ...] = ()) -> dict:
    from alas.algos.ppo import collect_rollout
    from alas.algos.runner import Runner
    from alas.algos.stages import StagePPO

    torch.manual_seed(seed)
    cfg = alas.config.compose_config([f"task={task}", f"model={model}", "device=cpu", f"num_envs={env.num_envs}",
                                     *overrides])
    runner = Runner(env, alas.train.build_train_cfg(cfg, env), log_dir=None, device="cpu")
    alg = runner.alg
    if hasattr(alg, "set_stage"):
        alg.set_stage(stage)
    collect_rollout(alg, env, env.get_observations(), runner.cfg["num_steps_per_env"])
    st = alg.storage
    if isinstance(alg, StagePPO):
        alg.attach_self_targets()  # what StagePPO.update adds before PPO's loop
    batch = next(st.mini_batch_generator(1, 1))
    windows = batch.observations.batch_size[0]
    saved = [0]

    def pack(t: torch.Tensor) -> torch.Tensor:
        saved[0] += t.numel() * t.element_size()
        return t

    ops = _OpCount()
    with FlopCounterMode(display=False) as flops, ops, torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        loss, terms = alg._minibatch_loss(copy.copy(batch))
        loss.backward()
    st.clear()
    return {"model": model, "stage": getattr(alg, "stage", None), "windows": windows,
            "mflop_per_window": flops.get_total_flops() / windows / 1e6, "aten_ops": ops.count,
            "saved_kb_per_window": saved[0] / windows / 1e3, "terms": sorted(terms)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="follow")
    p.add_argument("--model", nargs="+", default=["alas"])
    p.add_argument("--stage", type=int, default=1, choices=(1, 2, 3), help="ALAS models: this stage's losses")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--override", nargs="*", default=[], help="Hydra overrides for every --model (e.g. "
                   "model.rnn_hidden_size=128)")
    a = p.parse_args()
    from alas.envs import make_env

    env_cfg = alas.config.compose_config([f"task={a.task}", "device=cpu", "task.layout.pool_size=64"])
    env = make_env(env_cfg, a.num_envs, "cpu", a.seed)
    print(f"\none PPO mini-batch (forward + backward), task {a.task}, {a.num_envs} worlds x one rollout")
    print(f"{'model':<12}{'stage':>6}{'windows':>9}{'MFLOP/window':>14}{'aten ops':>10}{'saved kB/window':>17}")
    for model in a.model:
        r = cost(model, a.task, env, a.stage, a.seed, a.override)
        print(f"{r['model']:<12}{str(r['stage'] or '-'):>6}{r['windows']:>9}{r['mflop_per_window']:>14.1f}"
              f"{r['aten_ops']:>10}{r['saved_kb_per_window']:>17.0f}")


if __name__ == "__main__":
    main()
