"""Faults of the benchmark's output (``docs/faults.md``): a second bench on one folder, a read-only folder, a
full disk, worker processes that die, and SIGKILL of the whole run at random points (resumed: nothing lost
but the episodes in flight, nothing duplicated or corrupted)."""

from __future__ import annotations

import contextlib
import logging
import os
import re
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from riskmpc.bench.runner import run_benchmark
from riskmpc.bench.store import LOCK_NAME, EpisodeRecord, ResultStore, StoreError, output_lock
from riskmpc.bench.suites import load_suite
from riskmpc.log import EpisodeLog
from tests.faults import read_only_dir
from tests.helpers import write_tiny_suite

REPO = Path(__file__).resolve().parents[1]
def _suite(tmp_path: Path, steps: int = 3):
    path = write_tiny_suite(tmp_path, steps=steps)
    return load_suite(path), path


def _untimed(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if k not in ("solve_time_ms", "total_time_ms")}


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "src"), str(REPO)])
    return env


BENCH = "import sys; from riskmpc.cli import main; sys.exit(main(sys.argv[1:]))"
HOLD_LOCK = (
    "import sys\n"
    "from riskmpc.bench.store import output_lock\n"
    "with output_lock(sys.argv[1]):\n"
    "    print('locked', flush=True)\n"
    "    sys.stdin.readline()\n"
)



@contextlib.contextmanager
def _lock_held_elsewhere(out: Path) -> Iterator[int]:
    """Another process holds the lock of the output folder ``out`` while the block runs; yields its pid. It is
    killed with SIGKILL afterwards (the system releases its lock)."""
    holder = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, str(out)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, env=_child_env())
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        yield holder.pid
    finally:
        holder.kill()
        holder.wait()


# --------------------------------------------------------------------------- one writer per output folder
def test_a_second_bench_on_one_output_folder_is_refused(tmp_path):
    suite, _ = _suite(tmp_path)
    out = tmp_path / "run"
    with _lock_held_elsewhere(out) as pid:
        with pytest.raises(StoreError, match=rf"{re.escape(str(out))} is in use by another riskmpc bench "
                                             rf"\(pid {pid} on .+\); wait for it"):
            run_benchmark(suite, ["dwa"], 1, out=out, workers=1, progress=False)
        assert not (out / "results.sqlite").exists()
    run = run_benchmark(suite, ["dwa"], 1, out=out, workers=1, progress=False)
    assert len(run.completed) == 1
    # re-entrant in one thread (the CLI holds it around the run and the report), exclusive between threads
    errors: list[str] = []
    with output_lock(out):
        assert len(run_benchmark(suite, ["dwa"], 1, out=out, workers=1, progress=False).completed) == 0

        def other() -> None:
            try:
                with output_lock(out):
                    errors.append("not refused")
            except StoreError as exc:
                errors.append(str(exc))

        t = threading.Thread(target=other)
        t.start()
        t.join()
    assert len(errors) == 1 and "is in use by another riskmpc bench" in errors[0]
    assert (out / LOCK_NAME).read_text().startswith(f"pid {os.getpid()} on ")


def test_the_cli_refuses_a_second_bench(tmp_path):
    _, path = _suite(tmp_path)
    out = tmp_path / "run"
    with _lock_held_elsewhere(out):
        proc = subprocess.run([sys.executable, "-c", BENCH, "bench", "--suite", str(path), "--planners",
                               "dwa", "--episodes", "1", "--workers", "1", "--out", str(out), "--quiet"],
                              capture_output=True, text=True, env=_child_env(), timeout=300)
    assert proc.returncode == 2 and "is in use by another riskmpc bench" in proc.stderr, proc.stderr


# --------------------------------------------------------------------------- unwritable output
def test_a_read_only_output_folder_is_a_clear_error(tmp_path):
    suite, _ = _suite(tmp_path)
    with read_only_dir(tmp_path / "out") as out:
        with pytest.raises(StoreError, match=rf"cannot write to the output folder {re.escape(str(out))}: "):
            run_benchmark(suite, ["dwa"], 1, out=out, workers=1, progress=False)
        with pytest.raises(StoreError, match=rf"cannot create the folder of the results store {re.escape(str(out))}"):
            ResultStore(out / "sub" / "results.sqlite")


