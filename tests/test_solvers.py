"""Both solvers: the same cost terms give the same number; limits (28) hold for every returned control."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from riskmpc.model.limits import clip_controls
from riskmpc.planning.costs import evaluate_costs
from riskmpc.planning.solvers import cold_guess
from riskmpc.planning.solvers.interior_point import IpoptSolver
from riskmpc.planning.solvers.mppi import SamplingSolver
from tests.helpers import paper_planner_config, problem


def _cell_centre_trajectory(cfg, data, rng):
    """A trajectory whose positions sit on cell centres of the occupancy grid (where c(p) and p agree)."""
    n = cfg.prediction_horizon
    g = data.occupancy
    ix = rng.integers(5, 45, n + 1)
    iy = rng.integers(5, 45, n + 1)
    states = np.zeros((n + 1, 5))
    states[:, 0] = g.origin[0] + (ix + 0.5) * g.resolution
    states[:, 1] = g.origin[1] + (iy + 0.5) * g.resolution
    states[:, 2] = rng.uniform(-3, 3, n + 1)
    states[:, 3:] = rng.uniform(-1, 1, (n + 1, 2))
    controls = rng.uniform(-1, 1, (n, 2))
    return states, controls


@pytest.mark.parametrize("constraint", ["chance", "inflated", "none"])
def test_numpy_and_casadi_exact_costs_agree(constraint):
    cfg = paper_planner_config(risk={"constraint": constraint, "k_sigma": 1.5}, weights={"map": 0.7})
    rng = np.random.default_rng(5)
    for seed in range(3):
        cfg, data = problem(cfg, obstacles=3, static=2, seed=seed)
        states, controls = _cell_centre_trajectory(cfg, data, rng)
        solver = IpoptSolver(cfg)
        sym = solver.symbolic_costs(data, states, controls, smooth=False)
        num = {k: float(v[0]) for k, v in evaluate_costs(states[None], controls[None], data, cfg).items()}
        assert set(sym) == set(num)
        for name in num:
            assert sym[name] == pytest.approx(num[name], rel=1e-9, abs=1e-9), name


def test_smooth_costs_close_to_exact_on_a_safe_trajectory():
    cfg, data = problem(obstacles=2, static=0, seed=1)
    guess = cold_guess(data, cfg)
    solver = IpoptSolver(cfg)
    smooth = solver.symbolic_costs(data, guess.states, guess.controls, smooth=True)
    exact = {k: float(v[0]) for k, v in evaluate_costs(guess.states[None], guess.controls[None], data, cfg).items()}
    for name in ("tracking", "control", "smoothness", "terminal", "risk"):
        assert smooth[name] == pytest.approx(exact[name], rel=0.05, abs=1e-3), name


def _check_limits(cfg, x0, controls, states):
    assert np.all(controls[:, 0] >= cfg.v_min - 1e-7) and np.all(controls[:, 0] <= cfg.v_max + 1e-7)
    assert np.all(np.abs(controls[:, 1]) <= cfg.w_max + 1e-7)
    acc = np.diff(states[:, 4]) / cfg.dt
    assert np.all(np.abs(acc) <= cfg.angular_accel_max + 1e-6)


@pytest.mark.parametrize("solver_cls", [IpoptSolver, SamplingSolver])
def test_solvers_converge_and_respect_limits(solver_cls):
    cfg, data = problem(obstacles=3, static=2, seed=2)
    solver = solver_cls(cfg)
    out = solver.solve(data, cold_guess(data, cfg))
    assert out.success, out.message
    u, x = clip_controls(out.controls, data.x0, cfg)
    np.testing.assert_allclose(u, out.controls, atol=1e-6)  # already within limits
    _check_limits(cfg, data.x0, out.controls, x)
    # better than the initial guess on the exact cost
    guess = cold_guess(data, cfg)
    j_guess = sum(evaluate_costs(guess.states[None], guess.controls[None], data, cfg).values())[0]
    j_sol = sum(evaluate_costs(x[None], out.controls[None], data, cfg).values())[0]
    assert j_sol < j_guess


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10_000), st.floats(-3, 3), st.floats(-3, 3))
def test_clip_controls_always_within_limits(seed, v0, w0):
    cfg = paper_planner_config()
    rng = np.random.default_rng(seed)
    u = rng.normal(0, 3, (cfg.prediction_horizon, 2))
    x0 = np.array([0, 0, 0, np.clip(v0, cfg.v_min, cfg.v_max), np.clip(w0, -cfg.w_max, cfg.w_max)])
    uc, xs = clip_controls(u, x0, cfg)
    _check_limits(cfg, x0, uc, xs)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 20), st.sampled_from([0.05, 0.15, 0.2]))
def test_clip_controls_single_plan_is_the_batch_and_the_simulator_step(seed, n, dt):
    """The compiled single-plan rollout, the NumPy batch rollout and ``riskmpc.dynamics.step`` (noise-free,
    the controls projected) give the same numbers, bit for bit."""
    from riskmpc.model.dynamics import UnicycleParams, step

    cfg = paper_planner_config(dt=dt)
    rng = np.random.default_rng(seed)
    u = rng.normal(0, 2, (n, 2))
    x0 = rng.normal(0, 2, 5)
    uc, xs = clip_controls(u, x0, cfg)
    ub, xb = clip_controls(u[None], x0, cfg)
    np.testing.assert_array_equal(uc, ub[0])
    np.testing.assert_array_equal(xs, xb[0])
    x = x0.copy()
    for i in range(n):
        x = step(x, uc[i], cfg.dt, UnicycleParams(cfg.tau_v, cfg.tau_w))
        np.testing.assert_array_equal(x, xs[i + 1])


def test_clip_controls_names_bad_shapes():
    cfg = paper_planner_config()
    with pytest.raises(ValueError, match=r"controls must have shape \(\.\.\., N, 2\), got \(3, 3\)"):
        clip_controls(np.zeros((3, 3)), np.zeros(5), cfg)
    with pytest.raises(ValueError, match=r"x0 must have shape \(\.\.\., 5\), got \(4,\)"):
        clip_controls(np.zeros((3, 2)), np.zeros(4), cfg)


def test_slot_capacity_levels():
    from riskmpc.planning.solvers.nlp.layout import slot_capacity

    assert [slot_capacity(j) for j in (0, 1, 2, 3, 5, 8, 9, 12, 13, 16, 17, 24, 25, 33, 49)] == [
        1, 1, 2, 4, 8, 8, 12, 12, 16, 16, 24, 24, 32, 48, 64]
    assert all(slot_capacity(j) >= j for j in range(200))


def test_ipopt_builds_once_and_grows_capacity():
    cfg, data = problem(obstacles=2, seed=0)
    s = IpoptSolver(cfg, obstacle_capacity=4)
    s.solve(data, cold_guess(data, cfg))
    s.solve(data, cold_guess(data, cfg))
    assert s.builds == 1
    _, big = problem(obstacles=9, seed=0)
    s.solve(big, cold_guess(big, cfg))
    assert s.builds == 2 and s.params.obstacle_capacity == 12


@pytest.mark.parametrize("solver_type", ["ipopt", "fatrop"])
def test_an_unmeetable_prediction_does_not_relax_the_walls(solver_type):
    """A moving obstacle whose chance constraint (30) cannot be met (sigma = 1 m beside the robot) forces a
    positive slack; the static points of a wall on the other side keep their own slack and stay respected
    exactly (with one shared slack per step the plan drove to 0.08 m of the wall points)."""
    from riskmpc.planning.problem import ProblemData
    from riskmpc.planning.risk import safety_violation
    from riskmpc.planning.solvers import make_solver

    cfg = paper_planner_config({"solver": {"codegen": False, "type": solver_type}})
    n = cfg.prediction_horizon
    wall = np.column_stack([np.arange(0.0, 4.01, 0.2), np.full(21, 0.75)])
    data = ProblemData(
        x0=np.array([0.0, 0.0, 0.0, 1.0, 0.0]), u_prev=np.array([1.0, 0.0]), goal=np.array([6.0, 0.0]),
        psi_ref=0.0, obs_mean=np.tile([1.5, -0.7], (1, n, 1)), obs_cov=np.tile(np.eye(2), (1, n, 1, 1)),
        obs_radius=np.array([0.3]), static_xy=wall, static_radius=np.full(21, 0.05), occupancy=None,
    )
    out = make_solver(cfg).solve(data, cold_guess(data, cfg))
    assert out.success and out.max_slack > 0.5  # the prediction's constraint is relaxed ...
    p = out.states[1:, :2]
    d_wall = np.hypot(p[:, None, 0] - wall[None, :, 0], p[:, None, 1] - wall[None, :, 1]).min()
    assert d_wall >= cfg.robot_radius + 0.05 + cfg.risk.d_margin - 1e-4  # ... the wall's is not
    split = safety_violation(out.states[None], data, cfg, split=True)[0]
    assert split[:, 0].max() > 0.5 and split[:, 1].max() < 1e-4


def test_far_obstacles_leave_the_nlp_when_the_risk_is_truncated():
    """With ``risk.influence_distance`` an obstacle no rollout can bring within reach of its truncated risk
    gets no risk slot; the plan is the one computed without those obstacles at all (map term off, as it
    counts every obstacle)."""
    from dataclasses import replace

    # a budget no loaded machine reaches: both solves run to convergence, not to a time limit
    over = {"solver": {"codegen": False, "max_solve_ms": 60_000.0}, "risk": {"influence_distance": 0.3},
            "weights": {"map": 0.0}}
    cfg, data = problem(paper_planner_config(over), obstacles=3, static=2, seed=5, occupancy=False)
    n = cfg.prediction_horizon
    ang = np.linspace(0.0, 2.0 * np.pi, 10, endpoint=False)
    far = np.column_stack([2.5 + 8.0 * np.cos(ang), 2.5 + 8.0 * np.sin(ang)])  # 8 m from the robot
    many = replace(
        data,
        obs_mean=np.concatenate([data.obs_mean, np.repeat(far[:, None, :], n, axis=1)]),
        obs_cov=np.concatenate([data.obs_cov, np.tile(0.01 * np.eye(2), (10, n, 1, 1))]),
        obs_radius=np.concatenate([data.obs_radius, np.full(10, 0.3)]),
    )
    pruned = IpoptSolver(cfg)
    kept = pruned.params.risk_obstacles(many)
    assert set(kept) <= {0, 1, 2}
    full = IpoptSolver(cfg)
    full.params.risk_obstacles = lambda d: np.arange(d.num_obstacles)  # every obstacle in a slot: the reference
    a = pruned.solve(many, cold_guess(many, cfg))
    b = full.solve(many, cold_guess(many, cfg))
    assert a.success and b.success
    assert pruned.nlps.current.lay.jc < full.nlps.current.lay.jc
    np.testing.assert_allclose(a.controls, b.controls, atol=1e-4)
    # under the paper's unbounded (23) every obstacle keeps its slot
    cfg0 = paper_planner_config({"solver": {"codegen": False}})
    assert len(IpoptSolver(cfg0).params.risk_obstacles(many)) == 13


def test_costs_and_risk_share_their_sums_with_evaluate_costs_and_aggregate_risk():
    from riskmpc.planning.costs import aggregate_risk, costs_and_risk

    cfg, data = problem(paper_planner_config(weights={"map": 0.7}), obstacles=3, static=2, seed=3)
    rng = np.random.default_rng(3)
    states, controls = _cell_centre_trajectory(cfg, data, rng)
    terms, risk = costs_and_risk(states[None], controls[None], data, cfg)
    ref = evaluate_costs(states[None], controls[None], data, cfg)
    assert set(terms) == set(ref) and all(np.array_equal(terms[k], ref[k]) for k in ref)
    np.testing.assert_allclose(risk, aggregate_risk(states[None], data, cfg), rtol=1e-12)
    assert risk.shape == (1, cfg.prediction_horizon) and np.all(risk > 0)


def test_the_code_cache_logs_its_compilations(tmp_path, caplog):
    """``BackgroundCompile`` reports through the riskmpc logger: a compilation's start and end at INFO, a failure
    (the solver then stays interpreted) at WARNING with the compiler's message."""
    import logging

    from riskmpc.planning.solvers.nlp.codegen import BackgroundCompile, find_compiler

    cc = find_compiler()
    if cc is None:
        pytest.skip("no C compiler")
    with caplog.at_level(logging.INFO, logger="riskmpc"):
        ok = BackgroundCompile(lambda: "int answer(void) { return 42; }\n", tmp_path / "ok.so", cc)
        assert ok.done.wait(120) and ok.error is None and (tmp_path / "ok.so").is_file()
        bad = BackgroundCompile(lambda: "this is not C\n", tmp_path / "bad.so", cc)
        assert bad.done.wait(120) and bad.error is not None
    messages = [(r.levelno, r.getMessage()) for r in caplog.records if r.name.startswith("riskmpc.")]
    assert (logging.INFO, f"compiling ok.so in the background ({cc} -O2)") in messages
    assert (logging.INFO, "compiled ok.so into the cache") in messages
    (warning,) = [m for level, m in messages if level == logging.WARNING]
    assert warning.startswith("bad.so not compiled, the solver stays interpreted:") and cc in warning
