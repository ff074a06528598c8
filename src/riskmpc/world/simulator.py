"""The simulated world and the closed loop of the paper (section 3, the 8-step loop).

``World`` follows Gymnasium's contract: ``reset(seed=...) -> (observation, info)`` and
``step(control) -> (observation, reward, terminated, truncated, info)``. It owns everything a robot would
not know (true obstacle motion and intent); the planner only sees ``Observation`` objects.

``run_episode(scenario, planner)`` runs the loop for K steps:
1. obstacles move / are read (world), 2.-3. the planner builds inputs and predicts, 4. the risk map,
5. the MPC solve, 6. the first control is applied, 7. the robot model (4) with disturbances w_k is
integrated, 8. everything is logged for figures and the animation (``EpisodeLog``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from tqdm import tqdm

from riskmpc.log import EpisodeLog, RiskSnapshot
from riskmpc.model.dynamics import UnicycleParams, step
from riskmpc.scenario import ScenarioConfig
from riskmpc.types import Control, Observation, PlannerLike, PlanResult, RobotState
from riskmpc.world.obstacles import MovingObstacles
from riskmpc.world.sensor import ObstacleTracker, RangeSensor
from riskmpc.world.static_map import StaticMap

__all__ = ["World", "run_episode"]


class World:
    """Simulated robot (eq. (4) with disturbances), moving obstacles, static map, range sensor, tracker."""

    def __init__(self, scenario: ScenarioConfig, obstacles: Any | None = None) -> None:
        """``obstacles`` replaces the scenario's moving obstacles by any source with the interface of
        ``MovingObstacles`` (``positions`` (J, 2) with NaN rows for absent obstacles, ``velocities``, ``radii``,
        ``num_obstacles``, ``step()``, ``reset(rng)``); a source with ``observe_robot(state, radius)`` is told
        the robot's state before each step (crowds that see the robot)."""
        self.scenario = scenario
        w = scenario.world
        self.cfg = w
        self.static_map = StaticMap(list(w.static_obstacles))
        self.sensor = RangeSensor(w.sensor, self.static_map)
        self.tracker = ObstacleTracker(w.sensor)
        self.params = UnicycleParams(w.robot.tau_v, w.robot.tau_w)
        self.rng = np.random.default_rng(scenario.seed)
        if obstacles is None:
            obstacles = MovingObstacles(list(w.moving_obstacles), w.size, w.border, w.dt, self.rng)
        self.obstacles = obstacles
        self.state = np.asarray(w.robot.initial_state, dtype=float)
        self.k = 0
        self._present = np.zeros(self.obstacles.num_obstacles, dtype=bool)
        self._unscored = np.zeros(self.obstacles.num_obstacles, dtype=bool)

    @property
    def time(self) -> float:
        return self.k * self.cfg.dt

    def clearance(self, xy: Any | None = None) -> tuple[float, np.ndarray]:
        """Minimum surface distance from the robot disc to any obstacle (m) and per moving obstacle (J,).

        At the robot's own position (``xy`` None) the minimum leaves out the obstacles that appeared in
        contact with the robot and have not been clear of it since (``unscored``)."""
        p = self.state[:2] if xy is None else np.asarray(xy, float)
        r = self.cfg.robot.radius
        pos = self.obstacles.positions
        per = np.hypot(pos[:, 0] - p[0], pos[:, 1] - p[1]) - self.obstacles.radii - r if len(pos) else np.zeros(0)
        scored = per if xy is not None or not self._unscored.any() else per[~self._unscored]
        present = scored[np.isfinite(scored)]
        best = float(present.min()) if present.size else math.inf
        if self.static_map.num_shapes:
            best = min(best, float(self.static_map.clearance(p[None], r)[0]))
        return best, per

    def observe(self) -> Observation:
        pos = self.obstacles.positions
        tracks = self.tracker.observe(self.time, self.state[:2], pos, self.obstacles.radii, self.rng)
        scan = self.sensor.scan(
            self.state[:3], self.rng,
            moving_positions=pos if self.cfg.sensor.detect_moving else None,
            moving_radii=self.obstacles.radii if self.cfg.sensor.detect_moving else None,
        )
        return Observation(
            time=self.time,
            robot=RobotState.from_array(self.state),
            goal=self.cfg.goal,
            tracks=tracks,
            scan=scan,
            goal_heading=self.cfg.goal_heading,
        )

    @property
    def unscored(self) -> np.ndarray:
        """(J,) bool: the obstacles whose contact with the robot does not count as a collision.

        An obstacle that appears (enters the world, or a recorded track starts or resumes after a gap) already
        overlapping the robot could not have been seen or avoided by any planner: in a replayed recording it
        is where an annotation begins, not a person who walked into the robot. Such an obstacle is not scored
        until it has been clear of the robot once (or has left); from then on every contact is a collision."""
        return self._unscored.copy()

    def _track_appearances(self) -> None:
        per = self.clearance()[1]
        if self._present.shape != per.shape:
            self._present = np.zeros(per.shape, dtype=bool)
            self._unscored = np.zeros(per.shape, dtype=bool)
        present = np.isfinite(per)
        touching = present & (per < 0.0)
        self._unscored = touching & (self._unscored | ~self._present)
        self._present = present

    def goal_distance(self) -> float:
        return float(math.hypot(self.state[0] - self.cfg.goal[0], self.state[1] - self.cfg.goal[1]))

    def reset(self, *, seed: int | None = None) -> tuple[Observation, dict[str, Any]]:
        self.rng = np.random.default_rng(self.scenario.seed if seed is None else seed)
        self.obstacles.reset(self.rng)
        self.tracker.reset()
        self.state = np.asarray(self.cfg.robot.initial_state, dtype=float)
        self.k = 0
        self._present = np.zeros(self.obstacles.num_obstacles, dtype=bool)
        self._unscored = np.zeros(self.obstacles.num_obstacles, dtype=bool)
        self._track_appearances()
        return self.observe(), {"clearance": self.clearance()[0]}

    def step(self, control: Control) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        """Apply ``control`` for one dt: robot (4) with w_k, obstacles (9)/behaviours; then observe."""
        u = control.as_array()
        rob = self.cfg.robot
        noise = None
        if rob.noise_v > 0 or rob.noise_w > 0:
            noise = self.rng.normal(0.0, 1.0, 2) * np.array([rob.noise_v, rob.noise_w])
        if hasattr(self.obstacles, "observe_robot"):
            self.obstacles.observe_robot(self.state.copy(), self.cfg.robot.radius)
        self.state = step(self.state, u, self.cfg.dt, self.params, noise)
        self.obstacles.step()
        self.k += 1
        self._track_appearances()
        clearance, _ = self.clearance()
        collided = clearance < 0.0
        reached = self.goal_distance() <= self.cfg.goal_tolerance
        terminated = collided or (reached and self.scenario.stop_at_goal)
        truncated = (not terminated) and self.k >= self.scenario.steps
        reward = -self.goal_distance() * self.cfg.dt
        obs = self.observe()
        return obs, reward, terminated, truncated, {"clearance": clearance, "collision": collided, "reached": reached}


