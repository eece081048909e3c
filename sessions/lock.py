"""The single-writer lock on a session: one console (or headless run) at a time may append trials.

Two layers, for two jobs:

- an OS lock, ``fcntl.flock`` on a sidecar file ``<data dir>/locks/session-<id>.lock``.  The kernel
  drops it when the holder dies in any way (kill -9, crash, power cut), so "is the holder alive" is
  answered by trying to take it, not by guessing from a pid that may have been reused;
- a row in ``session_locks`` (and the same facts in the sidecar file) saying who holds it — host, pid,
  since when — so that a refused opener can be told whom to ask.

A row whose OS lock is free was left by a process that died: the lock is *stale*.  It is not taken
over silently (the operator should know the last trial was interrupted); ``take_over=True`` does it.
flock is per open file description, so a second writer inside the same process is refused too.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
import uuid
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import sqlite_utils

from sessions.errors import StoreError, translated
from sessions.schema import write_transaction

ACQUIRE_PATIENCE_S = 0.2  # how long acquire() waits out someone else's momentary probe (lock_state)


@dataclass(frozen=True)
class LockHolder:
    host: str
    pid: int
    since: float  # seconds since the epoch

    def describe(self, now: float | None = None) -> str:
        return f"pid {self.pid} on host {self.host} since {self.since_text(now)}"

    def since_text(self, now: float | None = None) -> str:
        when = datetime.fromtimestamp(self.since, UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
        ago = max(0.0, (now if now is not None else time.time()) - self.since)
        return f"{when} ({_ago(ago)} ago)"


class SessionLocked(StoreError):
    """The session is held for writing by someone else (``stale`` false), or was left locked by a
    process that is gone (``stale`` true: pass ``take_over=True`` to take it deliberately)."""

    def __init__(self, message: str, path: Path, session_id: int, holder: LockHolder | None,
                 stale: bool) -> None:
        super().__init__(message, path)
        self.session_id = session_id
        self.holder = holder
        self.stale = stale

    def for_operator(self) -> str:
        """What happened and what to do, in a lab's words (``str()`` speaks to a programmer)."""
        h, sid = self.holder, self.session_id
        if h is None:
            return (f"Session {sid} is being opened by another program right now. Only one console can run a "
                    "session: wait for it, or close it.")
        here = h.host == socket.gethostname()
        since = f"since {h.since_text()}"
        if not self.stale:
            where = "this computer" if here else f"host {h.host}"
            return (f"Session {sid} is open in another console: process {h.pid} on {where}, {since}. Only "
                    "one console can run a session: close it there first, or open this session there.")
        redo = ("Its last trial may have been cut short: resuming records that trial as interrupted and does "
                "its action again. Nothing that was committed is lost.")
        if here:
            return (f"Session {sid} was left open by a console that is no longer running (process {h.pid} on "
                    f"this computer, {since}). {redo}")
        return (f"Session {sid} was left open by a console on host {h.host} (process {h.pid}, {since}). This "
                f"computer cannot tell whether that console still runs: make sure no console on {h.host} has "
                f"this session open before resuming it here. {redo}")


def lock_file_path(data_dir: Path, session_id: int) -> Path:
    return data_dir / "locks" / f"session-{session_id}.lock"


