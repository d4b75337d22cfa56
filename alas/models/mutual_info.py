"""Correlation-based (Gaussian) mutual-information estimates between two batches of latents.

:func:`gaussian_mutual_information` is the estimator used for I(z_env, z_self): the mutual information of two
jointly Gaussian vectors with the batch correlation matrix R (shrunk toward the identity),

    I(x; y) = 1/2 [log det R_xx + log det R_yy - log det R] = -1/2 sum_k log(1 - rho_k^2),

rho_k the canonical correlations. Working on correlations (not covariances) makes it scale-invariant, so the
encoders cannot shrink it by shrinking their outputs. :func:`paired_mutual_information` is the per-dimension
variant -1/2 sum_i log(1 - rho_i^2) for equally wide x, y (dimension i of x paired with dimension i of y only).
"""

from __future__ import annotations

import torch


def _flatten(x: torch.Tensor) -> torch.Tensor:
    """(..., d) -> (B, d): leading dims (batch, time) are pooled as samples."""
    return x.reshape(-1, x.shape[-1])


def correlation(x: torch.Tensor, shrinkage: float = 0.0, eps: float = 1e-6) -> torch.Tensor:
    """Batch correlation matrix of x (B, d), shrunk toward the identity: (1 - s) R + s I. Returns (d, d), float64.

    Zero-variance dimensions get unit diagonal and ~zero correlations (they carry no information).
    """
    x = x.double()
    x = x - x.mean(dim=0, keepdim=True)
    cov = x.T @ x / max(x.shape[0] - 1, 1)
    std = torch.sqrt(torch.diagonal(cov) + eps)
    eye = torch.eye(x.shape[1], dtype=x.dtype, device=x.device)
    r = cov / (std[:, None] * std[None, :])
    r = r * (1.0 - eye) + eye
    return (1.0 - shrinkage) * r + shrinkage * eye


def gaussian_mutual_information(x: torch.Tensor, y: torch.Tensor, shrinkage: float = 0.1) -> torch.Tensor:
    """Differentiable Gaussian MI (nats) between x (..., dx) and y (..., dy) with equal leading dims; scalar.

    ``shrinkage`` in [0, 1) scales every correlation by (1 - shrinkage) (Ledoit-Wolf-style shrinkage toward the
    diagonal): it keeps the log-determinants finite for B close to dx + dy and biases I toward 0.
    """
    dtype = x.dtype
    x, y = _flatten(x), _flatten(y)
    dx = x.shape[1]
    r = correlation(torch.cat([x, y], dim=1), shrinkage)
    logdet = lambda m: 2.0 * torch.log(torch.diagonal(torch.linalg.cholesky(m))).sum()  # noqa: E731
    mi = 0.5 * (logdet(r[:dx, :dx]) + logdet(r[dx:, dx:]) - logdet(r))
    return mi.to(dtype)


def paired_mutual_information(x: torch.Tensor, y: torch.Tensor, shrinkage: float = 0.0) -> torch.Tensor:
    """-1/2 sum_i log(1 - rho_i^2) with rho_i = corr(x_i, y_i) for x, y (..., d); scalar (nats)."""
    dtype = x.dtype
    x, y = _flatten(x).double(), _flatten(y).double()
    x = (x - x.mean(0)) / (x.std(0) + 1e-6)
    y = (y - y.mean(0)) / (y.std(0) + 1e-6)
    rho = (1.0 - shrinkage) * (x * y).sum(0) / max(x.shape[0] - 1, 1)
    return (-0.5 * torch.log1p(-rho.square().clamp(max=1.0 - 1e-6)).sum()).to(dtype)
