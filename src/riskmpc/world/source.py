"""What every source of moving obstacles shares (``MovingObstacles``, the social-force and ORCA crowds, the
replayed recordings): the world reads ``positions`` (J, 2) with NaN rows for absent obstacles,
``velocities``, ``radii`` and ``num_obstacles``, and calls ``reset(rng)`` and ``step()``."""

from __future__ import annotations

from typing import Any

import numpy as np

from riskmpc.types import FloatArray

__all__ = ["ObstacleSource", "PointObstacles", "step_positions"]


def step_positions(source: Any, steps: int) -> FloatArray:
    """The positions of ``source`` (anything with ``positions`` (J, 2) and ``step()``) now and after each of
    ``steps`` steps, (steps + 1, J, 2) in m: row 0 is its current state, row k after k steps."""
    out = np.empty((int(steps) + 1, *np.shape(source.positions)))
    out[0] = source.positions
    for k in range(1, int(steps) + 1):
        source.step()
        out[k] = source.positions
    return out


class ObstacleSource:
    """The clock of an obstacle source: the step ``dt`` (s) and the number ``k`` of steps since the last reset.

    A subclass sets ``_dt``, ``_k`` and ``_radii`` ((J,) radii, m), defines ``num_obstacles``, ``positions``,
    ``velocities``, ``reset(rng)`` and ``step()``."""

    _dt: float
    _k: int
    _radii: FloatArray

    @property
    def num_obstacles(self) -> int:
        raise NotImplementedError

    def __len__(self) -> int:
        return self.num_obstacles

    @property
    def dt(self) -> float:
        return self._dt

    @property
    def time(self) -> float:
        """Simulated time t = k * dt (s) since the last reset."""
        return self._k * self._dt

    @property
    def radii(self) -> FloatArray:
        """(J,) obstacle radii r_o (m). A copy."""
        return self._radii.copy()


class PointObstacles(ObstacleSource):
    """An obstacle source that keeps its current positions ``_pos`` and velocities ``_vel`` ((J, 2) each)."""

    _pos: FloatArray
    _vel: FloatArray

    @property
    def positions(self) -> FloatArray:
        """(J, 2) current positions (m). A copy."""
        return self._pos.copy()

    @property
    def velocities(self) -> FloatArray:
        """(J, 2) current velocities (m/s). A copy."""
        return self._vel.copy()
