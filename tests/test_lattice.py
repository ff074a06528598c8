"""The crowd solver (``solver.type = "lattice"``, the library default): its scored problem (stopping people,
bounded inflation), its safety weights, its manoeuvres, its plans (limits, dynamics, safety, determinism) and
the default planner in closed loop among ORCA humans."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from riskmpc.config import LatticeOptions, PlannerConfig, planner_config, solver_options
from riskmpc.model.dynamics import UnicycleParams, rollout
from riskmpc.planning.problem import ProblemData
from riskmpc.planning.risk import chance_quantile, obstacle_risk_exact, safety_violation
from riskmpc.planning.solvers import cold_guess, make_solver
from riskmpc.planning.solvers import lattice as lattice_module
from riskmpc.planning.solvers.lattice import (
    LatticeSolver,
    hypotheses,
    manoeuvres,
    safety_profile,
    standing_risk,
    within_reach,
)
from tests.helpers import problem


def _walker(cfg: PlannerConfig, start: tuple[float, float], vel: tuple[float, float], *, std: float = 0.05,
            growth: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    n, dt = cfg.prediction_horizon, cfg.dt
    t = dt * np.arange(1, n + 1)
    mean = np.asarray(start)[None, :] + t[:, None] * np.asarray(vel)[None, :]
    var = (std + growth * t) ** 2
    cov = var[:, None, None] * np.eye(2)[None]
    return mean[None], cov[None]


def _data(cfg: PlannerConfig, walkers: list[tuple[np.ndarray, np.ndarray]], *, x0: tuple[float, ...] = (0, 0, 0, 0, 0),
          goal: tuple[float, float] = (6.0, 0.0)) -> ProblemData:
    n = cfg.prediction_horizon
    mean = np.concatenate([w[0] for w in walkers]) if walkers else np.zeros((0, n, 2))
    cov = np.concatenate([w[1] for w in walkers]) if walkers else np.zeros((0, n, 2, 2))
    return ProblemData(x0=np.asarray(x0, dtype=float), u_prev=np.zeros(2), goal=np.asarray(goal, dtype=float),
                       psi_ref=math.atan2(goal[1] - x0[1], goal[0] - x0[0]), obs_mean=mean, obs_cov=cov,
                       obs_radius=np.full(len(walkers), 0.3), static_xy=np.zeros((0, 2)), static_radius=np.zeros(0))


def test_the_library_default_is_the_crowd_solver():
    cfg = PlannerConfig()
    assert cfg.solver.type == "lattice" and isinstance(make_solver(cfg), LatticeSolver)
    assert cfg.prediction_horizon * cfg.dt >= 3.0  # a look-ahead long enough to see an escape


def test_inflation_is_bounded_and_small_covariances_are_kept():
    cfg = PlannerConfig()
    o = solver_options(cfg, LatticeOptions)
    data = _data(cfg, [_walker(cfg, (3.0, 0.0), (-1.0, 0.0), std=0.02, growth=0.4)])
    scored = hypotheses(data, cfg, o)
    kappa = chance_quantile(cfg.risk.chance_epsilon)
    margin = kappa * scored.sqrt_lambda
    assert np.all(margin <= o.inflation_cap + 1e-9)
    small = kappa * data.sqrt_lambda <= o.inflation_cap
    assert small[0, 0] and not small[0, -1]  # the test spans both cases
    np.testing.assert_allclose(scored.obs_cov[: data.num_obstacles][small], data.obs_cov[small])
    np.testing.assert_allclose(scored.sqrt_lambda[0, ~small[0]] * kappa, o.inflation_cap)


def test_a_walking_person_may_also_stop_and_a_standing_one_counts_once():
    cfg = PlannerConfig()
    o = solver_options(cfg, LatticeOptions)
    data = _data(cfg, [_walker(cfg, (3.0, 0.0), (-1.0, 0.0)), _walker(cfg, (2.0, 2.0), (0.0, 0.0))])
    scored = hypotheses(data, cfg, o)
    assert scored.num_obstacles == 3  # the walker twice, the standing person once
    t = cfg.dt * np.arange(1, cfg.prediction_horizon + 1)
    p0 = np.array([3.0, 0.0])
    expect = p0[None] + np.array([-1.0, 0.0])[None] * (o.stop_time * (1 - np.exp(-t / o.stop_time)))[:, None]
    np.testing.assert_allclose(scored.obs_mean[2], expect, atol=1e-12)
    assert abs(scored.obs_mean[2, -1, 0] - (3.0 - o.stop_time)) < 1e-3  # it stops tau * v further on
    none = hypotheses(data, cfg, o.model_copy(update={"stop_time": 0.0}))
    assert none.num_obstacles == 2


@given(hard=st.floats(0.0, 3.0), discount=st.floats(0.05, 1.0))
@settings(max_examples=30, deadline=None)
def test_safety_weights_are_full_until_the_hard_time_then_decay(hard: float, discount: float):
    cfg = PlannerConfig()
    o = solver_options(cfg, LatticeOptions).model_copy(update={"hard_time": hard, "discount": discount})
    w = safety_profile(cfg, o)
    t = cfg.dt * np.arange(1, cfg.prediction_horizon + 1)
    assert w.shape == (cfg.prediction_horizon,)
    assert np.all(w[t <= hard + 1e-9] == 1.0)
    assert np.all(np.diff(w) <= 1e-15) and np.all(w > 0)
    late = np.flatnonzero(t > hard + 1e-9)
    if late.size > 1:
        np.testing.assert_allclose(w[late[1:]] / w[late[:-1]], discount)


def test_the_lattice_holds_arcs_turns_and_a_stop_at_the_goal():
    cfg = PlannerConfig()
    o = solver_options(cfg, LatticeOptions)
    x0 = np.zeros(5)
    u = manoeuvres(x0, np.array([1.0, 0.0]), cfg, o)
    assert u.shape[1:] == (cfg.prediction_horizon, 2) and len(u) > 40
    assert np.any(np.all(u[:, :, 1] > 0, axis=1)) and np.any(np.all(u[:, :, 1] < 0, axis=1))  # both sides
    params = UnicycleParams(cfg.tau_v, cfg.tau_w)
    ends = np.array([rollout(x0, ui, cfg.dt, params)[-1] for ui in u])
    at_goal = np.hypot(ends[:, 0] - 1.0, ends[:, 1]) < cfg.goal_tolerance
    assert np.any(at_goal & (np.abs(ends[:, 3]) < 0.05))  # one arrives at the goal 1 m ahead and stands there
    back = manoeuvres(x0, np.array([3.0, 0.0]), planner_config(v_min=-0.5), o)
    assert back[:, :, 0].min() == -0.5  # reversing arcs where v_min < 0 allows them


def _goal_law(x0: np.ndarray, goal: np.ndarray, cfg: PlannerConfig, gain: float, top: float) -> np.ndarray:
    """The goal-seeking law of the lattice written out in plain Python: w_cmd = gain * heading error within
    the reach of the angular-acceleration limit, v_cmd = min(top, dist / (tau_v + dt)) cos^2 of the error."""
    dt, span = cfg.dt, cfg.tau_w * cfg.angular_accel_max
    X, Y, psi, v, w = (float(c) for c in x0)
    u = np.zeros((cfg.prediction_horizon, 2))
    for i in range(cfg.prediction_horizon):
        dx, dy = goal[0] - X, goal[1] - Y
        dist = math.hypot(dx, dy)
        bearing = math.atan2(dy, dx) - psi
        err = 0.0 if dist < 1e-3 else math.atan2(math.sin(bearing), math.cos(bearing))
        vc = min(max(min(top, dist / (cfg.tau_v + dt)) * max(0.0, math.cos(err)) ** 2, max(cfg.v_min, 0.0)),
                 cfg.v_max)
        wc = min(max(gain * err, -cfg.w_max, w - span), cfg.w_max, w + span)
        u[i] = vc, wc
        X, Y, psi = X + dt * v * math.cos(psi), Y + dt * v * math.sin(psi), psi + dt * w
        v, w = v + dt * (vc - v) / cfg.tau_v, w + dt * (wc - w) / cfg.tau_w
    return u


@given(x=st.tuples(st.floats(-6, 6), st.floats(-6, 6), st.floats(-7, 7), st.floats(0, 1), st.floats(-1, 1)),
       goal=st.tuples(st.floats(-6, 6), st.floats(-6, 6)))
@settings(max_examples=60, deadline=None)
def test_the_goal_seeking_candidates_follow_the_tracking_law(x: tuple[float, ...], goal: tuple[float, float]):
    cfg = PlannerConfig()
    o = solver_options(cfg, LatticeOptions)
    x0 = np.array([x[0], x[1], x[2], x[3] * cfg.v_max, x[4] * cfg.w_max])
    g = np.array(goal)
    u = manoeuvres(x0, g, cfg, o)[-2 * len(o.goal_gains):]  # the goal-seeking candidates come last
    want = np.stack([_goal_law(x0, g, cfg, gain, top) for gain in o.goal_gains
                     for top in (cfg.v_max, 0.5 * cfg.v_max)])
    np.testing.assert_allclose(u, want, rtol=0, atol=1e-9)
    assert np.all(u[..., 0] >= 0) and np.all(u[..., 0] <= cfg.v_max + 1e-12)
    assert np.all(np.abs(u[..., 1]) <= cfg.w_max + 1e-12)


@given(seed=st.integers(0, 10_000), obstacles=st.integers(0, 6))
@settings(max_examples=12, deadline=None)
def test_plans_are_dynamically_feasible_within_the_limits(seed: int, obstacles: int):
    cfg = planner_config(solver={"type": "lattice", "max_solve_ms": 1e4})
    cfg, data = problem(cfg, obstacles=obstacles, static=2, seed=seed)
    out = LatticeSolver(cfg).solve(data, cold_guess(data, cfg))
    assert out.success and np.all(np.isfinite(out.states)) and out.controls.shape == (cfg.prediction_horizon, 2)
    u = out.controls
    assert np.all(u[:, 0] >= cfg.v_min - 1e-12) and np.all(u[:, 0] <= cfg.v_max + 1e-12)
    assert np.all(np.abs(u[:, 1]) <= cfg.w_max + 1e-12)
    w = out.states[:-1, 4]
    assert np.all(np.abs(u[:, 1] - w) <= cfg.tau_w * cfg.angular_accel_max + 1e-9)  # (28) through the lag
    np.testing.assert_allclose(out.states, rollout(data.x0, u, cfg.dt, UnicycleParams(cfg.tau_v, cfg.tau_w)),
                               atol=1e-9)
    assert out.extra["rollout"] is True


def test_free_space_drives_at_the_goal():
    cfg = PlannerConfig()
    data = _data(cfg, [])
    out = LatticeSolver(cfg).solve(data, cold_guess(data, cfg))
    assert out.controls[0, 0] > 0.8 * cfg.v_max and abs(out.controls[0, 1]) < 0.2
    assert out.states[-1, 0] > 3.0 and abs(out.states[-1, 1]) < 0.3


@pytest.mark.parametrize("side", [0.0, 0.4, -0.4])
def test_a_person_walking_at_the_robot_is_avoided_with_the_safety_distance(side: float):
    """A person 4 m ahead walks at the moving robot at 1 m/s (closing at 2.2 m/s): the plan keeps the safety
    distance to the person's predicted positions over the whole look-ahead."""
    cfg = PlannerConfig()
    data = _data(cfg, [_walker(cfg, (4.0, side), (-1.0, 0.0))], x0=(0.0, 0.0, 0.0, 1.2, 0.0), goal=(10.0, 0.0))
    out = LatticeSolver(cfg).solve(data, cold_guess(data, cfg))
    d_safe = 2 * cfg.robot_radius + cfg.risk.d_margin
    gaps = np.hypot(out.states[1:, 0] - data.obs_mean[0, :, 0], out.states[1:, 1] - data.obs_mean[0, :, 1])
    assert gaps.min() >= d_safe
    slack = safety_violation(out.states[None], hypotheses(data, cfg, solver_options(cfg, LatticeOptions)), cfg)[0]
    assert slack.max() == 0.0


