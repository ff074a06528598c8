"""The public planner: ``Planner(cfg).plan(observation) -> PlanResult``.

One call runs steps 2-6 of the paper's loop (section 3), and nothing else is done here: perceive (predict the
obstacles (10)-(14), update the occupancy grid (15), gather the problem data (33); ``perceive``), solve the
Risk-Aware MPC (26)-(33) (``riskmpc.planning.solvers``), validate the plan, fall back if needed, and return
the first control (34) with the cost report (``riskmpc.planning.report``). It never imports the simulator
or matplotlib.

Failure is explicit: if a solve fails (not converged, infeasible, non-finite, or raised) the planner retries
once from a reset warm start; if that fails too it applies a safe braking command (v_cmd = 0 or v_min,
w_cmd -> 0 within the angular-acceleration limit) and reports ``PlanStatus.FALLBACK``. With
``solver.strict = True`` it raises ``PlanningError`` instead.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from riskmpc.config import PlannerConfig
from riskmpc.log import RiskSnapshot
from riskmpc.mapping.occupancy import OccupancyGridMap
from riskmpc.mapping.risk_map import risk_snapshot
from riskmpc.model.limits import brake_plan, clip_controls
from riskmpc.planning.perceive import begin_step, compile_kernels, problem_data
from riskmpc.planning.problem import ProblemData
from riskmpc.planning.report import CostReport, CostTerms, Diagnostics
from riskmpc.planning.solvers import Guess, SolveOutput, Solver, cold_guess, make_solver, shifted_guess
from riskmpc.prediction.base import Predictor
from riskmpc.prediction.online import OnlineCalibratedPredictor
from riskmpc.prediction.registry import make_predictor, online_calibrated
from riskmpc.types import Control, Observation, PlanResult, PlanStatus

_log = logging.getLogger(__name__)  # "riskmpc.planning.planner": fallbacks at WARNING, time limits at INFO

__all__ = ["Planner", "PlanningError"]


class PlanningError(RuntimeError):
    """Raised in strict mode when no valid plan could be found."""


class Planner:
    """Risk-Aware MPC planner. ``predictor`` and ``solver`` default to those named in ``cfg``."""

    def __init__(self, cfg: PlannerConfig, predictor: Predictor | None = None, solver: Solver | None = None) -> None:
        if not isinstance(cfg, PlannerConfig):
            raise ValueError(f"Planner needs a PlannerConfig (e.g. load_config(...).planner), got {type(cfg).__name__}")
        self.cfg = cfg
        # calibrated online (riskmpc.prediction.online) unless predictor.online_calibration.enabled is false
        self.predictor = online_calibrated(predictor, cfg) if predictor is not None else make_predictor(cfg)
        self.solver = solver if solver is not None else make_solver(cfg)
        self.grid = OccupancyGridMap(cfg.grid)
        compile_kernels()
        #: the problem data (33) of the latest ``plan`` (its state, prediction, static points and grid), for
        #: diagnostics and for running another solver on the same problem (``riskmpc bench-speed``)
        self.last_problem: ProblemData | None = None
        self.reset()

    def risk_snapshot(self, step: int, result: PlanResult) -> RiskSnapshot:
        """The risk map (16)-(18) of the planner's grid and ``result``'s prediction, for figures (the hook
        ``run_episode(..., snapshot=planner.risk_snapshot)``)."""
        return risk_snapshot(step, self.grid.as_grid(), result.prediction, self.cfg.risk)

    def reset(self) -> None:
        """Forget the warm start, the previous control, the occupancy grid and the last problem, and put the
        solver back as built (its random generator reseeded) and the predictor's online calibration: a new episode,
        planned as by a new planner."""
        self.solver.restart()
        if isinstance(self.predictor, OnlineCalibratedPredictor):
            self.predictor.reset()
        self._prev: SolveOutput | None = None
        self.last_problem = None
        self._u_prev = np.zeros(2)
        self.grid.reset()

    # ------------------------------------------------------------------ main entry
    def plan(self, obs: Observation) -> PlanResult:
        """Plan from one observation; returns the control to apply now and how it was obtained."""
        cfg = self.cfg
        t_start, prediction, self.grid, predict_ms, map_ms = begin_step(
            "Planner", obs, self.predictor, self.grid, cfg
        )
        t0 = time.perf_counter()
        data = problem_data(obs, prediction, self.grid.as_grid(), self._u_prev, cfg)
        self.last_problem = data
        map_ms += (time.perf_counter() - t0) * 1e3

        attempts: list[dict[str, Any]] = []
        status = PlanStatus.SOLVED
        out: SolveOutput | None = None
        starts: list[tuple[str, Callable[[], Guess]]] = []
        prev = self._prev
        if prev is not None:
            starts.append(("warm", lambda: shifted_guess(prev, data, cfg)))
        starts.append(("reset", lambda: cold_guess(data, cfg)))  # built only if the warm start fails
        solve_ms = 0.0
        for label, make_guess in starts:
            guess = make_guess()
            try:
                res = self.solver.solve(data, guess)
            except Exception as exc:  # a solver must never crash the loop
                if cfg.solver.strict:
                    raise PlanningError(f"solver {self.solver.name} raised: {exc}") from exc
                res = SolveOutput(False, guess.states, guess.controls, f"raised {type(exc).__name__}: {exc}")
            solve_ms += res.solve_ms
            valid = res.success and bool(np.all(np.isfinite(res.controls)) and np.all(np.isfinite(res.states)))
            attempts.append({"start": label, "message": res.message, "iterations": res.iterations,
                             "ok": valid, "solve_ms": res.solve_ms,
                             "parameters_ms": float(res.extra.get("parameters_ms", 0.0)),
                             "library_ms": float(res.extra.get("library_ms", 0.0))})
            if valid:
                out = res
                if label == "reset" and self._prev is not None:
                    status = PlanStatus.RECOVERED
                break

        if out is None:
            if cfg.solver.strict:
                raise PlanningError(f"no valid plan: {attempts}")
            controls, states = brake_plan(data.x0, cfg)
            status = PlanStatus.FALLBACK
            self._prev = None
            _log.warning("t=%.2f s: no valid plan from solver %s (%s); braking",
                         obs.time, self.solver.name, "; ".join(f"{a['start']}: {a['message']}" for a in attempts))
        else:
            # keep the plan inside the limits even if the solver returned a slightly infeasible iterate (a plan
            # that is the projection's rollout already, extra["rollout"], under these limits, would come back
            # unchanged; copied: the plan handed out is not the next warm start's memory)
            if out.extra.get("rollout") and self.solver.cfg is cfg:
                controls, states = out.controls.copy(), out.states.copy()
            else:
                controls, states = clip_controls(out.controls, data.x0, cfg)
            if out.time_limited:
                status = PlanStatus.TIME_LIMIT
                if _log.isEnabledFor(logging.INFO):
                    _log.info("t=%.2f s: solver %s stopped at its time budget (%.0f ms): %s",
                              obs.time, self.solver.name, cfg.solver.max_solve_ms, out.message)
            elif out.max_slack > 1e-3 and status is PlanStatus.SOLVED:
                status = PlanStatus.RELAXED
            self._prev = out

        report = CostReport(states, controls, data, cfg)
        u0 = controls[0]
        self._u_prev = u0.copy()
        total_ms = (time.perf_counter() - t_start) * 1e3
        diagnostics = {
            "predict_ms": predict_ms,
            "map_ms": map_ms,
            "solve_ms": solve_ms,
            "total_ms": total_ms,
            "attempts": attempts,
            # of solve_ms: the NLP parameters (risk inputs, constraint slots, map window) and the time inside the
            # solver library's call (IPOPT, fatrop, acados); the rest is packing, guards and results
            "parameters_ms": sum(a["parameters_ms"] for a in attempts),
            "library_ms": sum(a["library_ms"] for a in attempts),
            "iterations": sum(a["iterations"] for a in attempts),
            "max_slack": 0.0 if out is None else out.max_slack,
            "psi_ref": data.psi_ref,
            "static_points": data.static_xy,
            "solver": self.solver.name,
            "predictor": self.predictor.name,
        }
        return PlanResult(
            control=Control(v=float(u0[0]), w=float(u0[1])),
            status=status,
            states=states,
            controls=controls,
            prediction=prediction,
            cost_terms=CostTerms(report),
            diagnostics=Diagnostics(diagnostics, report),
        )
