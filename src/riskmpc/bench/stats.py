"""Statistics of a benchmark: rates with Wilson intervals, means with bootstrap intervals, paired differences.

* Rates (success = goal reached without collision, collision, timeout = neither) get the Wilson score interval
  (Wilson 1927): with p = k/n and z the (1 + c)/2 normal quantile (z = 1.959964 for c = 0.95),
  centre = (p + z^2 / 2n) / (1 + z^2 / n), half-width = z / (1 + z^2 / n) * sqrt(p (1 - p) / n + z^2 / 4n^2).
* Means get a percentile bootstrap interval: B resamples (with replacement) of the n values, the
  (1 - c)/2 and (1 + c)/2 quantiles of the B resampled means; the generator is seeded, so intervals are
  reproducible.
* Paired differences between two planners use the seeds both ran (the same episodes): the mean of the
  per-seed differences a - b with a bootstrap interval over seeds (rates: differences of 0/1 outcomes).

Which episodes enter a metric: time to goal, path length L, J_ISE, J_IAE, J_u and J_du are averaged over the
*successful* episodes only (an episode cut short by a collision has a shorter path and smaller integrals,
which is not better); d_min, C_bar and the per-episode solve-time percentiles (p50, p99 of the solve times
of one episode, in ms) over all episodes.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from riskmpc.bench.store import EpisodeRecord

__all__ = [
    "METRICS",
    "SUCCESS_ONLY",
    "MeanInterval",
    "bootstrap_mean",
    "classify",
    "episode_values",
    "paired_difference",
    "summarize",
    "wilson_interval",
]

Z95 = 1.959963984540054
METRICS: tuple[str, ...] = (
    "time_to_goal", "L", "J_ISE", "J_IAE", "J_u", "J_du", "d_min", "C_bar", "solve_p50_ms", "solve_p99_ms",
)
SUCCESS_ONLY = frozenset({"time_to_goal", "L", "J_ISE", "J_IAE", "J_u", "J_du"})
RATES = ("success", "collision", "timeout")


def _z(confidence: float) -> float:
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    if math.isclose(confidence, 0.95):
        return Z95
    from scipy.stats import norm

    return float(norm.ppf(0.5 + confidence / 2.0))


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval (lo, hi) for a proportion of ``successes`` out of ``n``; (nan, nan) for n = 0."""
    for name, v in (("successes", successes), ("n", n)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
            raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
    if successes > n:
        raise ValueError(f"successes ({successes}) must not exceed n ({n})")
    if n == 0:
        return (math.nan, math.nan)
    z = _z(confidence)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    lo = 0.0 if successes == 0 else max(0.0, centre - half)  # exact at the ends: centre -+ half = 0 or 1
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)


@dataclass(frozen=True)
class MeanInterval:
    """A mean with its bootstrap interval over ``n`` values (nan when n = 0)."""

    mean: float
    lo: float
    hi: float
    n: int

    def to_dict(self) -> dict[str, Any]:
        f = _finite_or_none
        return {"mean": f(self.mean), "ci": [f(self.lo), f(self.hi)], "n": int(self.n)}


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _clean(values: Iterable[Any]) -> np.ndarray:
    arr = np.array([np.nan if v is None else float(v) for v in values], dtype=float)
    return arr[np.isfinite(arr)]


