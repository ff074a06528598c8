"""The benchmark report: ``summary.json``, a Markdown report with tables, and plots.

Files written into the output folder:

* ``summary.json`` -- ``riskmpc.bench.stats.summarize`` (rates with Wilson intervals, metric means with
  bootstrap intervals, paired differences, optional breakdown).
* ``report.md`` -- the tables: outcome rates; metric means; paired differences of each reference planner
  against every other one (the riskmpc planners that ran, ``mpc-neural`` first, or else the first planner);
  the breakdown (e.g. by number of movers).
* ``rates.png`` -- success / collision / timeout rates per planner with their 95 % intervals.
* ``metrics.png`` -- per-episode distributions (box plots) of the metrics, per planner.
* ``trajectories_<planner>.png`` -- the saved example episodes of each planner (Fig. 4 of
  ``riskmpc.viz.figures``).

Plots use Matplotlib's object API (no pyplot state, any backend).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from riskmpc.bench.stats import METRICS, RATES, episode_values
from riskmpc.bench.store import EpisodeRecord

__all__ = ["format_markdown", "write_report"]

_LABELS = {
    "time_to_goal": "time to goal [s]",
    "L": "path length L [m]",
    "J_ISE": "J_ISE",
    "J_IAE": "J_IAE",
    "J_u": "J_u",
    "J_du": "J_du",
    "d_min": "d_min [m]",
    "C_bar": "C_bar",
    "solve_p50_ms": "solve p50 [ms]",
    "solve_p99_ms": "solve p99 [ms]",
}


def _num(v: Any, fmt: str = ".3g") -> str:
    if v is None:
        return "n/a"
    f = float(v)
    if not math.isfinite(f):
        return "n/a"
    return format(f, fmt)


def _rate(entry: dict[str, Any], rate: str) -> str:
    r = entry.get(f"{rate}_rate")
    lo, hi = entry.get(f"{rate}_rate_ci", [None, None])
    if r is None:
        return "n/a"
    lo_s = _num(None if lo is None else 100 * lo, ".1f")
    hi_s = _num(None if hi is None else 100 * hi, ".1f")
    return f"{100 * r:.1f} % [{lo_s}, {hi_s}]"


def _mean(m: dict[str, Any], signed: bool = False) -> str:
    if m.get("mean") is None:
        return "n/a"
    lo, hi = m.get("ci", [None, None])
    fmt = "+.3g" if signed else ".3g"
    return f"{_num(m['mean'], fmt)} [{_num(lo, fmt)}, {_num(hi, fmt)}]"


def _references(planners: Sequence[str]) -> list[str]:
    """The planners the report compares with every other one: the riskmpc MPC planners that ran (the paper's
    method ``mpc-neural`` first, then the others, e.g. the default ``mpc-cv``), or else the first planner."""
    mpc = [p for p in planners if p.startswith("mpc-")]
    if not mpc:
        return [planners[0]]
    return [p for p in mpc if p.startswith("mpc-neural")] + [p for p in mpc if not p.startswith("mpc-neural")]


def format_markdown(summary: dict[str, Any], suite_description: str = "") -> str:
    """The Markdown report of a summary (see the module docstring)."""
    planners = list(summary["planners"])
    conf = int(round(100 * summary.get("confidence", 0.95)))
    lines = [f"# Benchmark: suite `{summary.get('suite')}`", ""]
    if suite_description:
        lines += [suite_description.strip(), ""]
    seeds = summary.get("seed_range")
    if seeds:
        lines += [f"Seeds {seeds[0]}..{seeds[1]} (paired: episode i of every planner uses seed {seeds[0]} + i).", ""]
    lines += [
        f"## Outcomes ({conf} % Wilson intervals)",
        "",
        "| planner | episodes | success | collision | timeout | wall time / episode [s] |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for p in planners:
        e = summary["planners"][p]
        lines.append(f"| {p} | {e['episodes']} | {_rate(e, 'success')} | {_rate(e, 'collision')} | "
                     f"{_rate(e, 'timeout')} | {_mean(e['wall_time_s'])} |")
    lines += [
        "",
        f"## Metrics (means, {conf} % bootstrap intervals)",
        "",
        "Time to goal, L, J_ISE, J_IAE, J_u and J_du over the successful episodes; d_min, C_bar and solve times"
        " (per-episode p50/p99) over all episodes.",
        "",
        "| planner | " + " | ".join(_LABELS[k] for k in METRICS) + " |",
        "|---|" + "---:|" * len(METRICS),
    ]
    for p in planners:
        ms = summary["planners"][p]["metrics"]
        lines.append(f"| {p} | " + " | ".join(_mean(ms[k]) for k in METRICS) + " |")
    pairs = summary.get("paired", [])
    for ref in _references(planners) if pairs else []:
        lines += [
            "",
            f"## Paired differences: `{ref}` minus each other planner (common seeds, {conf} % bootstrap)",
            "",
            "Rates in percentage points. An interval that excludes 0 is a difference the episodes resolve.",
            "",
            "| vs | seeds | success | collision | timeout | " + " | ".join(_LABELS[k] for k in METRICS) + " |",
            "|---|---:|---:|---:|---:|" + "---:|" * len(METRICS),
        ]
        for pr in pairs:
            if ref not in (pr["a"], pr["b"]):
                continue
            sign = 1.0 if pr["a"] == ref else -1.0
            other = pr["b"] if pr["a"] == ref else pr["a"]

            def flip(m: dict[str, Any], scale: float = 1.0, sign: float = sign) -> dict[str, Any]:
                if m.get("mean") is None:
                    return m
                lo, hi = m["ci"]
                vals = [sign * scale * v if v is not None else None for v in (m["mean"], lo, hi)]
                if sign < 0:
                    vals[1], vals[2] = vals[2], vals[1]
                return {"mean": vals[0], "ci": [vals[1], vals[2]], "n": m.get("n")}

            rates = " | ".join(_mean(flip(pr["rates"][f"{r}_rate"], 100.0), signed=True) for r in RATES)
            mets = " | ".join(_mean(flip(pr["metrics"][k]), signed=True) for k in METRICS)
            lines.append(f"| {other} | {pr['common_seeds']} | {rates} | {mets} |")
    bd = summary.get("breakdown")
    if bd and bd.get("bins"):
        lines += ["", f"## Success / collision rate by `{bd['key']}`", "",
                  "| planner | " + " | ".join(f"{lo:.0f}-{hi:.0f}" for lo, hi in bd["bins"]) + " |",
                  "|---|" + "---:|" * len(bd["bins"])]
        for p, rows in bd["planners"].items():
            cells = []
            for row in rows:
                if not row["episodes"]:
                    cells.append("-")
                else:
                    cells.append(f"{100 * row['success_rate']:.0f} % / {100 * row['collision_rate']:.0f} %"
                                 f" (n={row['episodes']})")
            lines.append(f"| {p} | " + " | ".join(cells) + " |")
    lines += ["", "Plots: `rates.png`, `metrics.png`, `trajectories_<planner>.png`.", ""]
    return "\n".join(lines)


def _rates_figure(summary: dict[str, Any]) -> Any:
    from matplotlib.figure import Figure

    planners = list(summary["planners"])
    fig = Figure(figsize=(max(6.0, 1.6 * len(planners) + 2), 4.2), layout="constrained")
    ax = fig.add_subplot()
    width = 0.8 / len(RATES)
    colors = {"success": "tab:green", "collision": "tab:red", "timeout": "tab:gray"}
    x = np.arange(len(planners))
    for i, rate in enumerate(RATES):
        vals, lo, hi = [], [], []
        for p in planners:
            e = summary["planners"][p]
            v = e.get(f"{rate}_rate")
            ci = e.get(f"{rate}_rate_ci", [None, None])
            vals.append(np.nan if v is None else 100 * v)
            lo.append(0.0 if v is None or ci[0] is None else 100 * (v - ci[0]))
            hi.append(0.0 if v is None or ci[1] is None else 100 * (ci[1] - v))
        ax.bar(x + (i - 1) * width, vals, width, yerr=[lo, hi], capsize=3, label=rate, color=colors[rate])
    ax.set_xticks(x, planners, rotation=20)
    ax.set_ylabel("episodes [%]")
    ax.set_ylim(0, 105)
    ax.set_title(f"Outcomes on `{summary.get('suite')}` (95 % Wilson intervals)")
    ax.legend()
    return fig


def _metrics_figure(records: Sequence[EpisodeRecord], planners: Sequence[str]) -> Any:
    from matplotlib.figure import Figure

    cols = 3
    rows = int(math.ceil(len(METRICS) / cols))
    fig = Figure(figsize=(4.2 * cols, 3.2 * rows), layout="constrained")
    per = {p: [episode_values(r) for r in records if r.planner == p] for p in planners}
    for i, key in enumerate(METRICS):
        ax = fig.add_subplot(rows, cols, i + 1)
        data = [[x for x in (v[key] for v in per[p]) if x is not None] for p in planners]
        keep = [k for k, d in enumerate(data) if d]
        if keep:
            ax.boxplot([data[k] for k in keep], showmeans=True)
            ax.set_xticks(range(1, len(keep) + 1), [planners[k] for k in keep], rotation=25, fontsize=7)
        ax.set_title(_LABELS[key], fontsize=9)
    return fig


def _trajectory_figure(paths: Sequence[Path], planner: str) -> Any:
    from matplotlib.figure import Figure

    from riskmpc.log import EpisodeLog
    from riskmpc.viz.figures import plot_trajectories

    fig = Figure(figsize=(5.0 * len(paths), 5.0), layout="constrained")
    for i, path in enumerate(paths):
        ax = fig.add_subplot(1, len(paths), i + 1)
        log = EpisodeLog.load(path)
        plot_trajectories(log, ax=ax)
        ax.set_title(f"{planner}, seed {log.meta.get('seed')}: {log.outcome}", fontsize=9)
        legend = ax.get_legend()
        if legend is not None and i > 0:
            legend.remove()
    return fig


def write_report(
    out: str | Path,
    summary: dict[str, Any],
    records: Sequence[EpisodeRecord],
    *,
    suite_description: str = "",
    plots: bool = True,
    dpi: int = 110,
) -> list[Path]:
    """Write summary.json, report.md and (``plots``) the figures into ``out``; returns the paths written."""
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    p = out_dir / "summary.json"
    p.write_text(json.dumps(summary, indent=2) + "\n")
    written.append(p)
    p = out_dir / "report.md"
    p.write_text(format_markdown(summary, suite_description))
    written.append(p)
    if not plots:
        return written
    planners = list(summary["planners"])
    fig = _rates_figure(summary)
    p = out_dir / "rates.png"
    fig.savefig(p, dpi=dpi)
    written.append(p)
    fig = _metrics_figure(records, planners)
    p = out_dir / "metrics.png"
    fig.savefig(p, dpi=dpi)
    written.append(p)
    for name in planners:
        paths = []
        for r in sorted((r for r in records if r.planner == name and r.log), key=lambda r: r.seed):
            path = Path(str(r.log))
            path = path if path.is_absolute() else out_dir / path
            if path.is_file():
                paths.append(path)
        if not paths:
            continue
        fig = _trajectory_figure(paths[:3], name)
        p = out_dir / f"trajectories_{name.replace(':', '_')}.png"
        fig.savefig(p, dpi=dpi)
        written.append(p)
    return written