def test_solves_are_reproducible_and_restart_resets_the_samples():
    cfg = PlannerConfig()
    cfg, data = problem(planner_config(solver={"type": "lattice", "max_solve_ms": 1e4}), obstacles=4, seed=3)
    s = LatticeSolver(cfg)
    a = s.solve(data, cold_guess(data, cfg))
    s.restart()
    b = s.solve(data, cold_guess(data, cfg))
    np.testing.assert_array_equal(a.controls, b.controls)


def test_the_default_planner_crosses_five_orca_humans():
    """Closed loop, the library's defaults, CrowdNav's circle crossing with 5 invisible-robot ORCA humans."""
    pytest.importorskip("rvo2")
    from riskmpc import Planner
    from riskmpc.bench.suites import load_suite, make_episode
    from riskmpc.world.simulator import run_episode

    suite = load_suite("orca5")
    reached = 0
    for seed in (0, 1, 2):
        ep = make_episode(suite, seed)
        log = run_episode(ep.scenario, Planner(ep.scenario.planner), seed=seed, obstacles=ep.obstacles)
        assert log.outcome != "collision", seed
        assert np.nanmin(log.clearance) > 0.0
        reached += log.outcome == "reached"
    assert reached >= 2


@settings(max_examples=20, deadline=None)
@given(k=st.floats(0.1, 5.0), seed=st.integers(0, 100))
def test_speed_slack_weighs_each_steps_moving_slack_by_the_robots_speed(k: float, seed: int):
    """``speed_slack`` = k: the score of a plan grows by slack_weight sum_i w_i s_i k |v_i| / v_max over the
    paper's (speed_slack = 0; w_i the safety profile, s_i the moving-obstacle slack of step i, v_i the speed
    there); the default is 2, and a plan with no slack scores the same either way."""
    assert solver_options(PlannerConfig(), LatticeOptions).speed_slack == 2.0
    base = planner_config({}, solver={"speed_slack": 0.0})
    cfg = planner_config({}, solver={"speed_slack": k})
    data = _data(base, [_walker(base, (2.0, 0.1), (-0.8, 0.0))])
    rng = np.random.default_rng(seed)
    u = np.stack([rng.uniform([0.0, -1.5], [1.25, 1.5], (base.prediction_horizon, 2)) for _ in range(6)])
    u[0] = 0.0  # a plan that stays put: the walker reaches it, a slack at zero speed
    plain, weighted = LatticeSolver(base), LatticeSolver(cfg)
    x0, c0, _, _ = plain._score(u.copy(), data, None)
    x1, c1, _, _ = weighted._score(u.copy(), data, None)
    np.testing.assert_array_equal(x0, x1)
    s = safety_violation(x0, data, base, split=True)[..., 0] * plain.profile[None, :]
    extra = base.risk.slack_weight * (s * k * np.abs(x0[:, 1:, 3]) / base.v_max).sum(axis=1)
    np.testing.assert_allclose(c1 - c0, extra, rtol=1e-9, atol=1e-6)
    assert np.any(s > 0) and np.all(c1 >= c0 - 1e-9)


