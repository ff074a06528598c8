"""The symbolic stage-wise NLP of one layout and its solver.

One CasADi SX NLP, multiple shooting, ordered stage-wise (``riskmpc.planning.solvers.nlp.layout``); IPOPT and
fatrop solve the very same NLP. Everything that changes between planning steps is an NLP parameter
(``riskmpc.planning.solvers.nlp.parameters``), so the NLP is built once per layout. Its objective is the
smooth form of every cost term of (26)-(27) (``riskmpc.planning.costs``, stage by stage; the state carries the
previous control, so that Delta u_i = u_i - u_{i-1} is a per-stage term) plus the exact L1 penalty of the
safety slacks; its constraints the dynamics (4), the angular-acceleration limit (28), the control-horizon
holds and the safety rows g_ij + S >= 0 of (29)/(30).

The per-step obstacle terms are CasADi functions called at every stage in the compiled variant
(``step_functions``), so that with ``solver.codegen`` the NLP compiles (in the background, once it has been
solved ``codegen_after`` times) to a small shared library, cached on disk under a hash of the NLP
(``cache_key``; ``riskmpc.planning.solvers.nlp.codegen``). Solvers are called through a CasADi FunctionBuffer
on preallocated NumPy arrays.
"""

from __future__ import annotations

import hashlib
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import casadi as ca
import numpy as np

from riskmpc.config import FatropOptions, IpoptOptions, NlpSolverOptions, PlannerConfig, solver_options
from riskmpc.model.dynamics import symbolic_step
from riskmpc.model.limits import angular_acceleration, command_bounds
from riskmpc.planning.costs import COST_TERMS
from riskmpc.planning.costs.base import StageSymbols
from riskmpc.planning.risk import CasadiOps, chance_quantile, collision_risk, safety_margin
from riskmpc.planning.solvers.nlp.codegen import BackgroundCompile, check_library, discard_library, find_compiler
from riskmpc.planning.solvers.nlp.layout import CONS, FAR, Layout, index
from riskmpc.planning.solvers.nlp.window import ReachWindow
from riskmpc.types import FloatArray

if TYPE_CHECKING:
    from typing_extensions import Buffer  # ndarray supports the buffer protocol; NumPy's stubs say so only for 3.12+

__all__ = ["FORMULATION", "StageNlp", "StepFunctions", "safety_rows", "step_functions"]

_log = logging.getLogger(__name__)

FORMULATION = "stage-nlp-2"  # bump when the NLP changes in a way the C cache key would not see


@dataclass(frozen=True)
class StepFunctions:
    """The per-step obstacle terms of one layout as CasADi functions of the position: ``risk`` (px, py, risk
    column (5 jc,)) -> sum_j mask_j C^(j) (23)-(25); ``margins`` (px, py, constraint column (CONS kc,)) -> the
    kc margins g of (29)/(30); ``interp`` (position - window origin, table) -> the bilinear map term R."""

    risk: Any
    margins: Any
    interp: Any


def step_functions(cfg: PlannerConfig, lay: Layout, window: ReachWindow, calls: bool = False) -> StepFunctions:
    """The obstacle terms of one step as functions of the position only; with ``calls`` they are never
    inlined, so that their code and derivatives exist once in the compiled NLP, not N times. Shared by the
    CasADi NLP (ipopt, fatrop) and the acados OCP."""
    r = cfg.risk
    ops = CasadiOps
    kappa = chance_quantile(r.chance_epsilon)
    axis = window.axis[: lay.nodes].tolist()
    interp = ca.interpolant("reach_window", "linear", [axis, axis])
    px_s, py_s = ca.SX.sym("px"), ca.SX.sym("py")
    rp_s = ca.SX.sym("rp", 5 * lay.jc)
    risk_sum: Any = 0
    for j in range(lay.jc):
        b = 5 * j
        risk_sum += rp_s[b + 4] * collision_risk(
            ops, px_s - rp_s[b], py_s - rp_s[b + 1], rp_s[b + 2], rp_s[b + 3], k_sigma=r.k_sigma,
            epsilon=r.epsilon, c_max=r.c_max, influence_distance=r.influence_distance, smooth=True,
        )
    fopts = {"never_inline": True} if calls else {}
    risk_fun = ca.Function("step_risk", [px_s, py_s, rp_s], [risk_sum], fopts)
    cp_s = ca.SX.sym("cp", CONS * lay.kc)
    margins_s = [
        safety_margin(
            ops, px_s - cp_s[b], py_s - cp_s[b + 1], cp_s[b + 2], cp_s[b + 3], cp_s[b + 4], cp_s[b + 5],
            cp_s[b + 6], mode=r.constraint if lay.ns else "inflated", k_sigma=r.k_sigma, kappa=kappa, smooth=True,
        )
        for b in range(0, CONS * lay.kc, CONS)
    ]
    margin_fun = ca.Function("step_margins", [px_s, py_s, cp_s], [ca.vertcat(*margins_s)], fopts)
    return StepFunctions(risk_fun, margin_fun, interp)


