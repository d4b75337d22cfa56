"""Per-token fusion of the projected env and self streams (paper Sec. 3.3).

All modules take ``f_env, f_self`` of shape (N, T, d_model) (token t of both streams is time step t) and return a
dict whose ``"f_fused"`` entry (N, T, d_model) feeds the shared transformer; the adaptive fusion also returns its
three parts (for the fusion-consistency and diversity regularisers).
"""

from __future__ import annotations

import torch
import torch.nn as nn
from rsl_rl.modules import MLP


class CrossAttentionFusion(nn.Module):
    """f_cross = MultiHead(Q = f_self, K = V = f_env): every self token queries all env tokens of the window.

    Needs T >= 2 env tokens to be meaningful (with one key the softmax weight is 1 and the output ignores the query);
    :class:`~alas.models.alas_policy.ALASActor` rejects T < 2.
    """

    def __init__(self, d_model: int, num_heads: int = 4) -> None:
        super().__init__()
        self.attention = nn.MultiheadAttention(d_model, num_heads, batch_first=True)

    def forward(self, f_env: torch.Tensor, f_self: torch.Tensor) -> torch.Tensor:
        """(N, T, d), (N, T, d) -> (N, T, d)."""
        out, _ = self.attention(f_self, f_env, f_env, need_weights=False)
        return out


class GatedFusion(nn.Module):
    """f_gate = g * f_env + (1 - g) * f_self, g = sigmoid(MLP([f_env; f_self])) with decreasing widths to d_model."""

    def __init__(self, d_model: int, hidden_dims: tuple[int, ...] | list[int] = (192,), activation: str = "elu") -> None:
        super().__init__()
        self.gate = MLP(2 * d_model, d_model, hidden_dims, activation, last_activation="sigmoid")

    def forward(self, f_env: torch.Tensor, f_self: torch.Tensor) -> torch.Tensor:
        """(N, T, d), (N, T, d) -> (N, T, d)."""
        g = self.gate(torch.cat([f_env, f_self], dim=-1))
        return g * f_env + (1.0 - g) * f_self


class MoEFusion(nn.Module):
    """f_moe = sum_i w_i E_i([f_env; f_self]), w = softmax(W_r [f_env; f_self] + b_r): dense (soft) routing per token."""

    def __init__(self, d_model: int, num_experts: int = 4, hidden_dims: tuple[int, ...] | list[int] = (128,),
                 activation: str = "elu") -> None:
        super().__init__()
        self.experts = nn.ModuleList(MLP(2 * d_model, d_model, hidden_dims, activation) for _ in range(num_experts))
        self.router = nn.Linear(2 * d_model, num_experts)

    def forward(self, f_env: torch.Tensor, f_self: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, T, d), (N, T, d) -> f_moe (N, T, d), routing weights (N, T, num_experts)."""
        x = torch.cat([f_env, f_self], dim=-1)
        w = torch.softmax(self.router(x), dim=-1)
        experts = torch.stack([expert(x) for expert in self.experts], dim=-1)  # (N, T, d, E)
        return (experts * w.unsqueeze(-2)).sum(dim=-1), w


class AdaptiveFusion(nn.Module):
    """f_fused = alpha f_cross + beta f_gate + gamma f_moe, learnable scalars initialised to 1/3 each."""

    def __init__(
        self,
        d_model: int,
        cross_heads: int = 4,
        gate_hidden_dims: tuple[int, ...] | list[int] = (192,),
        num_experts: int = 4,
        expert_hidden_dims: tuple[int, ...] | list[int] = (128,),
        activation: str = "elu",
    ) -> None:
        super().__init__()
        self.cross = CrossAttentionFusion(d_model, cross_heads)
        self.gated = GatedFusion(d_model, gate_hidden_dims, activation)
        self.moe = MoEFusion(d_model, num_experts, expert_hidden_dims, activation)
        self.weights = nn.Parameter(torch.full((3,), 1.0 / 3.0))  # (alpha, beta, gamma)

    def forward(self, f_env: torch.Tensor, f_self: torch.Tensor) -> dict[str, torch.Tensor]:
        """-> {"f_fused", "f_cross", "f_gate", "f_moe"} each (N, T, d), and "router" (N, T, num_experts)."""
        f_cross = self.cross(f_env, f_self)
        f_gate = self.gated(f_env, f_self)
        f_moe, router = self.moe(f_env, f_self)
        alpha, beta, gamma = self.weights.unbind()
        fused = alpha * f_cross + beta * f_gate + gamma * f_moe
        return {"f_fused": fused, "f_cross": f_cross, "f_gate": f_gate, "f_moe": f_moe, "router": router}


class ConcatFusion(nn.Module):
    """Ablation A3: f_fused = Linear([f_env; f_self]) per token, no adaptive strategies."""

    def __init__(self, d_model: int) -> None:
        super().__init__()
        self.linear = nn.Linear(2 * d_model, d_model)

    def forward(self, f_env: torch.Tensor, f_self: torch.Tensor) -> dict[str, torch.Tensor]:
        """-> {"f_fused"} (N, T, d)."""
        return {"f_fused": self.linear(torch.cat([f_env, f_self], dim=-1))}
