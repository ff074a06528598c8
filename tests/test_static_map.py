"""Static map: exact signed distance, containment and analytic ray casting."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from riskmpc.world.spec import CircleObstacle, RectangleObstacle
from riskmpc.world.static_map import StaticMap, raycast_circles

SQ2 = math.sqrt(2.0)


def rect_map(angle: float) -> StaticMap:
    return StaticMap([RectangleObstacle(center=(1.0, 2.0), size=(4.0, 2.0), angle=angle)])


def to_world(local: np.ndarray, angle: float, center: tuple[float, float] = (1.0, 2.0)) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.asarray(center)


def test_circle_signed_distance() -> None:
    m = StaticMap([CircleObstacle(center=(2.0, 3.0), radius=1.0)])
    pts = np.array([[2.0, 3.0], [4.0, 3.0], [2.0, 3.5], [5.0, 7.0]])
    np.testing.assert_allclose(m.signed_distance(pts), [-1.0, 1.0, -0.5, 4.0])
    np.testing.assert_allclose(m.clearance(pts, 0.3), [-1.3, 0.7, -0.8, 3.7])


@pytest.mark.parametrize("angle", [0.0, math.pi / 4, 1.0, -2.5])
def test_rotated_rectangle_signed_distance(angle: float) -> None:
    # local frame points: beside the long side, beyond a corner, centre, inside near a corner, on an edge
    local = np.array([[3.0, 0.0], [3.0, 2.0], [0.0, 0.0], [1.5, 0.5], [0.0, 1.0], [-2.0, -4.0]])
    expected = [1.0, SQ2, -1.0, -0.5, 0.0, 3.0]
    d = rect_map(angle).signed_distance(to_world(local, angle))
    np.testing.assert_allclose(d, expected, atol=1e-12)


def test_union_takes_minimum_and_empty_map_is_infinite() -> None:
    m = StaticMap([CircleObstacle(center=(0.0, 0.0), radius=1.0), {"kind": "circle", "center": (5, 0), "radius": 2}])
    np.testing.assert_allclose(m.signed_distance([[2.5, 0.0], [-3.0, 0.0]]), [0.5, 2.0])
    empty = StaticMap([])
    assert np.isinf(empty.signed_distance([1.0, 1.0]))
    assert empty.raycast([0.0, 0.0], [0.3], 5.0)[0] == 5.0


def test_shapes_are_preserved() -> None:
    m = rect_map(0.3)
    pts = np.zeros((3, 4, 2))
    assert m.signed_distance(pts).shape == (3, 4)
    assert m.contains(pts).shape == (3, 4)
    assert m.signed_distance(np.array([0.0, 0.0])).shape == ()


def test_ray_hits_circle_at_known_distance() -> None:
    m = StaticMap([CircleObstacle(center=(5.0, 0.0), radius=1.0)])
    angles = np.array([0.0, math.pi, math.asin(0.1), math.asin(1.0 / 5.0) + 1e-6])
    r = m.raycast(np.zeros(2), angles, 10.0)
    # ahead: 5 - 1; behind: miss; at sin(a) = 0.1 the ray passes 0.5 m from the centre
    t = 5 * math.cos(math.asin(0.1)) - math.sqrt(1 - 0.5**2)
    np.testing.assert_allclose(r[:3], [4.0, 10.0, t])
    assert r[3] == 10.0  # just past the tangent: miss
    # the tangent ray itself touches at distance sqrt(24)
    r_tan = m.raycast(np.zeros(2), [math.asin(0.2) - 1e-9], 10.0)[0]
    assert r_tan == pytest.approx(math.sqrt(24.0), abs=1e-3)
    # out of range
    assert m.raycast(np.zeros(2), [0.0], 3.0)[0] == 3.0
    # from inside: 0
    assert m.raycast([5.2, 0.0], [1.0], 10.0)[0] == 0.0


def test_ray_hits_rectangles() -> None:
    m = StaticMap([RectangleObstacle(center=(5.0, 0.0), size=(2.0, 2.0))])
    np.testing.assert_allclose(m.raycast([0.0, 0.0], [0.0, math.pi / 2], 10.0), [4.0, 10.0])
    np.testing.assert_allclose(m.raycast([5.0, -4.0], [math.pi / 2], 10.0), [3.0])
    diamond = StaticMap([RectangleObstacle(center=(5.0, 0.0), size=(2.0, 2.0), angle=math.pi / 4)])
    np.testing.assert_allclose(diamond.raycast([0.0, 0.0], [0.0], 10.0), [5.0 - SQ2])
    assert diamond.raycast([5.0, 0.0], [0.0], 10.0)[0] == 0.0  # origin inside


def test_raycast_batches_origins() -> None:
    m = StaticMap([CircleObstacle(center=(0.0, 0.0), radius=1.0)])
    origins = np.array([[3.0, 0.0], [0.0, 4.0], [-6.0, 0.0]])
    angles = np.array([math.pi, -math.pi / 2, 0.0])
    np.testing.assert_allclose(m.raycast(origins, angles, 10.0), [2.0, 3.0, 5.0])


def test_raycast_circles_helper() -> None:
    r = raycast_circles([[0.0, 0.0]], [[1.0, 0.0]], [[3.0, 0.0], [2.0, 0.0]], [0.5, 0.1], 9.0)
    np.testing.assert_allclose(r, [1.9])
    with pytest.raises(ValueError, match="radii"):
        raycast_circles([[0.0, 0.0]], [[1.0, 0.0]], [[3.0, 0.0]], [0.5, 0.1], 9.0)


circle = st.builds(
    lambda x, y, r: {"kind": "circle", "center": (x, y), "radius": r},
    st.floats(-5, 5),
    st.floats(-5, 5),
    st.floats(0.1, 3),
)
rect = st.builds(
    lambda x, y, w, h, a: {"kind": "rectangle", "center": (x, y), "size": (w, h), "angle": a},
    st.floats(-5, 5),
    st.floats(-5, 5),
    st.floats(0.1, 4),
    st.floats(0.1, 4),
    st.floats(-4, 4),
)
shapes = st.lists(st.one_of(circle, rect), min_size=1, max_size=5)


@settings(max_examples=60, deadline=None)
@given(specs=shapes, seed=st.integers(0, 2**32 - 1))
def test_signed_distance_negative_exactly_when_contains(specs: list[dict], seed: int) -> None:
    m = StaticMap(specs)
    pts = np.random.default_rng(seed).uniform(-8, 8, size=(200, 2))
    d = m.signed_distance(pts)
    np.testing.assert_array_equal(d < 0, m.contains(pts))
    # brute-force containment check in each shape's own frame
    inside = np.zeros(len(pts), dtype=bool)
    for s in specs:
        q = pts - np.asarray(s["center"])
        if s["kind"] == "circle":
            inside |= np.hypot(*q.T) < s["radius"] - 1e-9
        else:
            c, sn = math.cos(s["angle"]), math.sin(s["angle"])
            lx, ly = q[:, 0] * c + q[:, 1] * sn, -q[:, 0] * sn + q[:, 1] * c
            inside |= (np.abs(lx) < s["size"][0] / 2 - 1e-9) & (np.abs(ly) < s["size"][1] / 2 - 1e-9)
    assert np.all(m.contains(pts)[inside])


@settings(max_examples=40, deadline=None)
@given(specs=shapes, seed=st.integers(0, 2**32 - 1))
def test_raycast_agrees_with_signed_distance(specs: list[dict], seed: int) -> None:
    m = StaticMap(specs)
    g = np.random.default_rng(seed)
    origins = g.uniform(-9, 9, size=(64, 2))
    origins = origins[~m.contains(origins)]
    angles = g.uniform(-math.pi, math.pi, size=len(origins))
    r = m.raycast(origins, angles, 30.0)
    dirs = np.stack([np.cos(angles), np.sin(angles)], -1)
    hit = r < 30.0
    ends = origins + r[:, None] * dirs
    np.testing.assert_allclose(m.signed_distance(ends[hit]), 0.0, atol=1e-9)
    # nothing is hit earlier: samples strictly before the hit are outside every shape
    frac = np.linspace(0.0, 1.0, 50, endpoint=False)
    before = origins[:, None, :] + (r[:, None, None] - 1e-7) * frac[None, :, None] * dirs[:, None, :]
    assert np.all(m.signed_distance(before) >= -1e-9)


def test_specs_and_rasterize() -> None:
    m = StaticMap(
        [
            CircleObstacle(center=(1.0, 1.0), radius=0.5),
            RectangleObstacle(center=(3.0, 1.0), size=(1.0, 2.0), angle=0.2),
        ]
    )
    assert m.specs == [
        {"kind": "circle", "center": (1.0, 1.0), "radius": 0.5},
        {"kind": "rectangle", "center": (3.0, 1.0), "size": (1.0, 2.0), "angle": 0.2},
    ]
    grid = m.rasterize((0.0, 0.0), (4, 8), 0.5)
    assert grid.shape == (4, 8)
    assert grid.probabilities[1, 1] == 1.0  # centre (0.75, 0.75) is inside the circle
    assert grid.probabilities[3, 0] == 0.0
    assert m.rectangle_corners.shape == (1, 4, 2)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda m: m.signed_distance([1.0, 2.0, 3.0]), "points"),
        (lambda m: m.signed_distance([np.nan, 0.0]), "points"),
        (lambda m: m.clearance([0.0, 0.0], -1.0), "radius"),
        (lambda m: m.raycast([0.0, 0.0], [[0.0, 1.0]], 5.0), "angles"),
        (lambda m: m.raycast(np.zeros((3, 2)), [0.0, 1.0], 5.0), "origins"),
        (lambda m: m.raycast([0.0, 0.0], [0.0], 0.0), "max_range"),
        (lambda m: m.raycast([0.0, np.inf], [0.0], 1.0), "origins"),
    ],
)
def test_static_map_rejects_bad_input(call, match: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match=match):
        call(rect_map(0.0))


def test_static_map_rejects_bad_specs() -> None:
    with pytest.raises(ValueError, match=r"specs\[1\].*radius"):
        StaticMap([CircleObstacle(center=(0, 0), radius=1), {"kind": "circle", "center": (0, 0), "radius": -1}])
    with pytest.raises(ValueError, match="specs"):
        StaticMap({"kind": "circle"})  # type: ignore[arg-type]
