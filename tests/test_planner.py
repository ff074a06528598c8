"""The public planner API, its failure handling and bad input."""

import subprocess
import sys

import numpy as np
import pytest

from riskmpc import Observation, Planner, PlanStatus, RobotState, Track, load_config
from riskmpc.config import ConfigError
from riskmpc.planning.planner import PlanningError
from riskmpc.planning.solvers import SolveOutput
from tests.helpers import paper_planner_config


def _obs(t=0.0, tracks=(), **kw):
    robot = RobotState(x=1.0, y=1.0, heading=0.5, v=0.3, w=0.0)
    return Observation(time=t, robot=robot, goal=(8.0, 8.0), tracks=list(tracks), **kw)


def _track(tid, n, t_end, p_end=(4.0, 3.0), v=(-0.5, 0.2)):
    times = t_end - np.arange(n)[::-1] * 0.15
    pos = np.array(p_end) + np.outer(times - t_end, v)
    return Track(id=tid, times=times, positions=pos, radius=0.3)


# a generous time budget: these tests check behaviour, not speed, and CI machines are shared
SLOW_OK = {"planner": {"solver": {"max_solve_ms": 10_000}}}


@pytest.fixture(scope="module")
def planner():
    return Planner(load_config("paper", SLOW_OK).planner)


def test_public_api_as_documented(planner):
    cfg = load_config("paper")
    assert cfg.planner.dt == 0.15 and cfg.planner.prediction_horizon == 12
    for name in ("v_max", "w_max", "robot_radius", "tau_v", "tau_w", "weights"):
        assert hasattr(cfg.planner, name)
    planner.reset()
    result = planner.plan(_obs(tracks=[_track(7, 8, 0.0)]))
    assert result.status in (PlanStatus.SOLVED, PlanStatus.RELAXED)
    assert 0.0 <= result.control.v <= cfg.planner.v_max
    assert abs(result.control.w) <= cfg.planner.w_max
    assert result.states.shape == (13, 5) and result.controls.shape == (12, 2)
    assert result.prediction.ids == (7,)
    assert {"predict_ms", "map_ms", "solve_ms", "total_ms"} <= set(result.diagnostics)
    d = result.diagnostics
    # the solve's split: its NLP parameters and the solver library's call are parts of it
    assert 0.0 < d["parameters_ms"] and 0.0 < d["library_ms"]
    assert d["parameters_ms"] + d["library_ms"] <= d["solve_ms"] <= d["total_ms"]
    assert set(result.cost_terms) == {"tracking", "control", "smoothness", "terminal", "risk", "map", "safety"}


def test_cost_report_is_evaluated_when_read_and_equals_the_exact_costs(planner, monkeypatch):
    """``cost_terms`` and the ``risk`` diagnostics are computed on first read (not inside ``plan``), once,
    and equal ``evaluate_costs`` / ``aggregate_risk`` of the returned plan."""
    from riskmpc.planning import report as pl
    from riskmpc.planning.costs import aggregate_risk, evaluate_costs
    from riskmpc.planning.perceive import problem_data

    calls = []
    real = pl.costs_and_risk
    monkeypatch.setattr(pl, "costs_and_risk", lambda *a, **k: calls.append(1) or real(*a, **k))
    planner.reset()
    obs = _obs(tracks=[_track(7, 8, 0.0)])
    r = planner.plan(obs)
    assert "risk" in r.diagnostics and "nope" not in r.diagnostics
    assert calls == []
    data = problem_data(obs, r.prediction, planner.grid.as_grid(), np.zeros(2), planner.cfg)  # u_prev before the step
    exact = evaluate_costs(r.states[None], r.controls[None], data, planner.cfg)
    assert dict(r.cost_terms) == pytest.approx({k: float(v[0]) for k, v in exact.items()})
    risk = aggregate_risk(r.states[None], data, planner.cfg)[0]
    np.testing.assert_allclose(r.diagnostics["risk_per_step"], risk)
    assert r.diagnostics["risk"] == pytest.approx(risk[0])
    assert {"risk", "risk_per_step", "total_ms"} <= set(r.diagnostics)
    assert len(r.diagnostics) == len(list(r.diagnostics))
    assert calls == [1]


def test_tracks_of_any_length_appear_and_disappear(planner):
    planner.reset()
    seq = [
        [],
        [_track(1, 1, 0.15)],
        [_track(1, 2, 0.30), _track(2, 5, 0.30)],
        [_track(2, 6, 0.45)],
        [_track(3, 20, 0.60), _track(2, 7, 0.60), _track(9, 1, 0.60)],
    ]
    for k, tracks in enumerate(seq):
        result = planner.plan(_obs(t=0.15 * k, tracks=tracks))
        assert result.status.ok
        assert result.prediction.ids == tuple(t.id for t in tracks)


