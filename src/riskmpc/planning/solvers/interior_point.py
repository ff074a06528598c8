"""Gradient-based Risk-Aware MPC: the stage-wise CasADi NLP (``riskmpc.planning.solvers.nlp``) solved by an
interior point, IPOPT (MUMPS) or fatrop (a Riccati recursion over the stages; it ships with CasADi).

Primal and dual warm start from the shifted previous solution (fatrop starts from the primal guess only).
Time budget ``solver.max_solve_ms`` (``riskmpc.planning.solvers.nlp.budget``): a solve that runs out of time
or iterations returns the best dynamically feasible rollout (of the iterate's controls, the warm start and
braking, the one with the lowest exact cost, safety penalty included) with ``time_limited`` set, so a step
never stalls the robot.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from riskmpc.config import NlpSolverOptions, PlannerConfig, solver_options
from riskmpc.planning.costs.oracle import ExactSymbolicCosts
from riskmpc.planning.problem import ProblemData
from riskmpc.planning.solvers.base import Guess, SolveOutput, best_rollout, deadline_passed
from riskmpc.planning.solvers.nlp.budget import TimeBudget
from riskmpc.planning.solvers.nlp.family import NlpFamily, symbolic_costs
from riskmpc.planning.solvers.nlp.parameters import NlpParameters
from riskmpc.planning.solvers.nlp.stage import StageNlp
from riskmpc.types import FloatArray

__all__ = ["FatropSolver", "InteriorPointSolver", "IpoptSolver"]


class InteriorPointSolver:
    """The stage NLP solved by the CasADi plugin ``plugin``: its parameters (``params``), its NLPs by layout
    with their compiled libraries (``nlps``) and the time budget. See the module docstring."""

    name = "interior-point"
    plugin = "ipopt"
    uses_duals = True  # the solver warm-starts from lam_x0 / lam_g0
    slack_states = True  # the NLP layout (``riskmpc.planning.solvers.nlp.layout``)

    def __init__(self, cfg: PlannerConfig, obstacle_capacity: int = 8, static_capacity: int | None = None) -> None:
        self.cfg = cfg
        self.n = cfg.prediction_horizon
        self.params = NlpParameters(cfg, obstacle_capacity, static_capacity, slack_states=self.slack_states)
        self.window = self.params.window
        self.nlps = NlpFamily(cfg, self.window, self.plugin)
        self.oracle = ExactSymbolicCosts(cfg)
        options = solver_options(cfg, NlpSolverOptions)
        self.budget = TimeBudget(options.max_solve_ms, options.max_iter)
        self.last_stats: dict[str, Any] = {}
        # the layout of every problem within the capacities: the NLP ``wait_until_compiled`` prepares
        self._first_layout = self.params.warm_up()[3]

    # ------------------------------------------------------------------ the solver protocol
    def restart(self) -> None:
        """Nothing to restart: the solver is deterministic."""

    def wait_until_compiled(self, timeout: float | None = None, fastest: bool = True) -> bool:
        """Compile the current NLP now and wait for it (``NlpFamily.wait_until_compiled``): called right after
        construction, the NLP of the solver's capacities (every problem with at most ``obstacle_capacity``
        obstacles and ``static_capacity`` static points) is built and compiled, so that no later solve of
        such a problem builds, compiles or loads code. ``timeout`` (s): None waits for the compiler."""
        return self.nlps.wait_until_compiled(timeout, fastest, self._first_layout)

    @property
    def variant(self) -> str:
        """How the current NLP runs: "vm" (CasADi virtual machine), "calls" or "inline" (compiled)."""
        return self.nlps.variant

    @property
    def codegen_error(self) -> str | None:
        return self.nlps.codegen_error

    @property
    def compiled(self) -> bool:
        return self.nlps.current is not None and self.nlps.current.compiled

    @property
    def builds(self) -> int:
        """How many NLPs (layouts) were built."""
        return self.nlps.builds

    # ------------------------------------------------------------------ diagnostics
    def symbolic_costs(
        self, data: ProblemData, states: FloatArray, controls: FloatArray, smooth: bool = True
    ) -> dict[str, float]:
        """CasADi cost terms at a given trajectory (``riskmpc.planning.solvers.nlp.family.symbolic_costs``)."""
        return symbolic_costs(self.params, self.nlps, self.oracle, data, states, controls, smooth)

    # ------------------------------------------------------------------ solve
    def solve(self, data: ProblemData, guess: Guess, deadline: float | None = None) -> SolveOutput:
        cfg = self.cfg
        if deadline is not None and time.perf_counter() >= deadline:  # nothing left: no iteration would fit
            return deadline_passed(data, guess, cfg, self.name)
        p, lay, t0, parameters_ms = self.params.timed_parameters(data, guess)
        t_build = time.perf_counter()
        nlp = self.nlps.get(lay)
        self.nlps.maybe_compile(nlp)
        t_build = time.perf_counter() - t_build  # building (once per layout) is not part of the budget model
        self.nlps.solved(lay)
        slack0 = self.params.slack_guess(guess.states) if lay.ns else None
        a = nlp.args
        a["x0"][:] = self.params.pack(lay, data, guess.states, guess.controls, slack0)
        a["p"][:] = p
        fixed = np.concatenate([data.x0, data.u_prev, np.zeros(lay.nx(0) - 7)])
        a["lbx"][: lay.nx(0)] = fixed
        a["ubx"][: lay.nx(0)] = fixed
        # fatrop (CasADi 3.8) starts from the primal guess only and initialises its multipliers itself (same
        # iterates with or without lam_x0 / lam_g0): the dual shift is only done for IPOPT
        lam_g0, lam_x0 = nlp.shift_duals(guess.lam_g, guess.lam_x) if self.uses_duals else (None, None)
        if lam_g0 is not None and lam_x0 is not None:
            a["lam_g0"][:] = lam_g0
            a["lam_x0"][:] = lam_x0
        else:
            a["lam_g0"].fill(0.0)
            a["lam_x0"].fill(0.0)
        n = self.n
        t_call = time.perf_counter()
        try:
            stats = nlp.call()
        except RuntimeError as exc:  # CasADi raises on evaluation errors (NaN in the model, ...)
            return SolveOutput(False, np.zeros((n + 1, 5)), np.zeros((n, 2)), f"{self.name} error: {exc}",
                               solve_ms=(time.perf_counter() - t0) * 1e3,
                               extra={"parameters_ms": parameters_ms,
                                      "library_ms": (time.perf_counter() - t_call) * 1e3})
        res = nlp.res
        t_done = time.perf_counter()
        self.last_stats = stats
        self._budget_iterations(nlp, t_done - t_call, int(stats.get("iter_count", 0)), t_call - t0 - t_build)
        z = res["x"].copy()
        states, controls, slack = self.params.unpack(lay, z)
        status = str(stats.get("return_status", "unknown"))
        iters = int(stats.get("iter_count", 0))
        ok = bool(stats.get("success", False)) or status in ("Solved_To_Acceptable_Level",)
        elapsed = time.perf_counter() - t0 - t_build
        out_of_time = status in ("Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded") or (
            elapsed * 1e3 > cfg.solver.max_solve_ms)
        out_of_iter = status == "Maximum_Iterations_Exceeded" or (not ok and iters >= nlp.max_iter)
        finite = bool(np.all(np.isfinite(z)))
        g = res["g"]
        viol = float(np.max(np.maximum(nlp.lbg - g, 0.0) + np.maximum(g - nlp.ubg, 0.0))) if g.size else 0.0
        lbx, ubx = a["lbx"], a["ubx"]
        bviol = float(np.max(np.maximum(lbx - z, 0.0) + np.maximum(z - ubx, 0.0))) if finite else math.inf
        feasible = finite and max(viol, bviol) < 1e-4
        extra: dict[str, Any] = {"constraint_violation": viol, "dropped_constraints": self.params.dropped,
                                 "compiled": nlp.variant, "plugin": self.plugin, "build_ms": t_build * 1e3,
                                 "parameters_ms": parameters_ms, "library_ms": (t_done - t_call) * 1e3}
        time_limited = False
        if not (ok and feasible) and (out_of_time or out_of_iter):
            # budget exhausted: the best dynamically feasible rollout of the iterate, the warm start and braking
            states, controls, how, slack = best_rollout(data, guess, controls if finite else None, cfg)
            time_limited, ok, feasible = True, True, True
            status = f"{status}; best rollout ({how})"
        elif ok and feasible and out_of_time:
            time_limited = True
        return SolveOutput(
            success=bool(ok and feasible),
            states=states,
            controls=controls,
            message=status,
            iterations=iters,
            solve_ms=(time.perf_counter() - t0) * 1e3,
            time_limited=time_limited,
            max_slack=float(np.max(slack)) if slack.size else 0.0,
            lam_g=res["lam_g"].copy(),
            lam_x=res["lam_x"].copy(),
            extra=extra,
        )

    def _budget_iterations(self, nlp: StageNlp, seconds: float, iterations: int, setup: float) -> None:
        """Keep (setup + max_iter x time per iteration) within the budget ``max_solve_ms`` (``TimeBudget``)."""
        limit = self.budget.limit(nlp.max_iter, seconds, iterations, setup)
        if limit != nlp.max_iter:
            nlp.set_max_iter(limit)


class IpoptSolver(InteriorPointSolver):
    """Gradient-based Risk-Aware MPC: the stage-wise CasADi NLP solved by IPOPT (MUMPS)."""

    name = "ipopt"
    plugin = "ipopt"


class FatropSolver(InteriorPointSolver):
    """Gradient-based Risk-Aware MPC: the same NLP as ``IpoptSolver``, solved by fatrop, an interior point
    that factorises the KKT system by a Riccati recursion over the stages (it ships with CasADi). It starts
    from the primal guess only and initialises its multipliers itself; its NLP keeps the safety slacks as
    controls (``riskmpc.planning.solvers.nlp.layout``)."""

    name = "fatrop"
    plugin = "fatrop"
    uses_duals = False
    slack_states = False
