"""``NeuralPredictor``: the learned predictor of eq. (10)-(14) behind the ``Predictor`` protocol.

1. History and neighbours. Each track is resampled to the model's time step dt_m by linear
   interpolation on the grid t_last - (h-1) dt_m, ..., t_last (tracks may have arbitrary time stamps). When
   every track's last h stamps are one shared grid of step dt_m (to 1e-9 dt_m: a tracker at the model's rate),
   the histories are the tracks' last h positions and the neighbours the histories' last two points, taken
   without interpolation (``_grid_histories``; the same inputs to ~1e-10 m).
   A track spanning less than (h-1) dt_m cannot fill the history and falls back to constant velocity.
   For a social model the
   other tracks observed at t_last (within dt_m) are the candidate neighbours, each given by its
   positions at t_last - dt_m and t_last (interpolated; the earlier one equals the later one when the
   neighbour's track starts after t_last - dt_m, as in training); the K nearest enter the network.
2. Network. Mean offsets mu_k and covariances Sigma_k at tau_k = k dt_m after the last stamp
   (k = 1 .. N_p), all obstacles in one batched forward pass (``NumpyEnsemble``, compiled for a GRU ensemble
   and in NumPy otherwise: the torch model's numbers up to float32 rounding at a fraction of its call
   overhead; the torch model itself, on one thread, for ensembles whose members cannot be stacked); each
   Sigma_k is multiplied by the calibration scale s_k of the checkpoint.
3. Time mapping. The requested times are tau_i = (now - t_last) + i dt, i = 1 .. horizon, so the horizon
   and dt may differ from the model's:
   * 0 <= tau <= N_p dt_m: linear interpolation of mean and covariance between grid points, with the
     anchor mu_0 = last position and Sigma_0 = min_std^2 I at tau = 0 (a convex combination of positive
     definite matrices stays positive definite);
   * tau > N_p dt_m: the mean continues with the model's last predicted velocity
     (mu_N - mu_{N-1}) / dt_m, the covariance grows as Sigma_N (tau / (N_p dt_m))^2 (the growth of a
     velocity uncertainty);
   * tau < 0 (``now`` before the last stamp): clamped to 0.
4. Fallback. A track too short for the history, or a row whose output is not finite (or not positive
   definite) at some step, is predicted by the constant-velocity predictor of (8)-(9) and reported as
   ``sources[j] = "cv-fallback"``.

The checks of step 4 and the time mapping of step 3 run in one compiled pass over the rows (``_finish``), as
do the grid test of step 1 and the neighbour search; every row being then finite and positive definite, the
``Prediction`` is made without its checks and copies.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numba
import numpy as np

from riskmpc.kernels import frozen
from riskmpc.prediction.base import Predictor
from riskmpc.prediction.neighbours import nearest_among_histories, nearest_neighbours
from riskmpc.prediction.neural.inference import NumpyEnsemble
from riskmpc.types import FloatArray, Prediction, Track

if TYPE_CHECKING:  # torch only for a torch model; a weights file (.npz) plans without it
    from riskmpc.prediction.neural.models import AnyModel, ModelFingerprint

__all__ = ["FALLBACK_SOURCE", "PROTOCOLS", "NeuralPredictor", "shipped_model_path"]

FALLBACK_SOURCE = "cv-fallback"
PROTOCOLS: tuple[str, ...] = ("planner", "benchmark")
_SPAN_TOL = 1e-6  # s
_GRID_TOL = 1e-9  # in units of dt_m: a stamp this close to a history grid point is that point
_EPS = float(np.finfo(float).eps)


def shipped_model_path(protocol: str, kind: str = "pt") -> Path:
    """Path of the model shipped for ``protocol`` ("planner": 0.15 s, N_p = 12; "benchmark": 0.4 s, 8 -> 12):
    ``kind`` "pt", the torch checkpoint (for training and evaluation), or "npz", its weights for planning without
    torch (``NeuralPredictor.save_weights``; a test holds both to the same predictions)."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
    if kind not in ("pt", "npz"):
        raise ValueError(f"kind must be 'pt' or 'npz', got {kind!r}")
    return Path(str(resources.files("riskmpc.models") / f"{protocol}.{kind}"))


