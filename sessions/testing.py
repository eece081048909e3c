"""Test helpers for the sessions package: child processes that hold locks or die on purpose, and a
plainly synthetic executor and sensor for the resume tests.

The synthetic pair is *not* a garment model and does not pretend to be one: its "coverage" is an
arbitrary deterministic function of the seed, the index of the measurement within the session (the
number of trials already completed, taken from the log when the process starts) and the parameters,
so that an uninterrupted run and a killed-and-resumed run can be compared trial by trial.

Run as ``python -m sessions.testing COMMAND ...`` (the tests start it with ``subprocess``):

- ``hold-lock DB SESSION``: open the session for writing, print ``ready``, wait until killed;
- ``hold-exclusive DB``: hold an exclusive SQLite transaction on DB (another program locking the file);
- ``run DB SESSION [KILL] [--hold-at-end]``: resume the session with ``core.runner.SessionRunner`` on
  the synthetic executor and sensor; ``KILL`` = ``point:n`` sends SIGKILL to itself at the n-th
  (1-based) arrival at ``point`` — see :data:`KILL_POINTS`.  :func:`fork_resume` does the same in a
  forked child.  ``--hold-at-end``: after the last trial, print ``ended`` and wait to be killed instead
  of marking the session finished (a kill from outside at a random time then always lands mid-session).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import signal
import sqlite3
import sys
import threading
import time
from collections.abc import Mapping

import numpy as np

from core.params import Params
from core.protocols import CoverageReading, FailureCode, FlingOutcome, TrialRecord, TrialStatus

KILL_POINTS = (
    "begin",    # the learner has proposed; the RUNNING row is not yet written
    "plan",     # the RUNNING row is durable; the executor starts ("planning")
    "move",     # halfway through the executor's sleep ("the arm moves")
    "measure",  # the executor returned; the sensor is asked for coverage
    "commit",   # inside the trial's commit transaction, just before COMMIT
)


class KillSwitch:
    """SIGKILL this process at the n-th arrival at one point (a real kill -9, nothing cleaned up)."""

    def __init__(self, spec: str | None) -> None:
        self.point, self.n = None, 0
        if spec:
            point, _, n = spec.partition(":")
            if point not in KILL_POINTS or not n.isdigit() or int(n) < 1:
                raise ValueError(f"kill spec {spec!r}: expected POINT:N with POINT in "
                                 f"{', '.join(KILL_POINTS)}")
            self.point, self.n = point, int(n)
        self._count = 0

    def at(self, point: str) -> None:
        if point != self.point:
            return
        self._count += 1
        if self._count == self.n:
            os.kill(os.getpid(), signal.SIGKILL)
            time.sleep(10)  # the signal is delivered before this returns

    def watch_commits(self, conn: sqlite3.Connection) -> None:
        """Fire the ``commit`` point on each COMMIT of a transaction that wrote a learner snapshot."""
        wrote_snapshot = False

        def trace(sql: str) -> None:
            nonlocal wrote_snapshot
            head = sql.lstrip()[:200].upper()
            if head.startswith("INSERT") and "SNAPSHOTS" in head:
                wrote_snapshot = True
            elif head.startswith("COMMIT"):
                if wrote_snapshot:
                    self.at("commit")
                wrote_snapshot = False

        conn.set_trace_callback(trace)


def _unit_hash(*parts: object) -> float:
    digest = hashlib.blake2b(json.dumps(parts, sort_keys=True).encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big") / 2**64


class SyntheticExecutor:
    """Sleeps ``move_s`` as if an arm moved; fails (UNREACHABLE) for a deterministic ~``fail_rate`` of
    (attempt, parameters) pairs.  Synthetic: nothing here models a robot or a garment."""

    def __init__(self, seed: int, move_s: float = 0.02, fail_rate: float = 0.1,
                 kill: KillSwitch | None = None, start_attempt: int = 0) -> None:
        self.seed, self.move_s, self.fail_rate = seed, move_s, fail_rate
        self.attempt = start_attempt
        self.kill = kill or KillSwitch(None)
        self.last_params: Params | None = None
        self._stop = threading.Event()

    def execute(self, params: Params) -> FlingOutcome:
        self.kill.at("plan")
        self._stop.clear()
        self.last_params = dict(params)
        attempt, self.attempt = self.attempt, self.attempt + 1
        half = self.move_s / 2
        stopped = self._stop.wait(half)
        self.kill.at("move")
        stopped = stopped or self._stop.wait(half)
        if stopped:
            return FlingOutcome(FailureCode.STOPPED, "stop requested", {"move": half})
        if _unit_hash("fail", self.seed, attempt, _rounded(params)) < self.fail_rate:
            return FlingOutcome(FailureCode.UNREACHABLE, "synthetic failure", {"move": self.move_s})
        return FlingOutcome(None, "", {"move": self.move_s})

    def request_stop(self) -> None:
        self._stop.set()


class SyntheticSensor:
    """Coverage = a fixed smooth function of the parameters plus deterministic noise keyed by
    (seed, measurement index, parameters).  ``start_index``: trials already completed in the session."""

    def __init__(self, seed: int, executor: SyntheticExecutor, start_index: int = 0,
                 kill: KillSwitch | None = None) -> None:
        self.seed, self.executor, self.index = seed, executor, start_index
        self.kill = kill or KillSwitch(None)

    def measure(self) -> CoverageReading:
        self.kill.at("measure")
        params = self.executor.last_params or {}
        shape = sum(math.sin(3.0 * v + i) for i, v in enumerate(params.values())) / max(1, len(params))
        noise = _unit_hash("noise", self.seed, self.index, _rounded(params)) - 0.5
        self.index += 1
        return CoverageReading(coverage=float(np.clip(0.55 + 0.2 * shape + 0.1 * noise, 0.0, 1.0)))


def _rounded(params: Mapping[str, float]) -> dict[str, float]:
    return {k: round(float(v), 12) for k, v in params.items()}


def synthetic_pair(seed: int, records: list[TrialRecord], *, move_s: float = 0.02, fail_rate: float = 0.1,
                   kill: KillSwitch | None = None) -> tuple[SyntheticExecutor, SyntheticSensor]:
    """Executor and sensor that continue a session whose log holds ``records``.

    The executor's attempt counter starts at the number of finished (done or failed) trials, the
    sensor's measurement index at the number of done ones: interrupted trials never count, so a redo
    after a kill sees the same counters as the first try of that trial in an uninterrupted run.
    """
    finished = sum(r.status in (TrialStatus.DONE, TrialStatus.FAILED) for r in records)
    done = sum(r.status is TrialStatus.DONE for r in records)
    executor = SyntheticExecutor(seed, move_s, fail_rate, kill, start_attempt=finished)
    return executor, SyntheticSensor(seed, executor, done, kill)


def drive(runner) -> None:
    """Run a ``core.runner.SessionRunner`` to its end, unpausing after each pause (failed or
    interrupted trials pause a session for a person; here nobody needs to look)."""
    while not runner.finished:
        if runner.paused:
            runner.unpause()
        runner.step()


# -- child-process commands -----------------------------------------------------------------------
def resume_synthetic(db: str, session: int, kill: str = "", move_s: float = 0.02, *,
                     hold_at_end: bool = False) -> int:
    """Resume ``session`` (taking a stale lock over) and run it to its end on the synthetic pair; the
    ``run`` command, and the body of :func:`fork_resume`."""
    from core.runner import SessionConfig, SessionRunner
    from sessions.store import Store

    switch = KillSwitch(kill or None)
    store = Store(db)
    info = store.get_session(session)
    config = SessionConfig.from_dict(info.config)
    log = store.open_log(session, writer=True, take_over=True)
    switch.watch_commits(store.db.conn)
    begin = log.begin

    def begin_then(record: TrialRecord) -> None:
        switch.at("begin")
        begin(record)
    log.begin = begin_then  # instrument this child's log only
    executor, sensor = synthetic_pair(config.seed, log.records(), move_s=move_s, kill=switch)
    print("started", flush=True)
    drive(SessionRunner(config, executor, sensor, log))
    if hold_at_end:
        print("ended", flush=True)
        time.sleep(3600)
    log.set_status("finished", "synthetic run complete")
    log.close()
    return 0


def fork_resume(db: str, session: int, kill: str) -> int:
    """:func:`resume_synthetic` in a forked child process (no interpreter start-up: the kill tests
    stay fast); returns its exit code, ``-9`` when the kill switch fired.  The parent must hold no
    session lock while forking (a flock is shared with the child through the inherited descriptor)."""
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            code = resume_synthetic(db, session, kill)
        except BaseException:
            import traceback

            traceback.print_exc()
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status)


def _hold_lock(db: str, session: str) -> int:
    from sessions.store import Store

    store = Store(db)
    store.open_log(int(session), writer=True)
    print("ready", flush=True)
    time.sleep(3600)
    return 0


def _hold_exclusive(db: str) -> int:
    conn = sqlite3.connect(db, isolation_level=None)
    conn.execute("BEGIN EXCLUSIVE")
    print("ready", flush=True)
    time.sleep(3600)
    return 0


def main(argv: list[str]) -> int:
    command, *rest = argv
    if command == "hold-lock":
        return _hold_lock(*rest)
    if command == "hold-exclusive":
        return _hold_exclusive(*rest)
    if command == "run":
        hold = "--hold-at-end" in rest
        db, session, *kill = (a for a in rest if a != "--hold-at-end")
        return resume_synthetic(db, int(session), *kill, hold_at_end=hold)
    raise SystemExit(f"unknown command {command!r}")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
