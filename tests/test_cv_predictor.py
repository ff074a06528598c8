import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from riskmpc.prediction.cv import ConstantVelocityPredictor, StaticPredictor, cv_transition, white_acceleration_noise
from riskmpc.types import Track


def _line_track(n=10, dt=0.15, v=(0.8, -0.3), p0=(1.0, 2.0), tid=0):
    t = np.arange(n) * dt
    pos = np.array(p0) + np.outer(t, v)
    return Track(id=tid, times=t, positions=pos, radius=0.3)


def test_transition_is_eq_9():
    a = cv_transition(0.2)
    o = np.array([1.0, 2.0, 0.5, -1.0])
    np.testing.assert_allclose(a @ o, [1.1, 1.8, 0.5, -1.0])


def test_exact_line_is_extrapolated():
    tr = _line_track()
    pred = ConstantVelocityPredictor(accel_noise=1e-3, position_noise=1e-3).predict([tr], 12, 0.15)
    t_future = tr.times[-1] + np.arange(1, 13) * 0.15
    expected = np.array([1.0, 2.0]) + np.outer(t_future, [0.8, -0.3])
    np.testing.assert_allclose(pred.mean[0], expected, atol=2e-3)
    assert pred.sources == ("cv",)


def test_covariance_grows_and_is_spd():
    pred = ConstantVelocityPredictor().predict([_line_track()], 12, 0.15)
    cov = pred.cov[0]
    np.testing.assert_allclose(cov, np.swapaxes(cov, -1, -2))
    eig = np.linalg.eigvalsh(cov)
    assert np.all(eig > 0)
    tr = np.trace(cov, axis1=-2, axis2=-1)
    assert np.all(np.diff(tr) > 0)


def test_stale_track_is_extrapolated_to_now():
    tr = _line_track()
    p = ConstantVelocityPredictor(accel_noise=1e-3, position_noise=1e-3)
    now = tr.times[-1] + 0.6
    a = p.predict([tr], 4, 0.15, now=now).mean[0, 0]
    expected = np.array([1.0, 2.0]) + (now + 0.15) * np.array([0.8, -0.3])
    np.testing.assert_allclose(a, expected, atol=2e-3)


def test_one_point_track_stays_put_with_prior_velocity_uncertainty():
    tr = Track(id=3, times=[0.0], positions=[[1.0, 1.0]], radius=0.2)
    pred = ConstantVelocityPredictor(initial_speed_std=1.0).predict([tr], 5, 0.2)
    np.testing.assert_allclose(pred.mean[0], np.ones((5, 2)))
    # position variance grows at least like (i dt)^2 sigma_v^2
    for i in range(5):
        assert pred.cov[0, i, 0, 0] >= ((i + 1) * 0.2) ** 2 * 1.0 - 1e-9


def test_empty_tracks_give_empty_prediction():
    pred = ConstantVelocityPredictor().predict([], 12, 0.15)
    assert pred.mean.shape == (0, 12, 2) and pred.cov.shape == (0, 12, 2, 2)


def test_static_predictor_holds_last_position():
    tr = _line_track()
    pred = StaticPredictor(position_noise=0.1).predict([tr], 6, 0.15)
    np.testing.assert_allclose(pred.mean[0], np.repeat(tr.positions[-1:], 6, axis=0))
    np.testing.assert_allclose(pred.cov[0], np.broadcast_to(np.eye(2) * 0.01, (6, 2, 2)))


def test_bad_arguments():
    with pytest.raises(ValueError, match="horizon"):
        ConstantVelocityPredictor().predict([_line_track()], 0, 0.15)
    with pytest.raises(ValueError, match="dt"):
        ConstantVelocityPredictor().predict([_line_track()], 3, float("nan"))
    with pytest.raises(ValueError, match="accel_noise"):
        ConstantVelocityPredictor(accel_noise=-1)


def test_process_noise_is_psd():
    q = white_acceleration_noise(0.3, 0.7)
    assert np.all(np.linalg.eigvalsh(q) >= -1e-12)


