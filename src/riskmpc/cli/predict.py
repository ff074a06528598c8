"""Command-line front ends of training and evaluation, for ``riskmpc train`` and ``riskmpc predict-eval``.

``add_train_parser(subparsers)`` and ``add_predict_eval_parser(subparsers)`` register the subcommands on
an ``argparse`` sub-parser collection and set ``func`` to a function ``(args) -> int`` (exit code).
Errors (bad data, bad checkpoint, bad values) print one line ``riskmpc <cmd>: error: ...`` to stderr
and return 2. ``python -m riskmpc.cli.predict train|predict-eval ...`` runs them stand-alone.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["add_predict_eval_parser", "add_train_parser", "main", "run_predict_eval", "run_train"]


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def _int_at_least(text: str, low: int, what: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < low:
        raise argparse.ArgumentTypeError(f"expected a {what} integer, got {text!r}")
    return v


def _positive_int(text: str) -> int:
    return _int_at_least(text, 1, "positive")


def _nonneg_int(text: str) -> int:
    return _int_at_least(text, 0, "non-negative")


def _fail(cmd: str, exc: BaseException) -> int:
    msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    print(f"riskmpc {cmd}: error: {msg}", file=sys.stderr)
    return 2


# --------------------------------------------------------------------------- train
def add_train_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``train``: riskmpc train --data PATH... [--sim N] [--crowd SUITE... [--crowd-episodes N]]
    [--arch gru|lstm|mlp] [--dt S]
    [--obs H] [--pred N] [--epochs E] [--seed N] --out MODEL [--loss L] [--augment A] [--ensemble M]."""
    p = subparsers.add_parser(
        "train",
        help="train a neural obstacle predictor on ETH/UCY files and/or simulated episodes",
        description="Train a neural obstacle predictor (eq. (10)-(14)) and write a calibrated checkpoint. "
        "The validation set is split off by recording, never by window.",
    )
    p.add_argument("--data", nargs="+", default=[], metavar="PATH",
                   help="ETH/UCY text files; 'ucy' = the six shipped UCY recordings, 'ucy:NAME[,NAME]' some of them")
    p.add_argument("--sim", type=_nonneg_int, default=0, metavar="N",
                   help="add N simulated episodes of the world's obstacle behaviours (default 0)")
    p.add_argument("--crowd", nargs="+", default=[], metavar="SUITE",
                   help="add episodes of these crowd suites' simulated people (riskmpc bench --list: crossing*, "
                        "orca*, mixed; the robot invisible), seeds from 5000 on, 60 s each")
    p.add_argument("--crowd-episodes", type=_nonneg_int, default=12, metavar="N",
                   help="episodes per --crowd suite (default 12)")
    p.add_argument("--arch", choices=("gru", "lstm", "mlp"), default="gru", help="architecture (default gru)")
    p.add_argument("--dt", type=_positive_float, default=0.4, metavar="S", help="model time step in s (default 0.4)")
    p.add_argument("--obs", type=_positive_int, default=8, metavar="H", help="observed positions h (default 8)")
    p.add_argument("--pred", type=_positive_int, default=12, metavar="N", help="predicted steps N_p (default 12)")
    p.add_argument("--epochs", type=_positive_int, default=30, metavar="E", help="maximum epochs (default 30)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (default 0)")
    p.add_argument("--out", required=True, metavar="MODEL", help="checkpoint file to write (.pt)")
    # beyond the flags: the recipe (defaults are the tested benchmark recipe)
    p.add_argument("--loss", choices=("nll-ade", "nll", "mse"), default="nll-ade",
                   help="nll-ade (default): mean by displacement, covariance by Gaussian NLL; nll; mse (eq. 13)")
    p.add_argument("--augment", choices=("mixed", "rotate", "flip", "none"), default="mixed",
                   help="rotate: random rotations + mirrors; flip: mirrors only (keeps scene axes); "
                   "mixed (default): ensemble members alternate flip/rotate")
    p.add_argument("--ensemble", type=_positive_int, default=4, metavar="M", help="ensemble members (default 4)")
    p.set_defaults(func=run_train)
    return p


