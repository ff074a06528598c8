"""Replayed ETH/UCY pedestrians: resampling onto the world grid, NaN absences, the robot's task."""

from __future__ import annotations

import math

import numpy as np
import pytest

from riskmpc.data.ethucy import Recording, Segment, load_ucy
from riskmpc.planning.dwa import DWAPlanner
from riskmpc.scenario import load_config
from riskmpc.types import Control
from riskmpc.world.replay import (
    ReplayObstacles,
    busiest_point,
    choose_window,
    pedestrian_array,
    replay_episode,
)
from riskmpc.world.simulator import World, run_episode


def _line(agent, t0, t1, p0, v, dt=0.4):
    t = np.arange(t0, t1 + 1e-9, dt)
    return Segment(agent, t, np.asarray(p0, float)[None] + (t - t0)[:, None] * np.asarray(v, float)[None])


def test_resampled_within_segments_nan_in_gaps():
    # agent 7: two pieces with a gap between t = 1.2 s and t = 2.4 s; agent 3 appears later
    rec = Recording("toy", 0.4, (_line(7, 0.0, 1.2, (0, 0), (1.0, 0.0)), _line(7, 2.4, 4.0, (5, 5), (0.0, -1.0)),
                                 _line(3, 0.8, 4.0, (1, 1), (0.5, 0.5))))
    pos, ids = pedestrian_array(rec, 0.0, 20, 0.15)  # t = 0 .. 3 s
    assert ids == (7, 3)  # order of first appearance
    assert pos.shape == (21, 2, 2)
    t = 0.15 * np.arange(21)
    first = t <= 1.2 + 1e-9
    np.testing.assert_allclose(pos[first, 0, 0], t[first])  # x = t on the first piece (linear: exact)
    gap = (t > 1.2 + 1e-9) & (t < 2.4 - 1e-9)
    assert np.all(np.isnan(pos[gap, 0]))
    second = t >= 2.4 - 1e-9
    np.testing.assert_allclose(pos[second, 0, 1], 5.0 - (t[second] - 2.4))
    absent = t < 0.8 - 1e-9
    assert np.all(np.isnan(pos[absent, 1]))
    np.testing.assert_allclose(pos[~absent, 1, 0], 1.0 + 0.5 * (t[~absent] - 0.8))


def test_replay_source_plays_back_with_nan_rows():
    pos = np.full((4, 2, 2), np.nan)
    pos[:, 0] = [[0, 0], [0.3, 0], [0.6, 0], [0.9, 0.0]]
    pos[1:3, 1] = [[5, 5], [5, 5.15]]
    src = ReplayObstacles(pos, 0.15, 0.3)
    assert src.num_obstacles == 2 and src.num_samples == 4
    np.testing.assert_allclose(src.positions[0], [0, 0])
    assert np.all(np.isnan(src.positions[1]))
    np.testing.assert_allclose(src.velocities[0], [2.0, 0.0])  # forward difference 0.3 / 0.15
    src.step()
    np.testing.assert_allclose(src.positions[1], [5, 5])
    np.testing.assert_allclose(src.velocities[1], [0.0, 1.0])
    src.step()
    np.testing.assert_allclose(src.velocities[1], [0.0, 1.0])  # backward difference at the segment's end
    src.step()
    src.step()
    assert np.all(np.isnan(src.positions))  # past the end: everybody absent
    src.reset(np.random.default_rng(0))
    np.testing.assert_allclose(src.positions[0], [0, 0])
    np.testing.assert_allclose(src.radii, [0.3, 0.3])


def test_replay_source_rejects_bad_input():
    with pytest.raises(ValueError, match="shape"):
        ReplayObstacles(np.zeros((3, 2)), 0.15)
    with pytest.raises(ValueError, match="dt"):
        ReplayObstacles(np.zeros((3, 1, 2)), -1.0)
    with pytest.raises(ValueError, match="radii"):
        ReplayObstacles(np.zeros((3, 2, 2)), 0.15, [0.3, 0.3, 0.3])
    with pytest.raises(ValueError, match="infinite"):
        ReplayObstacles(np.full((3, 1, 2), np.inf), 0.15)


def _crowd_through(center=(5.0, 5.0), n=12):
    """n pedestrians walking along +x through ``center`` (a busy corridor), one lonely walker far away."""
    segs = []
    for i in range(n):
        y = center[1] + 0.4 * (i % 3 - 1)
        segs.append(_line(i, 0.4 * i, 0.4 * i + 12.0, (center[0] - 6.0, y), (1.0, 0.0)))
    segs.append(_line(99, 0.0, 20.0, (0.0, 15.0), (0.0, -0.1)))
    return Recording("corridor", 0.4, tuple(segs))


