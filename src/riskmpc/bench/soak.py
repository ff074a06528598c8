"""``riskmpc soak``: the real-time contract (``docs/realtime.md``) measured over many planning steps in a crowd.

One ``Planner`` is built (and warmed up, ``Planner.warm_up``) and then plans ``steps`` steps of closed-loop
episodes of ``bench-speed``'s crowd world (``riskmpc.bench.speed.speed_scenario``: the paper's robot, sensor and
static obstacles, ``obstacles`` constant-velocity walkers, all tracked), ``episode_steps`` steps per episode, each
episode a new layout (seed ``seed + e``) and a ``Planner.reset``: tracks appear, vanish and reuse their ids.
The planner runs the library's defaults (``PlannerConfig()``, the crowd solver) on the paper's robot unless
``solver`` names another.

Every ``plan`` call is timed from outside (``time.perf_counter`` around the call: what a robot's loop waits), and
the process's resident memory (RSS, ``/proc/self/status``; ``resource`` where there is no ``/proc``) is read
after the warm-up, after ``settle_steps`` steps and at the end (the first episode raises it once, by 10-15 MB:
the allocator's arenas of the solve thread and NumPy's caches fill; it then stays flat, so a leak shows as
growth after the settling). The result says whether the contract held:

* ``max_ms <= budget_ms`` with ``budget_ms = max_solve_ms + overhead_ms`` (``OVERHEAD_MS``);
* ``p99_ms <= 3 p50_ms``;
* RSS growth after the settling <= ``RSS_GROWTH_MB``.

As ``bench-speed`` does, BLAS and torch run on one thread and the process's objects are frozen out of the
garbage collector after the build (``gc.freeze``). Speed is measured here only; no unit test asserts on it.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

__all__ = ["OVERHEAD_MS", "RSS_GROWTH_MB", "add_soak_parser", "rss_mb", "soak"]

#: the time a step may take beyond ``solver.max_solve_ms`` (ms), per solver: what runs after the deadline is
#: checked for the last time (the crowd solver's lattice scoring, an interior-point iteration, an acados
#: real-time iteration, building the result), and the thread hand-over; measured and explained in
#: ``docs/realtime.md``
OVERHEAD_MS: dict[str, float] = {"lattice": 25.0, "sampling": 25.0, "ipopt": 25.0, "fatrop": 25.0, "acados": 25.0}
RSS_GROWTH_MB = 5.0  # the contract's bound on the resident memory's growth over a soak
P99_OVER_P50 = 3.0  # the contract's bound on p99 / p50 of the step time (the default solver)


def rss_mb() -> float:
    """The resident memory of this process (MB): VmRSS of ``/proc/self/status``, else the peak from
    ``resource.getrusage`` (kB on Linux, bytes on macOS)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    peak = float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    return peak / 1024.0 / (1024.0 if platform.system() == "Darwin" else 1.0)


