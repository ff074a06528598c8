"""Collision risk (21)-(25), chance constraint (30), cost terms (26)-(27) against hand-computed values."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from riskmpc.mapping.risk_map import risk_map
from riskmpc.planning import risk as rk
from riskmpc.planning.costs import evaluate_costs
from riskmpc.planning.costs.map import map_risk_exact
from riskmpc.planning.costs.tracking import heading_error_sq
from riskmpc.planning.problem import ProblemData
from riskmpc.planning.risk import safety_violation
from riskmpc.types import OccupancyGrid, Prediction
from tests.helpers import paper_planner_config

NP = rk.NumpyOps


def test_safe_distance_eq_22():
    assert rk.safe_distance(0.3, 0.4, 0.1) == pytest.approx(0.8)


def test_collision_risk_eq_23_24_25_by_hand():
    kw = dict(k_sigma=2.0, epsilon=0.05, c_max=500.0, influence_distance=None, smooth=False)
    # d = 5, sqrt(lambda) = 0.5 -> d_eff = 4, d_safe = 1 -> C = 1 / (3 + 0.05)
    c = rk.collision_risk(NP, np.array(3.0), np.array(4.0), 0.5, 1.0, **kw)
    assert float(c) == pytest.approx(1 / 3.05)
    # d_eff = 2 - 2*0.6 = 0.8 <= d_safe = 1 -> C_max
    c = rk.collision_risk(NP, np.array(2.0), np.array(0.0), 0.6, 1.0, **kw)
    assert float(c) == 500.0
    # boundary d_eff == d_safe counts as a breach (24)
    c = rk.collision_risk(NP, np.array(1.0), np.array(0.0), 0.0, 1.0, **kw)
    assert float(c) == 500.0


def test_influence_distance_truncation_is_continuous():
    kw = dict(k_sigma=0.0, epsilon=0.05, c_max=100.0, smooth=False)
    at = rk.collision_risk(NP, np.array(3.0), np.array(0.0), 0.0, 1.0, influence_distance=2.0, **kw)
    assert float(at) == pytest.approx(0.0, abs=1e-12)
    inside = rk.collision_risk(NP, np.array(2.0), np.array(0.0), 0.0, 1.0, influence_distance=2.0, **kw)
    assert float(inside) == pytest.approx(1 / 1.05 - 1 / 2.05)


@given(st.floats(0.1, 20.0), st.floats(0.0, 1.0))
def test_smooth_risk_matches_exact_away_from_the_switch(d, sl):
    kw = dict(k_sigma=1.0, epsilon=0.05, c_max=200.0, influence_distance=None)
    d_safe = 0.7
    exact = float(rk.collision_risk(NP, np.array(d), np.array(0.0), sl, d_safe, smooth=False, **kw))
    smooth = float(rk.collision_risk(NP, np.array(d), np.array(0.0), sl, d_safe, smooth=True, **kw))
    z = d - sl - d_safe
    if z > 0.2:
        assert smooth == pytest.approx(exact, rel=2e-2)
    if z < -0.3:  # the smooth branch's excess over C_max is O(delta_z^2 / |z|): ~1e-3 relative at z = -0.2
        assert smooth == pytest.approx(exact, rel=1e-3)


def test_chance_reformulation_bounds_the_collision_probability():
    """If the deterministic form of (30) holds, Monte Carlo collision probability is <= epsilon."""
    rng = np.random.default_rng(0)
    eps = 0.05
    kappa = rk.chance_quantile(eps)
    mu = np.array([0.0, 0.0])
    cov = np.array([[0.09, 0.05], [0.05, 0.04]])
    d_safe = 0.6
    for direction in (0.0, 0.7, 1.6, 2.5):
        n = np.array([math.cos(direction), math.sin(direction)])
        sigma_n = math.sqrt(n @ cov @ n)
        d = d_safe + kappa * sigma_n + 1e-9  # the constraint is active
        p = mu + d * n
        g = rk.safety_margin(NP, p[0] - mu[0], p[1] - mu[1], cov[0, 0], cov[0, 1], cov[1, 1], 0.0, d_safe,
                             mode="chance", k_sigma=0.0, kappa=kappa, smooth=False)
        assert float(g) == pytest.approx(0.0, abs=1e-6)
        o = rng.multivariate_normal(mu, cov, 200_000)
        prob = np.mean(np.hypot(*(p - o).T) <= d_safe)
        assert prob <= eps + 3e-3
    # and the inflated (29) with k = kappa implies the chance form
    assert kappa * math.sqrt(np.linalg.eigvalsh(cov).max()) >= kappa * sigma_n


def test_map_risk_matches_risk_map_grid_at_cells():
    cfg = paper_planner_config()
    rng = np.random.default_rng(3)
    probs = rng.uniform(0, 1, (20, 30))
    grid = OccupancyGrid(probabilities=probs, origin=(-1.0, 0.5), resolution=0.25)
    mean = rng.uniform(0, 5, (3, cfg.prediction_horizon, 2))
    cov = np.tile(np.diag([0.04, 0.09]), (3, cfg.prediction_horizon, 1, 1))
    data = ProblemData(x0=np.zeros(5), u_prev=np.zeros(2), goal=np.ones(2), psi_ref=0.0, obs_mean=mean,
                       obs_cov=cov, obs_radius=np.full(3, 0.3), static_xy=np.zeros((0, 2)),
                       static_radius=np.zeros(0), occupancy=grid)
    pred = Prediction(mean=mean, cov=cov, ids=(0, 1, 2), radii=[0.3] * 3, dt=cfg.dt)
    xs, ys = grid.cell_centers()
    r = cfg.risk
    full = risk_map(probs, xs, ys, pred, r.alpha, r.beta, r.gamma, r.sigma_d, r.sigma_u)
    # arbitrary points inside cells read that cell's value
    pts = rng.uniform([-1.0, 0.5], [-1.0 + 30 * 0.25, 0.5 + 20 * 0.25], (200, 2))
    ix = np.floor((pts[:, 0] + 1.0) / 0.25).astype(int)
    iy = np.floor((pts[:, 1] - 0.5) / 0.25).astype(int)
    np.testing.assert_allclose(map_risk_exact(pts[:, 0], pts[:, 1], data, cfg), full[iy, ix], rtol=1e-10)


def test_cost_terms_by_hand_single_step():
    cfg = paper_planner_config(prediction_horizon=1, weights={"Q": [1.0, 2.0, 0.5], "R": [0.1, 0.2], "S": [1.0, 1.0],
                                                        "P": [3.0, 3.0, 0.0], "risk": 2.0, "map": 0.0},
                         risk={"constraint": "none"})
    data = ProblemData(x0=np.zeros(5), u_prev=np.array([0.5, 0.0]), goal=np.array([2.0, 1.0]), psi_ref=0.0,
                       obs_mean=np.array([[[4.0, 1.0]]]), obs_cov=np.zeros((1, 1, 2, 2)),
                       obs_radius=np.array([0.5]), static_xy=np.zeros((0, 2)), static_radius=np.zeros(0))
    states = np.array([[[0, 0, 0, 0, 0], [1.0, 0.0, 0.2, 0.0, 0.0]]])
    controls = np.array([[[1.0, 0.5]]])
    terms = evaluate_costs(states, controls, data, cfg)
    assert terms["tracking"][0] == pytest.approx(1 * 1 + 2 * 1 + 0.5 * 0.04)
    assert terms["terminal"][0] == pytest.approx(3 * 1 + 3 * 1)
    assert terms["control"][0] == pytest.approx(0.1 * 1 + 0.2 * 0.25)
    assert terms["smoothness"][0] == pytest.approx(0.25 + 0.25)
    d = math.hypot(3.0, 1.0)
    assert terms["risk"][0] == pytest.approx(2.0 / (d - (0.3 + 0.5 + 0.1) + 0.05))
    assert terms["map"][0] == 0.0
    assert terms["safety"][0] == 0.0


def test_safety_violation_counts_worst_obstacle_per_step():
    cfg = paper_planner_config(prediction_horizon=1, risk={"constraint": "inflated", "k_sigma": 0.0, "d_margin": 0.0})
    data = ProblemData(x0=np.zeros(5), u_prev=np.zeros(2), goal=np.zeros(2), psi_ref=0.0,
                       obs_mean=np.array([[[0.5, 0.0]], [[0.0, 0.2]]]), obs_cov=np.zeros((2, 1, 2, 2)),
                       obs_radius=np.array([0.1, 0.1]), static_xy=np.array([[0.0, -0.3]]),
                       static_radius=np.array([0.1]))
    states = np.zeros((1, 2, 5))
    # robot r = 0.3: margins 0.5-0.4=0.1, 0.2-0.4=-0.2, 0.3-0.4=-0.1 -> slack 0.2
    assert safety_violation(states, data, cfg)[0, 0] == pytest.approx(0.2)


@settings(max_examples=30, deadline=None)
@given(st.floats(-50, 50), st.floats(-50, 50))
def test_heading_error_exact_is_wrapped(psi, ref):
    e2 = float(heading_error_sq(NP, np.array(psi), ref, smooth=False))
    w = math.atan2(math.sin(psi - ref), math.cos(psi - ref))
    assert e2 == pytest.approx(w * w, abs=1e-9)
    assert e2 <= math.pi**2 + 1e-9


def test_map_risk_table_equals_direct_evaluation():
    from riskmpc.planning.costs.map import MapRiskTable
    from tests.helpers import problem

    cfg, data = problem(obstacles=4, static=0, seed=4)
    rng = np.random.default_rng(0)
    table = MapRiskTable(data, cfg, data.x0[:2], 2.0)
    pts = data.x0[:2] + rng.uniform(-3.0, 3.0, (500, 2))  # inside and outside the window
    np.testing.assert_allclose(table(pts[:, 0], pts[:, 1]), map_risk_exact(pts[:, 0], pts[:, 1], data, cfg),
                               rtol=1e-12)


def test_map_risk_table_covers_its_window_beyond_the_grid_edges(monkeypatch):
    """Near the edge of the map the table spans the whole window: its cells beyond the grid are the lattice's
    continuation at the prior, equal to the direct evaluation there (exact and factorised), and no point of the
    window is evaluated directly; an extreme window is bounded (``_MAX_HALF_CELLS``) and still exact."""
    from riskmpc.planning.costs import map as map_costs
    from tests.helpers import problem

    cfg, data = problem(obstacles=4, static=0, seed=5)
    rng = np.random.default_rng(1)
    res = data.occupancy.resolution
    real = map_costs.map_risk_exact
    calls: list[int] = []

    def counted(*a, **k):
        calls.append(1)
        return real(*a, **k)

    for factorised in (False, True):
        table = map_costs.MapRiskTable(data, cfg, np.array([0.5, 9.5]), 3.0, factorised=factorised)
        assert table.ix0 < 0 and table.iy0 + table.values.shape[0] > data.occupancy.shape[0]  # past two edges
        assert table.values.shape == (int(6.0 / res) + 1, int(6.0 / res) + 1)
        pts = np.array([0.5, 9.5]) + rng.uniform(-2.9, 2.9, (400, 2))
        with monkeypatch.context() as m:
            m.setattr(map_costs, "map_risk_exact", counted)
            got = table(pts[:, 0], pts[:, 1])
        assert not calls
        np.testing.assert_allclose(got, real(pts[:, 0], pts[:, 1], data, cfg), rtol=1e-10, atol=1e-12)
    huge = map_costs.MapRiskTable(data, cfg, data.x0[:2], 1e6)
    assert huge.values.shape == (2 * map_costs._MAX_HALF_CELLS + 1,) * 2
    far = np.array([[1e3, -2e3], [data.x0[0] + 0.1, data.x0[1]]])
    np.testing.assert_allclose(huge(far[:, 0], far[:, 1]), real(far[:, 0], far[:, 1], data, cfg), rtol=1e-12)


def test_smooth_truncated_risk_follows_the_exact_one_without_a_kink():
    """With ``influence_distance`` the smooth risk is 1/(smin(z, z_c) + eps) - 1/(z_c + eps): within a few
    percent of the exact truncated (23) away from the corner, never negative, and with a bounded second
    derivative at z_c (a kink there made IPOPT stall at its iteration limit near standing people)."""
    zc, eps = 0.5, 0.05
    d_safe = 0.7
    z = np.linspace(0.05, 1.5, 2901)
    dx = d_safe + z
    kw = dict(k_sigma=0.0, epsilon=eps, c_max=200.0, influence_distance=zc)
    smooth = rk.collision_risk(rk.NumpyOps, dx, 0.0 * dx, 0.0, d_safe, smooth=True, **kw)
    exact = rk.collision_risk(rk.NumpyOps, dx, 0.0 * dx, 0.0, d_safe, smooth=False, **kw)
    assert np.all(smooth >= -1e-12)
    away = np.abs(z - zc) > 0.1
    assert np.max(np.abs(smooth - exact)[away & (z > 0.2)]) < 0.02 * (1.0 / (0.2 + eps))
    h = z[1] - z[0]
    second = np.diff(smooth, 2) / h**2
    assert np.max(np.abs(second[(z[1:-1] > 0.3)])) < 200.0  # 1/(z+eps) alone: 2/(0.35)^3 = 47 at z = 0.3


def _slacks_reference(states, data, cfg):
    """safety_violation(split=True) from the shared formulation, in NumPy: ``risk.safety_margin`` over the
    moving obstacles and ``risk.distance`` - d_safe over the static points, the worst per step."""
    r = cfg.risk
    b, n1, _ = states.shape
    out = np.zeros((b, n1 - 1, 2))
    px, py = states[:, 1:, 0][:, :, None], states[:, 1:, 1][:, :, None]
    if data.num_obstacles:
        mu = np.transpose(data.obs_mean, (1, 0, 2))
        cov = np.transpose(data.obs_cov, (1, 0, 2, 3))
        g = rk.safety_margin(
            rk.NumpyOps, px - mu[None, :, :, 0], py - mu[None, :, :, 1], cov[None, :, :, 0, 0],
            0.5 * (cov[None, :, :, 0, 1] + cov[None, :, :, 1, 0]), cov[None, :, :, 1, 1], data.sqrt_lambda.T[None],
            rk.safe_distance(cfg.robot_radius, data.obs_radius, r.d_margin)[None, None, :], mode=r.constraint,
            k_sigma=r.k_sigma, kappa=rk.chance_quantile(r.chance_epsilon), smooth=False,
        )
        out[..., 0] = np.maximum(0.0, np.max(-g, axis=2))
    if data.num_static:
        g = rk.distance(rk.NumpyOps, px - data.static_xy[None, None, :, 0], py - data.static_xy[None, None, :, 1],
                        False) - rk.safe_distance(cfg.robot_radius, data.static_radius, r.d_margin)[None, None, :]
        out[..., 1] = np.maximum(0.0, np.max(-g, axis=2))
    return out


@settings(max_examples=60, deadline=None)
@given(
    mode=st.sampled_from(["chance", "inflated"]),
    j=st.integers(0, 5),
    m=st.integers(0, 5),
    n=st.integers(1, 12),
    b=st.integers(1, 4),
    seed=st.integers(0, 2**31 - 1),
    nan=st.booleans(),
)
def test_compiled_safety_violation_is_the_shared_formulation(mode, j, m, n, b, seed, nan):
    """The compiled slacks equal those of ``risk.safety_margin`` / ``risk.distance`` in NumPy bit for bit, a
    non-finite state giving NaN at its step as NumPy's max does."""
    rng = np.random.default_rng(seed)
    cfg = paper_planner_config(risk={"constraint": mode, "k_sigma": float(rng.uniform(0.0, 3.0))})
    a = rng.normal(0.0, 0.3, (j, n, 2, 2))
    data = ProblemData(
        x0=np.zeros(5), u_prev=np.zeros(2), goal=np.ones(2), psi_ref=0.0, obs_mean=rng.uniform(-3, 3, (j, n, 2)),
        obs_cov=a @ np.swapaxes(a, -1, -2), obs_radius=rng.uniform(0.1, 0.5, j),
        static_xy=rng.uniform(-3, 3, (m, 2)), static_radius=rng.uniform(0.0, 0.3, m),
    )
    states = rng.uniform(-3, 3, (b, n + 1, 5))
    if nan:
        states[-1, -1, 0] = np.nan
    want = _slacks_reference(states, data, cfg)
    np.testing.assert_array_equal(safety_violation(states, data, cfg, split=True), want)
    np.testing.assert_array_equal(safety_violation(states, data, cfg), want.max(axis=2))


