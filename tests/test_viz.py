"""Figures (Fig. 1-5) and the animation, drawn from small synthetic episode logs with the Agg backend."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import pytest
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib.image import AxesImage
from PIL import Image

from riskmpc.log import EpisodeLog, RiskSnapshot
from riskmpc.viz import animation as viz_animation
from riskmpc.viz.animation import animate, frame_steps
from riskmpc.viz.figures import (
    covariance_ellipses,
    plot_controls,
    plot_cost,
    plot_distance_risk,
    plot_risk_snapshots,
    plot_trajectories,
    save_all_figures,
    select_snapshots,
    static_obstacle_patch,
)

N_P = 4


def synthetic_log(
    k: int = 10, n_obstacles: int = 2, snapshot_steps: tuple[int, ...] = (2, 7), static: bool = True
) -> EpisodeLog:
    """A diagonal run from (1, 1) towards (9, 9) in a 10 m x 10 m world with moving obstacles, Gaussian
    predictions, a plan per step, two cost terms and risk snapshots; obstacle 1 leaves half way."""
    dt = 0.2
    s = np.linspace(0.0, 1.0, k + 1)
    states = np.zeros((k + 1, 5))
    states[:, 0] = 1.0 + 7.0 * s
    states[:, 1] = 1.0 + 7.0 * s + 0.5 * np.sin(np.pi * s)
    states[:, 2] = math.pi / 4
    states[:, 3] = 1.0
    controls = np.stack([np.full(k, 1.0), 0.2 * np.sin(np.arange(k))], axis=1)
    obs = np.zeros((k + 1, n_obstacles, 2))
    for j in range(n_obstacles):
        obs[:, j, 0] = 2.0 + 2.0 * j + 0.3 * np.arange(k + 1)
        obs[:, j, 1] = 8.0 - 0.2 * np.arange(k + 1)
    if n_obstacles > 1:
        obs[k // 2 :, 1] = np.nan
    pred_mean = np.repeat(obs[:-1, :, None, :], N_P, axis=2) + 0.1 * np.arange(N_P)[None, None, :, None]
    pred_cov = np.zeros((k, n_obstacles, N_P, 2, 2))
    pred_cov[..., 0, 0] = 0.04
    pred_cov[..., 1, 1] = 0.01
    planned = np.repeat(states[:-1, None, :], N_P + 1, axis=1)
    planned[:, :, 0] += 0.2 * np.arange(N_P + 1)
    status = ["solved"] * k
    if k > 4:
        status[3] = "fallback"
    snaps = []
    for step in snapshot_steps:
        gx, gy = np.meshgrid(np.linspace(0.05, 9.95, 50), np.linspace(0.05, 9.95, 40))
        risk = np.exp(-((gx - 5.0) ** 2 + (gy - 5.0 - 0.1 * step) ** 2))
        snaps.append(RiskSnapshot(step=step, occupancy=np.clip(risk, 0, 1), risk=risk, extent=(0.0, 10.0, 0.0, 10.0)))
    static_obstacles: list[dict[str, Any]] = []
    if static:
        static_obstacles = [
            {"kind": "circle", "center": [5.0, 2.0], "radius": 0.8},
            {"kind": "rectangle", "center": [7.0, 4.0], "size": [2.0, 0.6], "angle": 0.5},
        ]
    return EpisodeLog(
        dt=dt,
        robot_radius=0.3,
        goal=(9.0, 9.0),
        time=np.arange(k + 1) * dt,
        states=states,
        psi_ref=np.full(k + 1, math.pi / 4),
        controls=controls,
        obstacle_positions=obs,
        obstacle_radii=np.full(n_obstacles, 0.35),
        pred_mean=pred_mean,
        pred_cov=pred_cov,
        planned_states=planned,
        risk=np.linspace(0.0, 2.0, k),
        cost_terms={"tracking": np.linspace(100.0, 1.0, k), "control": np.full(k, 0.5)},
        solve_ms=np.full(k, 5.0),
        predict_ms=np.full(k, 1.0),
        map_ms=np.full(k, 1.0),
        total_ms=np.full(k, 8.0),
        status=status,
        clearance=np.linspace(2.0, 0.5, k + 1),
        static_obstacles=static_obstacles,
        world_size=(10.0, 10.0),
        outcome="reached",
        snapshots=snaps,
        meta={"scenario": "synthetic", "seed": 1, "goal_tolerance": 0.3, "v_max": 1.25, "w_max": 1.5},
    )


def empty_log(k: int = 6) -> EpisodeLog:
    """No obstacles (J = 0), no static obstacles, no snapshots, no cost terms."""
    log = synthetic_log(k=k, n_obstacles=1, snapshot_steps=(), static=False)
    log.obstacle_positions = np.zeros((k + 1, 0, 2))
    log.obstacle_radii = np.zeros(0)
    log.pred_mean = np.zeros((k, 0, N_P, 2))
    log.pred_cov = np.zeros((k, 0, N_P, 2, 2))
    log.clearance = np.full(k + 1, np.inf)
    log.cost_terms = {}
    return log


def lines_with_gid(fig_or_ax: Any, gid: str) -> list[Any]:
    axes = fig_or_ax.axes if isinstance(fig_or_ax, Figure) else [fig_or_ax]
    return [line for ax in axes for line in ax.get_lines() if line.get_gid() == gid]


# --------------------------------------------------------------------------- Fig. 4
def test_plot_trajectories() -> None:
    log = synthetic_log()
    fig = plot_trajectories(log)
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 1
    ax = fig.axes[0]
    assert len(lines_with_gid(ax, "obstacle_path")) == 2
    assert all(line.get_linestyle() == ":" for line in lines_with_gid(ax, "obstacle_path"))
    (path,) = lines_with_gid(ax, "robot_path")
    np.testing.assert_allclose(path.get_xydata(), log.states[:, :2])
    assert len(lines_with_gid(ax, "start")) == 1 and len(lines_with_gid(ax, "goal")) == 1
    static = [p for p in ax.patches if p.get_gid() == "static_obstacle"]
    assert len(static) == 2
    obstacles = [p for p in ax.patches if p.get_gid() == "obstacle"]
    # obstacle 1 left half way: its final disc is at its last present position
    assert len(obstacles) == 2
    np.testing.assert_allclose(obstacles[1].center, log.obstacle_positions[log.steps // 2 - 1, 1])
    robot = [p for p in ax.patches if p.get_gid() == "robot"]
    assert len(robot) == 1 and robot[0].center == pytest.approx(tuple(log.states[-1, :2]))
    assert ax.get_xlim()[0] < 0.0 < 10.0 < ax.get_xlim()[1]
    assert ax.get_aspect() == 1.0
    assert ax.get_legend() is not None and ax.get_title()
    assert ax.get_xlabel() == "X [m]" and ax.get_ylabel() == "Y [m]"


def test_plot_into_given_axes() -> None:
    fig = Figure()
    ax = fig.add_subplot()
    assert plot_trajectories(synthetic_log(), ax=ax) is fig
    fig2 = Figure()
    axes = fig2.subplots(2, 1)
    assert plot_controls(synthetic_log(), axes=axes) is fig2
    with pytest.raises(ValueError, match="2 matplotlib Axes"):
        plot_controls(synthetic_log(), axes=[ax])


def test_rotated_rectangle_patch_is_centred() -> None:
    spec = {"kind": "rectangle", "center": [7.0, 4.0], "size": [2.0, 0.6], "angle": 0.5}
    patch = static_obstacle_patch(spec)
    corners = patch.get_verts()[:4]
    np.testing.assert_allclose(corners.mean(axis=0), [7.0, 4.0], atol=1e-9)
    # one edge has length 2 and points along the rotation angle
    edge = corners[1] - corners[0]
    assert np.linalg.norm(edge) == pytest.approx(2.0)
    assert math.atan2(edge[1], edge[0]) == pytest.approx(0.5)
    circle = static_obstacle_patch({"kind": "circle", "center": [1, 2], "radius": 0.5})
    assert circle.center == (1.0, 2.0) and circle.radius == 0.5
    with pytest.raises(ValueError, match="kind"):
        static_obstacle_patch({"kind": "polygon", "center": [0, 0]})
    with pytest.raises(ValueError, match="malformed"):
        static_obstacle_patch({"kind": "circle", "center": [0, 0]})


# --------------------------------------------------------------------------- Fig. 3
def test_plot_controls() -> None:
    log = synthetic_log()
    fig = plot_controls(log)
    assert len(fig.axes) == 2
    commands = lines_with_gid(fig, "command")
    actual = lines_with_gid(fig, "actual")
    assert len(commands) == 2 and len(actual) == 2
    np.testing.assert_allclose(commands[0].get_ydata()[:-1], log.controls[:, 0])
    np.testing.assert_allclose(commands[1].get_ydata()[:-1], log.controls[:, 1])
    np.testing.assert_allclose(actual[0].get_ydata(), log.states[:, 3])
    assert fig.axes[0].get_ylabel() == "v [m/s]" and fig.axes[1].get_xlabel() == "time [s]"


# --------------------------------------------------------------------------- Fig. 5
def test_plot_distance_risk() -> None:
    log = synthetic_log()
    fig = plot_distance_risk(log)
    assert len(fig.axes) == 3
    (dist,) = lines_with_gid(fig, "goal_distance")
    np.testing.assert_allclose(dist.get_ydata(), np.hypot(log.states[:, 0] - 9.0, log.states[:, 1] - 9.0))
    assert len(lines_with_gid(fig, "clearance")) == 1
    (risk,) = lines_with_gid(fig, "risk")
    np.testing.assert_allclose(risk.get_ydata()[:-1], log.risk)
    # the fallback decision k = 3 is shaded over [t_3, t_4) on every axes
    for ax in fig.axes:
        (spans,) = [c for c in ax.collections if isinstance(c, PolyCollection) and c.get_gid() == "fallback_spans"]
        (path,) = spans.get_paths()
        np.testing.assert_allclose(sorted(set(path.vertices[:, 0])), [0.6, 0.8])
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert "fallback" in labels


def test_plot_distance_risk_without_obstacles() -> None:
    fig = plot_distance_risk(empty_log())
    assert len(fig.axes) == 3
    assert any("no obstacle" in t.get_text() for t in fig.axes[1].texts)


# --------------------------------------------------------------------------- Fig. 2 / 5b
def test_plot_cost() -> None:
    log = synthetic_log()
    fig = plot_cost(log)
    assert len(fig.axes) == 3
    (total,) = lines_with_gid(fig, "total_cost")
    np.testing.assert_allclose(total.get_ydata(), log.cost_terms["tracking"] + log.cost_terms["control"])
    assert len(lines_with_gid(fig, "cost_term")) == 2
    assert fig.axes[0].get_yscale() == "log" and fig.axes[1].get_yscale() == "log"


def test_plot_cost_with_zero_terms_uses_symlog() -> None:
    log = synthetic_log()
    log.cost_terms["risk"] = np.zeros(log.steps)
    fig = plot_cost(log)
    assert fig.axes[1].get_yscale() == "symlog"
    with pytest.raises(ValueError, match=r"cost_terms\['bad'\]"):
        log.cost_terms["bad"] = np.zeros(3)
        plot_cost(log)


def test_plot_cost_without_terms() -> None:
    fig = plot_cost(empty_log())
    assert len(fig.axes) == 3


# --------------------------------------------------------------------------- Fig. 1
def test_plot_risk_snapshots() -> None:
    log = synthetic_log()
    fig = plot_risk_snapshots(log)
    assert len(fig.axes) == 3  # two panels and one colour bar
    panels = fig.axes[:2]
    for ax, snap in zip(panels, log.snapshots, strict=True):
        images = [im for im in ax.get_images() if isinstance(im, AxesImage)]
        assert len(images) == 1
        assert images[0].get_extent() == list(snap.extent)
        assert images[0].origin == "lower"
        (trail,) = lines_with_gid(ax, "robot_path")
        assert len(trail.get_xdata()) == snap.step + 1
        (means,) = lines_with_gid(ax, "predicted_means")
        np.testing.assert_allclose(means.get_xydata(), log.pred_mean[snap.step].reshape(-1, 2))
        (plan,) = lines_with_gid(ax, "plan")
        np.testing.assert_allclose(plan.get_xydata(), log.planned_states[snap.step, :, :2])
        ellipses = [c for c in ax.collections if c.get_gid() == "prediction_ellipses"]
        present = int(np.sum(np.all(np.isfinite(log.obstacle_positions[snap.step]), axis=1)))
        assert len(ellipses) == 1 and len(ellipses[0].get_paths()) == present * N_P
        assert ax.get_title().startswith(f"step k = {snap.step}")


def test_risk_snapshot_selection() -> None:
    log = synthetic_log(k=20, snapshot_steps=(1, 4, 8, 12, 19))
    assert [s.step for s in select_snapshots(log)] == [1, 8, 19]
    assert [s.step for s in select_snapshots(log, steps=[5, 13])] == [4, 12]
    fig = plot_risk_snapshots(log)
    assert len(fig.axes) == 4
    assert len(plot_risk_snapshots(log, max_panels=1).axes) == 2


def test_plot_risk_snapshots_without_snapshots() -> None:
    fig = plot_risk_snapshots(empty_log())
    assert len(fig.axes) == 1
    assert any("no risk snapshots" in t.get_text() for t in fig.axes[0].texts)


# --------------------------------------------------------------------------- ellipses
def test_covariance_ellipses_are_95_percent_contours() -> None:
    mean = np.array([[1.0, -2.0]])
    cov = np.array([[[4.0, 1.0], [1.0, 1.0]]])
    pts = covariance_ellipses(mean, cov, confidence=0.95, n_points=50)
    assert pts.shape == (1, 50, 2)
    d = pts[0] - mean[0]
    mahalanobis2 = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov[0]), d)
    np.testing.assert_allclose(mahalanobis2, -2.0 * math.log(0.05), rtol=1e-9)  # chi2_2(0.95) = 5.991
    assert -2.0 * math.log(0.05) == pytest.approx(5.991, abs=1e-3)
    # NaN entries (absent obstacle) give NaN outlines without warnings
    bad = covariance_ellipses(np.full((2, 2), np.nan), np.full((2, 2, 2), np.nan))
    assert np.all(np.isnan(bad))
    with pytest.raises(ValueError, match="confidence"):
        covariance_ellipses(mean, cov, confidence=1.0)


# --------------------------------------------------------------------------- all figures
def test_save_all_figures(tmp_path: Path) -> None:
    paths = save_all_figures(synthetic_log(), tmp_path / "figs", dpi=50)
    assert [p.name for p in paths] == [
        "trajectories.png",
        "controls.png",
        "distance_risk.png",
        "cost.png",
        "risk_snapshots.png",
    ]
    for p in paths:
        assert p.stat().st_size > 1000
        with Image.open(p) as im:
            assert im.format == "PNG" and im.size[0] > 100


def test_save_all_figures_without_obstacles_or_snapshots(tmp_path: Path) -> None:
    paths = save_all_figures(empty_log(), tmp_path, dpi=40)
    assert len(paths) == 4 and all(p.stat().st_size > 0 for p in paths)


def test_figures_do_not_touch_pyplot() -> None:
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    before = plt.get_fignums()
    plot_trajectories(synthetic_log())
    plot_risk_snapshots(synthetic_log())
    assert plt.get_fignums() == before


# --------------------------------------------------------------------------- animation
def test_frame_steps() -> None:
    np.testing.assert_array_equal(frame_steps(11, 1), np.arange(11))
    np.testing.assert_array_equal(frame_steps(11, 3), [0, 3, 6, 9, 10])
    np.testing.assert_array_equal(frame_steps(1, 5), [0])


def test_animate_gif_has_one_frame_per_state(tmp_path: Path) -> None:
    log = synthetic_log(k=10)
    out = animate(log, tmp_path / "episode.gif", fps=5, dpi=40, progress=False)
    assert out == tmp_path / "episode.gif"
    with Image.open(out) as im:
        assert im.n_frames == 11
        assert im.size == (int(6.4 * 40), int(5.6 * 40))
        im.seek(0)
        first = np.asarray(im.convert("RGB"), dtype=int)
        im.seek(10)
        last = np.asarray(im.convert("RGB"), dtype=int)
    assert np.any(first != last)  # the robot moved


def test_animate_every_and_no_obstacles(tmp_path: Path) -> None:
    out = animate(empty_log(k=6), tmp_path / "empty.gif", every=4, dpi=30, progress=False)
    with Image.open(out) as im:
        assert im.n_frames == 3  # states 0, 4 and the last one (6)


def test_animate_mp4_falls_back_to_gif(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(viz_animation.mpl_animation.writers, "is_available", lambda name: False)
    out = animate(synthetic_log(k=3), tmp_path / "movie.mp4", dpi=30, progress=False)
    assert out == tmp_path / "movie.gif" and out.exists()
    with Image.open(out) as im:
        assert im.n_frames == 4


def test_animate_rejects_bad_arguments(tmp_path: Path) -> None:
    log = synthetic_log(k=3)
    with pytest.raises(ValueError, match="gif or .mp4"):
        animate(log, tmp_path / "x.avi", progress=False)
    with pytest.raises(ValueError, match="every"):
        animate(log, tmp_path / "x.gif", every=0, progress=False)
    with pytest.raises(ValueError, match="fps"):
        animate(log, tmp_path / "x.gif", fps=0, progress=False)
    with pytest.raises(ValueError, match="EpisodeLog"):
        animate("log", tmp_path / "x.gif", progress=False)  # type: ignore[arg-type]


def test_figures_reject_inconsistent_logs() -> None:
    log = synthetic_log()
    log.pred_mean = log.pred_mean[:, :1]
    with pytest.raises(ValueError, match="pred_mean"):
        plot_risk_snapshots(log)
    log = synthetic_log()
    log.status = log.status[:-1]
    with pytest.raises(ValueError, match="status"):
        animate(log, "unused.gif", progress=False)
    with pytest.raises(ValueError, match="EpisodeLog"):
        plot_cost(None)  # type: ignore[arg-type]


@pytest.mark.slow
def test_animate_full_length_episode(tmp_path: Path) -> None:
    """The paper's episode length (K = 220) at the default resolution, every frame kept."""
    log = synthetic_log(k=220, n_obstacles=5, snapshot_steps=(78, 165, 200))
    out = animate(log, tmp_path / "long.gif", progress=False)
    with Image.open(out) as im:
        assert im.n_frames == 221