def run_episode(
    scenario: ScenarioConfig,
    planner: PlannerLike,
    *,
    seed: int | None = None,
    obstacles: Any | None = None,
    progress: bool = False,
    snapshot: Callable[[int, PlanResult], RiskSnapshot] | None = None,
    callback: Callable[[int, Observation, PlanResult], None] | None = None,
) -> EpisodeLog:
    """Run the closed loop of section 3 for ``scenario.steps`` steps (or until collision / goal) and log it.

    ``planner`` is anything with ``plan(Observation) -> PlanResult`` and ``reset()`` (``PlannerLike``);
    ``obstacles`` an optional obstacle source replacing the scenario's (see ``World``). ``snapshot(step,
    result)``, called every ``scenario.snapshot_every`` steps after the plan, returns a risk-map snapshot for
    the figures (``planner.risk_snapshot`` of the planners here); ``callback(step, observation, result)``
    sees every step."""
    world = World(scenario, obstacles=obstacles)
    obs, _ = world.reset(seed=seed)
    planner.reset()
    cfg_p = scenario.planner
    n = cfg_p.prediction_horizon
    j = world.obstacles.num_obstacles
    kmax = scenario.steps
    states = [world.state.copy()]
    psi_ref: list[float] = []
    controls, risk, statuses = [], [], []
    obst = [world.obstacles.positions.copy()]
    pred_mean = np.full((kmax, j, n, 2), np.nan)
    pred_cov = np.full((kmax, j, n, 2, 2), np.nan)
    planned = np.full((kmax, n + 1, 5), np.nan)
    timings: dict[str, list[float]] = {"solve_ms": [], "predict_ms": [], "map_ms": [], "total_ms": []}
    terms: dict[str, list[float]] = {}
    clearance = [world.clearance()[0]]
    snaps: list[RiskSnapshot] = []
    predictor: str = scenario.planner.predictor.type  # the planner's own name for it, from its diagnostics
    outcome = "timeout"
    unscored = world.unscored
    bar = tqdm(total=kmax, desc=scenario.name, disable=not progress, leave=False, unit="step")
    for k in range(kmax):
        result = planner.plan(obs)
        if callback is not None:
            callback(k, obs, result)
        d = result.diagnostics
        psi_ref.append(float(d.get("psi_ref", obs.robot.heading)))
        pr = result.prediction
        for row, oid in enumerate(pr.ids):
            if 0 <= oid < j:
                pred_mean[k, oid] = pr.mean[row]
                pred_cov[k, oid] = pr.cov[row]
        planned[k] = result.states
        for key in timings:
            timings[key].append(float(d.get(key, np.nan)))
        for name, value in result.cost_terms.items():
            terms.setdefault(name, [0.0] * k).append(float(value))
        risk.append(float(d.get("risk", np.nan)))
        predictor = str(d.get("predictor", predictor))
        statuses.append(result.status.value)
        if snapshot is not None and k % scenario.snapshot_every == 0:
            snaps.append(snapshot(k, result))
        obs, _, terminated, truncated, info = world.step(result.control)
        controls.append(result.control.as_array())
        states.append(world.state.copy())
        obst.append(world.obstacles.positions.copy())
        clearance.append(info["clearance"])
        unscored |= world.unscored
        bar.update(1)
        if info["collision"]:
            outcome = "collision"
        if terminated or truncated:
            break
    bar.close()
    if outcome != "collision" and world.goal_distance() <= scenario.world.goal_tolerance:
        outcome = "reached"
    psi_ref.append(psi_ref[-1] if psi_ref else float(world.state[2]))
    kk = len(controls)
    return EpisodeLog(
        dt=scenario.world.dt,
        robot_radius=scenario.world.robot.radius,
        goal=tuple(scenario.world.goal),  # type: ignore[arg-type]
        time=np.asarray(np.arange(kk + 1) * scenario.world.dt, dtype=float),
        states=np.array(states),
        psi_ref=np.array(psi_ref),
        controls=np.array(controls).reshape(kk, 2),
        obstacle_positions=np.array(obst).reshape(kk + 1, j, 2),
        obstacle_radii=world.obstacles.radii.copy(),
        pred_mean=pred_mean[:kk],
        pred_cov=pred_cov[:kk],
        planned_states=planned[:kk],
        risk=np.array(risk),
        cost_terms={name: np.array(v) for name, v in terms.items()},
        solve_ms=np.array(timings["solve_ms"]),
        predict_ms=np.array(timings["predict_ms"]),
        map_ms=np.array(timings["map_ms"]),
        total_ms=np.array(timings["total_ms"]),
        status=statuses,
        clearance=np.array(clearance),
        static_obstacles=world.static_map.specs,
        world_size=tuple(scenario.world.size),  # type: ignore[arg-type]
        outcome=outcome,
        snapshots=snaps,
        meta={
            "scenario": scenario.name,
            "seed": scenario.seed if seed is None else seed,
            "solver": scenario.planner.solver.type,
            "predictor": predictor,
            "goal_tolerance": scenario.world.goal_tolerance,
            "v_min": cfg_p.v_min,
            "v_max": cfg_p.v_max,
            "w_max": cfg_p.w_max,
            "unscored_contacts": int(unscored.sum()),  # obstacles that appeared in contact (World.unscored)
        },
    )
