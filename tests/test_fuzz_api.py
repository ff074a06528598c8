"""Fuzz and property tests of the public API (``docs/realtime.md``): random sequences of observations, built
from raw values as a robot integrator would pass them, and random configuration files.

Every observation either fails to build, or fails in ``plan``, with a ``ValueError`` that names the field, or
plans a finite command within the limits (28) with a status; never another exception, never a solver that
raised on a valid input. Every configuration value either loads or fails with a ``ConfigError`` naming the key.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from riskmpc.config import ConfigError, planner_config
from riskmpc.planning.planner import Planner
from riskmpc.scenario import _read_source, load_config
from riskmpc.types import Observation, OccupancyGrid, PlanStatus, RangeScan, RobotState, Track

CFG = planner_config(prediction_horizon=8, grid={"size": (8.0, 8.0), "resolution": 0.25},
                     solver={"type": "lattice", "samples": 16, "iterations": 1, "max_solve_ms": 200.0})
PLANNER = Planner(CFG)  # one planner for the module; each example starts with reset()
FOLLOWING = Planner(planner_config(prediction_horizon=8, grid={"size": (8.0, 8.0), "resolution": 0.25,
                                                              "follow": True},
                                   solver={"type": "lattice", "samples": 16, "iterations": 1}))

FIELDS = re.compile(r"(Observation|RobotState|Track\(id=-?\d+\)|RangeScan|OccupancyGrid)\.\w+|Planner\.plan")
SETTINGS = settings(max_examples=40, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# numbers as a sensor or a user's code may produce them: ordinary, extreme, non-finite, not numbers at all
ordinary = st.floats(-30.0, 30.0, allow_nan=False)
extreme = st.sampled_from([0.0, -0.0, 1e-300, 5e-324, 1e6, -1e6, 1e9, 1e15, -1e15, 1e300, -1e300, 1.7e308])
nonfinite = st.sampled_from([math.nan, math.inf, -math.inf])
number = st.one_of(ordinary, ordinary, ordinary, extreme, nonfinite)
junk = st.one_of(st.none(), st.text(max_size=3), st.lists(st.integers(), max_size=2), st.just({}), st.just(10**400))


def _check_plan(planner: Planner, obs: Observation) -> None:
    """The contract of one ``plan``: a ValueError naming a field, or a finite command within the limits."""
    try:
        r = planner.plan(obs)
    except ValueError as exc:
        assert FIELDS.search(str(exc)), str(exc)
        return
    cfg = planner.cfg
    assert isinstance(r.status, PlanStatus)
    assert math.isfinite(r.control.v) and math.isfinite(r.control.w)
    assert cfg.v_min - 1e-9 <= r.control.v <= cfg.v_max + 1e-9
    # |w_cmd| <= w_max (28), unless the robot turns faster than that: then the command comes down from its
    # rate at the angular-acceleration limit (the projection's rule when (28) cannot hold at once)
    span = cfg.tau_w * cfg.angular_accel_max
    assert abs(r.control.w) <= max(cfg.w_max, abs(obs.robot.w) - span) * (1 + 1e-12) + 1e-9
    assert np.all(np.isfinite(r.states)) and np.all(np.isfinite(r.controls))
    # the solver must not have crashed on a valid input, even though the planner survives it
    assert not any(a["message"].startswith("raised ") for a in r.diagnostics["attempts"]), r.diagnostics["attempts"]


def _build(kind: type, **kwargs: Any) -> Any:
    """``kind(**kwargs)``, or None after checking that a failure is a ValueError naming the field."""
    try:
        return kind(**kwargs)
    except ValueError as exc:
        assert FIELDS.search(str(exc)), str(exc)
        return None


@st.composite
def tracks(draw: st.DrawFn, now: float) -> list[Any]:
    """Tracks of ids from a small pool (reused from step to step), mostly valid, sometimes broken."""
    out = []
    for tid in draw(st.lists(st.integers(0, 5), max_size=5, unique=True)):
        n = draw(st.integers(1, 5))
        gaps = draw(st.lists(st.one_of(st.floats(0.01, 1.0), st.sampled_from([0.0, -0.1, 1e6])), min_size=n - 1,
                             max_size=n - 1))
        start = now - draw(st.sampled_from([0.0, 0.15, 3.0, -2.0, 1e4]))  # stale, fresh or in the future
        times = start - np.concatenate([[0.0], np.cumsum(gaps)])[::-1]
        centre = draw(st.one_of(st.tuples(ordinary, ordinary), st.tuples(number, number)))
        vel = draw(st.tuples(st.floats(-2, 2), st.floats(-2, 2)))
        pos = np.array(centre, dtype=float)[None, :] + (times - times[-1])[:, None] * np.array(vel)[None, :]
        radius = draw(st.one_of(st.floats(0.0, 1.0), number))
        t = _build(Track, id=tid, times=times, positions=pos, radius=radius)
        if t is not None:
            out.append(t)
    return out


@st.composite
def scans(draw: st.DrawFn, pose: tuple[float, float, float]) -> Any:
    n = draw(st.integers(0, 40))
    max_range = draw(st.one_of(st.floats(0.5, 30.0), number))
    ranges = draw(st.lists(st.one_of(st.floats(0.0, 30.0), st.just(30.0), nonfinite, extreme), min_size=n,
                           max_size=n))
    angles = np.linspace(-math.pi, math.pi, n, endpoint=False)
    return _build(RangeScan, angles=angles, ranges=np.array(ranges, dtype=float), max_range=max_range,
                  pose=np.array(pose))


@st.composite
def grids(draw: st.DrawFn) -> Any:
    ny, nx = draw(st.integers(1, 12)), draw(st.integers(1, 12))
    p = draw(st.sampled_from([0.0, 0.2, 0.5, 0.9, 1.0, 1.5, math.nan]))
    probs = np.full((ny, nx), 0.2)
    probs[ny // 2, :] = p
    origin = draw(st.one_of(st.tuples(ordinary, ordinary), st.tuples(number, number)))
    resolution = draw(st.one_of(st.floats(0.05, 2.0), number))
    return _build(OccupancyGrid, probabilities=probs, origin=origin, resolution=resolution)


@st.composite
def observations(draw: st.DrawFn, now: float) -> Any:
    """One observation at ``now``, from raw values: None if building it failed (by a ValueError naming the
    field, checked)."""
    xy = draw(st.one_of(st.tuples(ordinary, ordinary), st.tuples(ordinary, ordinary), st.tuples(number, number)))
    heading = draw(st.one_of(st.floats(-10, 10), number))
    v, w = draw(st.one_of(st.tuples(st.floats(-2, 2), st.floats(-3, 3)), st.tuples(number, number)))
    robot = _build(RobotState, x=xy[0], y=xy[1], heading=heading, v=v, w=w)
    goal = draw(st.one_of(st.tuples(ordinary, ordinary), st.tuples(number, number), junk))
    track_list: Any = draw(tracks(now))
    if draw(st.integers(0, 9)) == 0:
        track_list = draw(st.one_of(junk, st.just(track_list[0] if track_list else 3.0), st.just(iter(track_list))))
    scan = draw(st.one_of(st.none(), scans((xy[0], xy[1], 0.0))))
    occupancy = draw(st.one_of(st.none(), st.none(), grids()))
    goal_heading = draw(st.one_of(st.none(), st.none(), number))
    if robot is None:
        return None
    return _build(Observation, time=now, robot=robot, goal=goal, tracks=track_list, scan=scan,
                  occupancy=occupancy, goal_heading=goal_heading)


times_strategy = st.lists(st.one_of(st.floats(0.05, 0.3), st.sampled_from([0.0, -0.15, -5.0, 60.0, 1e7])),
                          min_size=1, max_size=6)


@pytest.mark.slow
@SETTINGS
@given(st.data(), times_strategy)
@pytest.mark.parametrize("planner", [PLANNER, FOLLOWING], ids=["fixed-grid", "following-grid"])
def test_random_observation_sequences_plan_or_name_the_field(planner, data, steps):
    """Tracks appear, vanish and reuse ids; time jumps forward and back; scans with inf, NaN and max range;
    grids; goals anywhere; extreme coordinates: a ValueError naming the field or a finite command in limits."""
    planner.reset()
    now = data.draw(st.one_of(st.floats(-100, 100), extreme))
    for dt in steps:
        now += dt
        obs = data.draw(observations(now))
        if obs is not None:
            _check_plan(planner, obs)


def test_the_fuzzed_inputs_that_once_failed():
    """Pinned examples: a non-list ``tracks`` was a bare TypeError; a REP 117 scan with +inf "no return"
    beams was rejected."""
    robot = RobotState(x=1.0, y=1.0, heading=0.0)
    for bad in (3.0, None, "ab", {1: 2}, Track(id=0, times=[0.0], positions=[[1.0, 1.0]])):
        with pytest.raises(ValueError, match="Observation.tracks"):
            Observation(time=0.0, robot=robot, goal=(2.0, 2.0), tracks=bad)  # type: ignore[arg-type]
    scan = RangeScan(angles=[0.0, 1.0, 2.0, 3.0], ranges=[math.inf, 1.0, math.nan, -math.inf], max_range=5.0,
                     pose=[1.0, 1.0, 0.0])
    np.testing.assert_array_equal(scan.angles, [0.0, 1.0])  # NaN (invalid) and -inf (too close) beams dropped
    np.testing.assert_array_equal(scan.ranges, [5.0, 1.0])  # +inf: no return, as max_range
    PLANNER.reset()
    _check_plan(PLANNER, Observation(time=0.0, robot=robot, goal=(3.0, 1.0), scan=scan))
    with pytest.raises(ValueError, match="Observation.scan"):
        Observation(time=0.0, robot=robot, goal=(2.0, 2.0), scan=[1.0, 2.0])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="OccupancyGrid.origin"):
        OccupancyGrid(probabilities=np.zeros((2, 2)), origin=1.0, resolution=0.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="RobotState.x"):
        RobotState(x=10**400, y=0.0, heading=0.0)


# ---------------------------------------------------------------------------------------------- configurations
values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
              st.text(max_size=6), st.sampled_from(["lattice", "ipopt", "cv", "chance", "inf", "nan", "1e400"])),
    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=5), inner, max_size=3)),
    max_leaves=6,
)
# keys of the configuration, so that the fuzzed values land where they are read
planner_keys = st.sampled_from([
    "dt", "prediction_horizon", "control_horizon", "v_min", "v_max", "w_max", "tau_v", "robot_radius",
    "weights", "weights.Q", "weights.risk", "risk", "risk.influence_distance", "risk.constraint", "grid",
    "grid.size", "grid.origin", "grid.follow", "solver", "solver.type", "solver.max_solve_ms", "solver.hang_ms",
    "solver.speeds", "solver.samples", "solver.ipopt_options", "predictor", "predictor.type", "predictor.model",
    "typo",
])
scenario_keys = st.sampled_from(["name", "seed", "steps", "world", "world.size", "world.goal", "world.robot",
                                 "world.moving_obstacles", "world.sensor", "planner", "stop_at_goal", "typo"])


def _nest(path: str, value: Any) -> dict[str, Any]:
    out: Any = value
    for part in reversed(path.split(".")):
        out = {part: out}
    return dict(out)


PAPER = yaml.safe_dump(_read_source("paper")[0])


def _config_check(text: str, path: Any, suffix: str, keys: list[str]) -> None:
    """``text`` (a TOML or YAML file over the paper scenario) loads or fails with a ConfigError naming the file
    and one of ``keys`` (or the file being invalid)."""
    f = path / f"fuzz{suffix}"
    f.write_text(text)
    try:
        load_config(f)
    except ConfigError as exc:
        msg = str(exc)
        assert str(f) in msg or "fuzz" in msg, msg
        assert "not a valid" in msg or any(k.split(".")[-1] in msg for k in keys) or "<root>" in msg, msg


@pytest.mark.slow
@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.one_of(planner_keys.map(lambda k: "planner." + k), scenario_keys), values),
                min_size=1, max_size=3))
def test_any_yaml_value_loads_or_names_the_key(tmp_path, entries):
    """Any YAML value anywhere in a scenario file: it loads, or a ConfigError names the file and the key."""
    from riskmpc.config import merge_tables

    data = yaml.safe_load(PAPER)
    for key, value in entries:
        data = merge_tables(data, _nest(key, value))
    text = yaml.safe_dump(data, allow_unicode=True)
    _config_check(text, tmp_path, ".yaml", [k for k, _ in entries])


def _toml_value(v: Any) -> str:
    if v is None:
        return '"none"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, str):
        return '"' + v.encode("unicode_escape").decode("ascii").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f'"{k}" = {_toml_value(x)}'.replace("\\", "") for k, x in v.items()) + "}"


@settings(max_examples=80, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.one_of(planner_keys.map(lambda k: "planner." + k), scenario_keys), values)
def test_any_toml_value_loads_or_names_the_key(tmp_path, key, value):
    """Any TOML value at a key of a scenario file (or a broken file): it loads, or a ConfigError names the
    file and the key."""
    *table, leaf = key.split(".")
    line = f"{leaf} = {_toml_value(value)}"
    lines = [] if table else [line]  # root keys before the tables
    if key.split(".")[0] != "world":
        lines.append("[world]")  # the one key a scenario needs
    if table:
        lines += ([] if table == ["world"] else [f"[{'.'.join(table)}]"]) + [line]
    _config_check("\n".join(lines) + "\n", tmp_path, ".toml", [key])


def test_any_planner_config_value_names_the_key():
    """``planner_config`` (the library's entry, without a file) with values of the wrong kind names the key."""
    for key, value in [("dt", "fast"), ("solver", 3), ("grid.size", [1.0]), ("weights.Q", {"a": 1}),
                       ("solver.hang_ms", -1.0), ("risk.influence_distance", math.nan), ("solver.type", None)]:
        with pytest.raises(ConfigError, match=re.escape(key.split(".")[-1])):
            planner_config(_nest(key, value))
