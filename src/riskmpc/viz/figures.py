"""Static figures of one episode (the paper's Fig. 1-5), drawn from an :class:`~riskmpc.log.EpisodeLog` only.

Every ``plot_*`` function returns a :class:`matplotlib.figure.Figure`. Without an ``ax``/``axes`` argument
it builds its own figure through the object-oriented API with an Agg canvas attached, so nothing here
touches pyplot's global state or the global backend; with one, it draws into the given axes and returns
their figure.

* :func:`plot_trajectories`  -- Fig. 4: robot and obstacle paths, static obstacles, start and goal.
* :func:`plot_controls`      -- Fig. 3: commanded v_cmd, w_cmd (34) and the robot's actual v, w (4).
* :func:`plot_distance_risk` -- Fig. 5: distance to goal, minimum clearance, aggregate risk (27).
* :func:`plot_cost`          -- Fig. 2 / Fig. 5 (second): total and per-term optimisation cost (26).
* :func:`plot_risk_snapshots` -- Fig. 1: risk map (16) with robot, obstacles, predictions (14)/(20), plan.
* :func:`save_all_figures`   -- all of the above as PNG files.

Helpers shared with :mod:`riskmpc.viz.animation`: :func:`covariance_ellipses`, :func:`static_obstacle_patch`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure, SubFigure
from matplotlib.image import AxesImage
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Rectangle

from riskmpc.log import EpisodeLog, RiskSnapshot

__all__ = [
    "FIGURE_NAMES",
    "covariance_ellipses",
    "plot_controls",
    "plot_cost",
    "plot_distance_risk",
    "plot_risk_snapshots",
    "plot_trajectories",
    "save_all_figures",
    "static_obstacle_patch",
]

# Colours used consistently by all figures and the animation.
ROBOT_COLOR = "#1f4e9c"
PLAN_COLOR = "#12a150"
GOAL_COLOR = "#d62728"
START_COLOR = "#2ca02c"
STATIC_COLOR = "#7f7f7f"
FALLBACK_COLOR = "#ff7f0e"
PREDICTION_COLOR = "#9b30d9"
OBSTACLE_CMAP = "tab10"
RISK_CMAP = "Reds"

FIGURE_NAMES = ("trajectories", "controls", "distance_risk", "cost", "risk_snapshots")


# --------------------------------------------------------------------------- small helpers
def _new_figure(figsize: tuple[float, float], **kwargs: Any) -> Figure:
    """A Figure with its own Agg canvas (no pyplot, no global backend change)."""
    fig = Figure(figsize=figsize, layout="constrained", **kwargs)
    FigureCanvasAgg(fig)
    return fig


def _root_figure(ax: Axes) -> Figure:
    fig: Any = ax.figure
    while isinstance(fig, SubFigure):
        fig = fig.figure
    return fig


def _check_axes(axes: Sequence[Axes] | None, n: int, name: str) -> list[Axes] | None:
    if axes is None:
        return None
    axes_list = list(np.ravel(np.asarray(axes, dtype=object)))
    if len(axes_list) != n or not all(isinstance(a, Axes) for a in axes_list):
        raise ValueError(f"{name}: axes must be a sequence of {n} matplotlib Axes, got {axes!r}")
    return axes_list


def _check_log(log: Any, name: str) -> EpisodeLog:
    if not isinstance(log, EpisodeLog):
        raise ValueError(f"{name}: log must be an EpisodeLog, got {type(log).__name__}")
    controls_shape = np.shape(log.controls)
    if len(controls_shape) != 2 or controls_shape[1] != 2:
        raise ValueError(f"{name}: EpisodeLog.controls must have shape (K, 2), got {controls_shape}")
    k = int(controls_shape[0])

    def need(field: str, ok: bool, want: str) -> None:
        if not ok:
            raise ValueError(
                f"{name}: EpisodeLog.{field} must have shape {want} (K={k}), got {np.shape(getattr(log, field))}"
            )

    need("states", np.shape(log.states) == (k + 1, 5), f"({k + 1}, 5)")
    for field in ("time", "clearance"):
        need(field, np.shape(getattr(log, field)) == (k + 1,), f"({k + 1},)")
    need("risk", np.shape(log.risk) == (k,), f"({k},)")
    obs_shape = np.shape(log.obstacle_positions)
    need("obstacle_positions", len(obs_shape) == 3 and obs_shape[0] == k + 1 and obs_shape[2] == 2, f"({k + 1}, J, 2)")
    n_obs = obs_shape[1]
    need("obstacle_radii", np.shape(log.obstacle_radii) == (n_obs,), f"({n_obs},)")
    mean_shape = np.shape(log.pred_mean)
    need(
        "pred_mean",
        len(mean_shape) == 4 and mean_shape[:2] == (k, n_obs) and mean_shape[3] == 2,
        f"({k}, {n_obs}, N_p, 2)",
    )
    need("pred_cov", np.shape(log.pred_cov) == (*mean_shape, 2), f"{(*mean_shape, 2)}")
    plan_shape = np.shape(log.planned_states)
    need("planned_states", len(plan_shape) == 3 and plan_shape[0] == k and plan_shape[2] == 5, f"({k}, N_p+1, 5)")
    if len(log.status) != k:
        raise ValueError(f"{name}: EpisodeLog.status must have K={k} entries, got {len(log.status)}")
    return log


def obstacle_colors(n: int) -> list[Any]:
    """One colour per obstacle index (cycled through a qualitative colour map)."""
    from matplotlib import colormaps

    cmap = colormaps[OBSTACLE_CMAP]
    return [cmap(j % cmap.N) for j in range(n)]


def _extent(snap: RiskSnapshot) -> tuple[float, float, float, float]:
    """The snapshot's (xmin, xmax, ymin, ymax) in m, validated."""
    try:
        x0, x1, y0, y1 = (float(v) for v in snap.extent)
    except (TypeError, ValueError):
        raise ValueError(
            f"RiskSnapshot(step={snap.step}).extent must be (xmin, xmax, ymin, ymax), got {snap.extent!r}"
        ) from None
    if not (x1 > x0 and y1 > y0):
        raise ValueError(
            f"RiskSnapshot(step={snap.step}).extent must have xmax > xmin and ymax > ymin, got {snap.extent!r}"
        )
    return (x0, x1, y0, y1)