@settings(max_examples=60, deadline=None)
@given(
    j=st.integers(1, 10),
    n=st.integers(1, 12),
    b=st.integers(1, 4),
    seed=st.integers(0, 2**31 - 1),
    truncated=st.booleans(),
)
def test_compiled_obstacle_risk_is_the_shared_formulation(j, n, b, seed, truncated):
    """The compiled sum over obstacles of C^(j) (23)-(25) is ``risk.collision_risk`` (exact) summed in NumPy:
    bit for bit for horizons N > 1 (both sum in obstacle order), to the last bits for N = 1 (NumPy sums that
    contiguous axis pairwise)."""
    from riskmpc.planning.risk import obstacle_risk_exact

    rng = np.random.default_rng(seed)
    zc = float(rng.uniform(0.1, 3.0)) if truncated else None
    cfg = paper_planner_config(risk={"k_sigma": float(rng.uniform(0.0, 3.0)), "influence_distance": zc})
    r = cfg.risk
    a = rng.normal(0.0, 0.3, (j, n, 2, 2))
    data = ProblemData(
        x0=np.zeros(5), u_prev=np.zeros(2), goal=np.ones(2), psi_ref=0.0, obs_mean=rng.uniform(-3, 3, (j, n, 2)),
        obs_cov=a @ np.swapaxes(a, -1, -2), obs_radius=rng.uniform(0.1, 0.5, j), static_xy=np.zeros((0, 2)),
        static_radius=np.zeros(0),
    )
    states = rng.uniform(-3, 3, (b, n + 1, 5))
    mu = np.transpose(data.obs_mean, (1, 0, 2))
    c = rk.collision_risk(
        rk.NumpyOps, states[:, 1:, 0][:, :, None] - mu[None, :, :, 0], states[:, 1:, 1][:, :, None] - mu[None, :, :, 1],
        data.sqrt_lambda.T[None], rk.safe_distance(cfg.robot_radius, data.obs_radius, r.d_margin)[None, None, :],
        k_sigma=r.k_sigma, epsilon=r.epsilon, c_max=r.c_max, influence_distance=zc, smooth=False,
    )
    got = obstacle_risk_exact(states, data, cfg)
    if n > 1:
        np.testing.assert_array_equal(got, c.sum(axis=2))
    else:
        np.testing.assert_allclose(got, c.sum(axis=2), rtol=1e-14, atol=0.0)


