"""Risk-Aware MPC on acados (experimental): the NLP of the interior-point solvers as an acados OCP
(``riskmpc.planning.solvers.acados.ocp``), solved by real-time iterations (one SQP step with an HPIPM QP per
planning step) or by SQP; the parameters, the warm starts and the fallback candidates are the NLP's
(``NlpParameters``, ``best_rollout``), so both solve one problem.

Real-time iteration (``solver.acados_mode = "rti"``, Diehl et al. 2005): the shifted previous solution (and
its multipliers, shifted) is the linearisation point, the exact Hessian is convexified, one QP is solved per
planning step, so the step's time is bounded by construction. ``"sqp"``: full SQP (exact Hessian, merit
backtracking) up to ``solver.max_iter`` iterations and ``solver.tolerance``. acados weights each stage cost by
its time step; the solver sets that scaling to 1 (the NLP sums the stage costs).

The plan is the rollout of the returned controls: after one SQP step acados' states still carry dynamics
defects, and the robot drives the controls. A rollout that breaks a safety constraint by more than
``solver.acados_guard`` is followed by up to ``solver.acados_extra_iterations`` more steps from it (default
none) and then competes with the warm start and braking on the exact cost (26)-(27), safety penalty included,
as a time-limited interior-point solve does. On single problems SQP reaches IPOPT's plan
(``tests/test_acados.py``), so the formulation is the NLP's; its closed-loop results are in
``benchmarks/README.md``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from riskmpc.config import AcadosOptions, PlannerConfig, solver_options
from riskmpc.install.acados import AcadosUnavailable, load_template
from riskmpc.model.limits import clip_controls
from riskmpc.planning.costs.oracle import ExactSymbolicCosts
from riskmpc.planning.problem import ProblemData
from riskmpc.planning.risk import safety_violation
from riskmpc.planning.solvers.acados.ocp import STATUS, AcadosOcp, check_options, stage_parameters
from riskmpc.planning.solvers.base import Guess, SolveOutput, best_rollout, deadline_passed
from riskmpc.planning.solvers.nlp.family import NlpFamily, symbolic_costs
from riskmpc.planning.solvers.nlp.layout import Layout
from riskmpc.planning.solvers.nlp.parameters import NlpParameters
from riskmpc.types import FloatArray

__all__ = ["AcadosSolver"]


class AcadosSolver:
    """Gradient-based Risk-Aware MPC on acados: the NLP of ``IpoptSolver`` as an OCP, solved by one real-time
    iteration per step (``solver.acados_mode = "rti"``) or by SQP (``"sqp"``). See the module docstring."""

    name = "acados"
    plugin = "acados"

    def __init__(self, cfg: PlannerConfig, obstacle_capacity: int = 8, static_capacity: int | None = None) -> None:
        self.cfg = cfg
        self.options = solver_options(cfg, AcadosOptions)
        self.n = cfg.prediction_horizon
        self.params = NlpParameters(cfg, obstacle_capacity, static_capacity, slack_states=True)
        self.window = self.params.window
        # the CasADi twin of the OCP (``symbolic_costs``): the IPOPT NLP of the same layout, never solved
        self.twin = NlpFamily(cfg, self.window, "ipopt")
        self.oracle = ExactSymbolicCosts(cfg)
        self.last_stats: dict[str, Any] = {}
        # the kernels of a solve and the stage rows, through the calls a solve makes
        data, guess, p, lay = self.params.warm_up()
        self._first_layout = lay  # the layout of every problem within the capacities
        stage_parameters(p, lay, data.x0, self.window.patches(data, guess.states[:, :2]))
        template = load_template()  # fail now, with the installation hint, not at the first solve
        check_options(template, self.options.acados_options)
        self.mode = self.options.acados_mode
        self._ocps: dict[Layout, AcadosOcp] = {}
        self._ocp_errors: dict[Layout, AcadosUnavailable] = {}
        self._ocp: AcadosOcp | None = None
        self._ocp_builds = 0

    # ------------------------------------------------------------------ the solver protocol
    def restart(self) -> None:
        """Nothing to restart: the solver is deterministic (acados keeps its multipliers per layout)."""

    def wait_until_compiled(self, timeout: float | None = None, fastest: bool = True) -> bool:
        """acados solvers are compiled when first needed (synchronously); called before any solve, this builds
        (or loads from the cache) the OCP of the solver's capacities now, so that no later solve of a problem
        within them builds one. Returns whether a compiled OCP is loaded (False if building failed: the error
        is raised again by the first solve). ``timeout`` and ``fastest`` have no effect (the build blocks)."""
        if self._ocp is None:
            try:
                self._get_ocp(self._first_layout)
            except AcadosUnavailable:
                return False
        return self._ocp is not None

    @property
    def compiled(self) -> bool:
        return self._ocp is not None

    @property
    def variant(self) -> str:
        return f"acados-{self.mode}"

    @property
    def codegen_error(self) -> str | None:
        return self.twin.codegen_error

    @property
    def builds(self) -> int:
        """How many OCPs (and CasADi twins) were built."""
        return self._ocp_builds + self.twin.builds

    def symbolic_costs(
        self, data: ProblemData, states: FloatArray, controls: FloatArray, smooth: bool = True
    ) -> dict[str, float]:
        """CasADi cost terms at a given trajectory (``riskmpc.planning.solvers.nlp.family.symbolic_costs``): the
        OCP's terms are its IPOPT twin's."""
        return symbolic_costs(self.params, self.twin, self.oracle, data, states, controls, smooth)

    # ------------------------------------------------------------------ solve
    def _get_ocp(self, lay: Layout) -> AcadosOcp:
        ocp = self._ocps.get(lay)
        if ocp is None:
            failed = self._ocp_errors.get(lay)
            if failed is not None:  # a build that failed is not retried at every step
                raise failed
            try:
                ocp = AcadosOcp(self.cfg, lay, self.window, self.mode)
            except AcadosUnavailable as exc:
                self._ocp_errors[lay] = exc
                raise
            self._ocps[lay] = ocp
            self._ocp_builds += 1
        self._ocp = ocp
        return ocp

    def _iterate(self, ocp: AcadosOcp, lay: Layout, data: ProblemData, states: FloatArray, controls: FloatArray
                 ) -> tuple[FloatArray, FloatArray]:
        """The OCP's (x, u) (N+1, 9), (N, 4) for states (N+1, 5) and controls (N, 2), slacks at their minimum:
        the IPOPT layout's decision vector (``pack``) cut into its uniform stages [x_k, u_k]."""
        n, ns = self.n, lay.ns
        z = self.params.pack(lay, data, states, controls, self.params.slack_guess(states) if ns else None)
        stages = z[: n * (ocp.nx + ocp.nu)].reshape(n, ocp.nx + ocp.nu)
        xs = np.vstack([stages[:, : ocp.nx], z[n * (ocp.nx + ocp.nu) :]])
        xs[0, :5] = data.x0  # x_0 is the measured state, whatever the guess starts from
        return xs, stages[:, ocp.nx :].copy()

    def solve(self, data: ProblemData, guess: Guess, deadline: float | None = None) -> SolveOutput:
        cfg = self.cfg
        if deadline is not None and time.perf_counter() >= deadline:  # nothing left: no iteration would fit
            return deadline_passed(data, guess, cfg, self.name)
        # RTI reads patches of the map table around its linearisation points (``AcadosOcp.local_map``): no table
        p, lay, t0, parameters_ms = self.params.timed_parameters(data, guess, table=self.mode != "rti")
        t_build = time.perf_counter()
        library_ms = 0.0
        ocp = self._get_ocp(lay)
        t_build = time.perf_counter() - t_build
        guard = self.options.acados_guard
        states, controls = guess.states, guess.controls
        iters, code, status = 0, 0, "not run"
        ok = finite = False
        slack = np.zeros(0)
        # Up to 1 + acados_extra_iterations steps, each from the rollout of the previous one: the plan is the
        # rollout of its controls (after one SQP step the states still carry dynamics defects, and the robot
        # drives the controls), so a step whose rollout breaks a safety constraint by more than ``guard`` is
        # followed by another from that rollout, and the last one competes with the warm start and braking on
        # the exact cost, as a time-limited solve does.
        for attempt in range(1 + self.options.acados_extra_iterations):
            xs, us = self._iterate(ocp, lay, data, states, controls)
            if not np.all(np.isfinite(xs)):  # a non-finite guess: no linearisation point (nor map patches)
                status = "non-finite linearisation point"
                break
            if ocp.local_map:  # the map patches follow the linearisation point
                t_par = time.perf_counter()
                ocp.set_params(p, data.x0, self.window.patches(data, xs[:, :2]))
                parameters_ms += (time.perf_counter() - t_par) * 1e3
            elif attempt == 0:
                ocp.set_params(p, data.x0)
            ocp.set_iterate(xs, us)
            if attempt == 0:  # a shifted previous solution carries (empty) multipliers: acados keeps the real ones
                ocp.shift_multipliers(warm=guess.lam_g is not None, shift=self.options.acados_shift_multipliers)
            t_call = time.perf_counter()
            code = ocp.solve()
            library_ms += (time.perf_counter() - t_call) * 1e3
            us = ocp.read_controls()
            iters += ocp.iterations()
            status = STATUS.get(code, f"status {code}")
            finite = bool(np.all(np.isfinite(us)))
            # RTI: one step from the guess is its result; SQP may stop at its iteration limit with a usable iterate
            ok = code == 0 or (code == 2 and self.mode == "sqp")
            if not (ok and finite):
                if attempt > 0:  # a failed extra step: the previous step's rollout stands
                    ok, finite, code = True, True, 0
                    status = f"{status} in extra step {attempt}"
                else:
                    controls = us[:, :2]
                break
            controls, states = clip_controls(us[:, :2], data.x0, cfg)
            slack = safety_violation(states[None], data, cfg)[0]
            if not slack.size or float(slack.max()) <= guard:
                break
        if ok and finite and slack.size and float(slack.max()) > guard:
            states, controls, how, slack = best_rollout(data, guess, controls, cfg, states)
            status = f"{status}; best rollout ({how})"
        elapsed = time.perf_counter() - t0 - t_build
        # "rollout": the plan is clip_controls' rollout of its controls from x0 (the planner does not project
        # it again: the projection is idempotent)
        extra: dict[str, Any] = {"rollout": bool(ok and finite), "dropped_constraints": self.params.dropped,
                                 "compiled": self.variant,
                                 "plugin": self.plugin, "build_ms": ocp.build_ms if ocp.compiled_now else 0.0,
                                 "acados_status": code, "parameters_ms": parameters_ms, "library_ms": library_ms}
        ocp.compiled_now = False
        self.last_stats = {"iter_count": iters, "return_status": status, "success": ok}
        return SolveOutput(
            success=bool(ok and finite),
            states=states.copy(),
            controls=controls.copy(),
            message=status,
            iterations=iters,
            solve_ms=(time.perf_counter() - t0) * 1e3,
            time_limited=elapsed * 1e3 > cfg.solver.max_solve_ms,
            max_slack=float(np.max(slack)) if slack.size else 0.0,
            lam_g=np.zeros(0),
            lam_x=np.zeros(0),
            extra=extra,
        )
