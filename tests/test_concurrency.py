"""Concurrency: two planners in two threads, or in two processes, give bit for bit the results each gives
alone (no shared mutable module state); two processes compiling numba's kernels into one empty cache at once
leave a cache that a third loads, with the same results (``docs/faults.md``)."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from riskmpc.bench.planners import build_planner, parse_planner, planner_config_for
from riskmpc.bench.suites import load_suite, make_episode
from riskmpc.planning.solvers.nlp.layout import Layout, index
from riskmpc.world.simulator import run_episode
from tests.helpers import write_tiny_suite

REPO = Path(__file__).resolve().parents[1]
def _suite(folder: Path):
    return load_suite(write_tiny_suite(folder, name="threads", steps=12, movers=(3, 4), static=(1, 2)))


def _digest(log) -> str:
    """SHA-256 of everything a planner decided in an episode: states, controls, plans, predictions, statuses."""
    h = hashlib.sha256()
    for a in (log.states, log.controls, log.planned_states, log.pred_mean, log.pred_cov, log.risk):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update("|".join(log.status).encode())
    return h.hexdigest()


def _episodes(suite, name: str, seeds: list[int], barrier: threading.Barrier | None = None) -> list[str]:
    """The digests of ``name``'s episodes on ``seeds``, with one planner built for them (reset per episode)."""
    spec = parse_planner(name)
    planner = None
    out = []
    for i, seed in enumerate(seeds):
        episode = make_episode(suite, seed)
        cfg = planner_config_for(spec, episode.scenario.planner)
        if planner is None:
            planner = build_planner(spec, cfg)
        if barrier is not None and i == 0:
            barrier.wait()  # both threads plan at the same time
        log = run_episode(episode.scenario.model_copy(update={"planner": cfg}), planner, seed=seed,
                          obstacles=episode.obstacles)
        out.append(_digest(log))
    return out


def _in_threads(suite, jobs: list[tuple[str, list[int]]]) -> list[list[str]]:
    results: list[list[str] | BaseException] = [[] for _ in jobs]
    barrier = threading.Barrier(len(jobs))

    def work(k: int, name: str, seeds: list[int]) -> None:
        try:
            results[k] = _episodes(suite, name, seeds, barrier)
        except BaseException as exc:  # re-raised in the test
            barrier.abort()
            results[k] = exc

    threads = [threading.Thread(target=work, args=(k, *job)) for k, job in enumerate(jobs)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for r in results:
        if isinstance(r, BaseException):
            raise r
    return [r for r in results if not isinstance(r, BaseException)]


@pytest.mark.slow
@pytest.mark.parametrize("pair", [("mpc-cv", "mpc-cv"), ("mpc-neural", "mppi")])
def test_two_planners_in_two_threads_give_their_results_alone(tmp_path, pair):
    """The default planner twice on the same seeds (the same code paths at once), and the neural predictor's
    planner beside the sampling solver (different code at once)."""
    suite = _suite(tmp_path)
    seeds = [[0, 1], [0, 1]] if pair[0] == pair[1] else [[0, 1], [1, 0]]
    alone = [_episodes(suite, name, s) for name, s in zip(pair, seeds, strict=True)]
    together = _in_threads(suite, list(zip(pair, seeds, strict=True)))
    assert together == alone
    assert len(set(alone[0])) == 2  # different seeds, different episodes: the digest sees the episode


@pytest.mark.slow
def test_gradient_based_planners_in_two_threads_give_their_results_alone(tmp_path):
    """IPOPT and fatrop (CasADi's FunctionBuffer releases the GIL during a solve) in two threads at once."""
    suite = _suite(tmp_path)
    jobs = [("mpc-cv:ipopt", [0]), ("mpc-cv:fatrop", [1]), ("mpc-cv:ipopt", [1])]
    alone = [_episodes(suite, name, s) for name, s in jobs]
    assert _in_threads(suite, jobs) == alone


WORKER = """
import sys
sys.path.insert(0, sys.argv[1])
from pathlib import Path
from tests.test_concurrency import _episodes, _suite
suite = _suite(Path(sys.argv[2]))
print(" ".join(_episodes(suite, sys.argv[3], [int(s) for s in sys.argv[4].split(",")])))
"""


def _processes(folders: list[Path], jobs: list[tuple[str, str]], env: dict[str, str]) -> list[list[str]]:
    procs = [subprocess.Popen([sys.executable, "-c", WORKER, str(REPO), str(folder), name, seeds],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for folder, (name, seeds) in zip(folders, jobs, strict=True)]
    outs = [p.communicate(timeout=900) for p in procs]
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err[-2000:]
    return [out.split() for out, _ in outs]


@pytest.mark.slow
def test_two_planners_in_two_processes_with_a_fresh_numba_cache(tmp_path):
    """Two processes start at once on an empty numba cache (both compile every kernel and write the cache
    together), then a third loads that cache: all give this process's results bit for bit."""
    suite = _suite(tmp_path)
    jobs = [("mpc-cv", "0,1"), ("mpc-neural", "1,0")]
    alone = [_episodes(suite, name, [int(s) for s in seeds.split(",")]) for name, seeds in jobs]
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"), PYTHONPATH=str(REPO / "src"))
    folders = [tmp_path / "a", tmp_path / "b"]
    for f in folders:
        f.mkdir()
    assert _processes(folders, jobs, env) == alone
    assert any((tmp_path / "numba").rglob("*.nbi")), "the processes wrote no numba cache"
    assert _processes(folders[:1], jobs[:1], env) == alone[:1]


def test_the_shared_layout_index_is_read_only():
    """``index`` is cached and shared by every solver of the process: its arrays cannot be written."""
    idx = index(Layout(4, 2, 1, 2, 5, 2))
    with pytest.raises(ValueError, match="read-only"):
        idx.x[0, 0] = 99
    assert index(Layout(4, 2, 1, 2, 5, 2)) is idx