def _decision_time(log: EpisodeLog) -> np.ndarray:
    """Time (s) of each decision k = 0..K-1 (the start of its step)."""
    return np.asarray(log.time, dtype=float)[:-1]


def _step_series(log: EpisodeLog, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x, y for a piecewise-constant plot of per-decision values held over [t_k, t_{k+1})."""
    t = np.asarray(log.time, dtype=float)
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return t[:0], v
    return t, np.append(v, v[-1])


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Contiguous runs [start, stop) of True in a 1-D boolean array."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _shade_mask(ax: Axes, log: EpisodeLog, mask: np.ndarray, label: str | None, color: str) -> None:
    """Shade the time spans [t_a, t_b) of the decision runs where ``mask`` holds (one artist per axes)."""
    runs = _runs(mask)
    if not runs:
        return
    t = np.asarray(log.time, dtype=float)
    verts = [[(t[a], 0.0), (t[b], 0.0), (t[b], 1.0), (t[a], 1.0)] for a, b in runs]
    spans = PolyCollection(
        verts, transform=ax.get_xaxis_transform(), facecolor=color, alpha=0.25, linewidth=0, label=label, zorder=0.5
    )
    spans.set_gid("fallback_spans")
    ax.add_collection(spans, autolim=False)


def _finish_time_axis(ax: Axes, log: EpisodeLog) -> None:
    t = np.asarray(log.time, dtype=float)
    if t.size >= 2 and t[-1] > t[0]:
        ax.set_xlim(float(t[0]), float(t[-1]))
    ax.grid(True, alpha=0.3)


def _title_suffix(log: EpisodeLog) -> str:
    parts = [str(log.meta[key]) for key in ("scenario", "predictor", "solver") if log.meta.get(key)]
    if "seed" in log.meta:
        parts.append(f"seed {log.meta['seed']}")
    return f" — {', '.join(parts)}" if parts else ""


# --------------------------------------------------------------------------- geometry helpers
def covariance_ellipses(mean: np.ndarray, cov: np.ndarray, confidence: float = 0.95, n_points: int = 36) -> np.ndarray:
    """Outline points of the ``confidence`` ellipse of 2-D Gaussians N(mean, cov), eq. (14)/(20).

    ``mean`` has shape (..., 2) (m), ``cov`` (..., 2, 2) (m^2); returns (..., n_points, 2). The ellipse
    is {x : (x - mu)^T Sigma^-1 (x - mu) <= chi2_2(confidence)} with chi2_2(c) = -2 ln(1 - c)
    (5.991 for 95 %). Negative eigenvalues from round-off are clipped to zero; NaN inputs give NaN points.
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    if n_points < 3:
        raise ValueError(f"n_points must be >= 3, got {n_points!r}")
    mu = np.asarray(mean, dtype=float)
    sigma = np.asarray(cov, dtype=float)
    if mu.shape[-1:] != (2,) or sigma.shape != mu.shape + (2,):
        raise ValueError(f"mean must be (..., 2) and cov (..., 2, 2) of matching shape, got {mu.shape}, {sigma.shape}")
    scale = math.sqrt(-2.0 * math.log(1.0 - confidence))
    bad = ~(np.all(np.isfinite(mu), axis=-1) & np.all(np.isfinite(sigma), axis=(-2, -1)))
    sym = 0.5 * (sigma + np.swapaxes(sigma, -1, -2))
    sym = np.where(bad[..., None, None], np.eye(2), sym)
    lam, vec = np.linalg.eigh(sym)  # (..., 2), (..., 2, 2)
    axes_len = np.sqrt(np.clip(lam, 0.0, None)) * scale  # (..., 2)
    theta = np.linspace(0.0, 2.0 * np.pi, n_points)
    circle = np.stack([np.cos(theta), np.sin(theta)], axis=-1)  # (n, 2)
    # x = mu + V diag(a) c  for each unit-circle point c
    pts = mu[..., None, :] + np.einsum("...ij,...j,nj->...ni", vec, axes_len, circle)
    pts[bad] = np.nan
    return pts


def static_obstacle_patch(spec: Mapping[str, Any] | Any, **kwargs: Any) -> Patch:
    """A matplotlib patch for one static obstacle as stored in ``EpisodeLog.static_obstacles``.

    ``{"kind": "circle", "center": [x, y], "radius": r}`` or
    ``{"kind": "rectangle", "center": [x, y], "size": [w, h], "angle": a}`` (m, rad; the rectangle is
    rotated by ``a`` about its centre). Pydantic models of the world config are accepted too.
    """
    if hasattr(spec, "model_dump") and not isinstance(spec, Mapping):
        spec = spec.model_dump()
    if not isinstance(spec, Mapping):
        raise ValueError(f"static obstacle must be a mapping with a 'kind', got {spec!r}")
    kind = spec.get("kind")
    try:
        cx, cy = (float(v) for v in spec["center"])
        if kind == "circle":
            return Circle((cx, cy), float(spec["radius"]), **kwargs)
        if kind == "rectangle":
            w, h = (float(v) for v in spec["size"])
            angle = float(spec.get("angle", 0.0))
            c, s = math.cos(angle), math.sin(angle)
            # lower-left corner of the rotated rectangle
            x0 = cx - (c * w / 2.0 - s * h / 2.0)
            y0 = cy - (s * w / 2.0 + c * h / 2.0)
            return Rectangle((x0, y0), w, h, angle=math.degrees(angle), **kwargs)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"static obstacle {dict(spec)!r} is malformed ({exc})") from None
    raise ValueError(f"static obstacle kind must be 'circle' or 'rectangle', got {kind!r}")


