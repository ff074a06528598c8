"""The Monte Carlo runner: episodes of a suite for several planners, on a local process pool or on Ray.

Paired seeds: episode i of every planner uses seed = base_seed + i (the same world, obstacles and noise),
so that planners are compared on identical episodes. Every episode runs ``run_task`` -- the same function
on both backends -- which builds the episode from (suite, seed), runs the closed loop without risk-map
snapshots, computes the metrics of Table 1 and returns an ``EpisodeRecord``; the driver writes each record
to the SQLite store as soon as it arrives (an interrupted run loses only the episodes in flight) and skips
every (suite, planner, seed) already stored (resume). The first ``keep_logs`` seeds of each planner also
keep their ``EpisodeLog`` (``DIR/logs/<planner>/seed<seed>.npz``, stored relative to DIR) for the report's
trajectory plots.

Backends:

* ``local`` -- ``concurrent.futures.ProcessPoolExecutor`` with ``workers`` processes (spawned, one BLAS thread
  each); ``workers <= 1`` runs in this process.
* ``ray`` -- ``ray.init(address=...)`` to join a cluster (the workers must have ``riskmpc`` installed), or a
  local Ray started for the run with ``workers`` CPUs (and shut down after it); a Ray session that is
  already initialised is used as it is. At most twice the cluster's CPUs of tasks are in flight.

Faults (``docs/faults.md``): the run holds the output folder's lock (``riskmpc.bench.store.output_lock``: a
second run on the same folder is refused); an episode that raises is reported (``TaskFailure``, a WARNING)
and not stored, so a resumed run retries it; a worker process that dies (killed, out of memory, a crash in
C) takes the episodes it was running with it: the local pool is restarted and those episodes run again one
at a time, so that the one that kills its worker again is reported and the others complete; Ray retries a
task whose worker died (``max_retries``) and reports it if it dies again. A store or episode log that cannot be
written (read-only folder, full disk) stops the run with a StoreError naming the path.

Within a worker process planners are reused between episodes (an IPOPT solver is built once), keyed by the
planner, its configuration and the obstacle-capacity bucket, and reset (warm start, grid, sampling seed)
before each episode, so an episode's result does not depend on which episodes the worker ran before.
Results are identical across backends for the same seeds, except where a solver hits its wall-clock
budget (``solver.max_solve_ms``), which depends on the machine's load.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
import traceback
from collections import OrderedDict, deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from tqdm import tqdm

from riskmpc.bench.planners import PlannerSpec, build_planner, parse_planner
from riskmpc.bench.store import EpisodeRecord, ResultStore, StoreError, output_lock
from riskmpc.bench.suites import SuiteSpec, make_episode
from riskmpc.planning.dwa import DWAPlanner
from riskmpc.planning.planner import Planner

__all__ = ["BenchmarkRun", "EpisodeTask", "TaskFailure", "plan_tasks", "run_benchmark", "run_task"]

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")
_CACHE_SIZE = 4
_RAY_RETRIES = 2  # runs of a Ray task after its worker died, before it is reported
_log = logging.getLogger(__name__)  # failed episodes and dead workers at WARNING


class _PlannerCache(threading.local):
    """The planners of this worker, by key; one cache per thread: a planner is stateful, so two threads
    running episodes never share one."""

    def __init__(self) -> None:
        self.planners: OrderedDict[tuple[Any, ...], Any] = OrderedDict()


_PLANNERS = _PlannerCache()


@dataclass(frozen=True)
class EpisodeTask:
    """One episode to run: the suite, the planner's name, the seed, and where to save its log (or None)."""

    suite: SuiteSpec
    planner: str
    seed: int
    log_path: str | None = None


@dataclass(frozen=True)
class TaskFailure:
    """An episode that raised or whose worker died: not stored (a resumed run retries it); ``error`` holds the
    traceback or what happened; ``fatal``: the output cannot be written, the run stops."""

    suite: str
    planner: str
    seed: int
    error: str
    fatal: bool = False


@dataclass
class BenchmarkRun:
    """What ``run_benchmark`` did: the store, the episodes run now and the ones skipped (already stored)."""

    store_path: Path
    suite: SuiteSpec
    planners: list[str]
    seeds: list[int]
    completed: list[EpisodeRecord] = field(default_factory=list)
    skipped: int = 0
    failures: list[TaskFailure] = field(default_factory=list)
    wall_time: float = 0.0


# --------------------------------------------------------------------------- one episode
def _capacity(num_obstacles: int) -> int:
    return max(8, 1 << max(0, num_obstacles - 1).bit_length())


def _planner_for(spec: PlannerSpec, cfg: Any, num_obstacles: int) -> Planner | DWAPlanner:
    key = (spec.name, cfg.model_dump_json(), _capacity(num_obstacles))
    cache = _PLANNERS.planners
    planner = cache.get(key)
    if planner is None:
        planner = build_planner(spec, cfg)
        cache[key] = planner
        while len(cache) > _CACHE_SIZE:
            cache.popitem(last=False)
    else:
        cache.move_to_end(key)
    if isinstance(planner, Planner):
        planner.solver.restart()  # as a freshly built planner
    return planner


