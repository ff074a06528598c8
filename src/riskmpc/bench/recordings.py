"""Training recordings from the benchmark's crowds: the simulated people of a crowd suite's episodes, for a
predictor trained on the worlds the robot meets (``riskmpc train --crowd``)."""

from __future__ import annotations

import math

import numpy as np

from riskmpc import checks
from riskmpc.bench.suites import SuiteSpec, make_episode
from riskmpc.data.ethucy import Recording, Segment
from riskmpc.world.source import step_positions

__all__ = ["CROWD_SEED", "crowd_recordings"]


CROWD_SEED = 5000  # the first episode seed of ``crowd_recordings``: apart from the benchmark's 0-199 and tuning 1000+


def crowd_recordings(spec: SuiteSpec, episodes: int, *, duration: float = 60.0, position_noise: float = 0.03,
                     rng: np.random.Generator, first_seed: int = CROWD_SEED) -> list[Recording]:
    """``episodes`` recordings of the simulated people of a crowd suite (generator crossing, orca or mixed, the
    robot invisible to them), episode seeds ``first_seed``, ``first_seed`` + 1, ...: the episode's obstacle
    source run for ``duration`` s at its dt, with N(0, ``position_noise``^2) on every position, one segment per
    person (``riskmpc.data.ethucy.Recording``, source "sim"), for training a predictor on the crowds the robot
    meets (a person absent for a while gives one segment per stretch present). People who react to the robot
    have no future without one, so visible crowds are refused."""
    if not isinstance(spec, SuiteSpec):
        raise ValueError(f"spec must be a SuiteSpec (see load_suite), got {type(spec).__name__}")
    if spec.generator not in ("crossing", "orca", "mixed"):
        raise ValueError(f"crowd recordings need a crowd suite (generator crossing, orca or mixed); suite "
                         f"{spec.name!r} has generator {spec.generator!r}")
    for name, value, low in (("episodes", episodes, 0), ("first_seed", first_seed, 0)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    if not (math.isfinite(position_noise) and position_noise >= 0):
        raise ValueError(f"position_noise must be a number of metres >= 0, got {position_noise!r}")
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
    checks.check_rng(rng)
    out: list[Recording] = []
    for seed in range(int(first_seed), int(first_seed) + int(episodes)):
        source = make_episode(spec, seed).obstacles
        if source is None or getattr(source, "robot_visible", False):
            raise ValueError(f"crowd recordings need people who do not react to the robot; suite {spec.name!r} "
                             f"makes them see it (visible = true)")
        source.reset(np.random.default_rng(seed))
        pos = step_positions(source, max(1, math.ceil(duration / source.dt - 1e-9)))
        if position_noise > 0:
            pos = pos + rng.normal(0.0, position_noise, size=pos.shape)
        times = source.dt * np.arange(pos.shape[0])
        segs = []
        for j in range(pos.shape[1]):  # one segment per stretch a person is present (NaN: absent)
            seen = np.concatenate([[False], np.all(np.isfinite(pos[:, j]), axis=1), [False]])
            edges = np.flatnonzero(np.diff(seen.astype(np.int8)))
            for a, b in zip(edges[0::2], edges[1::2], strict=True):
                if b - a >= 2:
                    segs.append(Segment(j, times[a:b], pos[a:b, j]))
        out.append(Recording(name=f"{spec.name}-{seed}", dt=float(source.dt), segments=tuple(segs), source="sim"))
    return out