def run_train(args: argparse.Namespace) -> int:
    """Body of ``riskmpc train``; returns the exit code."""
    try:
        import numpy as np

        try:
            import torch  # noqa: F401
        except ImportError:
            raise ValueError("training needs torch: pip install 'riskmpc[train]' (these machines: first "
                             "pip install torch==2.13.0, the CPU build)") from None
        from riskmpc.data.ethucy import load_recordings
        from riskmpc.prediction.neural.checkpoint import save_checkpoint
        from riskmpc.prediction.neural.train import TrainConfig, train_model

        if not args.data and not args.sim and not (args.crowd and args.crowd_episodes):
            raise ValueError("give training data: --data PATH..., --sim N and/or --crowd SUITE...")
        if args.obs < 2:
            raise ValueError(f"--obs must be >= 2 (a displacement needs two positions), got {args.obs}")
        recs = load_recordings(args.data) if args.data else []
        if args.sim:
            from riskmpc.world.recordings import simulated_recordings

            steps = max(int(round(60.0 / args.dt)), args.obs + args.pred)
            recs += simulated_recordings(
                args.sim, dt=args.dt, steps=steps, rng=np.random.default_rng(args.seed + 1)
            )
        if args.crowd and args.crowd_episodes:
            from riskmpc.bench.recordings import crowd_recordings
            from riskmpc.bench.suites import load_suite

            for k, name in enumerate(args.crowd):
                recs += crowd_recordings(load_suite(name), args.crowd_episodes, duration=60.0,
                                         rng=np.random.default_rng([args.seed, k]))
        # windows start every ~0.4 s whatever dt: at 0.15 s stride-1 windows are near-duplicates
        stride = max(1, int(round(0.4 / args.dt)))
        cfg = TrainConfig(arch=args.arch, dt=args.dt, obs_length=args.obs, pred_length=args.pred,
                          epochs=args.epochs, seed=args.seed, loss=args.loss, augment=args.augment,
                          ensemble=args.ensemble, stride=stride)
        t0 = time.perf_counter()
        result = train_model(recs, cfg, progress=True)
        meta = result.metadata
        meta["training"]["command"] = " ".join(["riskmpc", "train", *_train_argv(args)])
        meta["training"]["seconds"] = round(time.perf_counter() - t0, 1)
        path = save_checkpoint(args.out, result.model, meta)
        from riskmpc.prediction.neural.inference import NumpyEnsemble
        from riskmpc.prediction.neural.predictor import NeuralPredictor

        if NumpyEnsemble.supports(result.model):  # the weights a planner loads without torch, next to it
            weights = NeuralPredictor(result.model, meta).save_weights(Path(path).with_suffix(".npz"))
            print(f"wrote {weights}: the weights for planning without torch (predictor.model = this file)")
        cal = meta["calibration"]
        tr = meta["training"]
        print(
            f"wrote {path}: {args.arch}, dt={args.dt} s, h={args.obs}, N_p={args.pred}; "
            f"{tr['train_windows']} training / {tr['val_windows']} validation windows; best epoch "
            f"{tr['best_epoch']}/{tr['epochs_run']}, validation loss {tr['best_val_loss']:.4f}; "
            f"95% coverage on {', '.join(cal['fitted_on'][:3])}{'...' if len(cal['fitted_on']) > 3 else ''}: "
            f"{cal['coverage_before']:.3f} -> {cal['coverage_after']:.3f} after calibration"
        )
        return 0
    except (ValueError, OSError) as exc:
        return _fail("train", exc)


def _train_argv(args: argparse.Namespace) -> list[str]:
    out = []
    if args.data:
        out += ["--data", *args.data]
    if args.sim:
        out += ["--sim", str(args.sim)]
    if args.crowd:
        out += ["--crowd", *args.crowd, "--crowd-episodes", str(args.crowd_episodes)]
    out += ["--arch", args.arch, "--dt", str(args.dt), "--obs", str(args.obs), "--pred", str(args.pred),
            "--epochs", str(args.epochs), "--seed", str(args.seed), "--loss", args.loss,
            "--augment", args.augment, "--ensemble", str(args.ensemble), "--out", str(args.out)]
    return out


