"""Policy and value models for rsl_rl 5.5.1, and the registry the trainer builds them from.

``MODELS[name] = ModelSpec(actor_class)``; ``build_model_cfg(name, cfg)`` turns a complete flat model config
(every key of ``cfg/model/<name>.yaml``, where the values are set) into rsl_rl's ``actor`` / ``critic`` dicts plus
the ``algorithm`` keys the model needs. Flat config keys:

- ``critic``: critic choice, one of :data:`CRITICS` ("shared": value head on the ALAS trunk; "privileged": MLP on
  the current frame of every critic group; "window": MLP on the flattened windows);
- ``critic_<arg>``: argument ``<arg>`` of the critic class; ``critic_hidden_dims`` / ``critic_activation`` /
  ``critic_obs_normalization`` default to the actor's ``hidden_dims`` / ``activation`` / ``obs_normalization``;
- ``init_std``, ``std_type``, ``max_std``: the Gaussian action distribution (rsl_rl ``GaussianDistribution``,
  learnable std; ``max_std`` clamps it from above, rsl_rl's ``std_range``);
- ``name``: optional, must equal ``name``;
- anything else: an actor constructor argument.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping, Sequence
from typing import NamedTuple

from alas.models.alas_policy import ALASActor, ALASSharedCritic
from alas.models.mlp import WindowMLPModel
from alas.models.tokenhsi import TokenHSIActor


class ModelSpec(NamedTuple):
    """What a model name builds."""

    actor_class: type


CRITICS: dict[str, tuple[type, dict]] = {
    "shared": (ALASSharedCritic, {}),
    "privileged": (WindowMLPModel, {"window": "current", "obs_normalization": True}),
    "window": (WindowMLPModel, {"window": "flatten", "obs_normalization": True}),
}
"""Critic choice -> (class, fixed kwargs that user ``critic_*`` keys may override)."""

MODELS: dict[str, ModelSpec] = {
    "mlp": ModelSpec(WindowMLPModel),
    "alas": ModelSpec(ALASActor),
    "tokenhsi": ModelSpec(TokenHSIActor),
    "alas_a1": ModelSpec(ALASActor),  # the ablations differ from alas in cfg/model/alas_a*.yaml only
    "alas_a2": ModelSpec(ALASActor),
    "alas_a3": ModelSpec(ALASActor),
}
_REQUIRED = ("critic", "init_std")  # keys every model config has (alas.config.ModelConfig)


def class_path(cls: type) -> str:
    """``"module:Class"``, the form rsl_rl's ``resolve_class`` imports."""
    return f"{cls.__module__}:{cls.__qualname__}"


def _plain(value):
    """Hydra/OmegaConf containers -> dict / list (tuples become lists)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, Sequence) and not isinstance(value, str):
        return [_plain(v) for v in value]
    return value


def _check_kwargs(cls: type, kwargs: dict, what: str) -> None:
    accepted = set(inspect.signature(cls.__init__).parameters) - {"self", "obs", "obs_groups", "obs_set", "output_dim"}
    unknown = set(kwargs) - accepted
    if unknown:
        raise ValueError(f"Unknown {what} keys {sorted(unknown)} for {cls.__name__}; accepted: {sorted(accepted)}.")


def build_model_cfg(name: str, cfg: Mapping) -> dict:
    """Flat model config -> ``{"actor": {...}, "critic": {...}, "algorithm": {...}}`` for rsl_rl.

    ``actor`` / ``critic`` carry ``class_name`` ("module:Class") and the constructor kwargs; merge them into the
    runner config's ``actor`` / ``critic`` and ``algorithm`` into its ``algorithm`` dict (``share_cnn_encoders`` is
    popped by ``PPO.construct_algorithm`` and makes it hand ``actor.cnns`` to a shared critic).
    """
    spec = MODELS[name]
    kw = _plain(dict(cfg))
    missing = [k for k in _REQUIRED if k not in kw]
    if missing:
        raise ValueError(f"Model config for '{name}' lacks {missing}; cfg/model/{name}.yaml has every key.")
    if kw.pop("name", name) != name:
        raise ValueError(f"Config is for another model than '{name}'.")
    critic_name = kw.pop("critic")
    if critic_name not in CRITICS or (critic_name == "shared" and spec.actor_class is not ALASActor):
        raise ValueError(f"Critic '{critic_name}' is not available for model '{name}'.")
    distribution = {"class_name": "rsl_rl.modules.distribution:GaussianDistribution", "init_std": kw.pop("init_std")}
    if "std_type" in kw:
        distribution["std_type"] = kw.pop("std_type")
    if "max_std" in kw:
        max_std = float(kw.pop("max_std"))
        if not max_std > 0:
            raise ValueError(f"model.max_std={max_std}: expected a positive action std")
        distribution["std_range"] = (1e-6, max_std)
    critic_kw = {k[len("critic_") :]: kw.pop(k) for k in list(kw) if k.startswith("critic_")}
    critic_class, critic_fixed = CRITICS[critic_name]
    shared = {k: kw[k] for k in ("hidden_dims", "activation", "obs_normalization") if k in kw}
    critic_kw = {**critic_fixed, **shared, **critic_kw}
    _check_kwargs(spec.actor_class, kw, "actor")
    _check_kwargs(critic_class, critic_kw, "critic")
    return {
        "actor": {"class_name": class_path(spec.actor_class), **kw, "distribution_cfg": distribution},
        "critic": {"class_name": class_path(critic_class), **critic_kw},
        "algorithm": {"share_cnn_encoders": critic_name == "shared"},
    }


__all__ = [
    "ALASActor",
    "ALASSharedCritic",
    "CRITICS",
    "MODELS",
    "ModelSpec",
    "TokenHSIActor",
    "WindowMLPModel",
    "build_model_cfg",
    "class_path",
]
