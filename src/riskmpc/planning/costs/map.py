"""The map term of (27): w_r rho sum_i R_k(c(p_i)), the risk map R = alpha p + beta D + gamma U of (16)-(18) read
at the cell c(p_i) of each planned position.

Exact (``MapRisk.exact``, the sampling solver and the report): the occupancy of the cell that holds the
point and D, U at that cell's centre, summed over every obstacle and horizon step (``map_risk_exact``; a
solve tabulates it on the cells it can reach, ``MapRiskTable``). Smooth (``MapRisk.smooth``, the NLP and the
OCP): the bilinear interpolant of the map window's table (``riskmpc.planning.solvers.nlp.window``), whose
Gaussian part is ``map_gaussian_nodes``.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numba
import numpy as np

from riskmpc.config import PlannerConfig
from riskmpc.kernels import frozen
from riskmpc.planning.costs.base import StageSymbols, Trajectories
from riskmpc.planning.problem import ProblemData
from riskmpc.planning.risk import NumpyOps, map_gaussian_risk
from riskmpc.types import FloatArray, OccupancyGrid

__all__ = ["MapRisk", "MapRiskTable", "map_gaussian_nodes", "map_risk_exact", "occupancy_at_cells"]


class MapRisk:
    """w_r rho sum_{i=1..N} R_k(c(p_i)) of (26)-(27)."""

    name = "map"

    @staticmethod
    def per_step(t: Trajectories) -> FloatArray:
        """R_k(c(p_i)) per step, (B, N): from the batch's ``map_table`` when it has one."""

        def compute() -> FloatArray:
            x = t.steps
            if t.map_table is not None:
                return np.asarray(t.map_table(x[..., 0], x[..., 1]))
            return map_risk_exact(x[..., 0], x[..., 1], t.data, t.cfg)

        return t.shared("map_risk", compute)

    def exact(self, t: Trajectories) -> FloatArray:
        w = t.cfg.weights
        return np.asarray(w.risk * w.map * self.per_step(t).sum(axis=1))

    def smooth(self, s: StageSymbols) -> Any:
        w = s.cfg.weights
        return w.risk * w.map * s.funs.interp(ca.vertcat(s.at[0] - s.wpos[0], s.at[1] - s.wpos[1]), s.table)


def occupancy_at_cells(grid: OccupancyGrid | None, px: FloatArray, py: FloatArray, prior: float) -> tuple[
    FloatArray, FloatArray, FloatArray
]:
    """Occupancy p_k(c(p)) and the centre of cell c(p) for points (...). The cells continue the grid's lattice
    beyond its edges: outside the grid c(p) is the cell the grid would have there, of occupancy ``prior`` (the
    map knows nothing of it). A non-finite point (or one beyond 1e15 cells) gets the prior and itself as 'centre'."""
    if grid is None:
        return np.full(np.shape(px), prior), np.asarray(px, float), np.asarray(py, float)
    px, py = np.broadcast_arrays(np.asarray(px, dtype=np.float64), np.asarray(py, dtype=np.float64))
    shape = px.shape
    occ, cx, cy = np.empty(shape), np.empty(shape), np.empty(shape)
    _cells_at(frozen(px).reshape(-1), frozen(py).reshape(-1), frozen(grid.probabilities), float(grid.origin[0]),
              float(grid.origin[1]), float(grid.resolution), float(prior), occ.reshape(-1), cx.reshape(-1),
              cy.reshape(-1))
    return occ, cx, cy


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _cells_at(px: np.ndarray, py: np.ndarray, p: np.ndarray, ox: float, oy: float, res: float, prior: float,
              occ: np.ndarray, cx: np.ndarray, cy: np.ndarray) -> None:  # pragma: no cover - compiled
    """``occupancy_at_cells`` for flat points: the cell c(p) = floor((p - origin) / res) and its centre; inside
    the grid its occupancy, outside the prior (a non-finite point, or one beyond 1e15 cells: the prior and the
    point itself)."""
    ny, nx = p.shape
    for k in range(px.size):
        ax, ay = (px[k] - ox) / res, (py[k] - oy) / res
        if not (abs(ax) < 1e15 and abs(ay) < 1e15):  # not finite (or no cell index in an int64)
            occ[k], cx[k], cy[k] = prior, px[k], py[k]
            continue
        fx, fy = math.floor(ax), math.floor(ay)
        cx[k] = ox + (fx + 0.5) * res
        cy[k] = oy + (fy + 0.5) * res
        if fx >= 0 and fx < nx and fy >= 0 and fy < ny:
            occ[k] = p[int(fy), int(fx)]
        else:
            occ[k] = prior


