"""The benchmark: suites, planner names, results store and resume, backends, statistics, report, CLI."""

from __future__ import annotations

import argparse
import json
import math
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from riskmpc.bench.commands import add_bench_parser
from riskmpc.bench.planners import parse_planner, parse_planners
from riskmpc.bench.runner import run_benchmark
from riskmpc.bench.stats import (
    bootstrap_mean,
    classify,
    episode_values,
    paired_difference,
    summarize,
    wilson_interval,
)
from riskmpc.bench.store import EpisodeRecord, ResultStore, StoreError
from riskmpc.bench.suites import builtin_suites, load_suite, make_episode, parse_suite_arg
from riskmpc.config import ConfigError
from tests.helpers import write_tiny_suite


def _untimed(metrics):
    return {k: v for k, v in metrics.items() if k not in ("solve_time_ms", "total_time_ms")}


def _tiny(tmp_path, steps=3):
    return load_suite(write_tiny_suite(tmp_path, steps=steps))


# --------------------------------------------------------------------------- suites
@pytest.mark.parametrize("name", ["paper", "dense", "crossing", "crossing10-visible", "replay", "orca5",
                                  "orca10-visible", "orca20", "orca-square10", "mixed"])
def test_suite_generators_are_deterministic_per_seed(name):
    suite = load_suite(name)
    a, b, c = make_episode(suite, 5), make_episode(suite, 5), make_episode(suite, 6)
    assert a.scenario.model_dump_json() == b.scenario.model_dump_json()
    assert a.info == b.info
    assert a.scenario.seed == 5 and a.scenario.steps == suite.steps and a.scenario.stop_at_goal
    if a.obstacles is not None:
        np.testing.assert_array_equal(a.obstacles.positions, b.obstacles.positions)
        same = a.obstacles.positions.shape == c.obstacles.positions.shape and np.array_equal(
            a.obstacles.positions, c.obstacles.positions, equal_nan=True)
        assert not same
    else:
        assert a.scenario.model_dump_json() != c.scenario.model_dump_json()


def test_paper_suite_follows_its_parameters():
    suite = load_suite("paper")
    corners = {(1.4, 1.4), (18.6, 1.4), (18.6, 18.6), (1.4, 18.6)}
    kinds = set()
    for seed in range(12):
        ep = make_episode(suite, seed)
        w = ep.scenario.world
        assert 4 <= len(w.moving_obstacles) <= 10 and 2 <= len(w.static_obstacles) <= 5
        start, goal = tuple(round(v, 6) for v in w.robot.initial_state[:2]), tuple(round(v, 6) for v in w.goal)
        assert start in corners and goal in corners
        assert math.hypot(start[0] - goal[0], start[1] - goal[1]) == pytest.approx(17.2 * math.sqrt(2))
        kinds |= {m.kind for m in w.moving_obstacles}
        assert ep.scenario.planner.grid.size == w.size
    assert kinds <= {"waypoints", "sinusoid", "stop_and_go", "orbit"} and len(kinds) >= 3
    dense = make_episode(load_suite("dense"), 0)
    assert 20 <= len(dense.scenario.world.moving_obstacles) <= 50


def test_paper_suite_movers_stay_pedestrian_speed():
    """Every mover of the paper suite, noise off, moves at most 1.25 x its 0.4-0.8 m/s base speed (a weave's
    lateral motion included), i.e. slower than the robot's v_max = 1.25 m/s: no episode is lost by design."""
    from riskmpc.world.obstacles import sample_trajectories

    suite = load_suite("paper")
    for seed in range(25):
        w = make_episode(suite, seed).scenario.world
        specs = [m.model_dump() | {"noise_std": 0.0} for m in w.moving_obstacles]
        pos = sample_trajectories(specs, w.size, "none", 0.05, 600, np.random.default_rng(0))
        speed = np.hypot(*np.diff(pos, axis=0).transpose(2, 0, 1)) / 0.05
        assert speed.max() <= 1.25 * 0.8 + 0.02, (seed, speed.max(axis=0))


def test_crossing_suite_puts_the_robot_across_the_circle():
    ep = make_episode(load_suite("crossing10"), 0)
    w = ep.scenario.world
    assert ep.obstacles.num_obstacles == 10 and not ep.obstacles.robot_visible
    c = np.array(w.size) / 2
    assert np.hypot(*(np.array(w.robot.initial_state[:2]) - c)) == pytest.approx(4.0)
    assert np.hypot(*(np.array(w.goal) - c)) == pytest.approx(4.0)
    assert make_episode(load_suite("crossing-visible"), 0).obstacles.robot_visible


