"""MLP over windowed observations (the ``model=mlp`` baseline and the privileged critic)."""

from __future__ import annotations

import torch
from rsl_rl.models import MLPModel
from rsl_rl.modules import HiddenState
from tensordict import TensorDict

WINDOW_MODES = ("flatten", "current")


class WindowMLPModel(MLPModel):
    """rsl_rl ``MLPModel`` that accepts (N, T, d) groups next to (N, d) ones.

    ``window="flatten"``: a window becomes (N, T * d) (frame-major, oldest first); ``window="current"``: only its
    current frame (last index) is used, (N, d). The normaliser (optional, as in MLPModel) runs on the concatenated
    flat vector; the JIT/ONNX exports of MLPModel take that concatenated flat vector as input.
    """

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims: tuple[int, ...] | list[int] = (256, 256, 256),
        activation: str = "elu",
        obs_normalization: bool = False,
        distribution_cfg: dict | None = None,
        window: str = "flatten",
    ) -> None:
        if window not in WINDOW_MODES:
            raise ValueError(f"window must be one of {WINDOW_MODES}, got '{window}'.")
        self._window_mode = window  # plain attribute: needed by _get_obs_dim inside MLPModel.__init__
        super().__init__(
            obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization, distribution_cfg
        )
        self.normalizer_frozen = False

    def forward(self, *args, **kwargs) -> torch.Tensor:
        """``MLPModel.forward`` (same arguments) in float32 even inside a bf16 autocast region
        (``algo.use_mixed_precision``): an MLP's matmuls are too small to gain from bf16 (on an H100 its update got
        slower), and its outputs are
        action means and values that need fp32 resolution."""
        with torch.autocast(device_type=self.mlp[0].weight.device.type, enabled=False):
            return super().forward(*args, **kwargs)

    def _flat(self, x: torch.Tensor) -> torch.Tensor:
        """(N, T, d) -> (N, T*d) or (N, d); (N, d) unchanged."""
        if x.dim() == 2:
            return x
        return x.flatten(1) if self._window_mode == "flatten" else x[:, -1]

    def _flat_obs(self, obs: TensorDict) -> torch.Tensor:
        return torch.cat([self._flat(obs[g]) for g in self.obs_groups], dim=-1)

    def _get_obs_dim(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str) -> tuple[list[str], int]:
        groups = obs_groups[obs_set]
        for g in groups:
            if obs[g].dim() not in (2, 3):
                raise ValueError(f"Group '{g}' must be (N, d) or (N, T, d), got {tuple(obs[g].shape)}.")
        return groups, sum(self._flat(obs[g]).shape[-1] for g in groups)

    def get_latent(
        self, obs: TensorDict, masks: torch.Tensor | None = None, hidden_state: HiddenState = None
    ) -> torch.Tensor:
        return self.obs_normalizer(self._flat_obs(obs))

    def update_normalization(self, obs: TensorDict) -> None:
        if self.obs_normalization and not self.normalizer_frozen:
            self.obs_normalizer.update(self._flat_obs(obs))  # type: ignore[operator]

    def freeze_normalizers(self, frozen: bool = True) -> None:
        """Freeze (or unfreeze) the observation statistics."""
        self.normalizer_frozen = frozen
