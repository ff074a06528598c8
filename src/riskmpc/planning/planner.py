"""The public planner: ``Planner(cfg).plan(observation) -> PlanResult``.

One call runs steps 2-6 of the paper's loop (section 3), and nothing else is done here: perceive (predict the
obstacles (10)-(14), update the occupancy grid (15), gather the problem data (33); ``perceive``), solve the
Risk-Aware MPC (26)-(33) (``riskmpc.planning.solvers``), validate the plan, fall back if needed, and return
the first control (34) with the cost report (``riskmpc.planning.report``). It never imports the simulator
or matplotlib.

Failure is explicit: if a solve fails (not converged, infeasible, non-finite, or raised) the planner retries
once from a reset warm start, if enough of the step's time budget is left; if that fails too it applies a safe
braking command (v_cmd = 0 or v_min, w_cmd -> 0 within the angular-acceleration limit) and reports
``PlanStatus.FALLBACK``. With ``solver.strict = True`` it raises ``PlanningError`` instead.

Real time (``docs/realtime.md``): the budget ``solver.max_solve_ms`` runs from the start of ``plan`` and covers
perception, every solve attempt and the fallback; a solver whose ``solve`` takes a keyword ``deadline`` gets
the step's deadline (``time.perf_counter()`` seconds) and stops there. Solves run in one worker thread of the
planner: a solve that has not returned ``solver.hang_ms`` after the deadline is abandoned (the step brakes,
``FALLBACK``, WARNING), and so is every step while it still runs. ``warm_up()`` builds, compiles and loads
ahead of time what a solver would otherwise build in its first steps.
"""

from __future__ import annotations

import inspect
import logging
import threading
import time
import weakref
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
from riskmpc.types import Control, Observation, PlanResult, PlanStatus, RangeScan, RobotState, Track

_log = logging.getLogger(__name__)  # "riskmpc.planning.planner": fallbacks at WARNING, time limits at INFO

__all__ = ["RETRY_FRACTION", "Planner", "PlanningError", "warm_up_observation"]

#: a reset retry starts only while at least this fraction of ``solver.max_solve_ms`` is left in the step
RETRY_FRACTION = 0.25


class PlanningError(RuntimeError):
    """Raised in strict mode when no valid plan could be found."""


