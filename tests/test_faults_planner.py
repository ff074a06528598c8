"""Fault injection into the planner (``docs/realtime.md``): solvers that raise, return NaN, return plans of the
wrong shape or never return; predictors that raise, return NaN, the wrong shape or no prediction. Each step
still returns a finite command within the limits with a status, and a WARNING on the ``riskmpc`` logger says
what happened."""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from riskmpc.config import planner_config
from riskmpc.planning.planner import Planner, PlanningError
from riskmpc.planning.solvers import SolveOutput, make_solver
from riskmpc.prediction.cv import ConstantVelocityPredictor
from riskmpc.types import Observation, PlanStatus, Prediction, RobotState, Track

CFG = planner_config(prediction_horizon=8, solver={"type": "lattice", "samples": 16, "iterations": 1,
                                                   "hang_ms": 50.0})


def _obs(t: float = 0.0) -> Observation:
    track = Track(id=7, times=np.array([t - 0.3, t - 0.15, t]),
                  positions=np.array([[3.0, 1.0], [3.0, 1.1], [3.0, 1.2]]), radius=0.3)
    return Observation(time=t, robot=RobotState(x=1.0, y=1.0, heading=0.2, v=0.8, w=0.5), goal=(6.0, 1.0),
                       tracks=[track])


def _assert_safe(r, cfg=CFG) -> None:
    """A finite command within the limits (28), finite plans, a status."""
    assert isinstance(r.status, PlanStatus)
    assert math.isfinite(r.control.v) and math.isfinite(r.control.w)
    assert cfg.v_min <= r.control.v <= cfg.v_max
    assert abs(r.control.w) <= cfg.w_max
    assert np.all(np.isfinite(r.states)) and np.all(np.isfinite(r.controls))


def _warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name.startswith("riskmpc") and r.levelno == logging.WARNING]


class FaultySolver:
    """The crowd solver, with a fault on the calls ``on`` (call numbers from 1; None: every call): "raise",
    "nan", "shape", "none" (returns None) or "forever" (loops until ``release`` is set)."""

    name = "faulty"

    def __init__(self, fault: str, on: set[int] | None = None) -> None:
        self.inner = make_solver(CFG)
        self.cfg = CFG
        self.fault, self.on = fault, on
        self.calls = 0
        self.release = threading.Event()

    def restart(self) -> None:
        self.inner.restart()

    def wait_until_compiled(self, timeout=None, fastest=True) -> bool:
        return False

    variant = None
    codegen_error = None

    def solve(self, data, guess, deadline=None):
        self.calls += 1
        if self.on is not None and self.calls not in self.on:
            return self.inner.solve(data, guess, deadline=deadline)
        if self.fault == "raise":
            raise RuntimeError("injected solver failure")
        if self.fault == "nan":
            out = self.inner.solve(data, guess, deadline=deadline)
            return SolveOutput(True, np.full_like(out.states, np.nan), np.full_like(out.controls, np.nan), "ok")
        if self.fault == "shape":
            out = self.inner.solve(data, guess, deadline=deadline)
            return SolveOutput(True, out.states[:3], out.controls[:2], "ok")
        if self.fault == "none":
            return None
        if self.fault == "forever":
            n = 0
            while not self.release.is_set():  # iterates forever, until the test lets it go
                n += 1
            return self.inner.solve(data, guess, deadline=deadline)
        raise AssertionError(self.fault)


@pytest.mark.parametrize("fault", ["raise", "nan", "shape", "none"])
def test_a_solver_that_fails_every_time_brakes_with_a_warning(caplog, fault):
    planner = Planner(CFG, solver=FaultySolver(fault))
    with caplog.at_level(logging.WARNING, logger="riskmpc"):
        for k in range(3):
            r = planner.plan(_obs(0.15 * k))
            _assert_safe(r)
            assert r.status is PlanStatus.FALLBACK
            assert r.control.v == 0.0  # braking
    assert len(_warnings(caplog)) == 3 and all("braking" in m for m in _warnings(caplog))