def _contacts(x: np.ndarray, data: ProblemData, cfg: PlannerConfig, steps: int) -> np.ndarray:
    """Reference: the first of steps 1..``steps`` at which each rollout x (B, N+1, 5) overlaps a person's disc
    (robot radius + theirs) or a static point's, counted from 0; ``steps`` when none does."""
    out = np.full(x.shape[0], steps)
    for b in range(x.shape[0]):
        for i in range(steps):
            p = x[b, i + 1, :2]
            near = [np.hypot(*(p - data.obs_mean[j, i])) < cfg.robot_radius + data.obs_radius[j]
                    for j in range(data.num_obstacles)]
            near += [np.hypot(*(p - data.static_xy[m])) < cfg.robot_radius + data.static_radius[m]
                     for m in range(data.num_static)]
            if any(near):
                out[b] = i
                break
    return out


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), contact=st.sampled_from([0.0, 0.45, 1.0, 2.0]))
def test_a_plan_that_touches_a_person_sooner_ranks_below_one_that_touches_later(seed: int, contact: float):
    """``contact_time`` T: a rollout's rank is its cost plus a constant above any cost per step of the first T s
    lost to its first contact (overlap with a predicted person's or a static point's disc), so that the rank
    orders rollouts by their first contact, then by cost; T = 0 ranks by the cost alone."""
    assert solver_options(PlannerConfig(), LatticeOptions).contact_time == 1.0
    cfg = planner_config({}, solver={"contact_time": contact})
    rng = np.random.default_rng(seed)
    walkers = [_walker(cfg, tuple(rng.uniform([0.5, -1.5], [3.0, 1.5])), tuple(rng.uniform(-1.2, 1.2, 2)))
               for _ in range(3)]
    data = _data(cfg, walkers, x0=(0.0, 0.0, 0.0, float(rng.uniform(0, 1.25)), 0.0))
    data = dataclasses.replace(data, static_xy=rng.uniform(-2, 3, (2, 2)), static_radius=np.full(2, 0.2))
    u = np.stack([rng.uniform([0.0, -1.5], [1.25, 1.5], (cfg.prediction_horizon, 2)) for _ in range(12)])
    solver = LatticeSolver(cfg)
    x, cost, _, rank = solver._score(u, data, None)
    steps = min(cfg.prediction_horizon, round(contact / cfg.dt))
    first = _contacts(x, data, cfg, steps)
    np.testing.assert_allclose(rank - cost, 1e9 * (steps - first), rtol=0, atol=1e-3 * 1e9)
    order = np.argsort(rank, kind="stable")
    assert np.all(np.diff(first[order]) <= 0)  # later (or no) contact first
    if steps == 0:
        np.testing.assert_array_equal(rank, cost)


