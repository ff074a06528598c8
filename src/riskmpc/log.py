"""The episode log: everything one closed-loop run recorded, as NumPy arrays.

The simulator writes it; metrics, figures, animations and the benchmark only read it. Step k runs from
time[k] to time[k+1]; arrays over states have K+1 rows, arrays over decisions have K rows.
Obstacle arrays are indexed by obstacle j (the track id in simulation); a row is NaN while an
obstacle is absent (replayed pedestrians enter and leave).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from riskmpc.types import FloatArray

__all__ = ["EpisodeLog", "RiskSnapshot"]


@dataclass
class RiskSnapshot:
    """Occupancy and risk map (16) at one step, for figures: grids are indexed [iy, ix]."""

    step: int
    occupancy: FloatArray  # p_k(c)
    risk: FloatArray  # R_k(c)
    extent: tuple[float, float, float, float]  # xmin, xmax, ymin, ymax of the grid


@dataclass
class EpisodeLog:
    dt: float
    robot_radius: float
    goal: tuple[float, float]
    time: FloatArray  # (K+1,)
    states: FloatArray  # (K+1, 5) true robot states [X, Y, psi, v, w]
    psi_ref: FloatArray  # (K+1,) reference heading used for the error (7)
    controls: FloatArray  # (K, 2) applied commands [v_cmd, w_cmd], eq. (34)
    obstacle_positions: FloatArray  # (K+1, J, 2) true positions, NaN when absent
    obstacle_radii: FloatArray  # (J,)
    pred_mean: FloatArray  # (K, J, N_p, 2) predicted means used at step k, NaN when not predicted
    pred_cov: FloatArray  # (K, J, N_p, 2, 2)
    planned_states: FloatArray  # (K, N_p+1, 5) the plan's predicted robot trajectory
    risk: FloatArray  # (K,) aggregate risk C^risk (27) at the first predicted step of the plan
    cost_terms: dict[str, FloatArray]  # name -> (K,) per-term cost of the plan, (26)
    solve_ms: FloatArray  # (K,)
    predict_ms: FloatArray  # (K,)
    map_ms: FloatArray  # (K,)
    total_ms: FloatArray  # (K,) whole planning step
    status: list[str]  # (K,) PlanStatus values
    clearance: FloatArray  # (K+1,) minimum surface distance robot-to-any-obstacle (moving or static), m
    static_obstacles: list[dict[str, Any]] = field(default_factory=list)  # shapes as in the world config
    world_size: tuple[float, float] = (20.0, 20.0)
    outcome: str = "timeout"  # "reached" | "collision" | "timeout"
    snapshots: list[RiskSnapshot] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)  # scenario, seed, solver, predictor, ...

    @property
    def steps(self) -> int:
        return int(self.controls.shape[0])

    @property
    def errors(self) -> FloatArray:
        """Reduced error (7) at every state: [X - X_ref, Y - Y_ref, wrap(psi - psi_ref)], shape (K+1, 3)."""
        from riskmpc.types import wrap_angle

        e = np.empty((self.states.shape[0], 3))
        e[:, 0] = self.states[:, 0] - self.goal[0]
        e[:, 1] = self.states[:, 1] - self.goal[1]
        e[:, 2] = wrap_angle(self.states[:, 2] - self.psi_ref)
        return e

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | Path) -> None:
        """Write the log as one ``.npz`` (arrays) with a JSON header; ``EpisodeLog.load`` reads it back."""
        arrays: dict[str, Any] = {}
        header: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                arrays[f.name] = value
            elif f.name == "cost_terms":
                for k, v in value.items():
                    arrays[f"cost_terms/{k}"] = v
                header["cost_term_names"] = list(value)
            elif f.name == "snapshots":
                header["snapshots"] = [{"step": s.step, "extent": list(s.extent)} for s in value]
                for i, s in enumerate(value):
                    arrays[f"snapshot/{i}/occupancy"] = s.occupancy
                    arrays[f"snapshot/{i}/risk"] = s.risk
            else:
                header[f.name] = value
        arrays["header"] = np.array(json.dumps(header, default=_jsonable))
        np.savez_compressed(Path(path), **arrays)

    @classmethod
    def load(cls, path: str | Path) -> EpisodeLog:
        try:
            data = np.load(Path(path), allow_pickle=False)
            header = json.loads(str(data["header"]))
        except (OSError, ValueError, KeyError) as exc:
            raise ValueError(f"{path}: not a riskmpc episode log ({exc})") from None
        kwargs: dict[str, Any] = {}
        for f in fields(cls):
            if f.name == "cost_terms":
                kwargs[f.name] = {k: data[f"cost_terms/{k}"] for k in header["cost_term_names"]}
            elif f.name == "snapshots":
                kwargs[f.name] = [
                    RiskSnapshot(
                        step=int(s["step"]),
                        occupancy=data[f"snapshot/{i}/occupancy"],
                        risk=data[f"snapshot/{i}/risk"],
                        extent=tuple(s["extent"]),
                    )
                    for i, s in enumerate(header["snapshots"])
                ]
            elif f.name in data:
                kwargs[f.name] = data[f.name]
            elif f.name in header:
                v = header[f.name]
                kwargs[f.name] = tuple(v) if f.name in ("goal", "world_size") else v
        return cls(**kwargs)


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
