"""The speed work, functionally: the benchmark's output, the time budget, the point evaluation of the risk map,
the reach window of the NLP, the exact pruning of safety constraints. Nothing here asserts on wall-clock time."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.interpolate import RegularGridInterpolator
from scipy.ndimage import gaussian_filter

from riskmpc.config import PlannerConfig
from riskmpc.mapping.risk_map import risk_map
from riskmpc.model.limits import clip_controls, reach_bound
from riskmpc.planning import risk as rk
from riskmpc.planning.costs.map import MapRiskTable, map_gaussian_nodes, map_risk_exact
from riskmpc.planning.planner import Planner
from riskmpc.planning.problem import ProblemData
from riskmpc.planning.risk import safety_violation
from riskmpc.planning.solvers import cold_guess, make_solver
from riskmpc.planning.solvers.base import best_rollout
from riskmpc.planning.solvers.interior_point import FatropSolver, IpoptSolver
from riskmpc.planning.solvers.nlp.budget import TimeBudget
from riskmpc.planning.solvers.nlp.window import ReachWindow
from riskmpc.scenario import load_config
from riskmpc.types import Observation, PlanStatus, Prediction, RobotState, Track
from tests.helpers import paper_planner_config, problem

NO_CODEGEN = {"solver": {"codegen": False, "max_solve_ms": 1e5}}  # results must not depend on the load


def _prediction(data) -> Prediction:  # type: ignore[no-untyped-def]
    j = data.num_obstacles
    return Prediction(mean=data.obs_mean, cov=data.obs_cov, ids=tuple(range(j)), radii=data.obs_radius, dt=0.15)


def _full_map(data, cfg):  # type: ignore[no-untyped-def]
    g = data.occupancy
    xs, ys = g.cell_centers()
    r = cfg.risk
    return xs, ys, risk_map(g.probabilities, xs, ys, _prediction(data), r.alpha, r.beta, r.gamma, r.sigma_d, r.sigma_u)


# ----------------------------------------------------------------------------- point risk == risk map
@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 6))
def test_point_risk_of_the_mpc_equals_the_full_risk_map(seed, obstacles):
    """The MPC evaluates R_k(c(p)) of (16)-(18) only where it needs it (``map_risk_exact``, the per-solve
    table of the sampling solver, the node table of the NLP): each equals the full map of figures."""
    cfg, data = problem(paper_planner_config(NO_CODEGEN), obstacles=obstacles, static=0, seed=seed)
    xs, ys, full = _full_map(data, cfg)
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0.0, 10.0, (40, 2))
    ix = np.floor(pts[:, 0] / 0.2).astype(int)
    iy = np.floor(pts[:, 1] / 0.2).astype(int)
    np.testing.assert_allclose(map_risk_exact(pts[:, 0], pts[:, 1], data, cfg), full[iy, ix], rtol=1e-10, atol=1e-12)
    table = MapRiskTable(data, cfg, data.x0[:2], 3.0)
    np.testing.assert_allclose(table(pts[:, 0], pts[:, 1]), full[iy, ix], rtol=1e-10, atol=1e-12)
    # beta D + gamma U at nodes = the map minus its occupancy term, at cell centres
    sub = slice(3, 30)
    dyn = map_gaussian_nodes(xs[sub], ys[sub], data, cfg)
    occ = cfg.risk.alpha * data.occupancy.probabilities[sub, sub]
    np.testing.assert_allclose(dyn, full[sub, sub] - occ, rtol=1e-10, atol=1e-12)


def test_reach_window_is_the_blurred_map_on_its_nodes():
    """The NLP's map table: at every node, alpha * (occupancy blurred by one cell, bilinear between cell
    centres, edge value continuing off the grid) + beta D + gamma U, the same as computed on the whole grid."""
    cfg = paper_planner_config(NO_CODEGEN)
    for seed, xy in enumerate([(2.5, 2.5), (0.1, 0.3), (9.9, 9.7), (-3.0, 5.0), (5.0, 14.0)]):
        cfg, data = problem(cfg, obstacles=3, static=0, seed=seed)
        data = dataclasses.replace(data, x0=np.array([xy[0], xy[1], 0.0, 0.0, 0.0]))
        win = ReachWindow(cfg)
        (wx0, wy0), table = win.values(data)
        assert table.shape == (win.nodes, win.nodes)
        og = data.occupancy
        ny, nx = og.shape
        blurred = gaussian_filter(og.probabilities, 1.0, mode="nearest")
        xs = wx0 + win.h * np.arange(win.nodes)
        ys = wy0 + win.h * np.arange(win.nodes)
        fx = np.clip((xs - og.origin[0]) / og.resolution - 0.5, 0, nx - 1)
        fy = np.clip((ys - og.origin[1]) / og.resolution - 0.5, 0, ny - 1)
        interp = RegularGridInterpolator((np.arange(ny), np.arange(nx)), blurred)
        gy, gx = np.meshgrid(fy, fx, indexing="ij")
        expected = cfg.risk.alpha * interp(np.stack([gy, gx], -1)) + map_gaussian_nodes(xs, ys, data, cfg)
        np.testing.assert_allclose(table, expected, rtol=1e-12, atol=1e-12)
        # the window holds every position reachable within the horizon
        reach = cfg.v_max * cfg.prediction_horizon * cfg.dt
        assert xs[0] <= xy[0] - reach and xs[-1] >= xy[0] + reach
        assert ys[0] <= xy[1] - reach and ys[-1] >= xy[1] + reach



@pytest.mark.parametrize("grid", [True, False])
def test_reach_window_patches_are_the_table_around_each_position(grid):
    """``ReachWindow.patches``: for each position the lower-left node and the table's values at the 2 x 2
    nodes of the window cell holding it (the edge cell outside the window), computed without the table, to
    round-off; with or without an occupancy grid (then the prior)."""
    cfg = paper_planner_config({**NO_CODEGEN, "grid": {"prior": 0.3}})  # not 0.5: the prior of a missing grid shows
    rng = np.random.default_rng(3)
    for seed, xy in enumerate([(2.5, 2.5), (0.1, 0.3), (9.9, 9.7), (-3.0, 5.0)]):
        cfg, data = problem(cfg, obstacles=3, static=0, seed=seed)
        data = dataclasses.replace(data, x0=np.array([xy[0], xy[1], 0.0, 0.0, 0.0]),
                                   occupancy=data.occupancy if grid else None)
        win = ReachWindow(cfg)
        (wx0, wy0), table = win.values(data)
        pos = np.array(xy) + rng.uniform(-3.5, 3.5, (40, 2))  # partly outside the window
        pos[0] = wx0 + win.h * 5, wy0 + win.h * 9  # on a node (either cell: the interpolant is continuous)
        got = win.patches(data, pos)
        ix = np.clip(np.floor((pos[:, 0] - wx0) / win.h), 0, win.nodes - 2).astype(int)
        iy = np.clip(np.floor((pos[:, 1] - wy0) / win.h), 0, win.nodes - 2).astype(int)
        np.testing.assert_allclose(got[:, 0], wx0 + ix * win.h, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got[:, 1], wy0 + iy * win.h, rtol=0, atol=1e-12)
        expected = np.stack([table[iy, ix], table[iy, ix + 1], table[iy + 1, ix], table[iy + 1, ix + 1]], 1)
        np.testing.assert_allclose(got[:, 2:], expected, rtol=1e-12, atol=1e-13)
        inside = (pos[:, 0] >= wx0) & (pos[:, 0] < wx0 + win.h * (win.nodes - 1))
        assert inside.any() and not inside.all()


# ----------------------------------------------------------------------------- exact pruning
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10_000), st.floats(0.0, 1.25))
def test_constraints_left_out_hold_for_every_feasible_rollout(seed, v0):
    """A safety constraint (30) is left out at step i only if |mu - p_0| - reach_i - d_safe - c sqrt(lambda)
    > 0.25 m; then every rollout that respects (4) and (28) satisfies it."""
    cfg, data = problem(paper_planner_config(NO_CODEGEN), obstacles=6, static=4, seed=seed)
    data = dataclasses.replace(data, x0=np.array([data.x0[0], data.x0[1], 0.3, v0, 0.1]))
    r = cfg.risk
    rng = np.random.default_rng(seed)
    u = rng.uniform([-1.0, -3.0], [3.0, 3.0], (64, cfg.prediction_horizon, 2))
    _, x = clip_controls(u, data.x0, cfg)  # (64, N+1, 5) feasible rollouts
    n = cfg.prediction_horizon
    reach = reach_bound(data.x0, cfg) * cfg.dt * np.arange(1, n + 1)
    kappa = rk.chance_quantile(r.chance_epsilon)
    mean = np.transpose(data.obs_mean, (1, 0, 2))
    ds = rk.safe_distance(cfg.robot_radius, data.obs_radius, r.d_margin)
    sl = data.sqrt_lambda.T
    bound = np.hypot(mean[..., 0] - data.x0[0], mean[..., 1] - data.x0[1]) - reach[:, None] - ds - max(
        r.k_sigma, kappa) * sl
    cov = np.transpose(data.obs_cov, (1, 0, 2, 3))
    g = rk.safety_margin(
        rk.NumpyOps, x[:, 1:, 0, None] - mean[None, ..., 0], x[:, 1:, 1, None] - mean[None, ..., 1],
        cov[None, ..., 0, 0], cov[None, ..., 0, 1], cov[None, ..., 1, 1], sl[None], ds[None, None],
        mode="chance", k_sigma=r.k_sigma, kappa=kappa, smooth=False,
    )
    assert np.all(g[:, bound > 0.25] > 0)
    dist = np.hypot(x[:, 1:, 0] - data.x0[0], x[:, 1:, 1] - data.x0[1])
    assert np.all(dist <= reach[None] + 1e-9)


def test_nlp_solution_does_not_depend_on_the_slot_count_when_all_fit():
    cfg_a, data = problem(paper_planner_config(NO_CODEGEN), obstacles=3, static=2, seed=2)
    cfg_b = paper_planner_config({"solver": {**NO_CODEGEN["solver"], "constraint_slots": 40}})
    a = IpoptSolver(cfg_a).solve(data, cold_guess(data, cfg_a))
    b = IpoptSolver(cfg_b).solve(data, cold_guess(data, cfg_b))
    assert a.success and b.success
    np.testing.assert_allclose(a.controls, b.controls, atol=1e-4)


# ----------------------------------------------------------------------------- solvers
def test_fatrop_and_ipopt_solve_the_same_nlp():
    cfg, data = problem(paper_planner_config(NO_CODEGEN), obstacles=3, static=2, seed=2)
    outs = [cls(cfg).solve(data, cold_guess(data, cfg)) for cls in (IpoptSolver, FatropSolver)]
    assert all(o.success for o in outs), [o.message for o in outs]
    np.testing.assert_allclose(outs[0].controls, outs[1].controls, atol=2e-3)
    np.testing.assert_allclose(outs[0].states, outs[1].states, atol=2e-3)
    cfg_f = paper_planner_config({"solver": {"codegen": False, "type": "fatrop"}})
    assert isinstance(make_solver(cfg_f), FatropSolver)


@pytest.mark.parametrize("solver_cls", [IpoptSolver, FatropSolver])
def test_both_nlp_layouts_give_the_same_plan(solver_cls):
    """Slacks as controls of their stage (fatrop's layout) or as states (IPOPT's): the same NLP, the same plan
    from the same start, and the same warm start (pack / unpack round trip)."""
    cfg, data = problem(paper_planner_config(NO_CODEGEN), obstacles=3, static=2, seed=2)
    outs = []
    for flag in (True, False):
        solver = type("S", (solver_cls,), {"slack_states": flag})(cfg)
        guess = cold_guess(data, cfg)
        out = solver.solve(data, guess)
        assert out.success, out.message
        p, lay = solver.params.parameters(data, guess)
        assert lay.slack_states is flag
        slack = np.abs(np.random.default_rng(0).normal(size=(lay.n, lay.ns)))
        z = solver.params.pack(lay, data, out.states, out.controls, slack)
        states, controls, s_back = solver.params.unpack(lay, z)
        np.testing.assert_array_equal(states, out.states)
        np.testing.assert_array_equal(controls, out.controls)
        np.testing.assert_array_equal(s_back, slack)
        outs.append(out)
    np.testing.assert_allclose(outs[0].controls, outs[1].controls, atol=1e-4)


def test_smooth_costs_of_fatrop_close_to_exact():
    from riskmpc.planning.costs import evaluate_costs

    cfg, data = problem(paper_planner_config(NO_CODEGEN), obstacles=2, static=0, seed=1)
    guess = cold_guess(data, cfg)
    smooth = FatropSolver(cfg).symbolic_costs(data, guess.states, guess.controls, smooth=True)
    exact = {k: float(v[0]) for k, v in evaluate_costs(guess.states[None], guess.controls[None], data, cfg).items()}
    for name in ("tracking", "control", "smoothness", "terminal", "risk"):
        assert smooth[name] == pytest.approx(exact[name], rel=0.05, abs=1e-3), name
    # the map term: bilinear table of the blurred occupancy + D + U, close to the cell values
    assert smooth["map"] == pytest.approx(exact["map"], rel=0.25)


class _ColdPlanner:
    """A planner that forgets its warm start before every step (the control case of the warm-start test)."""

    def __init__(self, inner: Planner) -> None:
        self.inner = inner

    def reset(self) -> None:
        self.inner.reset()

    def plan(self, obs):
        self.inner._prev = None
        return self.inner.plan(obs)


@pytest.mark.parametrize("solver_type", ["ipopt", "fatrop"])
def test_warm_start_from_the_shifted_solution_converges_faster(solver_type):
    """Over the first steps of the paper's closed loop, warm starting each solve from the shifted previous
    solution (primal and dual) needs fewer iterations in total than starting every solve cold. fatrop gains
    much more from it than IPOPT (measured: fatrop about half the iterations, IPOPT about 9 % fewer)."""
    from riskmpc.world.simulator import run_episode

    sc = load_config("paper", {"steps": 15})
    solver = {"codegen": False, "type": solver_type, "max_solve_ms": 1.0e5}
    cfg = paper_planner_config(sc.planner.model_dump(mode="python"), solver=solver)
    sc = sc.model_copy(update={"planner": cfg})
    iters = {}
    for label, planner in (("warm", Planner(cfg)), ("cold", _ColdPlanner(Planner(cfg)))):
        count: list[int] = []
        run_episode(sc, planner, seed=1,
                    callback=lambda k, obs, res, c=count: c.append(res.diagnostics["iterations"]))
        iters[label] = sum(count[1:])  # the first solve is cold in both
    assert iters["warm"] < (0.95 if solver_type == "ipopt" else 0.7) * iters["cold"], iters


@pytest.mark.parametrize("solver_type", ["ipopt", "fatrop", "sampling"])
def test_time_budget_returns_a_usable_plan_with_its_status(solver_type):
    """A solve over its budget stops and returns the best dynamically feasible rollout, flagged
    ``time_limited``; the planner reports ``PlanStatus.TIME_LIMIT`` and applies a control within (28)."""
    over = {"solver": {"codegen": False, "type": solver_type, "max_solve_ms": 1e-3, "samples": 64}}
    cfg, data = problem(paper_planner_config(over), obstacles=3, static=2, seed=4)
    out = make_solver(cfg).solve(data, cold_guess(data, cfg))
    assert out.success and (out.time_limited or solver_type == "sampling")
    u, x = clip_controls(out.controls, data.x0, cfg)
    np.testing.assert_allclose(u, out.controls, atol=1e-9)
    np.testing.assert_allclose(x, out.states, atol=1e-9)
    planner = Planner(cfg)
    track = Track(id=1, times=np.array([0.0, 0.15]), positions=np.array([[4.0, 3.0], [3.9, 3.0]]))
    obs = Observation(time=0.15, robot=RobotState(1.0, 1.0, 0.5, 0.3, 0.0), goal=(8.0, 8.0), tracks=[track])
    r = planner.plan(obs)
    if solver_type != "sampling":
        assert r.status is PlanStatus.TIME_LIMIT
        assert all("best rollout" in a["message"] for a in r.diagnostics["attempts"])
    assert 0.0 <= r.control.v <= cfg.v_max and abs(r.control.w) <= cfg.w_max


def test_time_limited_fallback_brakes_when_the_plans_drive_into_an_obstacle():
    """A solve out of iterations falls back to the cheapest dynamically feasible rollout by the exact cost:
    with a person standing 1.5 m ahead and the warm start and iterate driving on at full speed, braking
    (which keeps the safety distance) wins; with the way free, the warm start toward the goal wins."""
    from riskmpc.planning.costs import evaluate_costs
    from riskmpc.planning.solvers import Guess

    cfg = paper_planner_config({"solver": {"type": "fatrop", "codegen": False}})
    n = cfg.prediction_horizon
    forward = np.tile([cfg.v_max, 0.0], (n, 1))
    x0 = np.array([0.0, 0.0, 0.0, 0.5, 0.0])

    def data(person_x: float) -> ProblemData:
        return ProblemData(
            x0=x0, u_prev=np.array([0.5, 0.0]), goal=np.array([10.0, 0.0]), psi_ref=0.0,
            obs_mean=np.tile([person_x, 0.0], (1, n, 1)), obs_cov=np.tile(np.eye(2) * 1e-3, (1, n, 1, 1)),
            obs_radius=np.array([0.3]), static_xy=np.zeros((0, 2)), static_radius=np.zeros(0),
        )

    _, x_go = clip_controls(forward, x0, cfg)
    guess = Guess(controls=forward, states=x_go)
    blocked = data(1.5)
    states, controls, how, slack = best_rollout(blocked, guess, forward.copy(), cfg)
    assert how == "brake" and np.all(controls[:, 0] == 0.0) and np.all(controls[:, 1] == 0.0)
    assert evaluate_costs(states[None], controls[None], blocked, cfg)["safety"][0] == 0.0
    np.testing.assert_array_equal(slack, safety_violation(states[None], blocked, cfg)[0])  # the winner's slack
    assert evaluate_costs(x_go[None], forward[None], blocked, cfg)["safety"][0] > 0.0
    _, _, how, _ = best_rollout(data(30.0), guess, None, cfg)
    assert how == "warm start"


# ----------------------------------------------------------------------------- benchmark
def test_bench_speed_json_structure(tmp_path, capsys):
    import argparse

    from riskmpc.bench.speed import add_bench_speed_parser

    parser = argparse.ArgumentParser(prog="riskmpc")
    add_bench_speed_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["bench-speed", "--obstacles", "1,3", "--steps", "3", "--solver", "sampling",
                              "--json", "--out", str(tmp_path)])
    assert args.func(args) == 0
    printed = json.loads(capsys.readouterr().out)
    written = json.loads((tmp_path / "bench_speed.json").read_text())
    assert printed == written
    assert (tmp_path / "bench_speed.png").stat().st_size > 1000
    cases = printed["cases"]
    assert [c["obstacles"] for c in cases] == [1, 3]
    for c in cases:
        assert c["solver"] == "sampling" and c["predictor"] == "cv"
        for key in ("total_ms", "predict_ms", "map_ms", "solve_ms", "parameters_ms", "library_ms", "report_ms",
                    "do_mpc_ms"):
            assert set(c[key]) == {"p50", "p90", "p99", "max"}, key
            assert all(v is not None and v >= 0 for v in c[key].values())
            assert c[key]["p50"] <= c[key]["p90"] <= c[key]["p99"] <= c[key]["max"]
        assert c["do_mpc_ratio"] > 0 and c["do_mpc_solve_ratio"] > 0
        assert sum(c["status"].values()) == 3
        assert c["gc"]["frozen"] and set(c["gc"]["collections"]) == {"0", "1", "2"}
    import gc

    assert gc.get_freeze_count() == 0  # frozen for the timed steps only
    assert printed["meta"]["gc_frozen_after_build"] is True
    from riskmpc.bench.speed import run_case, speed_scenario

    seen: list[int] = []
    gc.callbacks.append(lambda phase, info: seen.append(gc.get_freeze_count()) if phase == "start" else None)
    try:
        gc.collect()  # the hook works
        case = run_case(speed_scenario(1, steps=3, solver="sampling"), do_mpc=False)
        assert case["gc"]["frozen"] and gc.get_freeze_count() == 0
        gc.freeze()  # a process that froze itself stays frozen
        frozen = gc.get_freeze_count()
        case = run_case(speed_scenario(1, steps=3, solver="sampling"), do_mpc=False)
        assert case["gc"]["frozen"] and gc.get_freeze_count() > frozen // 2  # (freed objects leave it)
    finally:
        gc.unfreeze()
        gc.callbacks.pop()
    assert seen
    (growth,) = printed["summary"]["growth"]
    assert growth["obstacles"] == [1, 3] and growth["obstacle_ratio"] == 3
    assert growth["total_ratio"] == pytest.approx(cases[1]["total_ms"]["p50"] / cases[0]["total_ms"]["p50"])


def test_bench_speed_summary_from_the_cases():
    from riskmpc.bench.speed import format_table, summarize

    def case(solver, predictor, n, total, predict):  # type: ignore[no-untyped-def]
        p = {"p50": total, "p90": total, "p99": total, "max": total}
        q = {"p50": predict, "p90": predict, "p99": predict, "max": predict}
        return {"obstacles": n, "solver": solver, "predictor": predictor, "total_ms": p, "predict_ms": q,
                "map_ms": q, "solve_ms": q, "report_ms": q, "do_mpc_ms": None, "do_mpc_ratio": None,
                "do_mpc_solve_ratio": None, "iterations_p50": 1.0, "status": {"solved": 1}}

    cases = [case("fatrop", "cv", 0, 1.0, 0.1), case("fatrop", "cv", 1, 2.0, 0.2), case("fatrop", "cv", 10, 4.0, 0.3),
             case("fatrop", "cv", 50, 11.8, 0.5), case("fatrop", "neural", 10, 5.0, 1.1),
             case("ipopt", "cv", 1, 1.0, 0.1), case("ipopt", "cv", 2, 3.0, 0.1), case("ipopt", "cv", 10, 9.0, 0.6),
             case("ipopt", "neural", 10, 9.5, 1.0), case("sampling", "cv", 1, 1.0, 0.1),
             case("sampling", "cv", 2, 3.0, 0.1), case("dwa", "cv", 3, 1.0, 0.1)]
    summary = summarize({"cases": cases})
    growth = {(g["solver"], g["predictor"]): g for g in summary["growth"]}
    # one count (neural, dwa): no growth; the zero-obstacle case is left out of ratio and slope
    assert set(growth) == {("fatrop", "cv"), ("ipopt", "cv"), ("sampling", "cv")}
    assert growth[("sampling", "cv")]["total_ratio"] == pytest.approx(3.0)
    assert not growth[("sampling", "cv")]["at_most_linear"]
    fc = growth[("fatrop", "cv")]
    assert fc["obstacles"] == [1, 50] and fc["obstacle_ratio"] == 50 and fc["at_most_linear"]
    assert fc["total_ratio"] == pytest.approx(5.9)
    assert fc["ms_per_obstacle"] == pytest.approx(np.polyfit([1, 10, 50], [2.0, 4.0, 11.8], 1)[0])
    assert fc["ms_per_obstacle"] != pytest.approx((11.8 - 2.0) / 49)  # least squares, not the end points
    ic = growth[("ipopt", "cv")]
    assert ic["total_ratio"] == pytest.approx(9.0) and ic["obstacle_ratio"] == 10 and ic["at_most_linear"]
    cost = {c["solver"]: c for c in summary["predictor_cost"]}
    assert set(cost) == {"fatrop", "ipopt"}  # paired with the cv case of the same solver and count
    assert cost["fatrop"]["predict_ms"] == pytest.approx(0.8) and cost["fatrop"]["total_ms"] == pytest.approx(1.0)
    assert cost["ipopt"]["predict_ms"] == pytest.approx(0.4) and cost["ipopt"]["total_ms"] == pytest.approx(0.5)
    broken = [dict(c, total_ms={"p50": None, "p90": None, "p99": None, "max": None}) if c["obstacles"] == 50 else c
              for c in cases]
    assert {(g["solver"], g["obstacles"][1]) for g in summarize({"cases": broken})["growth"]} == {
        ("fatrop", 10), ("ipopt", 10), ("sampling", 2)}  # a case without a total is left out, not a TypeError
    cases = [c for c in cases if c["solver"] != "ipopt"]
    text = format_table({"cases": cases})
    assert "faster than linear" in text and "neural over cv, fatrop, 10 obstacles: prediction +0.80 ms" in text
    assert "garbage" not in text and "solve p50 =" not in text  # no collections, no split in these cases
    def pct(v: float) -> dict[str, float]:
        return {"p50": v, "p90": v, "p99": v, "max": v}

    split = dict(cases[2], parameters_ms=pct(0.3), library_ms=pct(2.5), solve_ms=pct(3.0))
    assert "fatrop/cv/10: 3.00 = 0.30 + 2.50 + 0.20" in format_table({"cases": [split]})
    for c in cases:
        c["gc"] = {"frozen": True, "collections": {"0": 1, "1": 0, "2": 0}, "max_pause_ms": 0.2}
    assert "generation 0 only, longest pause 0.20 ms" in format_table({"cases": cases})
    ten = next(c for c in cases if (c["solver"], c["predictor"], c["obstacles"]) == ("fatrop", "cv", 10))
    ten["gc"] = {"frozen": False, "collections": {"0": 40, "1": 4, "2": 1}, "max_pause_ms": 61.0}
    text = format_table({"cases": cases})
    assert "fatrop/cv/10: 40/4/1, 61.0 ms" in text and "fatrop/cv/1:" not in text


def test_do_mpc_solves_the_planners_problems_in_either_schedule(monkeypatch):
    """The reference gets ``Planner.last_problem`` of every step, in order, whether it runs after the episode
    (default) or interleaved; its warm-start chain is the same, so are its controls."""
    from riskmpc.bench import do_mpc_reference
    from riskmpc.bench.speed import run_case, speed_scenario
    from riskmpc.planning.planner import Planner

    seen: list[tuple[str, np.ndarray, np.ndarray]] = []
    planned: list[np.ndarray] = []
    orig_step = do_mpc_reference.DoMpcReference.step
    orig_plan = Planner.plan

    def step(self, data):
        u, ms = orig_step(self, data)
        seen.append((schedule, data.x0.copy(), u.copy()))
        return u, ms

    def plan(self, obs):
        out = orig_plan(self, obs)
        planned.append(self.last_problem.x0.copy())
        return out

    monkeypatch.setattr(do_mpc_reference.DoMpcReference, "step", step)
    monkeypatch.setattr(Planner, "plan", plan)
    cases = {}
    for schedule in ("after", "interleaved"):
        planned.clear()
        cases[schedule] = run_case(speed_scenario(2, steps=3, solver="sampling"), interleave=schedule == "interleaved")
        assert cases[schedule]["do_mpc_schedule"] == schedule
        got = [x for s, x, _ in seen if s == schedule]
        # the first call builds the reference on the first problem, then the three steps of the episode
        np.testing.assert_array_equal(np.array(got[1:]), np.array(planned[1:]))
        assert len(got) == 4
    u_after = [u for s, _, u in seen if s == "after"]
    u_inter = [u for s, _, u in seen if s == "interleaved"]
    np.testing.assert_allclose(u_after, u_inter, atol=1e-8)


def test_bench_speed_rejects_bad_arguments():
    from riskmpc.bench.speed import speed_scenario

    with pytest.raises(ValueError, match="obstacles"):
        speed_scenario(-1)
    with pytest.raises(ValueError, match="steps"):
        speed_scenario(3, steps=1)
    sc = speed_scenario(4, steps=5, solver="fatrop")
    assert len(sc.world.moving_obstacles) == 4 and sc.planner.solver.type == "fatrop"
    assert sc.world.sensor.track_range > 20.0  # every walker is tracked
    assert sc.planner.risk.influence_distance is None  # the paper's planner
    with pytest.raises(ValueError, match="profile"):
        speed_scenario(3, profile="fast")
    with pytest.raises(ValueError, match="max_solve_ms"):
        speed_scenario(3, max_solve_ms=0.0)
    import argparse

    from riskmpc.bench.speed import _int_list

    with pytest.raises(argparse.ArgumentTypeError, match="distinct"):
        _int_list("5,5")
    from riskmpc.bench.suites import load_suite

    # "benchmark": the suites' [scenario.planner] block (their time budget) over the paper's planner
    prof = load_suite("paper").scenario["planner"]
    bench = speed_scenario(4, steps=5, solver="fatrop", profile="benchmark")
    assert bench.planner.solver.max_solve_ms == prof["solver"]["max_solve_ms"] == 2000.0
    assert bench.planner.risk.influence_distance == sc.planner.risk.influence_distance
    bench = speed_scenario(4, steps=5, solver="fatrop", profile="benchmark", max_solve_ms=5.0)
    assert bench.planner.solver.type == "fatrop" and bench.planner.solver.max_solve_ms == 5.0
    default = speed_scenario(4, steps=5, solver="lattice", profile="default")
    assert default.planner.risk.influence_distance == PlannerConfig().risk.influence_distance
    assert default.planner.prediction_horizon == PlannerConfig().prediction_horizon
    assert default.planner.v_max == sc.planner.v_max and default.planner.solver.type == "lattice"
    assert bench.world == sc.world.model_copy(update={"moving_obstacles": bench.world.moving_obstacles})


@pytest.mark.slow
def test_compiled_nlp_is_cached_and_gives_the_same_plan(tmp_path):
    """With a C compiler, the NLP is compiled once into the cache folder and reused by a new solver; the
    compiled functions give the same solution as the CasADi virtual machine."""
    import shutil

    if shutil.which("gcc") is None and shutil.which("cc") is None:
        pytest.skip("no C compiler")
    # a generous time budget: on a loaded machine the first (interpreted) solves would lower the iteration limit
    over = {"solver": {"type": "fatrop", "codegen_dir": str(tmp_path), "codegen_after": 0, "max_solve_ms": 1e5}}
    cfg, data = problem(paper_planner_config(over), obstacles=3, static=2, seed=2)
    vm = FatropSolver(paper_planner_config({"solver": {"type": "fatrop", "codegen": False}}))
    ref = vm.solve(data, cold_guess(data, cfg))
    s = FatropSolver(cfg)
    s.solve(data, cold_guess(data, cfg))
    assert s.variant == "vm"
    assert s.wait_until_compiled(timeout=900, fastest=False), s.codegen_error
    assert len(list(tmp_path.glob("*.so"))) == 1 and s.variant == "calls"
    out = s.solve(data, cold_guess(data, cfg))
    assert out.extra["compiled"] == "calls"
    np.testing.assert_allclose(out.controls, ref.controls, atol=1e-6)
    again = FatropSolver(cfg)
    out2 = again.solve(data, cold_guess(data, cfg))
    assert out2.extra["compiled"] == "calls" and again.builds == 1  # loaded from the cache at the first build


def test_paper_config_still_valid_for_every_solver():
    for solver in ("ipopt", "fatrop", "sampling"):
        cfg = load_config("paper", {"planner": {"solver": {"type": solver, "codegen": False}}})
        assert cfg.planner.solver.type == solver


def test_fatrop_ignores_a_dual_warm_start_so_it_is_not_computed():
    """fatrop's iterates do not depend on lam_x0 / lam_g0 (it initialises its multipliers itself), which is why
    ``FatropSolver`` skips the dual shift; IPOPT's do (warm_start_init_point), so IpoptSolver keeps it."""
    cfg, data = problem(paper_planner_config({"solver": {"codegen": False, "type": "fatrop"}}),
                        obstacles=3, static=2, seed=2)
    s = FatropSolver(cfg)
    first = s.solve(data, cold_guess(data, cfg))
    guess = dataclasses.replace(cold_guess(data, cfg), states=first.states, controls=first.controls)
    nlp = s.nlps.current
    assert nlp is not None and not FatropSolver.uses_duals and IpoptSolver.uses_duals
    p, lay = s.params.parameters(data, guess)
    a = nlp.args
    a["x0"][:] = s.params.pack(lay, data, guess.states, guess.controls, s.params.slack_guess(guess.states))
    a["p"][:] = p
    a["lbx"][: lay.nx(0)] = a["ubx"][: lay.nx(0)] = np.concatenate([data.x0, data.u_prev, np.zeros(lay.nx(0) - 7)])
    out = []
    for lam_g, lam_x in ((first.lam_g, first.lam_x), (np.zeros_like(first.lam_g), np.zeros_like(first.lam_x))):
        a["lam_g0"][:] = lam_g
        a["lam_x0"][:] = lam_x
        stats = nlp.call()
        out.append((stats["iter_count"], nlp.res["x"].copy()))
    assert out[0][0] == out[1][0]
    np.testing.assert_array_equal(out[0][1], out[1][1])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    mode=st.sampled_from(["chance", "inflated"]),
    j=st.integers(0, 10),
    m=st.integers(0, 8),
    slots=st.integers(0, 14),
    seed=st.integers(0, 2**31 - 1),
    with_guess=st.booleans(),
)
def test_constraint_slots_follow_the_ranking_rule(mode, j, m, slots, seed, with_guess):
    """``parameters``' safety slots, written out candidate by candidate: at step i a candidate (obstacles, then
    static points) is live when |c - p_0| - reach_i - (d_safe + c sqrt_lambda) <= 0.25 m; the kc live ones of
    smallest margin from the guess's position (ties: candidate order) get the slots, in candidate order; the
    other live ones are counted as dropped (with slots at all)."""
    rng = np.random.default_rng(seed)
    cfg = paper_planner_config(risk={"constraint": mode, "k_sigma": float(rng.uniform(0.0, 3.0)), "static_points": 8},
                         solver={"constraint_slots": slots})
    n, r = cfg.prediction_horizon, cfg.risk
    a = rng.normal(0.0, 0.3, (j, n, 2, 2))
    data = ProblemData(
        x0=np.array([*rng.uniform(-1, 1, 2), 0.3, 0.5, 0.0]), u_prev=np.zeros(2), goal=np.ones(2), psi_ref=0.0,
        obs_mean=rng.uniform(-4, 4, (j, n, 2)), obs_cov=a @ np.swapaxes(a, -1, -2), obs_radius=rng.uniform(0.1, 0.5, j),
        static_xy=rng.uniform(-4, 4, (m, 2)), static_radius=rng.uniform(0.0, 0.3, m),
    )
    solver = IpoptSolver(cfg)
    guess = cold_guess(data, cfg) if with_guess else None
    _, lay = solver.params.parameters(data, guess)
    kappa = rk.chance_quantile(r.chance_epsilon)
    c = max(r.k_sigma, kappa) if mode == "chance" else r.k_sigma
    reach = max(abs(data.x0[3]), abs(cfg.v_max), abs(cfg.v_min)) * cfg.dt * np.arange(1, n + 1)
    ref = np.tile(data.x0[:2], (n, 1)) if guess is None else guess.states[1:, :2]
    ds = cfg.robot_radius + data.obs_radius + r.d_margin
    dsm = cfg.robot_radius + data.static_radius + r.d_margin - (kappa * 1e-6 if mode == "chance" else 0.0)
    want = np.zeros((n, lay.kc, 8))
    want[:, :, 0:2] = 1e3
    want[:, :, 2] = want[:, :, 4] = 1e-4
    dropped = 0
    for i in range(n):
        rows, ranks = [], []
        for k in range(j):
            cov = data.obs_cov[k, i]
            thresh = ds[k] + c * data.sqrt_lambda[k, i]
            rows.append([*data.obs_mean[k, i], cov[0, 0], 0.5 * (cov[0, 1] + cov[1, 0]), cov[1, 1],
                         data.sqrt_lambda[k, i], ds[k], 0.0])
            ranks.append(thresh)
        for k in range(m):
            rows.append([*data.static_xy[k], 0.0, 0.0, 0.0, 0.0, dsm[k], 1.0])
            ranks.append(dsm[k])
        live = [k for k in range(j + m) if np.hypot(rows[k][0] - data.x0[0], rows[k][1] - data.x0[1]) - reach[i]
                - ranks[k] <= 0.25]
        live.sort(key=lambda k: np.hypot(rows[k][0] - ref[i, 0], rows[k][1] - ref[i, 1]) - ranks[k])
        chosen = sorted(live[: lay.kc])
        dropped += len(live) - len(chosen) if lay.kc else 0  # no slots at all: no constraint, none dropped
        for slot, k in enumerate(chosen):
            want[i, slot] = rows[k]
    np.testing.assert_allclose(solver.params.cons, want, rtol=0, atol=1e-12)
    assert solver.params.dropped == dropped