def test_a_closing_crowd_gets_the_plan_that_touches_last():
    """Three people close in on a slow robot from ahead and both sides, so that every plan breaks a safety
    margin: the plan the solver returns touches none of the predicted people (or the stopping hypotheses)
    sooner than the best candidate of its lattice does, and with contact_time = 0 it is the cheapest one."""
    cfg = PlannerConfig()
    walkers = [_walker(cfg, (1.6, 0.0), (-1.0, 0.0)), _walker(cfg, (0.4, 1.3), (0.0, -1.0)),
               _walker(cfg, (0.4, -1.3), (0.0, 1.0))]
    data = _data(cfg, walkers, x0=(0.0, 0.0, 0.0, 0.3, 0.0), goal=(6.0, 0.0))
    solver = LatticeSolver(cfg)
    out = solver.solve(data, cold_guess(data, cfg))
    scored = hypotheses(data, cfg, solver.options)
    steps = round(solver.options.contact_time / cfg.dt)
    lattice = manoeuvres(data.x0, data.goal, cfg, solver.options)
    x, _, _, _ = solver._score(lattice, scored, None)
    best_lattice = _contacts(x, scored, cfg, steps).max()
    assert best_lattice < steps  # every lattice plan touches someone within contact_time
    assert _contacts(out.states[None], scored, cfg, steps)[0] >= best_lattice
    assert out.max_slack > 0  # and no plan keeps every margin