CROWDNAV_SUITES = {  # name: (humans, rule, robot visible)
    "orca5": (5, "circle", False), "orca5-visible": (5, "circle", True), "orca10": (10, "circle", False),
    "orca10-visible": (10, "circle", True), "orca20": (20, "circle", False),
    "orca-square5": (5, "square", False), "orca-square10": (10, "square", False),
}


@pytest.mark.parametrize("name", sorted(CROWDNAV_SUITES))
def test_orca_suites_follow_crowdnavs_protocol(name):
    from riskmpc.world.orca import OrcaCrowd

    humans, rule, visible = CROWDNAV_SUITES[name]
    suite = load_suite(name)
    assert suite.generator == "orca" and suite.parsed_params.rule == rule
    assert suite.steps == math.ceil(25.0 / 0.15) == 167  # CrowdNav's 25 s time limit at dt = 0.15 s
    for seed in (0, 1):
        ep = make_episode(suite, seed)
        w = ep.scenario.world
        assert w.dt == ep.scenario.planner.dt == 0.15
        assert w.goal_tolerance == w.robot.radius == 0.3  # CrowdNav: success within the robot radius
        c = np.array(w.size) / 2
        np.testing.assert_allclose(np.array(w.robot.initial_state[:3]) - [*c, 0.0], [0.0, -4.0, math.pi / 2])
        np.testing.assert_allclose(np.array(w.goal) - c, [0.0, 4.0])
        crowd = ep.obstacles
        assert isinstance(crowd, OrcaCrowd) and crowd.robot_visible is visible
        assert crowd.num_obstacles == humans and ep.info["humans"] == humans
        np.testing.assert_allclose(crowd.radii, 0.3)
        np.testing.assert_allclose(crowd.preferred_speeds, 1.0)
        p = crowd.params
        assert (p.neighbor_dist, p.max_neighbors, p.time_horizon, p.time_horizon_obst, p.radius_padding) == (
            10.0, 10, 5.0, 5.0, 0.01)
        rel_s, rel_g = crowd.positions - c, crowd.goals - c
        if rule == "circle":
            np.testing.assert_allclose(rel_g, -rel_s)  # antipodal goals
            assert np.all(np.abs(np.hypot(*rel_s.T) - 4.0) <= 0.5 * math.sqrt(2) + 1e-9)
        else:
            assert np.all(np.abs(rel_s) <= 5.0) and np.all(np.sign(rel_s[:, 0]) == -np.sign(rel_g[:, 0]))
        # the rejection rule: circle starts keep 0.8 m from the robot's start and goal; square starts from
        # the robot's start and square goals from its goal (CrowdNav checks nothing else)
        assert np.hypot(*(crowd.positions - w.robot.initial_state[:2]).T).min() >= 0.8 - 1e-9
        assert np.hypot(*(crowd.goals - w.goal).T).min() >= 0.8 - 1e-9
        if rule == "circle":
            assert np.hypot(*(crowd.positions - w.goal).T).min() >= 0.8 - 1e-9


def test_mixed_suite_draws_its_crowd_per_seed():
    from riskmpc.world.orca import OrcaCrowd

    suite = load_suite("mixed")
    kinds = set()
    sizes = set()
    for seed in range(8):
        ep = make_episode(suite, seed)
        assert isinstance(ep.obstacles, OrcaCrowd) and not ep.obstacles.robot_visible
        assert ep.scenario.steps == 167 and ep.scenario.world.goal_tolerance == 0.3
        kinds |= {b.kind for b in ep.obstacles.behaviours}
        sizes.add(ep.info["humans"])
        assert ep.info["chargers"] == 1 and 1 <= ep.info["standing"] <= 3
    assert kinds == {"walk", "stand", "stop_and_go", "straight"}
    assert len(sizes) >= 3


