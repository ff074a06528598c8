"""Planner-side probabilistic occupancy grid with the log-odds update of eq. (15).

    l_k(c) = l_{k-1}(c) + log(p(c | z_k, x_k) / (1 - p(c | z_k, x_k))) - log(p_0(c) / (1 - p_0(c)))   (15)
    p_k(c) = 1 / (1 + exp(-l_k(c)))

with l_0(c) = logit(p_0) and l clamped to [l_min, l_max]. Inverse sensor model p(c | z_k, x_k): cells a beam
crosses before its reading get ``p_free``, the cell containing the reading (when the reading is below
``max_range``) gets ``p_hit``, every other cell is left alone (its term equals logit(p_0) and cancels).

Grid layout as ``riskmpc.types.OccupancyGrid``: ``[iy, ix]`` indexing; the centre of cell (iy, ix) is
(origin_x + (ix + 0.5) res, origin_y + (iy + 0.5) res), in m.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
from pydantic import ValidationError

from riskmpc import checks
from riskmpc.config import GridConfig
from riskmpc.kernels import frozen
from riskmpc.types import FloatArray, OccupancyGrid, RangeScan

__all__ = ["OccupancyGridMap", "logit"]



def logit(p: Any) -> Any:
    """log(p / (1 - p)), elementwise."""
    p = np.asarray(p, dtype=float)
    out = np.log(p) - np.log1p(-p)
    return float(out) if out.ndim == 0 else out


def _cells(length: float, resolution: float) -> int:
    n = length / resolution
    r = round(n)
    return int(r) if abs(n - r) < 1e-6 * max(1.0, n) else int(math.ceil(n))


class OccupancyGridMap:
    """Log-odds occupancy grid l(c) of eq. (15), shape (ny, nx) = (ceil(size_y / res), ceil(size_x / res))."""

    def __init__(self, cfg: GridConfig) -> None:
        if not isinstance(cfg, GridConfig):
            raise ValueError(f"cfg must be a riskmpc.config.GridConfig, got {type(cfg).__name__}")
        self._cfg = cfg
        self._res = float(cfg.resolution)
        self._origin = (float(cfg.origin[0]), float(cfg.origin[1]))
        self._nx = _cells(cfg.size[0], self._res)
        self._ny = _cells(cfg.size[1], self._res)
        self._l0 = logit(cfg.prior)
        if not cfg.l_min <= self._l0 <= cfg.l_max:
            raise ValueError(
                f"the prior log-odds logit(prior={cfg.prior}) = {self._l0:.3f} lies outside"
                f" [l_min, l_max] = [{cfg.l_min}, {cfg.l_max}]"
            )
        self._d_hit = logit(cfg.p_hit) - self._l0
        self._d_free = logit(cfg.p_free) - self._l0
        self._l = np.full((self._ny, self._nx), self._l0)
        self._mark = np.zeros(self._ny * self._nx, dtype=np.uint8)  # scratch of ``update``
        self._touched = np.zeros(self._ny * self._nx, dtype=np.intp)  # scratch: the cells a scan updated
        self._p = _probability(self._l)  # kept with l: a scan recomputes the cells it touched only

    # ------------------------------------------------------------------ geometry
    @property
    def cfg(self) -> GridConfig:
        return self._cfg

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx)."""
        return (self._ny, self._nx)

    @property
    def origin(self) -> tuple[float, float]:
        return self._origin

    @property
    def resolution(self) -> float:
        return self._res

    @property
    def prior(self) -> float:
        return float(self._cfg.prior)

    @property
    def log_odds(self) -> FloatArray:
        """(ny, nx) log-odds l(c), read-only view."""
        view = self._l.view()
        view.setflags(write=False)
        return view

    def cell_centers(self) -> tuple[FloatArray, FloatArray]:
        """1-D arrays of cell-centre x (nx,) and y (ny,) coordinates (m)."""
        xs = np.asarray(self._origin[0] + (np.arange(self._nx) + 0.5) * self._res, dtype=np.float64)
        ys = np.asarray(self._origin[1] + (np.arange(self._ny) + 0.5) * self._res, dtype=np.float64)
        return xs, ys

    def cell_index(self, points: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell c(p) of each point (..., 2): ``(iy, ix, inside)``, integer arrays (...) clipped to the grid and
        a boolean mask of the points that lie inside it (cells are half-open [lo, lo + res))."""
        p = checks.points("points", points)
        fx = np.floor((p[..., 0] - self._origin[0]) / self._res)
        fy = np.floor((p[..., 1] - self._origin[1]) / self._res)
        inside = (fx >= 0) & (fx < self._nx) & (fy >= 0) & (fy < self._ny)
        ix = np.clip(fx, 0, self._nx - 1).astype(np.intp)
        iy = np.clip(fy, 0, self._ny - 1).astype(np.intp)
        return iy, ix, inside

    # ------------------------------------------------------------------ read
    def probabilities(self) -> FloatArray:
        """(ny, nx) occupancy probabilities p_k(c) = 1 / (1 + exp(-l_k(c)))."""
        return self._p.copy()

    def as_grid(self) -> OccupancyGrid:
        """The map as a frozen ``riskmpc.types.OccupancyGrid``."""
        return OccupancyGrid(probabilities=self.probabilities(), origin=self._origin, resolution=self._res)

    def lookup(self, points: Any) -> FloatArray:
        """p(c(p)) for points (..., 2): the probability of the containing cell; p_0 outside the grid."""
        iy, ix, inside = self.cell_index(points)
        p = 1.0 / (1.0 + np.exp(-self._l[iy, ix]))
        return np.where(inside, p, float(self._cfg.prior))

    # ------------------------------------------------------------------ write
    def reset(self) -> None:
        """Every cell back to the prior, l(c) = logit(p_0)."""
        self._l.fill(self._l0)
        self._p = _probability(self._l)

    def recentre(self, x: float, y: float) -> bool:
        """Move the window so that (x, y) is at its centre, by whole cells, if (x, y) is more than a quarter of
        the window off the centre (``GridConfig.follow``); cells that stay in the window keep their log-odds,
        cells that enter it start at the prior. Returns whether it moved."""
        x, y = checks.finite("x", x), checks.finite("y", y)
        res, (ox, oy) = self._res, self._origin
        half_x, half_y = 0.5 * self._nx * res, 0.5 * self._ny * res
        if abs(x - (ox + half_x)) <= 0.5 * half_x and abs(y - (oy + half_y)) <= 0.5 * half_y:
            return False
        dx, dy = round((x - ox - half_x) / res), round((y - oy - half_y) / res)  # cells the window moves by
        if dx == 0 and dy == 0:
            return False
        old, new = self._l, np.full_like(self._l, self._l0)
        # new cell (iy, ix) is old cell (iy + dy, ix + dx)
        keep_x, keep_y = self._nx - abs(dx), self._ny - abs(dy)
        if keep_x > 0 and keep_y > 0:
            new[max(0, -dy):max(0, -dy) + keep_y, max(0, -dx):max(0, -dx) + keep_x] = \
                old[max(0, dy):max(0, dy) + keep_y, max(0, dx):max(0, dx) + keep_x]
        self._l = new
        self._p = _probability(new)
        self._origin = (ox + dx * res, oy + dy * res)
        return True

    def update(self, scan: RangeScan) -> None:
        """Apply eq. (15) for one scan (compiled with numba: ``_apply_scan``).

        Each beam from ``scan.pose`` at world angle heading + angle is sampled at spacing <= res / 2 from
        its origin up to (not including) its reading min(range, max_range); the sampled cells are "free".
        A reading below ``max_range`` marks its cell "hit". A cell is updated at most once per scan, hit
        winning over free; cells outside the grid are ignored."""
        if not isinstance(scan, RangeScan):
            raise ValueError(f"scan must be a riskmpc.types.RangeScan, got {type(scan).__name__}")
        x, y, heading = (float(v) for v in scan.pose)
        theta = heading + scan.angles
        # the beam directions from NumPy (its cos and sin), the sampling and marking compiled: one pass over
        # the samples instead of a dozen over a (beams, samples) array
        nt = _apply_scan(self._l.reshape(-1), self._mark, self._touched, x, y, np.cos(theta), np.sin(theta),
                         frozen(scan.ranges), scan.max_range, self._origin[0], self._origin[1],
                         self._res, self._nx, self._ny, self._d_free, self._d_hit, self._cfg.l_min, self._cfg.l_max)
        cells = self._touched[:nt]
        self._p.reshape(-1)[cells] = _probability(self._l.reshape(-1)[cells])  # NumPy's numbers, as a full pass

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_grid(cls, grid: OccupancyGrid, cfg: GridConfig | None = None) -> OccupancyGridMap:
        """A map seeded from an external ``OccupancyGrid`` (e.g. delivered by a robot): its origin,
        resolution and shape, l(c) = logit(p(c)) clamped to [l_min, l_max]. ``cfg`` supplies the prior and
        the inverse sensor model for later updates (default ``GridConfig()``)."""
        if not isinstance(grid, OccupancyGrid):
            raise ValueError(f"grid must be a riskmpc.types.OccupancyGrid, got {type(grid).__name__}")
        base = GridConfig() if cfg is None else cfg
        if not isinstance(base, GridConfig):
            raise ValueError(f"cfg must be a riskmpc.config.GridConfig, got {type(cfg).__name__}")
        ny, nx = grid.shape
        if ny < 1 or nx < 1:
            raise ValueError(f"grid must have at least one cell, got shape {grid.shape}")
        data = base.model_dump()
        data.update(origin=grid.origin, size=(nx * grid.resolution, ny * grid.resolution), resolution=grid.resolution)
        try:
            new_cfg = GridConfig.model_validate(data)
        except ValidationError as err:
            raise ValueError(f"grid does not give a valid GridConfig: {err.errors()[0]['msg']}") from None
        out = cls(new_cfg)
        if out.shape != (ny, nx):  # pragma: no cover - guarded by _cells
            raise ValueError(f"grid shape {(ny, nx)} cannot be represented (got {out.shape})")
        with np.errstate(divide="ignore"):
            lo = logit(np.clip(grid.probabilities, 1e-12, 1.0 - 1e-12))
        # C order: ``update`` writes through a flat view of it (an F-ordered grid would make that a copy)
        out._l = np.ascontiguousarray(np.clip(np.asarray(lo, dtype=float).reshape(ny, nx), new_cfg.l_min,
                                              new_cfg.l_max))
        out._p = _probability(out._l)
        return out


def _probability(l: np.ndarray) -> FloatArray:
    """p = 1 / (1 + exp(-l)), elementwise (NumPy's exp: the same numbers for a cell in any array)."""
    return np.asarray(1.0 / (1.0 + np.exp(-l)), dtype=np.float64)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _clip_to_slab(t_in: float, t_out: float, p: float, d: float, n: float) -> tuple[float, float]:
    """[t_in, t_out] narrowed to the t where p + d t lies in [0, n] (one axis of the grid window, in cells);
    t_out = -1 when the line never does (d = 0 with p outside [0, n))."""
    if d == 0.0:
        return (t_in, -1.0) if p < 0.0 or p >= n else (t_in, t_out)
    a, z = -p / d, (n - p) / d
    return max(t_in, min(a, z)), min(t_out, max(a, z))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _apply_scan(l: np.ndarray, mark: np.ndarray, touched: np.ndarray, x: float, y: float, cos: np.ndarray,
                sin: np.ndarray, ranges: np.ndarray, max_range: float, ox: float, oy: float, res: float, nx: int,
                ny: int, d_free: float, d_hit: float, l_min: float, l_max: float) -> int:  # pragma: no cover - compiled
    """Eq. (15) for one scan on the flat log-odds ``l`` (ny nx,), in place: ``OccupancyGridMap.update``'s
    rule. Beam b is sampled at t_j = j / 2 cells from its origin, j < ceil(2 reading / res), reading =
    min(range, max_range); a sample inside the grid marks its cell free; a reading below ``max_range`` marks
    its end point's cell hit (hit wins). Each marked cell then gets its one increment and the clamp.
    ``mark`` (ny nx,) is zero on entry and on return (scratch kept between scans: no allocation of the grid);
    ``touched`` (ny nx,) receives the updated cells, each once: returns their number. Only the samples of a
    beam's stretch through the grid are visited."""
    cx = (x - ox) / res
    cy = (y - oy) / res
    nb = ranges.shape[0]
    counts = np.empty(nb, dtype=np.intp)
    for b in range(nb):
        counts[b] = int(math.ceil(min(2.0 * (min(ranges[b], max_range) / res), 4.0e18)))
    nt = 0
    for b in range(nb):
        c, s = cos[b], sin[b]
        # only the samples that can lie inside the grid: t in [t_in, t_out] of the beam's line through the
        # window [0, nx] x [0, ny] (cells), one sample of margin each side (the same samples, the same cells, and
        # a beam from far away or of a huge range costs what its part inside the window costs)
        t_in, t_out = _clip_to_slab(0.0, math.inf, cx, c, nx)
        t_in, t_out = _clip_to_slab(t_in, t_out, cy, s, ny)
        if not t_out >= t_in:  # misses the window (or NaN): no sample inside
            continue
        j0 = max(0, int(min(2.0 * t_in, 4.0e18)) - 1)
        j1 = counts[b] if t_out == math.inf else min(counts[b], int(min(2.0 * t_out, 4.0e18)) + 2)
        for j in range(j0, j1):
            t = j * 0.5
            gx = c * t + cx
            gy = s * t + cy
            # floor(g) in [0, n) <=> g in [0, n), and for g >= 0 truncation is the floor
            if gx >= 0.0 and gx < nx and gy >= 0.0 and gy < ny:
                f = int(gy) * nx + int(gx)
                if mark[f] == 0:
                    mark[f] = 1
                    touched[nt] = f
                    nt += 1
    for b in range(nb):
        r = ranges[b]
        if r < max_range:
            hx = (x + r * cos[b] - ox) / res
            hy = (y + r * sin[b] - oy) / res
            if hx >= 0.0 and hx < nx and hy >= 0.0 and hy < ny:
                f = int(hy) * nx + int(hx)
                if mark[f] == 0:
                    touched[nt] = f
                    nt += 1
                mark[f] = 2
    for i in range(nt):
        f = touched[i]
        v = l[f] + (d_hit if mark[f] == 2 else d_free)
        l[f] = min(max(v, l_min), l_max)  # every other cell is inside [l_min, l_max] already
        mark[f] = 0
    return nt
