"""Episode metrics of Table 1 and episode outcomes: pure functions of an :class:`~riskmpc.log.EpisodeLog`.

Table 1 of the paper, with ``K`` the number of decisions (``log.steps``), ``dt`` the control period (s):

* ``J_ISE = sum_{k=0..K} e_k^T e_k dt`` -- integral of the squared reduced error (7), ``e_k`` from
  ``log.errors`` (K+1 rows: [X - X_ref (m), Y - Y_ref (m), wrap(psi - psi_ref) (rad)]).
* ``J_IAE = sum_{k=0..K} ||e_k||_1 dt`` -- integral of the absolute error (the paper's ``e_k1``).
* ``L = sum_{k=0..K-1} ||p_{k+1} - p_k||_2`` -- length (m) of the robot's true path.
* ``J_u = sum_{k=0..K-1} u_k^T u_k dt`` -- control energy of the applied commands (34).
* ``J_du = sum_{k=1..K-1} ((u_k - u_{k-1}) / dt)^T ((u_k - u_{k-1}) / dt) dt`` -- beyond Table 1: the energy
  of the command rate, which J_u does not see (a planner whose command jumps between 0 and v_max at every
  step can have the J_u of one that holds v_max / sqrt(2)); for a robot's drives, chatter is wear.
* ``d_min = min_{k,j} d_k^(j)`` -- the paper's distance ``d_k^(j)`` is taken as the *surface clearance*
  between the robot disc and obstacle j (centre distance minus both radii; for static obstacles the
  distance to their boundary minus the robot radius), i.e. ``log.clearance`` (m); ``d_min < 0`` is an overlap.
* ``C_bar = (1/K) sum_k C_k^risk`` -- the paper writes the sum from ``k = 0`` to ``K`` but divides by K;
  the log holds one aggregate risk (27) per *decision* (K values, ``k = 0..K-1``), so ``C_bar`` is the
  mean over those K decisions. Decisions without a finite risk (e.g. no plan) are left out of the mean.

Nothing here imports matplotlib; everything is NumPy.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from riskmpc.log import EpisodeLog

__all__ = [
    "DEFAULT_GOAL_TOLERANCE",
    "EpisodeMetrics",
    "compute_metrics",
    "format_final_metrics",
    "goal_distance",
    "percentiles",
]

DEFAULT_GOAL_TOLERANCE = 0.3  # m, used when log.meta has no "goal_tolerance" (WorldConfig's default)

_PERCENTILE_KEYS = ("p50", "p90", "p99", "max")


def percentiles(values: Iterable[float] | np.ndarray) -> dict[str, float | None]:
    """The 50th, 90th and 99th percentiles and the maximum of ``values``, ignoring NaN.

    Returns ``{"p50", "p90", "p99", "max"}``; all ``None`` when no finite-or-infinite value remains
    (empty input or only NaN). Percentiles use linear interpolation (NumPy's default).
    """
    arr = np.asarray(list(values) if not isinstance(values, np.ndarray) else values, dtype=float).reshape(-1)
    arr = arr[~np.isnan(arr)]
    if arr.size == 0:
        return dict.fromkeys(_PERCENTILE_KEYS)
    with np.errstate(invalid="ignore"):  # inf - inf while interpolating between infinite samples
        p50, p90, p99 = np.percentile(arr, [50.0, 90.0, 99.0])
    return {"p50": float(p50), "p90": float(p90), "p99": float(p99), "max": float(arr.max())}


@dataclass(frozen=True)
class EpisodeMetrics:
    """Table 1 metrics and outcome of one episode (units: m, s, rad; costs as in Table 1)."""

    J_ISE: float  # sum_k e_k^T e_k dt over K+1 states
    J_IAE: float  # sum_k ||e_k||_1 dt over K+1 states
    L: float  # path length, m
    J_u: float  # sum_k u_k^T u_k dt over K decisions
    d_min: float  # minimum surface clearance, m (inf when the episode had no obstacle)
    C_bar: float  # mean aggregate risk (27) over the decisions (NaN when there is none)
    final_position: tuple[float, float]
    goal_position: tuple[float, float]
    final_goal_distance: float  # m
    reached_goal: bool
    collision: bool
    time_to_goal: float | None  # s from the first logged time; None unless the goal was reached
    steps: int  # K, number of decisions
    solve_time_ms: dict[str, float | None]  # percentiles of log.solve_ms
    total_time_ms: dict[str, float | None]  # percentiles of log.total_ms
    fallback_count: int
    status_counts: dict[str, int] = field(default_factory=dict)
    outcome: str = "timeout"
    J_du: float = 0.0  # sum_k ||u_k - u_{k-1}||^2 / dt over K - 1 command changes (beyond Table 1)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary: Table 1 keys first, then extras; NaN and +-inf become ``None``."""
        d: dict[str, Any] = {
            "J_ISE": _json_float(self.J_ISE),
            "J_IAE": _json_float(self.J_IAE),
            "L": _json_float(self.L),
            "J_u": _json_float(self.J_u),
            "d_min": _json_float(self.d_min),
            "C_bar": _json_float(self.C_bar),
            "J_du": _json_float(self.J_du),
            "final_position": [_json_float(v) for v in self.final_position],
            "goal_position": [_json_float(v) for v in self.goal_position],
            "final_goal_distance": _json_float(self.final_goal_distance),
            "reached_goal": bool(self.reached_goal),
            "collision": bool(self.collision),
            "steps": int(self.steps),
            "solve_time_ms": {k: _json_float(v) for k, v in self.solve_time_ms.items()},
            "time_to_goal": _json_float(self.time_to_goal),
            "total_time_ms": {k: _json_float(v) for k, v in self.total_time_ms.items()},
            "fallback_count": int(self.fallback_count),
            "status_counts": {str(k): int(v) for k, v in self.status_counts.items()},
            "outcome": str(self.outcome),
        }
        return d


def _json_float(value: float | None) -> float | None:
    if value is None:
        return None
    f = float(value)
    return f if math.isfinite(f) else None


# --------------------------------------------------------------------------- validation
def _check_log(log: EpisodeLog) -> int:
    """Check the array shapes the metrics rely on; return K. Raises ValueError naming the field."""
    if not isinstance(log, EpisodeLog):
        raise ValueError(f"compute_metrics needs an EpisodeLog, got {type(log).__name__}")
    dt = float(log.dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"EpisodeLog.dt must be a positive finite number, got {log.dt!r}")
    controls = np.asarray(log.controls, dtype=float)
    if controls.ndim != 2 or controls.shape[1] != 2:
        raise ValueError(f"EpisodeLog.controls must have shape (K, 2), got {controls.shape}")
    k = int(controls.shape[0])
    states = np.asarray(log.states, dtype=float)
    if states.ndim != 2 or states.shape != (k + 1, 5):
        raise ValueError(f"EpisodeLog.states must have shape (K+1, 5) = ({k + 1}, 5), got {states.shape}")
    for name, want in (("time", (k + 1,)), ("psi_ref", (k + 1,)), ("clearance", (k + 1,)), ("risk", (k,))):
        shape = np.shape(getattr(log, name))
        if shape != want:
            raise ValueError(f"EpisodeLog.{name} must have shape {want} (K={k}), got {shape}")
    for name in ("solve_ms", "total_ms"):
        shape = np.shape(getattr(log, name))
        if shape != (k,):
            raise ValueError(f"EpisodeLog.{name} must have shape ({k},) (K={k}), got {shape}")
    if len(log.status) != k:
        raise ValueError(f"EpisodeLog.status must have K={k} entries, got {len(log.status)}")
    for name, arr in (("states", states[:, :3]), ("controls", controls), ("psi_ref", np.asarray(log.psi_ref))):
        bad = np.argwhere(~np.isfinite(arr))
        if bad.size:
            idx = tuple(int(i) for i in bad[0])
            raise ValueError(f"EpisodeLog.{name} must be finite, got {arr[idx]!r} at index {idx}")
    try:
        gx, gy = (float(v) for v in log.goal)
    except (TypeError, ValueError):
        raise ValueError(f"EpisodeLog.goal must be a pair (x, y), got {log.goal!r}") from None
    if not (math.isfinite(gx) and math.isfinite(gy)):
        raise ValueError(f"EpisodeLog.goal must be finite, got {log.goal!r}")
    return k


def goal_distance(log: EpisodeLog) -> np.ndarray:
    """Euclidean distance (m) from the robot to the goal at every state, shape (K+1,)."""
    states = np.asarray(log.states, dtype=float)
    return np.hypot(states[:, 0] - float(log.goal[0]), states[:, 1] - float(log.goal[1]))


def _goal_tolerance(log: EpisodeLog) -> float:
    raw = (log.meta or {}).get("goal_tolerance", DEFAULT_GOAL_TOLERANCE)
    try:
        tol = float(raw)
    except (TypeError, ValueError):
        raise ValueError(f"EpisodeLog.meta['goal_tolerance'] must be a number, got {raw!r}") from None
    if not (math.isfinite(tol) and tol >= 0):
        raise ValueError(f"EpisodeLog.meta['goal_tolerance'] must be finite and >= 0, got {raw!r}")
    return tol


# --------------------------------------------------------------------------- metrics
def compute_metrics(log: EpisodeLog) -> EpisodeMetrics:
    """All Table 1 metrics plus outcome and timing statistics of one episode (see the module docstring).

    ``time_to_goal`` is ``time[k*] - time[0]`` for the first state k* whose goal distance is within
    ``log.meta["goal_tolerance"]`` (default 0.3 m), and ``None`` unless ``log.outcome == "reached"``; if
    the episode is marked reached but no state is within the tolerance, the last logged time is used.
    ``collision`` is ``log.outcome == "collision"`` or any finite clearance below zero.
    """
    k = _check_log(log)
    dt = float(log.dt)
    e = log.errors  # (K+1, 3), eq. (7), heading error wrapped to (-pi, pi]
    j_ise = float(np.sum(e * e) * dt)
    j_iae = float(np.sum(np.abs(e)) * dt)

    states = np.asarray(log.states, dtype=float)
    p = states[:, :2]
    path_length = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))) if k > 0 else 0.0

    u = np.asarray(log.controls, dtype=float)
    j_u = float(np.sum(u * u) * dt)
    du = np.diff(u, axis=0)
    j_du = float(np.sum(du * du) / dt)

    clearance = np.asarray(log.clearance, dtype=float)
    finite_or_inf = clearance[~np.isnan(clearance)]
    d_min = float(finite_or_inf.min()) if finite_or_inf.size else math.inf

    risk = np.asarray(log.risk, dtype=float)
    risk_ok = risk[np.isfinite(risk)]
    c_bar = float(risk_ok.mean()) if risk_ok.size else math.nan

    dist = goal_distance(log)
    tol = _goal_tolerance(log)
    reached = log.outcome == "reached"
    time = np.asarray(log.time, dtype=float)
    time_to_goal: float | None = None
    if reached:
        within = np.flatnonzero(dist <= tol)
        idx = int(within[0]) if within.size else k
        time_to_goal = float(time[idx] - time[0])

    collision = log.outcome == "collision" or bool(np.any(finite_or_inf < 0.0))
    status_counts = dict(Counter(str(s) for s in log.status))

    return EpisodeMetrics(
        J_ISE=j_ise,
        J_IAE=j_iae,
        L=path_length,
        J_u=j_u,
        d_min=d_min,
        C_bar=c_bar,
        final_position=(float(p[-1, 0]), float(p[-1, 1])),
        goal_position=(float(log.goal[0]), float(log.goal[1])),
        final_goal_distance=float(dist[-1]),
        reached_goal=reached,
        collision=collision,
        time_to_goal=time_to_goal,
        steps=k,
        solve_time_ms=percentiles(np.asarray(log.solve_ms, dtype=float)),
        total_time_ms=percentiles(np.asarray(log.total_ms, dtype=float)),
        fallback_count=int(status_counts.get("fallback", 0)),
        status_counts=status_counts,
        outcome=str(log.outcome),
        J_du=j_du,
    )