def _default_fallback() -> Predictor:
    from riskmpc.prediction.cv import ConstantVelocityPredictor

    return ConstantVelocityPredictor(accel_noise=0.5, position_noise=0.05, initial_speed_std=1.0)


def _check_args(horizon: int, dt: float) -> None:
    if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
        raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
    if isinstance(dt, bool) or not isinstance(dt, int | float | np.number) or not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")


def _check_rows(rows: Any, count: int) -> np.ndarray:
    """``rows`` as a 1-D int64 array of indices into ``count`` tracks (ValueError naming them otherwise)."""
    arr = np.asarray(rows)
    if arr.ndim > 1 or (arr.size and not np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"rows must be a sequence of integer track indices, got {rows!r}")
    out = arr.astype(np.int64).reshape(-1)
    if out.size and (out.min() < 0 or out.max() >= count):
        raise ValueError(f"rows must index the {count} tracks, got {out.tolist()}")
    return out


class _TrackTable:
    """The tracks' stamps and positions padded into arrays (J, T) and (J, T, 2) (T = the longest track), for
    linear interpolation of any rows at per-row query times in one vectorised computation (``at``).

    The interpolation is np.interp per track and coordinate, clamped to the track's first and last stamp,
    computed as np.interp's formula lo + w (hi - lo) with w = (q - t_j) / (t_{j+1} - t_j): the same numbers
    for a track whichever other tracks it is computed with."""

    def __init__(self, tracks: Sequence[Track]) -> None:
        lengths = np.array([len(tr) for tr in tracks], dtype=np.int64)
        self.lengths = lengths
        longest = int(lengths.max()) if lengths.size else 1
        if lengths.size and np.all(lengths == longest):
            self.times = np.stack([tr.times for tr in tracks])
            self.positions = np.stack([tr.positions for tr in tracks])
        else:
            self.times = np.full((lengths.size, longest), np.inf)
            self.positions = np.zeros((lengths.size, longest, 2))
            for i, tr in enumerate(tracks):
                self.times[i, : lengths[i]] = tr.times
                self.positions[i, : lengths[i]] = tr.positions
        rows = np.arange(lengths.size)
        #: every track has the same stamps (one sensor that saw them all from the start): ``at`` then computes
        #: the interpolation weights once for all rows that share their query times
        self.uniform = bool(lengths.size) and bool(np.all(self.times == self.times[0]))
        self.first = self.times[:, 0]
        self.last = self.times[rows, lengths - 1]
        self.last_position = self.positions[rows, lengths - 1]

    def at(self, rows: np.ndarray, query: FloatArray) -> FloatArray:
        """Positions (R, Q, 2) of the tracks ``rows`` (R,) at the times ``query`` (R, Q) or (Q,), clamped to
        each track's span."""
        q = np.broadcast_to(np.asarray(query, dtype=float), (rows.size, np.shape(query)[-1]))
        if self.uniform and rows.size and np.all(q == q[:1]):  # the same weights for every row: one row's
            n0 = int(self.lengths[0])
            j, w = self._weights(self.times[0], n0, q[0])
            pos = self.positions[rows]
            lo = pos[:, j]
            return lo + w[None, :, None] * (pos[:, j + 1 if n0 > 1 else j] - lo)
        n = self.lengths[rows]
        times = self.times[rows]
        q = np.clip(q, self.first[rows][:, None], self.last[rows][:, None])
        # np.searchsorted(times, q, side="right") - 1 per row (the padding, +inf, is never <= q)
        j = np.count_nonzero(times[:, None, :] <= q[:, :, None], axis=-1) - 1
        j = np.clip(j, 0, np.maximum(n - 2, 0)[:, None])
        r = np.arange(rows.size)[:, None]
        single = n == 1
        if np.any(single):  # one stamp: the position is constant (j + 1 is padding)
            j1 = np.minimum(j + 1, (n - 1)[:, None])
        else:
            j1 = j + 1
        t0, t1 = times[r, j], times[r, j1]
        span = np.where(single[:, None], 1.0, t1 - t0)
        w = np.where(single[:, None], 0.0, (q - t0) / span)[..., None]
        pos = self.positions[rows]
        lo = pos[r, j]
        return lo + w * (pos[r, j1] - lo)

    @staticmethod
    def _weights(times: FloatArray, n: int, query: FloatArray) -> tuple[np.ndarray, FloatArray]:
        """Lower stamp indices and weights (Q,) of np.interp on one track of n >= 1 stamps ``times[:n]``
        (a single stamp: j = 0, weight 0)."""
        q = np.clip(query, times[0], times[n - 1])
        if n == 1:
            return np.zeros(q.size, dtype=np.int64), np.zeros(q.size)
        j = np.clip(np.searchsorted(times[:n], q, side="right") - 1, 0, n - 2)
        return j, (q - times[j]) / (times[j + 1] - times[j])