def test_scan_and_occupancy_inputs(planner):
    from riskmpc.types import OccupancyGrid, RangeScan

    planner.reset()
    angles = np.linspace(-np.pi, np.pi, 90, endpoint=False)
    scan = RangeScan(angles=angles, ranges=np.full(90, 2.0), max_range=8.0, pose=[1.0, 1.0, 0.5])
    r = planner.plan(_obs(scan=scan))
    assert r.status.ok
    assert r.diagnostics["static_points"].shape[0] > 0  # the ring of hits became static obstacles
    probs = np.full((100, 100), 0.2)
    probs[20:25, 20:25] = 0.95
    grid = OccupancyGrid(probabilities=probs, origin=(0.0, 0.0), resolution=0.2)
    r = planner.plan(_obs(t=0.15, occupancy=grid))
    assert r.status.ok


class _FailingSolver:
    """A solver that raises, returns NaN or fails every other solve (``mode``)."""

    name = "failing"

    def __init__(self, mode):
        self.mode = mode
        self.calls = 0

    def restart(self):
        """Nothing to put back (a new episode restarts the solver)."""

    def solve(self, data, guess):
        self.calls += 1
        if self.mode == "raise":
            raise RuntimeError("boom")
        if self.mode == "nan":
            return SolveOutput(True, np.full_like(guess.states, np.nan), np.full_like(guess.controls, np.nan), "nan")
        if self.mode == "first-fails" and self.calls % 2 == 1:
            return SolveOutput(False, guess.states, guess.controls, "infeasible")
        return SolveOutput(True, guess.states, guess.controls, "ok")


@pytest.mark.parametrize("mode", ["raise", "nan", "infeasible"])
def test_failing_solver_falls_back_to_braking(mode):
    cfg = paper_planner_config()
    solver = _FailingSolver(mode if mode != "infeasible" else "first-fails")
    if mode == "infeasible":
        solver.solve = lambda data, guess: SolveOutput(False, guess.states, guess.controls, "infeasible")  # type: ignore
    planner = Planner(cfg, solver=solver)
    obs = Observation(time=0.0, robot=RobotState(0, 0, 0, v=1.0, w=1.2), goal=(5, 5))
    r = planner.plan(obs)
    assert r.status is PlanStatus.FALLBACK
    assert r.control.v == 0.0
    # braking of w respects the angular acceleration limit: w_cmd within w -/+ tau_w * a_max
    assert abs(r.control.w - 1.2) <= cfg.tau_w * cfg.angular_accel_max + 1e-9
    assert len(r.diagnostics["attempts"]) == 1  # no warm start yet: one reset attempt


def test_retry_from_reset_warm_start_recovers():
    cfg = paper_planner_config()
    solver = _FailingSolver("first-fails")
    planner = Planner(cfg, solver=solver)
    obs = Observation(time=0.0, robot=RobotState(0, 0, 0), goal=(5, 5))
    assert planner.plan(obs).status is PlanStatus.FALLBACK  # call 1 fails, no warm start to retry from
    solver.calls = 1  # next call (warm) succeeds
    assert planner.plan(obs).status is PlanStatus.SOLVED
    r = planner.plan(obs)  # warm attempt fails, reset attempt succeeds
    assert r.status is PlanStatus.RECOVERED
    assert [a["start"] for a in r.diagnostics["attempts"]] == ["warm", "reset"]


def test_strict_mode_raises():
    cfg = paper_planner_config(solver={"strict": True})
    planner = Planner(cfg, solver=_FailingSolver("raise"))
    with pytest.raises(PlanningError, match="boom"):
        planner.plan(Observation(time=0.0, robot=RobotState(0, 0, 0), goal=(5, 5)))


def test_bad_input():
    with pytest.raises(ValueError, match="RobotState.x must be finite"):
        RobotState(x=float("nan"), y=0, heading=0)
    with pytest.raises(ValueError, match="PlannerConfig"):
        Planner({"dt": 0.1})  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"planner: solver\.typo: unknown key \(got 3\)"):
        paper_planner_config(solver={"typo": 3})
    with pytest.raises(ConfigError, match="v_min .* must be below v_max"):
        paper_planner_config(v_min=2.0, v_max=1.0)
    with pytest.raises(ConfigError, match="dt .* must not exceed tau_v"):
        paper_planner_config(dt=0.5)


