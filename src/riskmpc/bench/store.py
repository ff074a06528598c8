"""The embedded results store of the benchmark: one SQLite file, one row per (suite, planner, seed).

Each finished episode is written (and committed) at once, so an interrupted run loses only the episodes in
flight; running the same command again skips every (suite, planner, seed) already stored. Schema::

    episodes(suite TEXT, planner TEXT, seed INTEGER, outcome TEXT, metrics TEXT (JSON of
             riskmpc.metrics.EpisodeMetrics.to_dict()), wall_time REAL (s), info TEXT (JSON), log TEXT
             (path of the saved EpisodeLog or NULL), created REAL (unix time), PRIMARY KEY (suite, planner, seed))
    suites(suite TEXT PRIMARY KEY, spec TEXT)   -- the suite's canonical JSON (riskmpc.bench.suites.SuiteSpec)

The ``suites`` table guards resumption: a suite name stored with a different definition is refused, so
results of two different suite definitions never mix in one table.

A run holds ``output_lock`` on its folder (``DIR/.bench.lock``, ``flock``: released by the system when the
process dies, even by SIGKILL), so a second ``riskmpc bench`` on the same ``--out`` is refused with a
StoreError naming the process that holds it. A folder or store that cannot be written (read-only, full disk)
raises a StoreError naming the path. ``docs/faults.md`` lists these faults.
"""

from __future__ import annotations

import json
import logging
import math
import os
import socket
import sqlite3
import threading
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["EXPORT_FORMATS", "LOCK_NAME", "EpisodeRecord", "ResultStore", "StoreError", "export_records", "flat_rows",
           "output_lock"]

_log = logging.getLogger(__name__)  # each stored episode at DEBUG

LOCK_NAME = ".bench.lock"


class StoreError(ValueError):
    """The results store cannot be used as asked (e.g. a suite stored with a different definition, an output
    folder another process is writing to, or one that cannot be written)."""


def _why(exc: BaseException) -> str:
    """The reason of an OS or SQLite error in a few words."""
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return str(exc) or type(exc).__name__


_held = threading.local()  # output folders locked by this thread: ``output_lock`` is re-entrant per thread


@contextmanager
def output_lock(folder: str | Path) -> Iterator[Path]:
    """Hold the lock of a benchmark output folder (created if needed) while the context lasts: a StoreError
    if another process (or thread) holds it, naming its process id and host, or if the folder cannot be
    written. Re-entrant within one thread (``cmd_bench`` holds it around ``run_benchmark``, which takes it)."""
    out = Path(folder)
    key = str(out.resolve())
    held: set[str] = getattr(_held, "folders", set())
    _held.folders = held
    if key in held:
        yield out
        return
    path = out / LOCK_NAME
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o644)
    except OSError as exc:
        raise StoreError(f"cannot write to the output folder {out}: {_why(exc)}") from None
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        os.close(fd)
        _log.warning("no file locks on this platform: nothing stops a second bench on %s", out)
        held.add(key)
        try:
            yield out
        finally:
            held.discard(key)
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
            raise StoreError(
                f"{out} is in use by another riskmpc bench ({holder}); wait for it to finish or use another --out"
            ) from None
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
        except OSError as exc:
            raise StoreError(f"cannot write to the output folder {out}: {_why(exc)}") from None
        held.add(key)
        try:
            yield out
        finally:
            held.discard(key)
    finally:
        os.close(fd)  # releases the lock


@dataclass(frozen=True)
class EpisodeRecord:
    """One finished episode: its key, outcome ("reached" | "collision" | "timeout"), metrics (a JSON-ready
    dict), wall time (s), generator facts (``info``) and the path of its saved log, if any."""

    suite: str
    planner: str
    seed: int
    outcome: str
    metrics: dict[str, Any]
    wall_time: float
    info: dict[str, Any] = field(default_factory=dict)
    log: str | None = None


