"""TokenHSI-style transformer baseline: per-input MLP tokenizers into one token space, a learnable read-out token.

Tokens: ``[readout, self, env_0, ..., env_{T-1}]`` (N, T + 2, d_model) + a learned embedding per slot (position and
type at once). The self token comes from the CURRENT self frame only (TokenHSI's proprioception token); the env
window gives one token per frame (its per-field split is not known to the model: widths are read from obs).
"""

from __future__ import annotations

import torch
import torch.nn as nn
from rsl_rl.modules import MLP
from tensordict import TensorDict

from alas.models.base import ReadoutTransformer, WindowPolicy


class TokenHSIActor(WindowPolicy):
    """Transformer policy over the ``self`` (N, T, d_self) and ``env`` (N, T, d_env) windows."""

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        self_group: str = "self",
        env_group: str = "env",
        d_model: int = 128,
        tokenizer_hidden_dims: tuple[int, ...] | list[int] = (256,),
        transformer_layers: int = 3,
        transformer_heads: int = 4,
        transformer_ff_dim: int = 512,
        dropout: float = 0.0,
        head_hidden_dims: tuple[int, ...] | list[int] = (256, 128),
        activation: str = "elu",
        attention: str = "sdpa",
        obs_normalization: bool = True,
        distribution_cfg: dict | None = None,
    ) -> None:
        super().__init__(
            obs, obs_groups, obs_set, output_dim, (self_group, env_group), obs_normalization, distribution_cfg
        )
        self.self_group, self.env_group, self.d_model = self_group, env_group, d_model
        self.self_tokenizer = MLP(self.obs_shapes[self_group][-1], d_model, tokenizer_hidden_dims, activation)
        self.env_tokenizer = MLP(self.obs_shapes[env_group][-1], d_model, tokenizer_hidden_dims, activation)
        self.readout_token = nn.Parameter(torch.zeros(1, 1, d_model))
        self.token_embedding = nn.Parameter(0.02 * torch.randn(1, self.window + 2, d_model))
        self.transformer = ReadoutTransformer(
            d_model, transformer_layers, transformer_heads, transformer_ff_dim, dropout, attention
        )
        self._build_head(d_model, head_hidden_dims, activation)

    def latent(self, x_self: torch.Tensor, x_env: torch.Tensor) -> torch.Tensor:
        """(N, T, d_self), (N, T, d_env) -> read-out token output (N, d_model)."""
        self_token = self.self_tokenizer(self.normalizer(self.self_group, x_self[:, -1:]))  # (N, 1, d_model)
        env_tokens = self.env_tokenizer(self.normalizer(self.env_group, x_env))  # (N, T, d_model)
        readout = self.readout_token.expand(x_self.shape[0], -1, -1)
        tokens = torch.cat([readout, self_token, env_tokens], dim=1) + self.token_embedding
        return self.transformer(tokens)
