"""Post-hoc covariance calibration per horizon step.

For a 2-D Gaussian N(mu, Sigma) the squared Mahalanobis distance d^2 = (p - mu)^T Sigma^-1 (p - mu) of
a true position is chi-square distributed with 2 degrees of freedom, so the ellipse d^2 <= q_p with
q_p = -2 ln(1 - p) holds the position with probability p. A model whose covariance is too small or too
large covers a different fraction. ``fit_covariance_scales`` picks, for each horizon step i, the factor
s_i such that Sigma_i' = s_i Sigma_i covers exactly ``level`` of the validation samples:
s_i = quantile_level(d_i^2) / q_level (a split-conformal calibration of the ellipse size). The chance
constraint (30) is only as safe as this coverage is honest.

Shapes: mean, target (M, N, 2); cov (M, N, 2, 2); results per step (N,).
"""

from __future__ import annotations

import math

import numpy as np

from riskmpc.types import FloatArray

__all__ = [
    "apply_scales",
    "chi2_2dof_quantile",
    "coverage",
    "fit_covariance_scales",
    "gaussian_nll_np",
    "mahalanobis_sq",
]


def chi2_2dof_quantile(level: float) -> float:
    """q such that P(chi^2_2 <= q) = level: -2 ln(1 - level). E.g. 0.95 -> 5.991, 0.68 -> 2.279."""
    if not (0.0 < level < 1.0):
        raise ValueError(f"coverage level must lie in (0, 1), got {level!r}")
    return -2.0 * math.log1p(-level)


def _check(mean: FloatArray, cov: FloatArray, target: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    mean = np.asarray(mean, dtype=float)
    cov = np.asarray(cov, dtype=float)
    target = np.asarray(target, dtype=float)
    if mean.ndim != 3 or mean.shape[-1] != 2:
        raise ValueError(f"mean must have shape (M, N, 2), got {mean.shape}")
    if target.shape != mean.shape:
        raise ValueError(f"target must have shape {mean.shape}, got {target.shape}")
    if cov.shape != mean.shape + (2,):
        raise ValueError(f"cov must have shape {mean.shape + (2,)}, got {cov.shape}")
    return mean, cov, target


def mahalanobis_sq(mean: FloatArray, cov: FloatArray, target: FloatArray) -> FloatArray:
    """d^2 = (p - mu)^T Sigma^-1 (p - mu) per sample and step, shape (M, N), closed form for 2x2."""
    mean, cov, target = _check(mean, cov, target)
    e = target - mean
    a, b, c, d = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 0], cov[..., 1, 1]
    det = a * d - b * c
    if np.any(det <= 0):
        raise ValueError("every covariance must be positive definite (a determinant <= 0 was found)")
    ex, ey = e[..., 0], e[..., 1]
    return (d * ex * ex - (b + c) * ex * ey + a * ey * ey) / det


def gaussian_nll_np(mean: FloatArray, cov: FloatArray, target: FloatArray) -> FloatArray:
    """Gaussian negative log-likelihood per sample and step (nats), shape (M, N):
    0.5 d^2 + 0.5 ln det Sigma + ln(2 pi)."""
    mean, cov, target = _check(mean, cov, target)
    det = cov[..., 0, 0] * cov[..., 1, 1] - cov[..., 0, 1] * cov[..., 1, 0]
    return 0.5 * mahalanobis_sq(mean, cov, target) + 0.5 * np.log(det) + math.log(2.0 * math.pi)


def coverage(mean: FloatArray, cov: FloatArray, target: FloatArray, level: float) -> FloatArray:
    """Fraction of samples inside the ``level`` Mahalanobis ellipse, per horizon step, shape (N,)."""
    q = chi2_2dof_quantile(level)
    d2 = mahalanobis_sq(mean, cov, target)
    if d2.shape[0] == 0:
        raise ValueError("coverage needs at least one sample")
    return np.mean(d2 <= q, axis=0)


def fit_covariance_scales(
    mean: FloatArray, cov: FloatArray, target: FloatArray, level: float = 0.95
) -> FloatArray:
    """Per-step factors s_i (N,) with which Sigma_i' = s_i Sigma_i covers ``level`` of the samples:
    s_i = quantile_level(d_i^2) / chi2_2dof_quantile(level)."""
    d2 = mahalanobis_sq(mean, cov, target)
    if d2.shape[0] < 2:
        raise ValueError(f"calibration needs at least 2 validation samples, got {d2.shape[0]}")
    q = chi2_2dof_quantile(level)
    scales = np.quantile(d2, level, axis=0, method="higher") / q
    return np.maximum(scales, 1e-6)


def apply_scales(cov: FloatArray, scales: FloatArray) -> FloatArray:
    """Sigma_i' = s_i Sigma_i: (..., N, 2, 2) covariances times (N,) scales."""
    cov = np.asarray(cov, dtype=float)
    s = np.asarray(scales, dtype=float).reshape(-1)
    if cov.ndim < 3 or cov.shape[-3] != s.size:
        raise ValueError(f"cov must have {s.size} horizon steps in axis -3, got shape {cov.shape}")
    if np.any(~np.isfinite(s)) or np.any(s <= 0):
        raise ValueError(f"calibration scales must be positive and finite, got {s}")
    return cov * s[:, None, None]
