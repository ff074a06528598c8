"""Plain data types exchanged between the world, the predictor and the planner.

Everything here is a frozen dataclass that validates on construction: a robot
integrator who passes a NaN, a mismatched array or an impossible radius gets a
``ValueError`` naming the field and the value, never a failure deep inside NumPy
or CasADi.

Units: metres, seconds, radians. Frames: one fixed world frame (x east, y north,
heading counter-clockwise from +x).
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from riskmpc import checks

FloatArray = NDArray[np.float64]

__all__ = [
    "Control",
    "FloatArray",
    "Observation",
    "OccupancyGrid",
    "PlanResult",
    "PlanStatus",
    "PlannerLike",
    "Prediction",
    "RangeScan",
    "RobotState",
    "Track",
    "wrap_angle",
]


def wrap_angle(angle: Any) -> Any:
    """Normalise an angle (scalar or array, rad) to the interval (-pi, pi], as wrap() of eq. (7)."""
    a = np.asarray(angle, dtype=float)
    wrapped = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    if np.ndim(wrapped) == 0:
        return float(wrapped)
    return wrapped


def _array(name: str, value: Any, shape: tuple[int | None, ...], allow_nonfinite: bool = False) -> FloatArray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name} must be a numeric array of shape {_shape_str(shape)}, got {_short(value)}") from None
    if arr.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, arr.shape, strict=True)):
        raise ValueError(f"{name} must have shape {_shape_str(shape)}, got shape {arr.shape}")
    if not allow_nonfinite and not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name} must be finite, got {arr[tuple(bad)]!r} at index {tuple(int(i) for i in bad)}")
    arr.setflags(write=False)
    return arr


def _short(value: Any, limit: int = 200) -> str:
    """``repr(value)``, cut to ``limit`` characters (a message names the value without printing a huge array)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _shape_str(shape: tuple[int | None, ...]) -> str:
    return "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"


