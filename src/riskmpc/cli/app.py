"""Command line: a thin layer over the library.

    riskmpc [--version] [--log-level debug|info|warning|error] COMMAND ...
    riskmpc run SCENARIO [--out DIR] [--seed N] [--solver lattice|ipopt|fatrop|acados|sampling]
                         [--predictor cv|none|neural] [--no-animation] [--quiet]
    riskmpc scenarios
    riskmpc train ...            (see riskmpc.cli.predict)
    riskmpc predict-eval ...
    riskmpc bench ...            (see riskmpc.bench.commands)
    riskmpc bench-speed ...      (see riskmpc.bench.speed)
    riskmpc soak ...             (see riskmpc.bench.soak)
    riskmpc replay-bag ...       (see riskmpc.ros.commands)
    riskmpc record-bag ...
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

from riskmpc import __version__
from riskmpc.config import ConfigError
from riskmpc.scenario import builtin_scenarios, load_config

__all__ = ["main"]

#: the command line's stderr handler of the riskmpc logger (a library user's process has none)
_STDERR = logging.StreamHandler(sys.stderr)
_STDERR.setFormatter(logging.Formatter("riskmpc: %(levelname)s: %(message)s"))


def _cmd_scenarios(args: argparse.Namespace) -> int:
    for name, desc in builtin_scenarios().items():
        print(f"{name:16s} {desc}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    try:
        import matplotlib
    except ImportError:
        raise ValueError("riskmpc run draws the paper's figures: pip install 'riskmpc[viz]'") from None

    matplotlib.use("Agg")
    from riskmpc.metrics import compute_metrics, format_final_metrics
    from riskmpc.planning.planner import Planner
    from riskmpc.world.simulator import run_episode

    overrides: dict[str, Any] = {}
    if args.seed is not None:
        overrides["seed"] = args.seed
    planner_over: dict[str, Any] = {}
    if args.solver:
        planner_over["solver"] = {"type": args.solver}
    if args.predictor:
        planner_over["predictor"] = {"type": args.predictor}
        if args.model:
            planner_over["predictor"]["model"] = args.model
    if planner_over:
        overrides["planner"] = planner_over
    cfg = load_config(args.scenario, overrides)
    out = Path(args.out or f"runs/{cfg.name}")
    out.mkdir(parents=True, exist_ok=True)
    planner = Planner(cfg.planner)
    t0 = time.perf_counter()
    log = run_episode(cfg, planner, progress=not args.quiet, snapshot=planner.risk_snapshot)
    wall = time.perf_counter() - t0
    metrics = compute_metrics(log)
    print(format_final_metrics(metrics))
    print(f"Wall time                        = {wall:.1f} s")
    result = metrics.to_dict()
    result["wall_time_s"] = wall
    result["solver"] = cfg.planner.solver.type
    result["predictor"] = cfg.planner.predictor.type
    (out / "metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "config.json").write_text(json.dumps(cfg.model_dump(mode="json"), indent=2) + "\n")
    log.save(out / "episode.npz")
    from riskmpc.viz.figures import save_all_figures

    written = save_all_figures(log, out)
    if not args.no_animation:
        from riskmpc.viz.animation import animate

        written.append(animate(log, out / "animation.mp4", every=args.anim_every, progress=not args.quiet))
    print(f"Wrote {out / 'metrics.json'}, {out / 'config.json'}, {out / 'episode.npz'}")
    for p in written:
        print(f"      {p}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="riskmpc", description="Risk-aware MPC with learned obstacle prediction")
    parser.add_argument("--version", action="version", version=f"riskmpc {__version__}")
    parser.add_argument("--log-level", choices=["debug", "info", "warning", "error"], default="warning",
                        help="messages of the riskmpc logger shown on stderr (default warning: fallbacks)")
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a scenario in closed loop: metrics, figures, animation")
    run.add_argument("scenario", help="a built-in scenario name (see `riskmpc scenarios`) or a .toml/.yaml file")
    run.add_argument("--out", help="output folder (default runs/<scenario>)")
    run.add_argument("--seed", type=int, help="override the scenario's seed")
    run.add_argument("--solver", choices=["lattice", "ipopt", "fatrop", "acados", "sampling"])
    run.add_argument("--predictor", choices=["cv", "none", "neural"])
    run.add_argument("--model", help="checkpoint for --predictor neural (default: the shipped planner model)")
    run.add_argument("--no-animation", action="store_true", help="skip the animation")
    run.add_argument("--anim-every", type=int, default=2, help="animate every n-th step (default 2)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=_cmd_run)

    sc = sub.add_parser("scenarios", help="list the built-in scenarios")
    sc.set_defaults(func=_cmd_scenarios)

    from riskmpc.bench.commands import add_bench_parser
    from riskmpc.bench.soak import add_soak_parser
    from riskmpc.bench.speed import add_bench_speed_parser
    from riskmpc.cli.predict import add_predict_eval_parser, add_train_parser
    from riskmpc.ros.commands import add_ros_parsers

    add_train_parser(sub)
    add_predict_eval_parser(sub)
    add_bench_parser(sub)
    add_bench_speed_parser(sub)
    add_soak_parser(sub)
    add_ros_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    log = logging.getLogger("riskmpc")
    if _STDERR not in log.handlers:
        log.addHandler(_STDERR)
    log.setLevel(args.log_level.upper())
    try:
        return int(args.func(args))
    except (ConfigError, ValueError, FileNotFoundError) as exc:
        print(f"riskmpc: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
