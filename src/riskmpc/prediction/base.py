"""The predictor interface: every obstacle-motion model implements ``Predictor``."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

from riskmpc.types import FloatArray, Prediction, Track

__all__ = ["Predictor", "group_by_stamps"]


def group_by_stamps(stamps: Sequence[FloatArray]) -> list[list[int]]:
    """Indices into ``stamps`` grouped by identical time-stamp arrays, groups and members in first-seen order:
    tracks observed together (one sensor) share filter gains and interpolation weights."""
    groups: dict[bytes, list[int]] = {}
    for i, times in enumerate(stamps):
        groups.setdefault(times.tobytes(), []).append(i)
    return list(groups.values())


@runtime_checkable
class Predictor(Protocol):
    """Maps obstacle tracks to Gaussian predictions of their future positions, eq. (10)-(14), (32).

    ``predict(tracks, horizon, dt, now=t)`` returns a ``Prediction`` whose row j belongs to
    ``tracks[j]``: mean[j, i] and cov[j, i] describe the position at time ``now + (i + 1) * dt``
    (i = 0 .. horizon-1). ``now`` defaults, per track, to the track's last time stamp; a track whose
    last stamp is older than ``now`` is extrapolated over the gap. Every covariance is symmetric
    positive definite. An empty list of tracks gives an empty prediction. Implementations must not
    raise on short tracks (one point is legal) and report in ``Prediction.sources`` which model
    produced each row."""

    name: str

    def predict(
        self, tracks: Sequence[Track], horizon: int, dt: float, now: float | None = None
    ) -> Prediction: ...