class NeuralPredictor:
    """Gaussian obstacle prediction by a trained ``TrajectoryModel`` or ``EnsembleModel``; see the module
    docstring.

    model, metadata: as returned by ``load_checkpoint`` (metadata needs "dt" and may hold
    "calibration": {"scales": [N_p floats]}), or a ``NumpyEnsemble`` and its metadata as ``NumpyEnsemble.load``
    returns them (no torch: ``from_weights``; ``model`` is then None); fallback: the predictor for rows the
    network cannot serve (default: ``ConstantVelocityPredictor(accel_noise=0.5, position_noise=0.05,
    initial_speed_std=1.0)``); min_std: std (m) of the covariance anchor at tau = 0."""

    name = "neural"

    def __init__(
        self,
        model: AnyModel | NumpyEnsemble,
        metadata: dict[str, Any],
        *,
        fallback: Predictor | None = None,
        min_std: float = 0.05,
        calibrated: bool = True,
    ) -> None:
        weights = model if isinstance(model, NumpyEnsemble) else None
        if weights is None:
            from riskmpc.prediction.neural.models import EnsembleModel, TrajectoryModel

            if not isinstance(model, TrajectoryModel | EnsembleModel):
                raise ValueError(f"model must be a TrajectoryModel, EnsembleModel or NumpyEnsemble, got "
                                 f"{type(model).__name__}")
        dt = metadata.get("dt")
        if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"metadata['dt'] must be a positive number of seconds, got {dt!r}")
        if not (math.isfinite(min_std) and min_std > 0):
            raise ValueError(f"min_std must be positive and finite, got {min_std!r}")
        #: the torch model (None for weights loaded without torch; ``_inference_model`` then serves those)
        self.model: AnyModel | None = None if isinstance(model, NumpyEnsemble) else model.eval()
        self._weights = weights
        self._fast: NumpyEnsemble | None = None
        self._fast_of: ModelFingerprint | None = None
        self.metadata = metadata
        self.model_dt = float(dt)
        self.obs_length = int(model.obs_length)
        self.pred_length = int(model.pred_length)
        self.neighbours = int(model.neighbours)  # K of the social pooling (0: none)
        scales = None
        cal = metadata.get("calibration")
        if calibrated and isinstance(cal, dict) and cal.get("scales") is not None:
            scales = np.asarray(cal["scales"], dtype=float)
            if scales.shape != (self.pred_length,) or np.any(~np.isfinite(scales)) or np.any(scales <= 0):
                raise ValueError(
                    f"metadata calibration scales must be {self.pred_length} positive numbers, got {cal['scales']!r}"
                )
        self.scales = np.ones(self.pred_length) if scales is None else scales
        self.fallback = fallback if fallback is not None else _default_fallback()
        from riskmpc.prediction.cv import ConstantVelocityPredictor

        if isinstance(self.fallback, ConstantVelocityPredictor):  # its filter's kernels now, not at a short track
            self.fallback.predict([Track(id=0, times=np.array([0.0]), positions=np.zeros((1, 2)), radius=0.3),
                                   Track(id=1, times=np.array([-0.1, 0.0]), positions=np.zeros((2, 2)), radius=0.3)],
                                  2, 0.1)
        self.min_std = float(min_std)
        self.source = str(model.arch)
        self._grid = self._offsets()  # the history's stamps relative to its last one
        _on_grid(np.zeros((1, self.obs_length)), self._grid, 0.0)  # compiled now, not in a planning step
        # the NumPy copy of the weights now, not in the first step that has histories (~10 ms inside a loop),
        # and the compiled kernels (numba: compiled or loaded from its cache, ~10 ms)
        net = self._inference_model()
        nearest_neighbours(np.zeros((1, 2)), np.zeros((2, 2)), np.zeros((2, 2)), 1, np.array([0]))
        nearest_among_histories(np.zeros((2, 2, 2)), 1)
        self._map_times(np.zeros((1, self.pred_length, 2)), np.tile(np.eye(2), (1, self.pred_length, 1, 1)),
                        np.ones((1, 1)))
        if isinstance(net, NumpyEnsemble):  # and its compiled mixture, through one prediction
            k = self.neighbours
            net.predict(np.zeros((1, self.obs_length, 2)), np.zeros((1, k, 2, 2)) if k else None,
                        np.zeros((1, k), dtype=bool) if k else None)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_checkpoint(cls, path: str | Path, **kwargs: Any) -> NeuralPredictor:
        """Load a checkpoint written by ``save_checkpoint`` (torch), or weights written by ``save_weights`` (a
        ``.npz``: ``from_weights``); ValueError if the file is neither."""
        if Path(path).suffix == ".npz":
            return cls.from_weights(path, **kwargs)
        from riskmpc.prediction.neural.checkpoint import load_checkpoint

        model, meta = load_checkpoint(path)
        return cls(model, meta, **kwargs)

    @classmethod
    def from_weights(cls, path: str | Path, **kwargs: Any) -> NeuralPredictor:
        """The predictor of a weights file written by ``save_weights``, without torch: the same predictions as
        the checkpoint it was written from."""
        weights, meta = NumpyEnsemble.load(path)
        return cls(weights, meta, **kwargs)

    def save_weights(self, path: str | Path) -> Path:
        """Write the model's weights and metadata (dt, calibration) as one ``.npz`` that ``from_weights`` plans
        with, without torch (ValueError for an ensemble whose members cannot be stacked for NumPy)."""
        net = self._inference_model()
        if not isinstance(net, NumpyEnsemble):
            raise ValueError("this model's members cannot be stacked for NumPy inference: no weights file")
        import json

        return net.save(path, json.loads(json.dumps(self.metadata, default=str)))

    @classmethod
    def shipped(cls, protocol: str = "planner", **kwargs: Any) -> NeuralPredictor:
        """The model shipped with the package for ``protocol`` ("planner" or "benchmark"), from its weights
        file (no torch)."""
        return cls.from_weights(shipped_model_path(protocol, "npz"), **kwargs)

    # ------------------------------------------------------------------ prediction
    def histories(self, tracks: Sequence[Track]) -> tuple[FloatArray, np.ndarray]:
        """Histories (J, h, 2) resampled to the model's dt and ending at each track's last stamp, and a
        boolean mask (J,) of the tracks long enough to fill one (other rows are NaN)."""
        return self._histories(_TrackTable(tracks), np.arange(len(tracks)))

    def _histories(self, table: _TrackTable, rows: np.ndarray) -> tuple[FloatArray, np.ndarray]:
        h, dtm = self.obs_length, self.model_dt
        span = (h - 1) * dtm
        out = np.full((rows.size, h, 2), np.nan)
        ok = table.last[rows] - table.first[rows] >= span - _SPAN_TOL * max(1.0, span)
        full = np.flatnonzero(ok)
        if full.size:
            out[full] = table.at(rows[full], table.last[rows[full]][:, None] + self._offsets()[None, :])
        return out, ok

    def _offsets(self) -> FloatArray:
        """The history's times relative to its last stamp, -(h-1) dt_m .. 0."""
        return np.arange(-(self.obs_length - 1), 1, dtype=np.float64) * self.model_dt

    def _grid_histories(self, tracks: Sequence[Track]) -> tuple[FloatArray, float] | None:
        """The histories (J, h, 2) of all ``tracks`` and their common last stamp when every track's last h
        stamps are the same and lie on the model's grid (to 1e-9 dt_m plus the stamps' round-off): each history
        is then the track's last h positions, as ``_histories`` finds; None otherwise (tracks too short, stamps
        that differ between tracks or off the grid)."""
        h = self.obs_length
        times = [tr.times for tr in tracks]
        if min([t.shape[0] for t in times]) < h:
            return None
        stamps = np.array([t[-h:] for t in times])  # equal shapes: np.array stacks, 2x faster than stack
        s0 = stamps[0]
        t_end = float(s0[-1])
        # the tolerance also covers the round-off of large stamps (seconds since 1970: ~2.4e-7 s apart)
        tol = _GRID_TOL * self.model_dt + 8.0 * _EPS * abs(t_end)
        if not _on_grid(stamps, self._grid, tol):
            return None
        return np.array([tr.positions[-h:] for tr in tracks]), t_end

    def _history_neighbours(self, hist: FloatArray, centre: FloatArray | None = None,
                            late: np.ndarray | None = None) -> tuple[FloatArray, np.ndarray]:
        """``_neighbours`` of tracks whose histories ``hist`` (J, h, 2) all end at the same stamp t (every
        track a row): the candidates' positions at t and t - dt_m are the histories' last two points, the last
        one twice for the tracks in ``late`` (starting after t - dt_m); ``centre``: the rows' positions at t
        (default: the histories' last points)."""
        k, rows = self.neighbours, hist.shape[0]
        if k == 0 or rows < 2:
            return np.zeros((rows, k, 2, 2)), np.zeros((rows, k), dtype=bool)
        if centre is None and late is None:  # the compiled search reads the histories' last two points itself
            return nearest_among_histories(hist, k)
        cur = hist[:, -1]
        prev = hist[:, -2] if late is None else np.where(late[:, None], cur, hist[:, -2])
        return nearest_neighbours(cur if centre is None else centre, cur, prev, k, np.arange(rows))

    def neighbour_inputs(self, tracks: Sequence[Track], rows: np.ndarray) -> tuple[FloatArray, np.ndarray]:
        """Neighbours (len(rows), K, 2, 2) = positions [t - dt_m, t] of the K nearest other tracks at each
        row's last stamp t, and their (len(rows), K) mask (see the module docstring)."""
        tracks = list(tracks)
        return self._neighbours(_TrackTable(tracks), _check_rows(rows, len(tracks)))

    def _neighbours(self, table: _TrackTable, rows: np.ndarray, hist: FloatArray | None = None
                    ) -> tuple[FloatArray, np.ndarray]:
        """``neighbour_inputs`` for ``rows`` of ``table``; ``hist``: the rows' histories, if known."""
        k = self.neighbours
        out = np.zeros((rows.size, k, 2, 2))
        mask = np.zeros((rows.size, k), dtype=bool)
        if k == 0 or rows.size == 0 or table.lengths.size < 2:
            return out, mask
        dtm = self.model_dt
        firsts, lasts = table.first, table.last
        if hist is not None and table.uniform and rows.size == lasts.size:  # every track a row, one last stamp
            return self._history_neighbours(hist, table.last_position, firsts - _SPAN_TOL > lasts - dtm)
        t_rows = np.round(lasts[rows], 9)
        if np.all(t_rows == t_rows[0]):  # one sensor: every row's last stamp is the same
            uniq, inverse = t_rows[:1], np.zeros(rows.size, dtype=np.int64)
        else:
            uniq, inverse = np.unique(t_rows, return_inverse=True)
        for u, t in enumerate(uniq):
            sel = np.flatnonzero(inverse == u)
            avail = np.flatnonzero((firsts <= t + dtm) & (lasts >= t - dtm))
            # positions at t and t - dt_m; the earlier one is the later one for a track starting after t - dt_m
            both = table.at(avail, np.array([t, t - dtm]))
            cur = both[:, 0]
            late = firsts[avail] - _SPAN_TOL > t - dtm
            prev = np.where(late[:, None], cur, both[:, 1])
            slot = np.searchsorted(avail, rows[sel])  # avail is sorted: a row's index among the candidates
            slot_c = np.minimum(slot, avail.size - 1)
            exclude = np.where(avail[slot_c] == rows[sel], slot_c, -1)
            out[sel], mask[sel] = nearest_neighbours(table.last_position[rows[sel]], cur, prev, k, exclude)
        return out, mask

    def _network(
        self, hist: FloatArray, neighbours: FloatArray, mask: np.ndarray
    ) -> tuple[FloatArray, FloatArray]:
        """Calibrated offsets (B, N_p, 2) from the last position and covariances (B, N_p, 2, 2)."""
        net = self._inference_model()
        if isinstance(net, NumpyEnsemble):  # its covariances are symmetric by construction
            mean_f, cov_f = net.predict_centred(hist, neighbours, mask)
            return mean_f.astype(float), np.multiply(cov_f, self.scales[:, None, None], dtype=float)
        else:
            origin = hist[:, -1:, :]
            rel = hist - origin
            nb_rel = neighbours - origin[:, :, None, :]
            import torch

            threads = torch.get_num_threads()
            torch.set_num_threads(1)  # a tiny forward pass: one thread avoids spinning against the solver
            try:
                with torch.inference_mode():
                    mean, cov = net.predict(
                        torch.as_tensor(rel, dtype=torch.float32),
                        torch.as_tensor(nb_rel, dtype=torch.float32),
                        torch.as_tensor(mask),
                    )
            finally:
                torch.set_num_threads(threads)
            mean_np, cov_np = mean.double().numpy(), cov.double().numpy()
        cov_np = 0.5 * (cov_np + np.swapaxes(cov_np, -1, -2)) * self.scales[None, :, None, None]
        return mean_np, cov_np

    def _inference_model(self) -> AnyModel | NumpyEnsemble:
        """The model's weights copied for NumPy inference (``NumpyEnsemble``: the same numbers without torch's
        per-call overhead), rebuilt whenever ``self.model`` changed (``ModelFingerprint``: replaced, a weight
        edited in place or replaced, a member swapped, a scale changed); the model itself when its members
        cannot be stacked (different widths, say)."""
        if self._weights is not None:
            return self._weights
        from riskmpc.prediction.neural.models import ModelFingerprint

        model = self.model
        assert model is not None
        if self._fast_of is None or not self._fast_of.matches(model):
            self._fast = NumpyEnsemble(model) if NumpyEnsemble.supports(model) else None
            self._fast_of = ModelFingerprint(model)
        return self._fast if self._fast is not None else model

    def _map_times(
        self, offsets: FloatArray, cov: FloatArray, tau: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Mean offsets and covariances at the times tau (B, H) after each last stamp (step 3 above)."""
        b, h = offsets.shape[0], tau.shape[1]
        mean, covs = np.empty((b, h, 2)), np.empty((b, h, 2, 2))
        _finish(frozen(offsets), frozen(cov), frozen(np.zeros((b, 2))), frozen(tau), self.model_dt,
                self.min_std**2, False, mean, covs, np.ones(b, dtype=np.bool_))
        return mean, covs

    def predict(self, tracks: Sequence[Track], horizon: int, dt: float, now: float | None = None) -> Prediction:
        """Gaussian prediction of every track at now + i dt, i = 1 .. horizon (see the module docstring)."""
        return self.predict_rows(tracks, None, horizon, dt, now)

    def predict_rows(
        self,
        tracks: Sequence[Track],
        rows: Sequence[int] | np.ndarray | None,
        horizon: int,
        dt: float,
        now: float | None = None,
    ) -> Prediction:
        """Like ``predict``, for the tracks ``tracks[rows]`` only, with all ``tracks`` as social context
        (the evaluation gives every pedestrian in view but scores only those with a full window)."""
        _check_args(horizon, dt)
        horizon = int(horizon)
        tracks = list(tracks)
        if now is not None and not math.isfinite(float(now)):
            raise ValueError(f"now must be a finite time in s, got {now!r}")
        targets = np.arange(len(tracks)) if rows is None else _check_rows(rows, len(tracks))
        j = targets.size
        if j == 0:
            return Prediction.empty(horizon, float(dt))
        chosen = tracks if rows is None else [tracks[int(i)] for i in targets]
        steps = dt * np.arange(1, horizon + 1)
        grid = self._grid_histories(tracks) if rows is None else None
        if grid is not None:  # the common case of a robot's tracker: histories and neighbours are slices
            hist, t_end = grid
            nb, nb_mask = self._history_neighbours(hist)
            offsets, covs = self._network(hist, nb, nb_mask)
            # every row asks for the same times (a (1, H) tau serves them all); each row is either the network's
            # or the fallback's
            tau = (steps if now is None else (float(now) - t_end) + steps)[None, :]
            mean, cov = np.empty((j, horizon, 2)), np.empty((j, horizon, 2, 2))
            ok = np.empty(j, dtype=np.bool_)
            _finish(frozen(offsets), frozen(covs), frozen(hist[:, -1]), frozen(tau), self.model_dt, self.min_std**2,
                    True, mean, cov, ok)
        else:
            table = _TrackTable(tracks)
            hist, ok = self._histories(table, targets)
            use = np.flatnonzero(ok)
            mean, cov = np.zeros((j, horizon, 2)), np.zeros((j, horizon, 2, 2))
            if use.size:
                nb, nb_mask = self._neighbours(table, targets[use], hist[use] if rows is None else None)
                offsets, covs = self._network(hist if use.size == j else hist[use], nb, nb_mask)
                start = np.zeros(use.size) if now is None else float(now) - table.last[targets[use]]
                tau = start[:, None] + steps[None, :]
                finite = np.empty(use.size, dtype=np.bool_)
                m, c = np.zeros((use.size, horizon, 2)), np.zeros((use.size, horizon, 2, 2))
                _finish(frozen(offsets), frozen(covs), frozen(table.last_position[targets[use]]), frozen(tau),
                        self.model_dt, self.min_std**2, True, m, c, finite)
                mean[use], cov[use] = m, c
                ok[use[~finite]] = False
        sources = (self.source,) * j
        if not ok.all():
            fb = np.flatnonzero(~ok)
            fp = self.fallback.predict([chosen[i] for i in fb], horizon, float(dt), now=now)
            mean[fb] = fp.mean
            cov[fb] = fp.cov
            sources = tuple(FALLBACK_SOURCE if not good else self.source for good in ok)
        # every row is finite (``_finish`` checked the network's, the fallback's is a Prediction) and positive
        # definite, of the right shapes: the Prediction without its checks and copies
        return _prediction(mean, cov, tuple([t.id for t in chosen]),
                           np.array([t.radius for t in chosen], dtype=float), float(dt), sources)


def _prediction(mean: FloatArray, cov: FloatArray, ids: tuple[int, ...], radii: FloatArray, dt: float,
                sources: tuple[str, ...]) -> Prediction:
    """The ``Prediction`` of arrays known to pass its checks (finite, the shapes of J rows), read-only."""
    out = object.__new__(Prediction)
    for a in (mean, cov, radii):
        a.setflags(write=False)
    for name, value in (("mean", mean), ("cov", cov), ("ids", ids), ("radii", radii), ("dt", dt),
                        ("sources", sources)):
        object.__setattr__(out, name, value)
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _on_grid(stamps: np.ndarray, offsets: np.ndarray, tol: float) -> bool:  # pragma: no cover - compiled
    """Whether every row of stamps (J, h) is the first one and that one is its last stamp plus ``offsets``
    (h,) to ``tol``."""
    s0 = stamps[0]
    for j in range(1, stamps.shape[0]):
        for i in range(stamps.shape[1]):
            if not stamps[j, i] == s0[i]:
                return False
    t_end = s0[-1]
    for i in range(stamps.shape[1]):
        if not abs(s0[i] - (t_end + offsets[i])) <= tol:
            return False
    return True


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _finish(offsets: np.ndarray, cov: np.ndarray, origin: np.ndarray, tau: np.ndarray, dtm: float, min_var: float,
            check: bool, mean_out: np.ndarray, cov_out: np.ndarray, good: np.ndarray) -> None:  # pragma: no cover
    """Steps 3 (and the check of step 4) for B rows of the network's calibrated offsets (B, N_p, 2) and
    covariances (B, N_p, 2, 2) at the times tau (B or 1, H) after their last stamps: ``good[b]`` says whether
    row b is usable (with ``check``: finite, its sum of all entries included, so that an overflow fails,
    positive definite at every step, and finite at every requested time; else every row), and each usable
    row's mean origin[b] + offset and its covariance at tau go into mean_out[b] (H, 2) and cov_out[b] (H, 2, 2)
    (the other rows' are left undefined).
    When every usable row asks for the model's own grid (tau_i = i dt_m to 1e-9 dt_m, H <= N_p) the outputs are
    the network's, exactly; else linear interpolation between grid points from the anchor (0, min_var I) at
    tau = 0, and beyond N_p dt_m the last velocity and a covariance growing as (tau / (N_p dt_m))^2."""
    b_count, n = offsets.shape[0], offsets.shape[1]
    h = tau.shape[1]
    last_row = tau.shape[0] - 1  # one row of tau: every row's
    for b in range(b_count):
        ok = True
        if check:
            total = 0.0
            for i in range(n):
                total += offsets[b, i, 0] + offsets[b, i, 1]
            for i in range(n):
                c00, c01, c10, c11 = cov[b, i, 0, 0], cov[b, i, 0, 1], cov[b, i, 1, 0], cov[b, i, 1, 1]
                total += ((c00 + c01) + c10) + c11
                if not (c00 > 0.0 and c00 * c11 - c01 * c10 > 0.0):
                    ok = False
            if not np.isfinite(total):
                ok = False
        good[b] = ok
    # the model's own grid for every usable row: its outputs as they are
    native = h <= n
    first = -1
    for b in range(b_count):
        if not native:
            break
        if not good[b]:
            continue
        if first < 0:
            first = b
            for i in range(h):
                if not abs(tau[min(b, last_row), i] - dtm * (i + 1)) <= 1e-9 * dtm:
                    native = False
        else:
            for i in range(h):
                if tau[min(b, last_row), i] != tau[min(first, last_row), i]:
                    native = False
    t_end = n * dtm
    for b in range(b_count):
        if not good[b]:
            continue
        ox, oy = origin[b, 0], origin[b, 1]
        for i in range(h):
            if native:
                mean_out[b, i, 0] = ox + offsets[b, i, 0]
                mean_out[b, i, 1] = oy + offsets[b, i, 1]
                for u in range(2):
                    for v in range(2):
                        cov_out[b, i, u, v] = cov[b, i, u, v]
                continue
            t = max(tau[min(b, last_row), i], 0.0)
            if t <= t_end + 1e-12:  # between grid points k and k + 1 (k = 0: the anchor)
                x = min(max(t / dtm, 0.0), float(n))
                k = min(int(np.floor(x)), n - 1)
                w = x - k
                for d in range(2):
                    lo = offsets[b, k - 1, d] if k > 0 else 0.0
                    mean_out[b, i, d] = (ox, oy)[d] + ((1.0 - w) * lo + w * offsets[b, k, d])
                for u in range(2):
                    for v in range(2):
                        lo = cov[b, k - 1, u, v] if k > 0 else (min_var if u == v else 0.0)
                        cov_out[b, i, u, v] = (1.0 - w) * lo + w * cov[b, k, u, v]
            else:  # beyond the last grid point: its velocity, and a growing covariance
                extra = max(t - t_end, 0.0)
                growth = (max(t, t_end) / t_end) ** 2
                for d in range(2):
                    last = offsets[b, n - 1, d]
                    before = offsets[b, n - 2, d] if n > 1 else 0.0
                    vel = (last - before) / dtm
                    mean_out[b, i, d] = (ox, oy)[d] + (last + extra * vel)
                for u in range(2):
                    for v in range(2):
                        cov_out[b, i, u, v] = cov[b, n - 1, u, v] * growth
        if check:  # an overflow on the way (absurd inputs) leaves the row to the fallback too
            for i in range(h):
                for d in range(2):
                    if not np.isfinite(mean_out[b, i, d]):
                        good[b] = False
                for u in range(2):
                    for v in range(2):
                        if not np.isfinite(cov_out[b, i, u, v]):
                            good[b] = False
