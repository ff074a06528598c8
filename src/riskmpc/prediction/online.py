"""Online calibration of predicted covariances: adaptive conformal inference per horizon step.

A predictor's covariances are only as good as the data it was fitted on: on a scene it has never seen, the 95 %
ellipses of a model calibrated offline may cover far less than 95 % of the true positions, and the chance
constraint (30) that trusts them is then no safety constraint. ``OnlineCalibration`` rescales each horizon
step's covariance from the errors the planner observes as time passes, whatever predictor made them
(``OnlineCalibratedPredictor`` wraps any ``Predictor``; ``make_predictor`` does so when
``predictor.online_calibration.enabled``; off by default until its closed-loop benchmark is in).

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
than the window and gamma adapt (a crowd that forms within a few steps); and coverage of the issued covariance at
any level other than ``level`` (one scale per step fits one quantile of d^2; its 68 % ellipse is right only when
d^2 is chi-square distributed with 2 degrees of freedom, which pedestrian errors are not). ``scales_at(level)``
gives the ellipse of another level from the same windows (split-conformal, no ACI), see ``docs/prediction.md``.

Cost per call: O(tracks x (buffered calls + horizon)) in two compiled calls (``_score_step``: ``_due_scores``
and ``_update_groups``; ``_issue_rows``; each buffered call's predictions of a track are searched from its first
pending step to the first one not yet observed), plus O(window) for each group and step whose window quantile is
taken again (by selection). The buffers keep what scoring reads of one prediction and step in one cache line,
and a call with the last call's track ids reuses their columns without a dictionary look-up per track.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import Any

import numba
import numpy as np

from riskmpc.config import OnlineCalibrationConfig
from riskmpc.kernels import frozen
from riskmpc.prediction.base import Predictor
from riskmpc.prediction.neural.calibration import chi2_2dof_quantile
from riskmpc.types import FloatArray, Prediction, Track

_log = logging.getLogger(__name__)

__all__ = ["OnlineCalibratedPredictor", "OnlineCalibration", "compile_kernels"]

_Q50 = chi2_2dof_quantile(0.5)
_ENTRY = 8  # numbers buffered per prediction and step (7 used, one cache line)
_UNUSED = np.zeros(0)  # the first stamps _due_scores does not read (ids other than the last call's)


class OnlineCalibration:
    """The state of the online conformal calibration (see the module docstring): scores, scales and the ring
    buffer of past predictions. ``calibrate(tracks, prediction, now)`` is one time step; ``reset()`` forgets
    everything (a new scene or episode).

    level: coverage of the ellipse d^2 <= chi2_2dof_quantile(level) that is calibrated (the chance constraint's
    1 - epsilon); gamma: ACI step (log units per score, 0 = no correction); window: scores per group and step
    kept for the base scale; min_scores: scores before the window's quantile replaces the predictor's own scale;
    track_weight: weight of a new score in the per-track factor (0 = no per-track factor); track_clip: bound of
    |log r|; young_points: a track with fewer observations forms its own group; max_groups: groups kept;
    widen_only: issue max(s, 1), never narrowing the predictor's own ellipses (the coverage of the issued
    ellipses is then at least ``level`` in the long run, the ACI bound one-sided)."""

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
        widen_only: bool = False,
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
        if not isinstance(widen_only, bool | np.bool_):
            raise ValueError(f"online_calibration.widen_only must be true or false, got {widen_only!r}")
        self.widen_only = bool(widen_only)
        self._horizon = 0
        self._dt = 0.0
        self.reset()

    @classmethod
    def from_config(cls, cfg: OnlineCalibrationConfig, default_level: float) -> OnlineCalibration:
        """The layer of ``predictor.online_calibration`` (``cfg``), at ``cfg.level`` or else ``default_level``."""
        return cls(level=cfg.level if cfg.level is not None else default_level, gamma=cfg.gamma,
                   window=cfg.window, min_scores=cfg.min_scores, track_weight=cfg.track_weight,
                   young_points=cfg.young_points, widen_only=cfg.widen_only)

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
        self._last_groups: np.ndarray | None = None  # the latest call's rows: their groups and track factors
        self._last_r: FloatArray | None = None
        self._last_ids: tuple[int, ...] | None = None  # the latest call's track ids and their columns
        self._last_cols = np.zeros(0, dtype=np.int64)
        self._row_groups: dict[tuple[tuple[str, ...], tuple[bool, ...]], np.ndarray] = {}
        self._ones = np.ones(0)  # the track factors without ``track_weight`` (never written)
        #: scores received per group and step (G, N)
        self.scored = np.zeros((0, 0), dtype=np.int64)
        self._alloc(0, 0)

    def _alloc(self, horizon: int, capacity: int) -> None:
        """Empty buffers for ``horizon`` steps and ``capacity`` track columns (and the groups' state)."""
        n, slots, g = horizon, horizon + 2, self.max_groups
        self._slots = slots
        self._cap = capacity
        # per slot, column and step, in one cache line: the raw mean (2), inverse covariance (3), the scale it
        # was issued with, and whether it is scored (its covariance positive definite); per slot and column the
        # time the prediction was made (its step i is for made + (i + 1) dt), the track factor, the group and the
        # first step still pending (n: none; the steps before it were scored or dropped)
        self._entry = np.zeros((slots, capacity, n, _ENTRY))
        self._made = np.zeros((slots, capacity))
        self._r_used = np.ones((slots, capacity))
        self._group = np.zeros((slots, capacity), dtype=np.int64)
        self._head = np.full((slots, capacity), n, dtype=np.int64)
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
        # the kernels' outputs: d2, s_used, r_used (float) and group, step, column (int) of each score, sized by
        # _score to the buffers; a window
        self._out = np.empty((3, 0))
        self._out_i = np.empty((3, 0), dtype=np.int64)
        self._scratch = np.empty(self.window)

    def _grow(self, capacity: int) -> None:
        """Room for ``capacity`` track columns (existing columns kept)."""
        extra = capacity - self._cap
        pad = [(0, 0), (0, extra)]
        self._entry = np.pad(self._entry, pad + [(0, 0), (0, 0)])
        self._made = np.pad(self._made, pad)
        self._r_used = np.pad(self._r_used, pad, constant_values=1.0)
        self._group = np.pad(self._group, pad)
        self._head = np.pad(self._head, pad, constant_values=self._horizon)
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

    def scales_at(self, level: float) -> FloatArray:
        """The scales (J, N) of the latest call's rows for an ellipse at another ``level`` than the layer's: row
        j's raw covariance times them gives the ``level`` ellipse of the calibrated prediction. Per group and
        step it is the split-conformal quantile at ``level`` of the same window of scores, over the chi-square
        quantile (1 until ``min_scores`` scores arrived), times the row's track factor; no ACI correction,
        which tracks the layer's own level only. The issued covariance is Gaussian; these scales describe the
        radial profile of the errors the layer has seen (heavier-tailed than the Gaussian's: for pedestrians
        the 68 % ellipse is smaller than the issued covariance's, see ``docs/prediction.md``)."""
        if not (isinstance(level, int | float) and 0.0 < level < 1.0):
            raise ValueError(f"level must lie in (0, 1), got {level!r}")
        groups, r = self._last_groups, self._last_r
        if groups is None or r is None:
            return np.ones((0, self._horizon))
        table = np.ones((self.max_groups, self._horizon))
        _window_scales(self._ring, self.scored, np.unique(groups), float(level), chi2_2dof_quantile(float(level)),
                       self.min_scores, self._scratch, table)
        return np.asarray(table[groups] * r[:, None])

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
        times = [tr.times for tr in tracks]
        lengths = [t.shape[0] for t in times]
        if j and min(lengths) > 1:  # the usual case: every track's last two stamps and positions, stacked
            stamps = np.array([t[-2:] for t in times], dtype=float)
            points = np.array([tr.positions[-2:] for tr in tracks], dtype=float)
        else:  # a one-point track: its only stamp and position twice
            stamps = np.array([t[-2:] if m > 1 else t[[-1, -1]] for t, m in zip(times, lengths, strict=True)],
                              dtype=float).reshape(j, 2)
            points = np.array([tr.positions[-2:] if m > 1 else tr.positions[[-1, -1]]
                               for tr, m in zip(tracks, lengths, strict=True)], dtype=float).reshape(j, 2, 2)
        last = stamps[:, 1]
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
        cols, known = self._columns(tracks, lengths)
        if j == 0:
            self._last_groups, self._last_r = np.zeros(0, dtype=np.int64), np.ones(0)
            return prediction
        # a history restarted under a known id (the first stamp later than the last one seen) is checked by the
        # scoring kernel when every id is the last call's; else by _columns
        first = np.array([t[0] for t in times], dtype=float) if known else _UNUSED
        self._score(np.array(lengths, dtype=np.int64), first, stamps, points, cols, known)
        return self._issue(lengths, prediction, cols, stamps, t_now, now is None)

    def _columns(self, tracks: Sequence[Track], lengths: list[int]) -> tuple[np.ndarray, bool]:
        """The buffer column of each track (new ids get a free column); columns of ids absent from this call, or
        of a track whose history restarted, are cleared. ``True`` with the columns when the ids are the last
        call's, in its order (a tracker's usual step): the same columns, whose restarts ``_score`` checks."""
        ids = tuple([tr.id for tr in tracks])
        if ids == self._last_ids:
            return self._last_cols, True
        cols = self._assign(tracks, lengths, list(ids))
        self._last_ids, self._last_cols = ids, cols
        return cols, False

    def _assign(self, tracks: Sequence[Track], lengths: list[int], ids: list[int]) -> np.ndarray:
        """``_columns`` for tracks other than the last call's."""
        if len(set(ids)) != len(ids):
            raise ValueError(f"track ids must be unique in one call, got {ids}")
        current = set(ids)
        for gone in [i for i in self._cols if i not in current]:
            freed = self._cols.pop(gone)
            self._head[:, freed] = self._horizon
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
                self._head[:, c] = self._horizon
                self._log_r[c] = 0.0
            else:
                c = known
                if size > 1 and first > self._last_seen[c] + 1e-9 * max(1.0, abs(first)):
                    self._head[:, c] = self._horizon  # a new history under an old id: nothing of it to score
                    self._log_r[c] = 0.0
            self._last_seen[c] = float(tr.times[-1])
            cols[k] = c
        return cols

    def _score(self, sizes: np.ndarray, first: FloatArray, stamps: FloatArray, points: FloatArray, cols: np.ndarray,
               known: bool) -> None:
        """Score every buffered prediction of these tracks (their sizes, first stamps, last two stamps (J, 2) and
        positions (J, 2, 2), the last of each twice for a one-point track; their columns, ``known``: the last
        call's) whose target time is observed now, and update."""
        tol = 1e-3 * self._dt
        size = self._head.size * self._horizon
        if self._out.shape[1] < size:
            self._out = np.empty((3, size))
            self._out_i = np.empty((3, size), dtype=np.int64)
        out, out_i = self._out, self._out_i
        m = _score_step(cols, sizes, first, stamps, points, known, self._head, self._made, self._entry,
                        self._r_used, self._group, self._log_r, self._last_seen, self._obs_last, self._obs_prev,
                        self._obs_p0, self._obs_p1, self._dt, tol, out, out_i, self._horizon, self.q, self.gamma,
                        self.alpha, self.level, self.min_scores, self.theta, self.base, self._ring, self._ptr,
                        self.scored, self.misses, self._fresh, self._scratch)
        if m and self.track_weight:
            self._track_update(out[0, :m], out[1, :m], out[2, :m], out_i[2, :m])

    def _track_update(self, d2: FloatArray, s_used: FloatArray, r_used: FloatArray, c: np.ndarray) -> None:
        """The per-track factors' exponential averages (``track_weight`` > 0)."""
        g_used = s_used / r_used
        v = np.log(np.maximum(d2 / (g_used * _Q50), 1e-12))
        uc, inv = np.unique(c, return_inverse=True)
        mean_v = np.bincount(inv, weights=v) / np.bincount(inv)
        b = self.track_weight
        self._log_r[uc] = (1.0 - b) * self._log_r[uc] + b * mean_v

    def _issue(self, lengths: list[int], prediction: Prediction, cols: np.ndarray, stamps: FloatArray, t_now: float,
               at_last: bool) -> Prediction:
        """Step 3 for this call's rows: ``prediction`` with its covariances scaled, its raw moments buffered as
        made at ``t_now`` (each row's last stamp, stamps[:, 1], with ``at_last``)."""
        young = tuple([m < self.young_points for m in lengths])
        rows_key = (prediction.sources, young)
        groups = self._row_groups.get(rows_key)  # the rows' groups, as the last call with these rows found them
        if groups is None:
            groups = np.empty(len(lengths), dtype=np.int64)
            for i, key in enumerate(zip(prediction.sources, young, strict=True)):
                g = self._groups.get(key)
                if g is None:
                    g = len(self._groups) % self.max_groups  # beyond max_groups, groups share state
                    self._groups[key] = g
                groups[i] = g
            if len(self._row_groups) >= 64:
                self._row_groups.clear()
            groups.setflags(write=False)
            self._row_groups[rows_key] = groups
        if self.track_weight:
            r = np.exp(np.minimum(np.maximum(self._log_r[cols], -self.track_clip), self.track_clip))
        else:
            if self._ones.size < cols.size:
                self._ones = np.ones(2 * cols.size)
            r = self._ones[: cols.size]
        self._last_groups, self._last_r = groups, r
        slot = self._calls % self._slots
        self._calls += 1
        scaled = np.empty(np.shape(prediction.cov))
        _issue_rows(slot, cols, groups, np.exp(self.theta) * self.base, r, frozen(prediction.mean),
                    frozen(prediction.cov), stamps, t_now, at_last, self._dt, 1.0 if self.widen_only else 0.0,
                    self._entry, self._made, self._r_used, self._group, self._head, scaled)
        # the prediction with the scaled covariances: a copy of the validated one (finite, positive definite times
        # positive finite scales), without Prediction's checks and copies again (~1/4 of this call's time)
        out = object.__new__(type(prediction))
        out.__dict__.update(prediction.__dict__)
        scaled.setflags(write=False)
        object.__setattr__(out, "cov", scaled)
        return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _issue_rows(slot: int, cols: np.ndarray, groups: np.ndarray, table: np.ndarray, r: np.ndarray,
                mean_in: np.ndarray, cov_in: np.ndarray, stamps: np.ndarray, t_now: float, at_last: bool,
                dt: float, floor: float, entry: np.ndarray, made_at: np.ndarray, r_used: np.ndarray,
                group: np.ndarray, head: np.ndarray, scaled: np.ndarray) -> None:  # pragma: no cover - compiled
    """Step 3 of the module docstring for one call, into ring slot ``slot``: row j's covariances times
    s_{j,i} = max(table[groups[j], i] r[j], floor) into ``scaled``, and its raw mean, inverse covariance (of
    the symmetric part), scale, track factor, group and the time it is made (t_now, or with ``at_last`` its
    last stamp stamps[j, 1]; step i is for that time + (i + 1) dt) into the buffers, its steps pending from
    the first, scored where the covariance is positive definite; the slot's other columns hold nothing
    pending."""
    head[slot] = mean_in.shape[1]
    for j in range(cols.size):
        c, g = cols[j], groups[j]
        r_used[slot, c] = r[j]
        group[slot, c] = g
        made_at[slot, c] = stamps[j, 1] if at_last else t_now
        head[slot, c] = 0
        for i in range(mean_in.shape[1]):
            a, d = cov_in[j, i, 0, 0], cov_in[j, i, 1, 1]
            b = 0.5 * (cov_in[j, i, 0, 1] + cov_in[j, i, 1, 0])
            det = a * d - b * b
            sc = max(table[g, i] * r[j], floor)
            e = entry[slot, c, i]
            e[0] = mean_in[j, i, 0]
            e[1] = mean_in[j, i, 1]
            e[2] = d / det
            e[3] = -b / det
            e[4] = a / det
            e[5] = sc
            e[6] = 1.0 if det > 0 else 0.0
            for u in range(2):
                for v in range(2):
                    scaled[j, i, u, v] = cov_in[j, i, u, v] * sc


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _due_scores(columns: np.ndarray, sizes: np.ndarray, first: np.ndarray, stamps: np.ndarray, points: np.ndarray,
                known: bool, head: np.ndarray, made_at: np.ndarray, entry: np.ndarray, r_used: np.ndarray,
                group: np.ndarray, log_r: np.ndarray, last_seen: np.ndarray, obs_last: np.ndarray,
                obs_prev: np.ndarray, p0: np.ndarray, p1: np.ndarray, dt: float, tol: float, out: np.ndarray,
                out_i: np.ndarray) -> int:  # pragma: no cover - compiled
    """The observations of this call's tracks (sizes, first stamps, last two stamps and positions) into their
    columns ``columns``: with ``known`` (the last call's ids), a track of more than one point whose first stamp
    is later than the last one seen restarted, and its column's pending predictions are dropped. Then step 1 of
    the module docstring for these columns (the others hold nothing pending): every pending prediction
    (slot s, column c, step k) whose target time made + (k + 1) dt is
    observed (<= obs_last[c] + tol) is taken off the pending ones; unless older than the second-to-last stamp
    it is scored (if its covariance was positive definite), d^2 = e^T Sigma^-1 e with e the position
    interpolated between the last two stamps minus the mean. Writes d^2, the scale and track factor it was
    issued with into out[0..2, :m] and its group, step and column into out_i[0..2, :m] (in the order s, c, k);
    returns m. A slot's targets grow with the step: the first one not yet observed ends its column's search."""
    slots, n = head.shape[0], entry.shape[2]
    for j in range(columns.size):
        c = columns[j]
        if known and sizes[j] > 1 and first[j] > last_seen[c] + 1e-9 * max(1.0, abs(first[j])):
            head[:, c] = n  # a new history under an old id: nothing of it to score
            log_r[c] = 0.0
        last_seen[c] = stamps[j, 1]
        obs_prev[c], obs_last[c] = stamps[j, 0], stamps[j, 1]
        p0[c, 0], p0[c, 1] = points[j, 0, 0], points[j, 0, 1]
        p1[c, 0], p1[c, 1] = points[j, 1, 0], points[j, 1, 1]
    cols = np.sort(columns)
    m = 0
    for s in range(slots):
        for c in cols:
            k = head[s, c]
            if k >= n:
                continue
            lim = obs_last[c] + tol
            made, prev = made_at[s, c], obs_prev[c]
            while k < n:
                t = made + dt * (k + 1)
                if not t <= lim:
                    break
                e = entry[s, c, k]
                k += 1
                if e[6] == 0.0 or not t >= prev - tol:
                    continue
                span = obs_last[c] - prev
                w = min(max((t - prev) / (span if span > 0 else 1.0), 0.0), 1.0)
                ex = p0[c, 0] + w * (p1[c, 0] - p0[c, 0]) - e[0]
                ey = p0[c, 1] + w * (p1[c, 1] - p0[c, 1]) - e[1]
                d2 = e[2] * ex * ex + 2.0 * e[3] * ex * ey + e[4] * ey * ey
                out[0, m] = max(d2, 0.0)
                out[1, m] = e[5]
                out[2, m] = r_used[s, c]
                out_i[0, m] = group[s, c]
                out_i[1, m] = k - 1
                out_i[2, m] = c
                m += 1
            head[s, c] = k
    return m


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _score_step(columns: np.ndarray, sizes: np.ndarray, first: np.ndarray, stamps: np.ndarray, points: np.ndarray,
                known: bool, head: np.ndarray, made_at: np.ndarray, entry: np.ndarray, r_used: np.ndarray,
                group: np.ndarray, log_r: np.ndarray, last_seen: np.ndarray, obs_last: np.ndarray,
                obs_prev: np.ndarray, p0: np.ndarray, p1: np.ndarray, dt: float, tol: float, out: np.ndarray,
                out_i: np.ndarray, n: int, q: float, gamma: float, alpha: float, level: float, min_scores: int,
                theta: np.ndarray, base: np.ndarray, ring: np.ndarray, ptr: np.ndarray, scored: np.ndarray,
                misses: np.ndarray, fresh: np.ndarray, scratch: np.ndarray) -> int:  # pragma: no cover - compiled
    """Steps 1 and 2 of the module docstring in one call: ``_due_scores``, then ``_update_groups`` with its
    scores; returns their number (the scores stay in out and out_i)."""
    m = _due_scores(columns, sizes, first, stamps, points, known, head, made_at, entry, r_used, group, log_r,
                    last_seen, obs_last, obs_prev, p0, p1, dt, tol, out, out_i)
    if m:
        _update_groups(out_i[0, :m], out_i[1, :m], out[0, :m], out[1, :m], out[2, :m], n, q, gamma, alpha, level,
                       min_scores, theta, base, ring, ptr, scored, misses, fresh, scratch)
    return m


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _update_groups(g: np.ndarray, k: np.ndarray, d2: np.ndarray, s_used: np.ndarray, r_used: np.ndarray,
                   n: int, q: float, gamma: float, alpha: float, level: float, min_scores: int,
                   theta: np.ndarray, base: np.ndarray, ring: np.ndarray, ptr: np.ndarray, scored: np.ndarray,
                   misses: np.ndarray, fresh: np.ndarray, scratch: np.ndarray) -> None:  # pragma: no cover
    """Step 2 of the module docstring for the scores of one call (group g, step k, d^2, issued scale s_used and
    track factor r_used): counts and misses (d^2 > q s_used) per group and step, the ACI update of theta, the
    scores d^2 / r into each group and step's ring of ``window`` (in the order given), and the base scale, the
    ``ceil((m + 1) level)``-th smallest of the m <= window scores over q, taken again for a group and step after
    window / 4 new scores (every score while its window fills) once it holds ``min_scores``."""
    groups = theta.shape[0]
    w = ring.shape[2]
    size = groups * n
    count = np.zeros(size, dtype=np.int64)
    miss = np.zeros(size, dtype=np.int64)
    ring_f = ring.reshape(size, w)
    ptr_f, fresh_f = ptr.reshape(size), fresh.reshape(size)
    for i in range(d2.size):
        f = g[i] * n + k[i]
        if d2[i] > q * s_used[i]:
            miss[f] += 1
        ring_f[f, (ptr_f[f] + count[f]) % w] = d2[i] / r_used[i]
        count[f] += 1
    every = max(1, w // 4)
    for f in range(size):
        gi, ki = f // n, f % n
        c = count[f]
        scored[gi, ki] += c
        misses[gi, ki] += miss[f]
        if gamma:
            theta[gi, ki] += gamma * (miss[f] - alpha * c)
        ptr_f[f] += c
        fresh_f[f] += c
        have_all = scored[gi, ki]
        if not (fresh_f[f] >= every or (c > 0 and have_all <= w)):
            continue
        fresh_f[f] = 0
        have = min(have_all, w)
        if have >= min_scores:
            base[gi, ki] = _window_scale(ring_f[f], have, level, q, scratch)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _window_scale(ring: np.ndarray, have: int, level: float, q: float,
                  scratch: np.ndarray) -> float:  # pragma: no cover - compiled
    """The split-conformal scale of one group and step: the ``ceil((have + 1) level)``-th smallest of the
    first ``have`` scores of its ring, over the chi-square quantile q (at least 1e-6)."""
    kth = min(math.ceil((have + 1) * level), have) - 1
    vals = scratch[:have]
    vals[:] = ring[:have]
    return max(_kth_smallest(vals, kth) / q, 1e-6)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _kth_smallest(vals: np.ndarray, kth: int) -> float:  # pragma: no cover - compiled
    """``np.sort(vals)[kth]`` (NaN ranked last, as np.sort does) by selection in O(n): ``vals`` is reordered."""
    n = vals.size
    m = 0  # the numbers first, the NaNs after them
    for i in range(n):
        v = vals[i]
        if v == v:
            vals[i] = vals[m]
            vals[m] = v
            m += 1
    if kth >= m:
        return np.nan
    lo, hi = 0, m - 1
    while lo < hi:  # Hoare partitions around the median of three until kth is placed
        a, b, c = vals[lo], vals[(lo + hi) // 2], vals[hi]
        pivot = max(min(a, b), min(max(a, b), c))
        i, j = lo, hi
        while i <= j:
            while vals[i] < pivot:
                i += 1
            while vals[j] > pivot:
                j -= 1
            if i <= j:
                vals[i], vals[j] = vals[j], vals[i]
                i += 1
                j -= 1
        if kth <= j:
            hi = j
        elif kth >= i:
            lo = i
        else:
            return vals[kth]
    return vals[kth]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _window_scales(ring: np.ndarray, scored: np.ndarray, groups: np.ndarray, level: float, q: float,
                   min_scores: int, scratch: np.ndarray, table: np.ndarray) -> None:  # pragma: no cover
    """``_window_scale`` at ``level`` for every step of ``groups`` whose ring holds ``min_scores`` scores, into
    ``table`` (G, N); the other entries are left as they are."""
    w = ring.shape[2]
    for g in groups:
        for k in range(ring.shape[1]):
            have = min(scored[g, k], w)
            if have >= min_scores:
                table[g, k] = _window_scale(ring[g, k], have, level, q, scratch)


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the layer's kernels on the argument types of a planning loop, through
    a short stream of one track (``riskmpc.kernels``): once per process, when the first calibrated predictor is
    built, so that no planning step waits for the compiler."""
    if all(k.signatures for k in (_score_step, _issue_rows, _window_scales)):
        return
    layer = OnlineCalibration(level=0.9, window=4, min_scores=1)
    eye = np.tile(np.eye(2), (1, 2, 1, 1))
    for t in (0.1, 0.2, 0.3, 0.4):
        track = Track(id=0, times=np.array([t - 0.1, t]), positions=np.array([[0.0, 0.0], [0.1, 0.0]]))
        pred = Prediction(mean=np.array([[[0.2, 0.0], [0.3, 0.0]]]), cov=eye * 0.01, ids=(0,), radii=np.ones(1),
                          dt=0.1, sources=("cv",))
        layer.calibrate([track], pred, now=t)
    layer.scales_at(0.5)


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
        compile_kernels()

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
