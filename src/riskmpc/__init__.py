"""riskmpc: risk-aware MPC navigation among moving obstacles with learned, uncertainty-aware prediction.

The planner API a robot integrator uses::

    from riskmpc import load_config, Planner, Observation, RobotState, Track
    cfg = load_config("paper")
    planner = Planner(cfg.planner)
    result = planner.plan(Observation(time=t, robot=RobotState(...), goal=(gx, gy), tracks=[...]))

This import pulls in neither the simulator nor matplotlib.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from riskmpc.config import ConfigError, PlannerConfig, load_config
from riskmpc.types import (
    Control,
    Observation,
    OccupancyGrid,
    PlanResult,
    PlanStatus,
    Prediction,
    RangeScan,
    RobotState,
    Track,
)

if TYPE_CHECKING:
    from riskmpc.planning.planner import Planner, PlanningError

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "Control",
    "Observation",
    "OccupancyGrid",
    "PlanResult",
    "PlanStatus",
    "Planner",
    "PlannerConfig",
    "PlanningError",
    "Prediction",
    "RangeScan",
    "RobotState",
    "Track",
    "load_config",
]


def __getattr__(name: str) -> Any:  # the planner (CasADi) is imported on first use
    if name in ("Planner", "PlanningError"):
        from riskmpc.planning import planner

        return getattr(planner, name)
    raise AttributeError(f"module 'riskmpc' has no attribute {name!r}")