def test_a_full_store_is_a_clear_error_and_keeps_the_stored_episodes(tmp_path):
    path = tmp_path / "results.sqlite"
    rec = EpisodeRecord("s", "dwa", 0, "reached", {"J_ISE": 1.0}, 1.0, {"note": "x" * 2000})
    with ResultStore(path) as store:
        store.add(rec)
        pages = store._db.execute("PRAGMA page_count").fetchone()[0]
        store._db.execute(f"PRAGMA max_page_count = {pages}")  # SQLite's own "database or disk is full"
        with pytest.raises(StoreError, match=rf"{re.escape(str(path))}: cannot write to the results store "
                                             r"\(database or disk is full\)"):
            for seed in range(1, 50):
                store.add(EpisodeRecord("s", "dwa", seed, "reached", {"J_ISE": 1.0}, 1.0, {"note": "y" * 2000}))
        kept = store.seeds("s", "dwa")
    with ResultStore(path) as store:
        assert store.seeds("s", "dwa") == kept and 0 in kept
        assert store._db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def test_a_full_disk_for_the_episode_logs_stops_the_run(tmp_path):
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full")
    suite, _ = _suite(tmp_path)
    out = tmp_path / "run"
    log = out / "logs" / "dwa" / "seed0.npz"
    log.parent.mkdir(parents=True)
    log.symlink_to("/dev/full")  # every write: ENOSPC
    with pytest.raises(StoreError, match=rf"cannot write the episode log {re.escape(str(log))}: "
                                         r"No space left on device"):
        run_benchmark(suite, ["dwa"], 2, out=out, workers=1, progress=False, keep_logs=1)
    with ResultStore(out / "results.sqlite") as store:
        assert store.seeds("tiny", "dwa") == set()


# --------------------------------------------------------------------------- dying workers
@pytest.mark.slow
def test_a_dying_worker_is_retried_and_reported(tmp_path, monkeypatch, caplog):
    """Local pool: workers that die (os._exit, as when killed or crashing in C) break the pool; the episodes in
    flight run again one at a time in a new pool, those that kill their worker again are reported (WARNING,
    not stored), the others complete; an episode whose worker died once completes when run again."""
    suite, _ = _suite(tmp_path)
    with caplog.at_level(logging.WARNING, logger="riskmpc"):
        run = run_benchmark(suite, ["dwa", "tests.dying_planner:Dies"], 2, out=tmp_path / "a", workers=2,
                            progress=False)
    assert sorted((r.planner, r.seed) for r in run.completed) == [("dwa", 0), ("dwa", 1)]
    assert sorted((f.planner, f.seed) for f in run.failures) == [("tests.dying_planner:Dies", 0),
                                                                  ("tests.dying_planner:Dies", 1)]
    assert all("worker process running this episode died" in f.error for f in run.failures)
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any("a worker process died" in w for w in warnings)
    assert sum("failed (not stored)" in w for w in warnings) == 2
    ref = run_benchmark(suite, ["dwa"], 2, out=tmp_path / "ref", workers=1, progress=False)
    by_seed = {r.seed: _untimed(r.metrics) for r in ref.completed}
    assert all(_untimed(r.metrics) == by_seed[r.seed] for r in run.completed)
    marker = tmp_path / "died"
    monkeypatch.setenv("RISKMPC_TEST_DIE_ONCE", str(marker))
    once = run_benchmark(suite, ["tests.dying_planner:DiesOnce"], 3, out=tmp_path / "b", workers=2, progress=False)
    assert marker.exists() and not once.failures and sorted(r.seed for r in once.completed) == [0, 1, 2]


@pytest.mark.slow
def test_a_dying_ray_worker_is_retried_then_reported(tmp_path):
    ray = pytest.importorskip("ray")
    suite, _ = _suite(tmp_path)
    deaths = tmp_path / "deaths"
    env = {"PYTHONPATH": _child_env()["PYTHONPATH"], "RISKMPC_TEST_DEATHS": str(deaths)}
    ray.init(num_cpus=2, include_dashboard=False, runtime_env={"env_vars": env})
    try:
        run = run_benchmark(suite, ["dwa", "tests.dying_planner:Dies"], 1, out=tmp_path / "ray", backend="ray",
                            progress=False)
    finally:
        ray.shutdown()
    assert [(r.planner, r.seed) for r in run.completed] == [("dwa", 0)]
    (failure,) = run.failures
    assert failure.planner == "tests.dying_planner:Dies" and "WorkerCrashedError" in failure.error
    assert len(deaths.read_text().splitlines()) == 3  # run, then retried twice (runner._RAY_RETRIES)


