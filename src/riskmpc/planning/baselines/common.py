"""What the velocity-space peer planners share: perception, the unicycle tracking law, the plan and its risk.

A *velocity planner* (ORCA, social force) decides a desired planar velocity u = (u_x, u_y) (m/s) for the
robot from what it observes; ``HeadingTracking`` turns u into the unicycle command of eq. (3) within the
limits (28), and ``VelocityPlanner.plan`` returns it as a ``PlanResult`` like the MPC's:

* **Observation only.** People are the observation's tracks: position and velocity from the same Kalman
  filter of the constant-velocity model (8)-(9) the MPC's ``cv`` predictor uses
  (``ConstantVelocityPredictor.filter`` with the planner's ``predictor`` settings); static obstacles are the
  points the MPC treats as static (``perceived_static_points``: occupied cells of the occupancy grid (15)
  built from the scans, and this scan's hits off the tracks).
* **Heading tracking.** e = wrap(atan2(u_y, u_x) - psi); w_cmd = clip(k e, -w_max, w_max) with the gain
  k = ``heading_gain`` (1/s); v_cmd = clip(|u| cos e, v_min, v_max): full speed when aligned, none when u is
  90 degrees or more off the heading (a reverse command if v_min < 0 allows it). |u| below ``min_speed``
  brakes (v_cmd = 0 or v_min, w_cmd = 0). The command is then projected onto (28) along its rollout
  (``clip_controls``: the angular-acceleration bound of (28) and the lag of (4)).
* **Plan.** The command held over the horizon N_p and rolled out with the lagged model (4) is the plan
  (``PlanResult.states``); its aggregate risk C^risk of (27) is evaluated as the MPC's (``plan_risk``) on the
  CV prediction of the tracks, so that C_bar of Table 1 is comparable across planners.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from riskmpc.config import PlannerConfig
from riskmpc.mapping.occupancy import OccupancyGridMap
from riskmpc.model.limits import brake_speed, clip_controls
from riskmpc.model.reference import reference_heading
from riskmpc.planning.costs import aggregate_risk
from riskmpc.planning.perceive import begin_step, compile_kernels, perceived_static_points, problem_data
from riskmpc.prediction.registry import constant_velocity
from riskmpc.types import Control, FloatArray, Observation, PlanResult, PlanStatus, Prediction, wrap_angle

__all__ = ["HeadingTracking", "People", "VelocityPlanner", "plan_risk"]


@dataclass(frozen=True)
class HeadingTracking:
    """The unicycle law of the velocity planners (see the module): w_cmd = k e, v_cmd = |u| cos e, clipped.
    ``heading_gain`` k (1/s); ``min_speed`` (m/s) below which the desired velocity counts as "stop"."""

    heading_gain: float = 2.5
    min_speed: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("heading_gain", "min_speed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"HeadingTracking.{name} must be a positive number, got {v!r}")

    def command(self, velocity: Any, heading: float, cfg: PlannerConfig) -> tuple[float, float]:
        """(v_cmd, w_cmd) for the desired velocity ``velocity`` (2,) m/s at the robot heading ``heading`` (rad),
        within v_min <= v_cmd <= v_max and |w_cmd| <= w_max (the angular acceleration is bounded later)."""
        u = np.asarray(velocity, dtype=float).reshape(-1)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            raise ValueError(f"desired velocity must be a finite (u_x, u_y), got {u.tolist()!r}")
        if not math.isfinite(heading):
            raise ValueError(f"heading must be finite, got {heading!r}")
        speed = float(math.hypot(u[0], u[1]))
        if speed < self.min_speed:
            return brake_speed(cfg), 0.0
        e = float(wrap_angle(math.atan2(u[1], u[0]) - heading))
        w = float(np.clip(self.heading_gain * e, -cfg.w_max, cfg.w_max))
        v = float(np.clip(speed * math.cos(e), cfg.v_min, cfg.v_max))
        return v, w


@dataclass(frozen=True)
class People:
    """The tracked people as a velocity planner sees them: ids, filtered positions (J, 2) m, velocities (J, 2)
    m/s and radii (J,) m."""

    ids: tuple[int, ...]
    positions: FloatArray
    velocities: FloatArray
    radii: FloatArray

    def __len__(self) -> int:
        return len(self.ids)


def plan_risk(obs: Observation, prediction: Prediction, grid: OccupancyGridMap, cfg: PlannerConfig,
              u_prev: FloatArray, states: FloatArray) -> FloatArray:
    """C^risk_{k+i} of (27) along a plan ``states`` (N_p + 1, 5), with the data the MPC would build from ``obs``
    (the prediction, the grid's static points and the occupancy map term): (N_p,)."""
    data = problem_data(obs, prediction, grid.as_grid(), u_prev, cfg)
    return np.asarray(aggregate_risk(np.asarray(states, dtype=float)[None], data, cfg)[0], dtype=float)


class VelocityPlanner:
    """Base of the velocity-space peers (see the module): ``plan(observation) -> PlanResult``, ``reset()``,
    ``cfg``, ``name``, ``grid`` (the occupancy grid (15)), ``predictor`` (the CV model of the tracks).
    Subclasses implement ``desired_velocity``."""

    name = "velocity"

    def __init__(self, cfg: PlannerConfig, tracking: HeadingTracking | None = None) -> None:
        if not isinstance(cfg, PlannerConfig):
            raise ValueError(
                f"{type(self).__name__} needs a PlannerConfig (e.g. load_config(...).planner), got {type(cfg).__name__}"
            )
        self.cfg = cfg
        self.tracking = tracking if tracking is not None else HeadingTracking()
        if not isinstance(self.tracking, HeadingTracking):
            raise ValueError(f"tracking must be a HeadingTracking, got {type(tracking).__name__}")
        self.predictor = constant_velocity(cfg)
        self.grid = OccupancyGridMap(cfg.grid)
        compile_kernels()
        self._u_prev = np.zeros(2)

    def reset(self) -> None:
        """Forget the occupancy grid and the previous control (a new episode)."""
        self.grid.reset()
        self._u_prev = np.zeros(2)

    def step_diagnostics(self, obs: Observation, times: tuple[float, float, float, float], risk_steps: FloatArray,
                         extra: dict[str, Any]) -> dict[str, Any]:
        """The diagnostics every peer reports (``run_episode`` logs them): the timings (predict, map, solve in ms
        and the step's start ``time.perf_counter()``), the plan's risk C^risk of (27), psi_ref, the names of the
        solver and the predictor, and ``extra``."""
        predict_ms, map_ms, solve_ms, t_start = times
        return {
            "predict_ms": predict_ms,
            "map_ms": map_ms,
            "solve_ms": solve_ms,
            "total_ms": (time.perf_counter() - t_start) * 1e3,
            "risk": float(risk_steps[0]) if risk_steps.size else 0.0,
            "risk_per_step": risk_steps,
            "psi_ref": reference_heading(obs),
            "solver": self.name,
            "predictor": self.predictor.name,
            **extra,
        }

    def people(self, obs: Observation) -> People:
        """The tracks as filtered positions and velocities (``ConstantVelocityPredictor.filter``)."""
        j = len(obs.tracks)
        pos = np.zeros((j, 2))
        vel = np.zeros((j, 2))
        for i, track in enumerate(obs.tracks):
            state, _, _ = self.predictor.filter(track)
            pos[i], vel[i] = state[:2], state[2:4]
        radii = np.array([t.radius for t in obs.tracks], dtype=float).reshape(j)
        return People(tuple(t.id for t in obs.tracks), pos, vel, radii)

    def desired_velocity(self, obs: Observation, people: People, static_xy: FloatArray,
                         static_radius: FloatArray) -> tuple[FloatArray, dict[str, Any]]:
        """The planar velocity (2,) m/s the robot should drive now, and diagnostics."""
        raise NotImplementedError

    def plan(self, obs: Observation) -> PlanResult:
        """One decision from ``obs``: the desired velocity, tracked by the unicycle law within (28)."""
        cfg = self.cfg
        t_start, prediction, self.grid, predict_ms, map_ms = begin_step(
            type(self).__name__, obs, self.predictor, self.grid, cfg
        )
        t0 = time.perf_counter()
        people = self.people(obs)
        static_xy, static_radius = perceived_static_points(obs, self.grid.as_grid(), cfg)
        map_ms += (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        velocity, extra = self.desired_velocity(obs, people, static_xy, static_radius)
        x0 = obs.robot.as_array()
        v, w = self.tracking.command(velocity, float(x0[2]), cfg)
        u = np.tile(np.array([v, w]), (cfg.prediction_horizon, 1))
        controls, states = clip_controls(u, x0, cfg)
        solve_ms = (time.perf_counter() - t0) * 1e3
        risk_steps = plan_risk(obs, prediction, self.grid, cfg, self._u_prev, states)
        u0 = controls[0]
        self._u_prev = u0.copy()
        diagnostics = self.step_diagnostics(obs, (predict_ms, map_ms, solve_ms, t_start), risk_steps, {
            "attempts": [], "iterations": 1, "max_slack": 0.0,
            "desired_velocity": (float(velocity[0]), float(velocity[1])), **extra})
        return PlanResult(
            control=Control(v=float(u0[0]), w=float(u0[1])),
            status=PlanStatus.SOLVED,
            states=states,
            controls=controls,
            prediction=prediction,
            cost_terms={},
            diagnostics=diagnostics,
        )