def run_task(task: EpisodeTask) -> EpisodeRecord | TaskFailure:
    """Run one episode (both backends call this): generate, simulate, measure; never raises."""
    try:
        from riskmpc.metrics import compute_metrics
        from riskmpc.world.simulator import run_episode

        spec = parse_planner(task.planner)
        episode = make_episode(task.suite, task.seed)
        source = episode.obstacles
        j = source.num_obstacles if source is not None else len(episode.scenario.world.moving_obstacles)
        from riskmpc.bench.planners import planner_config_for

        cfg = planner_config_for(spec, episode.scenario.planner)
        scenario = episode.scenario.model_copy(update={"planner": cfg})
        planner = _planner_for(spec, cfg, j)
        t0 = time.perf_counter()
        log = run_episode(scenario, planner, seed=task.seed, obstacles=source)
        metrics = compute_metrics(log).to_dict()
        wall = time.perf_counter() - t0
        log_path = None
        if task.log_path is not None:
            path = Path(task.log_path)
            log.meta["planner"] = spec.name
            log.meta["suite"] = task.suite.name
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                log.save(path)
            except OSError as exc:  # a read-only or full output folder: every later episode would fail too
                with contextlib.suppress(OSError):
                    path.unlink(missing_ok=True)  # a partly written log
                return TaskFailure(task.suite.name, task.planner, int(task.seed),
                                   f"cannot write the episode log {path}: {exc.strerror or exc}", fatal=True)
            log_path = str(path)
        return EpisodeRecord(
            suite=task.suite.name, planner=spec.name, seed=int(task.seed), outcome=str(log.outcome),
            metrics=metrics, wall_time=wall, info=dict(episode.info), log=log_path,
        )
    except Exception:  # an episode must not kill the run; reported to the driver
        return TaskFailure(task.suite.name, task.planner, int(task.seed), traceback.format_exc())


# --------------------------------------------------------------------------- planning the run
def _log_name(planner: str) -> str:
    return planner.replace(":", "_")


def plan_tasks(
    suite: SuiteSpec, planners: Sequence[str], seeds: Sequence[int], store: ResultStore, out: Path,
    keep_logs: int = 3,
) -> tuple[list[EpisodeTask], int]:
    """The episodes still missing from ``store`` (seed-major, so that a partial run stays paired) and how
    many are already there."""
    tasks: list[EpisodeTask] = []
    skipped = 0
    log_seeds = set(list(seeds)[: max(0, keep_logs)])
    done = {name: store.seeds(suite.name, name) for name in planners}
    for s in seeds:
        for name in planners:
            if s in done[name]:
                skipped += 1
                continue
            # absolute, its links not followed: the log is written where the folder says
            log = os.path.abspath(out / "logs" / _log_name(name) / f"seed{s}.npz") if s in log_seeds else None
            tasks.append(EpisodeTask(suite, name, int(s), log))
    return tasks, skipped


@contextmanager
def _single_threaded_env() -> Iterator[None]:
    """Children inherit one BLAS/OpenMP thread each (unless the user set otherwise)."""
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    for k in _THREAD_VARS:
        os.environ.setdefault(k, "1")
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _died(task: EpisodeTask, how: str) -> TaskFailure:
    return TaskFailure(task.suite.name, task.planner, int(task.seed),
                       f"the worker process running this episode died ({how}); not stored, a resumed run retries it")


def _run_local(tasks: list[EpisodeTask], workers: int, on_result: Callable[[Any], None]) -> None:
    if workers <= 1 or len(tasks) <= 1:
        for t in tasks:
            on_result(run_task(t))
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    queue = deque(tasks)
    suspects: deque[EpisodeTask] = deque()  # in flight when a worker died: run again one at a time
    limit = 2 * workers
    with _single_threaded_env():  # held while the pool lives: its workers are spawned on demand
        while queue or suspects:
            pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))
            pending: dict[Future[Any], EpisodeTask] = {}
            try:
                while suspects:  # alone in the pool: a task that kills its worker now is the one
                    task = suspects[0]
                    try:
                        res = pool.submit(run_task, task).result()
                    except BrokenProcessPool as exc:
                        suspects.popleft()
                        _log.warning("the worker running %s seed %d died again; reported as failed", task.planner,
                                     task.seed)
                        on_result(_died(task, f"BrokenProcessPool: {exc}"))
                        break  # a new pool for the rest
                    suspects.popleft()
                    on_result(res)
                if suspects:
                    pool.shutdown(wait=True, cancel_futures=True)
                    continue
                while queue or pending:
                    while queue and len(pending) < limit:
                        pending[pool.submit(run_task, queue[0])] = queue[0]
                        queue.popleft()
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    broken = False
                    for f in done:
                        try:
                            res = f.result()
                        except BrokenProcessPool:
                            broken = True
                            continue
                        del pending[f]
                        on_result(res)
                    if broken:
                        raise BrokenProcessPool("a worker process died")
            except BrokenProcessPool:
                for f in list(pending):  # finished before the worker died: kept
                    if f.done() and f.exception() is None:
                        del pending[f]
                        on_result(f.result())
                lost = sorted(pending.values(), key=lambda t: (t.seed, t.planner))
                _log.warning("a worker process died; %d episodes in flight run again one at a time: %s", len(lost),
                             ", ".join(f"{t.planner} seed {t.seed}" for t in lost))
                suspects.extend(lost)
                pool.shutdown(wait=True, cancel_futures=True)
                continue
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            pool.shutdown(wait=True)


