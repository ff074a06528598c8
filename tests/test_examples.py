"""The scripts of examples/ run as a user runs them (a fresh interpreter, from the repository root) and do
what they say."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def run(name: str, *args: str) -> str:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(EXAMPLES), os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, str(EXAMPLES / name), *args], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


def test_every_example_is_tested() -> None:
    tested = {"plan_among_people.py", "gym_episode.py", "my_planner_bench.py", "oracle_prediction.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


@pytest.mark.slow
def test_plan_among_people_reaches_the_goal_without_touching_anyone() -> None:
    last = run("plan_among_people.py").strip().splitlines()[-1]
    m = re.match(r"(reached|did not reach) the goal: .* closest surface distance to a person (-?[\d.]+) m", last)
    assert m, last
    assert m.group(1) == "reached" and float(m.group(2)) > 0.0, last


@pytest.mark.slow
def test_gym_episode_runs_the_planner_as_a_policy() -> None:
    pytest.importorskip("gymnasium")
    last = run("gym_episode.py").strip().splitlines()[-1]
    assert re.match(r"\d+ steps, return [-+][\d.]+, terminated=(True|False), truncated=(True|False)", last), last


@pytest.mark.slow
def test_my_planner_bench_runs_a_users_class_on_the_paired_episodes() -> None:
    pytest.importorskip("pysocialforce")
    out = run("my_planner_bench.py")
    assert "8 episodes run" in out and "0 failed" in out and "episodes.csv" in out


def test_the_oracle_predictor_gives_the_true_future_and_keeps_the_covariances(monkeypatch) -> None:
    """``examples/oracle_prediction.py``: row j of the prediction at time t is the true position of track id j
    at t + (i + 1) dt (the last true one past the end, the base mean where the truth is NaN), the base
    predictor's covariances unchanged."""
    import numpy as np

    from riskmpc.prediction.cv import ConstantVelocityPredictor
    from riskmpc.types import Track

    monkeypatch.syspath_prepend(str(EXAMPLES))
    from oracle_prediction import OraclePredictor

    dt, k_max = 0.15, 30
    rng = np.random.default_rng(3)
    truth = rng.uniform(-5, 5, (k_max + 1, 3, 2))
    truth[20:, 2] = np.nan  # id 2 leaves the scene at step 20
    base = ConstantVelocityPredictor()
    oracle = OraclePredictor(base, truth, dt)
    k = 12
    tracks = [Track(id=j, times=dt * np.arange(k - 4, k + 1), positions=truth[k - 4:k + 1, j]) for j in (2, 0)]
    got = oracle.predict(tracks, 25, dt)
    want = base.predict(tracks, 25, dt)
    np.testing.assert_array_equal(got.cov, want.cov)
    steps = np.minimum(k + 1 + np.arange(25), k_max)
    np.testing.assert_array_equal(got.mean[1], truth[steps, 0])
    np.testing.assert_array_equal(got.mean[0, :7], truth[k + 1:k + 8, 2])
    np.testing.assert_array_equal(got.mean[0, 7:], want.mean[0, 7:])


@pytest.mark.slow
def test_oracle_prediction_pairs_the_planner_with_and_without_the_true_future() -> None:
    pytest.importorskip("rvo2")
    out = run("oracle_prediction.py", "--suite", "orca5", "--seed", "0", "--episodes", "2", "--workers", "1")
    lines = [line for line in out.splitlines() if line.startswith("orca5 ")]
    assert len(lines) == 2, out
    for line in lines:
        assert re.search(r"reached [\d.]+ % \[[\d.]+, [\d.]+\], collision [\d.]+ % .*, timeout [\d.]+ %", line), line
    assert "collisions of mpc-cv avoided with the true means:" in out
