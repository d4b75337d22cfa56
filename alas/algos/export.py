"""Inference-only policy export: fp16 weights, fp32 buffers (normalisers), rebuild recipe.

File contents (``torch.save`` dict, no optimizer, no critic):
    ``format``       ``"alas-inference"``
    ``version``      :data:`EXPORT_VERSION`
    ``constructor``  a picklable recipe (``class_name`` plus whatever the loader
                     needs, e.g. kwargs and observation shapes)
    ``state_dict``   parameters in float16, buffers (normaliser mean/std, counts)
                     unchanged, so normalisation keeps fp32 precision; without the
                     submodules the actor lists in ``training_only`` (pre-training
                     decoders and predictors: the action never depends on them)

The rsl_rl recipe written by :func:`rsl_rl_constructor` is rebuilt by
:func:`load_inference`; other models can store their own recipe and loader.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn
from rsl_rl.utils import resolve_callable, resolve_class
from tensordict import TensorDict

EXPORT_VERSION = 1


def _training_only(actor: nn.Module, key: str) -> bool:
    """Whether state-dict ``key`` belongs to a submodule ``actor`` lists in ``training_only``."""
    return key.split(".")[0] in getattr(actor, "training_only", ())


def export_inference(actor: nn.Module, path: str | os.PathLike, constructor: dict[str, Any]) -> int:
    """Write ``actor``'s weights (parameters as fp16) and ``constructor`` to ``path``; return the size in bytes."""
    params = {name for name, _ in actor.named_parameters()}
    state = {
        k: (v.detach().to("cpu", torch.float16) if k in params and v.is_floating_point() else v.detach().cpu())
        for k, v in actor.state_dict().items()
        if not _training_only(actor, k)
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(
        {"format": "alas-inference", "version": EXPORT_VERSION, "constructor": constructor, "state_dict": state}, tmp
    )
    os.replace(tmp, path)
    return path.stat().st_size


def rsl_rl_constructor(actor_cfg: dict, obs: TensorDict, obs_groups: dict, output_dim: int) -> dict[str, Any]:
    """Recipe for an rsl_rl-style model ``cls(obs, obs_groups, "actor", output_dim, **kwargs)``."""
    kwargs = dict(actor_cfg)
    cls = kwargs.pop("class_name")
    return {
        "class_name": cls if isinstance(cls, str) else f"{cls.__module__}:{cls.__qualname__}",
        "kwargs": kwargs,
        "obs_groups": {k: list(v) for k, v in obs_groups.items()},
        "obs_shapes": {k: list(obs[k].shape[1:]) for k in obs.keys()},
        "obs_dtypes": {k: str(obs[k].dtype).removeprefix("torch.") for k in obs.keys()},
        "output_dim": int(output_dim),
    }


def load_inference(path: str | os.PathLike, device: str = "cpu") -> nn.Module:
    """Rebuild an exported rsl_rl-style actor in float32 eval mode on ``device``."""
    blob = torch.load(path, map_location="cpu", weights_only=False)
    if blob.get("format") != "alas-inference" or blob.get("version") != EXPORT_VERSION:
        raise ValueError(f"{path} is not an ALAS inference export of version {EXPORT_VERSION}")
    c = blob["constructor"]
    obs = TensorDict(
        {k: torch.zeros(1, *s, dtype=getattr(torch, c["obs_dtypes"][k])) for k, s in c["obs_shapes"].items()},
        batch_size=[1],
    )
    actor = resolve_callable(c["class_name"])(obs, c["obs_groups"], "actor", c["output_dim"], **c["kwargs"])
    missing, unexpected = actor.load_state_dict(
        {k: v.float() if v.dtype == torch.float16 else v for k, v in blob["state_dict"].items()}, strict=False
    )
    missing = [k for k in missing if not _training_only(actor, k)]
    if missing or unexpected:
        raise ValueError(
            f"{path} does not fit {c['class_name']}: missing weights {missing[:5]}, unexpected {unexpected[:5]}"
        )
    return actor.to(device).eval()


def actor_from_checkpoint(state: dict, obs: TensorDict, path: str | os.PathLike) -> nn.Module:
    """The actor of a loaded training checkpoint ``state`` (from ``alas.algos.checkpoint.load_checkpoint(path)``),
    built for ``obs`` from the actor config in its signature, with its weights (on CPU, train mode).
    ``CheckpointError`` names ``path`` when the weights do not fit that config."""
    from alas.algos.checkpoint import CheckpointError

    sig = state["signature"]
    cls, kwargs = resolve_class(sig["actor"])  # a deep copy: constructors may consume nested configs
    try:
        actor = cls(obs, sig["obs_groups"], "actor", sig["num_actions"], **kwargs)
        actor.load_state_dict(state["actor_state_dict"])
    except (RuntimeError, KeyError, ValueError, TypeError) as e:
        raise CheckpointError(f"checkpoint {path} does not fit its own actor config: {e}") from e
    return actor


def export_checkpoint(src: str | os.PathLike, dst: str | os.PathLike) -> int:
    """The export ``alas.train`` writes at the end of a run, made from training checkpoint ``src``: the actor to
    ``dst``, the checkpoint's resolved training config to ``config.yaml`` beside it (where ``alas.eval`` and
    ``alas.play`` look for it). Returns the export's size in bytes; ``CheckpointError`` names a bad ``src``."""
    from omegaconf import OmegaConf

    from alas.algos.checkpoint import load_checkpoint

    state = load_checkpoint(src)
    sig = state["signature"]
    # the actor reads only its groups' shapes: zeros of one world stand in for an env's observations
    obs = TensorDict({g: torch.zeros(1, *shape) for g, shape in sig["obs_shapes"].items()}, batch_size=[1])
    actor = actor_from_checkpoint(state, obs, src)
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    size = export_inference(
        actor.eval(), dst, rsl_rl_constructor(sig["actor"], obs, sig["obs_groups"], sig["num_actions"])
    )
    OmegaConf.save(OmegaConf.create(state["config"]), dst.parent / "config.yaml")
    return size