def _draw_static(ax: Axes, log: EpisodeLog, label: str | None = "static obstacle") -> None:
    for i, spec in enumerate(log.static_obstacles):
        patch = static_obstacle_patch(
            spec,
            facecolor=STATIC_COLOR,
            edgecolor="#404040",
            alpha=0.6,
            linewidth=0.8,
            label=label if i == 0 else None,
            zorder=2,
        )
        patch.set_gid("static_obstacle")
        ax.add_patch(patch)


def _world_axes(ax: Axes, log: EpisodeLog) -> None:
    lx, ly = (float(v) for v in log.world_size)
    ax.add_patch(Rectangle((0.0, 0.0), lx, ly, fill=False, edgecolor="black", linewidth=1.0, zorder=1))
    margin = 0.02 * max(lx, ly)
    ax.set_xlim(-margin, lx + margin)
    ax.set_ylim(-margin, ly + margin)
    ax.set_aspect("equal")
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.grid(True, alpha=0.3)


def _last_valid(positions: np.ndarray) -> np.ndarray | None:
    """Last row without NaN of a (T, 2) array, or None."""
    ok = np.flatnonzero(np.all(np.isfinite(positions), axis=1))
    return positions[ok[-1]] if ok.size else None


def _robot_disc(ax: Axes, state: np.ndarray, radius: float, label: str | None = None, **kw: Any) -> None:
    disc = Circle(
        (float(state[0]), float(state[1])),
        radius,
        facecolor=kw.pop("facecolor", ROBOT_COLOR),
        edgecolor=kw.pop("edgecolor", "black"),
        alpha=kw.pop("alpha", 0.8),
        label=label,
        zorder=6,
        **kw,
    )
    disc.set_gid("robot")
    ax.add_patch(disc)
    hx = float(state[0]) + 1.6 * radius * math.cos(float(state[2]))
    hy = float(state[1]) + 1.6 * radius * math.sin(float(state[2]))
    (heading,) = ax.plot([state[0], hx], [state[1], hy], color="black", linewidth=1.5, zorder=7)
    heading.set_gid("robot_heading")