def test_a_standing_persons_risk_by_the_goal_counts_from_closer_and_the_others_are_kept():
    """``standing_risk_shift`` s: in the cost terms' problem a person standing by the goal (their disc within
    1 m of it) has a radius s smaller (their collision risk (23) at distance d is the paper's at d + s); a
    walking person and one standing farther from the goal keep theirs."""
    cfg = PlannerConfig()
    o = solver_options(cfg, LatticeOptions)
    assert o.standing_risk_shift == 0.15
    people = [_walker(cfg, (5.5, 0.0), (0.0, 0.0)), _walker(cfg, (5.0, 2.0), (0.8, 0.0)),
              _walker(cfg, (3.0, 0.5), (0.0, 0.0))]
    data = _data(cfg, people, goal=(6.0, 0.0))
    costed = standing_risk(data, cfg, o)
    assert costed is not None
    np.testing.assert_allclose(costed.obs_radius, [0.3 - 0.15, 0.3, 0.3])

    # the risk of the person by the goal at 0.75 m from their centre equals the unshifted risk at 0.9 m (inside
    # the 0.2 m influence distance, so both are positive)
    def at(d: float) -> np.ndarray:
        return np.array([[[0.0, 0.0, 0.0, 0.0, 0.0]] + [[5.5 - d, 0.0, 0.0, 0.0, 0.0]] * cfg.prediction_horizon])

    only = dataclasses.replace(data, obs_mean=data.obs_mean[:1], obs_cov=data.obs_cov[:1],
                               obs_radius=data.obs_radius[:1])
    shifted = standing_risk(only, cfg, o)
    near = obstacle_risk_exact(at(0.75), shifted, cfg)
    np.testing.assert_allclose(near, obstacle_risk_exact(at(0.9), only, cfg), rtol=1e-9)
    assert np.all(near > 0) and np.all(near < obstacle_risk_exact(at(0.75), only, cfg))
    assert standing_risk(only, cfg, o.model_copy(update={"standing_risk_shift": 0.0})) is None
    others = dataclasses.replace(data, obs_mean=data.obs_mean[1:], obs_cov=data.obs_cov[1:],
                                 obs_radius=data.obs_radius[1:])
    assert standing_risk(others, cfg, o) is None