def map_risk_exact(
    px: FloatArray, py: FloatArray, data: ProblemData, cfg: PlannerConfig
) -> FloatArray:
    """R_k(c(p)) of (16)-(18) at points (...): occupancy of the cell containing p, and D, U at that cell's
    centre, summed over all obstacles and horizon steps."""
    r = cfg.risk
    occ, cx, cy = occupancy_at_cells(data.occupancy, px, py, cfg.grid.prior)
    total = r.alpha * occ
    if data.num_obstacles:
        mx = data.obs_mean[..., 0].reshape(-1)
        my = data.obs_mean[..., 1].reshape(-1)
        lam = data.lambda_max.reshape(-1)
        flat_x = np.reshape(cx, (-1, 1))
        flat_y = np.reshape(cy, (-1, 1))
        g = map_gaussian_risk(
            NumpyOps, flat_x, flat_y, mx[None, :], my[None, :], lam[None, :],
            beta=r.beta, gamma=r.gamma, sigma_d=r.sigma_d, sigma_u=r.sigma_u,
        )
        total = total + g.sum(axis=1).reshape(np.shape(occ))
    return total


_EXP_M40 = math.exp(-40.0)


def map_gaussian_nodes(
    xs: FloatArray, ys: FloatArray, data: ProblemData, cfg: PlannerConfig, *, tolerance: float = 1e-12
) -> FloatArray:
    """beta D + gamma U of (17)-(18) at the nodes of a rectilinear grid, shape (len(ys), len(xs)).

    Entry [iy, ix] is the sum over every obstacle j and horizon step i of the summand of (17)-(18) at the point
    (xs[ix], ys[iy]), the same number as ``map_risk_exact`` minus its occupancy term at that point (when the point
    is a cell centre). The Gaussians factorise over the axes, so the double sum is two matrix products
    (ny, M) @ (M, nx) for the M = J N predicted means. Means farther than
    sigma sqrt(2 ln(1 / tolerance)) (per length scale) outside the node box are skipped: each of them would add
    less than tolerance * (beta + gamma lambda_max) to any node. Axis factors below exp(-40) (4e-18) are set to
    zero: they only change terms below 4e-18 of their weight, and keep the products out of the subnormal range
    (where floating-point arithmetic is a hundred times slower)."""
    r = cfg.risk
    out = np.zeros((ys.size, xs.size))
    if data.num_obstacles == 0 or xs.size == 0 or ys.size == 0:
        return out
    mx = data.obs_mean[..., 0].reshape(-1)
    my = data.obs_mean[..., 1].reshape(-1)
    lam = data.lambda_max.reshape(-1)
    cut = max(r.sigma_d, r.sigma_u) * math.sqrt(2.0 * math.log(1.0 / tolerance))
    keep = (mx >= xs[0] - cut) & (mx <= xs[-1] + cut) & (my >= ys[0] - cut) & (my <= ys[-1] + cut)
    if not keep.any():
        return out
    mx, my, lam = mx[keep], my[keep], lam[keep]
    dx2 = (xs[:, None] - mx[None, :]) ** 2  # (nx, M)
    dy2 = (ys[:, None] - my[None, :]) ** 2  # (ny, M)

    def factor(d2: FloatArray, sigma: float) -> FloatArray:
        # exp(-a) for a < 40, else 0 (in place: a few passes over the (n, M) array)
        a = d2 * (-1.0 / (2.0 * sigma**2))
        np.maximum(a, -40.0, out=a)
        np.exp(a, out=a)
        np.multiply(a, a > _EXP_M40, out=a)  # zero where <= exp(-40): a multiply, half the time of a masked store
        return a

    if r.beta:
        out += r.beta * _small_gemm(factor(dy2, r.sigma_d), factor(dx2, r.sigma_d))
    if r.gamma:
        out += r.gamma * _small_gemm(factor(dy2, r.sigma_u) * lam[None, :], factor(dx2, r.sigma_u))
    return out


