"""The perception half of a planning step, shared by every planner (the MPC and DWA): the prediction of the
tracks over the horizon (10)-(14), the occupancy grid (15) updated from the observation, the static obstacle
points near the robot, and the problem data (33) of the step.

The first ``plan`` of a process compiles (or loads from numba's cache) the kernels these calls run
(``compile_kernels``, through the same calls on a small problem), so that a robot's first step waits for
neither the compiler nor the cache.
"""

from __future__ import annotations

import functools
import logging
import math
import time
from collections.abc import Sequence

import numba
import numpy as np

from riskmpc.config import GridConfig, PlannerConfig
from riskmpc.kernels import frozen
from riskmpc.mapping.occupancy import OccupancyGridMap
from riskmpc.mapping.static_points import scan_points, static_points, thin_points
from riskmpc.model.limits import clip_controls, reach_bound
from riskmpc.model.reference import reference_heading
from riskmpc.planning.costs import costs_and_risk
from riskmpc.planning.problem import ProblemData
from riskmpc.prediction.base import Predictor
from riskmpc.prediction.cv import ConstantVelocityPredictor
from riskmpc.prediction.registry import constant_velocity
from riskmpc.types import FloatArray, Observation, OccupancyGrid, Prediction, RangeScan, RobotState, Track

__all__ = [
    "MAX_COORDINATE", "MAX_RADIUS", "MAX_RATE", "check_magnitudes", "compile_kernels", "perceive",
    "perceived_static_points", "predict_tracks", "prediction_fault", "problem_data",
]

_log = logging.getLogger(__name__)  # a predictor's fault at WARNING


def perceive(
    obs: Observation, predictor: Predictor, grid: OccupancyGridMap, cfg: PlannerConfig
) -> tuple[Prediction, OccupancyGridMap, float, float]:
    """The perception half of a planning step, shared by the MPC and DWA: the prediction (10)-(14) of every
    track over the horizon, and the occupancy grid (15), replaced by the observation's grid when it carries
    one (otherwise moved with the robot when ``grid.follow``) and updated with its scan. Returns (prediction,
    grid, predict_ms, grid_ms)."""
    t0 = time.perf_counter()
    prediction = predict_tracks(obs, predictor, cfg)
    t1 = time.perf_counter()
    if obs.occupancy is not None:
        grid = OccupancyGridMap.from_grid(obs.occupancy, cfg.grid)
    elif cfg.grid.follow:
        grid.recentre(obs.robot.x, obs.robot.y)
    if obs.scan is not None:
        grid.update(obs.scan)
    return prediction, grid, (t1 - t0) * 1e3, (time.perf_counter() - t1) * 1e3


def prediction_fault(prediction: object, tracks: Sequence[Track], cfg: PlannerConfig) -> str | None:
    """What is wrong with a predictor's output for ``tracks`` (None: nothing): not a ``Prediction``, a row
    count other than the tracks', a horizon other than ``cfg.prediction_horizon``, non-finite numbers or a
    covariance that is not positive definite (the checks of ``Predictor``'s contract the planner relies on)."""
    if not isinstance(prediction, Prediction):
        return f"returned a {type(prediction).__name__}, not a Prediction"
    mean, cov = np.asarray(prediction.mean), np.asarray(prediction.cov)
    want = (len(tracks), cfg.prediction_horizon)
    if mean.shape != (*want, 2) or cov.shape != (*want, 2, 2) or np.shape(prediction.radii) != want[:1]:
        return (f"returned mean {mean.shape}, cov {cov.shape}, radii {np.shape(prediction.radii)} for "
                f"{want[0]} tracks and a horizon of {want[1]} (mean {(*want, 2)} expected)")
    try:
        arrays = frozen(mean), frozen(cov), frozen(prediction.radii)
    except (TypeError, ValueError):
        return "returned numbers that are not real"
    code = _prediction_check(*arrays)
    if code == 1:
        return "returned non-finite numbers"
    if code == 2:
        return "returned a covariance that is not symmetric positive definite"
    return None


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _prediction_check(mean: np.ndarray, cov: np.ndarray, radii: np.ndarray) -> int:  # pragma: no cover - compiled
    """``prediction_fault``'s number checks in one pass: 1 if any of mean (J, N, 2), cov (J, N, 2, 2) or radii
    (J,) is not finite, else 2 if a covariance is not symmetric positive definite (a > 0, d > 0, a d - b c > 0
    and b, c equal as ``numpy.allclose`` has it: |b - c| <= 1e-8 + 1e-5 |c|), else 0."""
    for j in range(radii.shape[0]):
        if not math.isfinite(radii[j]):
            return 1
    for j in range(mean.shape[0]):
        for i in range(mean.shape[1]):
            if not (math.isfinite(mean[j, i, 0]) and math.isfinite(mean[j, i, 1])):
                return 1
            for r in range(2):
                for k in range(2):
                    if not math.isfinite(cov[j, i, r, k]):
                        return 1
    for j in range(cov.shape[0]):
        for i in range(cov.shape[1]):
            a, b, c, d = cov[j, i, 0, 0], cov[j, i, 0, 1], cov[j, i, 1, 0], cov[j, i, 1, 1]
            if not (a > 0.0 and d > 0.0 and a * d - b * c > 0.0 and abs(b - c) <= 1e-8 + 1e-5 * abs(c)):
                return 2
    return 0


