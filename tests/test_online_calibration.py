"""Online conformal calibration of predicted covariances (riskmpc.prediction.online): the update rule against
its ACI identity and bound, convergence to the target coverage on Gaussian data with a wrong scale, ids that
vanish and are reused, reset (also through the planner), the configuration, and predict-eval's new keys."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from riskmpc.cli.predict import add_predict_eval_parser
from riskmpc.config import PlannerConfig
from riskmpc.data.ethucy import Recording, Segment
from riskmpc.planning.planner import Planner
from riskmpc.prediction.cv import ConstantVelocityPredictor, StaticPredictor
from riskmpc.prediction.evaluate import evaluate
from riskmpc.prediction.neural.calibration import chi2_2dof_quantile
from riskmpc.prediction.online import OnlineCalibratedPredictor, OnlineCalibration
from riskmpc.prediction.registry import make_predictor
from riskmpc.scenario import load_config
from riskmpc.types import Observation, Prediction, RobotState, Track

Q68, Q95 = chi2_2dof_quantile(0.68), chi2_2dof_quantile(0.95)


def _stream(layer: OnlineCalibration, rng: np.random.Generator, steps: int, tracks: int, horizon: int,
            true_std: float | np.ndarray, pred_std: float, dt: float = 1.0, heavy: bool = False
            ) -> tuple[np.ndarray, np.ndarray]:
    """Feed ``layer`` a stream whose predictions miss the true future positions by N(0, true_std^2 I) (times a
    random Student-t-like scale if ``heavy``) while claiming N(0, pred_std^2 I); returns the squared Mahalanobis
    distances of the truths under the *issued* covariances (steps - horizon - 1, tracks, horizon) and the
    predictions' steps."""
    path = np.cumsum(rng.normal(0.0, 0.5, (steps + horizon + 1, tracks, 2)), axis=0)  # true positions
    std = np.broadcast_to(np.asarray(true_std, dtype=float), (horizon,))
    issued: list[np.ndarray] = []
    for t in range(steps):
        trks = [Track(id=j, times=dt * np.arange(max(0, t - 3), t + 1), positions=path[max(0, t - 3):t + 1, j])
                for j in range(tracks)]
        noise = rng.normal(0.0, 1.0, (tracks, horizon, 2)) * std[None, :, None]
        if heavy:
            noise *= 1.0 / np.sqrt(rng.chisquare(3, (tracks, 1, 1)) / 3)
        mean = path[t + 1:t + 1 + horizon].swapaxes(0, 1) + noise
        cov = np.broadcast_to(np.eye(2) * pred_std**2, (tracks, horizon, 2, 2))
        pred = Prediction(mean=mean, cov=cov, ids=tuple(range(tracks)), radii=np.full(tracks, 0.3), dt=dt,
                          sources=("fake",) * tracks)
        out = layer.calibrate(trks, pred, now=dt * t)
        e = path[t + 1:t + 1 + horizon].swapaxes(0, 1) - out.mean
        c = np.asarray(out.cov)
        issued.append(e[..., 0] ** 2 / c[..., 0, 0] + e[..., 1] ** 2 / c[..., 1, 1])
    return np.array(issued), np.arange(steps)


def test_gaussian_data_with_a_wrong_scale_converges_to_both_levels() -> None:
    """Predictions whose covariance is 3x too small (std) at step 1 and 2x too large at step 3: the issued
    ellipses cover 95 % and, the errors being Gaussian, 68 % after the warm-up."""
    layer = OnlineCalibration(level=0.95, gamma=0.005, window=300, min_scores=10, young_points=1)
    rng = np.random.default_rng(3)
    d2, _ = _stream(layer, rng, steps=600, tracks=6, horizon=3, true_std=np.array([0.3, 0.1, 0.05]),
                    pred_std=0.1)
    late = d2[100:]
    cover95 = (late <= Q95).mean(axis=(0, 1))
    cover68 = (late <= Q68).mean(axis=(0, 1))
    assert np.all(np.abs(cover95 - 0.95) < 0.015), cover95
    assert np.all(np.abs(cover68 - 0.68) < 0.04), cover68
    scales = layer.scales()["fake"]
    assert scales == pytest.approx([9.0, 1.0, 0.25], rel=0.2)  # (true / claimed std)^2


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), gamma=st.sampled_from([0.005, 0.02, 0.1]),
       window=st.integers(1, 50), tracks=st.integers(1, 4), heavy=st.booleans())