@pytest.mark.parametrize("fault", ["raise", "nan"])
def test_a_solver_that_fails_once_recovers_from_the_reset_start_with_a_warning(caplog, fault):
    solver = FaultySolver(fault, on={2})
    planner = Planner(CFG, solver=solver)
    assert planner.plan(_obs(0.0)).status.ok  # call 1
    with caplog.at_level(logging.WARNING, logger="riskmpc"):
        r = planner.plan(_obs(0.15))  # call 2 (warm) fails, call 3 (reset) succeeds
    _assert_safe(r)
    assert r.status is PlanStatus.RECOVERED
    assert [a["start"] for a in r.diagnostics["attempts"]] == ["warm", "reset"]
    assert any("recovered" in m for m in _warnings(caplog))


def test_a_solver_that_never_returns_is_abandoned_and_the_planner_brakes_until_it_returns(caplog):
    solver = FaultySolver("forever", on={2})
    planner = Planner(CFG, solver=solver)
    assert planner.plan(_obs(0.0)).status.ok
    try:
        with caplog.at_level(logging.WARNING, logger="riskmpc"):
            r = planner.plan(_obs(0.15))  # the solve never returns: abandoned after the deadline + hang_ms
            _assert_safe(r)
            assert r.status is PlanStatus.FALLBACK
            assert r.diagnostics["attempts"][0]["message"].startswith("abandoned")
            assert len(r.diagnostics["attempts"]) == 1  # no retry while the abandoned solve runs
            r = planner.plan(_obs(0.3))  # still running: this step brakes at once
            _assert_safe(r)
            assert r.status is PlanStatus.FALLBACK
            assert "still running" in r.diagnostics["attempts"][0]["message"]
        assert any("abandoned" in m for m in _warnings(caplog))
    finally:
        solver.release.set()
    # once it returned, the planner plans again
    for k in range(50):
        r = planner.plan(_obs(0.45 + 0.15 * k))
        if r.status is not PlanStatus.FALLBACK:
            break
    assert r.status.ok
    _assert_safe(r)


def test_strict_mode_raises_on_a_solver_that_never_returns():
    cfg = planner_config(prediction_horizon=8, solver={"type": "lattice", "samples": 16, "hang_ms": 20.0,
                                                       "strict": True})
    solver = FaultySolver("forever")
    solver.cfg = cfg
    try:
        with pytest.raises(PlanningError, match="did not return"):
            Planner(cfg, solver=solver).plan(_obs())
    finally:
        solver.release.set()


class FaultyPredictor:
    """Constant velocity with a fault: "raise", "nan" (a Prediction whose numbers are NaN), "rows" (one row
    fewer than the tracks), "horizon" (one step short) or "none" (returns None)."""

    name = "faulty-predictor"

    def __init__(self, fault: str) -> None:
        self.fault = fault
        self.inner = ConstantVelocityPredictor()

    def predict(self, tracks, horizon, dt, now=None):
        if self.fault == "raise":
            raise RuntimeError("injected predictor failure")
        if self.fault == "none":
            return None
        if self.fault == "horizon":
            return self.inner.predict(tracks, horizon - 1, dt, now)
        p = self.inner.predict(tracks, horizon, dt, now)
        if self.fault == "rows":
            return Prediction(mean=p.mean[1:], cov=p.cov[1:], ids=p.ids[1:], radii=p.radii[1:], dt=p.dt,
                              sources=p.sources[1:])
        if self.fault == "nan":  # what a model's NaN output would look like had it skipped the validation
            object.__setattr__(p, "mean", np.full_like(p.mean, np.nan))
            return p
        raise AssertionError(self.fault)


@pytest.mark.parametrize("fault", ["raise", "nan", "rows", "horizon", "none"])
def test_a_faulty_predictor_is_replaced_by_constant_velocity_with_a_warning(caplog, fault):
    planner = Planner(CFG, predictor=FaultyPredictor(fault))
    with caplog.at_level(logging.WARNING, logger="riskmpc"):
        r = planner.plan(_obs())
    _assert_safe(r)
    assert r.status.ok
    assert r.prediction.sources == ("cv",) and r.prediction.num_obstacles == 1
    assert r.prediction.horizon == CFG.prediction_horizon
    assert np.all(np.isfinite(r.prediction.mean))
    assert any("faulty-predictor" in m and "constant velocity" in m for m in _warnings(caplog))