def bootstrap_mean(values: Iterable[Any], *, seed: int = 0, resamples: int = 2000,
                   confidence: float = 0.95) -> MeanInterval:
    """Mean of the finite ``values`` (None/NaN/inf are left out) with a percentile bootstrap interval."""
    if isinstance(resamples, bool) or not isinstance(resamples, int) or resamples < 1:
        raise ValueError(f"resamples must be a positive integer, got {resamples!r}")
    _z(confidence)
    x = _clean(values)
    n = int(x.size)
    if n == 0:
        return MeanInterval(math.nan, math.nan, math.nan, 0)
    mean = float(x.mean())
    if n == 1 or np.all(x == x[0]):
        return MeanInterval(mean, mean, mean, n)
    rng = np.random.default_rng(seed)
    means = np.empty(resamples)
    chunk = max(1, 2_000_000 // n)
    for s in range(0, resamples, chunk):
        m = min(chunk, resamples - s)
        means[s : s + m] = x[rng.integers(0, n, size=(m, n))].mean(axis=1)
    a = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(means, [a, 1.0 - a])
    return MeanInterval(mean, float(lo), float(hi), n)


def paired_difference(a: Mapping[int, Any], b: Mapping[int, Any], *, seed: int = 0, resamples: int = 2000,
                      confidence: float = 0.95) -> MeanInterval:
    """Mean over the common seeds (with finite values in both) of a[seed] - b[seed], bootstrap interval."""
    common = sorted(set(a) & set(b))
    diffs = []
    for s in common:
        va, vb = a[s], b[s]
        if va is None or vb is None:
            continue
        fa, fb = float(va), float(vb)
        if math.isfinite(fa) and math.isfinite(fb):
            diffs.append(fa - fb)
    return bootstrap_mean(diffs, seed=seed, resamples=resamples, confidence=confidence)


# --------------------------------------------------------------------------- per-episode values
def classify(record: EpisodeRecord) -> str:
    """"success" (reached, no collision), "collision" or "timeout"."""
    m = record.metrics
    if record.outcome == "collision" or m.get("collision"):
        return "collision"
    if record.outcome == "reached":
        return "success"
    return "timeout"


def episode_values(record: EpisodeRecord) -> dict[str, float | None]:
    """The metrics of ``METRICS`` of one episode (None where undefined: e.g. time to goal of a failure, or
    a success-only metric of a failed episode)."""
    m = record.metrics
    ok = classify(record) == "success"
    solve = m.get("solve_time_ms") or {}
    raw = {
        "time_to_goal": m.get("time_to_goal"),
        "L": m.get("L"),
        "J_ISE": m.get("J_ISE"),
        "J_IAE": m.get("J_IAE"),
        "J_u": m.get("J_u"),
        "J_du": m.get("J_du"),  # absent from results stored before it existed: None
        "d_min": m.get("d_min"),
        "C_bar": m.get("C_bar"),
        "solve_p50_ms": solve.get("p50"),
        "solve_p99_ms": solve.get("p99"),
    }
    out: dict[str, float | None] = {}
    for k, v in raw.items():
        if v is None or (k in SUCCESS_ONLY and not ok):
            out[k] = None
        else:
            f = float(v)
            out[k] = f if math.isfinite(f) else None
    return out


# --------------------------------------------------------------------------- summary
def _rates(records: Sequence[EpisodeRecord], confidence: float) -> dict[str, Any]:
    n = len(records)
    kinds = [classify(r) for r in records]
    out: dict[str, Any] = {"episodes": n}
    for rate in RATES:
        k = kinds.count(rate)
        lo, hi = wilson_interval(k, n, confidence)
        out[f"{rate}_rate"] = (k / n) if n else None
        out[f"{rate}_rate_ci"] = [_finite_or_none(lo), _finite_or_none(hi)]
        out[f"{rate}es" if rate == "success" else f"{rate}s"] = k
    return out


def summarize(
    records: Sequence[EpisodeRecord],
    planners: Sequence[str] | None = None,
    *,
    suite: str | None = None,
    seed: int = 0,
    resamples: int = 2000,
    confidence: float = 0.95,
    breakdown: str | None = None,
) -> dict[str, Any]:
    """The benchmark summary (JSON-ready): per planner the episode count, success/collision/timeout rates with
    Wilson intervals and the metrics of ``METRICS`` with bootstrap intervals; all pairwise paired differences
    (``paired``: for each ordered pair (a, b) with a listed before b, a - b over common seeds); optionally a
    ``breakdown`` of the success and collision rates by an ``info`` key (e.g. "movers")."""
    by_planner: dict[str, list[EpisodeRecord]] = {}
    for r in records:
        by_planner.setdefault(r.planner, []).append(r)
    names = list(planners) if planners is not None else sorted(by_planner)
    out: dict[str, Any] = {"suite": suite if suite is not None else (records[0].suite if records else None),
                           "confidence": confidence, "planners": {}, "paired": []}
    values: dict[str, dict[str, dict[int, float | None]]] = {}
    outcomes: dict[str, dict[str, dict[int, float]]] = {}
    for i, name in enumerate(names):
        recs = sorted(by_planner.get(name, []), key=lambda r: r.seed)
        entry = _rates(recs, confidence)
        per = [episode_values(r) for r in recs]
        entry["metrics"] = {
            k: bootstrap_mean([v[k] for v in per], seed=seed + 101 * i + j, resamples=resamples,
                              confidence=confidence).to_dict()
            for j, k in enumerate(METRICS)
        }
        entry["wall_time_s"] = bootstrap_mean([r.wall_time for r in recs], seed=seed, resamples=resamples,
                                              confidence=confidence).to_dict()
        entry["seeds"] = [r.seed for r in recs]
        out["planners"][name] = entry
        values[name] = {k: {r.seed: v[k] for r, v in zip(recs, per, strict=True)} for k in METRICS}
        outcomes[name] = {rate: {r.seed: float(classify(r) == rate) for r in recs} for rate in RATES}
    for ia, a in enumerate(names):
        for b in names[ia + 1:]:
            common = sorted(set(outcomes[a]["success"]) & set(outcomes[b]["success"]))
            pair: dict[str, Any] = {"a": a, "b": b, "common_seeds": len(common), "rates": {}, "metrics": {}}
            for j, rate in enumerate(RATES):
                pair["rates"][f"{rate}_rate"] = paired_difference(
                    outcomes[a][rate], outcomes[b][rate], seed=seed + 7 * j, resamples=resamples,
                    confidence=confidence).to_dict()
            for j, k in enumerate(METRICS):
                pair["metrics"][k] = paired_difference(
                    values[a][k], values[b][k], seed=seed + 13 * j, resamples=resamples,
                    confidence=confidence).to_dict()
            out["paired"].append(pair)
    if breakdown:
        out["breakdown"] = rate_breakdown(records, names, breakdown, confidence=confidence)
    return out


def rate_breakdown(records: Sequence[EpisodeRecord], planners: Sequence[str], key: str, *, bins: int = 3,
                   confidence: float = 0.95) -> dict[str, Any]:
    """Success and collision rates (Wilson intervals) per planner in ``bins`` equal-width bins of the numeric
    ``info[key]`` of the episodes (e.g. the number of movers of the ``dense`` suite)."""
    vals = [r.info.get(key) for r in records]
    nums = [float(v) for v in vals if isinstance(v, int | float) and not isinstance(v, bool)]
    if not nums:
        return {"key": key, "bins": [], "planners": {}}
    lo, hi = min(nums), max(nums)
    edges = np.linspace(lo, hi, bins + 1) if hi > lo else np.array([lo, hi])
    out: dict[str, Any] = {"key": key, "bins": [[float(edges[i]), float(edges[i + 1])] for i in range(len(edges) - 1)],
                           "planners": {}}
    for name in planners:
        rows = []
        recs = [r for r in records if r.planner == name and isinstance(r.info.get(key), int | float)]
        for i in range(len(edges) - 1):
            last = i == len(edges) - 2
            sel = [r for r in recs if edges[i] <= float(r.info[key]) and (float(r.info[key]) < edges[i + 1] or last)]
            rows.append(_rates(sel, confidence))
        out["planners"][name] = rows
    return out