def _small_gemm(a: FloatArray, b: FloatArray) -> FloatArray:
    """a @ b.T for a (m, K), b (n, K), summed over chunks of K small enough (m n k < 2^18) that OpenBLAS keeps
    each product on one thread: its threaded path can take milliseconds for these sizes when other processes
    share the cores, the single-threaded one tens of microseconds."""
    m, k = a.shape
    n = b.shape[0]
    step = max(1, (1 << 18) // max(1, m * n))
    if k <= step:
        return a @ b.T
    out = a[:, :step] @ b[:, :step].T
    for s in range(step, k, step):
        out += a[:, s : s + step] @ b[:, s : s + step].T
    return out


_MAX_HALF_CELLS = 256  # a MapRiskTable spans at most 2 * 256 + 1 cells per axis (2 MB of values)


class MapRiskTable:
    """R_k(c) of (16)-(18) tabulated on the cells within ``radius`` of ``center``: ``table(px, py)`` equals
    ``map_risk_exact(px, py, data, cfg)`` exactly (the value of a point is that of its cell), computed once
    per solve instead of once per sample. The window is not cut at the grid's edges: its cells beyond them are
    those of ``occupancy_at_cells`` (the prior), so a robot near the edge of its map reads the table too. The
    window is at most ``2 * _MAX_HALF_CELLS + 1`` cells wide (51 m at 0.1 m cells: more than any robot reaches
    in a horizon); points outside it are evaluated directly."""

    def __init__(self, data: ProblemData, cfg: PlannerConfig, center: FloatArray, radius: float,
                 factorised: bool = False) -> None:
        """``factorised``: D and U of the cells by ``map_gaussian_nodes`` (two matrix products; equal to
        ``map_risk_exact`` up to rounding and terms below 1e-12 of their weight), for long horizons and many
        obstacles, where the direct sum costs milliseconds."""
        self.data, self.cfg = data, cfg
        g = data.occupancy
        if g is None:
            raise ValueError("MapRiskTable needs an occupancy grid to define the cells")
        res, (ox, oy) = g.resolution, g.origin
        span = min(float(radius), _MAX_HALF_CELLS * res)  # a bounded table: beyond it, the direct evaluation
        self.ix0 = int(np.floor((center[0] - span - ox) / res))
        self.iy0 = int(np.floor((center[1] - span - oy) / res))
        ix1 = int(np.floor((center[0] + span - ox) / res)) + 1
        iy1 = int(np.floor((center[1] + span - oy) / res)) + 1
        xs = ox + (np.arange(self.ix0, max(ix1, self.ix0)) + 0.5) * res
        ys = oy + (np.arange(self.iy0, max(iy1, self.iy0)) + 0.5) * res
        cx, cy = np.meshgrid(xs, ys)
        if not cx.size:
            self.values = np.zeros((0, 0))
        elif factorised:
            occ = occupancy_at_cells(g, cx, cy, cfg.grid.prior)[0]
            nodes = map_gaussian_nodes(np.asarray(xs, dtype=float), np.asarray(ys, dtype=float), data, cfg)
            self.values = cfg.risk.alpha * occ + nodes
        else:
            self.values = map_risk_exact(cx, cy, data, cfg)
        self.res, self.ox, self.oy = res, ox, oy

    def __call__(self, px: FloatArray, py: FloatArray) -> FloatArray:
        ix = np.floor((px - self.ox) / self.res).astype(int) - self.ix0
        iy = np.floor((py - self.oy) / self.res).astype(int) - self.iy0
        h, w = self.values.shape
        inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
        out = np.empty(np.shape(px))
        out[inside] = self.values[iy[inside], ix[inside]]
        if not inside.all():
            out[~inside] = map_risk_exact(px[~inside], py[~inside], self.data, self.cfg)
        return out
