"""``riskmpc soak`` (``riskmpc.bench.soak``): a short soak, its record's structure and invariants (never its
speed: the 10,000-step measurement is a command, ``docs/realtime.md``)."""

from __future__ import annotations

import json

import pytest

from riskmpc.bench.soak import OVERHEAD_MS, format_soak, rss_mb, soak
from riskmpc.cli.app import main


@pytest.fixture(scope="module")
def record():
    return soak(120, obstacles=5, episode_steps=50, seed=3)


@pytest.mark.slow
def test_a_short_soak_records_every_step(record):
    r = record
    assert r["steps"] == 120 and r["episodes"] == 3  # 50 + 50 + 20 steps, a new crowd and a reset each
    assert sum(r["statuses"].values()) == 120
    assert set(r["statuses"]) <= {"solved", "relaxed", "recovered", "time_limit", "fallback"}
    assert r["solver"] == "lattice" and r["predictor"] == "cv"
    s = r["step_ms"]
    assert 0 < s["p50"] <= s["p90"] <= s["p99"] <= s["max"]
    assert r["total_ms"]["max"] <= s["max"]  # the planner's own total is inside the timed call
    assert r["max_solve_ms"] == 60.0 and r["budget_ms"] == 60.0 + OVERHEAD_MS["lattice"]
    assert r["over_budget_steps"] == sum(1 for e in r["slow_steps"] if e["ms"] > r["budget_ms"]) or \
        r["slow_step_count"] > len(r["slow_steps"])
    assert all(e["ms"] > r["max_solve_ms"] for e in r["slow_steps"])
    m = r["rss_mb"]
    assert m["start"] > 0 and m["end"] > 0 and m["settle_steps"] == 119  # the default 500, within 120 steps
    assert m["growth"] == pytest.approx(m["end"] - m["settled"])
    assert m["growth_from_start"] == pytest.approx(m["end"] - m["start"])
    c = r["contract"]
    assert c["max_within_budget"] == (s["max"] <= r["budget_ms"])
    assert c["p99_within_3x_p50"] == (s["p99"] <= 3 * s["p50"])
    assert c["rss_growth_within_5mb"] == (m["growth"] <= 5.0)
    assert c["held"] == all(v for k, v in c.items() if k != "held")
    assert r["gc"]["collections"] >= 0
    text = format_soak(r)
    assert "p99" in text and "RSS" in text and "contract" in text


@pytest.mark.slow
def test_the_soak_command_writes_its_json(tmp_path, capsys):
    out = tmp_path / "soak.json"
    code = main(["soak", "--steps", "20", "--obstacles", "2", "--episode-steps", "10", "--json", "--quiet",
                 "--out", str(out)])
    assert code == 0
    printed = json.loads(capsys.readouterr().out)
    assert json.loads(out.read_text()) == printed
    assert printed["steps"] == 20 and printed["episodes"] == 2


def test_bad_arguments_are_value_errors():
    with pytest.raises(ValueError, match="steps"):
        soak(0)
    with pytest.raises(ValueError, match="episode_steps"):
        soak(10, episode_steps=1)
    with pytest.raises(ValueError, match="solver"):
        soak(10, solver="magic")
    assert rss_mb() > 0