def test_suite_files_overrides_and_errors(tmp_path):
    assert {"paper", "crossing", "crossing10", "replay", "dense", "orca5", "orca5-visible", "orca10", "orca20",
            "orca-square5", "orca-square10", "mixed"} <= set(builtin_suites())
    assert load_suite("orca5", {"humans": 7, "rule": "square"}).parsed_params.humans == 7
    with pytest.raises(ConfigError, match="rule"):
        load_suite("orca5", {"rule": "hexagon"})
    name, over = parse_suite_arg("crossing:humans=10,visible=true")
    assert (name, over) == ("crossing", {"humans": 10, "visible": True})
    suite = load_suite(name, over)
    assert suite.name == "crossing:humans=10,visible=true"
    assert make_episode(suite, 0).obstacles.num_obstacles == 10
    assert parse_suite_arg('replay:data=["a.txt","b.txt"],radius=0.25')[1] == {"data": ["a.txt", "b.txt"],
                                                                              "radius": 0.25}
    assert load_suite("paper", {"steps": 40}).steps == 40
    with pytest.raises(ConfigError, match="humanz"):
        load_suite("crossing", {"humanz": 3})
    with pytest.raises(ConfigError, match="only for replay"):
        load_suite("paper", data=["ucy"])
    with pytest.raises(ConfigError, match="unknown suite"):
        load_suite("nope")
    with pytest.raises(ConfigError, match="data"):
        load_suite("replay", data=[str(tmp_path / "missing.txt")])
    user = _tiny(tmp_path)
    assert user.name == "tiny" and 2 <= len(make_episode(user, 1).scenario.world.moving_obstacles) <= 3
    assert load_suite("replay", data=["ucy:students003"]).parsed_params.data == ["ucy:students003"]


def test_planner_names():
    assert parse_planner("mpc-cv").name == "mpc-cv"
    assert parse_planner("mpc-cv:lattice").name == "mpc-cv"  # the default solver's suffix is dropped
    assert parse_planner("mpc-cv:ipopt").name == "mpc-cv:ipopt"
    assert parse_planner("mpc-cv").solver == "lattice"
    p = parse_planner("mpc-neural:sampling")
    assert (p.family, p.predictor, p.solver, p.name) == ("mpc", "neural", "sampling", "mpc-neural:sampling")
    assert parse_planner("dwa").family == "dwa"
    assert [s.name for s in parse_planners("orca,social-force,mppi,mpc-cv:sampling")] == [
        "orca", "social-force", "mpc-cv:sampling"]
    assert [s.name for s in parse_planners("dwa,mpc-none,dwa")] == ["dwa", "mpc-none"]
    for bad, msg in (("rrt", "unknown planner"), ("dwa:ipopt", "no solver"), ("mpc-cv:qp", "unknown solver")):
        with pytest.raises(ValueError, match=msg):
            parse_planner(bad)


# --------------------------------------------------------------------------- store and resume
def test_resume_adds_nothing_when_complete_and_only_the_missing_otherwise(tmp_path):
    suite = _tiny(tmp_path)
    out = tmp_path / "run"
    first = run_benchmark(suite, ["dwa"], 3, out=out, workers=1, progress=False)
    assert len(first.completed) == 3 and first.skipped == 0 and not first.failures
    again = run_benchmark(suite, ["dwa"], 3, out=out, workers=1, progress=False)
    assert again.completed == [] and again.skipped == 3
    with sqlite3.connect(out / "results.sqlite") as db:  # an interrupted run: seed 1 lost
        db.execute("DELETE FROM episodes WHERE seed = 1")
    more = run_benchmark(suite, ["dwa"], 5, out=out, workers=1, progress=False)
    assert sorted(r.seed for r in more.completed) == [1, 3, 4] and more.skipped == 2
    with ResultStore(out / "results.sqlite") as store:
        recs = store.records("tiny")
        assert [r.seed for r in recs] == [0, 1, 2, 3, 4]
        assert recs[0].log == "logs/dwa/seed0.npz" and (out / recs[0].log).is_file()
        assert recs[3].log is None  # only the first 3 seeds keep their log
        assert recs[0].metrics["steps"] <= 3 and recs[0].info["static"] == 1
        # same seed, same episode: the re-run seed 1 equals a fresh run
    fresh = run_benchmark(suite, ["dwa"], 2, out=tmp_path / "fresh", workers=1, progress=False, keep_logs=0)
    assert _untimed(fresh.completed[1].metrics) == _untimed(recs[1].metrics)


def test_store_refuses_a_changed_suite(tmp_path):
    with ResultStore(tmp_path / "r.sqlite") as store:
        store.register_suite("s", json.dumps({"a": 1}))
        store.register_suite("s", json.dumps({"a": 1}))
        with pytest.raises(StoreError, match="different definition"):
            store.register_suite("s", json.dumps({"a": 2}))
        store.add(EpisodeRecord("s", "dwa", 4, "reached", {"J_ISE": float("nan")}, 1.5, {"movers": 3}))
        (rec,) = store.records("s")
        assert rec.metrics == {"J_ISE": None} and rec.info == {"movers": 3} and store.seeds("s", "dwa") == {4}


