"""Left-right mirroring for rsl_rl's symmetry extension.

rsl_rl 5.5.1 calls ``data_augmentation_func(env=env, obs=obs_or_None,
actions=actions_or_None)`` and expects ``(obs_aug, actions_aug)`` whose batch is
the original samples followed by their mirror images (``None`` stays ``None``).
The env supplies the mirror maps as ``env.mirror_obs(TensorDict) -> TensorDict``
and ``env.mirror_actions(Tensor) -> Tensor``.
"""

from __future__ import annotations

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict


def mirror_augmentation(
    env: VecEnv, obs: TensorDict | None = None, actions: torch.Tensor | None = None
) -> tuple[TensorDict | None, torch.Tensor | None]:
    """Append the env's left-right mirror images: batch ``B`` becomes ``2B`` with ``[B:]`` mirrored."""
    obs_aug = None if obs is None else torch.cat([obs, env.mirror_obs(obs)], dim=0)
    actions_aug = None if actions is None else torch.cat([actions, env.mirror_actions(actions)], dim=0)
    return obs_aug, actions_aug
