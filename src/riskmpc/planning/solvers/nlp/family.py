"""The stage NLPs of one solver, one per layout, built when first needed, and when to compile them to C.

With ``solver.codegen`` an NLP loads its compiled library from the cache when there is one; otherwise it
starts compiling in the background once it has been solved ``codegen_after`` times (the "calls" variant
first, quick to compile, then the faster "inline" one), and runs on the CasADi virtual machine until then.
"""

from __future__ import annotations

import time

import numpy as np

from riskmpc.config import NlpSolverOptions, PlannerConfig, solver_options
from riskmpc.planning.costs import COST_NAMES
from riskmpc.planning.costs.oracle import ExactSymbolicCosts
from riskmpc.planning.problem import ProblemData
from riskmpc.planning.solvers.nlp.budget import iteration_levels
from riskmpc.planning.solvers.nlp.codegen import codegen_cache_dir
from riskmpc.planning.solvers.nlp.layout import Layout
from riskmpc.planning.solvers.nlp.parameters import NlpParameters
from riskmpc.planning.solvers.nlp.stage import StageNlp
from riskmpc.planning.solvers.nlp.window import ReachWindow
from riskmpc.types import FloatArray

__all__ = ["NlpFamily", "symbolic_costs"]


class NlpFamily:
    """The ``plugin`` NLPs (ipopt, fatrop) of a configuration by layout; ``current`` the one last asked for,
    ``builds`` how many were built, ``codegen_error`` why compiling failed, if it did."""

    def __init__(self, cfg: PlannerConfig, window: ReachWindow, plugin: str) -> None:
        self.cfg, self.window, self.plugin = cfg, window, plugin
        self.options = solver_options(cfg, NlpSolverOptions)
        self.nlps: dict[Layout, StageNlp] = {}
        self.current: StageNlp | None = None
        self.solves: dict[Layout, int] = {}
        self.builds = 0
        self.codegen_error: str | None = None

    def get(self, lay: Layout) -> StageNlp:
        """The NLP of ``lay`` (built now if new, with its compiled library if the cache holds one)."""
        nlp = self.nlps.get(lay)
        if nlp is None:
            nlp = StageNlp(self.cfg, lay, self.window, self.plugin)
            self.nlps[lay] = nlp
            self.builds += 1
            if self.options.codegen:
                nlp.try_load(codegen_cache_dir(self.cfg))
        self.current = nlp
        return nlp

    def solved(self, lay: Layout) -> None:
        """Count a solve of the NLP of ``lay`` (``codegen_after`` solves start its compilation)."""
        self.solves[lay] = self.solves.get(lay, 0) + 1

    def maybe_compile(self, nlp: StageNlp, force: bool = False) -> None:
        """Load a newer compiled library of ``nlp``, or start compiling the next variant when it is due."""
        sc = self.options
        if not sc.codegen or nlp.variant == "inline" or nlp.compiling:
            return
        cache = codegen_cache_dir(self.cfg)
        if nlp.try_load(cache) and nlp.variant == "inline":
            return
        count = self.solves.get(nlp.lay, 0)
        if force or count >= sc.codegen_after:
            err = nlp.start_compile(cache)
            if err is not None:
                self.codegen_error = err

    def wait_until_compiled(self, timeout: float | None = None, fastest: bool = True,
                            layout: Layout | None = None) -> bool:
        """Compile the current NLP now (if codegen is on) and block until a library is loaded (with
        ``fastest``, the inline one). Before any solve the current NLP is the one of ``layout``, built now
        (from the cache's library if it holds one), so that a first solve of that layout neither builds nor
        compiles; then the solvers of every iteration limit the time budget may pick (``iteration_levels``)
        are built, so that no later solve of the NLP builds one (with codegen off too). Returns whether the
        solver now runs compiled code (False with codegen off, or when compiling is impossible:
        ``codegen_error`` says why, logged at WARNING). For start-up and benchmarks; a robot that does not
        call it gets its compiled code in the background."""
        if self.current is None and layout is not None:
            self.get(layout)
        nlp = self.current
        if nlp is None:
            return False
        if self.options.codegen:
            self._compile_now(nlp, timeout, fastest)
        # the solvers of the time budget's iteration limits, on the library now loaded
        nlp.bind_levels(iteration_levels(self.options.max_iter))
        return nlp.compiled

    def _compile_now(self, nlp: StageNlp, timeout: float | None, fastest: bool) -> None:
        deadline = None if timeout is None else time.monotonic() + timeout
        cache = codegen_cache_dir(self.cfg)
        while True:
            self.maybe_compile(nlp, force=True)
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            nlp.wait(left)
            if nlp.compile_error:
                self.codegen_error = nlp.compile_error
                break
            nlp.try_load(cache)
            if nlp.variant == "inline" or (nlp.compiled and not fastest) or not nlp.compile_started:
                break
            if deadline is not None and time.monotonic() >= deadline:
                break

    @property
    def variant(self) -> str:
        """How the current NLP runs: "vm" (CasADi virtual machine), "calls" or "inline" (compiled)."""
        return "vm" if self.current is None else self.current.variant


def symbolic_costs(params: NlpParameters, family: NlpFamily, oracle: ExactSymbolicCosts, data: ProblemData,
                   states: FloatArray, controls: FloatArray, smooth: bool = True) -> dict[str, float]:
    """CasADi cost terms at a given trajectory, by the names of ``COST_NAMES``. ``smooth=True``: the terms the
    NLP minimises (those of ``family``'s NLP); ``smooth=False``: the paper's exact piecewise forms, built
    symbolically (``oracle``; a cross-check of the NumPy costs)."""
    if smooth:
        p, lay = params.parameters(data)
        vals = family.get(lay).cost_values(params.pack(lay, data, states, controls), p)
    else:
        vals = np.asarray(oracle(data, states, controls)).ravel()
    return dict(zip(COST_NAMES, vals.tolist(), strict=True))