def safety_rows(
    margin_fun: Any, lay: Layout, px: Any, py: Any, cons_col: Any, s_mov: Any, s_st: Any
) -> tuple[list[Any], list[Any], list[Any]]:
    """(margins g_ij, static flags, rows g_ij + S >= 0) of the kc safety slots of one step (29)/(30); S is
    the step's moving-obstacle or static-point slack by the slot's flag."""
    mv = margin_fun(px, py, cons_col)
    margins = [mv[i] for i in range(lay.kc)]
    flags = [cons_col[CONS * i + 7] for i in range(lay.kc)]
    rows = [gm + (1 - f) * s_mov + f * s_st for gm, f in zip(margins, flags, strict=True)]
    return margins, flags, rows


class StageNlp:
    """The symbolic stage-wise NLP of one layout, its solver, bounds and the index maps for warm starts."""

    def __init__(self, cfg: PlannerConfig, lay: Layout, window: ReachWindow, plugin: str, calls: bool = False) -> None:
        """``calls``: the per-step obstacle terms become CasADi functions called at every step (compact C
        code for the compiled library; slower in the virtual machine). Same NLP either way."""
        self.cfg, self.lay, self.plugin, self.window = cfg, lay, plugin, window
        r = cfg.risk
        n, nc, ns = lay.n, lay.nc, lay.ns
        X = [ca.SX.sym(f"x{k}", lay.nx(k)) for k in range(n + 1)]
        U = [ca.SX.sym(f"u{k}", lay.nu(k)) for k in range(n)]

        def slacks(i: int) -> tuple[Any, Any]:
            """(S_moving, S_static) of step i = 1..N: controls of stage i, or the last states at i = N (with
            ``slack_states``: the last states of every stage)."""
            return (X[i][7], X[i][8]) if lay.slack_states or i == n else (U[i][2], U[i][3])

        goal = ca.SX.sym("goal", 3)  # X_ref, Y_ref, psi_ref
        risk_p = ca.SX.sym("risk", 5 * lay.jc, n)  # per slot: mx, my, sqrt_lambda, d_safe, mask
        # per slot: mx, my, cov_a, cov_b, cov_d, sqrt_lambda, d_safe, static flag
        cons_p = ca.SX.sym("cons", CONS * lay.kc * (1 if ns else 0), n)
        wpos = ca.SX.sym("wpos", 2)
        table = ca.SX.sym("table", lay.nodes * lay.nodes)
        params = ca.vertcat(goal, ca.vec(risk_p), ca.vec(cons_p), wpos, table)
        funs = step_functions(cfg, lay, window, calls)
        margin_fun = funs.margins
        # every term but the safety penalty, which the slack variables carry (slack_sum, static_slack_sum below)
        smooth_terms = [term for term in COST_TERMS if term.name != "safety"]
        terms: dict[str, Any] = {term.name: 0 for term in smooth_terms}
        safety: Any = 0
        slack_sum: Any = 0
        static_slack_sum: Any = 0
        g: list[Any] = []
        lbg: list[float] = []
        ubg: list[float] = []
        eq: list[bool] = []
        rows: dict[str, list[tuple[int, int]]] = {"dyn": [], "acc": [], "hold": [], "safe": []}
        ng: list[int] = []

        def add(expr: Any, lo: float, hi: float) -> None:
            g.append(expr)
            lbg.append(lo)
            ubg.append(hi)
            eq.append(lo == hi)

        def add_safety_rows(k: int) -> None:
            """g_ij + S_k >= 0 at stage k >= 1 (29)/(30), S_k the step's moving-obstacle or static-point slack by
            the slot's flag; also the exact penalty of the diagnostics."""
            nonlocal safety
            xk = X[k]
            px, py = xk[0], xk[1]
            s_mov, s_st = slacks(k)
            # a static point is a slot with zero covariance and flag 1 (see parameters())
            margins, flags, exprs = safety_rows(margin_fun, lay, px, py, cons_p[:, k - 1], s_mov, s_st)
            start = len(g)
            for expr in exprs:
                add(expr, 0.0, math.inf)
            rows["safe"].append((start, len(g)))
            worst_mov = margins[0] + flags[0] * FAR
            worst_st = margins[0] + (1 - flags[0]) * FAR
            for gm, f in zip(margins[1:], flags[1:], strict=True):
                worst_mov = ca.fmin(worst_mov, gm + f * FAR)
                worst_st = ca.fmin(worst_st, gm + (1 - f) * FAR)
            safety += r.slack_weight * ca.fmax(0, -worst_mov) + r.static_slack_weight * ca.fmax(0, -worst_st)

        for k in range(n):
            xk, uk = X[k], U[k]
            nxt = symbolic_step(cfg, xk, uk) + (
                [uk[lay.nu(k) - 2], uk[lay.nu(k) - 1]] if ns and (lay.slack_states or k == n - 1) else [])
            start = len(g)
            for i in range(lay.nx(k + 1)):
                add(X[k + 1][i] - nxt[i], 0.0, 0.0)
            rows["dyn"].append((start, len(g)))
            start_path = len(g)
            start = len(g)
            add(angular_acceleration(cfg, xk[4], uk[1]), -cfg.angular_accel_max, cfg.angular_accel_max)  # (28)
            rows["acc"].append((start, len(g)))
            if k >= nc:  # control horizon: u_k = u_{k-1}
                start = len(g)
                add(uk[0] - xk[5], 0.0, 0.0)
                add(uk[1] - xk[6], 0.0, 0.0)
                rows["hold"].append((start, len(g)))
            if k >= 1 and ns:
                add_safety_rows(k)
            ng.append(len(g) - start_path)
            # the terms of (26)-(27) of stage k: control and smoothness on u_k (Delta u_0 = u_0 - u_{k-1}), those of
            # the state at x_{k+1} (tracking (7), risk (23)-(25), map (27); the terminal term at step N)
            stage_k = StageSymbols(cfg, funs, xk, uk, X[k + 1], goal, risk_p[:, k], wpos, table, last=k == n - 1)
            for term in smooth_terms:
                share = term.smooth(stage_k)
                if share is not None:
                    terms[term.name] += share
            if ns:
                s_mov, s_st = slacks(k + 1)
                slack_sum += s_mov
                static_slack_sum += s_st
        start_path = len(g)
        if ns:
            add_safety_rows(n)
        ng.append(len(g) - start_path)
        z_parts: list[Any] = []
        for k in range(n):
            z_parts += [X[k], U[k]]
        z_parts.append(X[n])
        z = ca.vertcat(*z_parts)
        total = sum(terms.values()) + r.slack_weight * slack_sum + r.static_slack_weight * static_slack_sum
        gg = ca.vertcat(*g)
        self.nz = int(z.shape[0])
        self.ng_total = int(gg.shape[0])
        self.lbg, self.ubg = np.array(lbg), np.array(ubg)
        self.rows = rows
        idx = index(lay)
        assert idx.nz == self.nz
        lbx = np.full(self.nz, -np.inf)
        ubx = np.full(self.nz, np.inf)
        (v_lo, w_lo), (v_hi, w_hi) = command_bounds(cfg)  # (28)
        lbx[idx.u[:, 0]], ubx[idx.u[:, 0]] = v_lo, v_hi
        lbx[idx.u[:, 1]], ubx[idx.u[:, 1]] = w_lo, w_hi
        lbx[idx.bounded] = 0.0  # every slack that is a control is >= 0 (the copies in states follow)
        self.lbx, self.ubx = lbx, ubx
        self.cost_fun = ca.Function("costs", [z, params], [ca.vertcat(*terms.values(), safety)])
        nlp = {"x": z, "p": params, "f": total, "g": gg}
        sc = solver_options(cfg, NlpSolverOptions)
        self.max_iter = sc.max_iter
        if plugin == "ipopt":
            opts: dict[str, Any] = {
                "ipopt.print_level": 0,
                "ipopt.sb": "yes",
                "print_time": False,
                "ipopt.max_iter": sc.max_iter,
                "ipopt.tol": sc.tolerance,
                "ipopt.acceptable_tol": 1e-2,
                "ipopt.acceptable_iter": 5,
                "ipopt.max_wall_time": sc.max_solve_ms / 1000.0,
                "ipopt.warm_start_init_point": "yes",
                "ipopt.warm_start_bound_push": 1e-6,
                "ipopt.warm_start_mult_bound_push": 1e-6,
                "ipopt.mu_init": 1e-2,
                "ipopt.linear_solver": "mumps",
                "error_on_fail": False,
            }
            opts.update({f"ipopt.{k}": v for k, v in solver_options(cfg, IpoptOptions).ipopt_options.items()})
        elif plugin == "fatrop":
            fatrop_opts: dict[str, Any] = {
                "print_level": 0,
                "max_iter": sc.max_iter,
                "tol": sc.tolerance,
                "tol_acceptable": 1e-2,
                "acceptable_iter": 5,
                "mu_init": 1e-2,
            }
            fatrop_opts.update(solver_options(cfg, FatropOptions).fatrop_options)
            opts = {
                "structure_detection": "manual",
                "N": n,
                "nx": [lay.nx(k) for k in range(n + 1)],
                "nu": [lay.nu(k) for k in range(n)] + [0],
                "ng": ng,
                "equality": eq,
                "fatrop": fatrop_opts,
                "print_time": False,
                "error_on_fail": False,
            }
        else:
            raise ValueError(f"unknown NLP solver plugin {plugin!r}")
        self.opts = opts
        self.nlp = nlp
        self.np = int(params.shape[0])
        self.variant = "vm"  # "vm" (CasADi virtual machine), "calls" or "inline" (compiled libraries)
        self.library: Path | None = None
        self._bound: dict[tuple[str | None, int], tuple[Any, ...]] = {}
        self._bind(ca.nlpsol(f"riskmpc_{plugin}", plugin, nlp, opts))
        self._remember()
        self._compile: BackgroundCompile | None = None
        self._key: str | None = None
        self._failed: str | None = None  # why this NLP cannot be compiled (sticky: no retry at every step)
        self._rejected: dict[Path, tuple[int, int]] = {}  # unusable libraries that could not be removed

    def _bind(self, solver: Any) -> None:
        """Use ``solver`` through a CasADi FunctionBuffer on preallocated NumPy arrays: a call then costs
        microseconds instead of the ~0.1 us per element of converting arrays to and from DM."""
        self.solver = solver
        self.args = {
            "x0": np.zeros(self.nz), "p": np.zeros(self.np), "lbx": self.lbx.copy(), "ubx": self.ubx.copy(),
            "lbg": self.lbg.copy(), "ubg": self.ubg.copy(), "lam_x0": np.zeros(self.nz),
            "lam_g0": np.zeros(self.ng_total),
        }
        self.res = {"x": np.zeros(self.nz), "f": np.zeros(1), "g": np.zeros(self.ng_total),
                    "lam_x": np.zeros(self.nz), "lam_g": np.zeros(self.ng_total)}
        buf, trigger = solver.buffer()
        names_in, names_out = solver.name_in(), solver.name_out()
        for name, arr in self.args.items():
            buf.set_arg(names_in.index(name), memoryview(cast("Buffer", arr)))
        for name, arr in self.res.items():
            buf.set_res(names_out.index(name), memoryview(cast("Buffer", arr)))
        self._buf, self._trigger = buf, trigger

    def set_max_iter(self, max_iter: int) -> None:
        """Use a solver (from the compiled library when there is one) with another iteration limit. Building
        one costs a few hundred ms, so each (library, limit) is built once and kept: callers pick limits from a
        few levels (``iteration_levels``), never a new number per solve."""
        bound = self._bound.get(self._bound_key(max_iter))
        if bound is None:
            opts = dict(self.opts)
            if self.plugin == "fatrop":
                opts["fatrop"] = dict(opts["fatrop"], max_iter=int(max_iter))
            else:
                opts["ipopt.max_iter"] = int(max_iter)
            source: Any = str(self.library) if self.library is not None else self.nlp
            self._bind(ca.nlpsol(f"riskmpc_{self.plugin}", self.plugin, source, opts))
            self.opts, self.max_iter = opts, int(max_iter)
            self._remember()
        else:
            self.solver, self.args, self.res, self._buf, self._trigger, self.opts = bound
            self.max_iter = int(max_iter)

    def bind_levels(self, levels: list[int]) -> None:
        """Build now the solvers of the current library (or the virtual machine) at every iteration limit of
        ``levels`` (``set_max_iter`` keeps them), then return to the current limit: a time budget that
        lowers the limit later switches solvers without building one inside a step."""
        current = self.max_iter
        for level in levels:
            self.set_max_iter(level)
        self.set_max_iter(current)

    def _bound_key(self, max_iter: int) -> tuple[str | None, int]:
        return (None if self.library is None else str(self.library), int(max_iter))

    def _remember(self) -> None:
        """Keep the bound solver under (library, max_iter) for ``set_max_iter``."""
        self._bound[self._bound_key(self.max_iter)] = (self.solver, self.args, self.res, self._buf, self._trigger,
                                                       self.opts)

    def call(self) -> dict[str, Any]:
        """Solve with the values in ``self.args``; results in ``self.res``; returns the solver statistics."""
        self._trigger()
        return dict(self._buf.stats())

    def cost_values(self, z: FloatArray, p: FloatArray) -> FloatArray:
        """The terms of ``COST_NAMES`` (the safety penalty: of the smooth margins) at the decision vector z."""
        return np.asarray(self.cost_fun(z, p)).ravel()

    def shift_duals(self, lam_g: FloatArray | None, lam_x: FloatArray | None) -> tuple[
        FloatArray | None, FloatArray | None
    ]:
        """Shift multipliers by one stage, as the primal warm start is shifted (the last stage repeated)."""
        if lam_g is None or lam_x is None or lam_g.shape != (self.ng_total,) or lam_x.shape != (self.nz,):
            return None, None
        g = lam_g.copy()
        for fam in ("dyn", "acc", "hold", "safe"):
            blocks = self.rows[fam]
            for a, b in zip(blocks[:-1], blocks[1:], strict=False):
                m = min(a[1] - a[0], b[1] - b[0])  # the dynamics of stage N - 1 also carry step N's slacks
                g[a[0] : a[0] + m] = lam_g[b[0] : b[0] + m]
        idx = index(self.lay)
        x = np.zeros_like(lam_x)
        x[idx.x[:-1]] = lam_x[idx.x[1:]]
        x[idx.x[-1]] = lam_x[idx.x[-1]]  # the last stage repeated; its controls start without multipliers
        for block in (idx.u, idx.bounded):
            if block.size:
                x[block[:-1]] = lam_x[block[1:]]
        x[idx.x[0]] = 0.0  # x_0 is fixed by its bounds
        return g, x

    # ------------------------------------------------------------------ codegen
    @property
    def compiled(self) -> bool:
        return self.variant != "vm"

    def cache_key(self, variant: str) -> str:
        """sha256 of everything the generated C of ``variant`` depends on: CasADi version, plugin, the NLP
        (the "calls" variant, with called step functions, is a deterministic rewrite of this one)."""
        if self._key is None:
            h = hashlib.sha256()
            # the solver's options (tolerances, iteration limits) do not change the generated functions
            h.update(f"{FORMULATION}|{cast(Any, ca).__version__}|{self.plugin}".encode())
            h.update(ca.Function("nlp", [self.nlp["x"], self.nlp["p"]], [self.nlp["f"], self.nlp["g"]]).serialize()
                     .encode())
            self._key = h.hexdigest()[:24]
        return f"{variant}_{self._key}"

    def _library(self, cache: Path, variant: str) -> Path:
        return cache / f"riskmpc_{self.plugin}_{self.cache_key(variant)}.so"

    def _usable(self, lib: Path) -> bool:
        """Whether ``lib`` is there and not known to be unusable (a rejected file counts again once changed)."""
        try:
            st = lib.stat()
        except OSError:
            return False
        bad = self._rejected.get(lib)
        return bad is None or bad != (st.st_size, st.st_mtime_ns)

    def _reject(self, lib: Path, reason: str) -> None:
        """Delete an unusable library (a WARNING; ``discard_library``), or remember it if it cannot be removed;
        a library this NLP has just compiled and cannot use ends its compilations (``compile_error``)."""
        try:
            st = lib.stat()
            stamp = (st.st_size, st.st_mtime_ns)
        except OSError:
            stamp = (-1, -1)
        own = self._compile is not None and self._compile.target == lib and self._compile.compiled_here
        if not discard_library(lib, reason, rebuild=not own):
            self._rejected[lib] = stamp
        if own:
            self._failed = f"the library compiled into {lib} is unusable: {reason}"

    def try_load(self, cache: Path) -> bool:
        """Use the best compiled library in the cache: the inline one (fastest), else the compact one with
        called step functions (quick to compile). A library whose seal does not match or that CasADi cannot
        load is deleted (WARNING) and rebuilt later. Returns whether the solver now runs compiled code."""
        if self._compile is not None and not self._compile.done.is_set():
            return self.compiled
        for variant in ("inline", "calls"):
            if variant == self.variant:
                break
            lib = self._library(cache, variant)
            if not self._usable(lib):
                continue
            bad = check_library(lib)
            if bad is not None:
                self._reject(lib, bad)
                continue
            try:
                self._bind(ca.nlpsol(f"riskmpc_{self.plugin}", self.plugin, str(lib), self.opts))
            except RuntimeError as exc:  # a library of another build of CasADi, or broken past its seal
                reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                self._reject(lib, f"CasADi cannot load it ({reason[:300]})")
                continue
            self.variant, self.library = variant, lib
            self._remember()
            _log.info("solver %s runs the compiled library %s", self.plugin, lib.name)
            break
        return self.compiled

    def start_compile(self, cache: Path) -> str | None:
        """Generate the C code of the next variant ("calls", compiled with -O2 in seconds, then "inline",
        -O1, about 20 s for 10 obstacles (3 MB of C; -O2 takes twice as long and is no faster) and about 1.5x
        faster) and compile it in the background. Returns an error message if that is impossible (no
        compiler, a cache folder that cannot be created, an earlier failure), else None; the first such error
        is logged at WARNING and kept (later calls return it at once)."""
        if self._failed is not None:
            return self._failed
        if self._compile is not None and not self._compile.done.is_set():
            return None
        if self._compile is not None and self._compile.error:
            return self._compile.error
        if self.variant == "inline" or self._usable(self._library(cache, "inline")):
            return None
        variant = "calls" if self.variant == "vm" and not self._usable(self._library(cache, "calls")) else "inline"
        cc = find_compiler()
        if cc is None:
            return self._fail("no C compiler found (set CC); using the CasADi virtual machine")
        try:
            cache.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            return self._fail(f"the cache folder cannot be created ({exc}); using the CasADi virtual machine")
        BackgroundCompile.cleanup(cache)

        def source() -> str:
            nlp = StageNlp(self.cfg, self.lay, self.window, self.plugin, calls=variant == "calls")
            gen = ca.CodeGenerator(f"riskmpc_{self.plugin}")
            gen.add(nlp.solver.oracle())  # "nlp": (x, p) -> (f, g), as generate_dependencies writes it
            for name in nlp.solver.get_function():  # nlp_f, nlp_g, nlp_grad_f, nlp_jac_g, nlp_hess_l, ...
                gen.add(nlp.solver.get_function(name))
            return str(gen.dump())

        opt = "-O2" if variant == "calls" else "-O1"
        self._compile = BackgroundCompile(source, self._library(cache, variant), cc, opt)
        return None

    def _fail(self, error: str) -> str:
        self._failed = error
        _log.warning("solver %s not compiled: %s", self.plugin, error)
        return error

    @property
    def compile_started(self) -> bool:
        """Whether a compilation of this NLP was started (and may have finished)."""
        return self._compile is not None

    @property
    def compiling(self) -> bool:
        return self._compile is not None and not self._compile.done.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        if self._compile is not None:
            self._compile.done.wait(timeout)
        return self._compile is None or self._compile.done.is_set()

    @property
    def compile_error(self) -> str | None:
        """Why this NLP is not (further) compiled, if it cannot be."""
        if self._failed is not None:
            return self._failed
        return self._compile.error if self._compile is not None else None
