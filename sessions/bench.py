"""``flinglab bench sessions [--json]``: the cost of durability and of resuming.

- commit: ``begin`` and ``commit`` of one trial (record + a real runner snapshot) with WAL and
  ``synchronous=FULL``, timed over ``--commits`` trials in a temporary directory on ``--dir``'s file
  system; baseline: a bare ``sqlite3`` INSERT + COMMIT of the same bytes with the same pragmas, in the
  same process, so the ratio shows what the store adds on top of the fsync.
- resume: what opening an interrupted session costs, from a database holding ``--trials`` trials (each
  with its snapshot), done as the console does it: ``Store(path)`` (read-only inspection incl.
  ``quick_check``, migration check), ``open_log(writer=True, take_over=True)``, then the
  ``core.runner.SessionRunner`` constructor (latest snapshot, ``mark_interrupted``, all records).
  Median of ``--runs`` runs; baseline: a bare ``SELECT`` of every trial row.  Target: < 0.5 s.
"""

from __future__ import annotations

import argparse
import os
import sqlite3
import tempfile
import time
from pathlib import Path

from core.memory_log import MemoryTrialLog
from core.protocols import CoverageReading, FlingOutcome, Phase, TrialRecord, TrialStatus
from core.runner import SessionConfig, SessionRunner
from core.timing import summarise_s
from sessions.log import dump_json, record_to_row
from sessions.store import Store

RESUME_TARGET_S = 0.5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--commits", type=int, default=300, help="trials committed in the commit bench")
    parser.add_argument("--trials", type=int, default=10_000, help="trials in the resume bench's database")
    parser.add_argument("--runs", type=int, default=7, help="resume runs (median reported)")
    parser.add_argument("--dir", default=None, help="where to put the temporary databases (default: $TMPDIR)")


class _Idle:
    """Executor and sensor that are never called: the resume benchmark only constructs the runner."""

    def execute(self, params):
        return FlingOutcome()

    def request_stop(self) -> None:
        pass

    def measure(self) -> CoverageReading:
        return CoverageReading(0.5)


def _snapshot(config: SessionConfig) -> dict:
    log = MemoryTrialLog()
    SessionRunner(config, _Idle(), _Idle(), log)
    return log.latest_snapshot()


def _trial(config: SessionConfig, idx: int, status: TrialStatus) -> TrialRecord:
    arm = config.space.arms()[idx % config.space.n_arms]
    return TrialRecord(idx, Phase.MAB, arm.centre, arm.index, status=status,
                       coverage=0.5 + (idx % 37) / 100 if status is TrialStatus.DONE else None,
                       durations_s={"reset": 9.5, "shake": 12.25, "fling": 4.75, "settle": 2.0},
                       started_at=1.8e9 + 45 * idx, finished_at=1.8e9 + 45 * idx + 44.5)


def bench_commit(root: Path, n: int, config: SessionConfig, snapshot: dict) -> dict:
    """Store commits and bare-sqlite commits interleaved, so both see the same disk and machine load."""
    raw = _RawSqlite(root / "raw.sqlite", snapshot)
    with Store(root / "commit.sqlite") as store:
        store.add_garment("bench", "towel")
        sid = store.create_session("bench", config, backend="bench")
        begin_s, commit_s, raw_s = [], [], []
        with store.open_log(sid) as log:
            log.commit_initial(snapshot)
            for i in range(n):
                running = _trial(config, i, TrialStatus.RUNNING)
                done = _trial(config, i, TrialStatus.DONE)
                t0 = time.perf_counter()
                log.begin(running)
                t1 = time.perf_counter()
                log.commit(done, snapshot)
                t2 = time.perf_counter()
                raw_s.append(raw.commit(i, done))
                commit_s.append(t2 - t1)
                begin_s.append(t1 - t0)
    raw.close()
    commit, baseline = summarise_s(commit_s), summarise_s(raw_s)
    return {"commit": commit, "begin": summarise_s(begin_s), "baseline_raw_sqlite_commit": baseline,
            "commit_vs_raw_median": commit["median_us"] / baseline["median_us"],
            "snapshot_bytes": len(dump_json(snapshot))}


