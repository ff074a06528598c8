"""The social context of a track: its nearest neighbours among the other tracks at the last observed step
(the neural predictor's input, and the training samples' context)."""

from __future__ import annotations

import math

import numba
import numpy as np

from riskmpc.kernels import frozen
from riskmpc.types import FloatArray

__all__ = ["nearest_among_histories", "nearest_neighbours"]


def nearest_neighbours(
    centre: FloatArray, cur: FloatArray, prev: FloatArray, k: int, exclude: np.ndarray | None = None
) -> tuple[FloatArray, np.ndarray]:
    """For each of B centres (B, 2), the k nearest of N candidates (positions ``cur`` (N, 2) and one step
    earlier ``prev`` (N, 2)), excluding candidate ``exclude[b]`` (or -1): (B, k, 2, 2) [prev, cur] and a
    (B, k) mask."""
    b = centre.shape[0]
    if np.shape(centre)[1:] != (2,) or np.shape(cur)[1:] != (2,) or np.shape(prev) != np.shape(cur):
        raise ValueError(f"nearest_neighbours needs centre (B, 2), cur (N, 2) and prev (N, 2), got "
                         f"{np.shape(centre)}, {np.shape(cur)} and {np.shape(prev)}")
    out = np.zeros((b, k, 2, 2))
    mask = np.zeros((b, k), dtype=bool)
    n = cur.shape[0]
    if n == 0 or k == 0 or b == 0:
        return out, mask
    excl = np.full(b, -1, dtype=np.int64) if exclude is None else np.asarray(exclude, dtype=np.int64).reshape(-1)
    if excl.shape != (b,) or excl.max() >= n:
        raise ValueError(f"exclude must give one candidate index below {n} (or -1) per centre, got {exclude!r}")
    _nearest(frozen(centre), frozen(cur), frozen(prev), frozen(excl, np.int64), out, mask)
    return out, mask


def nearest_among_histories(hist: FloatArray, k: int) -> tuple[FloatArray, np.ndarray]:
    """``nearest_neighbours`` of the last points of histories (B, h >= 2, 2) that end at the same time, the
    candidates being the other histories (their last point and the one before): (B, k, 2, 2), (B, k)."""
    b = hist.shape[0]
    out = np.zeros((b, k, 2, 2))
    mask = np.zeros((b, k), dtype=bool)
    if b and k:
        _nearest_histories(frozen(hist), out, mask)
    return out, mask


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _nearest_histories(hist: np.ndarray, out: np.ndarray, mask: np.ndarray) -> None:  # pragma: no cover
    """``nearest_among_histories`` into out and mask (zeroed)."""
    cur, prev = hist[:, -1], hist[:, -2]
    _nearest(cur, cur, prev, np.arange(hist.shape[0]), out, mask)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _nearest(centre: np.ndarray, cur: np.ndarray, prev: np.ndarray, exclude: np.ndarray, out: np.ndarray,
             mask: np.ndarray) -> None:  # pragma: no cover - compiled
    """``nearest_neighbours`` into out (B, k, 2, 2) and mask (B, k) (zeroed): per centre the k nearest
    candidates by distance sqrt(dx^2 + dy^2) (ties: candidate order), excluded and non-finite ones left out,
    kept in order by insertion (a stable sort's first k, without sorting all n)."""
    n, k = cur.shape[0], out.shape[1]
    if k == 0:
        return
    best = np.empty(k)  # the distances of the nearest so far, ascending, and their candidates
    which = np.empty(k, dtype=np.int64)
    for b in range(centre.shape[0]):
        found = 0
        for i in range(n):
            dx = cur[i, 0] - centre[b, 0]
            dy = cur[i, 1] - centre[b, 1]
            v = math.sqrt(dx * dx + dy * dy)  # np.linalg.norm's numbers (an overflow to inf leaves the track out)
            if not v < np.inf or i == exclude[b]:  # NaN too
                continue
            if found == k and not v < best[k - 1]:
                continue
            s = min(found, k - 1)  # the slot it takes: after every kept one at most as far (ties: the earlier)
            while s > 0 and v < best[s - 1]:
                best[s], which[s] = best[s - 1], which[s - 1]
                s -= 1
            best[s], which[s] = v, i
            found = min(found + 1, k)
        for s in range(found):
            i = which[s]
            out[b, s, 0, 0], out[b, s, 0, 1] = prev[i, 0], prev[i, 1]
            out[b, s, 1, 0], out[b, s, 1, 1] = cur[i, 0], cur[i, 1]
            mask[b, s] = True
