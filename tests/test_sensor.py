"""Range sensor and obstacle tracker."""

from __future__ import annotations

import math

import numpy as np
import pytest

from riskmpc.types import RangeScan
from riskmpc.world.sensor import ObstacleTracker, RangeSensor, beam_angles
from riskmpc.world.spec import CircleObstacle, SensorSpec
from riskmpc.world.static_map import StaticMap


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def circle_map() -> StaticMap:
    return StaticMap([CircleObstacle(center=(5.0, 0.0), radius=1.0)])


def test_beam_angles() -> None:
    np.testing.assert_allclose(beam_angles(4, 2 * math.pi), [-math.pi, -math.pi / 2, 0.0, math.pi / 2])
    np.testing.assert_allclose(beam_angles(3, math.pi), [-math.pi / 2, 0.0, math.pi / 2])
    np.testing.assert_allclose(beam_angles(1, 1.0), [0.0])


def test_noise_free_scan_hits_the_circle() -> None:
    spec = SensorSpec(beams=4, max_range=8.0, range_noise=0.0)
    sensor = RangeSensor(spec, circle_map())
    scan = sensor.scan((0.0, 0.0, 0.0), rng())
    assert isinstance(scan, RangeScan)
    np.testing.assert_allclose(scan.ranges, [8.0, 8.0, 4.0, 8.0])  # beam at relative angle 0 hits at 4 m
    # heading rotates the beams: facing +y, the beam at relative -pi/2 looks along +x
    scan = sensor.scan((0.0, 0.0, math.pi / 2), rng())
    np.testing.assert_allclose(scan.ranges, [8.0, 4.0, 8.0, 8.0])
    np.testing.assert_allclose(scan.pose, [0.0, 0.0, math.pi / 2])
    assert scan.max_range == 8.0


def test_range_noise_is_clipped_and_misses_stay_at_max_range() -> None:
    spec = SensorSpec(beams=360, max_range=4.3, range_noise=0.2)
    scan = RangeSensor(spec, circle_map()).scan((0.0, 0.0, 0.0), rng(1))
    assert np.all(scan.ranges >= 0.0) and np.all(scan.ranges <= 4.3)
    ahead = np.abs(scan.angles) < 0.05
    assert np.all(scan.ranges[~ahead & (np.abs(scan.angles) > 0.3)] == 4.3)
    # a robot standing inside an obstacle reads 0 on every beam (plus noise, clipped at 0)
    wall = StaticMap([{"kind": "rectangle", "center": (0.0, 0.0), "size": (20.0, 20.0)}])
    inside = RangeSensor(SensorSpec(beams=50, max_range=30.0, range_noise=0.05), wall)
    assert np.all(inside.true_ranges((0.0, 0.0, 0.0)) == 0.0)
    r = inside.scan((0.0, 0.0, 0.0), rng(2)).ranges
    assert np.all(r >= 0.0) and np.all(r < 0.3) and np.any(r == 0.0)


def test_noise_statistics() -> None:
    spec = SensorSpec(beams=1, fov=0.1, max_range=10.0, range_noise=0.1)
    sensor = RangeSensor(spec, circle_map())
    g = rng(4)
    r = np.array([sensor.scan((0.0, 0.0, 0.0), g).ranges[0] for _ in range(400)])
    assert abs(r.mean() - 4.0) < 0.03
    assert 0.08 < r.std() < 0.12


def test_moving_discs_are_detected_only_when_asked() -> None:
    pos = np.array([[2.0, 0.0], [np.nan, np.nan]])
    radii = np.array([0.5, 0.5])
    off = RangeSensor(SensorSpec(beams=4, range_noise=0.0), circle_map())
    on = RangeSensor(SensorSpec(beams=4, range_noise=0.0, detect_moving=True), circle_map())
    assert off.scan((0.0, 0.0, 0.0), rng(), pos, radii).ranges[2] == 4.0
    assert on.scan((0.0, 0.0, 0.0), rng(), pos, radii).ranges[2] == pytest.approx(1.5)
    assert on.scan((0.0, 0.0, 0.0), rng()).ranges[2] == 4.0


@pytest.mark.parametrize(
    ("pose", "match"),
    [
        ((0.0, 0.0, float("nan")), r"pose\.heading"),
        ((float("inf"), 0.0, 0.0), r"pose\.x"),
        ((0.0, 0.0), "pose"),
        ("abc", "pose"),
    ],
)
def test_scan_rejects_bad_pose(pose, match: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match=match):
        RangeSensor(SensorSpec(), circle_map()).scan(pose, rng())