def predict_tracks(obs: Observation, predictor: Predictor, cfg: PlannerConfig) -> Prediction:
    """``predictor``'s prediction (10)-(14) of ``obs.tracks`` over the horizon. If it raises or its output
    breaks the contract (``prediction_fault``), a WARNING on the ``riskmpc`` logger says so and the step uses
    the constant-velocity predictor of ``cfg.predictor`` (with ``solver.strict``: ``ValueError``)."""
    tracks = list(obs.tracks)
    try:
        prediction = predictor.predict(tracks, cfg.prediction_horizon, cfg.dt, now=obs.time)
        fault = prediction_fault(prediction, tracks, cfg)
    except Exception as exc:  # a predictor must never crash the loop
        fault = f"raised {type(exc).__name__}: {exc}"
    if fault is None:
        return prediction
    name = getattr(predictor, "name", type(predictor).__name__)
    if cfg.solver.strict:
        raise ValueError(f"predictor {name!r} {fault}")
    _log.warning("t=%.2f s: predictor %r %s; constant velocity for this step", obs.time, name, fault)
    return constant_velocity(cfg).predict(tracks, cfg.prediction_horizon, cfg.dt, now=obs.time)


#: the largest magnitudes a planner accepts (beyond them the squares of the costs overflow, or the numbers are
#: a unit error): coordinates (m; a UTM northing is 1e7), speeds and turn rates, and radii (m)
MAX_COORDINATE = 1.0e8
MAX_RATE = 1.0e6
MAX_RADIUS = 1.0e3


def check_magnitudes(obs: Observation) -> None:
    """A ``ValueError`` naming the field if a coordinate of ``obs`` (robot, goal, tracks' positions, scan pose,
    grid origin) exceeds ``MAX_COORDINATE`` in magnitude, the robot's speed or turn rate ``MAX_RATE``, or a
    track's radius ``MAX_RADIUS``: values every field's own check accepts (finite numbers) but no planning
    step can use."""
    r = obs.robot
    for name, value, bound in (("robot.x", r.x, MAX_COORDINATE), ("robot.y", r.y, MAX_COORDINATE),
                               ("robot.v", r.v, MAX_RATE), ("robot.w", r.w, MAX_RATE),
                               ("goal[0]", obs.goal[0], MAX_COORDINATE), ("goal[1]", obs.goal[1], MAX_COORDINATE)):
        if abs(value) > bound:
            raise ValueError(f"Observation.{name} must be at most {bound:g} in magnitude for planning, got {value!r}")
    for i, t in enumerate(obs.tracks):
        if t.radius > MAX_RADIUS:
            raise ValueError(f"Observation.tracks[{i}] Track(id={t.id}).radius must be at most {MAX_RADIUS:g} m "
                             f"for planning, got {t.radius!r}")
        big = float(np.max(np.abs(t.positions)))
        if big > MAX_COORDINATE:
            raise ValueError(f"Observation.tracks[{i}] Track(id={t.id}).positions must be at most "
                             f"{MAX_COORDINATE:g} m in magnitude for planning, got {big!r}")
    if obs.scan is not None and float(np.max(np.abs(obs.scan.pose[:2]))) > MAX_COORDINATE:
        raise ValueError(f"Observation.scan.pose must be at most {MAX_COORDINATE:g} m in magnitude for planning, "
                         f"got {obs.scan.pose.tolist()}")
    if obs.occupancy is not None:
        g = obs.occupancy
        far = max(abs(g.origin[0]), abs(g.origin[1])) + g.resolution * max(g.shape)
        if far > MAX_COORDINATE:
            raise ValueError(f"Observation.occupancy must lie within {MAX_COORDINATE:g} m of the origin for "
                             f"planning, got origin {g.origin} and resolution {g.resolution!r}")


def begin_step(
    who: str, obs: Observation, predictor: Predictor, grid: OccupancyGridMap, cfg: PlannerConfig
) -> tuple[float, Prediction, OccupancyGridMap, float, float]:
    """The opening of a planner's ``plan(obs)``: ``obs`` checked to be an Observation (a ValueError naming
    ``who`` otherwise), the step's start time (``time.perf_counter()``) and then ``perceive``'s (prediction,
    grid, predict_ms, grid_ms)."""
    if not isinstance(obs, Observation):
        raise ValueError(f"{who}.plan needs an Observation, got {type(obs).__name__}")
    t_start = time.perf_counter()
    check_magnitudes(obs)
    return (t_start, *perceive(obs, predictor, grid, cfg))


