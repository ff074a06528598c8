"""Leave-one-recording-out evaluation on the shipped UCY recordings (the acceptance test of the neural
predictor): for each held-out recording, train on the other five (plus optional simulated episodes),
evaluate on the held-out one at 0.4 s, 8 -> 12, side by side with constant velocity, both through the
planner's online calibration (``riskmpc.prediction.online``; the coverages without it beside).

    python -m riskmpc.bench.loo [--test NAME ...] [--arch gru] [--epochs 40] [--sim 0] [--seed 0]
                                     [--loss nll-ade] [--augment mixed] [--ensemble 4] [--json OUT.json]
                                     [--checkpoints DIR]

``--checkpoints DIR`` evaluates the models ``DIR/NAME.pt`` trained earlier without NAME instead of training.

Prints a Markdown table with the published reference numbers of ``riskmpc/data/ucy/SOURCE.md`` beside
ours (those were trained on four other scenes including ETH; UNIV there is students001 + students003).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from riskmpc.data.ethucy import UCY_NAMES, load_ucy
from riskmpc.prediction.evaluate import evaluate
from riskmpc.prediction.neural.predictor import NeuralPredictor
from riskmpc.prediction.neural.train import TrainConfig, train_model

__all__ = ["REFERENCE", "leave_one_out", "main", "markdown_table"]

DEFAULT_TESTS: tuple[str, ...] = ("crowds_zara01", "crowds_zara02", "students001")

# ADE/FDE (m) from SOURCE.md: constant velocity, Social-LSTM, SingularTrajectory (deterministic)
REFERENCE: dict[str, dict[str, tuple[float, float]]] = {
    "crowds_zara01": {"CV": (0.43, 0.96), "S-LSTM": (0.47, 1.00), "SingularTraj.": (0.44, 0.93)},
    "crowds_zara02": {"CV": (0.33, 0.73), "S-LSTM": (0.56, 1.17), "SingularTraj.": (0.35, 0.73)},
    "students001": {"CV": (0.52, 1.17), "S-LSTM": (0.67, 1.40), "SingularTraj.": (0.57, 1.12)},
    "students003": {"CV": (0.52, 1.17), "S-LSTM": (0.67, 1.40), "SingularTraj.": (0.57, 1.12)},
}


def leave_one_out(
    tests: Sequence[str] = DEFAULT_TESTS,
    config: TrainConfig | None = None,
    *,
    sim_episodes: int = 0,
    progress: bool = True,
    checkpoints: Path | None = None,
) -> list[dict[str, Any]]:
    """Train on the UCY recordings other than each test one (plus ``sim_episodes`` simulated ones) and
    evaluate on it with ``evaluate`` (0.4 s, 8 -> 12, online calibration on). Returns one result dict per test
    recording, with "test", "train_seconds", "training" (metadata) and the evaluation keys. ``checkpoints``: a
    directory of models ``NAME.pt`` trained without NAME, evaluated instead of training (train_seconds None)."""
    cfg = config or TrainConfig(dt=0.4, obs_length=8, pred_length=12)
    for t in tests:
        if t not in UCY_NAMES:
            raise ValueError(f"unknown UCY recording {t!r}; known: {', '.join(UCY_NAMES)}")
    recs = load_ucy()
    sims = []
    if sim_episodes:
        from riskmpc.world.recordings import simulated_recordings

        sims = simulated_recordings(sim_episodes, dt=cfg.dt, steps=int(round(60.0 / cfg.dt)),
                                    rng=np.random.default_rng(cfg.seed + 1))
    out = []
    for test in tqdm(list(tests), desc="leave-one-out", unit="fold", disable=not progress):
        train = [r for r in recs if r.name != test] + sims
        held = [r for r in recs if r.name == test]
        t0 = time.perf_counter()
        if checkpoints is not None:
            predictor = NeuralPredictor.from_checkpoint(Path(checkpoints) / f"{test}.pt")
            meta = predictor.metadata
            seconds = None
            seen = list(meta["training"].get("data", [])) + list(meta["training"].get("validation", []))
            if test in seen:
                raise ValueError(f"{Path(checkpoints) / f'{test}.pt'} has seen {test}: trained on {seen}")
        else:
            result = train_model(train, cfg, progress=progress)
            seconds = round(time.perf_counter() - t0, 1)
            predictor = NeuralPredictor(result.model, result.metadata)
            meta = result.metadata
        ev = evaluate(predictor, held, dt=cfg.dt, obs=cfg.obs_length, pred=cfg.pred_length, progress=progress)
        ev["test"] = test
        ev["train_seconds"] = seconds
        ev["training"] = {k: meta["training"].get(k) for k in ("validation", "best_epoch", "epochs_run")}
        ev["calibration"] = meta["calibration"]
        out.append(ev)
    return out


def markdown_table(results: Sequence[dict[str, Any]]) -> str:
    """The leave-one-out results as a Markdown table (model vs CV, with the published references)."""
    lines = [
        "| held out | samples | model ADE/FDE | CV (Kalman) ADE/FDE | CV (last vel.) ADE/FDE | ADE / FDE vs CV "
        "| model NLL | CV NLL | model cov68 / cov95, raw -> online | CV cov68 / cov95, raw -> online "
        "| published CV / S-LSTM / SingularTraj. |",
        "|---|---:|---|---|---|---|---:|---:|---|---|---|",
    ]
    for r in results:
        m, c, lv = r["model"], r["cv"], r["cv_last_velocity"]
        best_cv_ade = min(c["ade"], lv["ade"])
        best_cv_fde = min(c["fde"], lv["fde"])
        ref = REFERENCE.get(r["test"], {})
        ref_s = " / ".join(f"{a:.2f}/{b:.2f}" for a, b in ref.values()) if ref else "-"
        lines.append(
            f"| {r['test']} | {r['samples']} | {m['ade']:.3f}/{m['fde']:.3f} | {c['ade']:.3f}/{c['fde']:.3f} "
            f"| {lv['ade']:.3f}/{lv['fde']:.3f} "
            f"| {100 * (m['ade'] / best_cv_ade - 1):+.1f} % / {100 * (m['fde'] / best_cv_fde - 1):+.1f} % "
            f"| {m['nll']:.3f} | {c['nll']:.3f} | {_coverages(m)} | {_coverages(c)} | {ref_s} |"
        )
    lines.append("")
    lines.append("Coverage: of the 68 % / 95 % ellipses, without and with the planner's online calibration "
                 "(riskmpc.prediction.online, the 95 % level, the recording processed in time order). "
                 "NLL: with it.")
    lines.append("ADE/FDE vs CV: relative to the better of the two constant-velocity baselines. Published numbers "
                 "(SOURCE.md) were trained on four other scenes including ETH; their UNIV is students001+003.")
    return "\n".join(lines)


def _coverages(r: dict[str, Any]) -> str:
    now = f"{r['coverage_68']:.3f} / {r['coverage_95']:.3f}"
    raw = r.get("uncalibrated")
    return now if raw is None else f"{raw['coverage_68']:.3f} / {raw['coverage_95']:.3f} -> {now}"


def main(argv: Sequence[str] | None = None) -> int:
    d = TrainConfig()
    p = argparse.ArgumentParser(prog="python -m riskmpc.bench.loo", description=__doc__.splitlines()[0])
    p.add_argument("--test", nargs="+", default=list(DEFAULT_TESTS), choices=UCY_NAMES, metavar="NAME")
    p.add_argument("--arch", choices=("gru", "lstm", "mlp"), default=d.arch)
    p.add_argument("--epochs", type=int, default=d.epochs)
    p.add_argument("--sim", type=int, default=0, help="simulated episodes added to training")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--loss", choices=("nll-ade", "nll", "mse"), default=d.loss)
    p.add_argument("--augment", choices=("mixed", "rotate", "flip", "none"), default=d.augment)
    p.add_argument("--ensemble", type=int, default=d.ensemble)
    p.add_argument("--neighbours", type=int, default=d.neighbours)
    p.add_argument("--json", type=Path, default=None, help="also write the full results here")
    p.add_argument("--checkpoints", type=Path, default=None, metavar="DIR",
                   help="evaluate DIR/NAME.pt (trained without NAME) instead of training")
    a = p.parse_args(argv)
    try:
        cfg = TrainConfig(arch=a.arch, dt=0.4, obs_length=8, pred_length=12, epochs=a.epochs, seed=a.seed,
                          loss=a.loss, augment=a.augment, neighbours=a.neighbours, ensemble=a.ensemble)
        results = leave_one_out(a.test, cfg, sim_episodes=a.sim, checkpoints=a.checkpoints)
    except (ValueError, OSError) as exc:
        print(f"loo: error: {exc}", file=sys.stderr)
        return 2
    print(markdown_table(results))
    if a.json is not None:
        a.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
