"""``Store``: the session database — garments, calibrations, sessions — and the door to trial logs.

Built on sqlite-utils 4.x (checked against 4.2.1 here): every write commits by itself unless it is
inside ``with write_transaction(db):`` (``sessions.schema``: one transaction that takes the write lock
first, nested blocks are savepoints);
``upsert`` needs the primary key; a connection belongs to the thread that uses it.  The store hands
each thread its own connection, opened lazily with the same pragmas (see :mod:`sessions.schema`).

Opening a file that exists first inspects it read-only; a file that is not a FlingLab database, is
damaged, or was written by a newer FlingLab is refused with a message naming it, and is left untouched.
"""

from __future__ import annotations

import json
import os
import threading
import time
import weakref
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import sqlite_utils

from core.params import ParamSpace
from core.protocols import TrialStatus
from core.vocabulary import GARMENT_ROLES
from sessions.errors import ReadOnlyDatabase, StoreError, UnknownGarment, UnknownSession, translated
from sessions.lock import LockHolder, SessionLock, lock_state, read_holder
from sessions.log import SqliteTrialLog, dump_json, write_png
from sessions.paths import data_dir_for, describe_locations, resolve_db_path
from sessions.schema import SESSION_STATUSES, connect, inspect_existing, migrate, write_transaction

_GARMENT_COLUMNS = "id, name, category, role, notes, created_at"


@dataclass(frozen=True)
class Garment:
    id: int
    name: str
    category: str
    role: str
    notes: str
    created_at: float


@dataclass(frozen=True)
class Calibration:
    id: int
    garment: str
    created_at: float
    data: dict  # the calibration's own to_dict() (vision.calibration.HSVCalibration.from_dict reads it)
    hsv_ranges: list | None
    reference_area: float | None
    reference_unit: str | None
    table_region: dict | None
    quality: float | None
    frame_path: Path | None  # absolute


@dataclass(frozen=True)
class SessionInfo:
    """One session and its progress, as the sessions list shows it."""

    id: int
    garment: str
    category: str
    role: str
    calibration_id: int | None
    grasp_point: str
    prior_kind: str
    algorithm: str
    n_arms: int | None
    config: dict
    backend: str
    operator: str
    status: str
    status_reason: str
    created_at: float
    started_at: float | None
    updated_at: float
    finished_at: float | None
    n_trials: int  # rows, whatever their status
    n_counted: int  # done, valid, with a coverage: what the learner was fed
    n_failed: int
    n_interrupted: int
    n_invalid: int
    n_running: int
    best_coverage: float | None
    last_phase: str | None
    holder: LockHolder | None  # who holds (or last held, if stale) the writer lock
    lock_state: str  # "held" (a live writer has it open now), "stale" (its writer died) or "free"

    @property
    def display_status(self) -> str:
        """``status``, except that a session whose writer died while running shows as ``interrupted``."""
        return "interrupted" if self.status == "running" and self.lock_state != "held" else self.status

    @property
    def needs_resume(self) -> bool:
        """Interrupted or paused, and nobody has it open: open it to resume."""
        return self.status in ("running", "paused") and self.lock_state != "held"