def test_aci_identity_and_long_run_bound(seed: int, gamma: float, window: int, tracks: int, heavy: bool) -> None:
    """For any stream, theta_T - theta_0 = gamma (misses - alpha scored) per group and step exactly, so the
    long-run miscoverage is alpha within |theta_T| / (gamma T)."""
    layer = OnlineCalibration(level=0.9, gamma=gamma, window=window, min_scores=1, young_points=1)
    rng = np.random.default_rng(seed)
    _stream(layer, rng, steps=80, tracks=tracks, horizon=4, true_std=rng.uniform(0.01, 1.0, 4),
            pred_std=0.1, heavy=heavy)
    g = layer._groups[("fake", False)]
    scored, misses, theta = layer.scored[g], layer.misses[g], layer.theta[g]
    # every prediction of steps 0..79 whose target (t + i + 1 <= 79) was observed is scored exactly once
    assert scored.tolist() == [tracks * (80 - 1 - i) for i in range(4)]
    np.testing.assert_allclose(theta, gamma * (misses - 0.1 * scored), atol=1e-9)
    np.testing.assert_array_less(np.abs(misses / scored - 0.1), np.abs(theta) / (gamma * scored) + 1e-9)


def test_heavy_tailed_errors_get_both_levels_from_scales_at() -> None:
    """Student-t-like errors (heavier-tailed than the Gaussian the predictor claims): one Gaussian scale cannot
    fit both levels (the issued covariance's 68 % ellipse covers far more than 68 %), but the 68 % ellipse of
    ``scales_at(0.68)`` covers 68 % while the issued one keeps 95 %; before any score the scales are 1."""
    layer = OnlineCalibration(level=0.95, window=400)
    rng = np.random.default_rng(11)
    horizon, tracks, steps = 2, 12, 700
    path = np.cumsum(rng.normal(0.0, 0.5, (steps + horizon + 1, tracks, 2)), axis=0)
    hits68, hits95, hits_issued68 = [], [], []
    for t in range(steps):
        trks = [Track(id=j, times=np.arange(max(0, t - 3), t + 1, dtype=float),
                      positions=path[max(0, t - 3):t + 1, j]) for j in range(tracks)]
        noise = rng.normal(0.0, 0.3, (tracks, horizon, 2)) / np.sqrt(rng.chisquare(3, (tracks, 1, 1)) / 3)
        mean = path[t + 1:t + 1 + horizon].swapaxes(0, 1) + noise
        raw = np.broadcast_to(np.eye(2) * 0.3**2, (tracks, horizon, 2, 2))
        pred = Prediction(mean=mean, cov=raw, ids=tuple(range(tracks)), radii=np.full(tracks, 0.3), dt=1.0,
                          sources=("fake",) * tracks)
        if t == 0:
            assert layer.scales_at(0.68).shape == (0, 0)  # no call yet
        out = layer.calibrate(trks, pred, now=float(t))
        s68 = layer.scales_at(0.68)
        if t == 0:  # nothing scored yet
            np.testing.assert_array_equal(s68, np.ones((tracks, horizon)))
        issued = np.asarray(out.cov)[..., 0, 0] / 0.3**2
        if t > 150:
            e2 = ((path[t + 1:t + 1 + horizon].swapaxes(0, 1) - mean) ** 2).sum(-1) / 0.3**2
            hits68.append(e2 <= Q68 * s68)
            hits95.append(e2 <= Q95 * issued)
            hits_issued68.append(e2 <= Q68 * issued)
    assert 0.66 <= np.mean(hits68) <= 0.70
    assert 0.94 <= np.mean(hits95) <= 0.96
    assert np.mean(hits_issued68) > 0.76  # the Gaussian's 68 % ellipse at the 95 % scale: far too wide
    with pytest.raises(ValueError, match="level must lie in"):
        layer.scales_at(1.0)


