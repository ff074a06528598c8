"""Moving obstacles: eq. (8)-(9), the non-linear behaviours and the reflecting border."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from riskmpc.world.obstacles import (
    MovingObstacles,
    constant_velocity_step,
    sample_trajectories,
    transition_matrix,
)
from riskmpc.world.spec import ConstantVelocityMover, OrbitMover, WaypointMover

DT = 0.1


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


# ---------------------------------------------------------------------- eq. (9)
def test_transition_matrix_is_A_o() -> None:
    a = transition_matrix(0.25)
    expected = np.array([[1, 0, 0.25, 0], [0, 1, 0, 0.25], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
    np.testing.assert_array_equal(a, expected)


def test_constant_velocity_step_equals_A_o_times_o_without_noise() -> None:
    states = rng(1).normal(size=(7, 3, 4))
    out = constant_velocity_step(states, 0.15)
    np.testing.assert_allclose(out, states @ transition_matrix(0.15).T, rtol=0, atol=1e-15)
    assert out.shape == states.shape


def test_constant_velocity_step_adds_noise() -> None:
    o = np.array([1.0, 2.0, 0.5, -0.5])
    eta = np.array([0.0, 0.0, 0.1, 0.2])
    np.testing.assert_allclose(constant_velocity_step(o, 0.2, eta), [1.1, 1.9, 0.6, -0.3])


@pytest.mark.parametrize(
    ("state", "dt", "noise", "match"),
    [
        (np.zeros(3), 0.1, None, "state"),
        (np.zeros(4), 0.0, None, "dt"),
        (np.zeros(4), float("nan"), None, "dt"),
        (np.zeros((2, 4)), 0.1, np.zeros((3, 4)), "noise"),
        (np.zeros(4), 0.1, np.zeros(3), "noise"),
        (np.array([0.0, np.nan, 0.0, 0.0]), 0.1, None, "state"),
    ],
)
def test_constant_velocity_step_rejects_bad_input(state, dt, noise, match) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match=match):
        constant_velocity_step(state, dt, noise)


def test_cv_mover_follows_eq_9_with_the_same_noise_draws() -> None:
    spec = ConstantVelocityMover(start=(10.0, 10.0), velocity=(0.5, -0.3), noise_std=0.2)
    obs = MovingObstacles([spec], (20.0, 20.0), "reflect", DT, rng(7))
    ref = rng(7)
    o = np.array([10.0, 10.0, 0.5, -0.3])
    for _ in range(20):
        eta = ref.standard_normal((1, 2))[0] * 0.2
        o = transition_matrix(DT) @ o + np.array([0.0, 0.0, *eta])
        obs.step()
        np.testing.assert_allclose(obs.states[0], o, atol=1e-12)
    assert obs.time == pytest.approx(20 * DT)


def test_cv_reflects_off_the_wall() -> None:
    spec = ConstantVelocityMover(start=(1.0, 5.0), velocity=(-1.0, 0.0), radius=0.3)
    obs = MovingObstacles([spec], (20.0, 20.0), "reflect", DT, rng())
    for _ in range(10):
        obs.step()
    # unconstrained x = 0.0, mirrored about x = r = 0.3 -> 0.6, v_x flipped
    np.testing.assert_allclose(obs.positions[0], [0.6, 5.0], atol=1e-12)
    np.testing.assert_allclose(obs.velocities[0], [1.0, 0.0])


def test_border_none_lets_obstacles_leave() -> None:
    spec = ConstantVelocityMover(start=(1.0, 5.0), velocity=(-1.0, 0.0))
    obs = MovingObstacles([spec], (20.0, 20.0), "none", DT, rng())
    for _ in range(20):
        obs.step()
    assert obs.positions[0, 0] == pytest.approx(-1.0)


# ---------------------------------------------------------------------- non-linear behaviours
def test_waypoints_speed_and_bounded_turn_rate() -> None:
    spec = WaypointMover(
        start=(5.0, 5.0), waypoints=[(15.0, 5.0), (15.0, 15.0), (5.0, 15.0)], speed=1.0, max_turn_rate=0.8
    )
    obs = MovingObstacles([spec], (20.0, 20.0), "reflect", DT, rng())
    headings, visited = [], set()
    for _ in range(600):
        obs.step()
        v = obs.velocities[0]
        assert np.hypot(*v) == pytest.approx(1.0)
        headings.append(math.atan2(v[1], v[0]))
        visited.add(int(obs._wp_index[0]))
    turns = np.abs(np.angle(np.exp(1j * np.diff(headings))))
    assert turns.max() <= 0.8 * DT + 1e-9
    assert visited == {0, 1, 2}  # looped through every waypoint


def test_waypoints_stop_at_the_last() -> None:
    spec = WaypointMover(start=(2.0, 2.0), waypoints=[(6.0, 2.0)], speed=1.0, loop=False)
    obs = MovingObstacles([spec], (20.0, 20.0), "reflect", DT, rng())
    for _ in range(100):
        obs.step()
    np.testing.assert_array_equal(obs.velocities[0], [0.0, 0.0])
    assert np.hypot(*(obs.positions[0] - [6.0, 2.0])) <= 1.05 * 1.0 / spec.max_turn_rate
    p = obs.positions
    obs.step()
    np.testing.assert_array_equal(obs.positions, p)


def test_sinusoid_weaves_around_its_line() -> None:
    spec = {
        "kind": "sinusoid",
        "start": (2.0, 10.0),
        "velocity": (1.0, 0.0),
        "amplitude": 1.5,
        "period": 4.0,
        "phase": 0.3,
    }
    traj = sample_trajectories([spec], (100.0, 100.0), "none", DT, 80, rng())
    t = np.arange(81) * DT
    lateral = 1.5 * (np.sin(2 * np.pi * t / 4.0 + 0.3) - np.sin(0.3))
    np.testing.assert_allclose(traj[:, 0, 0], 2.0 + t, atol=1e-12)
    np.testing.assert_allclose(traj[:, 0, 1], 10.0 + lateral, atol=1e-12)  # left normal of +x is +y


def test_stop_and_go_cycle() -> None:
    spec = {"kind": "stop_and_go", "start": (5.0, 5.0), "velocity": (1.0, 0.0), "go_time": 1.0, "stop_time": 1.0}
    traj = sample_trajectories([spec], (20.0, 20.0), "reflect", DT, 30, rng())
    np.testing.assert_allclose(traj[[0, 5, 10, 15, 20, 30], 0, 0], [5.0, 5.5, 6.0, 6.0, 6.0, 7.0], atol=1e-9)
    # with phase = 1.5 s it starts half-way through its stop
    spec["phase"] = 1.5
    traj = sample_trajectories([spec], (20.0, 20.0), "reflect", DT, 10, rng())
    np.testing.assert_allclose(traj[[5, 10], 0, 0], [5.0, 5.5], atol=1e-9)


def test_orbit_keeps_its_radius() -> None:
    spec = OrbitMover(start=(13.0, 10.0), center=(10.0, 10.0), angular_speed=0.5)
    obs = MovingObstacles([spec], (20.0, 20.0), "reflect", DT, rng())
    for k in range(1, 50):
        obs.step()
        d = obs.positions[0] - [10.0, 10.0]
        assert np.hypot(*d) == pytest.approx(3.0)
        assert math.atan2(d[1], d[0]) == pytest.approx(math.remainder(0.5 * k * DT, 2 * math.pi))
        assert np.hypot(*obs.velocities[0]) == pytest.approx(1.5)


# ---------------------------------------------------------------------- properties
def _spec(kind: str, x: float, y: float, a: float, b: float, noise: float, radius: float) -> dict:
    base = {"start": (x, y), "radius": radius, "noise_std": noise}
    if kind == "constant_velocity":
        return {"kind": kind, "velocity": (a, b), **base}
    if kind == "waypoints":
        return {"kind": kind, "waypoints": [(x + 5 * a, y + 5 * b), (y, x), (-1.0, 30.0)], **base}
    if kind == "sinusoid":
        return {"kind": kind, "velocity": (a, b), "amplitude": 2.0, "period": 3.0, **base}
    if kind == "stop_and_go":
        return {"kind": kind, "velocity": (a, b), "go_time": 1.0, "stop_time": 0.5, **base}
    return {"kind": kind, "center": (x + a, y + b), "angular_speed": 1.5, **base}


kinds = st.sampled_from(["constant_velocity", "waypoints", "sinusoid", "stop_and_go", "orbit"])
mover = st.builds(
    _spec,
    kinds,
    st.floats(0.0, 8.0),
    st.floats(0.0, 6.0),
    st.floats(-3.0, 3.0),
    st.floats(-3.0, 3.0),
    st.floats(0.0, 0.5),
    st.floats(0.05, 1.0),
)


@settings(max_examples=40, deadline=None)
@given(specs=st.lists(mover, min_size=1, max_size=5), seed=st.integers(0, 2**31 - 1))
def test_reflect_keeps_every_obstacle_inside(specs: list[dict], seed: int) -> None:
    size = (8.0, 6.0)
    traj = sample_trajectories(specs, size, "reflect", 0.2, 120, rng(seed))
    r = np.array([s["radius"] for s in specs])
    assert np.all(np.isfinite(traj))
    assert np.all(traj >= r[None, :, None])
    assert np.all(traj[..., 0] <= size[0] - r[None, :])
    assert np.all(traj[..., 1] <= size[1] - r[None, :])


def test_reset_and_seed_reproduce() -> None:
    specs = [
        _spec(k, 3.0, 4.0, 0.7, -0.4, 0.2, 0.3)
        for k in ("constant_velocity", "waypoints", "sinusoid", "stop_and_go", "orbit")
    ]
    a = sample_trajectories(specs, (10.0, 10.0), "reflect", DT, 50, rng(3))
    b = sample_trajectories(specs, (10.0, 10.0), "reflect", DT, 50, rng(3))
    assert a.shape == (51, 5, 2)
    np.testing.assert_array_equal(a, b)
    obs = MovingObstacles(specs, (10.0, 10.0), "reflect", DT, rng(3))
    for _ in range(10):
        obs.step()
    obs.reset(rng(3))
    assert obs.time == 0.0
    np.testing.assert_array_equal(obs.positions, a[0])
    obs.step()
    np.testing.assert_array_equal(obs.positions, a[1])
    assert obs.radii.shape == (5,) and obs.velocities.shape == (5, 2)


def test_empty_world() -> None:
    obs = MovingObstacles([], (10.0, 10.0), "reflect", DT, rng())
    obs.step()
    assert obs.positions.shape == (0, 2)
    assert sample_trajectories([], (10.0, 10.0), "none", DT, 4, rng()).shape == (5, 0, 2)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"border": "wrap"}, "border"),
        ({"world_size": (10.0, -1.0)}, "world_size"),
        ({"dt": 0.0}, "dt"),
        ({"rng": 3}, "rng"),
        ({"specs": [{"kind": "constant_velocity", "start": (1.0, 1.0)}]}, r"specs\[0\].*velocity"),
        ({"specs": [{"kind": "teleport", "start": (1.0, 1.0)}]}, r"specs\[0\]"),
        ({"specs": [{"kind": "orbit", "start": (1.0, 1.0), "center": (2, 2), "radius": 6.0}]}, "radius"),
    ],
)
def test_moving_obstacles_reject_bad_input(kwargs: dict, match: str) -> None:
    args = {"specs": [], "world_size": (10.0, 10.0), "border": "reflect", "dt": DT, "rng": rng()}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        MovingObstacles(**args)


def test_sample_trajectories_rejects_bad_steps() -> None:
    with pytest.raises(ValueError, match="steps"):
        sample_trajectories([], (10.0, 10.0), "none", DT, -1, rng())