def soak(
    steps: int = 10_000,
    *,
    obstacles: int = 20,
    episode_steps: int = 500,
    solver: str = "lattice",
    predictor: str = "cv",
    seed: int = 0,
    max_solve_ms: float | None = None,
    threads: int | None = 1,
    settle_steps: int = 500,
    progress: bool = False,
) -> dict[str, Any]:
    """Run the soak of the module docstring; returns its record (see ``format_soak`` for the fields)."""
    from riskmpc.bench.speed import limit_threads, speed_scenario
    from riskmpc.config import SOLVER_TYPES
    from riskmpc.planning.planner import Planner
    from riskmpc.world.simulator import World

    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    if isinstance(episode_steps, bool) or not isinstance(episode_steps, int) or episode_steps < 2:
        raise ValueError(f"episode_steps must be an integer >= 2, got {episode_steps!r}")
    if solver not in SOLVER_TYPES:
        raise ValueError(f"solver must be one of {', '.join(SOLVER_TYPES)}, got {solver!r}")

    def scenario(e: int) -> Any:
        return speed_scenario(obstacles, steps=episode_steps, seed=seed + e, solver=solver, predictor=predictor,
                              profile="default", max_solve_ms=max_solve_ms)

    threads_set = limit_threads(threads) if threads else None
    first = scenario(0)
    t0 = time.perf_counter()
    planner = Planner(first.planner)
    compiled = planner.warm_up()
    build_ms = (time.perf_counter() - t0) * 1e3
    if threads:  # torch may have been imported by the build (the neural predictor)
        threads_set = limit_threads(threads)
    cfg = planner.cfg
    times = np.zeros(steps)
    totals = np.zeros(steps)
    statuses: Counter[str] = Counter()
    collisions = 0
    pauses: list[float] = []
    started = [0.0]

    def on_gc(phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            started[0] = time.perf_counter()
        else:
            pauses.append((time.perf_counter() - started[0]) * 1e3)

    already_frozen = gc.get_freeze_count() > 0
    gc.collect()
    gc.freeze()
    rss_start = rss_mb()
    settle = min(max(0, settle_steps), steps - 1)
    rss_settled = rss_start
    rss_episodes: list[float] = []  # at the start of each episode: a leak grows, a filled allocator stays flat
    load_start = os.getloadavg() if hasattr(os, "getloadavg") else None
    slow_ms = float(cfg.solver.max_solve_ms)
    slow: list[dict[str, Any]] = []
    bar = tqdm(total=steps, desc="soak", disable=not progress, unit="step")
    episodes = 0
    done = 0
    gc.callbacks.append(on_gc)
    try:
        while done < steps:
            sc = first if episodes == 0 else scenario(episodes)
            world = World(sc)
            planner.reset()
            obs, _ = world.reset(seed=sc.seed)
            episodes += 1
            rss_episodes.append(round(rss_mb(), 2))
            for _ in range(min(episode_steps, steps - done)):
                t = time.perf_counter()
                result = planner.plan(obs)
                times[done] = (time.perf_counter() - t) * 1e3
                d = result.diagnostics
                totals[done] = float(d["total_ms"])
                if times[done] > slow_ms:  # the parts of the slow steps, for the record
                    slow.append({"step": done, "ms": float(times[done]), "status": result.status.value,
                                 **{k: round(float(d[k]), 3) for k in ("predict_ms", "map_ms", "solve_ms", "total_ms")},
                                 "iterations": int(d["iterations"]),
                                 "solver_ms": [a.get("timing", {}) for a in d["attempts"]]})
                statuses[result.status.value] += 1
                obs, _, _, _, info = world.step(result.control)
                collisions += int(bool(info["collision"]))
                done += 1
                if done == settle:
                    rss_settled = rss_mb()
                bar.update(1)
    finally:
        bar.close()
        gc.callbacks.remove(on_gc)
        rss_end = rss_mb()
        if not already_frozen:
            gc.unfreeze()
    p50, p99, mx = (float(v) for v in np.percentile(times, [50, 99, 100]))
    overhead = OVERHEAD_MS.get(cfg.solver.type, 25.0)
    budget = float(cfg.solver.max_solve_ms) + overhead
    record: dict[str, Any] = {
        "steps": steps,
        "episodes": episodes,
        "episode_steps": episode_steps,
        "obstacles": obstacles,
        "solver": cfg.solver.type,
        "predictor": cfg.predictor.type,
        "compiled": compiled,
        "build_ms": build_ms,
        "max_solve_ms": float(cfg.solver.max_solve_ms),
        "overhead_ms": overhead,
        "budget_ms": budget,
        "step_ms": {"p50": p50, "p90": float(np.percentile(times, 90)), "p99": p99, "max": mx,
                    "mean": float(times.mean())},
        "total_ms": {"p50": float(np.percentile(totals, 50)), "p99": float(np.percentile(totals, 99)),
                     "max": float(totals.max())},
        "over_budget_steps": int(np.sum(times > budget)),
        # the steps slower than max_solve_ms, slowest first (at most 20): plan-call time, status and the parts
        # the planner measured itself (predict, map, solve, total)
        "slow_steps": sorted(slow, key=lambda e: -e["ms"])[:20],
        "slow_step_count": len(slow),
        # after the warm-up, after the first settle_steps steps (the allocator's arenas and NumPy's caches
        # filled), at the end; growth: end - settled (what a leak would show), growth_from_start: end - start
        "rss_mb": {"start": rss_start, "settled": rss_settled, "end": rss_end, "settle_steps": settle,
                   "growth": rss_end - rss_settled, "growth_from_start": rss_end - rss_start,
                   "episodes": rss_episodes},
        "statuses": dict(statuses),
        "collision_steps": collisions,
        "gc": {"collections": len(pauses), "max_pause_ms": max(pauses, default=0.0)},
        "threads": threads_set,
        "load_average": {"start": list(load_start) if load_start else None,
                         "end": list(os.getloadavg()) if hasattr(os, "getloadavg") else None},
        "cpu_count": os.cpu_count(),
    }
    record["contract"] = {
        "max_within_budget": mx <= budget,
        "p99_within_3x_p50": p99 <= P99_OVER_P50 * p50,
        "rss_growth_within_5mb": rss_end - rss_settled <= RSS_GROWTH_MB,
    }
    record["contract"]["held"] = all(record["contract"].values())
    return record


def format_soak(r: dict[str, Any]) -> str:
    """The soak's record as a few lines of text."""
    s, m = r["step_ms"], r["rss_mb"]
    c = r["contract"]
    mark = {True: "ok", False: "FAILED"}
    lines = [
        f"soak: {r['steps']} steps in {r['episodes']} episodes, {r['obstacles']} walkers, solver {r['solver']}, "
        f"predictor {r['predictor']} (build and warm-up {r['build_ms']:.0f} ms)",
        f"step (plan call) ms: p50 {s['p50']:.2f}  p90 {s['p90']:.2f}  p99 {s['p99']:.2f}  max {s['max']:.2f}"
        f"  (budget {r['max_solve_ms']:.0f} + {r['overhead_ms']:.0f} = {r['budget_ms']:.0f} ms; "
        f"{r['over_budget_steps']} steps over it)",
        f"RSS MB: after warm-up {m['start']:.1f}  after {m['settle_steps']} steps {m['settled']:.1f}  end "
        f"{m['end']:.1f}  growth {m['growth']:+.2f} (from the warm-up {m['growth_from_start']:+.2f})",
        "statuses: " + ", ".join(f"{k} {v}" for k, v in sorted(r["statuses"].items())),
        f"contract: max within budget {mark[c['max_within_budget']]}; p99 <= 3 p50 {mark[c['p99_within_3x_p50']]}; "
        f"RSS growth <= {RSS_GROWTH_MB:.0f} MB {mark[c['rss_growth_within_5mb']]}",
    ]
    la = r["load_average"]
    if la["start"] is not None and la["end"] is not None:
        lines.append(f"(load average {la['start'][0]:.2f} -> {la['end'][0]:.2f} on {r['cpu_count']} CPUs)")
    return "\n".join(lines)


def _cmd_soak(args: argparse.Namespace) -> int:
    record = soak(args.steps, obstacles=args.obstacles, episode_steps=args.episode_steps, solver=args.solver,
                  predictor=args.predictor, seed=args.seed, max_solve_ms=args.max_solve_ms,
                  threads=args.threads if args.threads > 0 else None, settle_steps=args.settle_steps,
                  progress=not (args.quiet or args.json))
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps(record, indent=2) if args.json else format_soak(record))
    return 1 if args.check and not record["contract"]["held"] else 0