class _Worker:
    """The state shared by a ``_SolveThread`` and its thread (the thread holds this, not the owner, so that
    the thread ends when its owner is collected)."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.job: Callable[[], SolveOutput] | None = None
        self.result: SolveOutput | BaseException | None = None
        self.busy = False
        self.stop = False


def _serve(w: _Worker) -> None:
    """The worker thread: run each job handed over in ``w.job``, leave its result (or exception) in
    ``w.result``, until ``w.stop``."""
    while True:
        with w.cond:
            w.cond.wait_for(lambda: w.job is not None or w.stop)
            if w.stop:
                return
            job, w.job = w.job, None
        result: SolveOutput | BaseException
        try:
            result = job()  # type: ignore[misc]
        except BaseException as exc:  # handed to the step that waits (or dropped if it stopped waiting)
            result = exc
        with w.cond:
            w.result, w.busy = result, False
            w.cond.notify_all()


class _SolveThread:
    """Runs the planner's solves in one daemon thread, so that a step can stop waiting for a solve that does
    not return. ``run(job, timeout)`` hands ``job`` over and waits up to ``timeout`` s: (True, its result or
    exception), or (False, None) if it did not finish in time (the job keeps running; while it does, ``busy``
    is True and ``run`` returns (False, None) at once). The wait costs a thread hand-over (tens of
    microseconds); the solve itself runs as it would in the calling thread (CasADi and numba release nothing
    they would not release anyway)."""

    def __init__(self) -> None:
        self._w = _Worker()
        self._thread: threading.Thread | None = None
        weakref.finalize(self, _SolveThread._stop, self._w)

    @staticmethod
    def _stop(w: _Worker) -> None:
        with w.cond:
            w.stop = True
            w.cond.notify_all()

    @property
    def busy(self) -> bool:
        return self._w.busy

    def run(self, job: Callable[[], SolveOutput], timeout: float) -> tuple[bool, SolveOutput | BaseException | None]:
        w = self._w
        with w.cond:
            if w.busy:
                return False, None
            if self._thread is None:
                self._thread = threading.Thread(target=_serve, args=(w,), name="riskmpc-solve", daemon=True)
                self._thread.start()
            w.job, w.result, w.busy = job, None, True
            w.cond.notify_all()
            if not w.cond.wait_for(lambda: not w.busy, max(0.0, timeout)):
                return False, None
            result, w.result = w.result, None
            return True, result


def _takes_deadline(solver: object) -> bool:
    """Whether ``solver.solve`` accepts the keyword ``deadline`` (the built-in solvers do; a user's solver of
    the older protocol, ``solve(data, guess)``, is called without it)."""
    try:
        params = inspect.signature(solver.solve).parameters  # type: ignore[attr-defined]
    except (TypeError, ValueError, AttributeError):
        return False
    return "deadline" in params or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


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
        self._deadline_kw = _takes_deadline(self.solver)
        self._thread = _SolveThread()
        self._hung_since: float | None = None  # obs.time of the step whose solve was abandoned, while it runs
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

    def warm_up(self, obs: Observation | None = None, timeout: float | None = None) -> bool:
        """Build, compile and load ahead of time what the solver would otherwise build in a planning step:
        plans ``obs`` (default: a small crowd, ``warm_up_observation``) once, waits until the solver's
        compiled code is loaded (``Solver.wait_until_compiled``, up to ``timeout`` s), plans it again on the
        loaded code, then ``reset()``. Returns whether the solver now runs compiled code (False for the sampling
        solvers, which have nothing to compile: their kernels are compiled at construction). Part of the
        real-time contract (``docs/realtime.md``): after it, the solver meets no new build in a step whose
        problem has the layout of ``obs`` (the NLP solvers build one NLP per number of obstacle and static
        constraint slots; the warm-up observation fills them all)."""
        obs = warm_up_observation(self.cfg) if obs is None else obs
        self.plan(obs)
        compiled = bool(self.solver.wait_until_compiled(timeout))
        self.plan(obs)
        self.reset()
        return compiled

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
        budget_s = cfg.solver.max_solve_ms / 1e3
        deadline = t_start + budget_s  # the whole step's: perception, every attempt, the fallback
        solve_ms = 0.0
        faults: list[str] = []  # attempts that raised or returned an unusable plan
        for label, make_guess in starts:
            if label == "reset" and attempts and deadline - time.perf_counter() < RETRY_FRACTION * budget_s:
                attempts.append(_attempt(label, "no time left for a retry", False))
                break
            guess = make_guess()
            res = self._solve(data, guess, deadline, obs.time)
            solve_ms += res.solve_ms
            fault = _plan_fault(res, cfg) if res.success else None
            valid = res.success and fault is None
            if fault is not None:
                res.message = f"{res.message}; {fault}"
            if not valid and (res.success or res.message.startswith("raised ")):
                faults.append(f"{label}: {res.message}")
            attempts.append(_attempt(label, res.message, valid, res))
            if valid:
                out = res
                if label == "reset" and self._prev is not None:
                    status = PlanStatus.RECOVERED
                break
            if self._thread.busy:  # abandoned: no retry while it runs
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
            if faults:
                _log.warning("t=%.2f s: solver %s failed (%s); recovered from a reset warm start", obs.time,
                             self.solver.name, "; ".join(faults))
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

    def _solve(self, data: ProblemData, guess: Guess, deadline: float, now: float) -> SolveOutput:
        """One solve attempt in the worker thread, waited for until ``solver.hang_ms`` after ``deadline``: its
        output, or a failed one naming what went wrong (raised, abandoned, still running)."""
        cfg = self.cfg
        solver = self.solver
        if self._deadline_kw:
            def job() -> SolveOutput:
                return solver.solve(data, guess, deadline=deadline)
        else:
            def job() -> SolveOutput:
                return solver.solve(data, guess)
        was_hung = self._hung_since
        t0 = time.perf_counter()
        done, res = self._thread.run(job, deadline - t0 + cfg.solver.hang_ms / 1e3)
        waited_ms = (time.perf_counter() - t0) * 1e3
        if not done:
            if cfg.solver.strict:
                raise PlanningError(f"solver {solver.name} did not return within {cfg.solver.hang_ms:.0f} ms "
                                    f"after the step's deadline")
            if was_hung is None:
                self._hung_since = now
                _log.warning("t=%.2f s: solver %s has not returned %.0f ms after the step's deadline; abandoned "
                             "(braking until it returns)", now, solver.name, cfg.solver.hang_ms)
                return SolveOutput(False, guess.states, guess.controls, "abandoned: did not return in time",
                                   solve_ms=waited_ms)
            return SolveOutput(False, guess.states, guess.controls,
                               f"solver still running the solve abandoned at t={was_hung:.2f} s", solve_ms=waited_ms)
        if was_hung is not None:
            self._hung_since = None
            _log.warning("t=%.2f s: solver %s returned from the solve abandoned at t=%.2f s", now, solver.name,
                         was_hung)
        if isinstance(res, Exception):  # a solver must never crash the loop
            if cfg.solver.strict:
                raise PlanningError(f"solver {solver.name} raised: {res}") from res
            return SolveOutput(False, guess.states, guess.controls, f"raised {type(res).__name__}: {res}",
                               solve_ms=waited_ms)
        if isinstance(res, BaseException):  # KeyboardInterrupt, SystemExit: not the solver's failure
            raise res
        if not isinstance(res, SolveOutput):
            return SolveOutput(False, guess.states, guess.controls,
                               f"returned a {type(res).__name__}, not a SolveOutput", solve_ms=waited_ms)
        return res


def _plan_fault(res: SolveOutput, cfg: PlannerConfig) -> str | None:
    """What makes a solver's reported success unusable (None: nothing): plans of the wrong shape or with
    non-finite numbers."""
    n = cfg.prediction_horizon
    if np.shape(res.controls) != (n, 2) or np.shape(res.states) != (n + 1, 5):
        return f"plan of shapes {np.shape(res.states)}, {np.shape(res.controls)} (want {(n + 1, 5)}, {(n, 2)})"
    if not (np.all(np.isfinite(res.controls)) and np.all(np.isfinite(res.states))):
        return "non-finite plan"
    return None


def _attempt(label: str, message: str, ok: bool, res: SolveOutput | None = None) -> dict[str, Any]:
    """The diagnostics entry of one solve attempt."""
    extra = {} if res is None else res.extra
    return {"start": label, "message": message, "iterations": 0 if res is None else res.iterations, "ok": ok,
            "solve_ms": 0.0 if res is None else res.solve_ms,
            "parameters_ms": float(extra.get("parameters_ms", 0.0)),
            "library_ms": float(extra.get("library_ms", 0.0)),
            # the solver's own timings (ms) beyond these, e.g. the crowd solver's lattice_ms and round_ms
            "timing": {k: float(v) for k, v in extra.items()
                       if k.endswith("_ms") and k not in ("parameters_ms", "library_ms") and isinstance(v, float)}}


def warm_up_observation(cfg: PlannerConfig, obstacles: int = 16) -> Observation:
    """A small crowd for ``Planner.warm_up``: the robot at the centre of ``cfg.grid``'s window heading to a
    goal 4 m ahead, ``obstacles`` walkers on a ring of radius 1-3 m (three observations each, at 1 m/s) and a
    scan of 90 beams with a wall 1.5 m away on one side (static points)."""
    ox, oy = cfg.grid.origin
    cx, cy = ox + cfg.grid.size[0] / 2.0, oy + cfg.grid.size[1] / 2.0
    robot = RobotState(x=cx, y=cy, heading=0.0, v=0.5, w=0.0)
    times = np.array([-2.0, -1.0, 0.0]) * cfg.dt
    tracks = []
    for j in range(obstacles):
        a = 2.0 * np.pi * j / max(obstacles, 1)
        r = 1.0 + 2.0 * (j % 3) / 2.0
        p = np.array([cx + r * np.cos(a), cy + r * np.sin(a)])
        v = np.array([-np.sin(a), np.cos(a)])
        tracks.append(Track(id=j, times=times, positions=p + times[:, None] * v[None, :], radius=0.3))
    angles = np.linspace(-np.pi, np.pi, 90, endpoint=False)
    ranges = np.where(np.abs(angles - np.pi / 2) < 0.6, 1.5 / np.maximum(np.cos(angles - np.pi / 2), 0.5), 8.0)
    scan = RangeScan(angles=angles, ranges=ranges, max_range=8.0, pose=np.array([cx, cy, 0.0]))
    return Observation(time=0.0, robot=robot, goal=(cx + 4.0, cy), tracks=tracks, scan=scan)
