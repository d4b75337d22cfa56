"""Start a new run's actor from a trained one: its weights, action std and observation normalisers.

The action std is clamped into this run's range (``+model.max_std``): a source trained with more noise starts at
the cap (rsl_rl clamps the std, so a run with the cap keeps it at most there).

``init_from=<export or checkpoint>`` (``cfg/config.yaml``) gives a skill, or a long task, the gait another run has
learned (e.g. Carry or LH1 from the Follow policy) instead of random weights. The critic, the optimiser and the
iteration count start fresh: the new task's values differ.

Normalisers (rsl_rl ``EmpiricalNormalization``) keep the source's statistics with two changes, so that the new
task's observations are neither blown up nor frozen out:

* features the source never saw vary (std below ``DEAD_STD``: e.g. the box's pose in a Follow run) get mean 0 and
  std 1, so a new task's non-zero values enter at their own scale instead of divided by ~0;
* the sample count is capped at ``COUNT_CAP``, so the running statistics move to the new task's distribution within
  a few PPO iterations instead of being outweighed by the source run's tens of millions of samples.
"""

from __future__ import annotations

import os

import torch
import torch.nn as nn
from rsl_rl.modules import EmpiricalNormalization
from rsl_rl.modules.distribution import GaussianDistribution

DEAD_STD = 1e-3  # a feature whose std stayed below this never carried information in the source run
COUNT_CAP = 1_000_000  # samples the source's statistics count for (4,096 worlds x 24 steps: ~10 iterations)


def source_actor_state(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """The actor state dict (fp32) of an inference export (``policy_inference.pt``) or a training checkpoint
    (``model_<it>.pt``, full or slim). ``CheckpointError`` names ``path`` when it is neither."""
    from alas.algos.checkpoint import MAGIC, CheckpointError, load_checkpoint

    if not os.path.isfile(path):
        raise CheckpointError(f"init_from={path}: no such file (an inference export or a training checkpoint)")
    with open(path, "rb") as f:
        checkpoint = f.read(len(MAGIC)) == MAGIC
    if checkpoint:
        state = load_checkpoint(path)["actor_state_dict"]
    else:
        blob = torch.load(path, map_location="cpu", weights_only=False)
        if not (isinstance(blob, dict) and blob.get("format") == "alas-inference"):
            raise CheckpointError(f"init_from={path}: neither an ALAS inference export nor a training checkpoint")
        state = blob["state_dict"]
    return {k: v.float() if v.dtype == torch.float16 else v for k, v in state.items()}


def warm_start(actor: nn.Module, path: str | os.PathLike) -> int:
    """Load the actor of ``path`` into ``actor`` (in place) and adapt its normalisers (module docstring); return the
    number of normaliser features reset to mean 0, std 1.

    Raises ``CheckpointError`` naming ``path`` and the keys when the source's actor has another structure or size
    (another model, or observations of another width).
    """
    from alas.algos.checkpoint import CheckpointError

    src = source_actor_state(path)
    own = actor.state_dict()
    training_only = tuple(f"{m}." for m in getattr(actor, "training_only", ()))
    needed = {k for k in own if not k.startswith(training_only)}
    missing = sorted(needed - src.keys())
    unexpected = sorted(src.keys() - own.keys())
    wrong = sorted(k for k in needed & src.keys() if src[k].shape != own[k].shape)
    if missing or unexpected or wrong:
        raise CheckpointError(
            f"init_from={path}: its actor does not fit this run's: missing {missing[:5]}, unexpected "
            f"{unexpected[:5]}, other shapes {[(k, tuple(src[k].shape), tuple(own[k].shape)) for k in wrong[:5]]}"
            " (the same model and observation settings are needed)"
        )
    merged = {k: (src[k] if k in src else v) for k, v in own.items()}
    reset = 0
    for name, module in actor.named_modules():
        if not isinstance(module, EmpiricalNormalization):
            continue
        p = f"{name}." if name else ""
        dead = merged[p + "_std"] < DEAD_STD  # (1, d)
        reset += int(dead.sum())
        merged[p + "_mean"] = torch.where(dead, torch.zeros_like(merged[p + "_mean"]), merged[p + "_mean"])
        for key in ("_var", "_std"):
            merged[p + key] = torch.where(dead, torch.ones_like(merged[p + key]), merged[p + key])
        merged[p + "count"] = merged[p + "count"].clamp(max=COUNT_CAP)
    actor.load_state_dict(merged)
    with torch.no_grad():
        for module in actor.modules():
            if isinstance(module, GaussianDistribution):
                if module.std_type == "scalar":
                    module.std_param.clamp_(*module.std_range)
                else:
                    module.log_std_param.clamp_(*module.log_std_range)
    return reset