def test_local_pool_gives_the_same_results_as_in_process(tmp_path):
    suite = _tiny(tmp_path, steps=3)
    a = run_benchmark(suite, ["dwa", "mpc-none:sampling"], 2, out=tmp_path / "a", workers=1, progress=False)
    b = run_benchmark(suite, ["dwa", "mpc-none:sampling"], 2, out=tmp_path / "b", workers=2, progress=False)
    key = lambda r: (r.planner, r.seed)  # noqa: E731
    assert [(key(r), _untimed(r.metrics)) for r in sorted(a.completed, key=key)] == \
        [(key(r), _untimed(r.metrics)) for r in sorted(b.completed, key=key)]


@pytest.mark.slow
def test_local_and_ray_backends_agree(tmp_path):
    ray = pytest.importorskip("ray")
    suite = _tiny(tmp_path, steps=4)
    planners = ["dwa", "mpc-cv"]
    local = run_benchmark(suite, planners, 2, out=tmp_path / "local", workers=2, progress=False)
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        remote = run_benchmark(suite, planners, 2, out=tmp_path / "ray", backend="ray", progress=False)
    finally:
        ray.shutdown()
    assert not local.failures and not remote.failures
    key = lambda r: (r.planner, r.seed)  # noqa: E731
    la = {key(r): r for r in local.completed}
    ra = {key(r): r for r in remote.completed}
    assert set(la) == set(ra) and len(la) == 4
    for k in la:
        assert la[k].outcome == ra[k].outcome
        for m in ("J_ISE", "J_IAE", "L", "J_u", "d_min", "C_bar"):
            assert la[k].metrics[m] == pytest.approx(ra[k].metrics[m], rel=1e-9, abs=1e-12)


# --------------------------------------------------------------------------- statistics
def test_wilson_interval_matches_hand_computed_values():
    # p = 0.8, n = 10, z = 1.959964: centre 0.716740, half-width 0.226576
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.490163, abs=1e-6) and hi == pytest.approx(0.943317, abs=1e-6)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(0, 10)[1] == pytest.approx(0.277533, abs=1e-6)
    assert wilson_interval(10, 10)[1] == 1.0
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    lo90, hi90 = wilson_interval(8, 10, confidence=0.9)
    assert lo < lo90 < hi90 < hi
    with pytest.raises(ValueError, match="exceed"):
        wilson_interval(3, 2)


def test_bootstrap_and_paired_differences():
    m = bootstrap_mean([1.0, 3.0], seed=1, resamples=4000)
    # resampled means take 1, 2, 3 with probabilities 1/4, 1/2, 1/4: the 2.5 % and 97.5 % quantiles are 1 and 3
    assert (m.mean, m.lo, m.hi, m.n) == (2.0, 1.0, 3.0, 2)
    assert bootstrap_mean([4.0, None, float("nan"), 4.0]).to_dict() == {"mean": 4.0, "ci": [4.0, 4.0], "n": 2}
    assert bootstrap_mean([]).n == 0
    x = np.random.default_rng(0).normal(10.0, 2.0, 400)
    b = bootstrap_mean(x, seed=3)
    assert b.lo < 10.0 < b.hi and b.hi - b.lo == pytest.approx(2 * 1.96 * 2.0 / 20.0, rel=0.25)
    assert bootstrap_mean(x, seed=3) == b  # seeded: reproducible
    d = paired_difference({0: 1.0, 1: 2.0, 2: 3.0, 5: 9.0}, {0: 0.0, 1: 1.0, 2: 2.0, 3: 7.0})
    assert (d.mean, d.lo, d.hi, d.n) == (1.0, 1.0, 1.0, 3)


def _rec(planner, seed, outcome, **m):
    metrics = {"J_ISE": 10.0 + seed, "J_IAE": 5.0, "L": 20.0, "J_u": 3.0, "d_min": 0.5, "C_bar": 1.0,
               "time_to_goal": 25.0 if outcome == "reached" else None, "collision": outcome == "collision",
               "solve_time_ms": {"p50": 10.0, "p99": 30.0}}
    metrics.update(m)
    return EpisodeRecord("s", planner, seed, outcome, metrics, 2.0, {"movers": seed})