class Store:
    """The session database at ``path`` (``None``: :func:`sessions.paths.default_db_path`)."""

    def __init__(self, path: str | Path | None = None, *, busy_timeout_s: float = 5.0,
                 create: bool = True) -> None:
        self.path = resolve_db_path(path, create_dir=create)
        self.data_dir = data_dir_for(self.path)
        self.busy_timeout_s = float(busy_timeout_s)
        if self.path.exists():
            inspect_existing(self.path, busy_timeout_s=self.busy_timeout_s)
        elif not create:
            raise StoreError(f"no session database at {self.path}", self.path)
        _check_writable(self.path)
        self._local = threading.local()
        # Weak: a thread's connection goes (and closes) with its thread; close() closes the rest.
        self._all: weakref.WeakSet[sqlite_utils.Database] = weakref.WeakSet()
        self._all_lock = threading.Lock()
        migrate(self.db, self.path)

    # -- connections ------------------------------------------------------------------------------
    @property
    def db(self) -> sqlite_utils.Database:
        """This thread's connection (opened on first use)."""
        db = getattr(self._local, "db", None)
        if db is None:
            db = connect(self.path, busy_timeout_s=self.busy_timeout_s)
            self._local.db = db
            with self._all_lock:
                self._all.add(db)
        return db

    def close(self) -> None:
        """Close every thread's connection.  Call it when no other thread uses the store any more."""
        with self._all_lock:
            dbs, self._all = list(self._all), weakref.WeakSet()
        for db in dbs:
            db.close()
        self._local = threading.local()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def locations(self) -> dict[str, str]:
        """Where this store writes: ``database``, ``files`` and ``chosen_by`` (for the console)."""
        return describe_locations(self.path)

    @property
    def schema_version(self) -> int:
        return int(self.db.execute("PRAGMA user_version").fetchone()[0])

    # -- garments ---------------------------------------------------------------------------------
    def add_garment(self, name: str, category: str, role: str = "train", notes: str = "") -> Garment:
        name, category = name.strip(), category.strip()
        if not name:
            raise ValueError("garment name is empty")
        if not category:
            raise ValueError(f"garment {name!r}: category is empty")
        if role not in GARMENT_ROLES:
            raise ValueError(f"garment {name!r}: role must be one of {', '.join(GARMENT_ROLES)}, "
                             f"got {role!r}")
        db = self.db
        with translated(self.path, f"add garment {name!r} to"), write_transaction(db):
            if db.execute("SELECT 1 FROM garments WHERE name = ?", [name]).fetchone():
                raise ValueError(f"a garment named {name!r} already exists in {self.path}")
            db["garments"].insert({"name": name, "category": category, "role": role, "notes": notes,
                                   "created_at": time.time()})
        return self.get_garment(name)

    def ensure_garment(self, name: str, category: str, role: str = "train", notes: str = "") -> Garment:
        """The garment called ``name``, added if missing; an existing one must have the same category."""
        try:
            g = self.get_garment(name)
        except UnknownGarment:
            return self.add_garment(name, category, role, notes)
        if g.category != category.strip():
            raise ValueError(f"garment {name!r} exists with category {g.category!r}, not {category!r}")
        return g

    def get_garment(self, name: str) -> Garment:
        with translated(self.path, "read garments from"):
            row = self.db.execute(f"SELECT {_GARMENT_COLUMNS} FROM garments WHERE name = ?",
                                  [name]).fetchone()
        if row is None:
            raise UnknownGarment(f"no garment named {name!r} in {self.path}", self.path)
        return Garment(*row)

    def list_garments(self, category: str | None = None, role: str | None = None) -> list[Garment]:
        where, args = _where({"category": category, "role": role})
        with translated(self.path, "read garments from"):
            rows = self.db.execute(f"SELECT {_GARMENT_COLUMNS} FROM garments {where} ORDER BY category, name",
                                   args).fetchall()
        return [Garment(*r) for r in rows]

    # -- calibrations -----------------------------------------------------------------------------
    def add_calibration(self, garment: str, calibration: Any, *, table_region: Any = None, frame: Any = None,
                        quality: float | None = None) -> Calibration:
        """Store a calibration (``vision.calibration.HSVCalibration`` or its ``to_dict()``) for ``garment``,
        with its table region (object with ``to_dict()`` or a mapping) and the flat frame it came from."""
        g = self.get_garment(garment)
        data = _plain_dict(calibration, "calibration")
        region = None if table_region is None else _plain_dict(table_region, "table region")
        area, unit = ((data.get("reference_area_mm2"), "mm2") if data.get("reference_area_mm2") is not None
                      else (data.get("reference_area_px"), "px"))
        now = time.time()
        rel = None
        if frame is not None:  # the file first, then the row that names it (a crash between: an unused file)
            stamp = datetime.fromtimestamp(now, UTC).strftime("%Y%m%dT%H%M%S%fZ")
            rel = Path(self.data_dir.name) / "calibrations" / f"{g.id:04d}-{stamp}-frame.png"
            write_png(self.path.parent / rel, frame, what=f"calibration frame of {garment!r}")
        db = self.db
        with translated(self.path, "add a calibration to"), write_transaction(db):
            cal_id = db["calibrations"].insert({
                "garment_id": g.id, "created_at": now, "hsv_ranges": dump_json(data.get("ranges")),
                "reference_area": None if area is None else float(area), "reference_unit": unit,
                "table_region": None if region is None else dump_json(region),
                "quality": None if quality is None else float(quality), "data": dump_json(data),
                "frame_path": None if rel is None else rel.as_posix(),
            }).last_pk
        return self.get_calibration(cal_id)

    def get_calibration(self, calibration_id: int) -> Calibration:
        rows = self._calibrations("c.id = ?", [calibration_id])
        if not rows:
            raise StoreError(f"no calibration {calibration_id} in {self.path}", self.path)
        return rows[0]

    def latest_calibration(self, garment: str) -> Calibration | None:
        self.get_garment(garment)
        rows = self._calibrations("g.name = ?", [garment])
        return rows[-1] if rows else None

    def _calibrations(self, where: str, args: list) -> list[Calibration]:
        with translated(self.path, "read calibrations from"):
            rows = self.db.execute(
                "SELECT c.id, g.name, c.created_at, c.data, c.hsv_ranges, c.reference_area, "
                "c.reference_unit, c.table_region, c.quality, c.frame_path FROM calibrations c "
                f"JOIN garments g ON g.id = c.garment_id WHERE {where} ORDER BY c.created_at, c.id",
                args).fetchall()
        return [Calibration(r[0], r[1], r[2], json.loads(r[3]), json.loads(r[4]) if r[4] else None, r[5],
                            r[6], json.loads(r[7]) if r[7] else None, r[8],
                            self.path.parent / r[9] if r[9] else None) for r in rows]

    # -- sessions ---------------------------------------------------------------------------------
    def create_session(self, garment: str, config: Any, *, backend: str, grasp_point: str = "",
                       operator: str = "", calibration_id: int | None = None) -> int:
        """A new session (status ``created``) on ``garment``; ``config`` is a ``core.runner.SessionConfig``
        or its ``to_dict()``.  Returns the session id."""
        g = self.get_garment(garment)
        cfg = _plain_dict(config, "session configuration")
        algorithm = str(cfg.get("algorithm", ""))
        prior = cfg.get("prior") or {}
        prior_kind = str(prior.get("kind", "uninformed")) if isinstance(prior, Mapping) else "uninformed"
        n_arms = ParamSpace.from_dict(cfg["space"]).n_arms if isinstance(cfg.get("space"), Mapping) else None
        if calibration_id is not None:
            self.get_calibration(calibration_id)
        now = time.time()
        db = self.db
        with translated(self.path, "create a session in"), write_transaction(db):
            return int(db["sessions"].insert({
                "garment_id": g.id, "calibration_id": calibration_id, "grasp_point": grasp_point,
                "prior_kind": prior_kind, "algorithm": algorithm, "n_arms": n_arms, "config": dump_json(cfg),
                "backend": backend, "operator": operator, "status": "created", "status_reason": "",
                "created_at": now, "updated_at": now,
            }).last_pk)

    def get_session(self, session_id: int) -> SessionInfo:
        rows = self._sessions("s.id = ?", [int(session_id)])
        if not rows:
            raise UnknownSession(f"no session {session_id} in {self.path}", self.path)
        return rows[0]

    def list_sessions(self, garment: str | None = None, status: str | None = None,
                      role: str | None = None) -> list[SessionInfo]:
        """Sessions with their status and progress, newest first."""
        where, args = _where({"g.name": garment, "s.status": status, "g.role": role})
        return self._sessions(where.removeprefix("WHERE ") or "1", args)

    def set_session_status(self, session_id: int, status: str, reason: str = "") -> None:
        if status not in SESSION_STATUSES:
            raise ValueError(f"session status must be one of {', '.join(SESSION_STATUSES)}, got {status!r}")
        now = time.time()
        with translated(self.path, f"set the status of session {session_id} in"):
            cur = self.db.execute(
                "UPDATE sessions SET status = ?, status_reason = ?, updated_at = ?, "
                "started_at = CASE WHEN ? = 'running' THEN coalesce(started_at, ?) ELSE started_at END, "
                "finished_at = CASE WHEN ? IN ('finished', 'aborted') THEN ? ELSE finished_at END "
                "WHERE id = ?",
                [status, reason, now, status, now, status, now, int(session_id)])
        if cur.rowcount == 0:
            raise UnknownSession(f"no session {session_id} in {self.path}", self.path)

    def open_log(self, session_id: int, writer: bool = True, *, take_over: bool = False,
                 evaluate: bool = False) -> SqliteTrialLog:
        """The trial log of a session.  ``writer=True`` takes the single-writer lock (raises
        :class:`sessions.lock.SessionLocked` naming the holder; ``take_over=True`` takes a stale lock
        left by a dead process) and marks the session ``running``.  A finished session takes a writer
        only with ``evaluate=True``: its evaluation trials (``core.evaluation``) are appended to it, and
        it stays ``finished`` (its learning is done, and stays in the prior library, ``sessions.priors``,
        through the evaluation and after one that was interrupted)."""
        session_id = int(session_id)
        info = self.get_session(session_id)
        if not writer:
            return SqliteTrialLog(self, session_id, None)
        if info.status == "aborted" or (info.status == "finished" and not evaluate):
            raise StoreError(f"session {session_id} in {self.path} is {info.status}; it can be opened "
                             "read-only (writer=False) but not appended to"
                             + (" (a finished one takes evaluation trials)" if info.status == "finished"
                                else ""), self.path)
        lock = SessionLock.acquire(self.db, self.path, self.data_dir, session_id, take_over=take_over)
        try:
            if info.status != "finished":
                self.set_session_status(session_id, "running")
        except BaseException:
            lock.release(self.db)
            raise
        return SqliteTrialLog(self, session_id, lock)

    def _sessions(self, where: str, args: list) -> list[SessionInfo]:
        s = TrialStatus
        with translated(self.path, "read sessions from"):
            rows = self.db.execute(
                f"""SELECT s.id, g.name, g.category, g.role, s.calibration_id, s.grasp_point, s.prior_kind,
                    s.algorithm, s.n_arms, s.config, s.backend, s.operator, s.status, s.status_reason,
                    s.created_at, s.started_at, s.updated_at, s.finished_at,
                    count(t.idx),
                    count(CASE WHEN t.status = '{s.DONE}' AND t.invalid = 0 AND t.coverage IS NOT NULL
                          THEN 1 END),
                    count(CASE WHEN t.status = '{s.FAILED}' THEN 1 END),
                    count(CASE WHEN t.status = '{s.INTERRUPTED}' THEN 1 END),
                    count(CASE WHEN t.invalid = 1 THEN 1 END),
                    count(CASE WHEN t.status = '{s.RUNNING}' THEN 1 END),
                    max(CASE WHEN t.status = '{s.DONE}' AND t.invalid = 0 THEN t.coverage END),
                    (SELECT phase FROM trials WHERE session_id = s.id ORDER BY idx DESC LIMIT 1),
                    l.host, l.pid, l.since
                FROM sessions s JOIN garments g ON g.id = s.garment_id
                LEFT JOIN trials t ON t.session_id = s.id
                LEFT JOIN session_locks l ON l.session_id = s.id
                WHERE {where} GROUP BY s.id ORDER BY s.id DESC""", args).fetchall()
        out = []
        for r in rows:
            holder = LockHolder(r[26], int(r[27]), float(r[28])) if r[26] is not None else None
            state = lock_state(self.db, self.data_dir, r[0], holder)
            out.append(SessionInfo(*r[:9], json.loads(r[9]), *r[10:26], holder, state))
        return out

    def lock_holder(self, session_id: int) -> LockHolder | None:
        return read_holder(self.db, int(session_id))


def _check_writable(path: Path) -> None:
    """Name the read-only part up front; SQLite itself only says "unable to open" or "readonly"."""
    if path.exists() and not os.access(path, os.W_OK):
        raise ReadOnlyDatabase(f"cannot open database {path} for writing: the file is read-only "
                               "(check its permissions)", path)
    if not os.access(path.parent, os.W_OK | os.X_OK):
        what = "create it" if not path.exists() else f"create {path.name}-wal and {path.name}-shm beside it"
        raise ReadOnlyDatabase(f"cannot open database {path} for writing: its directory {path.parent} is "
                               f"read-only, and SQLite must {what}", path)


def _plain_dict(value: Any, what: str) -> dict:
    if hasattr(value, "to_dict"):
        value = value.to_dict()
    if not isinstance(value, Mapping):
        raise TypeError(f"{what} must be a mapping or have to_dict(), got {type(value).__name__}")
    return json.loads(dump_json(dict(value)))


def _where(filters: Mapping[str, Any]) -> tuple[str, list]:
    parts, args = [], []
    for column, value in filters.items():
        if value is not None:
            parts.append(f"{column} = ?")
            args.append(value)
    return ("WHERE " + " AND ".join(parts)) if parts else "", args