def _same(a: Any, b: Any) -> bool:
    """Value equality of field values that may hold arrays (exact, shapes included), tuples or scalars."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.shape == b.shape and bool(
            np.array_equal(a, b))
    if isinstance(a, tuple | list) and isinstance(b, tuple | list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


def _fields_equal(a: Any, b: Any) -> Any:
    """``__eq__`` of the frozen types holding arrays: the same type and every field equal by value (the
    generated ``__eq__`` compares arrays with ``==`` and raises on the element-wise result)."""
    if type(a) is not type(b):
        return NotImplemented
    return all(_same(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__)


@dataclass(frozen=True)
class RobotState:
    """Robot state x_k = [X, Y, psi, v, w] of eq. (2): position (m), heading (rad), linear (m/s) and
    angular (rad/s) velocity."""

    x: float
    y: float
    heading: float
    v: float = 0.0
    w: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x", "y", "heading", "v", "w"):
            object.__setattr__(self, name, checks.finite(f"RobotState.{name}", getattr(self, name)))

    def as_array(self) -> FloatArray:
        return np.array([self.x, self.y, self.heading, self.v, self.w], dtype=float)

    @classmethod
    def from_array(cls, arr: Sequence[float] | FloatArray) -> RobotState:
        a = _array("RobotState array", arr, (5,))
        return cls(x=a[0], y=a[1], heading=a[2], v=a[3], w=a[4])


@dataclass(frozen=True)
class Control:
    """Control u_k = [v_cmd, w_cmd] of eq. (3): commanded linear (m/s) and angular (rad/s) velocity."""

    v: float
    w: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "v", checks.finite("Control.v", self.v))
        object.__setattr__(self, "w", checks.finite("Control.w", self.w))

    def as_array(self) -> FloatArray:
        return np.array([self.v, self.w], dtype=float)


@dataclass(frozen=True)
class Track:
    """Observed history of one moving obstacle: time stamps (s, strictly increasing), positions
    (m, shape (n, 2)) and its effective radius r_o (m) of eq. (22). Tracks may have any length >= 1."""

    id: int
    times: FloatArray
    positions: FloatArray
    radius: float = 0.3

    def __post_init__(self) -> None:
        if isinstance(self.id, bool) or not isinstance(self.id, int | np.integer):
            raise ValueError(f"Track.id must be an integer, got {self.id!r}")
        object.__setattr__(self, "id", int(self.id))
        times = _array(f"Track(id={self.id}).times", self.times, (None,))
        if times.size == 0:
            raise ValueError(f"Track(id={self.id}).times must hold at least one time stamp, got none")
        positions = _array(f"Track(id={self.id}).positions", self.positions, (times.size, 2))
        if times.size > 1 and np.any(np.diff(times) <= 0):
            i = int(np.argmax(np.diff(times) <= 0))
            raise ValueError(
                f"Track(id={self.id}).times must be strictly increasing, got {times[i]!r} then {times[i + 1]!r}"
            )
        radius = checks.finite(f"Track(id={self.id}).radius", self.radius)
        if radius < 0:
            raise ValueError(f"Track(id={self.id}).radius must be >= 0, got {radius!r}")
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "radius", radius)

    def __len__(self) -> int:
        return int(self.times.size)

    def __eq__(self, other: object) -> bool:
        return _fields_equal(self, other)

    @property
    def last_position(self) -> FloatArray:
        return self.positions[-1]


@dataclass(frozen=True)
class RangeScan:
    """A planar range scan taken from the robot pose ``pose`` = (x, y, heading) at the observation time.

    ``angles`` are beam directions relative to the robot heading (rad), ``ranges`` the measured distances
    (m); a beam that hit nothing reports ``max_range`` (or more). Non-finite ranges are read as ROS REP 117
    defines them: ``+inf`` is "no return within range" (stored as ``max_range``: the beam clears its cells and
    hits nothing), ``NaN`` an invalid measurement and ``-inf`` "closer than the sensor's minimum range" (both
    say nothing about where a surface is: the beam is dropped, from ``angles`` too)."""

    angles: FloatArray
    ranges: FloatArray
    max_range: float
    pose: FloatArray

    def __post_init__(self) -> None:
        max_range = checks.finite("RangeScan.max_range", self.max_range)
        if max_range <= 0:
            raise ValueError(f"RangeScan.max_range must be > 0, got {max_range!r}")
        angles = _array("RangeScan.angles", self.angles, (None,))
        ranges = _array("RangeScan.ranges", self.ranges, (angles.size,), allow_nonfinite=True)
        if not np.all(np.isfinite(ranges)):  # REP 117: +inf no return, NaN invalid, -inf too close
            keep = ~np.isnan(ranges) & (ranges != -np.inf)
            ranges = np.where(ranges == np.inf, max_range, ranges)[keep]
            angles = angles[keep]
            ranges.setflags(write=False)
            angles.setflags(write=False)
        if np.any(ranges < 0):
            raise ValueError(f"RangeScan.ranges must be >= 0, got {float(ranges.min())!r}")
        object.__setattr__(self, "angles", angles)
        object.__setattr__(self, "ranges", ranges)
        object.__setattr__(self, "max_range", max_range)
        object.__setattr__(self, "pose", _array("RangeScan.pose", self.pose, (3,)))

    def __eq__(self, other: object) -> bool:
        return _fields_equal(self, other)


@dataclass(frozen=True)
class OccupancyGrid:
    """Occupancy probabilities p(c) in [0, 1] on a regular grid. ``probabilities[iy, ix]`` is the cell whose
    centre is (origin_x + (ix + 0.5) * resolution, origin_y + (iy + 0.5) * resolution)."""

    probabilities: FloatArray
    origin: tuple[float, float]
    resolution: float

    def __post_init__(self) -> None:
        p = _array("OccupancyGrid.probabilities", self.probabilities, (None, None))
        if p.size and (p.min() < 0 or p.max() > 1):
            raise ValueError(f"OccupancyGrid.probabilities must lie in [0, 1], got range [{p.min()}, {p.max()}]")
        res = checks.finite("OccupancyGrid.resolution", self.resolution)
        if res <= 0:
            raise ValueError(f"OccupancyGrid.resolution must be > 0, got {res!r}")
        try:
            ox_in, oy_in = self.origin
        except (TypeError, ValueError):
            raise ValueError(f"OccupancyGrid.origin must be a pair (x, y), got {_short(self.origin)}") from None
        ox = checks.finite("OccupancyGrid.origin[0]", ox_in)
        oy = checks.finite("OccupancyGrid.origin[1]", oy_in)
        object.__setattr__(self, "probabilities", p)
        object.__setattr__(self, "origin", (ox, oy))
        object.__setattr__(self, "resolution", res)

    def __eq__(self, other: object) -> bool:
        return _fields_equal(self, other)

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.probabilities.shape[0]), int(self.probabilities.shape[1]))

    def cell_centers(self) -> tuple[FloatArray, FloatArray]:
        """1-D arrays of cell-centre x (length nx) and y (length ny) coordinates."""
        ny, nx = self.shape
        xs = self.origin[0] + (np.arange(nx) + 0.5) * self.resolution
        ys = self.origin[1] + (np.arange(ny) + 0.5) * self.resolution
        return np.asarray(xs, dtype=float), np.asarray(ys, dtype=float)


@dataclass(frozen=True)
class Prediction:
    """Predicted obstacle positions, eq. (14)/(20): ``mean[j, i]`` and ``cov[j, i]`` are mu and Sigma of
    obstacle j at step k+i+1 (i = 0 .. N_p-1), in m and m^2. ``ids`` and ``radii`` follow the track order.
    ``sources[j]`` names the model that produced row j (e.g. "cv", "gru", "cv-fallback")."""

    mean: FloatArray
    cov: FloatArray
    ids: tuple[int, ...]
    radii: FloatArray
    dt: float
    sources: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        mean = np.array(self.mean, dtype=float)
        if mean.ndim != 3 or mean.shape[2] != 2:
            raise ValueError(f"Prediction.mean must have shape (J, N_p, 2), got {mean.shape}")
        j, n = mean.shape[:2]
        cov = np.array(self.cov, dtype=float)
        if cov.shape != (j, n, 2, 2):
            raise ValueError(f"Prediction.cov must have shape {(j, n, 2, 2)}, got {cov.shape}")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
            raise ValueError("Prediction.mean and Prediction.cov must be finite")
        radii = np.array(self.radii, dtype=float).reshape(-1)
        if radii.shape != (j,):
            raise ValueError(f"Prediction.radii must have shape ({j},), got {radii.shape}")
        if len(self.ids) != j:
            raise ValueError(f"Prediction.ids must have {j} entries, got {len(self.ids)}")
        sources = tuple(self.sources) if self.sources else ("unknown",) * j
        if len(sources) != j:
            raise ValueError(f"Prediction.sources must have {j} entries, got {len(sources)}")
        for a in (mean, cov, radii):
            a.setflags(write=False)
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "cov", cov)
        object.__setattr__(self, "radii", radii)
        object.__setattr__(self, "ids", tuple(int(i) for i in self.ids))
        object.__setattr__(self, "sources", sources)
        object.__setattr__(self, "dt", checks.finite("Prediction.dt", self.dt))

    def __eq__(self, other: object) -> bool:
        return _fields_equal(self, other)

    @property
    def num_obstacles(self) -> int:
        return int(self.mean.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.mean.shape[1])

    @classmethod
    def empty(cls, horizon: int, dt: float) -> Prediction:
        return cls(
            mean=np.zeros((0, horizon, 2)), cov=np.zeros((0, horizon, 2, 2)), ids=(), radii=np.zeros(0), dt=dt
        )

    def concatenate(self, other: Prediction) -> Prediction:
        if other.horizon != self.horizon:
            raise ValueError(f"cannot join predictions of horizons {self.horizon} and {other.horizon}")
        return Prediction(
            mean=np.concatenate([self.mean, other.mean]),
            cov=np.concatenate([self.cov, other.cov]),
            ids=self.ids + other.ids,
            radii=np.concatenate([self.radii, other.radii]),
            dt=self.dt,
            sources=self.sources + other.sources,
        )


@dataclass(frozen=True)
class Observation:
    """Everything the planner receives at one control step.

    ``goal`` is the target point (X_ref, Y_ref) of eq. (5); ``goal_heading`` optionally fixes psi_ref
    (otherwise psi_ref is the bearing from the robot to the goal at planning time). ``tracks`` are
    the moving obstacles' histories; ``scan`` a range scan and/or ``occupancy`` an occupancy grid
    of the static surroundings."""

    time: float
    robot: RobotState
    goal: tuple[float, float]
    tracks: Sequence[Track] = ()
    scan: RangeScan | None = None
    occupancy: OccupancyGrid | None = None
    goal_heading: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "time", checks.finite("Observation.time", self.time))
        if not isinstance(self.robot, RobotState):
            raise ValueError(f"Observation.robot must be a RobotState, got {type(self.robot).__name__}")
        try:
            gx, gy = self.goal
        except (TypeError, ValueError):
            raise ValueError(f"Observation.goal must be a pair (x, y), got {self.goal!r}") from None
        goal = (checks.finite("Observation.goal[0]", gx), checks.finite("Observation.goal[1]", gy))
        object.__setattr__(self, "goal", goal)
        if isinstance(self.tracks, str | bytes | Mapping) or not isinstance(self.tracks, Iterable):
            raise ValueError(f"Observation.tracks must be a sequence of Track objects, got "
                             f"{type(self.tracks).__name__} {_short(self.tracks)}")
        tracks = tuple(self.tracks)
        for t in tracks:
            if not isinstance(t, Track):
                raise ValueError(f"Observation.tracks must hold Track objects, got {type(t).__name__}")
        ids = [t.id for t in tracks]
        if len(set(ids)) != len(ids):
            raise ValueError(f"Observation.tracks must have unique ids, got {ids}")
        object.__setattr__(self, "tracks", tracks)
        if self.scan is not None and not isinstance(self.scan, RangeScan):
            raise ValueError(f"Observation.scan must be a RangeScan or None, got {type(self.scan).__name__}")
        if self.occupancy is not None and not isinstance(self.occupancy, OccupancyGrid):
            raise ValueError(f"Observation.occupancy must be an OccupancyGrid or None, got "
                             f"{type(self.occupancy).__name__}")
        if self.goal_heading is not None:
            object.__setattr__(self, "goal_heading", checks.finite("Observation.goal_heading", self.goal_heading))


class PlanStatus(enum.Enum):
    """Outcome of one planning call."""

    SOLVED = "solved"  # the solver converged from the warm start
    RELAXED = "relaxed"  # solved, but a safety constraint (29)/(30) needed its slack
    RECOVERED = "recovered"  # the first attempt failed; a retry from a reset warm start succeeded
    TIME_LIMIT = "time_limit"  # the time budget ran out; the best feasible iterate was applied
    FALLBACK = "fallback"  # no usable solution: a safe braking command was applied

    @property
    def ok(self) -> bool:
        return self in (PlanStatus.SOLVED, PlanStatus.RELAXED, PlanStatus.RECOVERED)


@dataclass(frozen=True)
class PlanResult:
    """What ``Planner.plan`` returns: the control to apply now (eq. (34)), its status, the predicted
    robot trajectory ``states`` (N_p+1, 5) and controls ``controls`` (N_p, 2) of the plan, the obstacle
    prediction used, per-term costs of the plan, and diagnostics (timings in ms, iterations, messages)."""

    control: Control
    status: PlanStatus
    states: FloatArray
    controls: FloatArray
    prediction: Prediction
    cost_terms: Mapping[str, float] = field(default_factory=dict)
    diagnostics: Mapping[str, Any] = field(default_factory=dict)

    @property
    def total_cost(self) -> float:
        return float(sum(self.cost_terms.values()))


@runtime_checkable
class PlannerLike(Protocol):
    """A planner, as the world (``run_episode``) and the benchmark use it: ``plan`` one control from an
    observation, ``reset`` for a new episode. ``Planner`` (the MPC) and ``DWAPlanner`` are two; anything else
    with these two methods runs in the closed loop too. What a planner reports beyond its control goes into
    ``PlanResult.diagnostics`` (``psi_ref``, the timings, ``risk``, ``predictor``, ... as far as it has them)."""

    def plan(self, obs: Observation) -> PlanResult: ...

    def reset(self) -> None: ...
