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

import numpy as np
from pydantic import ValidationError

from riskmpc.config import GridConfig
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
        p = _points("points", points)
        fx = np.floor((p[..., 0] - self._origin[0]) / self._res)
        fy = np.floor((p[..., 1] - self._origin[1]) / self._res)
        inside = (fx >= 0) & (fx < self._nx) & (fy >= 0) & (fy < self._ny)
        ix = np.clip(fx, 0, self._nx - 1).astype(np.intp)
        iy = np.clip(fy, 0, self._ny - 1).astype(np.intp)
        return iy, ix, inside

    # ------------------------------------------------------------------ read
    def probabilities(self) -> FloatArray:
        """(ny, nx) occupancy probabilities p_k(c) = 1 / (1 + exp(-l_k(c)))."""
        return 1.0 / (1.0 + np.exp(-self._l))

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

    def update(self, scan: RangeScan) -> None:
        """Apply eq. (15) for one scan (vectorised over beams).

        Each beam from ``scan.pose`` at world angle heading + angle is sampled at spacing <= res / 2 from
        its origin up to (not including) its reading min(range, max_range); the sampled cells are "free".
        A reading below ``max_range`` marks its cell "hit". A cell is updated at most once per scan, hit
        winning over free; cells outside the grid are ignored."""
        if not isinstance(scan, RangeScan):
            raise ValueError(f"scan must be a riskmpc.types.RangeScan, got {type(scan).__name__}")
        x, y, heading = (float(v) for v in scan.pose)
        theta = heading + scan.angles
        reading = np.minimum(scan.ranges, scan.max_range)
        cos, sin = np.cos(theta), np.sin(theta)
        res = self._res
        # samples t_j = j / 2 cells (spacing res / 2) along each beam with t_j < reading / res: the first
        # ceil(2 reading / res) of them (j / 2 < r <=> j < 2 r, exact in binary), on a (beams, longest) array
        # whose samples past a beam's count are marked in a spare last cell (the beams are nearly all of one
        # length: no ragged bookkeeping)
        counts = np.ceil(2.0 * (reading / res)).astype(np.intp)
        ncells = self._nx * self._ny
        free = np.zeros(ncells + 1, dtype=bool)
        longest = int(counts.max()) if counts.size else 0
        if longest:
            j = np.arange(longest)
            t = j * 0.5  # (S,) cells
            cx, cy = (x - self._origin[0]) / res, (y - self._origin[1]) / res
            gx = cos[:, None] * t
            gx += cx
            gy = sin[:, None] * t
            gy += cy
            valid = j[None, :] < counts[:, None]  # (B, S)
            # each beam's samples run monotonically from its origin to its last one (j = count - 1): when all
            # of these end points lie inside the grid, so does every sample
            rows = np.flatnonzero(counts)
            last = counts[rows] - 1
            ex, ey = gx[rows, last], gy[rows, last]
            nx, ny = self._nx, self._ny
            if (0 <= cx < nx and 0 <= cy < ny and ex.min() >= 0 and ex.max() < nx and ey.min() >= 0
                    and ey.max() < ny):
                # floor(g) in [0, n) <=> g in [0, n), and for g >= 0 truncation is the floor
                flat = gy.astype(np.intp)
                flat *= nx
                flat += gx.astype(np.intp)
                free[np.where(valid, flat, ncells)] = True
            else:
                free[self._flat(gx, gy, valid)] = True
        free = free[:ncells]
        hits = reading < scan.max_range
        hit = np.zeros(ncells, dtype=bool)
        if np.any(hits):
            hx = x + reading[hits] * cos[hits]
            hy = y + reading[hits] * sin[hits]
            hit[self._flat((hx - self._origin[0]) / res, (hy - self._origin[1]) / res)] = True
        free &= ~hit
        flat = self._l.reshape(-1)
        np.add(flat, self._d_free, out=flat, where=free)  # a masked add: no gather of the selected cells
        np.add(flat, self._d_hit, out=flat, where=hit)
        np.clip(self._l, self._cfg.l_min, self._cfg.l_max, out=self._l)

    def _flat(self, gx: np.ndarray, gy: np.ndarray, keep: np.ndarray | None = None) -> np.ndarray:
        """Flat indices iy * nx + ix of the cells containing the points at grid coordinates (gx, gy) (in cells
        from the origin) that lie inside the grid and, if given, where ``keep`` (repeats kept: the callers mark
        boolean masks, where a repeat costs nothing and sorting them out would cost a sort)."""
        # floor(g) in [0, n) <=> g in [0, n), and for g >= 0 truncation is the floor
        ok = (gx >= 0) & (gx < self._nx) & (gy >= 0) & (gy < self._ny)
        if keep is not None:
            ok &= keep
        return gy[ok].astype(np.intp) * self._nx + gx[ok].astype(np.intp)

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
        out._l = np.clip(np.asarray(lo, dtype=float).reshape(ny, nx), new_cfg.l_min, new_cfg.l_max)
        return out


def _points(name: str, value: Any) -> FloatArray:
    try:
        p = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric array of shape (..., 2), got {value!r}") from None
    if p.ndim < 1 or p.shape[-1] != 2:
        raise ValueError(f"{name} must have shape (..., 2), got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be finite, got non-finite values")
    return p