# --------------------------------------------------------------------------- predict-eval
def add_predict_eval_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``predict-eval``: riskmpc predict-eval --data FILE... [--model PATH] [--dt 0.4]
    [--obs 8] [--pred 12] [--no-online-calibration] [--json]."""
    p = subparsers.add_parser(
        "predict-eval",
        help="evaluate a predictor against constant velocity on ETH/UCY files",
        description="ADE, FDE, Gaussian NLL and 68/95 %% ellipse coverage of a neural predictor and of the "
        "constant-velocity baseline, with the standard windowing protocol (stride 1), each recording processed in "
        "time order through the online calibration the planner uses (riskmpc.prediction.online).",
    )
    p.add_argument("--data", nargs="+", required=True, metavar="FILE",
                   help="ETH/UCY text files ('ucy' / 'ucy:NAME' for the shipped UCY recordings)")
    p.add_argument("--model", default=None, metavar="PATH",
                   help="checkpoint (default: the shipped model for the protocol's dt; 'benchmark'/'planner')")
    p.add_argument("--dt", type=_positive_float, default=0.4, metavar="S", help="time step in s (default 0.4)")
    p.add_argument("--obs", type=_positive_int, default=8, metavar="H", help="observed steps (default 8)")
    p.add_argument("--pred", type=_positive_int, default=12, metavar="N", help="predicted steps (default 12)")
    p.add_argument("--no-online-calibration", dest="online", action="store_false",
                   help="evaluate the raw predictors, without the planner's online covariance calibration")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(func=run_predict_eval)
    return p


def _table(result: dict[str, Any]) -> str:
    m, c = result["model"], result["cv"]
    lines = [
        f"{result['samples']} samples from {', '.join(result['files'])} "
        f"(dt={result['dt']} s, {result['obs']} observed -> {result['pred']} predicted)",
        f"{'':>14} {'ADE m':>8} {'FDE m':>8} {'NLL':>8} {'cov68':>7} {'cov95':>7}",
    ]
    for label, r in (("model " + str(m["name"]), m), ("cv (Kalman)", c)):
        lines.append(
            f"{label[:14]:>14} {r['ade']:8.3f} {r['fde']:8.3f} {r['nll']:8.3f} "
            f"{r['coverage_68']:7.3f} {r['coverage_95']:7.3f}"
        )
    lv = result["cv_last_velocity"]
    lines.append(f"{'cv (last vel.)':>14} {lv['ade']:8.3f} {lv['fde']:8.3f}")
    if m.get("fallback_fraction"):
        lines.append(f"model fell back to constant velocity for {100 * m['fallback_fraction']:.1f} % of samples")
    if result.get("online_calibration"):
        level = result["online_calibration"]["level"]
        lines.append(f"coverages with online calibration at the {100 * level:g} % level; without it: " + ", ".join(
            f"{label} {r['uncalibrated']['coverage_68']:.3f} / {r['uncalibrated']['coverage_95']:.3f}"
            for label, r in (("model", m), ("cv", c))))
    lines.append(f"{'per step:':<18}" + " ".join(f"{i + 1:>6d}" for i in range(result["pred"])))
    for key in ("ade", "coverage_68", "coverage_95"):
        for label, r in (("model", m), ("cv", c)):
            vals = " ".join(f"{v:6.3f}" for v in r["per_step"][key])
            lines.append(f"{label + ' ' + key:<18}{vals}")
    return "\n".join(lines)


def run_predict_eval(args: argparse.Namespace) -> int:
    """Body of ``riskmpc predict-eval``; returns the exit code."""
    try:
        from riskmpc.prediction.evaluate import evaluate

        result = evaluate(args.model, args.data, dt=args.dt, obs=args.obs, pred=args.pred,
                          progress=not args.json, online=args.online)
    except (ValueError, OSError) as exc:
        return _fail("predict-eval", exc)
    if args.json:
        print(json.dumps(result))
    else:
        print(_table(result))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry point: ``python -m riskmpc.cli.predict train|predict-eval ...``."""
    parser = argparse.ArgumentParser(prog="riskmpc")
    sub = parser.add_subparsers(dest="command", required=True)
    add_train_parser(sub)
    add_predict_eval_parser(sub)
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