def _run_ray(tasks: list[EpisodeTask], workers: int, address: str | None, on_result: Callable[[Any], None]) -> None:
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - part of the bench extra
        raise ValueError("--backend ray needs ray (pip install 'riskmpc[bench]')") from exc
    started = False
    if not ray.is_initialized():
        env = {"env_vars": {k: os.environ.get(k, "1") for k in _THREAD_VARS}}
        if address:
            ray.init(address=address, runtime_env=env, log_to_driver=False)
        else:
            ray.init(num_cpus=max(1, workers), include_dashboard=False, runtime_env=env, log_to_driver=False)
        started = True
    try:
        # a task whose worker died (killed, out of memory) runs again up to _RAY_RETRIES times, then is reported
        remote = ray.remote(num_cpus=1, max_retries=_RAY_RETRIES)(run_task)
        cpus = int(ray.cluster_resources().get("CPU", max(1, workers)))
        limit = max(2, 2 * cpus)
        it = iter(tasks)
        pending: dict[Any, EpisodeTask] = {}
        for t in it:
            pending[remote.remote(t)] = t
            if len(pending) >= limit:
                break
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                task = pending.pop(ref)
                try:
                    res = ray.get(ref)
                except Exception as exc:  # ray.exceptions.WorkerCrashedError, OutOfMemoryError, ...
                    _log.warning("the Ray worker running %s seed %d died %d times; reported as failed",
                                 task.planner, task.seed, _RAY_RETRIES + 1)
                    res = _died(task, f"{type(exc).__name__}: {str(exc).strip()[:300]}")
                on_result(res)
            for t in it:
                pending[remote.remote(t)] = t
                if len(pending) >= limit:
                    break
    finally:
        if started:
            ray.shutdown()


def run_benchmark(
    suite: SuiteSpec,
    planners: Sequence[str | PlannerSpec],
    episodes: int,
    *,
    out: str | Path,
    seed: int = 0,
    backend: str = "local",
    workers: int = 2,
    address: str | None = None,
    keep_logs: int = 3,
    progress: bool = True,
) -> BenchmarkRun:
    """Run ``episodes`` paired episodes (seeds ``seed .. seed + episodes - 1``) of ``suite`` for every planner
    into ``out/results.sqlite`` (resuming: stored episodes are skipped). Returns what was run."""
    if not isinstance(suite, SuiteSpec):
        raise ValueError(f"suite must be a SuiteSpec (see riskmpc.bench.suites.load_suite), got {type(suite).__name__}")
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    names = [(p if isinstance(p, PlannerSpec) else parse_planner(p)).name for p in planners]
    if not names:
        raise ValueError("planners must name at least one planner")
    names = list(dict.fromkeys(names))
    out_dir = Path(out)
    seeds = list(range(seed, seed + episodes))
    t_start = time.perf_counter()
    with output_lock(out_dir), ResultStore(out_dir / "results.sqlite") as store:
        store.register_suite(suite.name, suite.to_json())
        tasks, skipped = plan_tasks(suite, names, seeds, store, out_dir, keep_logs)
        run = BenchmarkRun(store.path, suite, names, seeds, skipped=skipped)
        bar = tqdm(total=len(tasks), desc=f"bench {suite.name}", unit="ep", disable=not progress or not tasks)
        counts = {"reached": 0, "collision": 0, "timeout": 0, "failed": 0}

        def on_result(res: EpisodeRecord | TaskFailure) -> None:
            if isinstance(res, EpisodeRecord):
                if res.log is not None:  # stored relative to the output folder, so that it can be moved
                    try:
                        res = replace(res, log=str(Path(res.log).relative_to(os.path.abspath(out_dir))))
                    except ValueError:
                        pass
                store.add(res)
                run.completed.append(res)
                counts[res.outcome] = counts.get(res.outcome, 0) + 1
            else:
                if res.fatal:
                    raise StoreError(res.error)
                last = res.error.strip().splitlines()[-1] if res.error.strip() else "?"
                _log.warning("episode %s seed %d failed (not stored): %s", res.planner, res.seed, last)
                run.failures.append(res)
                counts["failed"] += 1
            bar.set_postfix(counts, refresh=False)
            bar.update(1)

        try:
            if tasks:
                if backend == "local":
                    _run_local(tasks, workers, on_result)
                else:
                    _run_ray(tasks, workers, address, on_result)
        finally:
            bar.close()
    run.wall_time = time.perf_counter() - t_start
    return run
