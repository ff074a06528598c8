"""Robot motion model: the unicycle with first-order actuator lag, eq. (4), and the reference error (5)-(7).

All functions are pure and batched over leading dimensions: a state array has shape (..., 5) holding
[X, Y, psi, v, w] (m, m, rad, m/s, rad/s), a control array (..., 2) holding [v_cmd, w_cmd].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from riskmpc.types import FloatArray, wrap_angle

__all__ = ["UnicycleParams", "reduced_error", "rollout", "step"]


@dataclass(frozen=True)
class UnicycleParams:
    """Time constants of the linear and angular velocity channels of (4), s."""

    tau_v: float
    tau_w: float

    def __post_init__(self) -> None:
        for name in ("tau_v", "tau_w"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"UnicycleParams.{name} must be a positive finite number, got {value!r}")


def step(
    state: FloatArray,
    control: FloatArray,
    dt: float,
    params: UnicycleParams,
    disturbance: FloatArray | None = None,
) -> FloatArray:
    """One step of eq. (4): x_{k+1} = f(x_k, u_k) + w_k.

    state (..., 5), control (..., 2) broadcastable; ``disturbance`` (..., 2) is [w^(v), w^(w)] added
    to the velocity channels (None = noise-free, the model used inside the MPC, eq. (31)).
    Returns the next state (..., 5). The heading is not wrapped (it stays continuous along a rollout)."""
    x = np.asarray(state, dtype=float)
    u = np.asarray(control, dtype=float)
    X, Y, psi, v, w = (x[..., i] for i in range(5))
    v_cmd, w_cmd = u[..., 0], u[..., 1]
    nxt = np.empty(np.broadcast_shapes(x.shape, u.shape[:-1] + (5,)))
    nxt[..., 0] = X + dt * v * np.cos(psi)
    nxt[..., 1] = Y + dt * v * np.sin(psi)
    nxt[..., 2] = psi + dt * w
    nxt[..., 3] = v + dt * (-v / params.tau_v + v_cmd / params.tau_v)
    nxt[..., 4] = w + dt * (-w / params.tau_w + w_cmd / params.tau_w)
    if disturbance is not None:
        d = np.asarray(disturbance, dtype=float)
        nxt[..., 3] += d[..., 0]
        nxt[..., 4] += d[..., 1]
    return nxt


def rollout(state: FloatArray, controls: FloatArray, dt: float, params: UnicycleParams) -> FloatArray:
    """Predicted states x_{k+i|k}, i = 0..N, of eq. (31) under controls (..., N, 2); returns (..., N+1, 5)."""
    u = np.asarray(controls, dtype=float)
    x0 = np.asarray(state, dtype=float)
    n = u.shape[-2]
    out = np.empty(np.broadcast_shapes(x0.shape[:-1], u.shape[:-2]) + (n + 1, 5))
    out[..., 0, :] = x0
    for i in range(n):
        out[..., i + 1, :] = step(out[..., i, :], u[..., i, :], dt, params)
    return out


def reduced_error(state: FloatArray, goal: tuple[float, float] | FloatArray, psi_ref: float | FloatArray) -> FloatArray:
    """Reduced error (7): [X - X_ref, Y - Y_ref, wrap(psi - psi_ref)] with wrap into (-pi, pi]; shape (..., 3)."""
    x = np.asarray(state, dtype=float)
    g = np.asarray(goal, dtype=float)
    e = np.empty(x.shape[:-1] + (3,))
    e[..., 0] = x[..., 0] - g[..., 0]
    e[..., 1] = x[..., 1] - g[..., 1]
    e[..., 2] = wrap_angle(x[..., 2] - np.asarray(psi_ref, dtype=float))
    return e