def test_occupancy_at_cells_is_the_containing_cell():
    """The compiled cell lookup of (16): c(p) = floor((p - origin) / res); inside the grid its occupancy and its
    centre, outside the prior and the centre of the cell that continues the grid's lattice there, for points off
    and on the cell edges (NumPy reference); a non-finite point is the prior and itself."""
    from riskmpc.planning.costs.map import occupancy_at_cells

    rng = np.random.default_rng(3)
    for trial in range(200):
        ny, nx = (int(v) for v in rng.integers(1, 30, 2))
        res = float(rng.choice([0.1, 0.2, 0.37]))
        grid = OccupancyGrid(probabilities=rng.random((ny, nx)), origin=(float(rng.uniform(-3, 3)), 1.0),
                             resolution=res)
        px, py = rng.uniform(-6, 12, (2, 3, 7))
        if trial % 2:
            px = np.round(px / res) * res + grid.origin[0]  # on the cell edges
        ix = np.floor((px - grid.origin[0]) / res).astype(int)
        iy = np.floor((py - grid.origin[1]) / res).astype(int)
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        ixc, iyc = np.clip(ix, 0, nx - 1), np.clip(iy, 0, ny - 1)
        occ, cx, cy = occupancy_at_cells(grid, px, py, 0.4)
        np.testing.assert_array_equal(occ, np.where(inside, grid.probabilities[iyc, ixc], 0.4))
        np.testing.assert_array_equal(cx, grid.origin[0] + (ix + 0.5) * res)
        np.testing.assert_array_equal(cy, grid.origin[1] + (iy + 0.5) * res)
    grid = OccupancyGrid(probabilities=np.full((2, 2), 0.9), origin=(0.0, 0.0), resolution=0.5)
    occ, cx, cy = occupancy_at_cells(grid, np.array([np.nan, np.inf, 0.2]), np.array([0.1, 0.1, -np.inf]), 0.4)
    np.testing.assert_array_equal(occ, [0.4, 0.4, 0.4])
    np.testing.assert_array_equal(cx, [np.nan, np.inf, 0.2])
    np.testing.assert_array_equal(cy, [0.1, 0.1, -np.inf])


