"""Evaluation of a predictor on ETH/UCY recordings with the standard windowing protocol.

Every window of ``obs + pred`` samples (stride 1, at ``dt``) of a pedestrian becomes one sample. The
recording is replayed step by step: at each step every pedestrian in view is given to the predictor as
a ``Track`` of its last (up to ``obs``) positions with their time stamps, so that a social model sees
its neighbours, and the predictions of the pedestrians with a full window are compared with their
true ``pred`` next positions. Reported, for the model
and for the constant-velocity baseline (the Kalman CV predictor of (8)-(9) with the fallback's
parameters) side by side:

* ``ade``: mean displacement error over all predicted steps (m); ``fde``: at the last step (m);
* ``nll``: Gaussian negative log-likelihood of the true positions per point (nats),
  0.5 d^2 + 0.5 ln det Sigma + ln 2 pi with d^2 the squared Mahalanobis distance;
* ``coverage_68`` / ``coverage_95``: fraction of true positions inside the 68 % / 95 % ellipse
  d^2 <= -2 ln(1 - p) (chi-square, 2 dof);
* ``per_step``: the same per horizon step; ``coverage_68_per_step`` / ``coverage_95_per_step`` repeat its
  coverages at the top level.

By default (``online=True``) both predictors are evaluated as a planner with ``online_calibration.enabled`` uses
them: through the online calibration of ``riskmpc.prediction.online`` (default parameters, the 95 % level), fed every
time step of each recording in time order with every pedestrian in view, starting afresh on each recording from
the predictor's own covariances; a prediction is scored by the layer only once its true positions have been
observed, so no evaluated ellipse has seen its own future. The 95 % coverage is then that of the issued
(Gaussian) covariances, the chance constraint's; the 68 % one that of the calibrated prediction's 68 % ellipse,
the raw covariance times the layer's split-conformal scale at 68 % (``OnlineCalibration.scales_at``: the same
windows of scores at another quantile, as pedestrians' errors are heavier-tailed than a Gaussian's, so no single
scale fits both levels). ``model.uncalibrated`` and ``cv.uncalibrated`` then
hold the raw predictor's NLL and coverages on the same samples, and ``online_scales`` the layer's scales at the
end of the last recording. ``online=False`` evaluates the raw predictors alone.

``cv_last_velocity`` adds the ADE/FDE of the literature's constant-velocity baseline (last observed
displacement extrapolated), which is what the published reference numbers use.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from riskmpc.config import OnlineCalibrationConfig
from riskmpc.data.ethucy import Recording, load_recordings, resample, scene_table
from riskmpc.prediction.base import Predictor
from riskmpc.prediction.neural.calibration import chi2_2dof_quantile, gaussian_nll_np, mahalanobis_sq
from riskmpc.prediction.online import OnlineCalibration
from riskmpc.types import FloatArray, Prediction, Track

__all__ = ["cv_baseline", "evaluate", "resolve_predictor"]


def cv_baseline() -> Predictor:
    """The constant-velocity baseline of the evaluation (same parameters as the neural fallback)."""
    from riskmpc.prediction.cv import ConstantVelocityPredictor

    return ConstantVelocityPredictor(accel_noise=0.5, position_noise=0.05, initial_speed_std=1.0)


def resolve_predictor(predictor_or_model: Any, dt: float = 0.4) -> Predictor:
    """A ``Predictor`` from: a Predictor; a checkpoint path; "benchmark"/"planner" (a shipped model);
    None (the shipped model whose dt is closest to ``dt``); or a (model, metadata) pair."""
    from riskmpc.prediction.neural.models import EnsembleModel, TrajectoryModel
    from riskmpc.prediction.neural.predictor import PROTOCOLS, NeuralPredictor

    if predictor_or_model is None:
        protocol = "benchmark" if abs(math.log(dt / 0.4)) <= abs(math.log(dt / 0.15)) else "planner"
        return NeuralPredictor.shipped(protocol)
    if isinstance(predictor_or_model, str) and predictor_or_model in PROTOCOLS:
        return NeuralPredictor.shipped(predictor_or_model)
    if isinstance(predictor_or_model, str | Path):
        return NeuralPredictor.from_checkpoint(predictor_or_model)
    if isinstance(predictor_or_model, tuple) and len(predictor_or_model) == 2:
        model, meta = predictor_or_model
        if isinstance(model, TrajectoryModel | EnsembleModel) and isinstance(meta, dict):
            return NeuralPredictor(model, meta)
    if isinstance(predictor_or_model, Predictor):
        return predictor_or_model
    raise ValueError(
        "predictor_or_model must be a Predictor, a checkpoint path, 'benchmark'/'planner', None or a "
        f"(TrajectoryModel, metadata) pair, got {type(predictor_or_model).__name__}"
    )


class _Accumulator:
    """Running sums of the per-step metrics of one predictor."""

    def __init__(self, pred: int) -> None:
        self.n = 0
        self.err = np.zeros(pred)
        self.nll = np.zeros(pred)
        self.in68 = np.zeros(pred)
        self.in95 = np.zeros(pred)
        self.fallbacks = 0
        self.q68 = chi2_2dof_quantile(0.68)
        self.q95 = chi2_2dof_quantile(0.95)

    def add(self, mean: FloatArray, cov: FloatArray, target: FloatArray, sources: Sequence[str],
            cov68: FloatArray | None = None) -> None:
        """One batch of rows; ``cov68``: the covariances whose 68 % ellipse is the prediction's, when it is not
        ``cov``'s (an online-calibrated prediction, ``OnlineCalibration.scales_at``)."""
        self.n += mean.shape[0]
        self.err += np.linalg.norm(mean - target, axis=-1).sum(axis=0)
        d2 = mahalanobis_sq(mean, cov, target)
        self.nll += gaussian_nll_np(mean, cov, target).sum(axis=0)
        d2_68 = d2 if cov68 is None else mahalanobis_sq(mean, cov68, target)
        self.in68 += (d2_68 <= self.q68).sum(axis=0)
        self.in95 += (d2 <= self.q95).sum(axis=0)
        self.fallbacks += sum(1 for s in sources if s == "cv-fallback")

    def result(self, name: str) -> dict[str, Any]:
        n = max(self.n, 1)
        ade = self.err / n
        cov68 = [float(v) for v in self.in68 / n]
        cov95 = [float(v) for v in self.in95 / n]
        return {
            "name": name,
            "ade": float(ade.mean()),
            "fde": float(ade[-1]),
            "nll": float((self.nll / n).mean()),
            "coverage_68": float((self.in68 / n).mean()),
            "coverage_95": float((self.in95 / n).mean()),
            "fallback_fraction": float(self.fallbacks / n),
            "coverage_68_per_step": cov68,
            "coverage_95_per_step": cov95,
            "per_step": {
                "ade": [float(v) for v in ade],
                "nll": [float(v) for v in self.nll / n],
                "coverage_68": cov68,
                "coverage_95": cov95,
            },
        }

    def coverage_result(self) -> dict[str, Any]:
        """NLL and coverages only (the uncalibrated side of an online evaluation)."""
        r = self.result("")
        return {k: r[k] for k in ("nll", "coverage_68", "coverage_95", "coverage_68_per_step", "coverage_95_per_step")}