# --------------------------------------------------------------------------- Fig. 4
def plot_trajectories(log: EpisodeLog, ax: Axes | None = None) -> Figure:
    """Fig. 4: the robot's path from start to goal, obstacle paths (dotted) with their final discs, static
    obstacles, the robot disc at the end, and the straight start-goal line for reference (all in m)."""
    log = _check_log(log, "plot_trajectories")
    if ax is None:
        fig = _new_figure((7.0, 7.0))
        ax = fig.add_subplot()
    else:
        fig = _root_figure(ax)
    _world_axes(ax, log)
    _draw_static(ax, log)

    obs = np.asarray(log.obstacle_positions, dtype=float)
    radii = np.asarray(log.obstacle_radii, dtype=float)
    colors = obstacle_colors(obs.shape[1] if obs.ndim == 3 else 0)
    for j in range(len(colors)):
        (line,) = ax.plot(
            obs[:, j, 0],
            obs[:, j, 1],
            linestyle=":",
            linewidth=1.4,
            color=colors[j],
            label="obstacle paths" if j == 0 else None,
            zorder=3,
        )
        line.set_gid("obstacle_path")
        last = _last_valid(obs[:, j])
        if last is not None:
            disc = Circle(
                (float(last[0]), float(last[1])),
                float(radii[j]),
                facecolor=colors[j],
                edgecolor="black",
                alpha=0.55,
                linewidth=0.6,
                zorder=4,
            )
            disc.set_gid("obstacle")
            ax.add_patch(disc)

    states = np.asarray(log.states, dtype=float)
    gx, gy = (float(v) for v in log.goal)
    (straight,) = ax.plot(
        [states[0, 0], gx],
        [states[0, 1], gy],
        color="black",
        alpha=0.35,
        linewidth=1.0,
        linestyle="--",
        label="straight line",
        zorder=2,
    )
    straight.set_gid("straight_line")
    (path,) = ax.plot(states[:, 0], states[:, 1], color=ROBOT_COLOR, linewidth=2.2, label="robot path", zorder=5)
    path.set_gid("robot_path")
    (start,) = ax.plot(
        states[0, 0],
        states[0, 1],
        marker="o",
        markersize=9,
        color=START_COLOR,
        markeredgecolor="black",
        linestyle="none",
        label="start",
        zorder=8,
    )
    start.set_gid("start")
    (goal,) = ax.plot(
        gx,
        gy,
        marker="*",
        markersize=16,
        color=GOAL_COLOR,
        markeredgecolor="black",
        linestyle="none",
        label="goal",
        zorder=8,
    )
    goal.set_gid("goal")
    tol = log.meta.get("goal_tolerance")
    if tol is not None:
        ax.add_patch(Circle((gx, gy), float(tol), fill=False, edgecolor=GOAL_COLOR, linestyle="--", zorder=3))
    _robot_disc(ax, states[-1], float(log.robot_radius), label="robot (final)")

    length = float(np.sum(np.linalg.norm(np.diff(states[:, :2], axis=0), axis=1)))
    ax.set_title(f"Trajectories — outcome: {log.outcome}, L = {length:.2f} m{_title_suffix(log)}")
    ax.legend(loc="upper left", fontsize=8, framealpha=0.85)
    return fig