def _json(value: Any) -> str:
    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {str(k): clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        if hasattr(v, "item") and callable(v.item):  # numpy scalars
            return clean(v.item())
        return v

    return json.dumps(clean(value), sort_keys=True)


class ResultStore:
    """SQLite results store at ``path`` (created with its folder if needed). Use as a context manager or
    call ``close()``."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StoreError(f"cannot create the folder of the results store {self.path}: {_why(exc)}") from None
        try:
            self._db = sqlite3.connect(str(self.path), timeout=30.0)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute(
                "CREATE TABLE IF NOT EXISTS episodes (suite TEXT NOT NULL, planner TEXT NOT NULL, seed INTEGER NOT"
                " NULL, outcome TEXT NOT NULL, metrics TEXT NOT NULL, wall_time REAL NOT NULL, info TEXT NOT NULL,"
                " log TEXT, created REAL NOT NULL, PRIMARY KEY (suite, planner, seed))"
            )
            self._db.execute("CREATE TABLE IF NOT EXISTS suites (suite TEXT PRIMARY KEY, spec TEXT NOT NULL)")
            self._db.commit()
        except sqlite3.OperationalError as exc:  # read-only, full, locked or unopenable
            raise StoreError(f"{self.path}: the results store cannot be written ({exc})") from None
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{self.path}: not a usable results store ({exc})") from None

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._db.close()

    # ------------------------------------------------------------------ suites
    def register_suite(self, suite: str, spec_json: str) -> None:
        """Record the suite's definition, or check it against the stored one (StoreError if it differs)."""
        row = self._db.execute("SELECT spec FROM suites WHERE suite = ?", (suite,)).fetchone()
        if row is None:
            with self._writing():
                self._db.execute("INSERT INTO suites (suite, spec) VALUES (?, ?)", (suite, spec_json))
                self._db.commit()
            return
        if json.loads(row[0]) != json.loads(spec_json):
            raise StoreError(
                f"{self.path}: suite {suite!r} is stored with a different definition; use another --out folder"
                f" (or delete {self.path.name}) to run the changed suite"
            )

    def suite_spec(self, suite: str) -> dict[str, Any] | None:
        row = self._db.execute("SELECT spec FROM suites WHERE suite = ?", (suite,)).fetchone()
        return None if row is None else json.loads(row[0])

    # ------------------------------------------------------------------ episodes
    def add(self, record: EpisodeRecord) -> None:
        """Insert one episode and commit at once (an existing row with the same key is replaced)."""
        if not isinstance(record, EpisodeRecord):
            raise ValueError(f"record must be an EpisodeRecord, got {type(record).__name__}")
        with self._writing():
            self._db.execute(
                "INSERT OR REPLACE INTO episodes (suite, planner, seed, outcome, metrics, wall_time, info, log,"
                " created) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (record.suite, record.planner, int(record.seed), record.outcome, _json(record.metrics),
                 float(record.wall_time), _json(record.info), record.log, time.time()),
            )
            self._db.commit()
        _log.debug("stored %s %s seed %d", record.suite, record.planner, record.seed)

    @contextmanager
    def _writing(self) -> Iterator[None]:
        """A write and its commit: a failure (full disk, read-only file) is rolled back (the store keeps every
        earlier episode) and raised as a StoreError naming the store."""
        try:
            yield
        except sqlite3.OperationalError as exc:
            try:
                self._db.rollback()
            except sqlite3.Error:
                pass
            raise StoreError(f"{self.path}: cannot write to the results store ({exc})") from None

    def seeds(self, suite: str, planner: str) -> set[int]:
        """Seeds of the episodes stored for (suite, planner)."""
        rows = self._db.execute("SELECT seed FROM episodes WHERE suite = ? AND planner = ?", (suite, planner))
        return {int(r[0]) for r in rows}

    def count(self, suite: str | None = None) -> int:
        if suite is None:
            return int(self._db.execute("SELECT COUNT(*) FROM episodes").fetchone()[0])
        return int(self._db.execute("SELECT COUNT(*) FROM episodes WHERE suite = ?", (suite,)).fetchone()[0])

    def records(self, suite: str, planners: Iterable[str] | None = None,
                seeds: Iterable[int] | None = None) -> list[EpisodeRecord]:
        """Stored episodes of ``suite`` (optionally only some planners / seeds), ordered by planner and seed."""
        rows = self._db.execute(
            "SELECT suite, planner, seed, outcome, metrics, wall_time, info, log FROM episodes WHERE suite = ?"
            " ORDER BY planner, seed", (suite,)
        ).fetchall()
        want_p = None if planners is None else set(planners)
        want_s = None if seeds is None else {int(s) for s in seeds}
        out = []
        for s, p, seed, outcome, metrics, wall, info, log in rows:
            if want_p is not None and p not in want_p:
                continue
            if want_s is not None and int(seed) not in want_s:
                continue
            out.append(EpisodeRecord(s, p, int(seed), outcome, json.loads(metrics), float(wall), json.loads(info), log))
        return out

    def suites(self) -> list[str]:
        return [r[0] for r in self._db.execute("SELECT DISTINCT suite FROM episodes ORDER BY suite")]


EXPORT_FORMATS = ("csv", "parquet")


def flat_rows(records: Iterable[EpisodeRecord]) -> tuple[list[str], list[dict[str, Any]]]:
    """One flat row per episode: suite, planner, seed, outcome, wall_time, then every metric (a nested dict's
    entries as ``name.key``, a list's as ``name.0``, ``name.1``, ...) and every generator fact as ``info.key``;
    the columns are the union over the records, in first-seen order (a missing entry is None)."""

    def flatten(prefix: str, value: Any, row: dict[str, Any]) -> None:
        if isinstance(value, dict):
            for k, v in value.items():
                flatten(f"{prefix}.{k}" if prefix else str(k), v, row)
        elif isinstance(value, list | tuple):
            for i, v in enumerate(value):
                flatten(f"{prefix}.{i}", v, row)
        else:
            row[prefix] = value

    columns: dict[str, None] = dict.fromkeys(["suite", "planner", "seed", "outcome", "wall_time"])
    rows = []
    for r in records:
        row: dict[str, Any] = {"suite": r.suite, "planner": r.planner, "seed": r.seed, "outcome": r.outcome,
                               "wall_time": r.wall_time}
        flatten("", r.metrics, row)
        flatten("info", r.info, row)
        columns.update(dict.fromkeys(row))
        rows.append(row)
    names = list(columns)
    return names, [{c: row.get(c) for c in names} for row in rows]


def export_records(records: Iterable[EpisodeRecord], path: str | Path, fmt: str) -> Path:
    """Write the episodes as one flat table (``flat_rows``) to ``path``: ``fmt`` "csv" (the csv module) or
    "parquet" (pyarrow, of the bench extra)."""
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"export format must be one of {', '.join(EXPORT_FORMATS)}, got {fmt!r}")
    names, rows = flat_rows(records)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "csv":
        import csv

        with out.open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=names)
            writer.writeheader()
            writer.writerows(rows)
        return out
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as exc:
        raise ValueError(f"--export parquet needs pyarrow (pip install 'riskmpc[bench]'): {exc}") from None
    table = pa.Table.from_pylist(rows, schema=None)
    pq.write_table(table, out)
    return out
