"""Loss terms of the three-stage ALAS protocol (paper Sec. 3.4), as pure functions of tensors.

Shapes: B samples (mini-batch), T window length, D latent width, d_model token width. Every function returns an
unweighted scalar; :mod:`alas.algos.stages` applies the weights of ``cfg/stages/default.yaml``.
"""

from __future__ import annotations

import itertools

import torch
import torch.nn as nn
import torch.nn.functional as F

DIVERSITY_MODES = ("as_written", "cosine", "off")


RECON_WEIGHTINGS = ("feature", "field", "error")


def field_average(sizes: list[int] | tuple[int, ...]) -> torch.Tensor:
    """(d, k) map from per-feature values to per-field means, d = sum(sizes), k = len(sizes): column f holds
    1 / sizes[f] on the features of field f (fields are consecutive, in order) and 0 elsewhere."""
    m = torch.zeros(sum(sizes), len(sizes))
    for f, (start, n) in enumerate(zip(itertools.accumulate([0, *sizes[:-1]]), sizes)):
        m[start : start + n, f] = 1.0 / n
    return m


def reconstruction_loss(
    recon: torch.Tensor,
    target: torch.Tensor,
    mode: str = "feature",
    field_avg: torch.Tensor | None = None,
    eps: float = 1e-12,
) -> torch.Tensor:
    """Squared error between a decoder's output and the normalised window it reconstructs, both (B, T, d): L_env
    (Decoder_env(z_env) against the env window), the optional env delta term (its decoder at tokens 1..T-1 against
    the window's frame-to-frame change) and the optional self term (the self decoder against the self window).

    ``mode`` (``RECON_WEIGHTINGS``), with e_f the MSE of observation field f (``field_avg`` (d, k) from
    :func:`field_average`; unused by ``feature``):
    - ``feature``: the plain MSE over all features (the paper);
    - ``field``: mean_f e_f, every field weighs the same whatever its width;
    - ``error``: sum_f w_f e_f with w_f = sg(e_f) / sum_g sg(e_g), each field weighed by its share of the batch's
      error, so the worst-read fields pull hardest. Equals ``field`` when all e_f are equal.
    """
    if mode == "feature":
        return F.mse_loss(recon, target.detach())
    e = (recon - target.detach()).pow(2).flatten(0, -2).mean(0) @ field_avg  # (k,) per-field MSE
    if mode == "field":
        return e.mean()
    if mode == "error":
        w = e.detach()
        return (w / w.sum().clamp(min=eps) * e).sum()
    raise ValueError(f"reconstruction mode must be one of {RECON_WEIGHTINGS}, got '{mode}'.")


def prediction_loss(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """L_self's prediction part: masked MSE between f_pred(z_t) (B, D) and the target latent z_{t+1} (B, D).

    ``valid`` (B,) bool drops samples whose next window belongs to a new episode; 0 if no sample is valid.
    """
    err = (pred - target.detach()).pow(2).mean(dim=-1)
    mask = valid.to(err.dtype)
    return (err * mask).sum() / mask.sum().clamp(min=1.0)


def variance_loss(z: torch.Tensor, target_std: float, eps: float = 1e-4) -> torch.Tensor:
    """VICReg variance hinge: mean_k relu(target_std - std_k(z)) over the latent dims k of z (..., D).

    Leading dims are pooled as samples. A constant encoder scores ``target_std`` (not 0), so L_self cannot be
    minimised by collapsing z_self to a constant.
    """
    z = z.reshape(-1, z.shape[-1])
    std = torch.sqrt(z.var(dim=0) + eps)
    return F.relu(target_std - std).mean()


def covariance_loss(z: torch.Tensor) -> torch.Tensor:
    """VICReg covariance term: sum of squared off-diagonal covariances of z (..., D) divided by D (decorrelates)."""
    z = z.reshape(-1, z.shape[-1])
    z = z - z.mean(dim=0)
    cov = z.T @ z / max(z.shape[0] - 1, 1)
    off = cov - torch.diag(torch.diagonal(cov))
    return off.pow(2).sum() / z.shape[-1]


def fusion_consistency_loss(
    f_cross: torch.Tensor, f_env: torch.Tensor, f_self: torch.Tensor, eps: float = 1e-6
) -> torch.Tensor:
    """||f_cross - sg(f_env + f_self)||^2 per token, averaged, divided by the mean ||sg(f_env + f_self)||^2.

    All inputs (B, T, d_model). The division makes the term scale-free (1.0 = an all-zero f_cross), so its weight
    does not depend on the projections' output scale; the target is stop-gradient, so only f_cross is pulled.
    """
    target = (f_env + f_self).detach()
    return (f_cross - target).pow(2).sum(-1).mean() / target.pow(2).sum(-1).mean().clamp(min=eps)


def preservation_loss(module: nn.Module, reference: dict[str, torch.Tensor]) -> torch.Tensor:
    """R1 / R2: sum over the parameters of ``module`` of ||theta - theta*||^2, theta* = ``reference[name]``.

    0 at the reference weights; its gradient 2 (theta - theta*) points away from theta*, so descent pulls back.
    """
    return sum((p - reference[name]).pow(2).sum() for name, p in module.named_parameters())


def diversity_loss(features: list[torch.Tensor], mode: str) -> torch.Tensor:
    """R3 over the fusion outputs {f_cross, f_gate, f_moe}, each (B, T, d_model).

    - ``as_written``: sum_{i != j} mean_tokens ||f_i - f_j||^2 (ordered pairs, as in the paper). Minimising it makes
      the three strategies identical, the opposite of the "complementary representations" the paper states;
    - ``cosine``: mean over unordered pairs and tokens of cos^2(f_i, f_j): 1 for parallel features, 0 for
      orthogonal ones. Squared so that anti-parallel features (which cancel in alpha f_i + beta f_j) are not rewarded.
    """
    if mode == "as_written":
        return 2.0 * sum((a - b).pow(2).sum(-1).mean() for a, b in itertools.combinations(features, 2))
    if mode == "cosine":
        pairs = list(itertools.combinations(features, 2))
        return sum(F.cosine_similarity(a, b, dim=-1).pow(2).mean() for a, b in pairs) / len(pairs)
    raise ValueError(f"diversity mode must be one of {DIVERSITY_MODES[:2]} here, got '{mode}'.")