class _RawSqlite:
    """The floor: one INSERT of the same bytes and COMMIT, WAL + synchronous=FULL, no store around it."""

    def __init__(self, path: Path, snapshot: dict) -> None:
        self.conn = sqlite3.connect(path, isolation_level=None)
        self.conn.execute("PRAGMA journal_mode = WAL")
        self.conn.execute("PRAGMA synchronous = FULL")
        self.conn.execute("CREATE TABLE t (idx INTEGER PRIMARY KEY, row TEXT, state TEXT)")
        self.state = dump_json(snapshot)

    def commit(self, idx: int, record: TrialRecord) -> float:
        row = dump_json(record_to_row(1, record))
        t0 = time.perf_counter()
        self.conn.execute("BEGIN")
        self.conn.execute("INSERT INTO t VALUES (?, ?, ?)", (idx, row, self.state))
        self.conn.execute("COMMIT")
        return time.perf_counter() - t0

    def close(self) -> None:
        self.conn.close()


def _build_resume_db(path: Path, n: int, config: SessionConfig, snapshot: dict) -> int:
    """A session with ``n`` committed trials and a snapshot each, the last one left RUNNING."""
    with Store(path) as store:
        store.add_garment("bench", "towel")
        sid = store.create_session("bench", config, backend="bench")
        state = dump_json(snapshot)
        rows = [record_to_row(sid, _trial(config, i, TrialStatus.DONE if i < n - 1 else TrialStatus.RUNNING))
                for i in range(n)]
        with store.db.atomic():  # building the fixture, not what is measured: one big transaction
            store.db["snapshots"].insert({"session_id": sid, "idx": -1, "state": state, "created_at": 0.0})
            store.db["trials"].insert_all(rows, batch_size=500)
            store.db["snapshots"].insert_all(({"session_id": sid, "idx": i, "state": state, "created_at": 0.0}
                                              for i in range(n - 1)), batch_size=500)
        return sid


def bench_resume(root: Path, n: int, runs: int, config: SessionConfig, snapshot: dict) -> dict:
    path = root / "resume.sqlite"
    sid = _build_resume_db(path, n, config, snapshot)
    total, open_s, lock_s, runner_s, raw_s = [], [], [], [], []
    for _ in range(runs):
        t0 = time.perf_counter()
        store = Store(path)
        t1 = time.perf_counter()
        log = store.open_log(sid, take_over=True)
        t2 = time.perf_counter()
        runner = SessionRunner(config, _Idle(), _Idle(), log)
        t3 = time.perf_counter()
        assert len(runner.records) == n
        # Put the RUNNING row back so every run resumes the same way; not timed.
        store.db.execute("UPDATE trials SET status = 'running', failure = NULL WHERE session_id = ? "
                         "AND idx = ?", [sid, n - 1])
        log.close()
        store.close()
        total.append(t3 - t0)
        open_s.append(t1 - t0)
        lock_s.append(t2 - t1)
        runner_s.append(t3 - t2)
        conn = sqlite3.connect(path)
        t4 = time.perf_counter()
        conn.execute("SELECT * FROM trials WHERE session_id = ? ORDER BY idx", [sid]).fetchall()
        raw_s.append(time.perf_counter() - t4)
        conn.close()
    resume, raw = summarise_s(total), summarise_s(raw_s)
    return {"trials": n, "database_mib": path.stat().st_size / 2**20, "resume": resume,
            "median_s": resume["median_us"] / 1e6, "target_s": RESUME_TARGET_S,
            "meets_target": resume["median_us"] / 1e6 < RESUME_TARGET_S,
            "open_store": summarise_s(open_s), "open_log_and_lock": summarise_s(lock_s),
            "runner_restore": summarise_s(runner_s), "baseline_raw_select_all_trials": raw,
            "resume_vs_raw_select_median": resume["median_us"] / raw["median_us"]}


def run(args: argparse.Namespace) -> dict:
    config = SessionConfig(seed=1)
    snapshot = _snapshot(config)
    with tempfile.TemporaryDirectory(prefix="flinglab-bench-", dir=getattr(args, "dir", None)) as tmp:
        root = Path(tmp)
        figures = {"directory": str(root.parent), "pid": os.getpid(),
                   "commit": bench_commit(root, args.commits, config, snapshot),
                   "resume": bench_resume(root, args.trials, args.runs, config, snapshot)}
    return figures
