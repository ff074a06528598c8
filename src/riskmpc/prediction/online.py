"""Online calibration of predicted covariances: adaptive conformal inference per horizon step.

A predictor's covariances are only as good as the data it was fitted on: on a scene it has never seen, the 95 %
ellipses of a model calibrated offline may cover far less than 95 % of the true positions, and the chance
constraint (30) that trusts them is then no safety constraint. ``OnlineCalibration`` rescales each horizon
step's covariance from the errors the planner observes as time passes, whatever predictor made them
(``OnlineCalibratedPredictor`` wraps any ``Predictor``; ``make_predictor`` does so when
``predictor.online_calibration.enabled``, the default).

Per planning step (one call of ``calibrate``):

1. Scoring. The layer keeps, in a ring buffer over the last ``horizon + 2`` calls, the raw mean and inverse
   covariance of every track's prediction (by track id) and the scale it issued. A prediction made at t for
   step i (time t + (i + 1) dt) is scored at the first call whose observation of that track reaches that time:
   the true position is interpolated between the track's last two stamps, and the score is the squared
   Mahalanobis distance d^2 = e^T Sigma^-1 e under the raw covariance. A target older than the track's
   second-to-last stamp is dropped unscored. A track id that is absent from a call, or whose history restarts
   (its first stamp later than the last one seen), loses its pending predictions: ids may vanish and be reused.
2. Update, per group g and horizon step i (groups: the row's ``Prediction.sources`` entry, and whether the
   track has fewer than ``young_points`` observations: a new track and a fallback row err differently from an
   established one). With q = chi2_2dof_quantile(level):

   * the base scale b_{g,i} = (the ``ceil((n + 1) level)``-th smallest of the last n <= ``window`` scores
     d^2 / r) / q, the split-conformal quantile of a sliding window (1 until ``min_scores`` scores arrived:
     the predictor's own, offline, calibration is the warm start);
   * the adaptive conformal correction theta_{g,i} += gamma (err - (1 - level)) for every score, err = 1 if the
     true position fell outside the ellipse that was issued (d^2 > q s_used), else 0 (Gibbs & Candes 2021);
   * optionally a per-track factor r (``track_weight`` > 0): an exponential average of log(d^2 / (g q_50)) of
     the track's own scores, with g the group scale it was issued, clipped to +-``track_clip``.

3. Issue. Sigma'_{j,i} = s_{j,i} Sigma_{j,i} with s_{j,i} = exp(theta_{g,i}) b_{g,i} r_j, positive definite
   whenever Sigma is.

Guarantee (ACI, per group and step). Summing the updates, theta_T - theta_0 = gamma sum_t (err_t - alpha) with
alpha = 1 - level, so over the T scores of a group and step

    | (1/T) sum_t err_t - alpha | = |theta_T - theta_0| / (gamma T).

theta stays bounded when the scores are (|log(d^2 / (q b r))| <= B for all of them: theta then never leaves
[-B - gamma m, B + gamma m], m the number of scores issued but not yet scored plus one call's batch), so the
long-run miscoverage of the issued ellipses converges to alpha at rate (2 B + 2 gamma m) / (gamma T) for *any*
sequence of positions, exchangeable or not, adversarial included. What it does not give: coverage conditional
on a step, a track or a situation (a pedestrian who turns is missed more often than one who walks straight);
coverage before the T above is large (a short scene, a group's first scores); coverage under a change faster
than the window and gamma adapt (a crowd that forms within a few steps); and coverage at any level other than
``level`` (one scale per step fits one quantile of d^2; the 68 % ellipse is right only when d^2 is chi-square
distributed with 2 degrees of freedom, which pedestrian errors are not, see ``docs/prediction.md``).

Cost per call: O(tracks x horizon x buffered calls) vectorised NumPy, plus O(groups x horizon x window) for the
window quantiles of the steps that received scores.
"""

from __future__ import annotations

import copy
import logging
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from riskmpc.config import OnlineCalibrationConfig
from riskmpc.prediction.base import Predictor
from riskmpc.prediction.neural.calibration import chi2_2dof_quantile
from riskmpc.types import FloatArray, Prediction, Track

_log = logging.getLogger(__name__)

__all__ = ["OnlineCalibratedPredictor", "OnlineCalibration"]

_Q50 = chi2_2dof_quantile(0.5)


