"""Collision risk (21)-(25), the safety constraints (29) and the chance-constraint reformulation of (30), and the
summand of the risk-map terms (17)-(18), written once against a tiny math backend so that NumPy (batched, exact)
and CasADi (symbolic) evaluate the very same expressions; beside them their compiled twins on the problem data
(``obstacle_risk_exact``, ``safety_violation``, and ``slot_slacks`` of the NLP's constraint slots), operation
for operation the same arithmetic (tests hold them to the same numbers).

Two variants of the non-smooth pieces exist, selected by ``smooth``:

* exact (``smooth=False``): the paper's piecewise forms. ||.|| is the Euclidean norm; (23)-(24) switch to
  C_max at d_eff <= d_safe; the heading error is wrap(psi - psi_ref) with wrap into (-pi, pi].
* smooth (``smooth=True``, used by the gradient-based solver): ||v|| -> sqrt(|v|^2 + delta_d^2);
  the branch of (23)-(24) -> 1/(smax(z) + eps) + (C_max - 1/eps) * sigmoid(-z / delta_z) with
  smax(z) = (z + sqrt(z^2 + delta_z^2)) / 2, which equals (23) to O(delta_z^2 / z) for z >> delta_z and tends
  to C_max for z << -delta_z.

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
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numba
import numpy as np
from scipy.stats import norm

from riskmpc.config import PlannerConfig
from riskmpc.kernels import frozen
from riskmpc.mapping.risk_map import lambda_max_2x2
from riskmpc.planning.problem import ProblemData
from riskmpc.types import FloatArray

__all__ = [
    "CasadiOps",
    "NumpyOps",
    "Ops",
    "chance_quantile",
    "collision_risk",
    "first_contacts",
    "lambda_max_2x2",
    "map_gaussian_risk",
    "obstacle_risk_exact",
    "safe_distance",
    "safety_margin",
    "safety_violation",
    "slot_slacks",
]

DELTA_D = 1e-3  # m, smoothing of the Euclidean norm
DELTA_Z = 0.02  # m, smoothing of the risk branch (23)/(24)


@dataclass(frozen=True)
class Ops:
    """The elementary functions the formulas of this module call, from one backend: ``NumpyOps`` for batched
    exact evaluation, ``CasadiOps`` for symbolic CasADi expressions."""

    sqrt: Callable[..., Any]
    tanh: Callable[..., Any]
    exp: Callable[..., Any]
    cos: Callable[..., Any]
    sin: Callable[..., Any]
    atan2: Callable[..., Any]
    fmax: Callable[..., Any]
    fmin: Callable[..., Any]
    where: Callable[[Any, Any, Any], Any]  # where(cond, a, b): a where cond holds, else b


NumpyOps = Ops(sqrt=np.sqrt, tanh=np.tanh, exp=np.exp, cos=np.cos, sin=np.sin, atan2=np.arctan2,
               fmax=np.maximum, fmin=np.minimum, where=np.where)
CasadiOps = Ops(sqrt=ca.sqrt, tanh=ca.tanh, exp=ca.exp, cos=ca.cos, sin=ca.sin, atan2=ca.atan2,
                fmax=ca.fmax, fmin=ca.fmin, where=ca.if_else)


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


# ------------------------------------------------------------------ compiled twins on the problem data
def obstacle_risk_exact(states: FloatArray, data: ProblemData, cfg: PlannerConfig) -> FloatArray:
    """Sum over obstacles j of C^(j)_{k+i}, eq. (23)-(25), for states (B, N+1, 5) -> (B, N) (steps i = 1..N)."""
    b, n1, _ = states.shape
    if data.num_obstacles == 0:
        return np.zeros((b, n1 - 1))
    data.check_steps(n1 - 1, f"obstacle_risk_exact's states {states.shape}")
    r = cfg.risk
    zc = r.influence_distance
    out = np.empty((b, n1 - 1))
    _collision_risks(frozen(states[:, 1:, 0]), frozen(states[:, 1:, 1]), frozen(data.obs_mean),
                     np.ascontiguousarray(data.sqrt_lambda, dtype=np.float64),
                     np.asarray(safe_distance(cfg.robot_radius, data.obs_radius, r.d_margin), dtype=np.float64),
                     float(r.k_sigma), float(r.epsilon), float(r.c_max),
                     0.0 if zc is None else 1.0 / (zc + r.epsilon), zc is not None, out)
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _collision_risks(px: np.ndarray, py: np.ndarray, mean: np.ndarray, sqrt_lambda: np.ndarray, d_safe: np.ndarray,
                     k_sigma: float, epsilon: float, c_max: float, offset: float, truncated: bool,
                     out: np.ndarray) -> None:  # pragma: no cover - compiled
    """The sum over obstacles j of ``risk.collision_risk`` (exact, not smooth) of (23)-(25) into out (B, N) for
    positions px, py (B, N) of steps 1..N and obstacles mean (J, N, 2), sqrt_lambda (J, N), d_safe (J,),
    operation for operation: d_eff = ||p - mu|| - k sqrt_lambda, z = d_eff - d_safe, C = 1 / (max(z, 0) + eps)
    - offset (at least 0 when ``truncated``) if z > 0, else C_max; summed in obstacle order (as NumPy sums the
    (B, N, J) array of the broadcast expressions, whose obstacle axis is not the contiguous one)."""
    nb, n = px.shape
    nj = mean.shape[0]
    for b in range(nb):
        for i in range(n):
            total = 0.0
            for j in range(nj):
                dx = px[b, i] - mean[j, i, 0]
                dy = py[b, i] - mean[j, i, 1]
                z = (math.sqrt(dx * dx + dy * dy + 0.0) - k_sigma * sqrt_lambda[j, i]) - d_safe[j]
                if z > 0.0:
                    far = 1.0 / (z + epsilon) - offset
                    c = max(far, 0.0) if truncated else far
                else:
                    c = c_max
                total = c if j == 0 else total + c
            out[b, i] = total


def safety_violation(states: FloatArray, data: ProblemData, cfg: PlannerConfig, *, split: bool = False) -> FloatArray:
    """Per-step slack s_i = max(0, max_j -g_ij) >= 0 of the safety constraints (29)/(30) over moving obstacles
    and static points, for states (B, N+1, 5) -> (B, N); with ``split`` (B, N, 2): the moving-obstacle and the
    static-point slacks separately (the solvers' two slacks). Zero when ``risk.constraint == "none"``; NaN
    where a state is not finite. Compiled (``_slacks``): the arithmetic of ``risk.safety_margin`` and
    ``risk.distance``, operation for operation (a test holds both to the same numbers)."""
    b, n1, _ = states.shape
    out = np.zeros((b, n1 - 1, 2))
    r = cfg.risk
    if r.constraint == "none":
        return out if split else out[..., 0]
    if r.constraint not in ("chance", "inflated"):
        raise ValueError(f"risk.constraint must be 'chance', 'inflated' or 'none', got {r.constraint!r}")
    if data.num_obstacles or data.num_static:
        data.check_steps(n1 - 1, f"safety_violation's states {states.shape}")
        # the caller's arrays read-only (``riskmpc.kernels``), the ones made here as they are
        _slacks(frozen(states[:, 1:, 0]), frozen(states[:, 1:, 1]), frozen(data.obs_mean), frozen(data.obs_cov),
                np.ascontiguousarray(data.sqrt_lambda, dtype=np.float64),
                np.asarray(safe_distance(cfg.robot_radius, data.obs_radius, r.d_margin), dtype=np.float64),
                frozen(data.static_xy),
                np.asarray(safe_distance(cfg.robot_radius, data.static_radius, r.d_margin), dtype=np.float64),
                r.constraint == "chance", float(r.k_sigma), float(chance_quantile(r.chance_epsilon)), out)
    return out if split else out.max(axis=2)


def first_contacts(states: FloatArray, data: ProblemData, robot_radius: float, steps: int) -> np.ndarray:
    """For rollouts ``states`` (B, N+1, 5): the first of steps 1..``steps`` (counted from 0) at which the
    robot's disc overlaps a moving obstacle's predicted disc (mean position, radius r_r + r_o, no margin) or a
    static point's, ``steps`` where none does; (B,) int64. Compiled (``_first_contacts``)."""
    b, n1, _ = states.shape
    steps = max(0, min(int(steps), n1 - 1))
    out = np.full(b, steps, dtype=np.int64)
    if steps and (data.num_obstacles or data.num_static):
        _first_contacts(frozen(states[:, 1:steps + 1, 0]), frozen(states[:, 1:steps + 1, 1]),
                        frozen(np.asarray(data.obs_mean)[:, :steps]),
                        frozen(robot_radius + np.asarray(data.obs_radius, dtype=float)), frozen(data.static_xy),
                        frozen(robot_radius + np.asarray(data.static_radius, dtype=float)), out)
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _first_contacts(px: np.ndarray, py: np.ndarray, mean: np.ndarray, reach: np.ndarray, static_xy: np.ndarray,
                    static_reach: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """``first_contacts`` into out (B,) (preset to the step count) for positions px, py (B, S) of steps
    1..S, moving obstacles mean (J, S, 2) with contact distances reach (J,), static points (M, 2) with
    static_reach (M,)."""
    nb, n = px.shape
    for b in range(nb):
        for i in range(n):
            x, y = px[b, i], py[b, i]
            hit = False
            for j in range(mean.shape[0]):
                dx = x - mean[j, i, 0]
                dy = y - mean[j, i, 1]
                if dx * dx + dy * dy < reach[j] * reach[j]:
                    hit = True
                    break
            if not hit:
                for m in range(static_xy.shape[0]):
                    dx = x - static_xy[m, 0]
                    dy = y - static_xy[m, 1]
                    if dx * dx + dy * dy < static_reach[m] * static_reach[m]:
                        hit = True
                        break
            if hit:
                out[b] = i
                break


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _slacks(px: np.ndarray, py: np.ndarray, mean: np.ndarray, cov: np.ndarray, sqrt_lambda: np.ndarray,
            d_safe: np.ndarray, static_xy: np.ndarray, static_safe: np.ndarray, chance: bool, k_sigma: float,
            kappa: float, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """``safety_violation``'s slacks into out (B, N, 2) for positions px, py (B, N) of steps 1..N: moving
    obstacles mean (J, N, 2), cov (J, N, 2, 2), sqrt_lambda (J, N), d_safe (J,) with the chance margin (30)
    (``chance``) or the inflated distance (25)/(29); static points (M, 2) with their d_safe (M,). A NaN
    margin gives a NaN slack (as NumPy's max would)."""
    nb, n = px.shape
    nj, nm = mean.shape[0], static_xy.shape[0]
    for b in range(nb):
        for i in range(n):
            x, y = px[b, i], py[b, i]
            if nj:
                worst = -np.inf
                for j in range(nj):
                    dx = x - mean[j, i, 0]
                    dy = y - mean[j, i, 1]
                    d = math.sqrt(dx * dx + dy * dy + 0.0)
                    if chance:
                        d2 = dx * dx + dy * dy + 1e-12
                        cb = 0.5 * (cov[j, i, 0, 1] + cov[j, i, 1, 0])
                        var_n = (cov[j, i, 0, 0] * dx * dx + 2.0 * cb * dx * dy + cov[j, i, 1, 1] * dy * dy) / d2
                        g = d - d_safe[j] - kappa * math.sqrt(max(var_n, 0.0) + 1e-12)
                    else:
                        g = d - k_sigma * sqrt_lambda[j, i] - d_safe[j]
                    if not -g <= worst:  # a larger violation, or NaN (kept: NaN stays NaN)
                        worst = -g
                        if worst != worst:
                            break
                out[b, i, 0] = max(0.0, worst) if worst == worst else worst
            if nm:
                worst = -np.inf
                for m in range(nm):
                    dx = x - static_xy[m, 0]
                    dy = y - static_xy[m, 1]
                    g = math.sqrt(dx * dx + dy * dy + 0.0) - static_safe[m]
                    if not -g <= worst:
                        worst = -g
                        if worst != worst:
                            break
                out[b, i, 1] = max(0.0, worst) if worst == worst else worst


@numba.njit(cache=True, nogil=True, error_model="numpy")
def slot_slacks(px: np.ndarray, py: np.ndarray, cons: np.ndarray, chance: bool, k_sigma: float, kappa: float,
                 delta2: float) -> np.ndarray:  # pragma: no cover - compiled
    """The NLP's slack guess (compiled): per step the slacks (N, 2) max(0, -min g) of the moving obstacle and the
    static-point slots cons (N, kc, 8) (rows [x, y, cov_a, cov_b, cov_d, sqrt_lambda, d_safe, static flag]) at
    positions px, py (N,), with the NLP's smoothed distance (+ delta2 under the root); the arithmetic of
    ``safety_margin``."""
    n, kc = cons.shape[0], cons.shape[1]
    out = np.zeros((n, 2))
    for i in range(n):
        g_mov = np.inf
        g_st = np.inf
        for k in range(kc):
            row = cons[i, k]
            dx = px[i] - row[0]
            dy = py[i] - row[1]
            d2 = dx * dx + dy * dy + delta2
            d = math.sqrt(d2)
            if chance:
                var = (row[2] * dx * dx + 2.0 * row[3] * dx * dy + row[4] * dy * dy) / d2
                g = d - row[6] - kappa * math.sqrt(max(var, 0.0) + 1e-12)
            else:
                g = d - k_sigma * row[5] - row[6]
            # the minima as NumPy's: a NaN stays
            if row[7] > 0.5:
                if g_st == g_st and not g >= g_st:
                    g_st = g
            elif g_mov == g_mov and not g >= g_mov:
                g_mov = g
        out[i, 0] = -g_mov if not -g_mov <= 0.0 else 0.0
        out[i, 1] = -g_st if not -g_st <= 0.0 else 0.0
    return out