def test_widen_only_never_narrows_and_still_widens() -> None:
    """``widen_only``: predictions 2x too wide (std) keep their own covariances (scale 1, coverage above the
    level) instead of being narrowed to it; predictions 3x too narrow are widened to the level as without it;
    the setting comes through the configuration and a non-boolean is refused."""
    wide = OnlineCalibration(level=0.95, widen_only=True)
    two_sided = OnlineCalibration(level=0.95)
    d2w, _ = _stream(wide, np.random.default_rng(4), 300, 6, 2, true_std=0.5, pred_std=1.0)
    d2t, _ = _stream(two_sided, np.random.default_rng(4), 300, 6, 2, true_std=0.5, pred_std=1.0)
    assert min(min(v) for v in wide.scales().values()) < 1.0  # the group scale it would have issued
    assert np.mean(d2w[50:] <= Q95) > 0.99 and 0.93 <= np.mean(d2t[50:] <= Q95) <= 0.97
    narrow = OnlineCalibration(level=0.95, widen_only=True)
    d2n, _ = _stream(narrow, np.random.default_rng(5), 300, 6, 2, true_std=1.5, pred_std=0.5)
    assert 0.93 <= np.mean(d2n[50:] <= Q95) <= 0.97
    cfg = PlannerConfig.model_validate({"predictor": {"online_calibration": {"enabled": True, "widen_only": True}}})
    assert make_predictor(cfg).calibration.widen_only is True
    with pytest.raises(ValueError, match="widen_only must be true or false"):
        OnlineCalibration(widen_only="yes")  # type: ignore[arg-type]


def test_exchangeable_scores_cover_within_the_aci_bound() -> None:
    """Exchangeable (i.i.d.) heavy-tailed scores: the long-run miscoverage of the issued ellipses is within the
    ACI bound of alpha, and close to it."""
    layer = OnlineCalibration(level=0.95, gamma=0.01, window=200, min_scores=10, young_points=1)
    _stream(layer, np.random.default_rng(11), steps=500, tracks=5, horizon=2, true_std=0.2, pred_std=0.1,
            heavy=True)
    g = layer._groups[("fake", False)]
    rate = layer.misses[g] / layer.scored[g]
    bound = np.abs(layer.theta[g]) / (layer.gamma * layer.scored[g])
    assert np.all(np.abs(rate - 0.05) <= bound + 1e-12)
    assert np.all(np.abs(rate - 0.05) < 0.01), rate


def _track(i: int, times: list[float], x0: float) -> Track:
    t = np.array(times)
    return Track(id=i, times=t, positions=np.column_stack([x0 + t, np.zeros_like(t)]))


def _pred(tracks: list[Track], horizon: int = 3) -> Prediction:
    return ConstantVelocityPredictor().predict(tracks, horizon, 1.0)


def test_vanished_and_reused_ids_drop_their_pending_predictions() -> None:
    layer = OnlineCalibration(min_scores=1, young_points=1)

    def step(tracks: list[Track], now: float) -> None:
        layer.calibrate(tracks, _pred(tracks), now=now)

    for t in range(3):  # one track, predictions at 0, 1, 2
        step([_track(5, [float(s) for s in range(t + 1)], 0.0)], float(t))
    assert int(layer.scored.sum()) == 1 + 2  # (made 0, step 1) at t=1; (0, 2) and (1, 1) at t=2
    step([_track(9, [3.0], 0.0)], 3.0)  # id 5 vanishes
    step([_track(5, [3.5, 4.0], 50.0), _track(9, [3.0, 4.0], 0.0)], 4.0)  # id 5 is back: a new pedestrian
    assert int(layer.scored.sum()) == 3 + 1  # only id 9's (made 3, step 1)
    # an id reused without a gap: the history restarts after the last stamp seen
    step([_track(5, [4.5, 5.0], -20.0), _track(9, [3.0, 4.0, 5.0], 0.0)], 5.0)
    assert int(layer.scored.sum()) == 4 + 2  # id 9's (3, 2) and (4, 1); nothing of id 5's (made 4)
    with pytest.raises(ValueError, match="unique"):
        layer.calibrate([_track(1, [6.0], 0.0), _track(1, [6.0], 1.0)],
                        _pred([_track(1, [6.0], 0.0), _track(2, [6.0], 1.0)]), now=6.0)