def _positive_ms(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected milliseconds, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number of milliseconds, got {text!r}")
    return value


def add_soak_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``soak`` on an ``argparse`` subparsers object (``func=`` runs it; returns 0, or 1 with
    ``--check`` when the contract did not hold)."""
    from riskmpc.config import SOLVER_TYPES
    from riskmpc.prediction.registry import PREDICTORS

    p = subparsers.add_parser("soak", help="the real-time contract over many planning steps in a crowd "
                                           "(max step, p99/p50, memory growth)")
    p.add_argument("--steps", type=int, default=10_000, help="planning steps in all (default 10000)")
    p.add_argument("--obstacles", type=int, default=20, help="walkers in the crowd (default 20)")
    p.add_argument("--episode-steps", type=int, default=500,
                   help="steps per episode; each episode is a new crowd and a planner reset (default 500)")
    p.add_argument("--solver", choices=list(SOLVER_TYPES), default="lattice", help="default: lattice")
    p.add_argument("--predictor", choices=list(PREDICTORS), default="cv", help="default: cv")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode's crowd (default 0)")
    p.add_argument("--max-solve-ms", type=_positive_ms, default=None,
                   help="the step's time budget (default: the solver's, 60 ms for lattice)")
    p.add_argument("--threads", type=int, default=1,
                   help="BLAS/torch threads during the run (default 1; 0 leaves the libraries' defaults)")
    p.add_argument("--settle-steps", type=int, default=500,
                   help="steps before the RSS baseline of the growth is read (default 500: the first episode "
                        "fills the allocator's arenas and NumPy's caches, a one-time rise)")
    p.add_argument("--out", help="also write the JSON record to this file")
    p.add_argument("--json", action="store_true", help="print the JSON record instead of the summary")
    p.add_argument("--check", action="store_true", help="exit with status 1 if the contract did not hold")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_soak)
    return p
