"""The stage NLP as an acados OCP (``ocp_expressions``), its per-stage parameters (``stage_parameters``) and one
layout's compiled acados solver with direct ctypes entry points (``AcadosOcp``).

The OCP is the IPOPT layout of the stage NLP (``Layout.slack_states``): states [X, Y, psi, v, w, v_cmd_prev,
w_cmd_prev, S_mov, S_static], controls [v_cmd, w_cmd, S_mov, S_static] of the next step, the dynamics copying
the controls into the next state. Its terms are the same CasADi expressions as the NLP's (the smooth forms
of ``riskmpc.planning.costs``, the step functions and safety rows of ``riskmpc.planning.solvers.nlp.stage``),
moved from "stage k, costs at x_{k+1}" to acados' "stage k, costs at x_k": stage 0 carries control and
smoothness, stage k >= 1 also tracking, risk, map and the slack penalty at x_k, the terminal stage those at x_N
plus the terminal term. The per-stage parameters are [goal, risk column of step k, constraint column of step
k, window origin, table], cut from the NLP's parameter vector, so both solvers solve one problem; under RTI
the table is the 2 x 2 patch of nodes around stage k's linearisation point (``ReachWindow.patches``: the
same value, gradient and Hessian there, so the same QP, for ~150 instead of ~3400 parameters per stage, which
acados copies into each of its 9 functions per stage at every step). Bounds, the angular-acceleration limit
(28) and the control-horizon holds are linear constraints; the safety rows g_ij + S >= 0 (29)/(30) are
nonlinear constraints h with S >= 0 as control bounds. Generated solvers are compiled once per layout and
cached next to the CasADi libraries (``codegen_cache_dir``) under a hash of the OCP.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import fcntl
import hashlib
import io
import json
import logging
import os
import shutil
import sys
import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numba
import numpy as np

from riskmpc.config import AcadosOptions, PlannerConfig, solver_options
from riskmpc.install.acados import WHEEL, AcadosUnavailable, acados_home, install_dir, load_template
from riskmpc.kernels import frozen
from riskmpc.model.dynamics import symbolic_step
from riskmpc.planning.costs import COST_TERMS
from riskmpc.planning.costs.base import StageSymbols
from riskmpc.planning.solvers.nlp.codegen import check_library, codegen_cache_dir, discard_library, seal_library
from riskmpc.planning.solvers.nlp.layout import CONS, FAR, Layout
from riskmpc.planning.solvers.nlp.stage import safety_rows, step_functions
from riskmpc.types import FloatArray

__all__ = ["STATUS", "AcadosOcp", "OcpExpressions", "check_options", "ocp_expressions", "stage_buffers",
           "stage_parameters"]

_log = logging.getLogger(__name__)  # a damaged cached solver deleted and rebuilt: WARNING

_BIG = 1.0e3  # bound standing for infinity (HPIPM treats finite bounds as constraints: keep them moderate)
_H_BIG = 1.0e3  # upper bound of the safety rows (set_params moves unused slots 100 m from the robot)
_FORMULATION = "acados-ocp-1"  # bump when the OCP changes in a way the hash of its functions does not see


@dataclass(frozen=True)
class OcpExpressions:
    """The acados OCP of one layout as CasADi expressions of (x, u, p): the dynamics x+ = f(x, u), the costs
    of stage 0, of stages 1 .. N-1 and of stage N (a function of x and p only), and the safety rows h >= 0
    of stages 1 .. N (None without safety constraints)."""

    x: Any
    u: Any
    p: Any
    dynamics: Any
    cost_0: Any
    cost: Any
    cost_e: Any
    safety: Any


def ocp_expressions(cfg: PlannerConfig, lay: Layout, window: Any, local_map: bool = False) -> OcpExpressions:
    """The stage NLP of ``lay`` (IPOPT layout) rewritten stage by stage, from the NLP's own term builders.

    ``local_map``: the map term reads a patch of the window's table, the 2 x 2 nodes of the window cell that
    holds the stage's linearisation point (``stage_parameters`` with ``patches``), instead of the whole
    table. The bilinear interpolant is the same there (value, gradient and Hessian), so a real-time iteration,
    which evaluates the stage functions at the linearisation point only, builds the same QP; the parameters
    shrink from ~3400 to ~150 doubles per stage, which acados copies into each of the 9 functions of every
    stage at every step. Not for SQP, whose later iterates leave the patch."""
    r = cfg.risk
    ns = lay.ns
    x = ca.SX.sym("x", 7 + ns)
    u = ca.SX.sym("u", 2 + ns)
    goal = ca.SX.sym("goal", 3)
    risk_col = ca.SX.sym("risk", 5 * lay.jc)
    cons_col = ca.SX.sym("cons", CONS * lay.kc * (1 if ns else 0))
    wpos = ca.SX.sym("wpos", 2)
    table = ca.SX.sym("table", 4 if local_map else lay.nodes * lay.nodes)
    p = ca.vertcat(goal, risk_col, cons_col, wpos, table)
    funs = step_functions(cfg, lay, window)
    if local_map:
        funs = dataclasses.replace(funs, interp=ca.interpolant("map_patch", "linear", [[0.0, window.h]] * 2))
    nxt = symbolic_step(cfg, x, u) + ([u[2], u[3]] if ns else [])
    # every cost term's share of a stage, its state terms at x (``riskmpc.planning.costs``)
    stage = StageSymbols(cfg, funs, x, u, x, goal, risk_col, wpos, table, last=True)
    share = {term.name: term.smooth(stage) for term in COST_TERMS}
    control, smooth = share["control"], share["smoothness"]
    tracking, terminal, risk, map_term = share["tracking"], share["terminal"], share["risk"], share["map"]
    at_x = tracking + risk + map_term
    if ns:
        at_x = at_x + r.slack_weight * x[7] + r.static_slack_weight * x[8]
    safety = None
    if ns and lay.kc:
        _, _, rows = safety_rows(funs.margins, lay, x[0], x[1], cons_col, x[7], x[8])
        safety = ca.vertcat(*rows)
    return OcpExpressions(x, u, p, ca.vertcat(*nxt), control + smooth, control + smooth + at_x, at_x + terminal,
                          safety)


def stage_parameters(p: FloatArray, lay: Layout, x0: FloatArray, patches: FloatArray | None = None
                     ) -> FloatArray:
    """The OCP's per-stage parameters (N+1, np) cut from the NLP's parameter vector [goal, risk (N, 5 jc),
    cons (N, CONS kc), wpos, table]: stage k >= 1 gets the columns of step k (index k - 1), stage 0 those of
    step 1 (its state terms are constant and not in the cost). Unused constraint slots, at FAR (1 km
    from the origin) in the NLP, move 100 m from the robot x0: still inactive, and within the finite upper
    bound the QP needs (_H_BIG).

    With ``patches`` (N+1, 6), the map patches of the stages' linearisation points
    (``ReachWindow.patches``), the OCP of ``ocp_expressions(..., local_map=True)``: stage k's [wpos, table]
    is patches[k] (and ``p`` may stop after the window origin, ``parameters(..., table=False)``)."""
    n = lay.n
    nr, ncons = 5 * lay.jc, CONS * lay.kc * (1 if lay.ns else 0)
    tail = 3 + n * (nr + ncons)
    if p.shape[0] < tail:
        raise ValueError(f"p must hold at least {tail} NLP parameters for this layout, got {p.shape[0]}")
    # the rest of a row: the NLP's table tail, the same for every stage, or the stage's own patch
    rest = np.asarray(p[tail:], dtype=np.float64)[None, :] if patches is None else np.asarray(patches, dtype=float)
    if patches is not None and rest.shape != (n + 1, 6):
        raise ValueError(f"patches must have shape ({n + 1}, 6), got {rest.shape}")
    out = np.empty((n + 1, 3 + nr + ncons + rest.shape[1]))
    _stage_rows(frozen(p), n, nr, ncons, frozen(x0), frozen(rest), FAR, out)
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _stage_rows(p: np.ndarray, n: int, nr: int, ncons: int, x0: np.ndarray, rest: np.ndarray, far: float,
                out: np.ndarray) -> None:  # pragma: no cover - compiled
    """``stage_parameters`` into out (N+1, np): [goal (3), risk columns of the stage's step, constraint slots
    of that step (unused ones, at ``far``, moved to x0 + (100, 0)), rest (the table tail of p, the same for
    every stage: rest (1, .); or the stage's patch: rest (N+1, 6))]."""
    nrest = rest.shape[1]
    for k in range(n + 1):
        i = max(k - 1, 0)  # stage 0 takes step 1's columns
        out[k, 0], out[k, 1], out[k, 2] = p[0], p[1], p[2]
        for c in range(nr):
            out[k, 3 + c] = p[3 + i * nr + c]
        base = 3 + n * nr + i * ncons
        for slot in range(0, ncons, CONS):
            cx, cy = p[base + slot], p[base + slot + 1]
            unused = cx == far and cy == far
            out[k, 3 + nr + slot] = x0[0] + 100.0 if unused else cx
            out[k, 3 + nr + slot + 1] = x0[1] if unused else cy
            for c in range(2, CONS):
                out[k, 3 + nr + slot + c] = p[base + slot + c]
        row = k if rest.shape[0] > 1 else 0
        for c in range(nrest):
            out[k, 3 + nr + ncons + c] = rest[row, c]


def _apply_options(opts: Any, options: dict[str, Any]) -> None:
    """Set acados solver options, each error naming the option and the value."""
    for key, value in options.items():
        if key.startswith("_") or not hasattr(opts, key):
            raise ValueError(f"planner.solver.acados_options: unknown acados solver option {key!r}")
        try:
            setattr(opts, key, value)
        except Exception as exc:  # acados_template raises bare Exceptions for bad values
            raise ValueError(f"planner.solver.acados_options.{key}: acados rejects {value!r}: {exc}") from exc


def check_options(template: Any, options: dict[str, Any]) -> None:
    """Validate ``solver.acados_options`` on a scratch options object (at planner construction, not in the
    loop, where a failing build would only show as braking)."""
    if options:
        _apply_options(template.AcadosOcpOptions(), options)


class AcadosOcp:
    """One layout's acados solver with direct ctypes entry points (the template's setters check dimensions
    on every call, ~10 us each; a step makes ~60 calls)."""

    def __init__(self, cfg: PlannerConfig, lay: Layout, window: Any, mode: str) -> None:
        if not lay.slack_states:
            raise ValueError("the acados OCP needs the uniform layout (slack_states)")
        self.cfg, self.lay, self.mode = cfg, lay, mode
        # RTI linearises once per step: its map term reads each stage's 2 x 2 patch of the table (``set_params``)
        self.local_map = mode == "rti"
        n, ns = lay.n, lay.ns
        self.nx, self.nu = 7 + ns, 2 + ns
        ocp, self.np_stage = self._ocp(cfg, lay, window, mode, self.local_map)
        key = self._key(ocp)
        self.key = key
        cache = codegen_cache_dir(cfg) / f"acados_{key}"
        name = f"rmpc_{key[:12]}"
        ocp.model.name = name
        ocp.code_export_directory = str(cache / "c_generated_code")
        json_file = str(cache / "ocp.json")
        template = load_template()
        lib = cache / "c_generated_code" / f"libacados_ocp_solver_{name}.so"
        t0 = time.perf_counter()
        if shutil.which("make") is None:
            raise AcadosUnavailable("acados builds its solvers with `make`, which is not on PATH")
        try:
            cache.mkdir(parents=True, exist_ok=True)
            lock_fd = os.open(cache / ".lock", os.O_CREAT | os.O_RDWR, 0o644)
        except OSError as exc:
            if not (cache / ".lock").is_file():
                raise AcadosUnavailable(f"the acados solver cache {cache} cannot be written ({exc})") from None
            lock_fd = os.open(cache / ".lock", os.O_RDONLY)  # a read-only cache: usable if the solver is built
        out = io.StringIO()
        with os.fdopen(lock_fd) as lock, contextlib.redirect_stdout(out):
            fcntl.flock(lock, fcntl.LOCK_EX)
            fresh = not lib.is_file()
            bad = None if fresh else check_library(lib)
            if bad is not None and discard_library(lib, bad):  # truncated, corrupted or unsealed: rebuilt
                fresh = True
            for attempt in range(2):  # a library left broken by a killed build is rebuilt once
                cwd = os.getcwd()
                try:
                    self.solver = template.AcadosOcpSolver(ocp, json_file=json_file, build=fresh,
                                                           generate=fresh, verbose=False)
                    break
                except Exception as exc:  # acados_template raises bare Exceptions and OSErrors
                    if not lib.is_file():
                        raise AcadosUnavailable(
                            f"acados could not build its solver in {cache} (C compiler `{os.environ.get('CC', 'cc')}`"
                            f" and `make` needed): {type(exc).__name__}: {exc} {out.getvalue()[-300:]}"
                        ) from exc
                    if attempt == 1 or fresh:
                        raise AcadosUnavailable(f"acados could not load {lib}: {exc}") from exc
                    if not discard_library(lib, f"acados cannot load it ({type(exc).__name__}: {exc})"):
                        raise AcadosUnavailable(f"acados could not load {lib} and cannot rebuild it: {exc}") from exc
                    fresh = True
                finally:
                    os.chdir(cwd)
            if fresh:
                try:
                    seal_library(lib)
                except OSError as exc:  # the solver runs; the next process rebuilds it
                    _log.warning("acados solver %s built but not sealed (%s): it will be rebuilt", lib, exc)
        self.build_ms = (time.perf_counter() - t0) * 1e3
        self.compiled_now = fresh
        s = self.solver
        lib_ = s.shared_lib
        self._solve = getattr(lib_, f"{name}_acados_solve")
        self._solve.argtypes = [ctypes.c_void_p]
        self._solve.restype = ctypes.c_int
        self._params = getattr(lib_, f"{name}_acados_update_params")
        self._params.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.POINTER(ctypes.c_double), ctypes.c_int]
        self._params.restype = ctypes.c_int
        vp = ctypes.c_void_p
        for fn in (lib_.ocp_nlp_out_set, lib_.ocp_nlp_out_get, lib_.ocp_nlp_constraints_model_set):
            fn.argtypes = [vp, vp, vp, ctypes.c_int, ctypes.c_char_p, vp]
        self._out_set, self._out_get = lib_.ocp_nlp_out_set, lib_.ocp_nlp_out_get
        self._cons_set = lib_.ocp_nlp_constraints_model_set
        self._get_int = lib_.ocp_nlp_get
        self._get_int.argtypes = [vp, vp, ctypes.c_char_p, vp]  # (config, solver, field, value)
        dims_get = lib_.ocp_nlp_dims_get_from_attr
        dims_get.argtypes = [vp, vp, vp, ctypes.c_int, ctypes.c_char_p]
        dims_get.restype = ctypes.c_int
        # the multipliers of all stages in one buffer each (stage k a view): a shift by one stage is one slice
        # copy per run of stages of equal size (``shift_multipliers``)
        lam_sizes = [int(dims_get(s.nlp_config, s.nlp_dims, s.nlp_out, k, b"lam")) for k in range(n + 1)]
        pi_sizes = [int(dims_get(s.nlp_config, s.nlp_dims, s.nlp_out, k, b"pi")) for k in range(n)]
        self._lam_flat, self.lam, self._lam_runs = stage_buffers(lam_sizes, n - 1)
        self._pi_flat, self.pi, self._pi_runs = stage_buffers(pi_sizes, n - 1)
        self.xs = np.zeros((n + 1, self.nx))
        self.us = np.zeros((n, self.nu))
        self.p = np.zeros((n + 1, self.np_stage))
        self.x0 = np.zeros(self.nx)
        # the buffers are written in place only: their addresses, taken once (a ctypes pointer costs ~3 us, and
        # a step passes ~100 of them)
        dbl = ctypes.POINTER(ctypes.c_double)
        self._p_ptr = [self.p[k].ctypes.data_as(dbl) for k in range(n + 1)]
        self._x0_ptr = self.x0.ctypes.data
        self._xs_ptr = [self.xs[k].ctypes.data for k in range(n + 1)]
        self._us_ptr = [self.us[k].ctypes.data for k in range(n)]
        self._lam_ptr = [a.ctypes.data for a in self.lam]
        self._pi_ptr = [a.ctypes.data for a in self.pi]
        # acados weights stage k's cost by its time step (an integral of the cost rate); the NLP sums them
        cost_set = lib_.ocp_nlp_cost_model_set
        cost_set.argtypes = [vp, vp, vp, ctypes.c_int, ctypes.c_char_p, vp]
        one = ctypes.c_double(1.0)
        for k in range(n):
            cost_set(s.nlp_config, s.nlp_dims, s.nlp_in, k, b"scaling", ctypes.byref(one))
        # stage 0 has no safety rows (x_0 is fixed); the control-horizon holds bind from stage nc on
        if ns and lay.kc:
            s.constraints_set(0, "lh", np.full(lay.kc, -_H_BIG))
        if lay.nc < n:
            for k in range(lay.nc):
                s.constraints_set(k, "lg", np.concatenate([[-cfg.angular_accel_max], [-_BIG, -_BIG]]))
                s.constraints_set(k, "ug", np.concatenate([[cfg.angular_accel_max], [_BIG, _BIG]]))

    # ------------------------------------------------------------------ formulation
    @staticmethod
    def _ocp(cfg: PlannerConfig, lay: Layout, window: Any, mode: str, local_map: bool) -> tuple[Any, int]:
        template = load_template()
        sc = solver_options(cfg, AcadosOptions)
        n, ns = lay.n, lay.ns
        nx, nu = 7 + ns, 2 + ns
        tw, dt = cfg.tau_w, cfg.dt
        e = ocp_expressions(cfg, lay, window, local_map=local_map)
        x, u, p = e.x, e.u, e.p
        model = template.AcadosModel()
        model.name = "riskmpc"
        model.x, model.u, model.p = x, u, p
        model.disc_dyn_expr = e.dynamics
        model.cost_expr_ext_cost_0 = e.cost_0
        model.cost_expr_ext_cost = e.cost
        model.cost_expr_ext_cost_e = e.cost_e
        ocp = template.AcadosOcp()
        ocp.model = model
        ocp.dims.N = n
        ocp.cost.cost_type_0 = ocp.cost.cost_type = ocp.cost.cost_type_e = "EXTERNAL"
        c = ocp.constraints
        if e.safety is not None:
            model.con_h_expr = e.safety
            model.con_h_expr_e = e.safety
            c.lh, c.uh = np.zeros(lay.kc), np.full(lay.kc, _H_BIG)
            c.lh_e, c.uh_e = np.zeros(lay.kc), np.full(lay.kc, _H_BIG)
        lo_u = [cfg.v_min, -cfg.w_max] + [0.0] * ns
        hi_u = [cfg.v_max, cfg.w_max] + [_BIG] * ns
        c.idxbu = np.arange(nu)
        c.lbu, c.ubu = np.array(lo_u, dtype=float), np.array(hi_u, dtype=float)
        # (28): (w_cmd - w) / tau_w in [-a, a]; holds u = u_prev from stage nc on (bounds set per stage)
        rows_c = [np.eye(1, nx, 4)[0] * (-1.0 / tw)]
        rows_d = [np.eye(1, nu, 1)[0] * (1.0 / tw)]
        lg, ug = [-cfg.angular_accel_max], [cfg.angular_accel_max]
        if lay.nc < n:
            for i in range(2):
                rows_c.append(-np.eye(1, nx, 5 + i)[0])
                rows_d.append(np.eye(1, nu, i)[0])
                lg.append(0.0)
                ug.append(0.0)
        c.C, c.D = np.array(rows_c), np.array(rows_d)
        c.lg, c.ug = np.array(lg), np.array(ug)
        c.x0 = np.zeros(nx)
        ocp.parameter_values = np.zeros(int(p.shape[0]))
        o = ocp.solver_options
        o.tf = n * dt
        o.integrator_type = "DISCRETE"
        o.nlp_solver_type = "SQP_RTI" if mode == "rti" else "SQP"
        o.hessian_approx = "EXACT"
        o.regularize_method = "CONVEXIFY"  # PROJECT / MIRROR: QP failures at ~1 in 10 steps (10 walkers)
        o.qp_solver = "PARTIAL_CONDENSING_HPIPM"
        o.qp_solver_cond_N = max(1, n // 4)  # condensed to 3 stages at N = 12: ~25 % less QP time than none
        o.hpipm_mode = "SPEED"
        o.qp_solver_warm_start = 1
        o.qp_solver_iter_max = 50
        if mode == "sqp":
            o.nlp_solver_max_iter = sc.max_iter
            o.tol = sc.tolerance
            o.globalization = "MERIT_BACKTRACKING"
        o.print_level = 0
        _apply_options(o, sc.acados_options)
        return ocp, int(p.shape[0])

    @staticmethod
    def _key(ocp: Any) -> str:
        m = ocp.model
        h = hashlib.sha256()
        # the generated ocp.json holds absolute paths of the acados installation: part of the key
        h.update(f"{_FORMULATION}|{WHEEL}|{ca.__version__}|{install_dir(acados_home()).resolve()}".encode())  # type: ignore[attr-defined]
        outs = [m.disc_dyn_expr, m.cost_expr_ext_cost_0, m.cost_expr_ext_cost, m.cost_expr_ext_cost_e]
        if m.con_h_expr is not None and not isinstance(m.con_h_expr, list):
            outs += [m.con_h_expr]
        h.update(ca.Function("ocp", [m.x, m.u, m.p], outs).serialize().encode())
        # every option and bound is baked into the generated C: all of them are part of the key
        parts = {name: vars(getattr(ocp, name)) for name in ("constraints", "cost", "solver_options", "dims")}
        h.update(json.dumps(parts, sort_keys=True, default=lambda v: np.asarray(v).tolist()).encode())
        return h.hexdigest()[:24]

    # ------------------------------------------------------------------ numbers
    def set_params(self, p: FloatArray, x0: FloatArray, patches: FloatArray | None = None) -> None:
        """The per-stage parameters (``stage_parameters``) into the solver; ``patches``: the map patches of
        the stages' linearisation points, for an RTI OCP (``local_map``)."""
        self.p[:] = stage_parameters(p, self.lay, x0, patches)
        cap = self.solver.capsule
        for k in range(self.lay.n + 1):
            self._params(cap, k, self._p_ptr[k], self.np_stage)

    def set_iterate(self, xs: FloatArray, us: FloatArray) -> None:
        """The iterate (x (N+1, nx), u (N, nu)) into the solver; x_0 is also fixed by its bounds."""
        s = self.solver
        self.x0[:] = xs[0]
        self.xs[:] = xs
        self.us[:] = us
        cfg_, dims, out, inn = s.nlp_config, s.nlp_dims, s.nlp_out, s.nlp_in
        self._cons_set(cfg_, dims, inn, 0, b"lbx", self._x0_ptr)
        self._cons_set(cfg_, dims, inn, 0, b"ubx", self._x0_ptr)
        for k in range(self.lay.n + 1):
            self._out_set(cfg_, dims, out, k, b"x", self._xs_ptr[k])
            if k < self.lay.n:
                self._out_set(cfg_, dims, out, k, b"u", self._us_ptr[k])

    def shift_multipliers(self, warm: bool, shift: bool = True) -> None:
        """Shift the multipliers of the last solve by one stage, as the primal warm start is shifted (stages
        whose neighbour has other dimensions keep theirs), or keep them (``shift`` false); zero them for a
        cold start."""
        s = self.solver
        cfg_, dims, out = s.nlp_config, s.nlp_dims, s.nlp_out
        n = self.lay.n
        if warm and not shift:
            return
        if warm:
            for k in range(n + 1):
                self._out_get(cfg_, dims, out, k, b"lam", self._lam_ptr[k])
            for k in range(n):
                self._out_get(cfg_, dims, out, k, b"pi", self._pi_ptr[k])
            # stage k takes stage k + 1's multipliers where both have the same size (k < N - 1; stage N - 1 of
            # pi and stage N - 1 of lam keep theirs): within a run of equal sizes, one overlapping slice copy
            for flat, runs in ((self._lam_flat, self._lam_runs), (self._pi_flat, self._pi_runs)):
                for lo, hi, size in runs:
                    flat[lo : hi - size] = flat[lo + size : hi]
        else:
            self._lam_flat.fill(0.0)
            self._pi_flat.fill(0.0)
        for k in range(n + 1):
            self._out_set(cfg_, dims, out, k, b"lam", self._lam_ptr[k])
        for k in range(n):
            self._out_set(cfg_, dims, out, k, b"pi", self._pi_ptr[k])

    def solve(self) -> int:
        """One acados solve. acados 0.2 printf()s every QP failure; the solver's status reports it, so the
        process's stdout (fd 1) is pointed at /dev/null for the call (C buffers flushed before it is restored)."""
        try:
            if sys.stdout is not None:
                sys.stdout.flush()
            saved = os.dup(1)
        except (AttributeError, OSError, ValueError):  # no usable stdout (a daemon): solve without the redirect
            return int(self._solve(self.solver.capsule))
        try:
            os.dup2(_devnull(), 1)
            code = int(self._solve(self.solver.capsule))
            _libc().fflush(None)
        finally:
            os.dup2(saved, 1)
            os.close(saved)
        return code

    def read_controls(self) -> FloatArray:
        """The solution's controls (N, nu); its states are not needed: the plan is the controls' rollout."""
        s = self.solver
        cfg_, dims, out = s.nlp_config, s.nlp_dims, s.nlp_out
        for k in range(self.lay.n):
            self._out_get(cfg_, dims, out, k, b"u", self._us_ptr[k])
        return self.us.copy()

    def iterations(self) -> int:
        it = ctypes.c_int(0)
        self._get_int(self.solver.nlp_config, self.solver.nlp_solver, b"sqp_iter", ctypes.byref(it))
        return int(it.value)


def stage_buffers(sizes: list[int], upto: int) -> tuple[FloatArray, list[FloatArray], list[tuple[int, int, int]]]:
    """One zeroed buffer for stages of the given sizes, the stages' views into it, and the runs of consecutive
    stages k < ``upto`` that take their successor's values in a shift (those of its size), as (start, end, size):
    buffer offsets from the run's first stage to the end of the successor of its last."""
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    flat = np.zeros(int(offsets[-1]))
    views = [flat[offsets[k] : offsets[k + 1]] for k in range(len(sizes))]
    runs: list[tuple[int, int, int]] = []
    k = 0
    while k < upto:
        if sizes[k] != sizes[k + 1] or sizes[k] == 0:
            k += 1
            continue
        start = k
        while k < upto and sizes[k + 1] == sizes[start]:
            k += 1
        runs.append((int(offsets[start]), int(offsets[k] + sizes[start]), sizes[start]))  # stages start .. k - 1
    return flat, views, runs


_DEVNULL: int | None = None
_LIBC: Any = None


def _devnull() -> int:
    global _DEVNULL
    if _DEVNULL is None:
        _DEVNULL = os.open(os.devnull, os.O_WRONLY)
    return _DEVNULL


def _libc() -> Any:
    global _LIBC
    if _LIBC is None:
        _LIBC = ctypes.CDLL(None)
        _LIBC.fflush.argtypes = [ctypes.c_void_p]
    return _LIBC


STATUS = {0: "Solve_Succeeded", 1: "NaN_Detected", 2: "Maximum_Iterations_Exceeded", 3: "Minimum_Step",
           4: "QP_Failure", 5: "Ready"}