def test_problem_data_and_the_compiled_evaluations_reject_mismatched_shapes():
    """The compiled evaluations index the arrays without bounds checks: a ProblemData of inconsistent shapes or
    non-finite radii, states of another horizon than the prediction, and points of different shapes (the map
    term broadcasts them, as NumPy did) are handled before any kernel runs."""
    from riskmpc.planning.risk import obstacle_risk_exact

    cfg = paper_planner_config()
    ok = dict(x0=np.zeros(5), u_prev=np.zeros(2), goal=np.ones(2), psi_ref=0.0, obs_mean=np.ones((3, 12, 2)),
              obs_cov=np.tile(np.eye(2), (3, 12, 1, 1)), obs_radius=np.full(3, 0.3), static_xy=np.zeros((2, 2)),
              static_radius=np.zeros(2))
    data = ProblemData(**ok)
    for field, bad, message in (
        ("obs_cov", np.tile(np.eye(2), (3, 1, 1, 1)), r"obs_cov must have shape \(3, 12, 2, 2\)"),
        ("obs_radius", np.full(1, 0.3), "obs_radius must be 3 finite radii"),
        ("obs_radius", np.array([0.3, np.inf, 0.3]), "obs_radius must be 3 finite radii"),
        ("static_radius", np.zeros(3), "static_radius must be 2 finite radii"),
        ("static_xy", np.zeros((2, 3)), r"static_xy must have shape \(M, 2\)"),
        ("obs_mean", np.ones((3, 12)), r"obs_mean must have shape \(J, N, 2\)"),
        ("x0", np.zeros(4), r"x0 must have shape \(5,\)"),
    ):
        with pytest.raises(ValueError, match=message):
            ProblemData(**{**ok, field: bad})
    short = np.zeros((1, 2, 5))  # one step, the prediction has 12
    for f in (safety_violation, obstacle_risk_exact):
        with pytest.raises(ValueError, match="has 1 steps, the prediction 12"):
            f(short, data, cfg)
    grid = OccupancyGrid(probabilities=np.random.default_rng(0).random((10, 10)), origin=(0.0, 0.0), resolution=0.2)
    gridded = ProblemData(**{**ok, "occupancy": grid})
    px = np.linspace(0.0, 3.0, 5)
    np.testing.assert_array_equal(map_risk_exact(px, 1.2, gridded, cfg),
                                  map_risk_exact(px, np.full(5, 1.2), gridded, cfg))


