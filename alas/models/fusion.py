"""Per-token fusion of the projected env and self streams (paper Sec. 3.3).

All modules take ``f_env, f_self`` of shape (N, T, d_model) (token t of both streams is time step t) and return a
dict whose ``"f_fused"`` entry (N, T, d_model) feeds the shared transformer; the adaptive fusion also returns its
three parts (for the fusion-consistency and diversity regularisers).
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F
from rsl_rl.modules import MLP
from rsl_rl.utils import resolve_nn_activation

from alas.models.attention import multihead_attention


class CrossAttentionFusion(nn.Module):
    """f_cross = MultiHead(Q = f_self, K = V = f_env): every self token queries all env tokens of the window.

    Needs T >= 2 env tokens to be meaningful (with one key the softmax weight is 1 and the output ignores the query);
    :class:`~alas.models.alas_policy.ALASActor` rejects T < 2.
    """

    def __init__(self, d_model: int, num_heads: int = 4, attention: str = "sdpa") -> None:
        super().__init__()
        self.attention = nn.MultiheadAttention(d_model, num_heads, batch_first=True)
        self.attention_impl = attention

    def forward(self, f_env: torch.Tensor, f_self: torch.Tensor) -> torch.Tensor:
        """(N, T, d), (N, T, d) -> (N, T, d)."""
        return multihead_attention(self.attention, f_self, f_env, self.attention_impl)


class GatedFusion(nn.Module):
    """f_gate = g * f_env + (1 - g) * f_self, g = sigmoid(MLP([f_env; f_self])) with decreasing widths to d_model."""

    def __init__(
        self, d_model: int, hidden_dims: tuple[int, ...] | list[int] = (192,), activation: str = "elu"
    ) -> None:
        super().__init__()
        self.gate = MLP(2 * d_model, d_model, hidden_dims, activation, last_activation="sigmoid")

    def forward(self, f_env: torch.Tensor, f_self: torch.Tensor) -> torch.Tensor:
        """(N, T, d), (N, T, d) -> (N, T, d)."""
        g = self.gate(torch.cat([f_env, f_self], dim=-1))
        return g * f_env + (1.0 - g) * f_self


class MoEFusion(nn.Module):
    """f_moe = sum_i w_i E_i(x), x = [f_env; f_self], w = softmax(W_r x + b_r): dense (soft) routing per token.

    Each expert is a one-hidden-layer MLP, E_i(x) = W2_i act(W1_i x + b1_i) + b2_i. The experts are evaluated
    together: the first layers as one (2 d_model -> E * hidden) linear map; then, because
    sum_i w_i (W2_i u_i + b2_i) = [w_1 u_1; ...; w_E u_E] W2 + w b2 with W2 = [W2_1; ...; W2_E] stacked, the
    second layers and the routing as one (E * hidden -> d_model) product. Same function and parameters as E
    separate MLPs (each layer keeps PyTorch's ``nn.Linear`` initialisation), without the (N, T, d_model, E) stack.
    """

    def __init__(self, d_model: int, num_experts: int = 4, hidden_dim: int = 128, activation: str = "elu") -> None:
        super().__init__()
        self.num_experts, self.hidden_dim = num_experts, hidden_dim
        first = [nn.Linear(2 * d_model, hidden_dim) for _ in range(num_experts)]
        second = [nn.Linear(hidden_dim, d_model) for _ in range(num_experts)]
        self.w1 = nn.Parameter(torch.cat([m.weight for m in first], dim=0).detach())  # (E * hidden, 2 d_model)
        self.b1 = nn.Parameter(torch.cat([m.bias for m in first], dim=0).detach())  # (E * hidden,)
        self.w2 = nn.Parameter(torch.cat([m.weight for m in second], dim=1).detach())  # (d_model, E * hidden)
        self.b2 = nn.Parameter(torch.stack([m.bias for m in second], dim=0).detach())  # (E, d_model)
        self.activation = resolve_nn_activation(activation)
        self.router = nn.Linear(2 * d_model, num_experts)

    def forward(self, f_env: torch.Tensor, f_self: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, T, d), (N, T, d) -> f_moe (N, T, d), routing weights (N, T, num_experts)."""
        x = torch.cat([f_env, f_self], dim=-1)  # (N, T, 2d)
        w = torch.softmax(self.router(x), dim=-1)  # (N, T, E)
        u = self.activation(F.linear(x, self.w1, self.b1))  # (N, T, E * hidden)
        u = (u.unflatten(-1, (self.num_experts, self.hidden_dim)) * w.unsqueeze(-1)).flatten(-2)
        return F.linear(u, self.w2) + w @ self.b2, w


class AdaptiveFusion(nn.Module):
    """f_fused = alpha f_cross + beta f_gate + gamma f_moe, learnable scalars initialised to 1/3 each."""

    def __init__(
        self,
        d_model: int,
        cross_heads: int = 4,
        gate_hidden_dims: tuple[int, ...] | list[int] = (192,),
        num_experts: int = 4,
        expert_hidden_dim: int = 128,
        activation: str = "elu",
        attention: str = "sdpa",
    ) -> None:
        super().__init__()
        self.cross = CrossAttentionFusion(d_model, cross_heads, attention)
        self.gated = GatedFusion(d_model, gate_hidden_dims, activation)
        self.moe = MoEFusion(d_model, num_experts, expert_hidden_dim, activation)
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
