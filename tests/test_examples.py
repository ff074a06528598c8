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


def run(name: str) -> str:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(EXAMPLES), os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, str(EXAMPLES / name)], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


def test_every_example_is_tested() -> None:
    tested = {"plan_among_people.py", "gym_episode.py", "my_planner_bench.py"}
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