def test_summary_on_a_small_fixed_set():
    recs = [_rec("a", 0, "reached"), _rec("a", 1, "reached", d_min=0.1), _rec("a", 2, "collision", d_min=-0.1),
            _rec("a", 3, "timeout"), _rec("b", 0, "reached", J_ISE=4.0), _rec("b", 1, "collision", d_min=-0.2),
            _rec("b", 2, "collision", d_min=-0.3)]
    assert [classify(r) for r in recs[:4]] == ["success", "success", "collision", "timeout"]
    assert episode_values(recs[2])["J_ISE"] is None and episode_values(recs[2])["d_min"] == -0.1
    s = summarize(recs, ["a", "b"], suite="s", breakdown="movers")
    a, b = s["planners"]["a"], s["planners"]["b"]
    assert (a["episodes"], a["success_rate"], a["collision_rate"], a["timeout_rate"]) == (4, 0.5, 0.25, 0.25)
    assert a["success_rate_ci"] == pytest.approx(list(wilson_interval(2, 4)))
    assert b["collision_rate"] == pytest.approx(2 / 3)
    # success-only metrics: J_ISE of the reached episodes (seeds 0, 1) = (10 + 11) / 2
    assert a["metrics"]["J_ISE"]["mean"] == 10.5 and a["metrics"]["J_ISE"]["n"] == 2
    assert a["metrics"]["d_min"]["mean"] == pytest.approx((0.5 + 0.1 - 0.1 + 0.5) / 4)
    assert a["metrics"]["solve_p99_ms"]["mean"] == 30.0
    (pair,) = s["paired"]
    assert (pair["a"], pair["b"], pair["common_seeds"]) == ("a", "b", 3)
    # success a - b over seeds 0, 1, 2: (1-1, 1-0, 0-0) / 3
    assert pair["rates"]["success_rate"]["mean"] == pytest.approx(1 / 3)
    # J_ISE where both succeeded: seed 0 only, 10 - 4
    assert pair["metrics"]["J_ISE"] == {"mean": 6.0, "ci": [6.0, 6.0], "n": 1}
    assert len(s["breakdown"]["bins"]) == 3
    json.dumps(s)  # JSON-ready


def _paired_rows(report, ref):
    """The rows ("vs" planner -> success cell) of the report's paired table of ``ref``."""
    head = f"## Paired differences: `{ref}` minus each other planner"
    assert report.count(head) == 1
    rows = report.split(head, 1)[1].split("\n## ", 1)[0].splitlines()
    return {r.split(" | ")[0].lstrip("| "): r.split(" | ")[2] for r in rows if r.startswith("| ") and " | " in r
            and not r.startswith("| vs ")}


def test_report_pairs_each_riskmpc_planner_with_every_other():
    from riskmpc.bench.report import format_markdown

    outcomes = {"mpc-cv": ["reached", "reached", "reached", "collision"],
                "mpc-neural": ["reached", "collision", "collision", "collision"],
                "orca": ["collision", "collision", "reached", "collision"]}
    recs = [_rec(p, i, o) for p, os in outcomes.items() for i, o in enumerate(os)]
    planners = ["mpc-cv", "mpc-neural", "orca"]
    md = format_markdown(summarize(recs, planners, suite="s"))
    neural, cv = _paired_rows(md, "mpc-neural"), _paired_rows(md, "mpc-cv")
    # success of mpc-neural minus mpc-cv over the 4 seeds: (0 - 0 - 1 - 1 + 0) -> -2 / 4 = -50 points
    assert neural["mpc-cv"].startswith("-50") and cv["mpc-neural"].startswith("+50")
    # mpc-cv minus orca: (1 - 0) + (1 - 0) + (1 - 1) + 0 = 2 of 4
    assert cv["orca"].startswith("+50") and neural["orca"].startswith("+0")
    assert md.index("`mpc-neural` minus") < md.index("`mpc-cv` minus")
    assert "`orca` minus" not in md
    # without a riskmpc planner the first one is the reference
    md = format_markdown(summarize([r for r in recs if r.planner == "orca"] + [_rec("dwa", 0, "reached")],
                                   ["orca", "dwa"], suite="s"))
    assert _paired_rows(md, "orca")["dwa"].startswith("-100")


