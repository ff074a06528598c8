"""Risk map, eqs. (16)-(18)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from riskmpc.config import GridConfig, RiskConfig
from riskmpc.mapping.occupancy import OccupancyGridMap
from riskmpc.mapping.risk_map import (
    dynamic_risk,
    lambda_max_2x2,
    risk_at,
    risk_map,
    uncertainty_risk,
)
from riskmpc.types import Prediction, RangeScan


def prediction(seed: int = 0, j: int = 2, n: int = 3) -> Prediction:
    g = np.random.default_rng(seed)
    mean = g.uniform(0.0, 4.0, size=(j, n, 2))
    a = g.normal(size=(j, n, 2, 2)) * 0.3
    cov = a @ np.swapaxes(a, -1, -2) + 0.01 * np.eye(2)
    return Prediction(mean=mean, cov=cov, ids=tuple(range(j)), radii=np.full(j, 0.3), dt=0.15)


def test_lambda_max_matches_eigvalsh() -> None:
    p = prediction(3, j=4, n=5)
    np.testing.assert_allclose(lambda_max_2x2(p.cov), np.linalg.eigvalsh(p.cov)[..., -1], rtol=1e-12)
    assert lambda_max_2x2(np.diag([0.2, 0.1])) == pytest.approx(0.2)
    assert lambda_max_2x2(np.array([[1.0, 1.0], [1.0, 1.0]])) == pytest.approx(2.0)


def test_dynamic_risk_hand_values() -> None:
    means = np.array([[0.0, 0.0], [3.0, 4.0]])
    pts = np.array([[0.0, 0.0], [0.5, 0.0], [3.0, 4.0]])
    s = 0.5
    expected = [
        1.0 + math.exp(-25 / (2 * s * s)),
        math.exp(-0.5) + math.exp(-(2.5**2 + 16) / (2 * s * s)),
        1.0 + math.exp(-25 / (2 * s * s)),
    ]
    np.testing.assert_allclose(dynamic_risk(pts, means, s), expected, rtol=1e-12)
    assert dynamic_risk(np.zeros((2, 3, 2)), means, s).shape == (2, 3)
    np.testing.assert_array_equal(dynamic_risk(pts, np.zeros((0, 2)), s), 0.0)


def test_uncertainty_risk_hand_values() -> None:
    means = np.array([[1.0, 1.0]])
    covs = np.array([[[0.2, 0.0], [0.0, 0.1]]])
    u = uncertainty_risk(np.array([[1.0, 1.0], [1.7, 1.0]]), means, covs, 0.7)
    np.testing.assert_allclose(u, [0.2, 0.2 * math.exp(-0.5)])


def test_risk_map_is_eq_16_on_cell_centres() -> None:
    pred = prediction()
    xs = np.linspace(0.1, 3.9, 12)
    ys = np.linspace(0.1, 1.9, 7)
    occ = np.random.default_rng(1).uniform(size=(7, 12))
    r = risk_map(occ, xs, ys, pred, alpha=1.0, beta=0.5, gamma=0.25, sigma_d=0.5, sigma_u=0.7)
    assert r.shape == (7, 12) and r.dtype == np.float64
    mu = pred.mean.reshape(-1, 2)
    lam = np.linalg.eigvalsh(pred.cov.reshape(-1, 2, 2))[:, -1]
    for iy, ix in [(0, 0), (3, 5), (6, 11)]:
        d2 = np.sum((np.array([xs[ix], ys[iy]]) - mu) ** 2, axis=1)
        d = np.exp(-d2 / (2 * 0.5**2)).sum()
        u = (lam * np.exp(-d2 / (2 * 0.7**2))).sum()
        assert r[iy, ix] == pytest.approx(occ[iy, ix] + 0.5 * d + 0.25 * u, rel=1e-12)


def test_risk_map_without_obstacles_is_alpha_p() -> None:
    occ = np.full((3, 4), 0.2)
    r = risk_map(occ, np.arange(4.0), np.arange(3.0), Prediction.empty(5, 0.1), 2.0, 1.0, 1.0, 0.5, 0.5)
    np.testing.assert_allclose(r, 0.4)


def _occupancy() -> OccupancyGridMap:
    m = OccupancyGridMap(GridConfig(origin=(0.0, 0.0), size=(4.0, 2.0), resolution=0.2))
    m.update(
        RangeScan(angles=np.linspace(-1, 1, 30), ranges=np.full(30, 1.3), max_range=3.0, pose=np.array([1.0, 1.0, 0.2]))
    )
    return m


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_risk_at_equals_risk_map_of_the_containing_cell(seed: int) -> None:
    occ = _occupancy()
    pred = prediction(seed % 1000)
    cfg = RiskConfig()
    xs, ys = occ.cell_centers()
    full = risk_map(occ.probabilities(), xs, ys, pred, cfg.alpha, cfg.beta, cfg.gamma, cfg.sigma_d, cfg.sigma_u)
    pts = np.random.default_rng(seed).uniform([0.0, 0.0], [4.0, 2.0], size=(50, 2))
    iy, ix, inside = occ.cell_index(pts)
    assert np.all(inside)
    np.testing.assert_allclose(risk_at(pts, occ, pred, cfg), full[iy, ix], rtol=1e-12, atol=1e-14)


def test_risk_at_is_piecewise_constant_per_cell() -> None:
    occ = _occupancy()
    pred = prediction()
    cfg = RiskConfig()
    a = risk_at(np.array([1.01, 1.01]), occ, pred, cfg)
    b = risk_at(np.array([1.19, 1.19]), occ, pred, cfg)  # same 0.2 m cell
    assert a == b
    # outside the grid: prior occupancy and D, U at the point itself
    out = np.array([5.0, 1.0])
    expected = (
        cfg.alpha * 0.5
        + cfg.beta * dynamic_risk(out, pred.mean.reshape(-1, 2), cfg.sigma_d)
        + (cfg.gamma * uncertainty_risk(out, pred.mean.reshape(-1, 2), pred.cov.reshape(-1, 2, 2), cfg.sigma_u))
    )
    assert risk_at(out, occ, pred, cfg) == pytest.approx(expected, rel=1e-12)


def test_risk_at_without_grid_uses_points() -> None:
    pred = prediction()
    cfg = RiskConfig(alpha=3.0, beta=1.0, gamma=0.0)
    pts = np.array([[0.3, 0.4], [2.0, 1.0]])
    np.testing.assert_allclose(risk_at(pts, None, pred, cfg), dynamic_risk(pts, pred.mean.reshape(-1, 2), 0.5))


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: lambda_max_2x2(np.zeros((3, 2))), "covs"),
        (lambda: dynamic_risk(np.zeros((4, 3)), np.zeros((1, 2)), 0.5), "points"),
        (lambda: dynamic_risk(np.zeros((4, 2)), np.zeros((1, 3)), 0.5), "means"),
        (lambda: dynamic_risk(np.zeros((4, 2)), np.zeros((1, 2)), 0.0), "sigma_d"),
        (lambda: uncertainty_risk(np.zeros(2), np.zeros((2, 2)), np.zeros((1, 2, 2)), 0.5), "covs"),
        (
            lambda: risk_map(np.zeros((3, 3)), np.arange(4.0), np.arange(3.0), prediction(), 1, 1, 1, 1, 1),
            "occupancy_prob",
        ),
        (lambda: risk_map(np.zeros((3, 4)), np.arange(4.0), np.arange(3.0), prediction(), -1, 1, 1, 1, 1), "alpha"),
        (lambda: risk_map(np.zeros((3, 4)), np.arange(4.0), np.arange(3.0), None, 1, 1, 1, 1, 1), "prediction"),
        (lambda: risk_at(np.zeros(2), None, prediction(), {"alpha": 1}), "risk_cfg"),
        (lambda: risk_at(np.array([np.nan, 0.0]), None, prediction(), RiskConfig()), "points"),
        (lambda: risk_at(np.zeros(2), np.zeros((3, 3)), prediction(), RiskConfig()), "occupancy"),
    ],
)
def test_risk_rejects_bad_input(call, match: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match=match):
        call()