def test_a_person_standing_by_the_route_near_the_goal_no_longer_parks_the_robot_short():
    """A person stands 0.6 m short of the goal and 0.3 m beside the straight route to it. Planning from 1.5 m
    away, each step applying the plan's first state: with the paper's risk for everyone (shift 0) the risk
    ring around the person keeps the robot more than 1 m short of the goal; with the default shift it ends
    within 0.5 m of the goal, never touching the person."""
    person = np.array([5.45, 0.3])
    end = {}
    for shift in (0.0, 0.15):
        cfg = planner_config({}, solver={"standing_risk_shift": shift})
        x = np.array([4.5, 0.4, 0.0, 0.0, 0.0])
        solver = LatticeSolver(cfg)
        for _ in range(60):
            data = _data(cfg, [_walker(cfg, tuple(person), (0.0, 0.0))], x0=tuple(x), goal=(6.0, 0.0))
            x = solver.solve(data, cold_guess(data, cfg)).states[1]
            assert np.hypot(*(x[:2] - person)) > 2 * cfg.robot_radius + 0.1
        end[shift] = float(np.hypot(x[0] - 6.0, x[1]))
    assert end[0.0] > 1.0 and end[0.15] < 0.5, end


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), speed=st.floats(0.0, 1.25), growth=st.sampled_from([0.0, 0.05, 0.2]))
def test_people_out_of_reach_are_left_out_without_changing_a_number(seed: int, speed: float, growth: float):
    """``within_reach`` drops the people whose predicted path no rollout can come near (slack, truncated risk
    and contact exactly zero for every rollout): the solve is the same to the last bit, and the dropped rows
    add nothing to any candidate's slack, risk or contact."""
    cfg = PlannerConfig()
    rng = np.random.default_rng(seed)
    walkers = []
    for _ in range(8):
        r, phi = rng.uniform(0.5, 11.0), rng.uniform(-math.pi, math.pi)
        walkers.append(_walker(cfg, (r * math.cos(phi), r * math.sin(phi)), tuple(rng.uniform(-1.2, 1.2, 2)),
                               growth=growth))
    data = _data(cfg, walkers, x0=(0.0, 0.0, rng.uniform(-math.pi, math.pi), speed, 0.0),
                 goal=tuple(rng.uniform(-6, 6, 2)))
    solver = LatticeSolver(cfg)
    scored = hypotheses(data, cfg, solver.options)
    keep = within_reach(scored, scored, cfg, False)
    dropped = np.setdiff1d(np.arange(scored.num_obstacles), [] if keep is None else keep)
    if len(dropped):
        only = lattice_module._rows(scored, dropped)
        u = np.concatenate([manoeuvres(data.x0, data.goal, cfg, solver.options),
                            rng.uniform([cfg.v_min, -cfg.w_max], [cfg.v_max, cfg.w_max],
                                        (64, cfg.prediction_horizon, 2))])
        x = rollout(data.x0, np.clip(u, [cfg.v_min, -cfg.w_max], [cfg.v_max, cfg.w_max]), cfg.dt,
                    UnicycleParams(cfg.tau_v, cfg.tau_w))
        assert np.all(safety_violation(x, only, cfg) == 0.0)
        assert np.all(obstacle_risk_exact(x, only, cfg) == 0.0)
    out = solver.solve(data, cold_guess(data, cfg), time.perf_counter() + 60.0)  # every MPPI round: no clock
    plain = LatticeSolver(cfg)
    original = lattice_module.within_reach
    lattice_module.within_reach = lambda *args: None
    try:
        ref = plain.solve(data, cold_guess(data, cfg), time.perf_counter() + 60.0)
    finally:
        lattice_module.within_reach = original
    np.testing.assert_array_equal(out.controls, ref.controls)
    np.testing.assert_array_equal(out.states, ref.states)
    assert out.extra["cost"] == ref.extra["cost"] and out.max_slack == ref.max_slack and out.message == ref.message
    assert out.iterations == ref.iterations == solver.options.iterations


def test_within_reach_leaves_out_far_people_and_keeps_near_ones():
    cfg = PlannerConfig()
    near, far = _walker(cfg, (2.0, 0.0), (0.0, 0.0)), _walker(cfg, (15.0, 0.0), (0.5, 0.0))
    data = hypotheses(_data(cfg, [near, far]), cfg, solver_options(cfg, LatticeOptions))
    assert list(within_reach(data, data, cfg, False)) == [0]
    assert within_reach(data, data, cfg, True) is None  # a map term that sums the obstacles reads them all
    unbounded = planner_config({"risk": {"influence_distance": None}})
    assert within_reach(data, data, unbounded, False) is None  # the paper's risk (23) is positive at any distance
    toward = hypotheses(_data(cfg, [_walker(cfg, (9.0, 0.0), (-1.5, 0.0))]), cfg, solver_options(cfg, LatticeOptions))
    # far now, within reach later: kept; its stopping hypothesis halts 8.4 m away, out of reach: left out
    assert toward.num_obstacles == 2 and list(within_reach(toward, toward, cfg, False)) == [0]