def test_sensor_rejects_bad_arguments() -> None:
    sensor = RangeSensor(SensorSpec(detect_moving=True), circle_map())
    with pytest.raises(ValueError, match="rng"):
        sensor.scan((0.0, 0.0, 0.0), 1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="moving_radii"):
        sensor.scan((0.0, 0.0, 0.0), rng(), np.zeros((2, 2)), np.zeros(3))
    with pytest.raises(ValueError, match="moving_positions"):
        sensor.scan((0.0, 0.0, 0.0), rng(), np.zeros((2, 3)), np.zeros(2))
    with pytest.raises(ValueError, match="static_map"):
        RangeSensor(SensorSpec(), None)  # type: ignore[arg-type]


# ---------------------------------------------------------------------- tracker
def test_tracker_keeps_history_and_drops_out_of_range() -> None:
    spec = SensorSpec(track_range=5.0, position_noise=0.0, history=3)
    tracker = ObstacleTracker(spec)
    radii = np.array([0.3, 0.4])
    for k in range(5):
        pos = np.array([[1.0 + k, 0.0], [0.0, 4.0]])
        tracks = tracker.observe(0.1 * k, (0.0, 0.0), pos, radii, rng(k), ids=[7, 9])
        assert [t.id for t in tracks] == [7, 9]
    t7 = tracks[0]
    assert len(t7) == 3
    np.testing.assert_allclose(t7.times, [0.2, 0.3, 0.4])
    np.testing.assert_allclose(t7.positions[:, 0], [3.0, 4.0, 5.0])
    assert t7.radius == 0.3 and tracks[1].radius == 0.4
    # obstacle 7 leaves the range: its track disappears
    tracks = tracker.observe(0.5, (0.0, 0.0), np.array([[6.0, 0.0], [0.0, 4.0]]), radii, rng(), ids=[7, 9])
    assert [t.id for t in tracks] == [9]
    # and comes back: a new track of one observation
    tracks = tracker.observe(0.6, (0.0, 0.0), np.array([[4.5, 0.0], [0.0, 4.0]]), radii, rng(), ids=[7, 9])
    assert [len(t) for t in tracks] == [1, 3]


def test_tracker_skips_absent_obstacles_and_adds_noise() -> None:
    tracker = ObstacleTracker(SensorSpec(position_noise=0.05))
    pos = np.array([[1.0, 1.0], [np.nan, np.nan], [2.0, 2.0]])
    tracks = tracker.observe(0.0, (0.0, 0.0), pos, np.full(3, 0.3), rng())
    assert [t.id for t in tracks] == [0, 2]
    errs = []
    g = rng(5)
    tracker.reset()
    for k in range(300):
        tr = tracker.observe(float(k), (0.0, 0.0), pos[:1], [0.3], g)
        errs.append(tr[0].last_position - pos[0])
    assert 0.04 < np.std(errs) < 0.06
    assert len(tr[0]) == SensorSpec().history


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"time": float("nan")}, "time"),
        ({"robot_xy": (0.0, np.nan)}, "robot_xy"),
        ({"positions": np.zeros((2, 3))}, "positions"),
        ({"radii": np.zeros(3)}, "radii"),
        ({"ids": [1, 1]}, "unique"),
        ({"ids": [1, 2.5]}, r"ids\[1\]"),
        ({"ids": [1]}, "ids"),
        ({"rng": None}, "rng"),
    ],
)
def test_tracker_rejects_bad_input(kwargs: dict, match: str) -> None:
    args = {"time": 0.0, "robot_xy": (0.0, 0.0), "positions": np.zeros((2, 2)), "radii": np.zeros(2), "rng": rng()}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        ObstacleTracker(SensorSpec()).observe(**args)


def test_tracker_requires_increasing_time() -> None:
    tracker = ObstacleTracker(SensorSpec())
    tracker.observe(1.0, (0.0, 0.0), np.zeros((1, 2)), [0.3], rng())
    with pytest.raises(ValueError, match="time must increase"):
        tracker.observe(1.0, (0.0, 0.0), np.zeros((1, 2)), [0.3], rng())
    tracker.reset()
    assert tracker.observe(0.5, (0.0, 0.0), np.zeros((1, 2)), [0.3], rng())[0].times.tolist() == [0.5]
