"""The two MPC solvers behind one interface.

``IpoptSolver``: gradient-based, CasADi + IPOPT, multiple shooting, the smooth forms of
``riskmpc.planning.risk``; obstacles, static points and the occupancy grid are NLP parameters, so the
CasADi function is built once (rebuilt only when the obstacle capacity or the grid geometry grows);
primal and dual warm start from the shifted previous solution.

``SamplingSolver``: MPPI (Williams et al.), vectorised NumPy, evaluating the paper's exact piecewise cost
(``riskmpc.planning.problem.evaluate_costs``); control limits (28) are enforced in the rollout by clipping.

Both take a ``ProblemData`` and a ``Guess`` and return a ``SolveOutput``; neither raises on a failed
solve (the planner decides what to do).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import casadi as ca
import numpy as np
from scipy.ndimage import gaussian_filter

from riskmpc.config import PlannerConfig
from riskmpc.dynamics import UnicycleParams, step
from riskmpc.planning import risk as rk
from riskmpc.planning.problem import MapRiskTable, ProblemData, evaluate_costs, safety_violation
from riskmpc.types import FloatArray

__all__ = ["Guess", "IpoptSolver", "SamplingSolver", "Solver", "SolveOutput", "clip_controls", "make_solver"]


@dataclass
class Guess:
    """Initial guess: controls (N, 2) and states (N+1, 5); optional IPOPT multipliers."""

    controls: FloatArray
    states: FloatArray
    lam_g: FloatArray | None = None
    lam_x: FloatArray | None = None


@dataclass
class SolveOutput:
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
    name: str

    def solve(self, data: ProblemData, guess: Guess) -> SolveOutput: ...


def clip_controls(controls: FloatArray, x0: FloatArray, cfg: PlannerConfig) -> tuple[FloatArray, FloatArray]:
    """Project controls (..., N, 2) onto the limits (28) along the rollout from x0: v_cmd in [v_min, v_max],
    w_cmd in [-w_max, w_max] and the angular acceleration (w_{i+1} - w_i)/dt = (w_cmd - w_i)/tau_w in
    [-a_max, a_max]. Returns (clipped controls, states (..., N+1, 5))."""
    u = np.array(controls, dtype=float, copy=True)
    n = u.shape[-2]
    params = UnicycleParams(cfg.tau_v, cfg.tau_w)
    states = np.empty(u.shape[:-2] + (n + 1, 5))
    states[..., 0, :] = x0
    span = cfg.tau_w * cfg.angular_accel_max
    for i in range(n):
        w_i = states[..., i, 4]
        u[..., i, 0] = np.clip(u[..., i, 0], cfg.v_min, cfg.v_max)
        lo = np.maximum(-cfg.w_max, w_i - span)
        hi = np.minimum(cfg.w_max, w_i + span)
        hi = np.maximum(hi, lo)
        u[..., i, 1] = np.clip(u[..., i, 1], lo, hi)
        states[..., i + 1, :] = step(states[..., i, :], u[..., i, :], cfg.dt, params)
    return u, states


# --------------------------------------------------------------------------------------------- IPOPT
class IpoptSolver:
    """Gradient-based Risk-Aware MPC: CasADi NLP, multiple shooting, IPOPT."""

    name = "ipopt"

    def __init__(self, cfg: PlannerConfig, obstacle_capacity: int = 8, static_capacity: int | None = None) -> None:
        self.cfg = cfg
        self.n = cfg.prediction_horizon
        self.nc = cfg.horizon_control
        self._obstacle_capacity = max(1, obstacle_capacity)
        self._static_capacity = cfg.risk.static_points if static_capacity is None else static_capacity
        self._grid_key: tuple[Any, ...] | None = None
        self._solver: Any = None
        self.builds = 0

    # ------------------------------------------------------------------ build
    def _formulate(self, grid_key: tuple[Any, ...], smooth: bool) -> dict[str, Any]:
        """Symbolic NLP: decision vector, parameters, the cost terms of (26)-(27), constraints (28)-(30)."""
        cfg, n, nc = self.cfg, self.n, self.nc
        jc, mc = self._obstacle_capacity, self._static_capacity
        r, w = cfg.risk, cfg.weights
        ops = rk.CasadiOps
        X = ca.SX.sym("X", 5, n + 1)
        Uc = ca.SX.sym("U", 2, nc)
        U = ca.horzcat(*[Uc[:, min(i, nc - 1)] for i in range(n)])
        use_slack = r.constraint != "none"
        S = ca.SX.sym("S", n if use_slack else 0)
        # parameters
        x0 = ca.SX.sym("x0", 5)
        u_prev = ca.SX.sym("u_prev", 2)
        goal = ca.SX.sym("goal", 2)
        psi_ref = ca.SX.sym("psi_ref")
        obs = ca.SX.sym("obs", 6 * n, jc)  # per step: mx, my, cov_a, cov_b, cov_d, sqrt_lambda
        obs_r = ca.SX.sym("obs_r", 2, jc)  # radius, mask
        st = ca.SX.sym("static", 4, mc)  # x, y, radius, mask
        (ox, oy, res, ny, nx) = grid_key
        occ = ca.SX.sym("occ", nx * ny)
        xs = (ox + (np.arange(nx) + 0.5) * res).tolist()
        ys = (oy + (np.arange(ny) + 0.5) * res).tolist()
        occ_fun = ca.interpolant("occupancy", "linear", [xs, ys])
        params = ca.vertcat(x0, u_prev, goal, psi_ref, ca.vec(obs), ca.vec(obs_r), ca.vec(st), occ)

        q, p_w, r_w, s_w = w.Q, w.P, w.R, w.S
        kappa = rk.chance_quantile(r.chance_epsilon)
        cost_terms: dict[str, Any] = {k: 0 for k in ("tracking", "control", "smoothness", "terminal", "risk", "map")}
        safety_exact: Any = 0
        g: list[Any] = [X[:, 0] - x0]
        lbg: list[float] = [0.0] * 5
        ubg: list[float] = [0.0] * 5
        tv, tw, dt = cfg.tau_v, cfg.tau_w, cfg.dt
        for i in range(n):
            xi, ui = X[:, i], U[:, i]
            nxt = ca.vertcat(
                xi[0] + dt * xi[3] * ca.cos(xi[2]),
                xi[1] + dt * xi[3] * ca.sin(xi[2]),
                xi[2] + dt * xi[4],
                xi[3] + dt * (-xi[3] + ui[0]) / tv,
                xi[4] + dt * (-xi[4] + ui[1]) / tw,
            )
            g.append(X[:, i + 1] - nxt)
            lbg += [0.0] * 5
            ubg += [0.0] * 5
            g.append((ui[1] - xi[4]) / tw)  # angular acceleration (28)
            lbg.append(-cfg.angular_accel_max)
            ubg.append(cfg.angular_accel_max)
            # stage costs at x_{i+1}
            xn = X[:, i + 1]
            ex, ey = xn[0] - goal[0], xn[1] - goal[1]
            eps2 = rk.heading_error_sq(ops, xn[2], psi_ref, smooth=smooth)
            cost_terms["tracking"] += q[0] * ex**2 + q[1] * ey**2 + q[2] * eps2
            cost_terms["control"] += r_w[0] * ui[0] ** 2 + r_w[1] * ui[1] ** 2
            du = ui - (u_prev if i == 0 else U[:, i - 1])
            cost_terms["smoothness"] += s_w[0] * du[0] ** 2 + s_w[1] * du[1] ** 2
            if i == n - 1:
                cost_terms["terminal"] = p_w[0] * ex**2 + p_w[1] * ey**2 + p_w[2] * eps2
            risk_i = 0
            margins_i: list[Any] = []
            map_i = r.alpha * occ_fun(ca.vertcat(xn[0], xn[1]), occ)
            for j in range(jc):
                base = 6 * i
                mx, my = obs[base, j], obs[base + 1, j]
                ca_, cb_, cd_, sl = obs[base + 2, j], obs[base + 3, j], obs[base + 4, j], obs[base + 5, j]
                rad, mask = obs_r[0, j], obs_r[1, j]
                ds = rk.safe_distance(cfg.robot_radius, rad, r.d_margin)
                dx, dy = xn[0] - mx, xn[1] - my
                risk_i += mask * rk.collision_risk(
                    ops, dx, dy, sl, ds, k_sigma=r.k_sigma, epsilon=r.epsilon, c_max=r.c_max,
                    influence_distance=r.influence_distance, smooth=smooth,
                )
                for ii in range(n):  # D and U sum over every predicted step of every obstacle (17)-(18)
                    b2 = 6 * ii
                    map_i += mask * rk.map_gaussian_risk(
                        ops, xn[0], xn[1], obs[b2, j], obs[b2 + 1, j], obs[b2 + 5, j] ** 2,
                        beta=r.beta, gamma=r.gamma, sigma_d=r.sigma_d, sigma_u=r.sigma_u,
                    )
                if use_slack:
                    gm = rk.safety_margin(
                        ops, dx, dy, ca_, cb_, cd_, sl, ds, mode=r.constraint, k_sigma=r.k_sigma, kappa=kappa,
                        smooth=smooth,
                    )
                    margins_i.append(mask * gm + (1 - mask) * 1e6)
                    g.append(mask * gm + S[i])
                    lbg.append(0.0)
                    ubg.append(math.inf)
            if use_slack:
                for m in range(mc):
                    dsm = rk.safe_distance(cfg.robot_radius, st[2, m], r.d_margin)
                    gm = rk.distance(ops, xn[0] - st[0, m], xn[1] - st[1, m], smooth) - dsm
                    margins_i.append(st[3, m] * gm + (1 - st[3, m]) * 1e6)
                    g.append(st[3, m] * gm + S[i])
                    lbg.append(0.0)
                    ubg.append(math.inf)
            cost_terms["risk"] += w.risk * risk_i
            cost_terms["map"] += w.risk * w.map * map_i
            if margins_i:  # the exact penalty max(0, -min_j g_ij) that the slack S_i takes at the optimum
                worst = margins_i[0]
                for gm_ in margins_i[1:]:
                    worst = ca.fmin(worst, gm_)
                safety_exact += r.slack_weight * ca.fmax(0, -worst)
        z = ca.vertcat(ca.vec(X), ca.vec(Uc), S)
        return {"z": z, "params": params, "terms": cost_terms, "g": g, "lbg": lbg, "ubg": ubg, "S": S,
                "safety": safety_exact, "use_slack": use_slack}

    def _build(self, grid_key: tuple[Any, ...]) -> None:
        cfg, n, nc = self.cfg, self.n, self.nc
        f = self._formulate(grid_key, smooth=True)
        z, params, cost_terms, g, lbg, ubg, S = (f[k] for k in ("z", "params", "terms", "g", "lbg", "ubg", "S"))
        use_slack = f["use_slack"]
        slack_cost = cfg.risk.slack_weight * ca.sum1(S) if use_slack else 0
        total = sum(cost_terms.values()) + slack_cost
        nlp = {"x": z, "p": params, "f": total, "g": ca.vertcat(*g)}
        opts = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "ipopt.max_iter": cfg.solver.max_iter,
            "ipopt.tol": cfg.solver.tolerance,
            "ipopt.acceptable_tol": 1e-2,
            "ipopt.acceptable_iter": 5,
            "ipopt.max_wall_time": cfg.solver.max_solve_ms / 1000.0,
            "ipopt.warm_start_init_point": "yes",
            "ipopt.warm_start_bound_push": 1e-6,
            "ipopt.warm_start_mult_bound_push": 1e-6,
            "ipopt.mu_init": 1e-2,
            "ipopt.linear_solver": "mumps",
            "error_on_fail": False,
        }
        opts.update({f"ipopt.{k}": v for k, v in cfg.solver.ipopt_options.items()})
        self._solver = ca.nlpsol("riskmpc", "ipopt", nlp, opts)
        self._cost_fun = ca.Function("costs", [z, params], [ca.vertcat(*cost_terms.values(), f["safety"])])
        self._exact_cost_fun: Any = None
        nz = z.shape[0]
        lbx = -np.inf * np.ones(nz)
        ubx = np.inf * np.ones(nz)
        u_off = 5 * (n + 1)
        for i in range(nc):
            lbx[u_off + 2 * i] = cfg.v_min
            ubx[u_off + 2 * i] = cfg.v_max
            lbx[u_off + 2 * i + 1] = -cfg.w_max
            ubx[u_off + 2 * i + 1] = cfg.w_max
        if use_slack:
            lbx[u_off + 2 * nc :] = 0.0
        self._lbx, self._ubx = lbx, ubx
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        self._grid_key = grid_key
        self._nz = nz
        self._use_slack = use_slack
        self.builds += 1

    def _grid(self, data: ProblemData, smooth: bool = True) -> tuple[tuple[Any, ...], FloatArray]:
        """Grid geometry and occupancy values for the interpolant. The smooth NLP gets the occupancy blurred
        by a Gaussian of one cell (a bilinear interpolant of a raw grid has kinks at every cell border that
        stall IPOPT); the exact variant gets the raw p_k(c)."""
        if data.occupancy is None:
            gc = self.cfg.grid
            nx = max(2, int(round(gc.size[0] / gc.resolution)))
            ny = max(2, int(round(gc.size[1] / gc.resolution)))
            return (gc.origin[0], gc.origin[1], gc.resolution, ny, nx), np.full(nx * ny, gc.prior)
        og = data.occupancy
        ny, nx = og.shape
        probs = og.probabilities
        if smooth:
            probs = gaussian_filter(probs, sigma=1.0, mode="nearest")
        return (og.origin[0], og.origin[1], og.resolution, ny, nx), probs.ravel()

    def parameters(self, data: ProblemData, smooth: bool = True) -> tuple[FloatArray, tuple[Any, ...]]:
        """The NLP parameter vector for ``data`` (building/rebuilding the NLP when needed)."""
        key, occ = self._grid(data, smooth)
        j, m = data.num_obstacles, data.num_static
        rebuild = self._solver is None or key != self._grid_key
        if j > self._obstacle_capacity:
            self._obstacle_capacity = 1 << (j - 1).bit_length()
            rebuild = True
        if m > self._static_capacity:
            self._static_capacity = m
            rebuild = True
        if rebuild:
            self._build(key)
        n, jc, mc = self.n, self._obstacle_capacity, self._static_capacity
        obs = np.zeros((6 * n, jc))
        obs[0::6, :] = 1e3  # padded obstacles sit far away, masked out
        obs[1::6, :] = 1e3
        obs[2::6, :] = obs[4::6, :] = 1e-4
        obs_r = np.zeros((2, jc))
        if j:
            sl = data.sqrt_lambda  # (J, N)
            cov = data.obs_cov
            obs[0::6, :j] = data.obs_mean[:, :, 0].T
            obs[1::6, :j] = data.obs_mean[:, :, 1].T
            obs[2::6, :j] = cov[:, :, 0, 0].T
            obs[3::6, :j] = 0.5 * (cov[:, :, 0, 1] + cov[:, :, 1, 0]).T
            obs[4::6, :j] = cov[:, :, 1, 1].T
            obs[5::6, :j] = sl.T
            obs_r[0, :j] = data.obs_radius
            obs_r[1, :j] = 1.0
        st = np.zeros((4, mc))
        st[0:2, :] = 1e3
        if m:
            st[0, :m] = data.static_xy[:, 0]
            st[1, :m] = data.static_xy[:, 1]
            st[2, :m] = data.static_radius
            st[3, :m] = 1.0
        p = np.concatenate(
            [data.x0, data.u_prev, data.goal, [data.psi_ref], obs.ravel(order="F"), obs_r.ravel(order="F"),
             st.ravel(order="F"), occ]
        )
        return p, key

    def pack(self, states: FloatArray, controls: FloatArray, slack: FloatArray | None = None) -> FloatArray:
        s = np.zeros(self.n if self._use_slack else 0) if slack is None else slack
        return np.concatenate([states.ravel(), controls[: self.nc].ravel(), s])

    def unpack(self, z: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        n, nc = self.n, self.nc
        states = z[: 5 * (n + 1)].reshape(n + 1, 5)
        uc = z[5 * (n + 1) : 5 * (n + 1) + 2 * nc].reshape(nc, 2)
        controls = np.vstack([uc, np.repeat(uc[-1:], n - nc, axis=0)]) if nc < n else uc
        slack = z[5 * (n + 1) + 2 * nc :]
        return states, controls, slack

    def shift_duals(self, lam_g: FloatArray | None, lam_x: FloatArray | None) -> tuple[
        FloatArray | None, FloatArray | None
    ]:
        """Shift IPOPT multipliers by one stage, as the primal warm start is shifted (last stage repeated)."""
        if lam_g is None or lam_x is None or lam_g.shape != self._lbg.shape or lam_x.shape != self._lbx.shape:
            return None, None
        n, nc = self.n, self.nc
        g = lam_g.copy()
        blocks = g[5:].reshape(n, -1)
        g[5:] = np.vstack([blocks[1:], blocks[-1:]]).ravel()
        x = lam_x.copy()
        xs = x[: 5 * (n + 1)].reshape(n + 1, 5)
        x[: 5 * (n + 1)] = np.vstack([xs[1:], xs[-1:]]).ravel()
        us = x[5 * (n + 1) : 5 * (n + 1) + 2 * nc].reshape(nc, 2)
        x[5 * (n + 1) : 5 * (n + 1) + 2 * nc] = np.vstack([us[1:], us[-1:]]).ravel()
        if self._use_slack:
            sl = x[5 * (n + 1) + 2 * nc :]
            x[5 * (n + 1) + 2 * nc :] = np.concatenate([sl[1:], sl[-1:]])
        return g, x

    def symbolic_costs(
        self, data: ProblemData, states: FloatArray, controls: FloatArray, smooth: bool = True
    ) -> dict[str, float]:
        """The CasADi cost terms (smooth: those IPOPT minimises; exact: the paper's piecewise forms) at a
        given trajectory, by the same names as ``evaluate_costs``. For cross-checks and diagnostics."""
        p, key = self.parameters(data, smooth)
        if smooth:
            fun = self._cost_fun
        else:
            if self._exact_cost_fun is None:
                f = self._formulate(key, smooth=False)
                self._exact_cost_fun = ca.Function(
                    "costs_exact", [f["z"], f["params"]], [ca.vertcat(*f["terms"].values(), f["safety"])]
                )
            fun = self._exact_cost_fun
        vals = np.asarray(fun(self.pack(states, controls), p)).ravel()
        names = ("tracking", "control", "smoothness", "terminal", "risk", "map", "safety")
        return dict(zip(names, vals.tolist(), strict=True))

    def solve(self, data: ProblemData, guess: Guess) -> SolveOutput:
        t0 = time.perf_counter()
        p, _ = self.parameters(data)
        z0 = self.pack(guess.states, guess.controls)
        lam_g0, lam_x0 = self.shift_duals(guess.lam_g, guess.lam_x)
        kwargs: dict[str, Any] = {
            "x0": z0, "p": p, "lbx": self._lbx, "ubx": self._ubx, "lbg": self._lbg, "ubg": self._ubg,
        }
        if lam_g0 is not None and lam_x0 is not None:
            kwargs["lam_g0"] = lam_g0
            kwargs["lam_x0"] = lam_x0
        try:
            sol = self._solver(**kwargs)
            stats = self._solver.stats()
        except RuntimeError as exc:  # CasADi raises on evaluation errors (NaN in the model, ...)
            n = self.n
            return SolveOutput(False, np.zeros((n + 1, 5)), np.zeros((n, 2)), f"ipopt error: {exc}",
                               solve_ms=(time.perf_counter() - t0) * 1e3)
        z = np.asarray(sol["x"]).ravel()
        states, controls, slack = self.unpack(z)
        status = str(stats.get("return_status", "unknown"))
        ok = bool(stats.get("success", False)) or status in ("Solved_To_Acceptable_Level",)
        time_limited = status in ("Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded")
        finite = bool(np.all(np.isfinite(z)))
        g = np.asarray(sol["g"]).ravel()
        viol = float(np.max(np.maximum(self._lbg - g, 0.0) + np.maximum(g - self._ubg, 0.0))) if g.size else 0.0
        feasible = finite and viol < 1e-4
        return SolveOutput(
            success=bool(ok and feasible) or (time_limited and feasible),
            states=states,
            controls=controls,
            message=status,
            iterations=int(stats.get("iter_count", 0)),
            solve_ms=(time.perf_counter() - t0) * 1e3,
            time_limited=time_limited,
            max_slack=float(np.max(slack)) if slack.size else 0.0,
            lam_g=np.asarray(sol["lam_g"]).ravel(),
            lam_x=np.asarray(sol["lam_x"]).ravel(),
            extra={"constraint_violation": viol},
        )


# --------------------------------------------------------------------------------------------- MPPI
class SamplingSolver:
    """MPPI over control sequences with Gaussian perturbations, exact cost of (26)-(27) + safety penalty.

    ``samples`` rollouts per iteration, ``iterations`` refinements per call, importance weights
    exp(-(J - J_min) / temperature); the nominal sequence and the zero-velocity "brake" sequence are
    always among the candidates, and the best evaluated sequence is returned if it beats the weighted mean."""

    name = "sampling"

    def __init__(self, cfg: PlannerConfig) -> None:
        self.cfg = cfg
        self.n = cfg.prediction_horizon
        sc = cfg.solver
        self.rng = np.random.default_rng(sc.seed)
        self.sigma = np.array([sc.noise_v, sc.noise_w])

    def reseed(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def solve(self, data: ProblemData, guess: Guess) -> SolveOutput:
        t0 = time.perf_counter()
        cfg, sc, n = self.cfg, self.cfg.solver, self.n
        budget = sc.max_solve_ms / 1000.0
        nominal, _ = clip_controls(guess.controls, data.x0, cfg)
        best_u, best_x, best_j = nominal, None, math.inf
        table = None
        if data.occupancy is not None and cfg.weights.map > 0:
            reach = max(abs(data.x0[3]), cfg.v_max, abs(cfg.v_min)) * n * cfg.dt + data.occupancy.resolution
            table = MapRiskTable(data, cfg, data.x0[:2], reach)
        iters = 0
        time_limited = False
        for it in range(sc.iterations):
            iters = it + 1
            eps = self.rng.standard_normal((sc.samples, n, 2)) * self.sigma
            cand = nominal[None] + eps
            cand[0] = nominal
            cand[1] = np.array([0.0 if cfg.v_min <= 0 else cfg.v_min, 0.0])
            u, x = clip_controls(cand, data.x0, cfg)
            terms = evaluate_costs(x, u, data, cfg, table)
            total = sum(terms.values())
            total = np.where(np.isfinite(total), total, np.inf)
            k = int(np.argmin(total))
            if total[k] < best_j:
                best_j, best_u, best_x = float(total[k]), u[k], x[k]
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
        mean_j = float(sum(evaluate_costs(mean_x[None], mean_u[None], data, cfg, table).values())[0])
        if mean_j <= best_j or best_x is None:
            best_u, best_x, best_j = mean_u, mean_x, mean_j
        ok = bool(np.isfinite(best_j) and np.all(np.isfinite(best_x)))
        slack = safety_violation(best_x[None], data, cfg)[0]
        return SolveOutput(
            success=ok,
            states=best_x,
            controls=best_u,
            message="ok" if ok else "no finite rollout",
            iterations=iters,
            solve_ms=(time.perf_counter() - t0) * 1e3,
            time_limited=time_limited,
            max_slack=float(slack.max()) if slack.size else 0.0,
            extra={"cost": best_j},
        )


def make_solver(cfg: PlannerConfig) -> Solver:
    if cfg.solver.type == "ipopt":
        return IpoptSolver(cfg)
    if cfg.solver.type == "sampling":
        return SamplingSolver(cfg)
    raise ValueError(f"planner.solver.type must be 'ipopt' or 'sampling', got {cfg.solver.type!r}")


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