@settings(max_examples=40, deadline=None)
@given(
    st.integers(1, 15),
    st.lists(st.floats(0.01, 1.0), min_size=14, max_size=14),
    st.integers(0, 10_000),
)
def test_covariances_spd_for_any_irregular_track(n, gaps, seed):
    rng = np.random.default_rng(seed)
    times = np.concatenate([[0.0], np.cumsum(gaps[: n - 1])])
    pos = np.cumsum(rng.normal(0, 0.3, (n, 2)), axis=0)
    tr = Track(id=1, times=times, positions=pos)
    pred = ConstantVelocityPredictor().predict([tr], 8, 0.15, now=float(times[-1]) + 0.1)
    cov = pred.cov[0]
    assert np.allclose(cov, np.swapaxes(cov, -1, -2))
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def _reference_kalman(track, horizon, dt, now, q=0.5, r=0.05**2, s0=1.0):
    """Textbook 4-state Kalman filter and step-wise propagation through A_o of (9)."""
    m = np.array([*track.positions[0], 0.0, 0.0])
    p = np.diag([r, r, s0**2, s0**2])
    h = np.eye(2, 4)
    for k in range(1, len(track)):
        g = track.times[k] - track.times[k - 1]
        a = cv_transition(g)
        m, p = a @ m, a @ p @ a.T + white_acceleration_noise(g, q)
        s = h @ p @ h.T + r * np.eye(2)
        kk = p @ h.T @ np.linalg.inv(s)
        m = m + kk @ (track.positions[k] - h @ m)
        p = (np.eye(4) - kk @ h) @ p
    gap = now - track.times[-1]
    a = cv_transition(gap)
    m, p = a @ m, a @ p @ a.T + white_acceleration_noise(gap, q)
    means, covs = [], []
    a, qd = cv_transition(dt), white_acceleration_noise(dt, q)
    for _ in range(horizon):
        m, p = a @ m, a @ p @ a.T + qd
        means.append(m[:2])
        covs.append(p[:2, :2])
    return np.array(means), np.array(covs)


def test_equals_textbook_kalman_through_A_o():
    rng = np.random.default_rng(7)
    for n in (1, 2, 7, 20):
        times = np.cumsum(rng.uniform(0.05, 0.3, n))
        tr = Track(id=0, times=times, positions=np.cumsum(rng.normal(0, 0.2, (n, 2)), axis=0))
        now = float(times[-1]) + 0.2
        pred = ConstantVelocityPredictor(accel_noise=0.5, position_noise=0.05).predict([tr], 12, 0.15, now=now)
        mean, cov = _reference_kalman(tr, 12, 0.15, now)
        np.testing.assert_allclose(pred.mean[0], mean, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(pred.cov[0], cov, rtol=1e-9, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 25), st.integers(0, 10_000), st.floats(0.05, 3.0), st.floats(0.01, 0.5), st.floats(0.1, 3.0))
def test_filter_weights_equal_textbook_kalman_for_any_gaps(n, seed, q, r_std, s0):
    """The filter as linear weights on the observations (``_weights``: gains forward, weights accumulated
    backwards) equals the textbook 4-state filter for irregular gaps, any noise levels and history lengths."""
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.01, 1.0, n)) + rng.uniform(0.0, 100.0)
    tr = Track(id=0, times=times, positions=np.cumsum(rng.normal(0, 0.3, (n, 2)), axis=0))
    now = float(times[-1]) + 0.1
    pred = ConstantVelocityPredictor(accel_noise=q, position_noise=r_std, initial_speed_std=s0, max_history=25)
    out = pred.predict([tr], 6, 0.15, now=now)
    mean, cov = _reference_kalman(tr, 6, 0.15, now, q=q, r=r_std**2, s0=s0)
    np.testing.assert_allclose(out.mean[0], mean, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(out.cov[0], cov, rtol=1e-8, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 6), st.integers(1, 30))
def test_tracks_filtered_together_equal_each_filtered_alone(seed, tracks, n):
    """Tracks observed at the same time stamps share their gains (``predict`` filters them in one product);
    the result equals the filter of each track alone (``_filter_axis``), also for mixed stamps and lengths."""
    rng = np.random.default_rng(seed)
    common = np.cumsum(rng.uniform(0.05, 0.3, n))
    pred = ConstantVelocityPredictor(max_history=12)
    trs = []
    for i in range(tracks):
        if rng.random() < 0.3:  # own stamps
            times = np.cumsum(rng.uniform(0.05, 0.3, rng.integers(1, n + 1)))
        else:  # a suffix of the common stamps
            times = common[rng.integers(0, n) :]
        trs.append(Track(id=i, times=times, positions=np.cumsum(rng.normal(0, 0.2, (times.size, 2)), axis=0)))
    now = max(float(t.times[-1]) for t in trs) + 0.1
    out = pred.predict(trs, 8, 0.15, now=now)
    for row, tr in enumerate(trs):
        p, v, (a, b, c), t_last = pred._filter_axis(tr)
        t = np.arange(1, 9) * 0.15 + (now - t_last)
        np.testing.assert_allclose(out.mean[row], p[None] + t[:, None] * v[None], rtol=1e-9, atol=1e-9)
        var = a + 2 * t * b + t * t * c + pred.accel_noise * t**3 / 3
        np.testing.assert_allclose(out.cov[row, :, 0, 0], var, rtol=1e-9)
        np.testing.assert_allclose(out.cov[row, :, 1, 1], var, rtol=1e-9)
        assert np.all(out.cov[row, :, 0, 1] == 0)