def test_many_tracks_grow_the_buffer_and_a_stale_target_is_dropped() -> None:
    layer = OnlineCalibration(min_scores=1, young_points=1)
    tracks = [_track(i, [0.0], 2.0 * i) for i in range(40)]
    layer.calibrate(tracks, _pred(tracks), now=0.0)
    later = [_track(i, [0.0, 1.0, 2.0, 3.0], 2.0 * i) for i in range(40)]
    layer.calibrate(later, _pred(later), now=3.0)  # target 1 lies before the last two stamps (2, 3): dropped
    assert int(layer.scored.sum()) == 2 * 40  # targets 2 and 3
    assert layer._cap >= 40 and len(set(layer._cols.values())) == 40


def test_calibrated_covariance_is_the_scaled_raw_one_and_reset_forgets() -> None:
    layer = OnlineCalibration(min_scores=1, young_points=1, gamma=0.05)
    rng = np.random.default_rng(0)
    _stream(layer, rng, steps=30, tracks=3, horizon=2, true_std=0.3, pred_std=0.1)
    tracks = [_track(j, [29.0, 30.0], 5.0 * j) for j in range(3)]
    raw = _pred(tracks, 2)
    raw = Prediction(mean=raw.mean, cov=raw.cov, ids=raw.ids, radii=raw.radii, dt=raw.dt, sources=("fake",) * 3)
    out = layer.calibrate(tracks, raw, now=30.0)  # scores the predictions of t = 29, then issues
    scales = np.array(layer.scales()["fake"])
    np.testing.assert_allclose(out.cov, raw.cov * scales[None, :, None, None], rtol=1e-12)
    assert np.all(scales > 2.0)
    np.testing.assert_array_equal(out.mean, raw.mean)
    layer.reset()
    assert layer.scales() == {} and int(layer.scored.sum()) == 0
    again = layer.calibrate(tracks, raw, now=30.0)
    np.testing.assert_array_equal(again.cov, raw.cov)


def test_time_going_back_or_a_new_horizon_restarts() -> None:
    layer = OnlineCalibration(min_scores=1, young_points=1)
    _stream(layer, np.random.default_rng(1), steps=10, tracks=2, horizon=2, true_std=0.3, pred_std=0.1)
    assert layer.scored.sum() > 0
    tracks = [_track(0, [0.0], 0.0)]
    layer.calibrate(tracks, _pred(tracks, 2), now=0.0)  # time went back: a new stream
    assert int(layer.scored.sum()) == 0
    layer.calibrate(tracks, _pred(tracks, 2), now=0.0)
    layer.calibrate([_track(0, [0.0, 1.0], 0.0)], _pred(tracks, 4), now=1.0)  # another horizon
    assert layer._horizon == 4 and int(layer.scored.sum()) == 0


def test_bad_settings_name_the_field() -> None:
    for kwargs, field in (({"level": 1.5}, "level"), ({"gamma": -1.0}, "gamma"), ({"window": 0}, "window"),
                          ({"track_weight": 2.0}, "track_weight"), ({"min_scores": 1.5}, "min_scores")):
        with pytest.raises(ValueError, match=f"online_calibration.{field}"):
            OnlineCalibration(**kwargs)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="already calibrated"):
        OnlineCalibratedPredictor(OnlineCalibratedPredictor(ConstantVelocityPredictor()))


def test_track_factor_separates_a_noisy_track() -> None:
    """With the per-track factor, a track whose errors are 4x larger gets a larger scale than the others."""
    layer = OnlineCalibration(min_scores=5, young_points=1, track_weight=0.2)
    rng = np.random.default_rng(5)
    std = np.array([0.1, 0.1, 0.4])
    path = np.cumsum(rng.normal(0.0, 0.5, (200, 3, 2)), axis=0)
    for t in range(150):
        trks = [Track(id=j, times=np.array([t - 1.0, float(t)]) if t else np.array([0.0]),
                      positions=path[max(0, t - 1):t + 1, j]) for j in range(3)]
        mean = path[t + 1:t + 3].swapaxes(0, 1) + rng.normal(0, 1, (3, 2, 2)) * std[:, None, None]
        pred = Prediction(mean=mean, cov=np.broadcast_to(np.eye(2) * 0.01, (3, 2, 2, 2)), ids=(0, 1, 2),
                          radii=np.full(3, 0.3), dt=1.0, sources=("fake",) * 3)
        out = layer.calibrate(trks, pred, now=float(t))
    c = np.asarray(out.cov)[:, 0, 0, 0]
    assert c[2] > 4.0 * max(c[0], c[1])


