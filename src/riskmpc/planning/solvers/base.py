"""What every MPC solver is: ``solve(ProblemData, Guess) -> SolveOutput``, never raising on a failed solve (the
planner decides what to do), and the warm starts and the fallback candidates the solvers share."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from riskmpc.config import PlannerConfig
from riskmpc.model.limits import brake_plan, clip_controls
from riskmpc.planning.costs import evaluate_costs
from riskmpc.planning.problem import ProblemData
from riskmpc.planning.risk import safety_violation
from riskmpc.types import FloatArray

__all__ = [
    "Guess", "NothingToCompile", "SolveOutput", "Solver", "best_rollout", "cold_guess", "deadline_passed",
    "rollout_output", "shifted_guess",
]


@dataclass
class Guess:
    """Initial guess: controls (N, 2) and states (N+1, 5); optional multipliers of the previous solve."""

    controls: FloatArray
    states: FloatArray
    lam_g: FloatArray | None = None
    lam_x: FloatArray | None = None


@dataclass
class SolveOutput:
    """One solve's plan: states (N+1, 5), controls (N, 2), whether it succeeded and how (``message``,
    ``iterations``, ``time_limited``: the budget ran out and the plan is the best rollout found), the largest
    safety slack, the multipliers for the next warm start and solver-specific ``extra`` diagnostics."""

    success: bool
    states: FloatArray
    controls: FloatArray
    message: str
    iterations: int = 0
    solve_ms: float = 0.0
    time_limited: bool = False
    max_slack: float = 0.0
    lam_g: FloatArray | None = None
    lam_x: FloatArray | None = None
    extra: dict[str, Any] = field(default_factory=dict)


class Solver(Protocol):
    """An MPC solver of the planner (``riskmpc.planning.solvers.make_solver`` builds one by name).

    ``restart()`` puts its state back as built (the sampling solver's random generator; nothing for the
    others); ``wait_until_compiled`` blocks until a compiled solver is loaded where there is one to compile
    (False: none); ``variant`` says how it runs ("vm", "calls", "inline", "acados-rti", ... or None) and
    ``codegen_error`` why it could not compile, if so.

    ``deadline`` is the planning step's deadline (``time.perf_counter()`` seconds; None: ``max_solve_ms``
    from the start of the solve): the solve returns its best plan by then, as a time-limited one if it had to
    stop early (``docs/realtime.md``). The planner passes it to a solver whose ``solve`` takes it."""

    name: str
    cfg: PlannerConfig

    def solve(self, data: ProblemData, guess: Guess, deadline: float | None = None) -> SolveOutput: ...

    def restart(self) -> None: ...

    def wait_until_compiled(self, timeout: float | None = None, fastest: bool = True) -> bool: ...

    @property
    def variant(self) -> str | None: ...

    @property
    def codegen_error(self) -> str | None: ...


def rollout_output(states: FloatArray, controls: FloatArray, cost: float, data: ProblemData, cfg: PlannerConfig, *,
                   t0: float, message: str, iterations: int, time_limited: bool,
                   extra: dict[str, Any] | None = None) -> SolveOutput:
    """The ``SolveOutput`` of a sampling solver's chosen rollout (``states`` (N+1, 5), ``controls`` (N, 2) of
    total ``cost``), started at ``time.perf_counter()`` = ``t0``: a success if the cost and states are finite,
    with the largest safety slack (29)/(30) of the rollout on ``data``."""
    ok = bool(np.isfinite(cost) and np.all(np.isfinite(states)))
    slack = safety_violation(states[None], data, cfg)[0]
    return SolveOutput(
        success=ok,
        states=states,
        controls=controls,
        message=message if ok else "no finite rollout",
        iterations=iterations,
        solve_ms=(time.perf_counter() - t0) * 1e3,
        time_limited=time_limited,
        max_slack=float(slack.max()) if slack.size else 0.0,
        extra={"cost": cost, **(extra or {})},
    )


class NothingToCompile:
    """The ``Solver`` members of a solver without generated code (the sampling solvers): ``restart`` reseeds
    its random generator with ``options.seed``; nothing to wait for, no variant, no codegen error."""

    options: Any
    rng: np.random.Generator

    def restart(self) -> None:
        """The random generator as built (seeded with ``solver.seed``)."""
        self.rng = np.random.default_rng(self.options.seed)

    def wait_until_compiled(self, timeout: float | None = None, fastest: bool = True) -> bool:
        """Nothing to compile (the rollouts and costs are compiled kernels): False."""
        return False

    @property
    def variant(self) -> str | None:
        return None

    @property
    def codegen_error(self) -> str | None:
        return None


def deadline_passed(data: ProblemData, guess: Guess, cfg: PlannerConfig, name: str) -> SolveOutput:
    """The ``SolveOutput`` of a solve called after its deadline: the best rollout of the warm start and
    braking (``best_rollout``), time-limited, without running the solver."""
    t0 = time.perf_counter()
    states, controls, how, slack = best_rollout(data, guess, None, cfg)
    return SolveOutput(True, states, controls, f"{name}: deadline passed before the solve; best rollout ({how})",
                       solve_ms=(time.perf_counter() - t0) * 1e3, time_limited=True,
                       max_slack=float(np.max(slack)) if slack.size else 0.0, extra={"rollout": True})


def cold_guess(data: ProblemData, cfg: PlannerConfig) -> Guess:
    """A reset warm start: turn toward the goal at a moderate speed, rolled out through the model."""
    n = cfg.prediction_horizon
    bearing = math.atan2(data.goal[1] - data.x0[1], data.goal[0] - data.x0[0])
    err = math.atan2(math.sin(bearing - data.x0[2]), math.cos(bearing - data.x0[2]))
    u = np.zeros((n, 2))
    u[:, 0] = float(np.clip(0.5 * cfg.v_max, cfg.v_min, cfg.v_max))
    u[:, 1] = float(np.clip(err / max(n * cfg.dt, 1e-9) * 2.0, -cfg.w_max, cfg.w_max))
    u, x = clip_controls(u, data.x0, cfg)
    return Guess(controls=u, states=x)


def shifted_guess(prev: SolveOutput, data: ProblemData, cfg: PlannerConfig) -> Guess:
    """The previous solution shifted by one step (last control repeated), re-rolled from the new state."""
    u = np.vstack([prev.controls[1:], prev.controls[-1:]])
    u, x = clip_controls(u, data.x0, cfg)
    return Guess(controls=u, states=x, lam_g=prev.lam_g, lam_x=prev.lam_x)


def best_rollout(data: ProblemData, guess: Guess, controls: FloatArray | None, cfg: PlannerConfig,
                 states: FloatArray | None = None) -> tuple[FloatArray, FloatArray, str, FloatArray]:
    """(states, controls, which, slack) of the lowest exact cost (26)-(27) (safety penalty included) among the
    dynamically feasible rollouts of the warm start, the iterate's controls (if finite) and braking, in one
    batched evaluation; ``states``: the rollout of ``controls`` when they are ``clip_controls``' output already
    (not projected again). The plan of a solve that ran out of time or iterations, or whose plan breaks a
    safety constraint; the next solve warm-starts from the winner, braking included (braking as a candidate
    and as the next warm start was chosen on paired benchmark runs, ``benchmarks/README.md``)."""
    cands = [("warm start", *clip_controls(guess.controls, data.x0, cfg))]
    if controls is not None:
        cands.append(("iterate", *((controls, states) if states is not None else
                                   clip_controls(controls, data.x0, cfg))))
    cands.append(("brake", *brake_plan(data.x0, cfg, cfg.prediction_horizon)))  # the planner's fallback command
    xs = np.stack([c[2] for c in cands])
    split = safety_violation(xs, data, cfg, split=True)  # (candidates, N, 2)
    terms = evaluate_costs(xs, np.stack([c[1] for c in cands]), data, cfg, slacks=split)
    costs = np.sum(list(terms.values()), axis=0)  # (candidates,)
    best = int(np.argmin(costs))  # the first of equal costs: plans before braking
    how, u, x = cands[best]
    return x, u, how, split[best].max(axis=1)