# --------------------------------------------------------------------------- SIGKILL at random points
STORED = re.compile(r"stored tiny (\S+) seed (\d+)$")


def _store_keys(path: Path) -> tuple[list[tuple[str, int]], str]:
    with sqlite3.connect(path) as db:
        keys = [(p, int(s)) for p, s in db.execute("SELECT planner, seed FROM episodes")]
        check = db.execute("PRAGMA integrity_check").fetchone()[0]
    db.close()
    return keys, check


@pytest.mark.slow
def test_sigkill_at_random_points_loses_only_episodes_in_flight(tmp_path):
    """``riskmpc bench`` killed with SIGKILL at seeded random points (during start-up, an episode or a commit),
    then resumed, several times, in-process and with a pool of 2 workers. After every kill the store passes
    SQLite's integrity check, holds each episode at most once, holds every episode the run had reported
    stored, and at most one more (committed just before the kill); the final store is complete and equals an
    uninterrupted run's, episode by episode."""
    suite, suite_path = _suite(tmp_path, steps=12)
    planners, episodes = ["dwa", "mpc-none:sampling"], 10
    ref = run_benchmark(suite, planners, episodes, out=tmp_path / "ref", workers=1, progress=False, keep_logs=2)
    expected = {(r.planner, r.seed): r for r in ref.completed}
    assert len(expected) == len(planners) * episodes
    out = tmp_path / "killed"
    rng = np.random.default_rng(7)
    kills = 0
    known: set[tuple[str, int]] = set()  # in the store after the previous round
    history: list[str] = []  # shown with pytest -s
    for round_ in range(12):
        workers = 1 + round_ % 2
        cmd = [sys.executable, "-c", BENCH, "--log-level", "debug", "bench", "--suite", str(suite_path),
               "--planners", ",".join(planners), "--episodes", str(episodes), "--workers", str(workers),
               "--out", str(out), "--quiet", "--no-plots", "--keep-logs", "2"]
        proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=_child_env())
        assert proc.stderr is not None
        wait_for = int(rng.integers(0, 3))  # stored episodes to see before the kill
        logged: set[tuple[str, int]] = set()
        lines: list[str] = []
        killed = False

        def read(p: subprocess.Popen = proc, sink: list[str] = lines) -> None:
            assert p.stderr is not None
            for line in p.stderr:
                sink.append(line.rstrip())

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        deadline = time.monotonic() + 300
        while proc.poll() is None and time.monotonic() < deadline:
            seen = sum(bool(STORED.search(x)) for x in list(lines))
            if kills < 6 and seen >= wait_for:
                time.sleep(float(rng.uniform(0.0, 0.3)))
                proc.send_signal(signal.SIGKILL)
                killed = True
                break
            time.sleep(0.02)
        proc.wait(timeout=60)
        reader.join(timeout=10)
        for line in lines:
            m = STORED.search(line)
            if m:
                logged.add((m.group(1), int(m.group(2))))
        keys, check = _store_keys(out / "results.sqlite") if (out / "results.sqlite").exists() else ([], "ok")
        assert check == "ok"
        assert len(keys) == len(set(keys)), "an episode stored twice"
        assert logged <= set(keys), "an episode reported stored is missing"
        # committed but not yet reported when the kill came: at most the one episode being stored
        assert len(set(keys) - known - logged) <= 1
        history.append(f"round {round_} (workers {workers}): {'SIGKILL' if killed else 'ran to the end'}, "
                       f"{len(set(keys) - known)} episodes stored, {len(set(keys))} in all")
        known = set(keys)
        if killed and proc.returncode == -signal.SIGKILL:
            kills += 1
        else:
            assert proc.returncode in (0, 1), "\n".join(lines[-20:])
        if set(keys) == set(expected) and not killed:
            break
    print("\n".join(history))
    assert kills >= 4
    with ResultStore(out / "results.sqlite") as store:
        records = store.records("tiny")
    assert sorted((r.planner, r.seed) for r in records) == sorted(expected)
    for r in records:
        want = expected[(r.planner, r.seed)]
        assert (r.outcome, _untimed(r.metrics), r.info, r.log) == (want.outcome, _untimed(want.metrics), want.info,
                                                                     want.log)
        if r.log is not None:
            assert EpisodeLog.load(out / r.log).outcome == want.outcome
