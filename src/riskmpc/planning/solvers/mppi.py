"""The sampling solver: MPPI (Williams et al.) over control sequences, vectorised NumPy, evaluating the paper's
exact piecewise cost (``riskmpc.planning.costs``, safety penalty included); the limits (28) are enforced in
the rollout by projection (``riskmpc.model.dynamics.rollout_projected_batch``)."""

from __future__ import annotations

import math
import time

import numpy as np

from riskmpc.config import PlannerConfig, SamplingOptions, solver_options
from riskmpc.model.dynamics import rollout_projected_batch
from riskmpc.model.limits import brake_speed, clip_controls, reach_bound
from riskmpc.planning.costs import evaluate_costs
from riskmpc.planning.costs.map import MapRiskTable
from riskmpc.planning.problem import ProblemData
from riskmpc.planning.solvers.base import Guess, NothingToCompile, SolveOutput, rollout_output

__all__ = ["SamplingSolver"]


class SamplingSolver(NothingToCompile):
    """MPPI over control sequences with Gaussian perturbations, exact cost of (26)-(27) + safety penalty.

    ``samples`` rollouts per iteration, ``iterations`` refinements per call, importance weights
    exp(-(J - J_min) / temperature); the nominal sequence and the zero-velocity "brake" sequence are
    always among the candidates, and the best evaluated sequence is returned if it beats the weighted mean."""

    name = "sampling"

    def __init__(self, cfg: PlannerConfig) -> None:
        self.cfg = cfg
        self.n = cfg.prediction_horizon
        sc = self.options = solver_options(cfg, SamplingOptions)
        self.rng = np.random.default_rng(sc.seed)
        self.sigma = np.array([sc.noise_v, sc.noise_w])
        # buffers reused by every iteration of every solve (samples x horizon)
        self._cand = np.empty((sc.samples, self.n, 2))
        self._states = np.empty((sc.samples, self.n + 1, 5))

    def reseed(self, seed: int) -> None:
        """A new random generator seeded with ``seed``."""
        self.rng = np.random.default_rng(seed)

    def solve(self, data: ProblemData, guess: Guess, deadline: float | None = None) -> SolveOutput:
        t0 = time.perf_counter()
        cfg, sc, n = self.cfg, self.options, self.n
        budget = sc.max_solve_ms / 1000.0 if deadline is None else deadline - t0
        nominal, _ = clip_controls(guess.controls, data.x0, cfg)
        best_u, best_x, best_j = nominal, None, math.inf
        table = None
        if data.occupancy is not None and cfg.weights.map > 0:
            reach = reach_bound(data.x0, cfg) * n * cfg.dt + data.occupancy.resolution
            table = MapRiskTable(data, cfg, data.x0[:2], reach)
        iters = 0
        time_limited = False
        for it in range(sc.iterations):
            iters = it + 1
            u, x = self._cand, self._states
            self.rng.standard_normal(out=u)  # the same draws as standard_normal((samples, N, 2))
            u *= self.sigma
            u += nominal[None]
            u[0] = nominal
            u[1] = (brake_speed(cfg), 0.0)
            rollout_projected_batch(u, data.x0, cfg, x)
            terms = evaluate_costs(x, u, data, cfg, table)
            total = sum(terms.values())
            total = np.where(np.isfinite(total), total, np.inf)
            k = int(np.argmin(total))
            if total[k] < best_j:
                best_j, best_u, best_x = float(total[k]), u[k].copy(), x[k].copy()
            finite = np.isfinite(total)
            if not finite.any():
                break
            jmin = total[finite].min()
            wts = np.where(finite, np.exp(-(total - jmin) / sc.temperature), 0.0)
            wts /= wts.sum()
            nominal, _ = clip_controls(np.tensordot(wts, u, axes=1), data.x0, cfg)
            if time.perf_counter() - t0 > budget:
                time_limited = it + 1 < sc.iterations
                break
        mean_u, mean_x = clip_controls(nominal, data.x0, cfg)
        mean_total = sum(evaluate_costs(mean_x[None], mean_u[None], data, cfg, table).values())
        assert isinstance(mean_total, np.ndarray)  # evaluate_costs always returns cost terms
        mean_j = float(mean_total[0])
        if mean_j <= best_j or best_x is None:
            best_u, best_x, best_j = mean_u, mean_x, mean_j
        return rollout_output(best_x, best_u, best_j, data, cfg, t0=t0, message="ok", iterations=iters,
                              time_limited=time_limited)
