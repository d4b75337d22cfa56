"""Multi-head attention and the recurrent self encoder's GRU, each in two implementations of one function.

The ALAS and TokenHSI networks attend over 8-9 tokens and recur over 8 steps with batches of ~25k windows. On an
H100 the fused library kernels spend much of the update there: flash / cuDNN attention and cuDNN's GRU are built for
long sequences. The alternatives here compute the same
function from the same parameters with plain matmuls and elementwise ops, which ``torch.compile`` can fuse:

- :func:`multihead_attention`: ``impl="sdpa"`` calls the ``nn.MultiheadAttention`` module (PyTorch picks a fused
  kernel); ``impl="math"`` computes softmax(Q K^T / sqrt(d_head)) V with two batched matmuls.
- :func:`unrolled_bidirectional_gru`: ``nn.GRU``'s function (one layer, bidirectional, batch_first) with its own
  weights, both directions advanced together, one batched matmul per step.

Both are tested against the modules they replace (outputs and gradients).
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

ATTENTION_IMPLS = ("sdpa", "math")


def multihead_attention(
    mha: nn.MultiheadAttention, query: torch.Tensor, key_value: torch.Tensor, impl: str = "sdpa"
) -> torch.Tensor:
    """``mha(query, key_value, key_value)`` without mask, (N, Lq, d), (N, Lk, d) -> (N, Lq, d).

    ``mha`` must be batch_first with packed input projections (equal q/k/v widths, PyTorch's default) and is
    evaluated without dropout in ``impl="math"`` (the policies use dropout 0: rollout and update must agree).
    """
    if impl == "sdpa":
        return mha(query, key_value, key_value, need_weights=False)[0]
    if impl != "math":
        raise ValueError(f"attention must be one of {ATTENTION_IMPLS}, got '{impl}'.")
    heads, d = mha.num_heads, mha.embed_dim
    if query is key_value:  # self-attention: one projection for q, k and v
        q, k, v = F.linear(query, mha.in_proj_weight, mha.in_proj_bias).chunk(3, dim=-1)
    else:
        w_q, w_kv = mha.in_proj_weight.split([d, 2 * d])
        b_q, b_kv = mha.in_proj_bias.split([d, 2 * d])
        q = F.linear(query, w_q, b_q)
        k, v = F.linear(key_value, w_kv, b_kv).chunk(2, dim=-1)
    q, k, v = (x.unflatten(-1, (heads, d // heads)).transpose(1, 2) for x in (q, k, v))  # (N, H, L, d_head)
    weights = torch.softmax((q @ k.transpose(-1, -2)) * (d // heads) ** -0.5, dim=-1)  # (N, H, Lq, Lk)
    return mha.out_proj((weights @ v).transpose(1, 2).flatten(2))


def unrolled_bidirectional_gru(gru: nn.GRU, x: torch.Tensor) -> torch.Tensor:
    """``gru(x)[0]`` for a one-layer, bidirectional, batch_first ``nn.GRU`` with biases: (N, T, d) -> (N, T, 2h).

    Per direction (PyTorch's gate order r, z, n): r = s(W_ir x + b_ir + W_hr h + b_hr), z likewise,
    n = tanh(W_in x + b_in + r (W_hn h + b_hn)), h' = (1 - z) n + z h, from h = 0. The input projections of every
    step run as one matmul; the hidden state of both directions (2, N, h) advances with one batched matmul per
    step. The gate arithmetic and the hidden state are float32 even under autocast.
    """
    if not (gru.bidirectional and gru.batch_first and gru.num_layers == 1 and gru.bias):
        raise ValueError("unrolled_bidirectional_gru needs a one-layer, bidirectional, batch_first GRU with biases.")
    n, steps, _ = x.shape
    hidden = gru.hidden_size
    w_ih = torch.stack([gru.weight_ih_l0, gru.weight_ih_l0_reverse])  # (2, 3h, d)
    b_ih = torch.stack([gru.bias_ih_l0, gru.bias_ih_l0_reverse])  # (2, 3h)
    w_hh = torch.stack([gru.weight_hh_l0, gru.weight_hh_l0_reverse]).transpose(1, 2)  # (2, h, 3h)
    b_hh = torch.stack([gru.bias_hh_l0, gru.bias_hh_l0_reverse]).unsqueeze(1)  # (2, 1, 3h)
    acc = torch.promote_types(x.dtype, torch.float32)  # gate arithmetic and state: at least float32
    gi = torch.einsum("ntd,kgd->ktng", x, w_ih) + b_ih[:, None, None]  # (2, T, N, 3h): inputs of every step
    h = x.new_zeros(2, n, hidden, dtype=acc)
    outputs = []
    for s in range(steps):
        i = torch.stack([gi[0, s], gi[1, steps - 1 - s]]).to(acc)  # forward reads step s, backward T-1-s
        g = (torch.bmm(h, w_hh) + b_hh).to(acc)
        r, z = torch.sigmoid(i[..., : 2 * hidden] + g[..., : 2 * hidden]).chunk(2, dim=-1)
        cand = torch.tanh(i[..., 2 * hidden :] + r * g[..., 2 * hidden :])
        h = (1.0 - z) * cand + z * h
        outputs.append(h)
    forward = torch.stack([o[0] for o in outputs], dim=1)  # (N, T, h)
    backward = torch.stack([o[1] for o in reversed(outputs)], dim=1)  # (N, T, h), step t at index t
    return torch.cat([forward, backward], dim=-1)
