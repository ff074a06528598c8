"""Small builders shared by the tests (imported as ``from tests.helpers import ...``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from riskmpc.config import PlannerConfig, merge_tables, planner_config
from riskmpc.planning.problem import ProblemData
from riskmpc.types import OccupancyGrid


def paper_planner_config(data: dict[str, Any] | None = None, **kwargs: Any) -> PlannerConfig:
    """``planner_config`` over the paper scenario's planner (IPOPT, N_p = 12, the untruncated risk (23)) instead
    of the library's defaults: the settings the tests of the paper's NLP and its solvers are written for."""
    from riskmpc.scenario import load_config

    base = load_config("paper").planner.model_dump(mode="python")
    return planner_config(merge_tables(base, dict(data or {})), **kwargs)


def problem(
    cfg: PlannerConfig | None = None,
    *,
    obstacles: int = 2,
    static: int = 2,
    seed: int = 0,
    occupancy: bool = True,
) -> tuple[PlannerConfig, ProblemData]:
    """A random but reproducible MPC problem near the origin of a 10 x 10 m grid."""
    cfg = cfg or paper_planner_config()
    rng = np.random.default_rng(seed)
    n = cfg.prediction_horizon
    start = rng.uniform(2, 3, 2)
    vel = rng.uniform(-0.5, 0.5, (obstacles, 1, 2))
    steps = np.arange(1, n + 1)[None, :, None] * cfg.dt
    mean = rng.uniform(3.5, 6.0, (obstacles, 1, 2)) + vel * steps
    a = rng.uniform(0.01, 0.1, (obstacles, n))
    d = rng.uniform(0.01, 0.1, (obstacles, n))
    b = rng.uniform(-0.5, 0.5, (obstacles, n)) * np.sqrt(a * d)
    cov = np.stack([np.stack([a, b], -1), np.stack([b, d], -1)], -2)
    grid = None
    if occupancy:
        probs = rng.uniform(0.1, 0.9, (50, 50))
        grid = OccupancyGrid(probabilities=probs, origin=(0.0, 0.0), resolution=0.2)
    data = ProblemData(
        x0=np.array([start[0], start[1], 0.3, 0.4, 0.1]),
        u_prev=np.array([0.5, 0.0]),
        goal=np.array([8.0, 8.0]),
        psi_ref=np.pi / 4,
        obs_mean=mean,
        obs_cov=cov,
        obs_radius=rng.uniform(0.2, 0.4, obstacles),
        static_xy=rng.uniform(3.0, 5.0, (static, 2)),
        static_radius=np.full(static, 0.14),
        occupancy=grid,
    )
    return cfg, data



TINY_SUITE = """
name = "{name}"
description = "a user suite: the paper generator, few movers, short episodes"
generator = "paper"
steps = {steps}
[params]
movers = [{movers[0]}, {movers[1]}]
static = [{static[0]}, {static[1]}]
# behaviour, not speed: no wall-time budget and no mid-run switch to compiled code, so runs are reproducible
[scenario.planner.solver]
max_solve_ms = 60000
codegen = false
"""


def write_tiny_suite(folder: Path, *, name: str = "tiny", steps: int = 3, movers: tuple[int, int] = (2, 3),
                     static: tuple[int, int] = (1, 1)) -> Path:
    """A small user suite file ``folder/NAME.toml`` (the paper generator, results independent of the load)."""
    path = Path(folder) / f"{name}.toml"
    path.write_text(TINY_SUITE.format(name=name, steps=steps, movers=movers, static=static))
    return path
