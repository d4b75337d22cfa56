"""The two ALAS encoders and their pre-training heads (paper Sec. 3.2).

Shapes: N batch, T window length, d_env / d_self observation widths (after normalisation).
"""

from __future__ import annotations

import torch
import torch.nn as nn
from rsl_rl.modules import MLP
from rsl_rl.utils import resolve_nn_activation

from alas.models.attention import multihead_attention, unrolled_bidirectional_gru


class EnvEncoder(nn.Module):
    """Phi_env: parallel Conv1D over time, then multi-head self-attention with residual and LayerNorm.

    ``S_env = concat_k Conv1D_k(obs_env)`` (N, T, C * K) with 'same' padding, so every time step keeps its own
    token; ``z_env = LayerNorm(MHA(S_env, S_env, S_env) + S_env)`` (N, T, C * K).
    """

    def __init__(
        self,
        input_dim: int,
        conv_channels: int = 32,
        kernel_sizes: tuple[int, ...] | list[int] = (1, 3, 5),
        num_heads: int = 4,
        activation: str = "elu",
        attention: str = "sdpa",
    ) -> None:
        super().__init__()
        if any(k % 2 == 0 for k in kernel_sizes):
            raise ValueError(f"Kernel sizes must be odd for symmetric 'same' padding, got {kernel_sizes}.")
        self.convs = nn.ModuleList(nn.Conv1d(input_dim, conv_channels, k, padding=k // 2) for k in kernel_sizes)
        self.activation = resolve_nn_activation(activation)
        self.latent_dim = conv_channels * len(kernel_sizes)
        self.attention = nn.MultiheadAttention(self.latent_dim, num_heads, batch_first=True)
        self.attention_impl = attention
        self.norm = nn.LayerNorm(self.latent_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, T, d_env) -> z_env (N, T, latent_dim)."""
        x = x.transpose(1, 2)  # (N, d_env, T): Conv1d convolves over the last axis
        s = self.activation(torch.cat([conv(x) for conv in self.convs], dim=1)).transpose(1, 2)  # (N, T, C*K)
        return self.norm(multihead_attention(self.attention, s, s, self.attention_impl) + s)


class TokenDecoder(nn.Module):
    """Per-token MLP reconstructing a (normalised) window from its latent: Decoder_env for L_env (from z_env), the
    optional env delta decoder for ``stages.pretrain.env_delta`` (frame t minus frame t-1, from z_env) and the
    optional self decoder for ``stages.pretrain.self_recon`` (from z_self). Empty ``hidden_dims``: one linear
    map, so a low reconstruction error means the window is linearly readable from the latent."""

    def __init__(
        self,
        latent_dim: int,
        output_dim: int,
        hidden_dims: tuple[int, ...] | list[int] = (128,),
        activation: str = "elu",
    ) -> None:
        super().__init__()
        hidden_dims = list(hidden_dims)
        self.mlp = (
            MLP(latent_dim, output_dim, hidden_dims, activation) if hidden_dims else nn.Linear(latent_dim, output_dim)
        )

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """z (N, T, latent_dim) -> reconstruction (N, T, output_dim)."""
        return self.mlp(z)


class SelfEncoder(nn.Module):
    """Phi_self: bidirectional recurrent net over the window, then the kinematic soft gate.

    ``h_t = [h_t^fwd; h_t^bwd]`` (N, T, 2h); ``z_self = h * sigmoid(W_k h + b_k)`` (N, T, 2h). The recurrence runs
    inside the window only (no state across env steps), so the model stays non-recurrent for rsl_rl.
    ``rnn_impl``: "cudnn" runs the ``nn.GRU`` / ``nn.LSTM`` module; "unrolled" (GRU only) computes the same GRU from
    the same parameters step by step (:func:`~alas.models.attention.unrolled_bidirectional_gru`).
    """

    def __init__(
        self, input_dim: int, hidden_size: int = 64, rnn_type: str = "gru", num_layers: int = 1, rnn_impl: str = "cudnn"
    ) -> None:
        super().__init__()
        rnn_type = rnn_type.lower()
        if rnn_type not in ("gru", "lstm"):
            raise ValueError(f"rnn_type must be 'gru' or 'lstm', got '{rnn_type}'.")
        if rnn_impl not in ("cudnn", "unrolled") or (rnn_impl == "unrolled" and (rnn_type, num_layers) != ("gru", 1)):
            raise ValueError(
                f"rnn_impl must be 'cudnn' or 'unrolled' (a one-layer GRU only), got '{rnn_impl}' "
                f"for a {num_layers}-layer {rnn_type}."
            )
        rnn_cls = {"gru": nn.GRU, "lstm": nn.LSTM}[rnn_type]
        self.rnn = rnn_cls(input_dim, hidden_size, num_layers=num_layers, batch_first=True, bidirectional=True)
        self.rnn_impl = rnn_impl
        self.latent_dim = 2 * hidden_size
        self.gate = nn.Linear(self.latent_dim, self.latent_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, T, d_self) -> z_self (N, T, 2h)."""
        h = unrolled_bidirectional_gru(self.rnn, x) if self.rnn_impl == "unrolled" else self.rnn(x)[0]
        return h * torch.sigmoid(self.gate(h))


class SelfPredictor(nn.Module):
    """f_pred: MLP predicting the next-step self latent from the current one, for L_self."""

    def __init__(
        self, latent_dim: int, hidden_dims: tuple[int, ...] | list[int] = (128,), activation: str = "elu"
    ) -> None:
        super().__init__()
        self.mlp = MLP(latent_dim, latent_dim, hidden_dims, activation)

    def forward(self, z_self: torch.Tensor) -> torch.Tensor:
        """z_self (N, ..., 2h) -> predicted next latent (N, ..., 2h)."""
        return self.mlp(z_self)