class SessionLock:
    """A held lock; :meth:`release` (or closing the trial log) gives it up."""

    def __init__(self, db_path: Path, session_id: int, fd: int, holder: LockHolder, token: str) -> None:
        self.db_path = db_path
        self.session_id = session_id
        self.holder = holder
        self._fd: int | None = fd
        self._token = token

    @classmethod
    def acquire(cls, db: sqlite_utils.Database, db_path: Path, data_dir: Path, session_id: int, *,
                take_over: bool = False) -> SessionLock:
        sidecar = lock_file_path(data_dir, session_id)
        with translated(sidecar, "create lock file"):
            sidecar.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(sidecar, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            if not _flock_within(fd, fcntl.LOCK_EX, ACQUIRE_PATIENCE_S):
                holder = read_holder(db, session_id) or _sidecar_holder(fd)
                who = holder.describe() if holder else "another process (it has not written its name yet)"
                raise SessionLocked(f"session {session_id} in {db_path} is open for writing by {who}; "
                                    "close that console or run first", db_path, session_id, holder,
                                    stale=False) from None
            left = read_holder(db, session_id)
            if left is not None and not take_over:
                same_host = left.host == socket.gethostname()
                gone = ("that process is no longer running (its OS lock is free)" if same_host else
                        "its OS lock is free, but it was taken on another host: make sure nothing runs there")
                raise SessionLocked(f"session {session_id} in {db_path} was left locked by "
                                    f"{left.describe()}; {gone}. Its last trial may have been interrupted. "
                                    "Take the lock over deliberately (take_over=True) to resume.",
                                    db_path, session_id, left, stale=True)
            holder = LockHolder(socket.gethostname(), os.getpid(), time.time())
            token = uuid.uuid4().hex
            with translated(db_path, "record the session lock in"), write_transaction(db):
                db["session_locks"].upsert({"session_id": session_id, "host": holder.host, "pid": holder.pid,
                                            "since": holder.since, "token": token}, pk="session_id")
            os.ftruncate(fd, 0)
            facts = {"host": holder.host, "pid": holder.pid, "since": holder.since}
            os.pwrite(fd, json.dumps(facts).encode(), 0)
        except BaseException:
            os.close(fd)  # closing the descriptor releases the flock, if we took it
            raise
        return cls(db_path, session_id, fd, holder, token)

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self, db: sqlite_utils.Database) -> None:
        """Delete our lock row, then drop the OS lock.  Idempotent."""
        if self._fd is None:
            return
        try:
            with translated(self.db_path, "release the session lock in"), write_transaction(db):
                db.execute("DELETE FROM session_locks WHERE session_id = ? AND token = ?",
                           [self.session_id, self._token])
        finally:
            fd, self._fd = self._fd, None
            os.close(fd)


def lock_state(db: sqlite_utils.Database, data_dir: Path, session_id: int,
               row: LockHolder | None = None) -> str:
    """``held`` (a live process holds the OS lock), ``stale`` (a lock row but no live holder) or ``free``.

    ``row``: the lock row the caller already read, if any.  Probes with a shared flock for a moment;
    :meth:`SessionLock.acquire` waits up to ``ACQUIRE_PATIENCE_S`` for the exclusive one, so a probe
    never makes an opener fail.  The row is read again after the probe: a writer that opened or closed
    in between shows as a changed row, and the probe is repeated."""
    before = row if row is not None else read_holder(db, session_id)
    for _ in range(5):
        if _flock_held(lock_file_path(data_dir, session_id)):
            return "held"
        after = read_holder(db, session_id)
        if after == before:
            break
        before = after
    return "stale" if before is not None else "free"


def _flock_held(sidecar: Path) -> bool:
    try:
        fd = os.open(sidecar, os.O_RDONLY | os.O_CLOEXEC)
    except FileNotFoundError:
        return False
    try:
        return not _flock_within(fd, fcntl.LOCK_SH, 0.0)
    finally:
        os.close(fd)  # also drops the shared lock


def _flock_within(fd: int, kind: int, patience_s: float) -> bool:
    deadline = time.monotonic() + patience_s
    while True:
        try:
            fcntl.flock(fd, kind | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)


def read_holder(db: sqlite_utils.Database, session_id: int) -> LockHolder | None:
    row = db.execute("SELECT host, pid, since FROM session_locks WHERE session_id = ?",
                     [session_id]).fetchone()
    return LockHolder(row[0], int(row[1]), float(row[2])) if row else None


def _sidecar_holder(fd: int) -> LockHolder | None:
    try:
        d = json.loads(os.pread(fd, 4096, 0) or b"null")
        return LockHolder(str(d["host"]), int(d["pid"]), float(d["since"])) if d else None
    except (ValueError, KeyError, TypeError):
        return None


def _ago(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    if seconds < 172800:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"