# ----------------------------------------------------------------------------- planner and configuration
def _observation(t: float, n: int = 3) -> Observation:
    tracks = [Track(id=j, times=np.array([t - 0.15, t]), positions=np.array([[3.0 + j, 2.0 + 0.5 * (t - 0.15)],
                                                                              [3.0 + j, 2.0 + 0.5 * t]]))
              for j in range(n)]
    return Observation(time=t, robot=RobotState(x=0.0, y=0.0, heading=0.0, v=0.0, w=0.0), goal=(8.0, 8.0),
                       tracks=tracks)


def test_planner_calibrates_when_enabled_and_resets_the_layer() -> None:
    assert not isinstance(Planner(PlannerConfig()).predictor, OnlineCalibratedPredictor)  # off by default
    cfg = PlannerConfig.model_validate({"predictor": {"online_calibration": {"enabled": True}}})
    planner = Planner(cfg)
    assert isinstance(planner.predictor, OnlineCalibratedPredictor) and planner.predictor.name == "cv"
    assert isinstance(planner.predictor.predictor, ConstantVelocityPredictor)
    layer = planner.predictor.calibration
    assert layer.level == pytest.approx(1.0 - cfg.risk.chance_epsilon)
    for k in range(4):
        planner.plan(_observation(0.15 * (k + 1)))
    assert int(layer.scored.sum()) > 0
    planner.reset()
    assert int(layer.scored.sum()) == 0 and layer.scales() == {}
    # a predictor handed to the planner is calibrated too, once
    own = Planner(cfg, predictor=make_predictor(cfg))
    assert isinstance(own.predictor, OnlineCalibratedPredictor)
    assert isinstance(own.predictor.predictor, ConstantVelocityPredictor)


def test_configuration_switches_and_the_paper_scenario_pins_it_off() -> None:
    off = PlannerConfig.model_validate({"predictor": {"online_calibration": {"enabled": False}}})
    assert isinstance(make_predictor(off), ConstantVelocityPredictor)
    assert isinstance(make_predictor(PlannerConfig.model_validate({"predictor": {"type": "none"}})),
                      StaticPredictor)
    lv = PlannerConfig.model_validate({"predictor": {"online_calibration": {"enabled": True, "level": 0.9,
                                                                          "window": 50}}})
    p = make_predictor(lv)
    assert isinstance(p, OnlineCalibratedPredictor)
    assert p.calibration.level == 0.9 and p.calibration.window == 50
    assert load_config("paper").planner.predictor.online_calibration.enabled is False
    assert isinstance(Planner(load_config("paper").planner).predictor, ConstantVelocityPredictor)


# ----------------------------------------------------------------------------- predict-eval
def _wobbly_recording(dt: float = 0.4) -> Recording:
    """Six pedestrians walking with random accelerations (CV is not exact)."""
    rng = np.random.default_rng(2)
    segs = []
    for a in range(6):
        n = 45
        v = np.array([1.0, 0.0]) * rng.uniform(0.5, 1.2) + np.cumsum(rng.normal(0, 0.15, (n, 2)), axis=0)
        t = dt * np.arange(3 * a, 3 * a + n)
        segs.append(Segment(a, t, np.array([0.0, 2.0 * a]) + np.cumsum(v * dt, axis=0)))
    return Recording("wobbly", dt, tuple(segs))


def test_predict_eval_online_keys_and_uncalibrated_numbers() -> None:
    rec = _wobbly_recording()
    cv = ConstantVelocityPredictor(accel_noise=0.5)
    on = evaluate(cv, [rec], dt=0.4, obs=8, pred=6)
    off = evaluate(cv, [rec], dt=0.4, obs=8, pred=6, online=False)
    assert on["samples"] == off["samples"] > 100
    assert off["online_calibration"] is None and on["online_calibration"]["level"] == 0.95
    for side in ("model", "cv"):
        r, raw = on[side], off[side]
        assert len(r["coverage_68_per_step"]) == len(r["coverage_95_per_step"]) == 6
        assert r["coverage_95_per_step"] == r["per_step"]["coverage_95"]
        assert r["ade"] == pytest.approx(raw["ade"], rel=1e-12)  # means are not touched
        # the raw side of the online run is the offline evaluation
        for key in ("nll", "coverage_68", "coverage_95", "coverage_95_per_step"):
            assert r["uncalibrated"][key] == pytest.approx(raw[key], rel=1e-12)
        assert set(r["online_scales"]) <= {"cv", "cv/young"}
    # accel_noise 0.5 is far too wide here: the calibration shrinks the ellipses towards 95 %
    assert off["model"]["coverage_95"] > 0.99
    assert 0.9 < on["model"]["coverage_95"] < off["model"]["coverage_95"]
    assert on["model"]["nll"] < off["model"]["nll"]
    assert math.isfinite(on["model"]["nll"])


