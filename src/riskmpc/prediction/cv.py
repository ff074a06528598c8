"""Constant-velocity predictors: the model (8)-(9) with Kalman covariance propagation, and a static one.

``ConstantVelocityPredictor`` filters each track with a Kalman filter on the state o = [x, y, vx, vy] of (8)
(transition A_o of (9) for each, possibly irregular, time gap; white-acceleration process noise), then
propagates mean and covariance over the horizon: o_{i+1} = A_o o_i, Sigma_{i+1} = A_o Sigma_i A_o^T + Q_eta.
The position block of Sigma is the prediction covariance of (14)/(20).

``StaticPredictor`` holds every obstacle at its last observed position (the "no prediction" baseline).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from riskmpc.types import FloatArray, Prediction, Track

__all__ = ["ConstantVelocityPredictor", "StaticPredictor", "cv_transition", "white_acceleration_noise"]


def cv_transition(dt: float) -> FloatArray:
    """A_o of eq. (9) for a time step dt (s): 4x4."""
    a = np.eye(4)
    a[0, 2] = a[1, 3] = dt
    return a


def white_acceleration_noise(dt: float, q: float) -> FloatArray:
    """Covariance of eta in (9) for a continuous white-acceleration model of spectral density q (m^2/s^3)."""
    b = np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]]) * q
    out = np.zeros((4, 4))
    for axis in (0, 1):
        idx = np.array([axis, axis + 2])
        out[np.ix_(idx, idx)] = b
    return out


def _check_args(horizon: int, dt: float) -> None:
    if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
        raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")


class ConstantVelocityPredictor:
    """Kalman constant-velocity predictor, eq. (8)-(9); see the module docstring.

    accel_noise: spectral density q of the white-acceleration process noise (m^2/s^3);
    position_noise: std of observed positions (m); initial_speed_std: prior std of each velocity
    component (m/s), which is what a one-point track keeps; max_history: observations used per track."""

    name = "cv"

    def __init__(
        self,
        accel_noise: float = 0.5,
        position_noise: float = 0.05,
        initial_speed_std: float = 1.0,
        max_history: int = 20,
    ) -> None:
        for label, value in (
            ("accel_noise", accel_noise),
            ("position_noise", position_noise),
            ("initial_speed_std", initial_speed_std),
        ):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"ConstantVelocityPredictor.{label} must be positive and finite, got {value!r}")
        if max_history < 1:
            raise ValueError(f"ConstantVelocityPredictor.max_history must be >= 1, got {max_history!r}")
        self.accel_noise = float(accel_noise)
        self.position_noise = float(position_noise)
        self.initial_speed_std = float(initial_speed_std)
        self.max_history = int(max_history)

    def filter(self, track: Track) -> tuple[FloatArray, FloatArray, float]:
        """Kalman-filtered state [x, y, vx, vy] and 4x4 covariance at the track's last time stamp."""
        times = track.times[-self.max_history :]
        pos = track.positions[-self.max_history :]
        r = self.position_noise**2
        m = np.array([pos[0, 0], pos[0, 1], 0.0, 0.0])
        p = np.diag([r, r, self.initial_speed_std**2, self.initial_speed_std**2])
        h = np.zeros((2, 4))
        h[0, 0] = h[1, 1] = 1.0
        r_mat = np.eye(2) * r
        for k in range(1, times.size):
            gap = float(times[k] - times[k - 1])
            a = cv_transition(gap)
            m = a @ m
            p = a @ p @ a.T + white_acceleration_noise(gap, self.accel_noise)
            s = h @ p @ h.T + r_mat
            gain = np.linalg.solve(s, h @ p).T
            m = m + gain @ (pos[k] - h @ m)
            # Joseph form keeps P symmetric positive definite
            i_kh = np.eye(4) - gain @ h
            p = i_kh @ p @ i_kh.T + gain @ r_mat @ gain.T
        return m, 0.5 * (p + p.T), float(times[-1])

    def predict(self, tracks: Sequence[Track], horizon: int, dt: float, now: float | None = None) -> Prediction:
        _check_args(horizon, dt)
        j = len(tracks)
        mean = np.empty((j, horizon, 2))
        cov = np.empty((j, horizon, 2, 2))
        a = cv_transition(dt)
        q = white_acceleration_noise(dt, self.accel_noise)
        for row, track in enumerate(tracks):
            m, p, t_last = self.filter(track)
            gap = 0.0 if now is None else float(now) - t_last
            if gap > 0:  # stale track: extrapolate to the current time first
                a_gap = cv_transition(gap)
                m = a_gap @ m
                p = a_gap @ p @ a_gap.T + white_acceleration_noise(gap, self.accel_noise)
            for i in range(horizon):
                m = a @ m
                p = a @ p @ a.T + q
                mean[row, i] = m[:2]
                cov[row, i] = 0.5 * (p[:2, :2] + p[:2, :2].T)
        return Prediction(
            mean=mean,
            cov=cov,
            ids=tuple(t.id for t in tracks),
            radii=np.array([t.radius for t in tracks], dtype=float),
            dt=dt,
            sources=(self.name,) * j,
        )


class StaticPredictor:
    """No prediction: every obstacle stays at its last observed position, with the constant covariance
    position_noise^2 * I (the baseline "MPC without prediction")."""

    name = "none"

    def __init__(self, position_noise: float = 0.05) -> None:
        if not (np.isfinite(position_noise) and position_noise > 0):
            raise ValueError(f"StaticPredictor.position_noise must be positive and finite, got {position_noise!r}")
        self.position_noise = float(position_noise)

    def predict(self, tracks: Sequence[Track], horizon: int, dt: float, now: float | None = None) -> Prediction:
        _check_args(horizon, dt)
        j = len(tracks)
        mean = np.repeat(
            np.array([t.last_position for t in tracks], dtype=float).reshape(j, 1, 2), horizon, axis=1
        )
        cov = np.broadcast_to(np.eye(2) * self.position_noise**2, (j, horizon, 2, 2)).copy()
        return Prediction(
            mean=mean,
            cov=cov,
            ids=tuple(t.id for t in tracks),
            radii=np.array([t.radius for t in tracks], dtype=float),
            dt=dt,
            sources=(self.name,) * j,
        )
