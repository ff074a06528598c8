"""Figures and animations of episode logs (reads :class:`riskmpc.log.EpisodeLog` only).

Import-light: matplotlib is imported only when one of the names below is first used, and the global
matplotlib backend is never changed here (the CLI selects Agg).
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "animate",
    "covariance_ellipses",
    "plot_controls",
    "plot_cost",
    "plot_distance_risk",
    "plot_risk_snapshots",
    "plot_trajectories",
    "save_all_figures",
]

_WHERE = {name: "riskmpc.viz.figures" for name in __all__ if name != "animate"} | {"animate": "riskmpc.viz.animation"}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'riskmpc.viz' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