# --------------------------------------------------------------------------- command line and report
def test_cli_bench_json_and_report(tmp_path, capsys):
    import matplotlib

    matplotlib.use("Agg")
    path = write_tiny_suite(tmp_path, steps=3)
    parser = argparse.ArgumentParser()
    add_bench_parser(parser.add_subparsers(dest="command"))
    out = tmp_path / "out"
    args = parser.parse_args(["bench", "--suite", str(path), "--planners", "dwa", "--episodes", "2",
                              "--workers", "1", "--out", str(out), "--json", "--quiet", "--seed", "10"])
    assert args.func(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["suite"] == "tiny" and summary["seed_range"] == [10, 11]
    entry = summary["planners"]["dwa"]
    assert entry["episodes"] == 2
    assert entry["success_rate"] + entry["collision_rate"] + entry["timeout_rate"] == pytest.approx(1.0)
    for f in ("summary.json", "report.md", "rates.png", "metrics.png", "trajectories_dwa.png", "results.sqlite"):
        assert (out / f).is_file(), f
    assert "| dwa | 2 |" in (out / "report.md").read_text()
    args = parser.parse_args(["bench", "--list"])
    assert args.func(args) == 0
    listed = capsys.readouterr().out
    for name in ("crossing10", "replay", "paper", "orca5", "orca5-visible", "orca10", "orca20", "orca-square5",
                 "orca-square10", "mixed"):
        assert f"\n{name} " in "\n" + listed, name
    bad = parser.parse_args(["bench", "--suite", "paper", "--planners", "rrt"])
    with pytest.raises(ValueError, match="unknown planner"):
        bad.func(bad)


def test_bench_runs_a_users_planner_class_and_exports_the_episodes(tmp_path, capsys, monkeypatch):
    """``--planners package.module:ClassName`` builds the class on the episode's PlannerConfig and runs it on the
    same paired seeds (the class of ``examples/my_planner_bench.py``); ``--export csv|parquet`` writes the stored
    episodes as one flat table, metrics as columns, the same numbers as the store."""
    pa = pytest.importorskip("pyarrow.parquet")
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "examples"))
    path = write_tiny_suite(tmp_path, steps=20)
    parser = argparse.ArgumentParser()
    add_bench_parser(parser.add_subparsers(dest="command"))
    out = tmp_path / "out"
    common = ["--suite", str(path), "--episodes", "2", "--workers", "1", "--out", str(out), "--quiet", "--no-plots"]
    args = parser.parse_args(["bench", "--planners", "my_planner_bench:StraightToGoal,dwa", *common, "--export", "csv"])
    assert args.func(args) == 0
    capsys.readouterr()
    with ResultStore(out / "results.sqlite") as store:
        records = {(r.planner, r.seed): r for r in store.records("tiny")}
    assert set(records) == {("my_planner_bench:StraightToGoal", 0), ("my_planner_bench:StraightToGoal", 1), ("dwa", 0),
                            ("dwa", 1)}
    import csv

    with (out / "episodes.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4
    for row in rows:
        rec = records[(row["planner"], int(row["seed"]))]
        assert row["outcome"] == rec.outcome and row["suite"] == "tiny"
        assert float(row["d_min"]) == pytest.approx(rec.metrics["d_min"])
        p50 = rec.metrics["solve_time_ms"]["p50"]  # None (an empty cell) for a planner that reports no solve time
        assert row["solve_time_ms.p50"] == "" if p50 is None else float(row["solve_time_ms.p50"]) == pytest.approx(p50)
        assert float(row["final_position.1"]) == pytest.approx(rec.metrics["final_position"][1])
        assert int(row["info.movers"]) == rec.info["movers"]
    args = parser.parse_args(["bench", "--planners", "dwa", *common, "--export", "parquet"])
    assert args.func(args) == 0
    table = pa.read_table(out / "episodes.parquet").to_pylist()
    assert [(r["planner"], r["seed"]) for r in table] == [("dwa", 0), ("dwa", 1)]
    assert table[0]["d_min"] == pytest.approx(records[("dwa", 0)].metrics["d_min"])
    for bad, match in (("tests.helpers:NoSuchPlanner", "cannot import NoSuchPlanner from tests.helpers"),
                       ("tests.no_such_module:Planner", "cannot import Planner from tests.no_such_module"),
                       ("tests.helpers:paper_planner_config", "not a planner class")):
        args = parser.parse_args(["bench", "--planners", bad, *common])
        with pytest.raises(ValueError, match=match):
            args.func(args)
