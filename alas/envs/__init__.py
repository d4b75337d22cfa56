"""Environments: the humanoid, the batched simulator, the room, the skills and the plans."""

from __future__ import annotations


def make_env(cfg, num_envs: int, device: str, seed: int, held_out: bool = False):
    """The ``HSIEnv`` of a composed Hydra config (``cfg.task``, ``cfg.sim``, ``cfg.scene``) on ``device``.

    ``cfg.task`` must be complete; keys that an older run's ``cfg.sim`` lacks take ``cfg/sim/default.yaml``'s values
    (``SimCfg``'s and ``HumanoidCfg``'s defaults), and ``cfg.scene`` absent means the procedural room. ``cfg.sim``
    also holds the humanoid's drive-integration fields (:data:`HUMANOID_SIM_KEYS`; null: ``HumanoidCfg``'s).
    """
    from alas.envs.hsi_env import HSIEnv
    from alas.envs.sim import SimCfg

    fields = set(SimCfg.__dataclass_fields__) - {"num_envs", "device", "per_world_fields"}
    sim = SimCfg(num_envs=num_envs, device=device, **{k: cfg.sim[k] for k in fields if k in cfg.sim})
    humanoid = humanoid_cfg(cfg.sim)
    scene = cfg.scene if "scene" in cfg else None
    return HSIEnv(cfg.task, sim, seed=seed, held_out=held_out, humanoid=humanoid, scene=scene)


HUMANOID_SIM_KEYS = ("pd_natural_freq", "joint_damping_frac")
"""``cfg.sim`` keys that are :class:`alas.envs.humanoid.HumanoidCfg` fields: they set how stiff the PD drives are
for the physics step, so they sit with the physics rate."""


def humanoid_cfg(sim):
    """The :class:`alas.envs.humanoid.HumanoidCfg` whose drives go with the physics settings ``sim`` (a ``cfg.sim``
    mapping): its :data:`HUMANOID_SIM_KEYS`, each null or absent taking the humanoid's own value.
    ``humanoid_cfg(alas.envs.sim.yaml_defaults())`` is the humanoid of the default physics; a model built without it
    and stepped at the default 60 Hz has the humanoid's own 10 Hz drives, which diverge there."""
    from alas.envs.humanoid import HumanoidCfg

    return HumanoidCfg(**{k: float(sim[k]) for k in HUMANOID_SIM_KEYS if sim.get(k) is not None})