# --------------------------------------------------------------------------- Fig. 3
def plot_controls(log: EpisodeLog, axes: Sequence[Axes] | None = None) -> Figure:
    """Fig. 3: commanded linear and angular velocity u_k = [v_cmd, w_cmd] (34), held over each step, and
    the robot's actual v, w (state components of (2)/(4)) against time (s). Two axes: v [m/s], w [rad/s].
    Dashed limits are drawn when ``log.meta`` holds ``v_max``/``v_min``/``w_max``."""
    log = _check_log(log, "plot_controls")
    ax_list = _check_axes(axes, 2, "plot_controls")
    if ax_list is None:
        fig = _new_figure((9.0, 6.0))
        ax_list = list(fig.subplots(2, 1, sharex=True))
    else:
        fig = _root_figure(ax_list[0])
    ax_v, ax_w = ax_list
    u = np.asarray(log.controls, dtype=float)
    states = np.asarray(log.states, dtype=float)
    t = np.asarray(log.time, dtype=float)
    fallback = np.asarray([s == "fallback" for s in log.status], dtype=bool)
    for ax, col, state_col, sym, unit in ((ax_v, 0, 3, "v", "m/s"), (ax_w, 1, 4, "ω", "rad/s")):
        tx, ty = _step_series(log, u[:, col])
        (cmd,) = ax.plot(tx, ty, drawstyle="steps-post", color=ROBOT_COLOR, linewidth=1.6, label=f"{sym}_cmd")
        cmd.set_gid("command")
        (act,) = ax.plot(t, states[:, state_col], color=PLAN_COLOR, linewidth=1.2, alpha=0.9, label=f"{sym} (actual)")
        act.set_gid("actual")
        _shade_mask(ax, log, fallback, "fallback", FALLBACK_COLOR)
        ax.set_ylabel(f"{sym} [{unit}]")
        _finish_time_axis(ax, log)
    for key, ax, sign in (("v_max", ax_v, 1.0), ("v_min", ax_v, 1.0), ("w_max", ax_w, 1.0), ("w_max", ax_w, -1.0)):
        if key in log.meta and log.meta[key] is not None:
            ax.axhline(sign * float(log.meta[key]), color="black", linestyle="--", linewidth=0.8, alpha=0.6)
    ax_v.set_title(f"Control commands{_title_suffix(log)}")
    ax_w.set_xlabel("time [s]")
    for ax in ax_list:
        ax.legend(loc="best", fontsize=8)
    return fig


# --------------------------------------------------------------------------- Fig. 5
def plot_distance_risk(log: EpisodeLog, axes: Sequence[Axes] | None = None) -> Figure:
    """Fig. 5: distance to the goal (m), minimum surface clearance to any obstacle (m; below 0 is a
    collision) and the aggregate predictive risk C^risk (27) of each decision with its mean C_bar
    (Table 1), against time (s). Decisions that fell back to braking are shaded. Three axes."""
    log = _check_log(log, "plot_distance_risk")
    ax_list = _check_axes(axes, 3, "plot_distance_risk")
    if ax_list is None:
        fig = _new_figure((9.0, 8.0))
        ax_list = list(fig.subplots(3, 1, sharex=True))
    else:
        fig = _root_figure(ax_list[0])
    ax_d, ax_c, ax_r = ax_list
    t = np.asarray(log.time, dtype=float)
    states = np.asarray(log.states, dtype=float)
    fallback = np.asarray([s == "fallback" for s in log.status], dtype=bool)

    dist = np.hypot(states[:, 0] - float(log.goal[0]), states[:, 1] - float(log.goal[1]))
    (ld,) = ax_d.plot(t, dist, color=ROBOT_COLOR, linewidth=1.8, label="distance to goal")
    ld.set_gid("goal_distance")
    tol = log.meta.get("goal_tolerance")
    if tol is not None:
        ax_d.axhline(float(tol), color=GOAL_COLOR, linestyle="--", linewidth=0.9, label="goal tolerance")
    ax_d.set_ylabel("distance to goal [m]")

    clearance = np.asarray(log.clearance, dtype=float).copy()
    clearance[~np.isfinite(clearance)] = np.nan
    (lc,) = ax_c.plot(t, clearance, color=PLAN_COLOR, linewidth=1.6, label="min. clearance")
    lc.set_gid("clearance")
    ax_c.axhline(0.0, color=GOAL_COLOR, linewidth=1.0, linestyle="-", alpha=0.7, label="contact (0 m)")
    if np.any(np.isfinite(clearance)):
        kmin = int(np.nanargmin(clearance))
        ax_c.plot(
            t[kmin],
            clearance[kmin],
            marker="v",
            color=GOAL_COLOR,
            linestyle="none",
            label=f"d_min = {clearance[kmin]:.3f} m",
        )
    else:
        ax_c.text(0.5, 0.5, "no obstacle in range", transform=ax_c.transAxes, ha="center", va="center")
    ax_c.set_ylabel("clearance [m]")

    risk = np.asarray(log.risk, dtype=float)
    tr, rr = _step_series(log, risk)
    (lr,) = ax_r.plot(tr, rr, drawstyle="steps-post", color=GOAL_COLOR, linewidth=1.4, label="C^risk (27)")
    lr.set_gid("risk")
    finite = risk[np.isfinite(risk)]
    if finite.size:
        ax_r.axhline(
            float(finite.mean()), color="black", linestyle="--", linewidth=0.9, label=f"C_bar = {finite.mean():.3f}"
        )
    ax_r.set_ylabel("predictive risk [-]")
    ax_r.set_xlabel("time [s]")

    for i, ax in enumerate(ax_list):
        _shade_mask(ax, log, fallback, "fallback" if i == 0 else None, FALLBACK_COLOR)
        _finish_time_axis(ax, log)
        ax.legend(loc="best", fontsize=8)
    ax_d.set_title(f"Distance and risk metrics{_title_suffix(log)}")
    return fig