def test_predict_eval_command_switches_online_calibration_off() -> None:
    parser = argparse.ArgumentParser(prog="riskmpc")
    add_predict_eval_parser(parser.add_subparsers(dest="command", required=True))
    assert parser.parse_args(["predict-eval", "--data", "x"]).online is True
    assert parser.parse_args(["predict-eval", "--data", "x", "--no-online-calibration"]).online is False


def test_leave_one_out_table_shows_raw_and_online_coverage(tmp_path: Path) -> None:
    from riskmpc.bench.loo import leave_one_out, markdown_table
    from riskmpc.prediction.neural.checkpoint import save_checkpoint
    from riskmpc.prediction.neural.models import TrajectoryModel

    result = evaluate(ConstantVelocityPredictor(accel_noise=0.5), [_wobbly_recording()], dt=0.4, obs=8, pred=6)
    result["test"] = "wobbly"
    row = markdown_table([result]).splitlines()[2]
    m, raw = result["model"], result["model"]["uncalibrated"]
    assert f"{raw['coverage_68']:.3f} / {raw['coverage_95']:.3f} -> {m['coverage_68']:.3f} / " \
           f"{m['coverage_95']:.3f}" in row
    model = TrajectoryModel("gru", 8, 12, hidden=8, displacement_scale=0.3, neighbours=3)
    save_checkpoint(tmp_path / "crowds_zara01.pt", model,
                    {"dt": 0.4, "training": {"data": ["crowds_zara01"], "validation": []},
                     "calibration": {"scales": [1.0] * 12}})
    with pytest.raises(ValueError, match="has seen crowds_zara01"):
        leave_one_out(["crowds_zara01"], checkpoints=tmp_path, progress=False)


def test_window_quantile_by_selection_is_the_sorted_windows() -> None:
    """The window's k-th smallest score by selection is np.sort's (ties, NaN ranked last, any k)."""
    from riskmpc.prediction.online import _kth_smallest

    rng = np.random.default_rng(5)
    for trial in range(3000):
        n = int(rng.integers(1, 80))
        a = rng.integers(0, 6, n).astype(float) if trial % 2 else rng.chisquare(2, n)
        if trial % 7 == 0:
            a[rng.random(n) < 0.3] = np.nan
        k = int(rng.integers(0, n))
        want, got = np.sort(a)[k], _kth_smallest(a.copy(), k)
        assert (np.isnan(want) and np.isnan(got)) or want == got, (a, k)


