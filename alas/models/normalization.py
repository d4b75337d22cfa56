"""Per-group observation normalisation for windowed observations."""

from __future__ import annotations

import torch
import torch.nn as nn
from rsl_rl.modules import EmpiricalNormalization
from tensordict import TensorDict


class GroupNormalizer(nn.Module):
    """One :class:`EmpiricalNormalization` per observation group, over the group's last dimension.

    A group tensor of shape ``(N, d)`` or ``(N, T, d)`` is normalised with statistics of shape ``(d,)``: all time
    steps of a window share one set of statistics (a frame is a frame, whatever its age). Updates can be frozen
    (:meth:`freeze`), e.g. once pre-trained encoders must keep seeing the input distribution they were trained on.
    """

    def __init__(self, group_dims: dict[str, int], enabled: bool = True) -> None:
        """Args:
        group_dims: Group name -> last-dimension size.
        enabled: If False every group passes through unchanged (and :meth:`update` is a no-op).
        """
        super().__init__()
        self.enabled = enabled
        self.frozen = False
        self.norms = nn.ModuleDict(
            {g: EmpiricalNormalization(d) if enabled else nn.Identity() for g, d in group_dims.items()}
        )

    def forward(self, group: str, x: torch.Tensor) -> torch.Tensor:
        """Normalise ``x`` (N, ..., d) of ``group``; same shape out."""
        return self.norms[group](x)

    def update(self, obs: TensorDict) -> None:
        """Accumulate statistics of every group from ``obs`` (all leading dims pooled); no-op when frozen."""
        if not self.enabled or self.frozen:
            return
        for group, norm in self.norms.items():
            x = obs[group]
            norm.update(x.reshape(-1, x.shape[-1]))  # type: ignore[operator]

    def freeze(self, frozen: bool = True) -> None:
        """Stop (or resume) statistics updates. Not saved in the state dict: the trainer sets it per stage."""
        self.frozen = frozen