@settings(max_examples=40, deadline=None)
@given(mode=st.sampled_from(["chance", "inflated"]), kc=st.integers(0, 12), seed=st.integers(0, 2**31 - 1))
def test_slack_guess_is_the_smooth_margin_of_the_slots(mode, kc, seed):
    """The initial slacks are max(0, -min g) of ``risk.safety_margin`` (smooth, as in the NLP) over the
    moving-obstacle slots and over the static-point slots of each step, bit for bit."""
    rng = np.random.default_rng(seed)
    cfg = paper_planner_config(risk={"constraint": mode, "k_sigma": float(rng.uniform(0.0, 3.0))})
    solver = IpoptSolver(cfg)
    n = cfg.prediction_horizon
    a = rng.normal(0.0, 0.3, (n, kc, 2, 2))
    cov = a @ np.swapaxes(a, -1, -2)
    cons = np.zeros((n, kc, 8))
    cons[..., :2] = rng.uniform(-3, 3, (n, kc, 2))
    cons[..., 2], cons[..., 3], cons[..., 4] = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    cons[..., 5], cons[..., 6] = rng.uniform(0, 0.5, (n, kc)), rng.uniform(0.3, 1.0, (n, kc))
    cons[..., 7] = rng.random((n, kc)) < 0.4
    solver.params.cons = cons
    states = rng.uniform(-3, 3, (n + 1, 5))
    g = rk.safety_margin(rk.NumpyOps, states[1:, 0:1] - cons[..., 0], states[1:, 1:2] - cons[..., 1], cons[..., 2],
                         cons[..., 3], cons[..., 4], cons[..., 5], cons[..., 6], mode=mode, k_sigma=cfg.risk.k_sigma,
                         kappa=rk.chance_quantile(cfg.risk.chance_epsilon), smooth=True)
    static = cons[..., 7] > 0.5
    want = np.column_stack([np.where(static, np.inf, g).min(axis=1, initial=np.inf),
                            np.where(static, g, np.inf).min(axis=1, initial=np.inf)])
    np.testing.assert_array_equal(solver.params.slack_guess(states), np.maximum(0.0, -want))