def test_route_crosses_the_busiest_area_across_the_flow():
    rec = _crowd_through()
    for seed in range(5):
        task = replay_episode(rec, 60, 0.15, np.random.default_rng(seed), route_length=8.0)
        b = task.busiest + task.offset  # back in the recording's frame
        assert abs(b[1] - 5.0) <= 1.0
        # the straight route passes the busiest point
        s, g = task.start, task.goal
        u = (g - s) / np.hypot(*(g - s))
        w = task.busiest - s
        assert abs(u[0] * w[1] - u[1] * w[0]) <= 1e-6
        # across the flow (+x): within 90 +- 30 degrees
        assert abs(u[0]) <= math.sin(math.radians(30.0)) + 1e-9
        # nobody near the start in the first second; everything inside the world
        first = task.positions[:8]
        d = np.hypot(first[..., 0] - s[0], first[..., 1] - s[1])
        assert np.all(d[np.isfinite(d)] >= 0.9)
        pts = task.positions[np.isfinite(task.positions[..., 0])]
        for p in (pts, s[None], g[None]):
            assert np.all(p >= 0.0) and np.all(p <= np.array(task.size))
        assert task.positions.shape == (61, len(task.ids), 2)
        assert task.heading == pytest.approx(math.atan2(u[1], u[0]))


def test_busiest_point_and_window():
    pos = np.full((5, 3, 2), np.nan)
    pos[:, 0] = [2.2, 3.1]
    pos[:, 1] = [2.4, 2.9]
    pos[0, 2] = [9.0, 9.0]
    b = busiest_point(pos, 1.0)
    assert np.hypot(*(b - [2.3, 3.0])) < 1.0
    with pytest.raises(ValueError, match="no pedestrian"):
        busiest_point(np.full((2, 1, 2), np.nan))
    rec = _crowd_through()
    t0 = choose_window(rec, 20, 0.15, np.random.default_rng(0), min_present=5)
    pos, _ = pedestrian_array(rec, t0, 20, 0.15)
    assert np.isfinite(pos[..., 0]).sum(axis=1).mean() >= 5 - 1e-9


def test_real_ucy_recording_is_deterministic_and_runs():
    (rec,) = load_ucy(["crowds_zara01"])
    a = replay_episode(rec, 30, 0.15, np.random.default_rng(4))
    b = replay_episode(rec, 30, 0.15, np.random.default_rng(4))
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.start, b.start)
    assert a.t0 == b.t0 and a.ids == b.ids
    assert np.isfinite(a.positions[..., 0]).sum(axis=1).mean() >= 3.0 - 1e-9
    cfg = load_config("paper", {
        "steps": 4,
        "world": {"size": a.size, "goal": tuple(a.goal), "static_obstacles": [], "moving_obstacles": [],
                  "robot": {"initial_state": (a.start[0], a.start[1], a.heading, 0.0, 0.0)}},
        "planner": {"grid": {"size": a.size}},
    })
    src = ReplayObstacles(a.positions, cfg.world.dt)
    world = World(cfg, obstacles=src)
    world.reset(seed=0)
    assert math.isfinite(world.clearance()[0])
    log = run_episode(cfg, DWAPlanner(cfg.planner), obstacles=src)
    np.testing.assert_array_equal(np.isnan(log.obstacle_positions[0]), np.isnan(a.positions[0]))



def _still_world(positions: np.ndarray):  # noqa: ANN202
    cfg = load_config("paper", {
        "steps": positions.shape[0] - 1,
        "world": {"size": (10.0, 10.0), "goal": (9.0, 9.0), "static_obstacles": [], "moving_obstacles": [],
                  "robot": {"initial_state": (5.0, 5.0, 0.0, 0.0, 0.0), "noise_v": 0.0, "noise_w": 0.0}},
        "planner": {"grid": {"size": (10.0, 10.0)}},
    })
    world = World(cfg, obstacles=ReplayObstacles(positions, cfg.world.dt))
    world.reset(seed=0)
    return world


@pytest.mark.parametrize("gap", [False, True])
def test_a_pedestrian_appearing_on_the_robot_is_scored_only_once_clear_of_it(gap: bool):
    """A recorded track that starts (or resumes after a gap) overlapping the robot is no collision until it has
    been clear of the robot; contact after that is. The robot stands still at (5, 5) (radius r_R); the walker
    (0.3 m) appears on it at step 2, walks off along +x at 2 m/s, turns round at step 8 and walks back into it."""
    dt = 0.15
    x = np.full(20, np.nan)
    x[2:9] = 5.0 + 2.0 * dt * np.arange(7)
    x[9:] = x[8] - 2.0 * dt * np.arange(1, 12)
    if gap:
        x[0] = 2.0  # seen far away, gone at step 1, back on the robot at step 2
    pos = np.stack([x, np.full(20, 5.0)], axis=-1)[:, None, :]
    world = _still_world(pos)
    stay = world.cfg.robot.initial_state
    outcomes = []
    for _ in range(19):
        _, _, terminated, _, info = world.step(Control(0.0, 0.0))
        world.state[:] = stay  # hold the robot exactly in place
        outcomes.append((bool(world.unscored[0]), bool(info["collision"]), info["clearance"]))
        if terminated:
            break
    per = lambda k: abs(x[k] - 5.0) - 0.3 - world.cfg.robot.radius  # noqa: E731
    first_touch = 2
    assert outcomes[first_touch - 1][0] and not outcomes[first_touch - 1][1]  # after step 1: appeared on it
    assert math.isinf(outcomes[first_touch - 1][2])  # nothing scored is left in the world
    clear = next(k for k in range(2, 20) if per(k) >= 0)
    for k in range(first_touch, clear):
        assert outcomes[k - 1][0] and not outcomes[k - 1][1], k
    back = next(k for k in range(clear, 20) if per(k) < 0)
    assert outcomes[back - 1][1] and not outcomes[back - 1][0]
    assert not any(c for _, c, _ in outcomes[: back - 1])