def test_import_pulls_no_simulator_or_matplotlib():
    code = (
        "import sys; from riskmpc import load_config, Planner, Observation, RobotState, Track;"
        "p = Planner(load_config('paper').planner);"
        "bad = [m for m in sys.modules if m.startswith(('matplotlib', 'riskmpc.world.simulator', 'riskmpc.viz',"
        " 'riskmpc.world.obstacles', 'riskmpc.world.sensor', 'riskmpc.data'))]; print(bad); assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@pytest.fixture(scope="module")
def sampling_planner():
    return Planner(paper_planner_config(solver={"type": "sampling", "samples": 64, "iterations": 1}))


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.floats(0, 20), st.floats(0, 20), st.floats(-10, 10), st.floats(0, 1.25), st.floats(-1.5, 1.5),
    st.lists(st.tuples(st.floats(0, 20), st.floats(0, 20), st.integers(1, 6)), max_size=4),
)
def test_every_returned_control_respects_the_limits(sampling_planner, x, y, psi, v, w, obstacles):
    cfg = sampling_planner.cfg
    sampling_planner.reset()
    tracks = [_track(i, n, 1.0, p_end=(ox, oy)) for i, (ox, oy, n) in enumerate(obstacles)]
    obs = Observation(time=1.0, robot=RobotState(x, y, psi, v, w), goal=(10.0, 10.0), tracks=tracks)
    r = sampling_planner.plan(obs)
    assert cfg.v_min <= r.control.v <= cfg.v_max
    assert abs(r.control.w) <= cfg.w_max + 1e-12
    assert abs(r.control.w - w) / cfg.tau_w <= cfg.angular_accel_max + 1e-9
    assert np.all(np.isfinite(r.states))


def test_scan_points_are_the_hits_off_the_tracks():
    from riskmpc.mapping.static_points import scan_points, thin_points
    from riskmpc.types import RangeScan, Track

    angles = np.array([0.0, np.pi / 2, np.pi, -np.pi / 2])
    scan = RangeScan(angles=angles, ranges=np.array([2.0, 8.0, 1.0, 3.0]), max_range=8.0,
                     pose=np.array([1.0, 1.0, np.pi / 2]))
    pts = scan_points(scan)  # beam 1 is a miss (max range); heading pi/2 rotates the beams
    np.testing.assert_allclose(pts, [[1.0, 3.0], [1.0, 0.0], [4.0, 1.0]], atol=1e-12)
    track = Track(id=0, times=np.array([0.0]), positions=np.array([[1.0, 0.2]]), radius=0.3)
    np.testing.assert_allclose(scan_points(scan, [track]), [[1.0, 3.0], [4.0, 1.0]], atol=1e-12)
    # thinning: nearest surface first, spacing respected, at most max_points
    xy = np.array([[0.0, 1.0], [0.0, 1.1], [0.0, 2.0], [0.0, 3.0]])
    sel, rad = thin_points(xy, np.array([0.0, 0.5, 0.0, 0.0]), np.zeros(2), radius=2.5, max_points=2, spacing=0.3)
    np.testing.assert_allclose(sel, [[0.0, 1.1], [0.0, 2.0]])
    np.testing.assert_allclose(rad, [0.5, 0.0])


def _thin_reference(points, radii, center, radius, max_points, spacing):
    """The greedy thinning written out point by point: candidates by surface distance (ties: input order),
    each taken unless a taken one lies strictly closer than ``spacing``."""
    d = [float(np.hypot(p[0] - center[0], p[1] - center[1])) - float(r) for p, r in zip(points, radii, strict=True)]
    order = sorted((i for i in range(len(d)) if d[i] <= radius), key=lambda i: d[i])
    taken: list[int] = []
    for i in order:
        if len(taken) >= max_points:
            break
        if all(np.hypot(points[i][0] - points[j][0], points[i][1] - points[j][1]) >= spacing for j in taken):
            taken.append(i)
    return taken


@settings(max_examples=150, deadline=None)
@given(
    n=st.integers(0, 40),
    lattice=st.booleans(),
    seed=st.integers(0, 2**31 - 1),
    radius=st.floats(0.0, 6.0),
    max_points=st.integers(0, 12),
    spacing=st.sampled_from([0.2, 0.3, 0.4, 0.5657]),
)
def test_thin_points_matches_the_greedy_rule(n, lattice, seed, radius, max_points, spacing):
    from riskmpc.mapping.static_points import thin_points

    rng = np.random.default_rng(seed)
    # lattice points (cell centres, 0.2 m apart) put many pairs exactly at the spacing and many equal distances
    xy = (rng.integers(0, 20, (n, 2)) + 0.5) * 0.2 if lattice else rng.uniform(0.0, 4.0, (n, 2))
    radii = rng.choice([0.0, 0.1, 0.1414], n)
    center = rng.uniform(0.0, 4.0, 2)
    sel, rad = thin_points(xy, radii, center, radius=radius, max_points=max_points, spacing=spacing)
    want = _thin_reference(xy, radii, center, radius, max_points, spacing)
    np.testing.assert_array_equal(sel, xy[want].reshape(-1, 2))
    np.testing.assert_array_equal(rad, radii[want])