def test_the_solver_and_the_planner_reject_a_prediction_of_another_horizon(caplog):
    """A prediction with fewer steps than the horizon is a ValueError for the NLP (it reads one prediction per
    step), not a silent read past the arrays; the planner replaces such a predictor's output by constant
    velocity for the step, with a WARNING naming it (``docs/realtime.md``)."""
    from riskmpc import Observation, Planner, RobotState, Track
    from riskmpc.planning.solvers import cold_guess
    from riskmpc.planning.solvers.interior_point import IpoptSolver
    from riskmpc.prediction.cv import StaticPredictor

    cfg = paper_planner_config()
    data = ProblemData(x0=np.zeros(5), u_prev=np.zeros(2), goal=np.ones(2), psi_ref=0.0, obs_mean=np.ones((2, 1, 2)),
                       obs_cov=np.tile(np.eye(2), (2, 1, 1, 1)), obs_radius=np.full(2, 0.3),
                       static_xy=np.zeros((0, 2)), static_radius=np.zeros(0))
    with pytest.raises(ValueError, match="the NLP"):
        IpoptSolver(cfg).params.parameters(data, cold_guess(data, cfg))

    class OneStep(StaticPredictor):
        name = "one-step"

        def predict(self, tracks, horizon, dt, now=None):
            return super().predict(tracks, 1, dt, now)

    planner = Planner(cfg, predictor=OneStep())
    obs = Observation(time=0.3, robot=RobotState(x=0.0, y=0.0, heading=0.0, v=0.0, w=0.0), goal=(5.0, 0.0),
                      tracks=[Track(id=1, times=np.array([0.0, 0.3]), positions=np.array([[2.0, 0.0], [2.0, 0.1]]),
                                    radius=0.3)])
    with caplog.at_level("WARNING", logger="riskmpc"):
        r = planner.plan(obs)
    assert r.prediction.horizon == cfg.prediction_horizon and r.prediction.sources == ("cv",)
    assert any("predictor 'one-step'" in m and "horizon of 12" in m for m in caplog.messages)
