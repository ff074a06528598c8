"""``riskmpc bench``: the benchmark command line (hooked into ``riskmpc.cli`` by ``add_bench_parser``).

    riskmpc bench --suite NAME[:key=value,...] [--data FILE...] --planners a,b,... --episodes N [--seed S]
                  [--backend local|ray] [--workers W] [--address ADDR] [--out DIR] [--json]
                  [--keep-logs N] [--no-plots] [--export csv|parquet] [--quiet]
    riskmpc bench --list

Examples::

    riskmpc bench --suite paper --planners mpc-none,mpc-cv,mpc-neural,dwa --episodes 200
    riskmpc bench --suite orca5 --planners mpc-cv,mppi,orca,social-force,dwa --episodes 200
    riskmpc bench --suite crossing:humans=10 --planners mpc-cv,mpc-cv:sampling --episodes 50 --workers 2
    riskmpc bench --suite replay --data ucy:students003 --planners mpc-cv,dwa --episodes 20
    riskmpc bench --suite orca5 --planners mpc-cv,my_robot.planning:MyPlanner --episodes 200 --export csv
    riskmpc bench --suite paper --planners mpc-cv --episodes 200 --backend ray --address auto

Running the same command again on the same ``--out`` resumes: only missing episodes are computed, then the
summary and report are rewritten for seeds S .. S+N-1.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

__all__ = ["add_bench_parser", "bench_report", "cmd_bench"]


def add_bench_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register the ``bench`` sub-command on an ``argparse`` sub-parser collection."""
    p = subparsers.add_parser(
        "bench",
        help="Monte Carlo benchmark of planners on a scenario suite (resumable; local pool or Ray)",
        description=__doc__.split("Examples::")[0].strip() if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--suite", help="built-in suite (see --list) or a suite .toml file, optionally with parameter"
                   " overrides NAME:key=value,... (e.g. crossing:humans=10,visible=true)")
    p.add_argument("--data", nargs="+", metavar="FILE",
                   help="ETH/UCY files for a replay suite ('ucy' = the six shipped UCY recordings, 'ucy:NAME')")
    p.add_argument("--planners", default="mpc-cv",
                   help="comma-separated planners: mpc-none, mpc-cv, mpc-neural (MPC ones with :lattice (default, the"
                   " crowd solver), :ipopt, :fatrop, :acados or :sampling), mppi (= mpc-cv:sampling), dwa, orca,"
                   " social-force, or a planner class of your own, package.module:ClassName (built as"
                   " ClassName(PlannerConfig), with plan() and reset()) (default: mpc-cv)")
    p.add_argument("--episodes", type=int, default=20, help="episodes per planner (default 20)")
    p.add_argument("--seed", type=int, default=0, help="base seed: episode i uses seed S + i (default 0)")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--workers", type=int, default=2,
                   help="local worker processes / CPUs of a local Ray (default 2; 1 = in this process)")
    p.add_argument("--address", help="Ray cluster address for --backend ray (default: start a local Ray)")
    p.add_argument("--out", help="output folder (default runs/bench/<suite>)")
    p.add_argument("--keep-logs", type=int, default=3, help="episode logs kept per planner for plots (default 3)")
    p.add_argument("--no-plots", action="store_true", help="write summary.json and report.md only")
    p.add_argument("--export", choices=["csv", "parquet"],
                   help="also write the episodes as one flat table, episodes.csv or episodes.parquet (metrics as "
                        "columns)")
    p.add_argument("--json", action="store_true", help="print the summary JSON to stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--list", action="store_true", help="list the built-in suites and exit")
    p.set_defaults(func=cmd_bench)
    return p


def _default_out(suite_name: str) -> Path:
    return Path("runs") / "bench" / re.sub(r"[^A-Za-z0-9_.=-]+", "_", suite_name)


def bench_report(out: str | Path, suite: Any, planners: list[str], seeds: list[int], *,
                 plots: bool = True, export: str | None = None) -> tuple[dict[str, Any], list[Path]]:
    """Summarize the stored episodes of (suite, planners, seeds) and write summary.json, report.md, plots, and
    with ``export`` ("csv" or "parquet") the episodes as one flat table (``riskmpc.bench.store.export_records``)."""
    from riskmpc.bench.report import write_report
    from riskmpc.bench.stats import summarize
    from riskmpc.bench.store import ResultStore, export_records

    out_dir = Path(out)
    with ResultStore(out_dir / "results.sqlite") as store:
        records = store.records(suite.name, planners, seeds)
    breakdown = None
    for key in ("movers", "humans", "pedestrians"):
        vals = {r.info.get(key) for r in records if isinstance(r.info.get(key), int | float)}
        if len(vals) > 2:
            breakdown = key
            break
    summary = summarize(records, planners, suite=suite.name, breakdown=breakdown)
    summary["seed_range"] = [seeds[0], seeds[-1]] if seeds else None
    summary["episodes_requested"] = len(seeds)
    if plots:
        import matplotlib

        if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "ps", "cairo"):
            matplotlib.use("Agg")
    written = write_report(out_dir, summary, records, suite_description=suite.description, plots=plots)
    if export:
        written.append(export_records(records, out_dir / f"episodes.{export}", export))
    return summary, written


def cmd_bench(args: argparse.Namespace) -> int:
    """Run (or resume) a benchmark and write its report; see the module docstring."""
    from riskmpc.bench.planners import check_available, parse_planners
    from riskmpc.bench.runner import run_benchmark
    from riskmpc.bench.suites import builtin_suites, load_suite, make_episode, parse_suite_arg

    info = sys.stderr if args.json else sys.stdout
    if args.list:
        for name, desc in builtin_suites().items():
            print(f"{name:20s} {desc}", file=info)
        return 0
    if not args.suite:
        raise ValueError("--suite is required (see riskmpc bench --list)")
    if args.episodes < 1:
        raise ValueError(f"--episodes must be at least 1, got {args.episodes}")
    name, overrides = parse_suite_arg(args.suite)
    suite = load_suite(name, overrides, args.data)
    specs = parse_planners(args.planners)
    check_available(specs, make_episode(suite, args.seed).scenario.planner)
    out = Path(args.out) if args.out else _default_out(suite.name)
    from riskmpc.bench.store import output_lock

    with output_lock(out):  # the run and its report: a second bench on this folder is refused meanwhile
        run = run_benchmark(
            suite, specs, args.episodes, out=out, seed=args.seed, backend=args.backend, workers=args.workers,
            address=args.address, keep_logs=args.keep_logs, progress=not args.quiet,
        )
        print(f"{len(run.completed)} episodes run, {run.skipped} already stored, {len(run.failures)} failed"
              f" in {run.wall_time:.1f} s -> {run.store_path}", file=info)
        for f in run.failures[:5]:
            last = f.error.strip().splitlines()[-1] if f.error.strip() else "?"
            print(f"  failed: {f.planner} seed {f.seed}: {last}", file=sys.stderr)
        summary, written = bench_report(out, suite, run.planners, run.seeds, plots=not args.no_plots,
                                        export=args.export)
    for p in written:
        print(f"wrote {p}", file=info)
    if args.json:
        print(json.dumps(summary, indent=2))
    return 1 if run.failures else 0