def _reference_fault(mean: np.ndarray, cov: np.ndarray, radii: np.ndarray) -> str | None:
    """The number checks of ``prediction_fault`` in NumPy (its form before they were compiled)."""
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov)) and np.all(np.isfinite(radii))):
        return "returned non-finite numbers"
    a, b, c, d = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 0], cov[..., 1, 1]
    if not (np.all(a > 0) and np.all(d > 0) and np.all(a * d - b * c > 0) and np.allclose(b, c)):
        return "returned a covariance that is not symmetric positive definite"
    return None


@given(st.integers(1, 6), st.integers(1, 5), st.integers(0, 2**32 - 1),
       st.sampled_from(["none", "nan", "inf", "radius", "diag", "det", "asym", "near-asym"]))
@settings(max_examples=200, deadline=None)
def test_the_prediction_check_is_the_numpy_rule(j, n, seed, fault):
    from riskmpc.planning.perceive import prediction_fault

    rng = np.random.default_rng(seed)
    mean = rng.normal(0.0, 3.0, (j, n, 2))
    root = rng.normal(0.0, 0.5, (j, n, 2, 2))
    cov = root @ np.swapaxes(root, -1, -2) + 1e-3 * np.eye(2)
    radii = rng.uniform(0.1, 0.5, j)
    at = (int(rng.integers(j)), int(rng.integers(n)))
    if fault == "nan":
        mean[at + (int(rng.integers(2)),)] = np.nan
    elif fault == "inf":
        cov[at + (int(rng.integers(2)), int(rng.integers(2)))] = -np.inf
    elif fault == "radius":
        radii[at[0]] = np.nan
    elif fault == "diag":
        cov[at + (1, 1)] = -abs(cov[at + (1, 1)])
    elif fault == "det":
        cov[at + (0, 1)] = cov[at + (1, 0)] = 1.5 * math.sqrt(cov[at + (0, 0)] * cov[at + (1, 1)])
    elif fault in ("asym", "near-asym"):  # off-diagonals apart by more, or less, than numpy.allclose allows
        tol = 1e-8 + 1e-5 * abs(cov[at + (1, 0)])
        cov[at + (0, 1)] = cov[at + (1, 0)] + (3.0 if fault == "asym" else 0.3) * tol
    prediction = Prediction.__new__(Prediction)  # the numbers as given, past the type's own validation
    for name, value in (("mean", mean), ("cov", cov), ("radii", radii), ("ids", tuple(range(j))), ("dt", 0.15),
                        ("sources", ("cv",) * j)):
        object.__setattr__(prediction, name, value)
    tracks = [Track(id=i, times=np.array([0.0]), positions=np.zeros((1, 2)), radius=0.3) for i in range(j)]
    cfg = planner_config(prediction_horizon=n)
    assert prediction_fault(prediction, tracks, cfg) == _reference_fault(mean, cov, radii)
    if fault in ("none", "near-asym"):
        assert prediction_fault(prediction, tracks, cfg) is None
    else:
        assert prediction_fault(prediction, tracks, cfg) is not None


def test_strict_mode_raises_on_a_faulty_predictor():
    cfg = planner_config(prediction_horizon=8, solver={"type": "lattice", "strict": True})
    with pytest.raises(ValueError, match="faulty-predictor"):
        Planner(cfg, predictor=FaultyPredictor("raise")).plan(_obs())


def test_a_retry_needs_time_left_in_the_step():
    """The budget covers the whole step: a warm attempt that fails after using the budget gets no retry
    (the reset attempt would otherwise start with a fresh budget)."""

    class SlowFailure(FaultySolver):
        def solve(self, data, guess, deadline=None):
            self.calls += 1
            if self.calls == 1:
                return self.inner.solve(data, guess, deadline=deadline)
            assert deadline is not None  # the planner passes the step's deadline
            self.release.wait(max(0.0, deadline - time.perf_counter()))  # until the deadline
            return SolveOutput(False, guess.states, guess.controls, "infeasible")

    planner = Planner(CFG, solver=SlowFailure("none"))
    assert planner.plan(_obs(0.0)).status.ok
    r = planner.plan(_obs(0.15))
    _assert_safe(r)
    assert r.status is PlanStatus.FALLBACK
    assert [a["start"] for a in r.diagnostics["attempts"]] == ["warm", "reset"]
    assert r.diagnostics["attempts"][1]["message"] == "no time left for a retry"