_NO_COMPILE_SCRIPT = r"""
import sys
from riskmpc.kernels import dispatchers
from riskmpc.bench.speed import speed_scenario
from riskmpc.planning.dwa import DWAPlanner
from riskmpc.planning.planner import Planner
from riskmpc.world.simulator import World

solver, predictor = sys.argv[1], sys.argv[2]
kernels = dispatchers()
cfg = speed_scenario(2, steps=45, solver="ipopt" if solver == "dwa" else solver, predictor=predictor)
planner = DWAPlanner(cfg.planner) if solver == "dwa" else Planner(cfg.planner)
before = {k: len(d.signatures) for k, d in kernels.items()}
world = World(cfg)
obs, _ = world.reset(seed=cfg.seed)
for _ in range(cfg.steps):
    obs, *_ = world.step(planner.plan(obs).control)
grew = [k for k, d in kernels.items() if len(d.signatures) != before[k]]
print(f"compiled in the loop: {grew}" if grew else "ok")
sys.exit(1 if grew else 0)
"""


@pytest.mark.slow
@pytest.mark.parametrize(("solver", "predictor"),
                         [("lattice", "cv"), ("ipopt", "neural"), ("sampling", "cv"), ("dwa", "cv"),
                          ("acados", "cv")])
def test_a_closed_loop_compiles_no_kernel_after_the_planner_is_built(solver, predictor):
    """numba compiles a kernel per combination of argument types (read-only or writable arrays included): a
    combination first met inside the loop stalls that step by a compilation or a cache load. In a fresh
    process, after the planner (and its solver and predictor) is built, a whole episode (the neural predictor
    past its history length, the default crowd solver, the sampling solver, DWA, acados) compiles nothing
    more."""
    if solver == "acados":
        from riskmpc.install.acados import AcadosUnavailable, load_template

        try:
            load_template()
        except AcadosUnavailable:
            pytest.skip("acados not installed (make acados)")
    out = subprocess.run([sys.executable, "-c", _NO_COMPILE_SCRIPT, solver, predictor], capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr[-2000:]


def test_thin_points_rejects_mismatched_radii():
    from riskmpc.mapping.static_points import thin_points

    with pytest.raises(ValueError, match="thin_points needs points"):
        thin_points(np.zeros((2, 2)), np.zeros(3), np.zeros(2), radius=1.0, max_points=2, spacing=0.1)


_BOUNDS_SCRIPT = r"""
from riskmpc.bench.speed import speed_scenario
from riskmpc.planning.dwa import DWAPlanner
from riskmpc.planning.planner import Planner
from riskmpc.world.simulator import World

for solver, predictor, n in (("ipopt", "neural", 3), ("sampling", "cv", 3), ("dwa", "none", 2), ("ipopt", "cv", 0)):
    cfg = speed_scenario(n, steps=30, solver="ipopt" if solver == "dwa" else solver, predictor=predictor)
    planner = DWAPlanner(cfg.planner) if solver == "dwa" else Planner(cfg.planner)
    world = World(cfg)
    obs, _ = world.reset(seed=cfg.seed)
    for _ in range(cfg.steps):
        obs, *_ = world.step(planner.plan(obs).control)
print("ok")
"""


@pytest.mark.slow
def test_closed_loops_run_under_numba_bounds_checks(tmp_path):
    """numba does no bounds checks by default: the kernels rely on their callers' shape checks. Closed loops
    (ipopt + neural, sampling, DWA, no obstacles) with the kernels compiled with bounds checks
    (NUMBA_BOUNDSCHECK=1, in a separate cache) raise no IndexError."""
    import os

    env = {**os.environ, "NUMBA_BOUNDSCHECK": "1", "NUMBA_CACHE_DIR": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", _BOUNDS_SCRIPT], capture_output=True, text=True, timeout=900,
                         env=env)
    assert out.returncode == 0 and "ok" in out.stdout, out.stdout + out.stderr[-3000:]


def test_a_fallback_is_logged_at_warning_and_the_library_is_silent_by_default(caplog):
    import logging

    import riskmpc

    assert any(isinstance(h, logging.NullHandler) for h in logging.getLogger("riskmpc").handlers)
    planner = Planner(paper_planner_config(), solver=_FailingSolver("raise"))
    with caplog.at_level(logging.INFO, logger="riskmpc"):
        r = planner.plan(Observation(time=1.5, robot=RobotState(0, 0, 0), goal=(5, 5)))
    assert r.status is PlanStatus.FALLBACK
    (rec,) = [r for r in caplog.records if r.name == "riskmpc.planning.planner"]
    assert rec.levelno == logging.WARNING
    assert "t=1.50 s" in rec.getMessage() and "failing" in rec.getMessage() and "boom" in rec.getMessage()
    assert riskmpc.__version__