# --------------------------------------------------------------------------- Fig. 2 / Fig. 5 (second)
def _set_positive_scale(ax: Axes, values: np.ndarray) -> None:
    """Log scale when every finite value is > 0, symmetric-log when some are <= 0, linear if none."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return
    if np.all(v > 0):
        ax.set_yscale("log")
    elif np.any(v > 0):
        pos = v[v > 0]
        ax.set_yscale("symlog", linthresh=float(max(np.min(pos), 1e-6)))


def plot_cost(log: EpisodeLog, axes: Sequence[Axes] | None = None) -> Figure:
    """Fig. 2 / Fig. 5 (second): the optimisation cost J_k (26) of each decision's plan -- total (sum of
    the terms) and each term of ``log.cost_terms`` -- against time (s), log-scale where positive, and the
    share of each term in the total (stacked, %). Three axes."""
    log = _check_log(log, "plot_cost")
    ax_list = _check_axes(axes, 3, "plot_cost")
    if ax_list is None:
        fig = _new_figure((9.0, 9.0))
        ax_list = list(fig.subplots(3, 1, sharex=True, height_ratios=[1.0, 1.2, 0.9]))
    else:
        fig = _root_figure(ax_list[0])
    ax_t, ax_i, ax_s = ax_list
    k = log.steps
    t = _decision_time(log)
    names = list(log.cost_terms)
    terms = np.zeros((len(names), k))
    for i, name in enumerate(names):
        arr = np.asarray(log.cost_terms[name], dtype=float).reshape(-1)
        if arr.shape != (k,):
            raise ValueError(f"EpisodeLog.cost_terms[{name!r}] must have shape ({k},), got {arr.shape}")
        terms[i] = arr
    fallback = np.asarray([s == "fallback" for s in log.status], dtype=bool)
    if names:
        all_nan = np.all(np.isnan(terms), axis=0)
        total = np.where(all_nan, np.nan, np.nansum(terms, axis=0))
        (lt,) = ax_t.plot(t, total, color="black", linewidth=1.6, label="total cost J_k")
        lt.set_gid("total_cost")
        _set_positive_scale(ax_t, total)
        colors = obstacle_colors(len(names))
        for i, name in enumerate(names):
            (li,) = ax_i.plot(t, terms[i], color=colors[i], linewidth=1.3, label=name)
            li.set_gid("cost_term")
        _set_positive_scale(ax_i, terms)
        share = np.clip(np.nan_to_num(terms, nan=0.0), 0.0, None)
        denom = share.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            share = np.where(denom > 0, 100.0 * share / np.where(denom > 0, denom, 1.0), 0.0)
        ax_s.stackplot(t, share, colors=colors, labels=names, alpha=0.8)
        ax_s.set_ylim(0.0, 100.0)
    else:
        for ax in ax_list:
            ax.text(0.5, 0.5, "no cost terms recorded", transform=ax.transAxes, ha="center", va="center")
    ax_t.set_ylabel("total cost [-]")
    ax_i.set_ylabel("term cost [-]")
    ax_s.set_ylabel("share of total [%]")
    ax_s.set_xlabel("time [s]")
    for i, ax in enumerate(ax_list):
        _shade_mask(ax, log, fallback, "fallback" if i == 0 else None, FALLBACK_COLOR)
        _finish_time_axis(ax, log)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize=8, ncol=2 if i > 0 else 1)
    ax_t.set_title(f"Optimisation cost{_title_suffix(log)}")
    return fig


# --------------------------------------------------------------------------- Fig. 1
def select_snapshots(log: EpisodeLog, steps: Sequence[int] | None = None, max_panels: int = 3) -> list[RiskSnapshot]:
    """Snapshots to show: those nearest to ``steps`` if given, else up to ``max_panels`` evenly spaced
    (first, middle, last) in step order."""
    snaps = sorted(log.snapshots, key=lambda s: s.step)
    if not snaps:
        return []
    if steps is not None:
        snap_steps = np.array([s.step for s in snaps])
        chosen = [snaps[int(np.argmin(np.abs(snap_steps - int(k))))] for k in steps]
        unique: list[RiskSnapshot] = []
        for s in chosen:
            if all(s is not u for u in unique):
                unique.append(s)
        return unique
    if len(snaps) <= max_panels:
        return snaps
    idx = np.unique(np.round(np.linspace(0, len(snaps) - 1, max_panels)).astype(int))
    return [snaps[i] for i in idx]


def _draw_snapshot_panel(ax: Axes, log: EpisodeLog, snap: RiskSnapshot, vmax: float) -> AxesImage:
    k = int(np.clip(snap.step, 0, log.steps))
    risk = np.asarray(snap.risk, dtype=float)
    img = ax.imshow(
        risk,
        extent=_extent(snap),
        origin="lower",
        cmap=RISK_CMAP,
        vmin=0.0,
        vmax=vmax,
        interpolation="nearest",
        zorder=0,
        alpha=0.9,
    )
    _world_axes(ax, log)
    _draw_static(ax, log, label=None)
    states = np.asarray(log.states, dtype=float)
    (trail,) = ax.plot(states[: k + 1, 0], states[: k + 1, 1], color=ROBOT_COLOR, linewidth=1.8, label="robot path")
    trail.set_gid("robot_path")
    gx, gy = (float(v) for v in log.goal)
    ax.plot(
        gx,
        gy,
        marker="*",
        markersize=13,
        color=GOAL_COLOR,
        markeredgecolor="black",
        linestyle="none",
        label="goal",
        zorder=8,
    )

    obs = np.asarray(log.obstacle_positions, dtype=float)
    radii = np.asarray(log.obstacle_radii, dtype=float)
    n_obs = obs.shape[1] if obs.ndim == 3 else 0
    colors = obstacle_colors(n_obs)
    for j in range(n_obs):
        p = obs[k, j]
        if np.all(np.isfinite(p)):
            ax.add_patch(
                Circle(
                    (float(p[0]), float(p[1])),
                    float(radii[j]),
                    facecolor=colors[j],
                    edgecolor="black",
                    linewidth=0.6,
                    alpha=0.8,
                    zorder=4,
                )
            )
            (ot,) = ax.plot(obs[: k + 1, j, 0], obs[: k + 1, j, 1], linestyle=":", color=colors[j], linewidth=1.0)
            ot.set_gid("obstacle_path")

    if k < log.steps:
        mean = np.asarray(log.pred_mean, dtype=float)[k]  # (J, N_p, 2)
        cov = np.asarray(log.pred_cov, dtype=float)[k]
        if mean.size:
            ell = covariance_ellipses(mean, cov).reshape(-1, 36, 2)
            ok = np.all(np.isfinite(ell), axis=(1, 2))
            if np.any(ok):
                coll = PolyCollection(
                    list(ell[ok]),
                    facecolor=PREDICTION_COLOR,
                    edgecolor=PREDICTION_COLOR,
                    alpha=0.12,
                    linewidth=0.6,
                    zorder=5,
                )
                coll.set_gid("prediction_ellipses")
                ax.add_collection(coll)
            flat = mean.reshape(-1, 2)
            (pm,) = ax.plot(
                flat[:, 0],
                flat[:, 1],
                linestyle="none",
                marker=".",
                markersize=3.5,
                color=PREDICTION_COLOR,
                label="predicted means (95 % ellipses)",
                zorder=6,
            )
            pm.set_gid("predicted_means")
        plan = np.asarray(log.planned_states, dtype=float)[k]
        (pl,) = ax.plot(
            plan[:, 0],
            plan[:, 1],
            color=PLAN_COLOR,
            linewidth=2.0,
            marker="o",
            markersize=2.5,
            label="MPC plan",
            zorder=7,
        )
        pl.set_gid("plan")
    _robot_disc(ax, states[k], float(log.robot_radius), label="robot")
    t = float(np.asarray(log.time)[k])
    ax.set_title(f"step k = {k}  (t = {t:.2f} s)")
    return img


def plot_risk_snapshots(
    log: EpisodeLog, steps: Sequence[int] | None = None, max_panels: int = 3, axes: Sequence[Axes] | None = None
) -> Figure:
    """Fig. 1: up to ``max_panels`` risk-map snapshots R_k(c) (16) with the robot path so far, the robot,
    the obstacles at that step, the predicted means mu (14)/(20) with 95 % covariance ellipses and the
    MPC plan of that step. One axes per panel plus one shared colour bar; all panels share the colour
    scale [0, max risk]. Without snapshots a single axes says so."""
    log = _check_log(log, "plot_risk_snapshots")
    if max_panels < 1:
        raise ValueError(f"max_panels must be >= 1, got {max_panels!r}")
    snaps = select_snapshots(log, steps, max_panels)
    n = max(len(snaps), 1)
    ax_list = _check_axes(axes, n, "plot_risk_snapshots")
    if ax_list is None:
        fig = _new_figure((5.2 * n + 1.0, 5.6))
        ax_list = list(np.atleast_1d(fig.subplots(1, n)))
    else:
        fig = _root_figure(ax_list[0])
    if not snaps:
        _world_axes(ax_list[0], log)
        ax_list[0].text(
            0.5, 0.5, "no risk snapshots recorded", transform=ax_list[0].transAxes, ha="center", va="center"
        )
        ax_list[0].set_title("Risk map")
        return fig
    vmax = 0.0
    for s in snaps:
        r = np.asarray(s.risk, dtype=float)
        if np.any(np.isfinite(r)):
            vmax = max(vmax, float(np.nanmax(r)))
    vmax = vmax if vmax > 0 else 1.0
    images = [_draw_snapshot_panel(ax, log, snap, vmax) for ax, snap in zip(ax_list, snaps, strict=True)]
    handles, labels = ax_list[0].get_legend_handles_labels()
    extra = [Line2D([], [], linestyle=":", color="black", label="obstacle paths")]
    ax_list[0].legend(handles=handles + extra, loc="upper left", fontsize=7, framealpha=0.85)
    fig.colorbar(images[-1], ax=ax_list, shrink=0.85, label="risk R_k(c) [-]")
    fig.suptitle(f"Risk-aware planning snapshots{_title_suffix(log)}")
    return fig


# --------------------------------------------------------------------------- all figures
def save_all_figures(log: EpisodeLog, out_dir: str | Path, dpi: int = 120) -> list[Path]:
    """Render every figure to ``out_dir/<name>.png`` (names in :data:`FIGURE_NAMES`; ``risk_snapshots``
    only when the log has snapshots) and return the written paths."""
    log = _check_log(log, "save_all_figures")
    if dpi <= 0:
        raise ValueError(f"dpi must be > 0, got {dpi!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    makers: list[tuple[str, Any]] = [
        ("trajectories", plot_trajectories),
        ("controls", plot_controls),
        ("distance_risk", plot_distance_risk),
        ("cost", plot_cost),
    ]
    if log.snapshots:
        makers.append(("risk_snapshots", plot_risk_snapshots))
    written: list[Path] = []
    for name, make in makers:
        fig = make(log)
        path = out / f"{name}.png"
        fig.savefig(path, dpi=dpi)
        written.append(path)
    return written