def _recordings(files: Sequence[str | Path | Recording] | str | Path | Recording, dt: float) -> list[Recording]:
    items = [files] if isinstance(files, str | Path | Recording) else list(files)
    if not items:
        raise ValueError("evaluate needs at least one data file")
    out: list[Recording] = []
    paths = [i for i in items if not isinstance(i, Recording)]
    loaded = iter(load_recordings(paths)) if paths else iter(())
    for i in items:
        rec = i if isinstance(i, Recording) else next(loaded)
        out.append(rec if math.isclose(rec.dt, dt, rel_tol=1e-9) else resample(rec, dt))
    return out


def evaluate(
    predictor_or_model: Any,
    files: Sequence[str | Path | Recording] | str | Path | Recording,
    dt: float = 0.4,
    obs: int = 8,
    pred: int = 12,
    *,
    baseline: Predictor | None = None,
    progress: bool = False,
    online: bool | OnlineCalibrationConfig = True,
) -> dict[str, Any]:
    """Evaluate ``predictor_or_model`` (see ``resolve_predictor``) and the CV baseline on ``files``
    (ETH/UCY paths, the ``ucy``/``ucy:NAME`` shorthands, or ``Recording`` objects resampled to ``dt``), through
    the online calibration ``online`` (True: its defaults; False: none; see the module docstring).

    Returns ``{"samples": n, "dt", "obs", "pred", "files": [...], "model": {...}, "cv": {...},
    "cv_last_velocity": {"ade", "fde"}, "online_calibration": {...} or None}`` where model and cv hold ade,
    fde, nll, coverage_68, coverage_95, coverage_68_per_step, coverage_95_per_step, fallback_fraction and
    per_step lists (and, online, ``uncalibrated`` and ``online_scales``)."""
    if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
    for label, v in (("obs", obs), ("pred", pred)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{label} must be a positive integer, got {v!r}")
    if online is True:
        online = OnlineCalibrationConfig(enabled=True)
    elif online is False or online is None:
        online = OnlineCalibrationConfig(enabled=False)
    elif not isinstance(online, OnlineCalibrationConfig):
        raise ValueError(f"online must be a bool or an OnlineCalibrationConfig, got {type(online).__name__}")
    recs = _recordings(files, float(dt))
    predictor = resolve_predictor(predictor_or_model, dt)
    base = baseline if baseline is not None else cv_baseline()
    acc_model = _Accumulator(pred)
    acc_cv = _Accumulator(pred)
    last_err = np.zeros(pred)
    length = obs + pred
    tables = [scene_table(r) for r in recs]
    jobs: list[tuple[int, int]] = []
    scored_at: list[np.ndarray] = []
    for ti, tab in enumerate(tables):
        present = tab.present
        if present.shape[0] < length:
            continue
        csum = np.concatenate([np.zeros((1, present.shape[1]), dtype=np.int64), np.cumsum(present, axis=0)])
        full = (csum[length:] - csum[:-length]) == length  # window starting at row s
        for s0 in np.flatnonzero(full.any(axis=1)):
            jobs.append((ti, int(s0) + obs - 1))
            scored_at.append(np.flatnonzero(full[s0]))
    if not jobs:
        raise ValueError(
            f"no windows of {obs + pred} consecutive samples at dt={dt} s in {[r.name for r in recs]}"
        )
    run_start = []
    for tab in tables:
        present = tab.present
        rows = np.arange(present.shape[0])[:, None]
        absent_idx = np.where(present, -1, np.broadcast_to(rows, present.shape))
        run_start.append(np.maximum.accumulate(absent_idx, axis=0) + 1 if present.size else absent_idx)
    if online.enabled:
        return _evaluate_online(predictor, base, tables, run_start, jobs, scored_at, recs, float(dt), obs, pred,
                                online, progress)
    n = 0
    for (ti, k), scored in tqdm(list(zip(jobs, scored_at, strict=True)), desc="predict-eval", unit="step",
                                disable=not progress):
        tab = tables[ti]
        here, tracks = _tracks_at(tab, run_start[ti], k, obs)
        rows = np.searchsorted(here, scored)
        target = np.swapaxes(tab.positions[k + 1 : k + 1 + pred, scored], 0, 1)
        for p, acc in ((predictor, acc_model), (base, acc_cv)):
            out = _predict_subset(p, tracks, rows, pred, float(dt))
            acc.add(np.asarray(out.mean), np.asarray(out.cov), target, out.sources)
        last_err += _last_velocity_errors(tab, k, scored, target, obs, pred)
        n += scored.size
    models = (acc_model.result(getattr(predictor, "name", type(predictor).__name__)),
              acc_cv.result(getattr(base, "name", "cv")))
    return _report(n, dt, obs, pred, recs, models, last_err / n, None)


def _tracks_at(tab: Any, run_start: np.ndarray, k: int, obs: int) -> tuple[np.ndarray, list[Track]]:
    """The columns of the pedestrians present at row ``k`` of the scene table ``tab`` and their tracks: the
    last ``obs`` samples of each one's current run (``run_start`` (T, J): the first row of the run)."""
    here = np.flatnonzero(tab.present[k])
    tracks = []
    for c in here:
        idx = np.arange(max(int(run_start[k, c]), k - obs + 1), k + 1)
        tracks.append(Track(id=int(c), times=tab.time(idx), positions=tab.positions[idx, c]))
    return here, tracks


def _last_velocity_errors(tab: Any, k: int, scored: np.ndarray, target: np.ndarray, obs: int,
                          pred: int) -> FloatArray:
    """(pred,) displacement errors summed over the ``scored`` pedestrians of row ``k`` of the prediction that
    holds the last observed velocity (the last position when ``obs`` is 1)."""
    hist = np.swapaxes(tab.positions[k - obs + 1 : k + 1, scored], 0, 1)
    if obs >= 2:
        steps = np.arange(1, pred + 1)[None, :, None]
        cvl = hist[:, -1:] + (hist[:, -1] - hist[:, -2])[:, None, :] * steps
    else:
        cvl = np.repeat(hist[:, -1:], pred, axis=1)
    return np.asarray(np.linalg.norm(cvl - target, axis=-1).sum(axis=0), dtype=float)


def _report(n: int, dt: float, obs: int, pred: int, recs: Sequence[Recording], models: tuple[dict[str, Any], ...],
            last: FloatArray, online: dict[str, Any] | None) -> dict[str, Any]:
    """The JSON-ready result of ``evaluate`` (keys in its docstring)."""
    return {
        "samples": int(n),
        "dt": float(dt),
        "obs": int(obs),
        "pred": int(pred),
        "files": [r.name for r in recs],
        "model": models[0],
        "cv": models[1],
        "cv_last_velocity": {"ade": float(last.mean()), "fde": float(last[-1])},
        "online_calibration": online,
    }


def _rows(p: Prediction, rows: np.ndarray) -> tuple[FloatArray, FloatArray, tuple[str, ...]]:
    return np.asarray(p.mean)[rows], np.asarray(p.cov)[rows], tuple(p.sources[int(r)] for r in rows)


def _evaluate_online(predictor: Predictor, base: Predictor, tables: list[Any], run_start: list[np.ndarray],
                     jobs: list[tuple[int, int]], scored_at: list[np.ndarray], recs: list[Recording], dt: float,
                     obs: int, pred: int, cfg: OnlineCalibrationConfig, progress: bool) -> dict[str, Any]:
    """``evaluate`` through the online calibration: every time step of each recording in time order, every
    pedestrian in view predicted and given to the layer, the windows of ``jobs`` scored."""
    level = cfg.level if cfg.level is not None else 0.95
    layers = (OnlineCalibration.from_config(cfg, level), OnlineCalibration.from_config(cfg, level))
    accs = (_Accumulator(pred), _Accumulator(pred))
    raws = (_Accumulator(pred), _Accumulator(pred))
    last_err = np.zeros(pred)
    scored_by = {job: sc for job, sc in zip(jobs, scored_at, strict=True)}
    work = [(ti, int(k)) for ti, tab in enumerate(tables) for k in np.flatnonzero(tab.present.any(axis=1))]
    n = 0
    current = -1
    for ti, k in tqdm(work, desc="predict-eval", unit="step", disable=not progress):
        if ti != current:  # a new scene: the calibration starts afresh from the predictors' own covariances
            current = ti
            for layer in layers:
                layer.reset()
        tab = tables[ti]
        here, tracks = _tracks_at(tab, run_start[ti], k, obs)
        scored = scored_by.get((ti, k))
        rows = None if scored is None else np.searchsorted(here, scored)
        target = None if scored is None else np.swapaxes(tab.positions[k + 1 : k + 1 + pred, scored], 0, 1)
        for p, layer, acc, raw in zip((predictor, base), layers, accs, raws, strict=True):
            out = p.predict(tracks, pred, dt)
            cal = layer.calibrate(tracks, out)
            if rows is not None and target is not None:
                mean, cov, sources = _rows(cal, rows)
                raw_cov = np.asarray(out.cov)[rows]
                acc.add(mean, cov, target, sources,
                        cov68=raw_cov * layer.scales_at(0.68)[rows][:, :, None, None])
                raw.add(mean, raw_cov, target, sources)
        if scored is not None and target is not None:
            last_err += _last_velocity_errors(tab, k, scored, target, obs, pred)
            n += scored.size
    results = []
    for p, layer, acc, raw in zip((predictor, base), layers, accs, raws, strict=True):
        r = acc.result(getattr(p, "name", type(p).__name__))
        r["uncalibrated"] = raw.coverage_result()
        r["online_scales"] = layer.scales()
        results.append(r)
    return _report(n, dt, obs, pred, recs, tuple(results), last_err / n, {**cfg.model_dump(), "level": level})


def _predict_subset(predictor: Any, tracks: list[Track], rows: np.ndarray, horizon: int, dt: float) -> Any:
    """Predictions of ``tracks[rows]``: with all tracks as context for a predictor that supports it
    (``predict_rows``); per track for the independent constant-velocity and static predictors;
    otherwise predict all and select."""
    from riskmpc.prediction.cv import ConstantVelocityPredictor, StaticPredictor

    if hasattr(predictor, "predict_rows"):
        return predictor.predict_rows(tracks, rows, horizon, dt)
    if isinstance(predictor, ConstantVelocityPredictor | StaticPredictor):
        return predictor.predict([tracks[int(r)] for r in rows], horizon, dt)
    full = predictor.predict(tracks, horizon, dt)
    from riskmpc.types import Prediction

    return Prediction(
        mean=full.mean[rows], cov=full.cov[rows], ids=tuple(full.ids[int(r)] for r in rows),
        radii=full.radii[rows], dt=full.dt, sources=tuple(full.sources[int(r)] for r in rows),
    )