class OnlineCalibration:
    """The state of the online conformal calibration (see the module docstring): scores, scales and the ring
    buffer of past predictions. ``calibrate(tracks, prediction, now)`` is one time step; ``reset()`` forgets
    everything (a new scene or episode).

    level: coverage of the ellipse d^2 <= chi2_2dof_quantile(level) that is calibrated (the chance constraint's
    1 - epsilon); gamma: ACI step (log units per score, 0 = no correction); window: scores per group and step
    kept for the base scale; min_scores: scores before the window's quantile replaces the predictor's own scale;
    track_weight: weight of a new score in the per-track factor (0 = no per-track factor); track_clip: bound of
    |log r|; young_points: a track with fewer observations forms its own group; max_groups: groups kept."""

    def __init__(
        self,
        level: float = 0.95,
        gamma: float = 0.005,
        window: int = 200,
        min_scores: int = 10,
        track_weight: float = 0.0,
        track_clip: float = 2.0,
        young_points: int = 8,
        max_groups: int = 8,
    ) -> None:
        if not (isinstance(level, int | float) and 0.0 < level < 1.0):
            raise ValueError(f"online_calibration.level must lie in (0, 1), got {level!r}")
        if not (math.isfinite(gamma) and gamma >= 0):
            raise ValueError(f"online_calibration.gamma must be >= 0 and finite, got {gamma!r}")
        if not (math.isfinite(track_weight) and 0.0 <= track_weight <= 1.0):
            raise ValueError(f"online_calibration.track_weight must lie in [0, 1], got {track_weight!r}")
        if not (math.isfinite(track_clip) and track_clip > 0):
            raise ValueError(f"online_calibration.track_clip must be positive, got {track_clip!r}")
        for label, v in (("window", window), ("min_scores", min_scores), ("young_points", young_points),
                         ("max_groups", max_groups)):
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise ValueError(f"online_calibration.{label} must be a positive integer, got {v!r}")
        self.level = float(level)
        self.alpha = 1.0 - self.level
        self.q = chi2_2dof_quantile(self.level)
        self.gamma = float(gamma)
        self.window = int(window)
        self.min_scores = int(min_scores)
        self.track_weight = float(track_weight)
        self.track_clip = float(track_clip)
        self.young_points = int(young_points)
        self.max_groups = int(max_groups)
        self._horizon = 0
        self._dt = 0.0
        self.reset()

    @classmethod
    def from_config(cls, cfg: OnlineCalibrationConfig, default_level: float) -> OnlineCalibration:
        """The layer of ``predictor.online_calibration`` (``cfg``), at ``cfg.level`` or else ``default_level``."""
        return cls(level=cfg.level if cfg.level is not None else default_level, gamma=cfg.gamma,
                   window=cfg.window, min_scores=cfg.min_scores, track_weight=cfg.track_weight,
                   young_points=cfg.young_points)

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the buffered predictions, the scores and the scales: the predictor's own covariances again."""
        self._horizon = 0
        self._dt = 0.0
        self._groups: dict[tuple[str, bool], int] = {}
        self._cols: dict[int, int] = {}
        self._free: list[int] = []
        self._last_now = -math.inf
        self._calls = 0
        #: scores received per group and step (G, N)
        self.scored = np.zeros((0, 0), dtype=np.int64)
        self._alloc(0, 0)

    def _alloc(self, horizon: int, capacity: int) -> None:
        """Empty buffers for ``horizon`` steps and ``capacity`` track columns (and the groups' state)."""
        n, slots, g = horizon, horizon + 2, self.max_groups
        self._slots = slots
        self._cap = capacity
        self._mean = np.zeros((slots, capacity, n, 2))
        self._icov = np.zeros((slots, capacity, n, 3))
        self._s_used = np.ones((slots, capacity, n))
        self._r_used = np.ones((slots, capacity))
        self._group = np.zeros((slots, capacity), dtype=np.int64)
        self._target = np.zeros((slots, capacity, n))  # the time each buffered prediction is for (s)
        self._pending = np.zeros((slots, capacity, n), dtype=bool)
        self._obs_last = np.full(capacity, -math.inf)  # this call's observation of each column: last stamp,
        self._obs_prev = np.zeros(capacity)  # second-to-last stamp
        self._obs_p1 = np.zeros((capacity, 2))  # and the positions at both
        self._obs_p0 = np.zeros((capacity, 2))
        self._log_r = np.zeros(capacity)
        self._last_seen = np.full(capacity, -math.inf)  # the last stamp seen of a column's track
        self.theta = np.zeros((g, n))
        self.base = np.ones((g, n))
        self._ring = np.zeros((g, n, self.window))
        self._ptr = np.zeros((g, n), dtype=np.int64)
        self.scored = np.zeros((g, n), dtype=np.int64)
        self.misses = np.zeros((g, n), dtype=np.int64)
        self._fresh = np.zeros((g, n), dtype=np.int64)  # scores since the window's quantile was last taken

    def _grow(self, capacity: int) -> None:
        """Room for ``capacity`` track columns (existing columns kept)."""
        extra = capacity - self._cap
        pad = [(0, 0), (0, extra)]
        self._mean = np.pad(self._mean, pad + [(0, 0), (0, 0)])
        self._icov = np.pad(self._icov, pad + [(0, 0), (0, 0)])
        self._s_used = np.pad(self._s_used, pad + [(0, 0)], constant_values=1.0)
        self._r_used = np.pad(self._r_used, pad, constant_values=1.0)
        self._group = np.pad(self._group, pad)
        self._target = np.pad(self._target, pad + [(0, 0)])
        self._pending = np.pad(self._pending, pad + [(0, 0)])
        self._obs_last = np.pad(self._obs_last, (0, extra), constant_values=-math.inf)
        self._obs_prev = np.pad(self._obs_prev, (0, extra))
        self._obs_p1 = np.pad(self._obs_p1, [(0, extra), (0, 0)])
        self._obs_p0 = np.pad(self._obs_p0, [(0, extra), (0, 0)])
        self._log_r = np.pad(self._log_r, (0, extra))
        self._last_seen = np.pad(self._last_seen, (0, extra), constant_values=-math.inf)
        self._free.extend(range(capacity - 1, self._cap - 1, -1))
        self._cap = capacity

    def scales(self) -> dict[str, list[float]]:
        """The group scales exp(theta) b per horizon step, by group name ("SOURCE" or "SOURCE/young")."""
        out = {}
        for (source, young), g in self._groups.items():
            out[source + ("/young" if young else "")] = [float(v) for v in np.exp(self.theta[g]) * self.base[g]]
        return out

    def miscoverage(self) -> dict[str, list[float]]:
        """The fraction of scored predictions outside their issued ellipse, per horizon step, by group."""
        out = {}
        for (source, young), g in self._groups.items():
            out[source + ("/young" if young else "")] = [
                float(m / n) if n else float("nan") for m, n in zip(self.misses[g], self.scored[g], strict=True)]
        return out

    # ------------------------------------------------------------------ one step
    def calibrate(self, tracks: Sequence[Track], prediction: Prediction, now: float | None = None) -> Prediction:
        """Score the buffered predictions against ``tracks`` (the same call's observations), update the scales,
        and return ``prediction`` (row j of ``tracks[j]``, made at ``now``; None: at each track's last stamp)
        with its covariances rescaled, remembering its raw moments for scoring later."""
        j = len(tracks)
        mean = np.asarray(prediction.mean)
        if mean.shape[0] != j:
            raise ValueError(f"prediction has {mean.shape[0]} rows for {j} tracks")
        n = mean.shape[1] if j else self._horizon
        dt = float(prediction.dt)
        if j == 0 and self._horizon == 0:
            return prediction
        lengths = [tr.times.shape[0] for tr in tracks]
        last = np.array([tr.times[-1] for tr in tracks], dtype=float)
        t_now = float(now) if now is not None else (float(last.max()) if j else self._last_now)
        tol = 1e-3 * dt
        if n != self._horizon or not math.isclose(dt, self._dt, rel_tol=1e-9) or t_now < self._last_now - tol:
            if self._horizon:
                _log.info("online calibration restarted: horizon %d -> %d, dt %.3g -> %.3g s, time %.3f -> %.3f s",
                          self._horizon, n, self._dt, dt, self._last_now, t_now)
            self.reset()
            self._horizon, self._dt = n, dt
            self._alloc(n, max(16, 2 * j))
            self._free = list(range(self._cap - 1, -1, -1))
        self._last_now = t_now
        cols = self._columns(tracks, lengths)
        if j == 0:
            return prediction
        self._score(tracks, lengths, cols, last)
        return self._issue(lengths, prediction, cols, last if now is None else np.full(j, t_now))

    def _columns(self, tracks: Sequence[Track], lengths: list[int]) -> np.ndarray:
        """The buffer column of each track (new ids get a free column); columns of ids absent from this call, or
        of a track whose history restarted, are cleared."""
        ids = [tr.id for tr in tracks]
        if len(set(ids)) != len(ids):
            raise ValueError(f"track ids must be unique in one call, got {ids}")
        current = set(ids)
        for gone in [i for i in self._cols if i not in current]:
            freed = self._cols.pop(gone)
            self._pending[:, freed] = False
            self._obs_last[freed] = -math.inf
            self._free.append(freed)
        if len(ids) > self._cap:
            self._grow(max(2 * self._cap, len(ids)))
        cols = np.empty(len(ids), dtype=np.int64)
        for k, (tr, size) in enumerate(zip(tracks, lengths, strict=True)):
            known = self._cols.get(tr.id)
            first = float(tr.times[0])
            if known is None:
                if not self._free:
                    self._grow(2 * self._cap)
                c = self._free.pop()
                self._cols[tr.id] = c
                self._pending[:, c] = False
                self._log_r[c] = 0.0
            else:
                c = known
                if size > 1 and first > self._last_seen[c] + 1e-9 * max(1.0, abs(first)):
                    self._pending[:, c] = False  # a new history under an old id: nothing of it to score
                    self._log_r[c] = 0.0
            self._last_seen[c] = float(tr.times[-1])
            cols[k] = c
        return cols

    def _score(self, tracks: Sequence[Track], lengths: list[int], cols: np.ndarray, last: FloatArray) -> None:
        """Score every buffered prediction of these tracks whose target time is observed now, and update."""
        tol = 1e-3 * self._dt
        self._obs_last[cols] = last
        due = self._pending & (self._target <= (self._obs_last + tol)[None, :, None])
        s, c, k = np.nonzero(due)
        if s.size == 0:
            return
        self._pending[s, c, k] = False
        before = [-2 if m > 1 else -1 for m in lengths]  # a one-point track: its only stamp twice
        self._obs_prev[cols] = [tr.times[i] for tr, i in zip(tracks, before, strict=True)]
        self._obs_p1[cols] = [tr.positions[-1] for tr in tracks]
        self._obs_p0[cols] = [tr.positions[i] for tr, i in zip(tracks, before, strict=True)]
        t_due = self._target[s, c, k]
        prev = self._obs_prev[c]
        keep = t_due >= prev - tol
        if not keep.all():
            s, c, k, t_due, prev = s[keep], c[keep], k[keep], t_due[keep], prev[keep]
            if s.size == 0:
                return
        span = self._obs_last[c] - prev
        w = np.minimum(np.maximum((t_due - prev) / np.where(span > 0, span, 1.0), 0.0), 1.0)
        p0 = self._obs_p0[c]
        e = p0 + w[:, None] * (self._obs_p1[c] - p0) - self._mean[s, c, k]
        ic = self._icov[s, c, k]
        ex, ey = e[:, 0], e[:, 1]
        d2 = np.maximum(ic[:, 0] * ex * ex + 2.0 * ic[:, 1] * ex * ey + ic[:, 2] * ey * ey, 0.0)
        self._update(self._group[s, c], k, d2, self._s_used[s, c, k], self._r_used[s, c], c)

    def _update(self, g: np.ndarray, k: np.ndarray, d2: FloatArray, s_used: FloatArray, r_used: FloatArray,
                c: np.ndarray) -> None:
        n, w = self._horizon, self.window
        flat = g * n + k
        err = d2 > self.q * s_used
        size = self.max_groups * n
        count = np.bincount(flat, minlength=size)
        miss = np.bincount(flat, weights=err, minlength=size)
        self.scored += count.reshape(self.max_groups, n)
        self.misses += miss.astype(np.int64).reshape(self.max_groups, n)
        if self.gamma:
            self.theta += (self.gamma * (miss - self.alpha * count)).reshape(self.max_groups, n)
        # the window of scores d^2 / r (the per-track factor divided out) per group and step
        order = np.argsort(flat, kind="stable")
        fs = flat[order]
        starts = np.searchsorted(fs, fs, side="left")
        rank = np.arange(fs.size) - starts
        ring = self._ring.reshape(size, w)
        ptr = self._ptr.reshape(size)
        ring[fs, (ptr[fs] + rank) % w] = (d2 / r_used)[order]
        ptr += count
        fresh = self._fresh.reshape(size)
        fresh += count
        have_all = self.scored.reshape(size)
        # the window's quantile is taken again after window / 4 new scores (every score while it fills)
        touched = np.flatnonzero((fresh >= max(1, w // 4)) | ((count > 0) & (have_all <= w)))
        if touched.size == 0:
            return self._track_update(d2, s_used, r_used, c)
        fresh[touched] = 0
        have = np.minimum(have_all[touched], w)
        ready = have >= self.min_scores
        base = self.base.reshape(size)
        for m in np.unique(have[ready]):
            rows = touched[ready & (have == m)]
            kth = min(math.ceil((m + 1) * self.level), m) - 1
            vals = np.partition(ring[rows, :m], kth, axis=1)[:, kth]
            base[rows] = np.maximum(vals / self.q, 1e-6)
        self._track_update(d2, s_used, r_used, c)

    def _track_update(self, d2: FloatArray, s_used: FloatArray, r_used: FloatArray, c: np.ndarray) -> None:
        """The per-track factors' exponential averages (when ``track_weight`` > 0)."""
        if self.track_weight:
            g_used = s_used / r_used
            v = np.log(np.maximum(d2 / (g_used * _Q50), 1e-12))
            uc, inv = np.unique(c, return_inverse=True)
            mean_v = np.bincount(inv, weights=v) / np.bincount(inv)
            b = self.track_weight
            self._log_r[uc] = (1.0 - b) * self._log_r[uc] + b * mean_v

    def _issue(self, lengths: list[int], prediction: Prediction, cols: np.ndarray, made: FloatArray
               ) -> Prediction:
        young = [m < self.young_points for m in lengths]
        groups = np.empty(len(lengths), dtype=np.int64)
        for i, key in enumerate(zip(prediction.sources, young, strict=True)):
            g = self._groups.get(key)
            if g is None:
                g = len(self._groups) % self.max_groups  # beyond max_groups, groups share state
                self._groups[key] = g
            groups[i] = g
        if self.track_weight:
            r = np.exp(np.minimum(np.maximum(self._log_r[cols], -self.track_clip), self.track_clip))
            scale = (np.exp(self.theta) * self.base)[groups] * r[:, None]  # (J, N)
        else:
            r = np.ones(cols.size)
            scale = (np.exp(self.theta) * self.base)[groups]
        cov = np.asarray(prediction.cov)
        a, b, d = cov[..., 0, 0], 0.5 * (cov[..., 0, 1] + cov[..., 1, 0]), cov[..., 1, 1]
        det = a * d - b * b
        slot = self._calls % self._slots
        self._calls += 1
        self._pending[slot] = False
        self._mean[slot, cols] = prediction.mean
        ic = self._icov[slot]
        ic[cols, :, 0] = d / det
        ic[cols, :, 1] = -b / det
        ic[cols, :, 2] = a / det
        self._s_used[slot, cols] = scale
        self._r_used[slot, cols] = r
        self._group[slot, cols] = groups
        self._target[slot, cols] = made[:, None] + self._dt * np.arange(1, self._horizon + 1)
        self._pending[slot, cols] = det > 0
        # the prediction with the scaled covariances: a copy of the validated one (finite, positive definite times
        # positive finite scales), without Prediction's checks and copies again (~1/4 of this call's time)
        out = copy.copy(prediction)
        scaled = cov * scale[:, :, None, None]
        scaled.setflags(write=False)
        object.__setattr__(out, "cov", scaled)
        return out


class OnlineCalibratedPredictor:
    """``predictor`` with its covariances calibrated online (``OnlineCalibration``): every ``predict`` call is
    one time step of one stream of observations (a planner's steps, ``now`` non-decreasing), scoring the
    predictions of earlier calls whose time has come. ``reset()`` starts a new stream (the planner's ``reset``).
    ``name`` and the prediction's ``sources`` are the wrapped predictor's."""

    def __init__(self, predictor: Predictor, calibration: OnlineCalibration | None = None) -> None:
        if isinstance(predictor, OnlineCalibratedPredictor):
            raise ValueError("the predictor is already calibrated online")
        self.predictor = predictor
        self.calibration = calibration if calibration is not None else OnlineCalibration()
        self.name = predictor.name

    def predict(self, tracks: Sequence[Track], horizon: int, dt: float, now: float | None = None) -> Prediction:
        """The wrapped predictor's prediction with its covariances rescaled (see ``OnlineCalibration``)."""
        tracks = list(tracks)
        return self.calibration.calibrate(tracks, self.predictor.predict(tracks, horizon, dt, now=now), now)

    def reset(self) -> None:
        """Forget the calibration's state (a new scene or episode)."""
        self.calibration.reset()

    def __getattr__(self, item: str) -> Any:  # the wrapped predictor's attributes (scales, metadata, ...)
        if item in ("predictor", "calibration"):
            raise AttributeError(item)
        return getattr(self.predictor, item)
