"""Training losses: the mean squared error of eq. (13) and the Gaussian negative log-likelihood of (14).

Shapes: ``mean`` and ``target`` (M, N_p, 2), ``chol`` (M, N_p, 2, 2) lower-triangular Cholesky factors
of the covariances, all in the same (normalised) length unit.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor

__all__ = ["LOSSES", "LossFn", "displacement_nll", "gaussian_nll", "get_loss", "mse_loss"]


def mse_loss(mean: Tensor, chol: Tensor, target: Tensor) -> Tensor:
    """Eq. (13): L = (1/M) sum_m sum_i ||p_{k+i} - p_hat_{k+i|k}||^2 (the covariance is ignored)."""
    return ((target - mean) ** 2).sum(dim=(-1, -2)).mean()


def gaussian_nll(mean: Tensor, chol: Tensor, target: Tensor) -> Tensor:
    """Negative log-likelihood of the targets under N(mean, L L^T), eq. (14), averaged over samples
    and horizon steps (nats per 2-D point):
    0.5 (p - mu)^T Sigma^-1 (p - mu) + log L_00 + log L_11 + log(2 pi)."""
    err = (target - mean).unsqueeze(-1)
    # z = L^-1 (p - mu) by forward substitution of the 2x2 triangle
    l00, l10, l11 = chol[..., 0, 0], chol[..., 1, 0], chol[..., 1, 1]
    z0 = err[..., 0, 0] / l00
    z1 = (err[..., 1, 0] - l10 * z0) / l11
    maha = z0**2 + z1**2
    logdet_half = torch.log(l00) + torch.log(l11)
    return (0.5 * maha + logdet_half + math.log(2.0 * math.pi)).mean()


def displacement_nll(mean: Tensor, chol: Tensor, target: Tensor) -> Tensor:
    """Mean Euclidean displacement ||p - mu|| (the quantity ADE measures) for the mean, plus the Gaussian
    NLL of (14) for the covariance with the mean held fixed (stop-gradient): the mean is fit to the
    displacement error, the covariance by maximum likelihood around that mean. Training with this loss
    also stops the NLL's gradient at the covariance head's input (``detach_covariance_features``)."""
    disp = torch.linalg.vector_norm(target - mean, dim=-1).mean()
    return disp + gaussian_nll(mean.detach(), chol, target)


LossFn = Callable[[Tensor, Tensor, Tensor], Tensor]
LOSSES: dict[str, LossFn] = {"nll": gaussian_nll, "mse": mse_loss, "nll-ade": displacement_nll}


def get_loss(name: str) -> LossFn:
    """The loss function called ``name``: "nll" (Gaussian NLL), "mse" (eq. (13)) or "nll-ade"."""
    if name not in LOSSES:
        raise ValueError(f"loss must be one of {sorted(LOSSES)}, got {name!r}")
    return LOSSES[name]
