"""``riskmpc bench-speed``: wall time of each part of a planning step, against a do-mpc reference.

For every obstacle count n, solver and predictor, one closed-loop episode of the paper's world (its robot,
sensor, static obstacles and planner settings) with the moving obstacles replaced by n constant-velocity
walkers (random start, heading and speed 0.3-0.8 m/s, reflecting border, all of them tracked) is run for
``steps`` steps. Each planning step reports the wall time of its parts, as measured inside
``Planner.plan`` (``PlanResult.diagnostics``):

* ``predict_ms``: the obstacle prediction (10)-(14);
* ``map_ms``: the occupancy update (15) from the scan and the problem data (static points, risk inputs);
* ``solve_ms``: the MPC solve(s) (26)-(33), including a retry from a reset warm start;
* ``total_ms``: the whole ``plan`` call (the above plus building the result);
* ``report_ms``: reading the plan's exact cost report afterwards (``PlanResult.cost_terms`` and the
  ``risk`` diagnostics are evaluated when first read, so a robot that only applies the control skips it;
  measured here, outside ``total_ms``, because the simulator's episode log reads it every step).

In the same process, on the same problems (``Planner.last_problem`` of every step: the planner's state,
prediction and static points), the do-mpc reference (``riskmpc.bench.do_mpc_reference``) runs ``make_step``,
warm-started from step to step as in a closed loop. By default it runs after the episode, over the recorded
problems, so that each implementation is timed in its steady state, as a robot would run it: interleaving
them (``interleave=True``, ``--interleave-do-mpc``) lets do-mpc's Python and IPOPT evict the planner's code
and data from the caches between its steps, which slows the planning step and not do-mpc's (the measurement is
in ``benchmarks/README.md``); its time is
``do_mpc_ms``, ``do_mpc_ratio`` = p50(do_mpc_ms) / p50(total_ms) (the whole planning step against
``make_step``) and ``do_mpc_solve_ratio`` = p50(do_mpc_ms) / p50(solve_ms) (the solve alone, which is all
``make_step`` does). The first planning call of a case
(building, and possibly compiling, the solver) is excluded from the percentiles and reported as
``build_ms``. The table ends with what the cases say together (``summarize``: growth of the total with the
obstacle count, the cost of a predictor over constant velocity, in the JSON as ``summary``). A predictor
named with ``+online`` (``cv+online``, ``neural+online``) runs calibrated online (``riskmpc.prediction.online``)
whatever the profile says, so one run gives the layer's cost. Speed is measured here only; no unit test asserts
on it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from riskmpc.config import merge_tables
from riskmpc.metrics import percentiles
from riskmpc.scenario import ScenarioConfig, load_config

__all__ = [
    "add_bench_speed_parser", "bench_speed", "format_table", "plot_speed", "run_case", "speed_scenario", "summarize",
]

PARTS = ("total_ms", "predict_ms", "map_ms", "solve_ms")
SOLVE_PARTS = ("parameters_ms", "library_ms")  # of solve_ms: the NLP parameters, the solver library's call
PROFILES = ("paper", "benchmark", "default")
ONLINE = "online"  # the predictor-name suffix of a case calibrated online ("cv+online", "neural+online")


def limit_threads(threads: int) -> dict[str, Any]:
    """Run the BLAS libraries loaded in this process (NumPy's OpenBLAS, through threadpoolctl) and torch (if
    imported) on ``threads`` threads, for the rest of the process; returns what was set.

    A planning step multiplies small matrices: multi-threaded BLAS gains nothing there, and when other
    processes share the cores its threads wait for each other (``benchmarks/README.md`` gives a measurement).
    A robot integrator would set OPENBLAS_NUM_THREADS=1;
    the benchmark does it for itself (and for the do-mpc reference, in the same process)."""
    from threadpoolctl import threadpool_limits

    done: dict[str, Any] = {"blas": None, "torch": None}
    if threadpool_limits(limits=threads, user_api="blas").get_original_num_threads().get("blas") is not None:
        done["blas"] = threads
    import sys

    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)
        done["torch"] = threads
    return done


def speed_scenario(
    obstacles: int,
    *,
    steps: int = 100,
    seed: int = 0,
    solver: str = "ipopt",
    predictor: str = "cv",
    model: str | None = None,
    base: str = "paper",
    codegen: bool = True,
    profile: str = "paper",
    max_solve_ms: float | None = None,
) -> ScenarioConfig:
    """The benchmark world: ``base`` with its moving obstacles replaced by ``obstacles`` constant-velocity
    walkers drawn from ``numpy.random.default_rng([seed, obstacles])``, every walker tracked.

    ``profile``: "paper" keeps the planner of ``base`` (the paper's risk (23), positive at any distance, so
    every obstacle is in the NLP); "benchmark" applies the ``[scenario.planner]`` block of the built-in suites
    (their time budget); "default" plans with the library's defaults (``PlannerConfig()``: the crowd solver,
    N_p = 25, the truncated risk) on the paper's robot. ``max_solve_ms``: the solver's time budget (default: that
    of the planner)."""
    if profile not in PROFILES:
        raise ValueError(f"profile must be one of {', '.join(PROFILES)}, got {profile!r}")
    if max_solve_ms is not None and not (math.isfinite(max_solve_ms) and max_solve_ms > 0):
        raise ValueError(f"max_solve_ms must be a positive number of milliseconds, got {max_solve_ms!r}")
    if isinstance(obstacles, bool) or not isinstance(obstacles, int) or obstacles < 0:
        raise ValueError(f"obstacles must be a non-negative integer, got {obstacles!r}")
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 2:
        raise ValueError(f"steps must be an integer >= 2, got {steps!r}")
    cfg = load_config(base)
    world = cfg.world
    lx, ly = world.size
    rng = np.random.default_rng([seed, obstacles])
    start = np.asarray(world.robot.initial_state[:2], dtype=float)
    goal = np.asarray(world.goal, dtype=float)
    movers: list[dict[str, Any]] = []
    while len(movers) < obstacles:
        p = rng.uniform([1.0, 1.0], [lx - 1.0, ly - 1.0])
        if np.hypot(*(p - start)) < 3.0 or np.hypot(*(p - goal)) < 2.0:
            continue
        phi = rng.uniform(-math.pi, math.pi)
        speed = rng.uniform(0.3, 0.8)
        movers.append({
            "kind": "constant_velocity", "start": [float(p[0]), float(p[1])],
            "velocity": [float(speed * math.cos(phi)), float(speed * math.sin(phi))],
            "radius": 0.3, "noise_std": 0.02,
        })
    kind, _, variant = predictor.partition("+")
    if variant not in ("", ONLINE):
        raise ValueError(f"predictor must be a predictor name, optionally with '+{ONLINE}', got {predictor!r}")
    predictor_over: dict[str, Any] = {"type": kind}
    if variant == ONLINE:  # calibrated online (riskmpc.prediction.online) whatever the profile says
        predictor_over["online_calibration"] = {"enabled": True}
    if model is not None:
        predictor_over["model"] = model
    overrides: dict[str, Any] = {
        "name": f"speed-{obstacles}",
        "steps": steps,
        "stop_at_goal": False,
        "snapshot_every": steps,
        "world": {"moving_obstacles": movers, "sensor": {"track_range": 2.0 * math.hypot(lx, ly)}},
        "planner": {"solver": {"type": solver, "codegen": codegen}, "predictor": predictor_over},
    }
    if profile == "benchmark":
        from riskmpc.bench.suites import load_suite

        overrides["planner"] = merge_tables(load_suite("paper").scenario.get("planner", {}), overrides["planner"])
    elif profile == "default":  # the library's default planner (PlannerConfig()) on the paper's robot
        from riskmpc.bench.suites import ROBOT_KEYS
        from riskmpc.config import PlannerConfig

        paper = load_config(base).planner.model_dump(mode="python")
        robot = {k: paper[k] for k in ROBOT_KEYS} | {"grid": paper["grid"]}
        default = PlannerConfig().model_dump(mode="python") | robot
        overrides["planner"] = merge_tables(default, overrides["planner"])
    if max_solve_ms is not None:
        overrides["planner"]["solver"]["max_solve_ms"] = float(max_solve_ms)
    return load_config(base, overrides)


def run_case(
    scenario: ScenarioConfig, *, do_mpc: bool = True, progress: bool = False, interleave: bool = False,
    freeze_gc: bool = True,
) -> dict[str, Any]:
    """Run one closed-loop episode of ``scenario`` and return the timing record of the case (see the
    module docstring). The do-mpc reference solves the planner's problem of every step: after the episode
    (default) or, with ``interleave``, right after the planner at each step. ``freeze_gc``: after the build,
    move every object of the process out of the garbage collector's reach (``gc.freeze``, undone at the end),
    as a robot process would (a process that froze itself stays frozen); the collections while the steps run, the
    simulator's included, are counted either way (``gc``)."""
    import gc

    from riskmpc.planning.planner import Planner
    from riskmpc.world.simulator import World

    cfg = scenario
    planner = Planner(cfg.planner)
    world = World(cfg)
    ref = None
    obs, _ = world.reset(seed=cfg.seed)
    t0 = time.perf_counter()
    planner.plan(obs)  # builds (and possibly compiles) the solver: excluded from the percentiles
    build_ms = (time.perf_counter() - t0) * 1e3
    planner.solver.wait_until_compiled()
    if do_mpc:
        from riskmpc.bench.do_mpc_reference import DoMpcReference

        t0 = time.perf_counter()
        ref = DoMpcReference(cfg.planner, obstacles=len(cfg.world.moving_obstacles))
        assert planner.last_problem is not None
        ref.step(planner.last_problem)
        ref_build_ms = (time.perf_counter() - t0) * 1e3
        ref.reset()
    planner.reset()
    obs, _ = world.reset(seed=cfg.seed)
    # a process that froze its objects itself (as the README advises) keeps its freeze: nothing to do or undo
    already_frozen = gc.get_freeze_count() > 0
    froze_here = False
    pauses: list[tuple[int, float]] = []
    started = [0.0]

    def on_gc(phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            started[0] = time.perf_counter()
        else:
            pauses.append((int(info["generation"]), (time.perf_counter() - started[0]) * 1e3))

    times: dict[str, list[float]] = {k: [] for k in PARTS + SOLVE_PARTS}
    ref_ms: list[float] = []
    problems: list[Any] = []  # ProblemData of every step, for the do-mpc reference
    report_ms: list[float] = []
    iterations: list[float] = []
    statuses: Counter[str] = Counter()
    collisions = 0
    min_clearance = math.inf
    bar = tqdm(total=cfg.steps, desc=cfg.name, disable=not progress, leave=False, unit="step")
    try:
        if freeze_gc and not already_frozen:
            gc.collect()
            gc.freeze()
            froze_here = True
        gc.callbacks.append(on_gc)  # counts every collection while the steps run (the world's too)
        for _ in range(cfg.steps):
            result = planner.plan(obs)
            d = result.diagnostics
            for k in PARTS:
                times[k].append(float(d[k]))
            for k in SOLVE_PARTS:
                times[k].append(float(d.get(k, 0.0)))
            t0 = time.perf_counter()
            dict(result.cost_terms)
            d.get("risk")
            report_ms.append((time.perf_counter() - t0) * 1e3)
            iterations.append(float(d.get("iterations", 0)))
            statuses[result.status.value] += 1
            if ref is not None:
                assert planner.last_problem is not None
                if interleave:
                    ref_ms.append(ref.step(planner.last_problem)[1])
                else:
                    problems.append(planner.last_problem)
            obs, _, _, _, info = world.step(result.control)
            collisions += int(bool(info["collision"]))
            min_clearance = min(min_clearance, float(info["clearance"]))
            bar.update(1)
    finally:
        bar.close()
        if on_gc in gc.callbacks:
            gc.callbacks.remove(on_gc)
        if froze_here:
            gc.unfreeze()
    if ref is not None and problems:
        for data in tqdm(problems, desc=f"{cfg.name} do-mpc", disable=not progress, leave=False, unit="step"):
            ref_ms.append(ref.step(data)[1])
    case: dict[str, Any] = {
        "obstacles": len(cfg.world.moving_obstacles),
        "solver": cfg.planner.solver.type,
        "predictor": cfg.planner.predictor.type + (f"+{ONLINE}" if cfg.planner.predictor.online_calibration.enabled
                                                   and cfg.planner.predictor.type != "none" else ""),
        "steps": cfg.steps,
        "influence_distance": cfg.planner.risk.influence_distance,
        "max_solve_ms": cfg.planner.solver.max_solve_ms,
        "do_mpc_schedule": None if ref is None else ("interleaved" if interleave else "after"),
    }
    for k in PARTS + SOLVE_PARTS:
        case[k] = percentiles(times[k])
    case["report_ms"] = percentiles(report_ms)
    case["do_mpc_ms"] = percentiles(ref_ms) if ref_ms else None
    p50_total = case["total_ms"]["p50"]
    case["do_mpc_ratio"] = (case["do_mpc_ms"]["p50"] / p50_total) if ref_ms and p50_total else None
    p50_solve = case["solve_ms"]["p50"]
    case["do_mpc_solve_ratio"] = (case["do_mpc_ms"]["p50"] / p50_solve) if ref_ms and p50_solve else None
    case["iterations_p50"] = float(np.median(iterations)) if iterations else 0.0
    case["build_ms"] = build_ms
    case["do_mpc_build_ms"] = ref_build_ms if ref is not None else None
    case["compiled"] = planner.solver.variant  # "vm", "calls", "inline", "acados-rti" (None: not an NLP)
    codegen_error = planner.solver.codegen_error
    if codegen_error:
        case["codegen_error"] = codegen_error
    case["status"] = dict(statuses)
    case["gc"] = {
        "frozen": froze_here or already_frozen,
        "collections": {str(g): sum(1 for gen, _ in pauses if gen == g) for g in (0, 1, 2)},
        "max_pause_ms": max((ms for _, ms in pauses), default=0.0),
    }
    case["collision_steps"] = collisions
    case["min_clearance"] = min_clearance
    case["final_goal_distance"] = world.goal_distance()
    return case


def bench_speed(
    obstacles: Sequence[int],
    solvers: Sequence[str] = ("ipopt",),
    predictors: Sequence[str] = ("cv",),
    *,
    steps: int = 100,
    seed: int = 0,
    do_mpc: bool = True,
    model: str | None = None,
    codegen: bool = True,
    threads: int | None = 1,
    progress: bool = False,
    profile: str = "paper",
    max_solve_ms: float | None = None,
    interleave: bool = False,
    freeze_gc: bool = True,
) -> dict[str, Any]:
    """Every (solver, predictor, obstacle count) case; returns ``{"cases": [...], "meta": {...}, "summary": ...}``.
    ``threads``: BLAS/torch threads for the run (``limit_threads``; None leaves them as they are);
    ``freeze_gc``: see ``run_case``."""
    if not obstacles:
        raise ValueError("obstacles must list at least one obstacle count")
    limited = limit_threads(threads) if threads is not None else None
    meta: dict[str, Any] = {
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "load_average_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "steps": steps,
        "seed": seed,
        "codegen": codegen,
        "profile": profile,
        "threads": limited,
        "gc_frozen_after_build": freeze_gc,
    }
    t0 = time.perf_counter()
    cases = []
    for solver in solvers:
        for predictor in predictors:
            for n in obstacles:
                sc = speed_scenario(n, steps=steps, seed=seed, solver=solver, predictor=predictor, model=model,
                                    codegen=codegen, profile=profile, max_solve_ms=max_solve_ms)
                cases.append(run_case(sc, do_mpc=do_mpc, progress=progress, interleave=interleave,
                                      freeze_gc=freeze_gc))
    meta["load_average_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    meta["wall_time_s"] = time.perf_counter() - t0
    result = {"cases": cases, "meta": meta}
    result["summary"] = summarize(result)
    return result


def summarize(result: dict[str, Any]) -> dict[str, Any]:
    """What the cases say together, from their p50s (ms):

    * ``growth``, per solver and predictor with two or more obstacle counts: the total at the largest count
      over the total at the smallest (``total_ratio``) against the ratio of the counts (``obstacle_ratio``);
      ``at_most_linear`` when the total grows no faster than the count, and the least-squares slope of the
      total against the count (``ms_per_obstacle``);
    * ``predictor_cost``, per solver and obstacle count measured with the constant-velocity predictor and
      another one: that predictor's prediction time minus constant velocity's (``predict_ms``) and the same
      for the whole step (``total_ms``; it also holds the solve of a different trajectory);
    * ``do_mpc_ratio``, per case that ran the reference: do-mpc's ``make_step`` over the whole step;
    * ``solve_split``, per case of a gradient-based solver: the p50s of the solve, of its NLP parameters and of
      the solver library's own call (the rest of the solve is Python: packing, guards, results);
    * ``gc``, the cases whose timed steps saw garbage collections: their counts per generation and the longest
      pause (a full collection of a process that has not frozen its startup objects takes 50-160 ms)."""
    cases = result["cases"]
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for c in cases:
        groups.setdefault((c["solver"], c["predictor"]), []).append(c)

    def p50(c: dict[str, Any], part: str) -> float:
        v = (c.get(part) or {}).get("p50")
        return float(v) if v is not None else math.nan

    growth = []
    for (solver, predictor), group in groups.items():
        # the ratio starts from the smallest count above zero; the slope uses every count with a finite total
        group = sorted((c for c in group if c["obstacles"] >= 1 and math.isfinite(p50(c, "total_ms"))),
                       key=lambda c: c["obstacles"])
        if len({c["obstacles"] for c in group}) < 2:
            continue
        lo, hi = group[0], group[-1]
        n = np.array([c["obstacles"] for c in group], dtype=float)
        t = np.array([p50(c, "total_ms") for c in group], dtype=float)
        total_ratio = p50(hi, "total_ms") / p50(lo, "total_ms")
        obstacle_ratio = hi["obstacles"] / lo["obstacles"]
        growth.append({
            "solver": solver, "predictor": predictor, "obstacles": [lo["obstacles"], hi["obstacles"]],
            "total_ratio": total_ratio, "obstacle_ratio": obstacle_ratio,
            "at_most_linear": bool(total_ratio <= obstacle_ratio),
            "ms_per_obstacle": float(np.polyfit(n, t, 1)[0]),
        })
    base = {(c["solver"], c["obstacles"]): c for c in cases if c["predictor"] == "cv"}
    cost = []
    for c in cases:
        ref = base.get((c["solver"], c["obstacles"]))
        if c["predictor"] == "cv" or ref is None:
            continue
        cost.append({
            "solver": c["solver"], "predictor": c["predictor"], "obstacles": c["obstacles"],
            "predict_ms": p50(c, "predict_ms") - p50(ref, "predict_ms"),
            "total_ms": p50(c, "total_ms") - p50(ref, "total_ms"),
        })
    ratio = [{"solver": c["solver"], "predictor": c["predictor"], "obstacles": c["obstacles"],
              "ratio": c["do_mpc_ratio"]} for c in cases if c.get("do_mpc_ratio")]
    collected = [{"solver": c["solver"], "predictor": c["predictor"], "obstacles": c["obstacles"], **c["gc"]}
                 for c in cases if c.get("gc") and any(c["gc"]["collections"].values())]
    split = [{"solver": c["solver"], "predictor": c["predictor"], "obstacles": c["obstacles"],
              "solve_ms": p50(c, "solve_ms"), "parameters_ms": p50(c, "parameters_ms"),
              "library_ms": p50(c, "library_ms")}
             for c in cases if c.get("library_ms") and p50(c, "library_ms") > 0]
    return {"growth": growth, "predictor_cost": cost, "do_mpc_ratio": ratio, "gc": collected, "solve_split": split}


def format_table(result: dict[str, Any]) -> str:
    """A fixed-width text table of the cases (milliseconds, p50/p90/p99/max)."""
    def cell(s: dict[str, float | None] | None) -> str:
        if not s:
            return f"{'-':>27s}"
        return " ".join(f"{(s[k] if s[k] is not None else float('nan')):6.2f}" for k in ("p50", "p90", "p99", "max"))

    head = (f"{'n':>3s} {'solver':9s} {'pred':6s} | {'total p50/p90/p99/max':27s} | {'predict':27s} | "
            f"{'map':27s} | {'solve':27s} | {'report (read after)':27s} | {'do-mpc make_step':27s} | "
            f"ratio total/solve  iters status")
    lines = [head, "-" * len(head)]
    for c in result["cases"]:
        ratio = (f"{c['do_mpc_ratio']:5.1f}x {c['do_mpc_solve_ratio']:5.1f}x" if c.get("do_mpc_ratio")
                 else "    -      -  ")
        status = ",".join(f"{k}:{v}" for k, v in sorted(c["status"].items()))
        lines.append(
            f"{c['obstacles']:3d} {c['solver']:9s} {c['predictor']:6s} | {cell(c['total_ms'])} | "
            f"{cell(c['predict_ms'])} | {cell(c['map_ms'])} | {cell(c['solve_ms'])} | {cell(c.get('report_ms'))} | "
            f"{cell(c.get('do_mpc_ms'))} | "
            f"{ratio}      {c['iterations_p50']:5.1f} {status}"
        )
    summary = result.get("summary") or summarize(result)
    for g in summary["growth"]:
        lines.append(
            f"growth {g['solver']}/{g['predictor']}: {g['obstacles'][0]} -> {g['obstacles'][1]} obstacles "
            f"(x{g['obstacle_ratio']:.0f}), total p50 x{g['total_ratio']:.2f} "
            f"({'at most linear' if g['at_most_linear'] else 'faster than linear'}), "
            f"{g['ms_per_obstacle']:.3f} ms per obstacle"
        )
    for k in summary["predictor_cost"]:
        lines.append(
            f"{k['predictor']} over cv, {k['solver']}, {k['obstacles']} obstacles: prediction "
            f"{k['predict_ms']:+.2f} ms p50, whole step {k['total_ms']:+.2f} ms p50"
        )
    if summary.get("solve_split"):
        lines.append("solve p50 = NLP parameters + solver library + rest (ms): " + "; ".join(
            f"{k['solver']}/{k['predictor']}/{k['obstacles']}: {k['solve_ms']:.2f} = {k['parameters_ms']:.2f} + "
            f"{k['library_ms']:.2f} + {k['solve_ms'] - k['parameters_ms'] - k['library_ms']:.2f}"
            for k in summary["solve_split"]))
    if summary.get("gc"):
        notable = [g for g in summary["gc"]
                   if g["collections"]["1"] or g["collections"]["2"] or g["max_pause_ms"] >= 1.0]
        if notable:
            lines.append("garbage collections in the timed steps (generation 0/1/2, longest pause): " + "; ".join(
                f"{g['solver']}/{g['predictor']}/{g['obstacles']}: {g['collections']['0']}/{g['collections']['1']}/"
                f"{g['collections']['2']}, {g['max_pause_ms']:.1f} ms" for g in notable))
        else:
            worst = max(g["max_pause_ms"] for g in summary["gc"])
            lines.append(f"garbage collections in the timed steps: generation 0 only, longest pause {worst:.2f} ms")
    meta = result.get("meta", {})
    if meta.get("load_average_start") is not None:
        la0, la1 = meta["load_average_start"][0], meta["load_average_end"][0]
        lines.append(f"(load average {la0:.2f} -> {la1:.2f} on {meta['cpu_count']} CPUs; build excluded)")
    return "\n".join(lines)


def plot_speed(result: dict[str, Any], path: str | Path) -> Path:
    """Total planning time (p50, with the p90-p99 band) against the obstacle count, per solver and predictor,
    and the do-mpc reference; written to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for c in result["cases"]:
        groups.setdefault((c["solver"], c["predictor"]), []).append(c)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for (solver, predictor), cases in groups.items():
        cases = sorted(cases, key=lambda c: c["obstacles"])
        n = [c["obstacles"] for c in cases]
        p50 = [c["total_ms"]["p50"] for c in cases]
        p90 = [c["total_ms"]["p90"] for c in cases]
        p99 = [c["total_ms"]["p99"] for c in cases]
        (line,) = ax.plot(n, p50, "o-", label=f"{solver} + {predictor}: total p50")
        ax.fill_between(n, p90, p99, color=line.get_color(), alpha=0.2, label=f"{solver} + {predictor}: p90-p99")
        ref = [c["do_mpc_ms"]["p50"] if c.get("do_mpc_ms") else None for c in cases]
        if any(r is not None for r in ref):
            ax.plot([x for x, r in zip(n, ref, strict=True) if r is not None], [r for r in ref if r is not None],
                    "s--", color=line.get_color(), alpha=0.7, label=f"do-mpc make_step p50 ({solver} run)")
    ax.set_xlabel("moving obstacles")
    ax.set_ylabel("wall time per planning step (ms)")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("riskmpc bench-speed")
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or any(v < 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected non-negative obstacle counts, got {text!r}")
    if len(set(values)) != len(values):
        raise argparse.ArgumentTypeError(f"expected distinct obstacle counts, got {text!r}")
    return values


def _str_list(choices: Sequence[str]) -> Any:
    def parse(text: str) -> list[str]:
        values = [v.strip() for v in text.split(",") if v.strip()]
        bad = [v for v in values if v not in choices]
        if not values or bad:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list of {', '.join(choices)}, got {text!r}")
        return values

    return parse


def _cmd_bench_speed(args: argparse.Namespace) -> int:
    result = bench_speed(
        args.obstacles, args.solver, args.predictor, steps=args.steps, seed=args.seed,
        do_mpc=not args.no_do_mpc, model=args.model, codegen=not args.no_codegen,
        threads=args.threads if args.threads > 0 else None,
        progress=not (args.quiet or args.json), profile=args.profile, max_solve_ms=args.max_solve_ms,
        interleave=args.interleave_do_mpc, freeze_gc=not args.no_gc_freeze,
    )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_speed.json").write_text(json.dumps(result, indent=2) + "\n")
    png = plot_speed(result, out / "bench_speed.png")
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(format_table(result))
        print(f"Wrote {out / 'bench_speed.json'} and {png}")
    return 0


def add_bench_speed_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``bench-speed`` on an ``argparse`` subparsers object (``func=`` runs it, returns 0)."""
    from riskmpc.config import SOLVER_TYPES
    from riskmpc.prediction.registry import PREDICTORS

    solvers = list(SOLVER_TYPES)
    predictors = list(PREDICTORS) + [f"{p}+{ONLINE}" for p in PREDICTORS if p != "none"]
    p = subparsers.add_parser(
        "bench-speed", help="time each part of a planning step (prediction, map, solve) against do-mpc"
    )
    p.add_argument("--obstacles", type=_int_list, default=[1, 5, 10, 20, 50],
                   help="comma-separated moving-obstacle counts (default 1,5,10,20,50)")
    p.add_argument("--solver", type=_str_list(solvers), default=["ipopt"],
                   help=f"comma-separated solvers among {', '.join(solvers)} (default ipopt)")
    p.add_argument("--predictor", type=_str_list(predictors), default=["cv"],
                   help=f"comma-separated predictors among {', '.join(predictors)} (default cv)")
    p.add_argument("--model", help="checkpoint for --predictor neural (default: the shipped planner model)")
    p.add_argument("--steps", type=int, default=100, help="planning steps per case (default 100)")
    p.add_argument("--seed", type=int, default=0, help="seed of the obstacle layout and the world (default 0)")
    p.add_argument("--profile", choices=PROFILES, default="paper",
                   help="planner settings: the paper scenario's (paper, the default), the quality benchmarks' "
                        "suites' (benchmark) or the library's defaults, PlannerConfig(), on the paper's robot "
                        "(default)")
    p.add_argument("--max-solve-ms", type=float, default=None,
                   help="solver time budget per step in ms (default: the profile's; 2000 with --profile "
                        "benchmark)")
    p.add_argument("--no-do-mpc", action="store_true", help="skip the do-mpc reference")
    p.add_argument("--interleave-do-mpc", action="store_true",
                   help="run do-mpc right after the planner at every step (default: after the episode, on the "
                        "recorded problems; interleaving slows both by evicting each other from the caches)")
    p.add_argument("--no-gc-freeze", action="store_true",
                   help="leave the garbage collector as it is (default: after the build every object of the process "
                        "is frozen out of its reach, as a robot process would, so that a full collection cannot "
                        "stall a step by 50-160 ms)")
    p.add_argument("--threads", type=int, default=1,
                   help="BLAS/torch threads during the run (default 1; 0 leaves the libraries' defaults)")
    p.add_argument("--no-codegen", action="store_true",
                   help="run the gradient-based solvers on the CasADi virtual machine (no compiled NLP)")
    p.add_argument("--out", default="runs/bench-speed", help="folder for bench_speed.json and bench_speed.png")
    p.add_argument("--json", action="store_true", help="print the JSON result instead of the table")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_bench_speed)
    return p