# --------------------------------------------------------------------------- report
def _num(value: float | None, fmt: str = ".4f") -> str:
    if value is None:
        return "n/a"
    f = float(value)
    if math.isnan(f):
        return "n/a"
    if math.isinf(f):
        return "inf" if f > 0 else "-inf"
    return format(f, fmt)


def format_final_metrics(m: EpisodeMetrics) -> str:
    """A text block in the layout of the paper's Fig. 6 ("FINAL METRICS"), plus outcome and timing lines."""
    label_width = 33

    def line(label: str, value: str) -> str:
        return f"{label:<{label_width}}= {value}"

    fx, fy = m.final_position
    gx, gy = m.goal_position
    st = m.solve_time_ms
    tt = m.total_time_ms
    lines = [
        "FINAL METRICS",
        "=====",
        line("Integral squared error J_ISE", _num(m.J_ISE)),
        line("Integral absolute error J_IAE", _num(m.J_IAE)),
        line("Trajectory length L", _num(m.L)),
        line("Control energy J_u", _num(m.J_u)),
        line("Control rate energy J_du", _num(m.J_du)),
        line("Minimum clearance d_min", _num(m.d_min)),
        line("Average predictive risk C_bar", _num(m.C_bar)),
        line("Final position", f"({_num(fx, '.3f')}, {_num(fy, '.3f')})"),
        line("Goal position", f"({_num(gx, '.3f')}, {_num(gy, '.3f')})"),
        line("Final goal distance", _num(m.final_goal_distance)),
        line("Reached goal", "yes" if m.reached_goal else "no"),
        line("Collision", "yes" if m.collision else "no"),
        line("Time to goal [s]", _num(m.time_to_goal, ".2f")),
        line("Steps K", str(m.steps)),
        line("Fallback steps", str(m.fallback_count)),
        line(
            "Solve time p50/p90/p99/max [ms]",
            " / ".join(_num(st.get(key), ".2f") for key in _PERCENTILE_KEYS),
        ),
        line(
            "Step time p50/p90/p99/max [ms]",
            " / ".join(_num(tt.get(key), ".2f") for key in _PERCENTILE_KEYS),
        ),
    ]
    return "\n".join(lines)