def _brute_force_scores(calls: list[tuple[list[Track], Prediction, float | None]], q: float
                        ) -> tuple[dict[tuple[str, int], int], dict[tuple[str, int], int]]:
    """The scoring rule of the module docstring, step 1, written out: every issued prediction (a track id, the
    time it was made, a step) is scored at the first later call whose observation of that track reaches its
    target, unless the target is older than the second-to-last stamp; an id absent from a call or whose
    history restarts loses its pending predictions. Returns the scores and misses per (source, step) at the
    scale 1 (the layer's before ``min_scores`` scores, without ACI steps)."""
    pending: list[dict] = []  # the predictions not yet scored or dropped
    last_seen: dict[int, float] = {}
    scored: dict[tuple[str, int], int] = {}
    misses: dict[tuple[str, int], int] = {}
    for tracks, pred, now in calls:
        ids = {tr.id for tr in tracks}
        by_id = {tr.id: tr for tr in tracks}
        pending = [p for p in pending if p["id"] in ids]
        for tr in tracks:
            first = float(tr.times[0])
            if tr.id in last_seen and len(tr) > 1 and first > last_seen[tr.id] + 1e-9 * max(1.0, abs(first)):
                pending = [p for p in pending if p["id"] != tr.id]
            last_seen[tr.id] = float(tr.times[-1])
        tol = 1e-3 * pred.dt
        keep = []
        for p in pending:
            tr = by_id[p["id"]]
            last, prev = float(tr.times[-1]), float(tr.times[-2] if len(tr) > 1 else tr.times[-1])
            if not p["target"] <= last + tol:
                keep.append(p)
                continue
            if not p["target"] >= prev - tol:
                continue
            p0, p1 = (tr.positions[-2] if len(tr) > 1 else tr.positions[-1]), tr.positions[-1]
            span = last - prev
            w = min(max((p["target"] - prev) / (span if span > 0 else 1.0), 0.0), 1.0)
            e = p0 + w * (p1 - p0) - p["mean"]
            d2 = max(float(e @ np.linalg.solve(p["cov"], e)), 0.0)
            key = (p["source"], p["step"])
            scored[key] = scored.get(key, 0) + 1
            misses[key] = misses.get(key, 0) + int(d2 > q)
        pending = keep
        for j, tr in enumerate(tracks):
            made = float(now) if now is not None else float(tr.times[-1])
            for i in range(pred.horizon):
                pending.append({"id": tr.id, "target": made + pred.dt * (i + 1), "step": i,
                                "mean": np.asarray(pred.mean[j, i]), "cov": np.asarray(pred.cov[j, i]),
                                "source": pred.sources[j]})
    return scored, misses


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_scoring_follows_the_rule_on_irregular_streams(seed: int) -> None:
    """Late and skipped calls (several predictions of a track due at once), jittered stamps, ``now`` given or
    not, ids that vanish, return, restart or change order, one-point tracks: the layer scores exactly the
    predictions the rule says, with the same distances (the compiled search stops at a buffered call's first
    step not yet observed; this checks it loses none)."""
    rng = np.random.default_rng(seed)
    horizon, dt = int(rng.integers(1, 5)), 0.5
    layer = OnlineCalibration(level=0.9, gamma=0.0, min_scores=10**6, young_points=1)
    q = chi2_2dof_quantile(0.9)
    ids, start, nxt, t = [0, 1, 2], {0: 0.0, 1: 0.0, 2: 0.0}, 3, 0.0
    calls: list[tuple[list[Track], Prediction, float | None]] = []
    for _ in range(40):
        t += dt * float(rng.choice([1.0, 1.0, 1.0, 2.0, 3.0, 0.9, 1.1]))
        if rng.random() < 0.1 and len(ids) > 1:
            ids.pop(int(rng.integers(len(ids))))
        if rng.random() < 0.15:
            ids.append(nxt if rng.random() < 0.7 else 0)
            start[ids[-1]] = t
            nxt += 1
            ids = list(dict.fromkeys(ids))
        if rng.random() < 0.1:
            rng.shuffle(ids)
        tracks = []
        for i in ids:
            times = np.arange(start[i], t + 1e-9, dt / 2)[-5:] + rng.uniform(0.0, 0.01)
            tracks.append(Track(id=i, times=times, positions=np.c_[np.sin(times + i), 0.3 * times * i]
                                + rng.normal(0, 0.05, (times.size, 2))))
        j = len(tracks)
        mean = np.array([tr.positions[-1] for tr in tracks])[:, None, :] + rng.normal(0, 0.2, (j, horizon, 2))
        cov = np.tile(np.eye(2), (j, horizon, 1, 1)) * rng.uniform(0.01, 0.1, (j, horizon, 1, 1))
        pred = Prediction(mean=mean, cov=cov, ids=tuple(ids), radii=np.full(j, 0.3), dt=dt,
                          sources=tuple(str(s) for s in rng.choice(["a", "b"], j)))
        now = t if rng.random() < 0.8 else None
        out = layer.calibrate(tracks, pred, now=now)
        np.testing.assert_array_equal(out.cov, pred.cov)  # no scale before min_scores
        calls.append((tracks, pred, now))
    scored, misses = _brute_force_scores(calls, q)
    for (source, young), g in layer._groups.items():
        assert not young
        for i in range(horizon):
            assert layer.scored[g, i] == scored.get((source, i), 0), (source, i)
            assert layer.misses[g, i] == misses.get((source, i), 0), (source, i)
    assert int(layer.scored.sum()) == sum(scored.values())