def test_time_budget_model_ignores_one_stall_but_not_a_slowdown():
    """The iteration limit the time budget imposes (``TimeBudget.limit``) follows a high estimate of the recent
    per-iteration times that one stall does not move: a 0.4 s solve lowers the limit one level for one solve
    (a decaying maximum held it at 3 for a hundred), a sustained slowdown lowers it at once and fully from its
    second solve, and it comes back once the slow solves have left the window."""
    budget = TimeBudget(max_solve_ms=50.0, max_iter=100)
    limit = 100

    def solved(seconds: float, iterations: int, setup: float) -> int:
        nonlocal limit
        limit = budget.limit(limit, seconds, iterations, setup)
        return limit

    for _ in range(10):
        solved(0.004, 20, 0.001)  # 0.2 ms per iteration: 100 fit in 50 ms
    assert limit == 100
    solved(0.400, 10, 0.001)  # one stall: 40 ms per iteration, counted as 3x 0.2 ms
    assert limit == 50  # one level down for one solve
    for _ in range(3):
        assert solved(0.004, 20, 0.001) == 100
    solved(0.080, 20, 0.001)  # a slowdown to 4 ms per iteration counts at once (3x)
    assert limit <= 50
    for _ in range(2):  # and fully from its second solve on: ~11 iterations fit
        solved(0.080, 20, 0.001)
    assert 3 <= limit <= 10
    for _ in range(25):  # the slow solves leave the window
        solved(0.004, 20, 0.001)
    assert limit == 100
    solved(0.004, 20, 0.400)  # a setup stall alone neither
    solved(0.004, 20, 0.001)
    assert limit == 100


def test_bench_speed_times_a_predictor_calibrated_online_in_the_same_run():
    """``cv+online`` is the constant-velocity predictor through the online calibration whatever the profile
    says (the library's default planner leaves it off): both cases run, are labelled apart, and the summary
    gives the calibrated one's cost over plain CV; a name with another suffix is refused."""
    from riskmpc.bench.speed import bench_speed, speed_scenario

    on = speed_scenario(2, steps=3, solver="lattice", predictor="cv+online", profile="default")
    off = speed_scenario(2, steps=3, solver="lattice", predictor="cv", profile="default")
    assert on.planner.predictor.online_calibration.enabled
    assert on.planner.predictor.type == off.planner.predictor.type == "cv"
    with pytest.raises(ValueError, match="optionally with '\\+online'"):
        speed_scenario(2, steps=3, predictor="cv+fast")
    result = bench_speed([2], ["lattice"], ["cv", "cv+online"], steps=4, do_mpc=False, profile="default")
    assert [c["predictor"] for c in result["cases"]] == ["cv", "cv+online"]
    cost = result["summary"]["predictor_cost"]
    assert [(c["predictor"], c["obstacles"]) for c in cost] == [("cv+online", 2)]
