"""Collision risk (21)-(25), the chance-constraint reformulation of (30), and the risk-map terms (16)-(18),
written once against a tiny math backend so that NumPy (batched, exact) and CasADi (symbolic) evaluate the
very same expressions.

Two variants of the non-smooth pieces exist, selected by ``smooth``:

* exact (``smooth=False``): the paper's piecewise forms. ||.|| is the Euclidean norm; (23)-(24) switch to
  C_max at d_eff <= d_safe; the heading error is wrap(psi - psi_ref) with wrap into (-pi, pi].
* smooth (``smooth=True``, used by the gradient-based solver): ||v|| -> sqrt(|v|^2 + delta_d^2);
  the branch of (23)-(24) -> 1/(smax(z) + eps) + (C_max - 1/eps) * sigmoid(-z / delta_z) with
  smax(z) = (z + sqrt(z^2 + delta_z^2)) / 2, which equals (23) to O(delta_z^2 / z) for z >> delta_z and tends
  to C_max for z << -delta_z; wrap(e)^2 -> 2 (1 - cos e), equal to e^2 + O(e^4).

Chance constraint (30), deterministic form. For a Gaussian obstacle position o ~ N(mu, Sigma) and a robot
position p at distance d = ||p - mu|| with unit direction n = (p - mu) / d, the event ||p - o|| <= d_safe
implies n^T (o - mu) >= d - d_safe (project p - o on n). Hence

    Pr(||p - o|| <= d_safe) <= 1 - Phi((d - d_safe) / sqrt(n^T Sigma n)),

and (30) holds whenever  d - d_safe >= Phi^{-1}(1 - epsilon) * sqrt(n^T Sigma n).  Because
n^T Sigma n <= lambda_max(Sigma), the inflated constraint (29) with k = Phi^{-1}(1 - epsilon) implies it.
This is a sufficient (conservative) condition, not an approximation.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import casadi as ca
import numpy as np
from scipy.stats import norm

from riskmpc.mapping.risk_map import lambda_max_2x2

__all__ = [
    "CasadiOps",
    "NumpyOps",
    "chance_quantile",
    "collision_risk",
    "heading_error_sq",
    "lambda_max_2x2",
    "map_gaussian_risk",
    "safe_distance",
    "safety_margin",
]

DELTA_D = 1e-3  # m, smoothing of the Euclidean norm
DELTA_Z = 0.02  # m, smoothing of the risk branch (23)/(24)


class NumpyOps:
    """Backend for batched exact evaluation."""

    sqrt = staticmethod(np.sqrt)
    tanh = staticmethod(np.tanh)
    exp = staticmethod(np.exp)
    cos = staticmethod(np.cos)
    sin = staticmethod(np.sin)
    atan2 = staticmethod(np.arctan2)
    fmax = staticmethod(np.maximum)
    fmin = staticmethod(np.minimum)

    @staticmethod
    def where(cond: Any, a: Any, b: Any) -> Any:
        return np.where(cond, a, b)


class CasadiOps:
    """Backend for symbolic CasADi expressions."""

    sqrt = staticmethod(ca.sqrt)
    tanh = staticmethod(ca.tanh)
    exp = staticmethod(ca.exp)
    cos = staticmethod(ca.cos)
    sin = staticmethod(ca.sin)
    atan2 = staticmethod(ca.atan2)
    fmax = staticmethod(ca.fmax)
    fmin = staticmethod(ca.fmin)

    @staticmethod
    def where(cond: Any, a: Any, b: Any) -> Any:
        return ca.if_else(cond, a, b)


@functools.lru_cache(maxsize=64)
def chance_quantile(epsilon: float) -> float:
    """Phi^{-1}(1 - epsilon): the standard-normal quantile of the chance constraint (30)."""
    if not 0 < epsilon < 0.5:
        raise ValueError(f"chance epsilon must lie in (0, 0.5), got {epsilon!r}")
    return float(norm.ppf(1.0 - epsilon))


def safe_distance(robot_radius: float, obstacle_radius: Any, d_margin: float) -> Any:
    """d_safe = r_r + r_o + d_margin, eq. (22)."""
    return robot_radius + obstacle_radius + d_margin


def distance(ops: Any, dx: Any, dy: Any, smooth: bool) -> Any:
    """||p - mu||, eq. (21) (smoothed by DELTA_D when ``smooth``)."""
    return ops.sqrt(dx * dx + dy * dy + (DELTA_D**2 if smooth else 0.0))


def collision_risk(
    ops: Any,
    dx: Any,
    dy: Any,
    sqrt_lambda: Any,
    d_safe: Any,
    *,
    k_sigma: float,
    epsilon: float,
    c_max: float,
    influence_distance: float | None,
    smooth: bool,
) -> Any:
    """Risk C^(j)_{k+i} of one obstacle at one step, eq. (21)-(25).

    dx, dy: p^(r)_{k+i|k} - mu^(j)_{k+i} (m); sqrt_lambda: sqrt(lambda_max(Sigma^(j)_{k+i})) (m);
    d_eff = ||(dx, dy)|| - k sqrt_lambda (25); C = 1 / (d_eff - d_safe + eps) if d_eff > d_safe (23),
    else C_max (24). With ``influence_distance`` z_c the branch (23) becomes max(0, 1/(z+eps) - 1/(z_c+eps))."""
    d_eff = distance(ops, dx, dy, smooth) - k_sigma * sqrt_lambda
    z = d_eff - d_safe
    offset = 0.0 if influence_distance is None else 1.0 / (influence_distance + epsilon)
    if not smooth:
        far = 1.0 / (ops.fmax(z, 0.0) + epsilon) - offset
        if influence_distance is not None:
            far = ops.fmax(far, 0.0)
        return ops.where(z > 0, far, c_max)
    zs = 0.5 * (z + ops.sqrt(z * z + DELTA_Z**2))
    near = (c_max - 1.0 / epsilon) * 0.5 * (1.0 - ops.tanh(0.5 * z / DELTA_Z))  # sigmoid(-z/delta), no overflow
    if influence_distance is not None:
        # truncation at z_c as a smooth min(z, z_c) of width delta_z: C^2, no kink for the Newton steps
        zc = influence_distance
        zs = 0.5 * (zs + zc - ops.sqrt((zs - zc) ** 2 + DELTA_Z**2))
    far = 1.0 / (zs + epsilon) - offset
    return far + near


def safety_margin(
    ops: Any,
    dx: Any,
    dy: Any,
    cov_a: Any,
    cov_b: Any,
    cov_d: Any,
    sqrt_lambda: Any,
    d_safe: Any,
    *,
    mode: str,
    k_sigma: float,
    kappa: float,
    smooth: bool,
) -> Any:
    """Signed slack g of the safety constraint at one (step, obstacle); the constraint is g >= 0.

    mode "inflated": g = ||p - mu|| - k sqrt(lambda_max) - d_safe, eq. (25), (29);
    mode "chance":   g = ||p - mu|| - d_safe - kappa sqrt(n^T Sigma n), kappa = Phi^{-1}(1 - eps), eq. (30)
    (see the module docstring); cov_a, cov_b, cov_d are Sigma_xx, Sigma_xy, Sigma_yy."""
    d = distance(ops, dx, dy, smooth)
    if mode == "inflated":
        return d - k_sigma * sqrt_lambda - d_safe
    if mode == "chance":
        d2 = dx * dx + dy * dy + (DELTA_D**2 if smooth else 1e-12)
        var_n = (cov_a * dx * dx + 2.0 * cov_b * dx * dy + cov_d * dy * dy) / d2
        return d - d_safe - kappa * ops.sqrt(ops.fmax(var_n, 0.0) + 1e-12)
    raise ValueError(f"risk.constraint must be 'chance' or 'inflated' here, got {mode!r}")


def map_gaussian_risk(
    ops: Any, px: Any, py: Any, mx: Any, my: Any, lam: Any, *, beta: float, gamma: float, sigma_d: float, sigma_u: float
) -> Any:
    """beta * D_k + gamma * U_k at the point (px, py) from one predicted mean (mx, my) with lambda_max ``lam``,
    the summand of eq. (17)-(18); the caller sums over obstacles j and horizon steps i."""
    r2 = (px - mx) ** 2 + (py - my) ** 2
    return beta * ops.exp(-r2 / (2.0 * sigma_d**2)) + gamma * lam * ops.exp(-r2 / (2.0 * sigma_u**2))


def heading_error_sq(ops: Any, psi: Any, psi_ref: Any, smooth: bool) -> Any:
    """wrap(psi - psi_ref)^2 of (7) (exact), or its smooth surrogate 2 (1 - cos(psi - psi_ref))."""
    e = psi - psi_ref
    if smooth:
        return 2.0 * (1.0 - ops.cos(e))
    w = ops.atan2(ops.sin(e), ops.cos(e))
    return w * w


def _check_finite(name: str, value: float) -> float:
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value
