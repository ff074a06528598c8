"""Table 1 metrics, episode outcomes and the Fig. 6 report on small hand-built episode logs."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from riskmpc.log import EpisodeLog
from riskmpc.metrics import (
    EpisodeMetrics,
    compute_metrics,
    format_final_metrics,
    goal_distance,
    percentiles,
)


def make_log(
    states: Any,
    controls: Any,
    *,
    goal: tuple[float, float] = (3.0, 0.0),
    dt: float = 0.5,
    psi_ref: Any = None,
    clearance: Any = None,
    risk: Any = None,
    status: list[str] | None = None,
    outcome: str = "timeout",
    meta: dict[str, Any] | None = None,
    solve_ms: Any = None,
    total_ms: Any = None,
) -> EpisodeLog:
    """An EpisodeLog with K = len(controls) decisions and no obstacles unless the clearance says so."""
    states = np.asarray(states, dtype=float)
    controls = np.asarray(controls, dtype=float).reshape(-1, 2)
    k = controls.shape[0]
    n_p = 3
    return EpisodeLog(
        dt=dt,
        robot_radius=0.3,
        goal=goal,
        time=np.arange(k + 1) * dt,
        states=states,
        psi_ref=np.zeros(k + 1) if psi_ref is None else np.asarray(psi_ref, dtype=float),
        controls=controls,
        obstacle_positions=np.zeros((k + 1, 0, 2)),
        obstacle_radii=np.zeros(0),
        pred_mean=np.zeros((k, 0, n_p, 2)),
        pred_cov=np.zeros((k, 0, n_p, 2, 2)),
        planned_states=np.zeros((k, n_p + 1, 5)),
        risk=np.zeros(k) if risk is None else np.asarray(risk, dtype=float),
        cost_terms={"tracking": np.ones(k)},
        solve_ms=np.full(k, 10.0) if solve_ms is None else np.asarray(solve_ms, dtype=float),
        predict_ms=np.zeros(k),
        map_ms=np.zeros(k),
        total_ms=np.full(k, 12.0) if total_ms is None else np.asarray(total_ms, dtype=float),
        status=["solved"] * k if status is None else status,
        clearance=np.full(k + 1, np.inf) if clearance is None else np.asarray(clearance, dtype=float),
        outcome=outcome,
        meta={} if meta is None else meta,
    )


def straight_log(**kwargs: Any) -> EpisodeLog:
    """3 steps along +x from (0, 0) to the goal (3, 0), dt = 0.5 s, heading 0 = psi_ref."""
    states = np.zeros((4, 5))
    states[:, 0] = [0.0, 1.0, 2.0, 3.0]
    controls = [[2.0, 0.0], [2.0, 0.5], [1.0, -1.0]]
    defaults: dict[str, Any] = {
        "clearance": [2.0, 1.5, 0.25, 0.75],
        "risk": [1.0, 2.0, 3.0],
        "status": ["solved", "fallback", "relaxed"],
        "outcome": "reached",
        "solve_ms": [10.0, 20.0, 30.0],
        "total_ms": [11.0, 21.0, 31.0],
    }
    defaults.update(kwargs)
    return make_log(states, controls, **defaults)


# --------------------------------------------------------------------------- hand-computed values
def test_table1_metrics_on_a_straight_line() -> None:
    m = compute_metrics(straight_log())
    # errors e_k = [x_k - 3, 0, 0] = -3, -2, -1, 0
    assert m.J_ISE == pytest.approx((9 + 4 + 1 + 0) * 0.5)
    assert m.J_IAE == pytest.approx((3 + 2 + 1 + 0) * 0.5)
    assert m.L == pytest.approx(3.0)
    assert m.J_u == pytest.approx((4.0 + 4.25 + 2.0) * 0.5)
    # command changes (0, 0.5), (-1, -1.5): (0.25 + 3.25) / dt
    assert m.J_du == pytest.approx((0.25 + 3.25) / 0.5)
    assert m.d_min == pytest.approx(0.25)
    assert m.C_bar == pytest.approx(2.0)
    assert m.final_position == (3.0, 0.0)
    assert m.goal_position == (3.0, 0.0)
    assert m.final_goal_distance == pytest.approx(0.0)
    assert m.reached_goal is True
    assert m.collision is False
    assert m.time_to_goal == pytest.approx(1.5)  # first state within 0.3 m is k = 3, t = 1.5 s
    assert m.steps == 3
    assert m.fallback_count == 1
    assert m.status_counts == {"solved": 1, "fallback": 1, "relaxed": 1}
    assert m.solve_time_ms == {"p50": 20.0, "p90": pytest.approx(28.0), "p99": pytest.approx(29.8), "max": 30.0}
    assert m.total_time_ms["max"] == 31.0
    assert m.outcome == "reached"


def test_errors_include_all_three_components_and_path_length_is_euclidean() -> None:
    # Diagonal 3-4-5 steps with a lateral and heading error.
    states = np.zeros((3, 5))
    states[:, 0] = [0.0, 3.0, 6.0]
    states[:, 1] = [0.0, 4.0, 8.0]
    states[:, 2] = [0.5, 0.5, 0.5]
    log = make_log(states, [[1.0, 0.0], [1.0, 0.0]], goal=(6.0, 8.0), dt=0.1)
    e = np.array([[-6, -8, 0.5], [-3, -4, 0.5], [0, 0, 0.5]])
    m = compute_metrics(log)
    assert m.J_ISE == pytest.approx(np.sum(e**2) * 0.1)
    assert m.J_IAE == pytest.approx(np.sum(np.abs(e)) * 0.1)
    assert m.L == pytest.approx(10.0)
    assert m.reached_goal is False and m.time_to_goal is None


def test_heading_error_is_wrapped() -> None:
    # psi = 3.0, psi_ref = -3.0: the raw difference 6.0 rad wraps to 6 - 2 pi = -0.2832 rad.
    states = np.zeros((2, 5))
    states[:, 0] = 3.0  # at the goal, so only the heading contributes
    states[:, 2] = 3.0
    log = make_log(states, [[0.0, 0.0]], psi_ref=[-3.0, -3.0], dt=1.0)
    wrapped = 6.0 - 2.0 * math.pi
    m = compute_metrics(log)
    assert m.J_ISE == pytest.approx(2 * wrapped**2)
    assert m.J_IAE == pytest.approx(2 * abs(wrapped))
    assert m.J_ISE < 0.2  # an unwrapped error would give 72


def test_collision_from_negative_clearance_or_outcome() -> None:
    assert compute_metrics(straight_log(clearance=[1.0, -0.01, 0.5, 0.5], outcome="timeout")).collision
    assert compute_metrics(straight_log(outcome="collision")).collision
    m = compute_metrics(straight_log(outcome="collision"))
    assert m.reached_goal is False and m.time_to_goal is None


def test_goal_tolerance_from_meta_changes_time_to_goal() -> None:
    m = compute_metrics(straight_log(meta={"goal_tolerance": 1.5}))
    assert m.time_to_goal == pytest.approx(1.0)  # distances 3, 2, 1, 0: first <= 1.5 at k = 2
    with pytest.raises(ValueError, match="goal_tolerance"):
        compute_metrics(straight_log(meta={"goal_tolerance": "far"}))


def test_risk_mean_skips_decisions_without_a_risk() -> None:
    m = compute_metrics(straight_log(risk=[1.0, np.nan, 3.0]))
    assert m.C_bar == pytest.approx(2.0)


def test_goal_distance_helper() -> None:
    np.testing.assert_allclose(goal_distance(straight_log()), [3.0, 2.0, 1.0, 0.0])


# --------------------------------------------------------------------------- JSON and report
EXPECTED_KEYS = {
    "J_ISE",
    "J_IAE",
    "L",
    "J_u",
    "J_du",
    "d_min",
    "C_bar",
    "final_position",
    "goal_position",
    "final_goal_distance",
    "reached_goal",
    "collision",
    "steps",
    "solve_time_ms",
}


def test_to_dict_keys_and_json() -> None:
    d = compute_metrics(straight_log()).to_dict()
    assert EXPECTED_KEYS <= set(d)
    assert {"time_to_goal", "total_time_ms", "fallback_count", "status_counts", "outcome"} <= set(d)
    assert set(d["solve_time_ms"]) == {"p50", "p90", "p99", "max"}
    assert d["final_position"] == [3.0, 0.0]
    assert json.loads(json.dumps(d, allow_nan=False)) == d


def test_to_dict_has_no_nan_or_inf() -> None:
    # No obstacles (clearance inf), no finite risk, no timing: d_min, C_bar and percentiles become None.
    log = straight_log(clearance=[np.inf] * 4, risk=[np.nan] * 3, solve_ms=[np.nan] * 3, outcome="timeout")
    m = compute_metrics(log)
    assert math.isinf(m.d_min) and math.isnan(m.C_bar)
    d = m.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["d_min"] is None and d["C_bar"] is None and d["time_to_goal"] is None
    assert d["solve_time_ms"] == {"p50": None, "p90": None, "p99": None, "max": None}


def test_zero_step_episode() -> None:
    log = make_log(np.array([[3.0, 0.0, 0.0, 0.0, 0.0]]), np.zeros((0, 2)))
    m = compute_metrics(log)
    assert m.steps == 0 and m.L == 0.0 and m.J_u == 0.0
    json.dumps(m.to_dict(), allow_nan=False)


def test_format_final_metrics_matches_fig6_layout() -> None:
    text = format_final_metrics(compute_metrics(straight_log()))
    lines = text.splitlines()
    assert lines[0] == "FINAL METRICS"
    assert lines[1] == "====="
    assert lines[2] == "Integral squared error J_ISE     = 7.0000"
    assert lines[3].startswith("Integral absolute error J_IAE") and lines[3].endswith("= 3.0000")
    assert "Trajectory length L              = 3.0000" in lines
    assert "Control energy J_u               = 5.1250" in lines
    assert "Control rate energy J_du         = 7.0000" in lines
    assert "Minimum clearance d_min          = 0.2500" in lines
    assert "Average predictive risk C_bar    = 2.0000" in lines
    assert "Final position                   = (3.000, 0.000)" in lines
    assert "Goal position                    = (3.000, 0.000)" in lines
    assert "Final goal distance              = 0.0000" in lines
    assert any(line.startswith("Reached goal") and line.endswith("yes") for line in lines)
    assert any(line.startswith("Collision") and line.endswith("no") for line in lines)
    assert any(line.startswith("Time to goal") and line.endswith("1.50") for line in lines)
    assert any(line.startswith("Solve time p50/p90/p99/max") and "20.00" in line for line in lines)
    # all "=" signs line up as in the paper's block
    assert len({line.index("= ") for line in lines[2:]}) == 1


def test_format_handles_missing_values() -> None:
    m = compute_metrics(straight_log(clearance=[np.inf] * 4, risk=[np.nan] * 3, outcome="timeout"))
    text = format_final_metrics(m)
    assert "Minimum clearance d_min          = inf" in text
    assert "Average predictive risk C_bar    = n/a" in text


# --------------------------------------------------------------------------- percentiles
def test_percentiles() -> None:
    p = percentiles(np.arange(1.0, 101.0))
    assert p["p50"] == pytest.approx(50.5)
    assert p["p90"] == pytest.approx(90.1)
    assert p["p99"] == pytest.approx(99.01)
    assert p["max"] == 100.0
    assert percentiles([]) == {"p50": None, "p90": None, "p99": None, "max": None}
    assert percentiles([np.nan, np.nan]) == {"p50": None, "p90": None, "p99": None, "max": None}
    assert percentiles([np.nan, 2.0, 4.0])["p50"] == pytest.approx(3.0)


# --------------------------------------------------------------------------- bad input
def test_bad_shapes_name_the_field() -> None:
    log = straight_log()
    log.states = log.states[:-1]
    with pytest.raises(ValueError, match="states"):
        compute_metrics(log)
    log = straight_log()
    log.risk = np.zeros(5)
    with pytest.raises(ValueError, match="risk"):
        compute_metrics(log)
    log = straight_log()
    log.status = ["solved"]
    with pytest.raises(ValueError, match="status"):
        compute_metrics(log)
    with pytest.raises(ValueError, match="EpisodeLog"):
        compute_metrics("not a log")  # type: ignore[arg-type]


def test_non_finite_state_is_rejected() -> None:
    log = straight_log()
    states = log.states.copy()
    states[2, 1] = np.nan
    log.states = states
    with pytest.raises(ValueError, match=r"states must be finite.*\(2, 1\)"):
        compute_metrics(log)


def test_roundtrip_through_saved_log(tmp_path: Path) -> None:
    log = straight_log(meta={"goal_tolerance": 0.3, "scenario": "line"})
    log.save(tmp_path / "ep.npz")
    again = EpisodeLog.load(tmp_path / "ep.npz")
    assert compute_metrics(again).to_dict() == compute_metrics(log).to_dict()


def test_metrics_is_frozen() -> None:
    m = compute_metrics(straight_log())
    assert isinstance(m, EpisodeMetrics)
    with pytest.raises(AttributeError):
        m.L = 0.0  # type: ignore[misc]


# --------------------------------------------------------------------------- properties
_coords = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)


@st.composite
def random_logs(draw: st.DrawFn) -> EpisodeLog:
    k = draw(st.integers(1, 12))
    states = draw(arrays(np.float64, (k + 1, 5), elements=_coords))
    controls = draw(arrays(np.float64, (k, 2), elements=st.floats(-3.0, 3.0)))
    dt = draw(st.floats(0.01, 1.0))
    goal = (draw(_coords), draw(_coords))
    return make_log(states, controls, goal=goal, dt=dt)


@settings(max_examples=60, deadline=None)
@given(random_logs())
def test_properties(log: EpisodeLog) -> None:
    m = compute_metrics(log)
    p = log.states[:, :2]
    assert m.L >= np.linalg.norm(p[-1] - p[0]) - 1e-9
    assert m.J_ISE >= 0.0 and m.J_IAE >= 0.0 and m.J_u >= 0.0
    # each |e_i| <= ||e||_2, so J_IAE <= sqrt(3) * sqrt((K+1) dt * J_ISE) (Cauchy-Schwarz)
    assert m.J_IAE <= math.sqrt(3 * (log.states.shape[0]) * log.dt * m.J_ISE) + 1e-9
    doubled = make_log(log.states, 2.0 * log.controls, goal=log.goal, dt=log.dt)
    assert compute_metrics(doubled).J_u == pytest.approx(4.0 * m.J_u, rel=1e-12, abs=1e-12)
    assert m.J_du >= 0.0 and compute_metrics(doubled).J_du == pytest.approx(4.0 * m.J_du, rel=1e-12, abs=1e-12)
    held = make_log(log.states, np.broadcast_to(log.controls[:1], log.controls.shape).copy(), goal=log.goal, dt=log.dt)
    assert compute_metrics(held).J_du == 0.0  # a constant command has no rate