def perceived_static_points(obs: Observation, grid: OccupancyGrid, cfg: PlannerConfig) -> tuple[FloatArray, FloatArray]:
    """The static obstacle points (M, 2) and radii (M,) a planner treats as obstacles at ``obs``: occupied
    cells of ``grid`` (memory of what is out of view; a cell centre stands for a surface up to half a cell
    diagonal away) and, with ``risk.scan_points``, this scan's hits off the tracked obstacles (exact surface
    points, seen now); nearest surface first within the robot's reach over the horizon plus 1 m, thinned
    to ``risk.static_point_spacing``, at most ``risk.static_points``. Shared by the MPC and DWA."""
    rc = cfg.risk
    x0 = obs.robot.as_array()
    reach = reach_bound(x0, cfg) * cfg.prediction_horizon * cfg.dt
    radius = reach + cfg.robot_radius + rc.d_margin + 1.0
    cells = static_points(
        grid.probabilities, grid.origin, grid.resolution, x0[:2], radius=radius,
        max_points=4 * rc.static_points, spacing=rc.static_point_spacing, threshold=rc.occupied_threshold,
    )
    cand = [cells]
    rad = [np.full(cells.shape[0], grid.resolution * math.sqrt(0.5))]
    if rc.scan_points and obs.scan is not None:
        hits = scan_points(obs.scan, obs.tracks)
        cand.append(hits)
        rad.append(np.full(hits.shape[0], rc.scan_point_radius))
    return thin_points(np.concatenate(cand), np.concatenate(rad), x0[:2], radius=radius,
                       max_points=rc.static_points, spacing=rc.static_point_spacing)


def problem_data(obs: Observation, prediction: Prediction, grid: OccupancyGrid, u_prev: Sequence[float] | FloatArray,
                 cfg: PlannerConfig) -> ProblemData:
    """The problem data (33) of a planning step at ``obs``: the robot's state, the previous control ``u_prev``,
    the goal and psi_ref (5) (``reference_heading``), the ``prediction`` of the tracks, the static points
    (``perceived_static_points``) and the occupancy ``grid``."""
    x0 = obs.robot.as_array()
    pts, pts_radius = perceived_static_points(obs, grid, cfg)
    return ProblemData(
        x0=x0,
        u_prev=np.array(u_prev, dtype=float),
        goal=np.asarray(obs.goal, dtype=float),
        psi_ref=reference_heading(obs),
        obs_mean=np.asarray(prediction.mean),
        obs_cov=np.asarray(prediction.cov),
        obs_radius=np.asarray(prediction.radii),
        static_xy=pts,
        static_radius=pts_radius,
        occupancy=grid,
    )


@functools.cache
def compile_kernels() -> None:
    """Compile (or load from numba's cache, next to the sources) the compiled kernels of a planning step (the
    occupancy update, the static points, the single-plan rollout, the CV filter's weights, the safety slacks,
    the collision risk, the map cells) once per process, through the calls a step makes on a small problem (the
    argument types of the loop, ``riskmpc.kernels``): the first ``plan`` of a robot waits neither for the
    compiler (seconds, once after an install) nor for numba's cache. The gradient-based solvers and the neural
    predictor compile theirs when they are built."""
    cfg = PlannerConfig()
    grid = OccupancyGridMap(GridConfig(size=(2.0, 2.0), resolution=0.5))
    scan = RangeScan(angles=np.array([0.0, 1.0]), ranges=np.array([1.0, 3.0]), max_range=2.0,
                     pose=np.array([0.5, 0.5, 0.0]))
    grid.update(scan)
    track = Track(id=0, times=np.array([0.0, 0.1]), positions=np.array([[1.5, 0.5], [1.5, 0.6]]), radius=0.3)
    obs = Observation(time=0.1, robot=RobotState(x=0.5, y=0.5, heading=0.0, v=0.0, w=0.0), goal=(1.5, 1.5),
                      tracks=[track], scan=scan)
    prediction = ConstantVelocityPredictor().predict([track], cfg.prediction_horizon, cfg.dt, now=0.1)
    prediction_fault(prediction, [track], cfg)
    data = problem_data(obs, prediction, grid.as_grid(), np.zeros(2), cfg)
    controls, states = clip_controls(np.zeros((cfg.prediction_horizon, 2)), data.x0, cfg)
    costs_and_risk(states[None], controls[None], data, cfg)  # safety slacks, collision risk, map cells
