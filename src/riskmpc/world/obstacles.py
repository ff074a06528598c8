"""Simulated moving obstacles: the constant-velocity model (8)-(9) and non-linear behaviours.

State of obstacle j (eq. (8)): o_k = [x, y, v_x, v_y] in m and m/s, world frame. Every behaviour of
``riskmpc.world.spec`` is simulated here, vectorised over the obstacles of one kind:

* ``constant_velocity`` -- exactly eq. (9): o_{k+1} = A_o o_k + eta_k with
  eta_k ~ N(0, diag(0, 0, noise_std^2, noise_std^2)) (the perturbation acts on the velocity).
* ``waypoints`` -- constant ``speed``, heading turned toward the current waypoint by at most
  ``max_turn_rate * dt`` per step; at the last waypoint it loops back to the first or stops.
* ``sinusoid`` -- weaves around the straight line through ``start`` of mean ``velocity``; the lateral
  offset (along the left normal of ``velocity``) is amplitude * sin(2 pi t / period + phase), shifted so
  that the obstacle is at ``start`` at t = 0.
* ``stop_and_go`` -- moves at ``velocity`` for ``go_time`` s, stands for ``stop_time`` s; ``phase`` s
  into that cycle at t = 0.
* ``orbit`` -- circles ``center`` at ``angular_speed`` rad/s; radius = |start - center|.

For the last three (path-following) behaviours ``noise_std`` is the std of a velocity perturbation
eta_k ~ N(0, noise_std^2 I) (m/s) whose integral (a random walk of the position, step eta_k * dt) is added
to the path; for ``waypoints`` eta_k is added to the velocity of each step (the heading controller
corrects the drift). A standing ``stop_and_go`` obstacle (or a stopped ``waypoints`` one) is not perturbed.

Border ``"reflect"``: every obstacle stays in [r, L_x - r] x [r, L_y - r] (r its radius). A position that
would leave the band is mirrored back into it and the matching velocity component flips sign; a
path-following obstacle has its whole path mirrored (the position is the triangle-wave fold of the
unconstrained path into the band), a waypoint follower has its heading mirrored and its waypoints
clamped into the band. Border ``"none"``: no constraint.

The random stream is deterministic: each ``step`` draws exactly one ``(J, 2)`` standard-normal array.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
from pydantic import TypeAdapter

from riskmpc import checks
from riskmpc.types import FloatArray, wrap_angle
from riskmpc.world.source import PointObstacles, step_positions
from riskmpc.world.spec import (
    ConstantVelocityMover,
    MovingObstacle,
    OrbitMover,
    SinusoidMover,
    StopAndGoMover,
    WaypointMover,
    validate_specs,
)

__all__ = [
    "MovingObstacles",
    "constant_velocity_step",
    "sample_trajectories",
    "transition_matrix",
]

Border = Literal["reflect", "none"]
_SPEC_ADAPTER: TypeAdapter[Any] = TypeAdapter(MovingObstacle)
_KINDS = ("constant_velocity", "waypoints", "sinusoid", "stop_and_go", "orbit")


def transition_matrix(dt: float) -> FloatArray:
    """The state transition matrix A_o of eq. (9) for the state [x, y, v_x, v_y] and time step ``dt`` (s)."""
    dt = checks.positive("dt", dt)
    a = np.eye(4)
    a[0, 2] = dt
    a[1, 3] = dt
    return a


def constant_velocity_step(state: Any, dt: float, noise: Any | None = None) -> FloatArray:
    """One step of eq. (9): o_{k+1} = A_o o_k + eta_k, batched over leading dimensions.

    ``state``: (..., 4) array [x, y, v_x, v_y] (m, m/s). ``dt``: time step (s). ``noise``: eta_k, an array
    broadcastable to ``state`` ((..., 4); usually zero in the position components) or ``None`` for no
    perturbation. Returns the (..., 4) next state."""
    o = checks.finite_array("state", state)
    if o.ndim < 1 or o.shape[-1] != 4:
        raise ValueError(f"state must have shape (..., 4), got shape {o.shape}")
    dt = checks.positive("dt", dt)
    out = o.copy()
    out[..., 0] = o[..., 0] + dt * o[..., 2]
    out[..., 1] = o[..., 1] + dt * o[..., 3]
    if noise is not None:
        eta = checks.finite_array("noise", noise)
        if eta.ndim < 1 or eta.shape[-1] != 4:
            raise ValueError(f"noise must have shape (..., 4), got shape {eta.shape}")
        try:
            out = out + eta
        except ValueError:
            raise ValueError(f"noise of shape {eta.shape} does not broadcast to state of shape {o.shape}") from None
        if out.shape != o.shape:
            raise ValueError(f"noise of shape {eta.shape} does not broadcast to state of shape {o.shape}")
    return out


class MovingObstacles(PointObstacles):
    """All moving obstacles of a world, advanced together by ``step()``.

    ``specs``: moving-obstacle specs of ``riskmpc.world.spec`` (or dicts validating as such), J of them.
    ``world_size``: (L_x, L_y) in m, the world is [0, L_x] x [0, L_y]. ``border``: "reflect" or "none".
    ``dt``: time step (s). ``rng``: the only source of randomness."""

    def __init__(
        self,
        specs: Sequence[MovingObstacle | Mapping[str, Any]],
        world_size: tuple[float, float],
        border: Border,
        dt: float,
        rng: np.random.Generator,
    ) -> None:
        self._specs = _validate_specs(specs)
        lx, ly = _world_size(world_size)
        self._size = (lx, ly)
        if border not in ("reflect", "none"):
            raise ValueError(f"border must be 'reflect' or 'none', got {border!r}")
        self._border: Border = border
        self._dt = checks.positive("dt", dt)
        checks.check_rng(rng)
        specs_ = self._specs
        j = len(specs_)
        self._radii = np.array([s.radius for s in specs_], dtype=float).reshape(j)
        if border == "reflect":
            for i, s in enumerate(specs_):
                if 2.0 * s.radius >= min(lx, ly):
                    raise ValueError(
                        f"specs[{i}].radius ({s.radius}) is too large for the world {lx} x {ly} under"
                        " border='reflect': the diameter must be below the world's smaller side"
                    )
        self._lo = np.repeat(self._radii[:, None], 2, axis=1)
        self._hi = np.array([lx, ly])[None, :] - self._lo
        self._kind = np.array([_KINDS.index(s.kind) for s in specs_], dtype=int).reshape(j)
        self._noise_std = np.array([s.noise_std for s in specs_], dtype=float).reshape(j)
        self._start = np.array([s.start for s in specs_], dtype=float).reshape(j, 2)
        self._idx = {k: np.flatnonzero(self._kind == n) for n, k in enumerate(_KINDS)}
        self._init_params()
        self.reset(rng)

    # ------------------------------------------------------------------ parameters
    def _init_params(self) -> None:
        j = len(self._specs)
        zeros2 = np.zeros((j, 2))
        self._velocity = zeros2.copy()  # cv / sinusoid / stop_and_go nominal velocity
        # waypoints
        wp = [s for s in self._specs if isinstance(s, WaypointMover)]
        wmax = max((len(s.waypoints) for s in wp), default=1)
        self._wps = np.zeros((j, wmax, 2))
        self._n_wps = np.ones(j, dtype=int)
        self._speed = np.zeros(j)
        self._turn = np.zeros(j)
        self._loop = np.zeros(j, dtype=bool)
        # sinusoid
        self._normal = zeros2.copy()
        self._amplitude = np.zeros(j)
        self._omega_s = np.zeros(j)
        self._phase_s = np.zeros(j)
        # stop and go
        self._go = np.ones(j)
        self._cycle = np.ones(j)
        self._phase_g = np.zeros(j)
        # orbit
        self._center = zeros2.copy()
        self._orbit_r = np.zeros(j)
        self._theta0 = np.zeros(j)
        self._omega_o = np.zeros(j)
        for i, s in enumerate(self._specs):
            if isinstance(s, ConstantVelocityMover | SinusoidMover | StopAndGoMover):
                self._velocity[i] = s.velocity
            if isinstance(s, WaypointMover):
                pts = np.array(s.waypoints, dtype=float)
                if self._border == "reflect":
                    pts = np.clip(pts, self._lo[i], self._hi[i])
                self._wps[i, : len(pts)] = pts
                self._n_wps[i] = len(pts)
                self._speed[i] = s.speed
                self._turn[i] = s.max_turn_rate
                self._loop[i] = s.loop
            elif isinstance(s, SinusoidMover):
                v = np.array(s.velocity, dtype=float)
                speed = float(np.hypot(*v))
                self._normal[i] = (-v[1] / speed, v[0] / speed) if speed > 0 else (0.0, 1.0)
                self._amplitude[i] = s.amplitude
                self._omega_s[i] = 2.0 * math.pi / s.period
                self._phase_s[i] = s.phase
            elif isinstance(s, StopAndGoMover):
                self._go[i] = s.go_time
                self._cycle[i] = s.go_time + s.stop_time
                self._phase_g[i] = s.phase
            elif isinstance(s, OrbitMover):
                c = np.array(s.center, dtype=float)
                d = self._start[i] - c
                self._center[i] = c
                self._orbit_r[i] = float(np.hypot(*d))
                self._theta0[i] = math.atan2(d[1], d[0])
                self._omega_o[i] = s.angular_speed
        # arrival tolerance of a waypoint follower: at least its turning radius v / w_max (so that a
        # waypoint inside the turning circle is still reached) and one step of travel.
        self._arrive = np.maximum(self._speed / np.maximum(self._turn, 1e-12), self._speed * self._dt) * 1.05

    # ------------------------------------------------------------------ public API
    @property
    def specs(self) -> tuple[MovingObstacle, ...]:
        return self._specs

    @property
    def kinds(self) -> tuple[str, ...]:
        return tuple(s.kind for s in self._specs)

    @property
    def ids(self) -> tuple[int, ...]:
        """Obstacle ids: the index of each spec."""
        return tuple(range(len(self._specs)))

    @property
    def num_obstacles(self) -> int:
        return len(self._specs)

    @property
    def border(self) -> Border:
        return self._border

    @property
    def world_size(self) -> tuple[float, float]:
        return self._size

    @property
    def states(self) -> FloatArray:
        """(J, 4) current states o_k = [x, y, v_x, v_y] of eq. (8)."""
        return np.concatenate([self._pos, self._vel], axis=1)

    @property
    def step_count(self) -> int:
        return self._k

    def reset(self, rng: np.random.Generator) -> None:
        """Return every obstacle to its start (t = 0) and use ``rng`` from now on."""
        checks.check_rng(rng)
        self._rng = rng
        self._k = 0
        j = len(self._specs)
        self._walk = np.zeros((j, 2))  # random walk of the path-following behaviours (unconstrained frame)
        self._wp_index = np.zeros(j, dtype=int)
        self._stopped = np.zeros(j, dtype=bool)
        self._pos = np.zeros((j, 2))
        self._vel = np.zeros((j, 2))
        self._heading = np.zeros(j)
        start, sign = self._fold(self._start)
        # constant velocity
        i = self._idx["constant_velocity"]
        self._pos[i] = start[i]
        self._vel[i] = self._velocity[i] * sign[i]
        # waypoints: head for the first waypoint
        i = self._idx["waypoints"]
        self._pos[i] = start[i]
        d = self._wps[i, 0] - start[i]
        self._heading[i] = np.arctan2(d[:, 1], d[:, 0])
        self._vel[i] = self._speed[i, None] * np.stack([np.cos(self._heading[i]), np.sin(self._heading[i])], 1)
        # path followers
        self._update_paths(np.zeros((j, 2)), np.ones(j))

    def step(self) -> None:
        """Advance every obstacle by ``dt``."""
        j = len(self._specs)
        eta = self._rng.standard_normal((j, 2)) * self._noise_std[:, None]
        self._k += 1
        self._step_cv(eta)
        self._step_waypoints(eta)
        self._step_paths(eta)

    # ------------------------------------------------------------------ behaviours
    def _fold(self, points: FloatArray, rows: np.ndarray | None = None) -> tuple[FloatArray, FloatArray]:
        """Triangle-wave fold of points (one row per obstacle ``rows``, default all) into [lo, hi] under
        border='reflect', and the sign (+-1) each axis takes (an odd number of reflections flips it)."""
        if self._border == "none":
            return points.copy(), np.ones_like(points)
        lo = self._lo if rows is None else self._lo[rows]
        hi = self._hi if rows is None else self._hi[rows]
        width = hi - lo
        u = np.mod(points - lo, 2.0 * width)
        inside = u <= width
        folded = np.clip(lo + np.where(inside, u, 2.0 * width - u), lo, hi)
        return folded, np.where(inside, 1.0, -1.0)

    def _step_cv(self, eta: FloatArray) -> None:
        i = self._idx["constant_velocity"]
        if i.size == 0:
            return
        noise = np.zeros((i.size, 4))
        noise[:, 2:] = eta[i]
        state = constant_velocity_step(np.concatenate([self._pos[i], self._vel[i]], 1), self._dt, noise)
        pos, sign = self._fold(state[:, :2], i)
        self._pos[i] = pos
        self._vel[i] = state[:, 2:] * sign

    def _step_waypoints(self, eta: FloatArray) -> None:
        rows = self._idx["waypoints"]
        i = rows[~self._stopped[rows]]
        if i.size:
            idx = self._wp_index[i]
            dist = np.hypot(*(self._wps[i, idx] - self._pos[i]).T)
            arrived = dist <= self._arrive[i]
            stop_now = arrived & (idx == self._n_wps[i] - 1) & ~self._loop[i]
            self._wp_index[i] = np.where(arrived & ~stop_now, (idx + 1) % self._n_wps[i], idx)
            self._stopped[i[stop_now]] = True
        self._vel[rows[self._stopped[rows]]] = 0.0
        move = rows[~self._stopped[rows]]
        if move.size == 0:
            return
        d = self._wps[move, self._wp_index[move]] - self._pos[move]
        desired = np.arctan2(d[:, 1], d[:, 0])
        max_turn = self._turn[move] * self._dt
        turn = np.clip(np.asarray(wrap_angle(desired - self._heading[move])).reshape(-1), -max_turn, max_turn)
        heading = np.asarray(wrap_angle(self._heading[move] + turn), dtype=float).reshape(-1)
        vel = self._speed[move, None] * np.stack([np.cos(heading), np.sin(heading)], 1) + eta[move]
        pos, sign = self._fold(self._pos[move] + vel * self._dt, move)
        # a reflection mirrors the heading: x -> pi - psi, y -> -psi
        self._heading[move] = np.arctan2(sign[:, 1] * np.sin(heading), sign[:, 0] * np.cos(heading))
        self._pos[move] = pos
        self._vel[move] = vel * sign

    def _step_paths(self, eta: FloatArray) -> None:
        j = len(self._specs)
        if j == 0:
            return
        # fraction of the step a stop-and-go obstacle spent moving (1 for the other kinds)
        frac = np.ones(j)
        i = self._idx["stop_and_go"]
        if i.size:
            t1 = self.time
            t0 = t1 - self._dt
            frac[i] = (self._go_integral(t1, i) - self._go_integral(t0, i)) / self._dt
        self._walk += eta * self._dt * frac[:, None]
        self._update_paths(eta, frac)

    def _go_integral(self, t: float, i: np.ndarray) -> FloatArray:
        """G(t): total time spent moving up to t (from the start of the cycle that contains -phase)."""
        tau = t + self._phase_g[i]
        n = np.floor(tau / self._cycle[i])
        return n * self._go[i] + np.minimum(tau - n * self._cycle[i], self._go[i])

    def _update_paths(self, eta: FloatArray, frac: FloatArray) -> None:
        t = self.time
        j = len(self._specs)
        q = np.zeros((j, 2))
        qdot = np.zeros((j, 2))
        rows = []
        i = self._idx["sinusoid"]
        if i.size:
            arg = self._omega_s[i] * t + self._phase_s[i]
            off = self._amplitude[i] * (np.sin(arg) - np.sin(self._phase_s[i]))
            doff = self._amplitude[i] * self._omega_s[i] * np.cos(arg)
            q[i] = self._start[i] + self._velocity[i] * t + self._normal[i] * off[:, None]
            qdot[i] = self._velocity[i] + self._normal[i] * doff[:, None]
            rows.append(i)
        i = self._idx["stop_and_go"]
        if i.size:
            moved = self._go_integral(t, i) - self._go_integral(0.0, i)
            q[i] = self._start[i] + self._velocity[i] * moved[:, None]
            going = np.mod(t + self._phase_g[i], self._cycle[i]) < self._go[i]
            qdot[i] = self._velocity[i] * going[:, None]
            rows.append(i)
        i = self._idx["orbit"]
        if i.size:
            theta = self._theta0[i] + self._omega_o[i] * t
            r = self._orbit_r[i, None]
            q[i] = self._center[i] + r * np.stack([np.cos(theta), np.sin(theta)], 1)
            qdot[i] = r * self._omega_o[i, None] * np.stack([-np.sin(theta), np.cos(theta)], 1)
            rows.append(i)
        if not rows:
            return
        r_all = np.concatenate(rows)
        q[r_all] += self._walk[r_all]
        qdot[r_all] += eta[r_all] * frac[r_all, None]
        pos, sign = self._fold(q[r_all], r_all)
        self._pos[r_all] = pos
        self._vel[r_all] = qdot[r_all] * sign


def sample_trajectories(
    specs: Sequence[MovingObstacle | Mapping[str, Any]],
    world_size: tuple[float, float],
    border: Border,
    dt: float,
    steps: int,
    rng: np.random.Generator,
) -> FloatArray:
    """Simulate ``steps`` steps of the obstacles ``specs`` and return their positions, shape
    (steps + 1, J, 2) in m; row 0 is t = 0, row k is t = k * dt. For making training trajectories."""
    if isinstance(steps, bool) or not isinstance(steps, int | np.integer) or steps < 0:
        raise ValueError(f"steps must be a non-negative integer, got {steps!r}")
    return step_positions(MovingObstacles(specs, world_size, border, dt, rng), int(steps))


# ---------------------------------------------------------------------- validation helpers
def _validate_specs(specs: Any) -> tuple[MovingObstacle, ...]:
    if isinstance(specs, str | bytes | Mapping) or not isinstance(specs, Sequence | tuple | list):
        raise ValueError(f"specs must be a sequence of moving-obstacle specs, got {type(specs).__name__}")
    return tuple(validate_specs(_SPEC_ADAPTER, specs, "moving obstacle"))


def _world_size(size: Any) -> tuple[float, float]:
    try:
        lx, ly = (float(v) for v in size)
    except (TypeError, ValueError):
        raise ValueError(f"world_size must be a pair (L_x, L_y) of positive numbers, got {size!r}") from None
    if not (math.isfinite(lx) and math.isfinite(ly) and lx > 0 and ly > 0):
        raise ValueError(f"world_size must be a pair (L_x, L_y) of positive finite numbers, got {size!r}")
    return lx, ly
