"""``SqliteTrialLog``: the durable trial log of one session, implementing ``core.protocols.TrialLog``.

Durability: ``begin`` writes the RUNNING row before the arm moves; ``commit`` writes the finished row,
the learner snapshot after it and the image paths in *one* transaction (WAL, ``synchronous=FULL``), so
after a kill -9 either all of a trial is there or none of its commit is (the RUNNING row remains, and
:meth:`SqliteTrialLog.mark_interrupted` turns it into INTERRUPTED on resume).  Image files are written
first, to a temporary name, fsynced and renamed into place; only then does the transaction reference
them — a crash in between leaves an unreferenced file, never a row pointing at nothing.

Threads: the log may be created in one thread and used in another (the console's runner worker);
each thread gets its own SQLite connection from the :class:`~sessions.store.Store` on first use.
Use one log from one thread at a time.
"""

from __future__ import annotations

import functools
import json
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from core.protocols import FailureCode, Phase, TrialRecord, TrialStatus
from sessions.errors import ReadOnlyLog, StoreError, translated
from sessions.lock import SessionLock
from sessions.schema import INITIAL_SNAPSHOT_IDX, write_transaction

if TYPE_CHECKING:
    from sessions.store import Store

IMAGE_KINDS = ("frame", "mask")
_TRIAL_COLUMNS = ("idx", "phase", "arm", "params", "status", "coverage", "failure", "message", "invalid",
                  "invalid_reason", "note", "warnings", "durations", "started_at", "finished_at")


class SqliteTrialLog:
    """Trial log of session ``session_id`` in ``store``; ``lock`` is None for a read-only log."""

    def __init__(self, store: Store, session_id: int, lock: SessionLock | None) -> None:
        self.store = store
        self.session_id = session_id
        self._lock = lock

    # -- TrialLog protocol ------------------------------------------------------------------------
    def records(self) -> list[TrialRecord]:
        with translated(self.store.path, "read trials from"):
            cur = self.store.db.execute(
                f"SELECT {', '.join(_TRIAL_COLUMNS)} FROM trials WHERE session_id = ? ORDER BY idx",
                [self.session_id])
            rows = cur.fetchall()
        return rows_to_records(rows, self.store.path)

    def latest_snapshot(self, before_idx: int | None = None) -> dict | None:
        bound = before_idx if before_idx is not None else 2**62
        with translated(self.store.path, "read the learner snapshot from"):
            row = self.store.db.execute(
                "SELECT state FROM snapshots WHERE session_id = ? AND idx < ? ORDER BY idx DESC LIMIT 1",
                [self.session_id, bound]).fetchone()
        return json.loads(row[0]) if row else None

    def commit_initial(self, snapshot: dict) -> None:
        self._check_writer("commit the initial snapshot")
        db = self.store.db
        with translated(self.store.path, "commit the initial snapshot to"), write_transaction(db):
            if db.execute("SELECT 1 FROM snapshots WHERE session_id = ? AND idx = ?",
                          [self.session_id, INITIAL_SNAPSHOT_IDX]).fetchone():
                raise StoreError(f"session {self.session_id} in {self.store.path} already has its initial "
                                 "snapshot; resume it instead of starting it again", self.store.path)
            db["snapshots"].insert({"session_id": self.session_id, "idx": INITIAL_SNAPSHOT_IDX,
                                    "state": dump_json(snapshot), "created_at": time.time()})

    def begin(self, record: TrialRecord) -> None:
        self._check_writer(f"begin trial {record.idx}")
        db = self.store.db
        row = record_to_row(self.session_id, record)
        row["status"] = TrialStatus.RUNNING.value
        with translated(self.store.path, f"record the start of trial {record.idx} in"), write_transaction(db):
            found = db.execute("SELECT status FROM trials WHERE session_id = ? AND idx = ?",
                               [self.session_id, record.idx]).fetchone()
            if found and found[0] != TrialStatus.RUNNING.value:
                raise StoreError(f"trial {record.idx} of session {self.session_id} is already recorded as "
                                 f"{found[0]}; begin() would overwrite it (trial indices never repeat)",
                                 self.store.path)
            upsert(db, "trials", row)
            self._touch(db)

    def commit(self, record: TrialRecord, snapshot: dict, images: Mapping[str, Any] | None = None) -> None:
        self._check_writer(f"commit trial {record.idx}")
        row = record_to_row(self.session_id, record)
        row.update(self._write_images(record.idx, images or {}))  # files first, then the rows that name them
        state = dump_json(snapshot)
        db = self.store.db
        with translated(self.store.path, f"commit trial {record.idx} to"), write_transaction(db):
            upsert(db, "trials", row)
            upsert(db, "snapshots", {"session_id": self.session_id, "idx": record.idx, "state": state,
                                     "created_at": time.time()})
            self._touch(db)

    # -- resume and session state -----------------------------------------------------------------
    def mark_interrupted(self, message: str = "the process ended while this trial was running") -> list[int]:
        """Turn every RUNNING trial of this session into INTERRUPTED (failure ``interrupted``), in one
        transaction; return the indices changed.  The runner calls it on resume."""
        self._check_writer("mark interrupted trials")
        db = self.store.db
        with translated(self.store.path, "mark interrupted trials in"), write_transaction(db):
            rows = db.execute(
                "UPDATE trials SET status = ?, failure = ?, message = ? WHERE session_id = ? AND status = ? "
                "RETURNING idx",
                [TrialStatus.INTERRUPTED.value, FailureCode.INTERRUPTED.value, message, self.session_id,
                 TrialStatus.RUNNING.value]).fetchall()
            if rows:
                self._touch(db)
        return sorted(r[0] for r in rows)

    def set_status(self, status: str, reason: str = "") -> None:
        """Record the session's status: ``running``, ``paused``, ``finished`` or ``aborted``."""
        self._check_writer(f"set the session status to {status!r}")
        self.store.set_session_status(self.session_id, status, reason)

    def image_paths(self, idx: int | None = None) -> dict:
        """Absolute paths of the frame and mask stored with trial ``idx`` (``{"frame": Path, ...}``, only
        those stored); with ``idx=None``, the same for every trial that has any: ``{idx: {...}}``."""
        where, args = ("AND idx = ?", [self.session_id, idx]) if idx is not None else ("", [self.session_id])
        with translated(self.store.path, "read image paths from"):
            rows = self.store.db.execute(
                "SELECT idx, frame_path, mask_path FROM trials WHERE session_id = ? "
                f"{where} AND (frame_path IS NOT NULL OR mask_path IS NOT NULL)", args).fetchall()
        root = self.store.path.parent
        found = {r[0]: {k: root / p for k, p in zip(IMAGE_KINDS, r[1:], strict=True) if p} for r in rows}
        return found.get(idx, {}) if idx is not None else found

    @property
    def writer(self) -> bool:
        return self._lock is not None and self._lock.held

    def close(self) -> None:
        """Release the writer lock (a running session becomes ``paused``).  Idempotent."""
        if self._lock is None or not self._lock.held:
            return
        db = self.store.db
        try:
            with translated(self.store.path, "pause session in"):
                db.execute("UPDATE sessions SET status = 'paused', updated_at = ? WHERE id = ? AND status = "
                           "'running'", [time.time(), self.session_id])
        finally:
            self._lock.release(db)

    def __enter__(self) -> SqliteTrialLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals --------------------------------------------------------------------------------
    def _check_writer(self, what: str) -> None:
        if not self.writer:
            raise ReadOnlyLog(f"cannot {what}: session {self.session_id} in {self.store.path} was opened "
                              "read-only (or its log is closed)", self.store.path)

    def _touch(self, db) -> None:
        db.execute("UPDATE sessions SET updated_at = ? WHERE id = ?", [time.time(), self.session_id])

    def _write_images(self, idx: int, images: Mapping[str, Any]) -> dict[str, str]:
        unknown = sorted(set(images) - set(IMAGE_KINDS))
        if unknown:
            raise ValueError(f"trial {idx}: unknown image kind(s) {', '.join(unknown)}; known: "
                             f"{', '.join(IMAGE_KINDS)}")
        columns = {}
        for kind in IMAGE_KINDS:
            image = images.get(kind)
            if image is None:
                continue
            rel = Path(self.store.data_dir.name) / "images" / f"session-{self.session_id:04d}" / \
                f"trial-{idx:05d}-{kind}.png"
            write_png(self.store.path.parent / rel, image, what=f"trial {idx} {kind}")
            columns[f"{kind}_path"] = rel.as_posix()
        return columns


def upsert(db, table: str, row: Mapping[str, Any]) -> None:
    """Insert ``row`` into ``table`` (key ``(session_id, idx)``) or update the columns it names.

    Same effect as sqlite-utils' ``Table.upsert``, minus the schema introspection that made it issue
    20-odd statements per call; this is the per-trial hot path."""
    db.execute(_upsert_sql(table, tuple(row)), list(row.values()))


@functools.lru_cache(maxsize=16)
def _upsert_sql(table: str, columns: tuple[str, ...]) -> str:
    updates = ", ".join(f"{c} = excluded.{c}" for c in columns if c not in ("session_id", "idx"))
    return (f"INSERT INTO {table} ({', '.join(columns)}) VALUES ({', '.join('?' * len(columns))}) "
            f"ON CONFLICT (session_id, idx) DO UPDATE SET {updates}")


# -- rows <-> records -----------------------------------------------------------------------------
def record_to_row(session_id: int, r: TrialRecord) -> dict[str, Any]:
    return {
        "session_id": session_id, "idx": int(r.idx), "phase": Phase(r.phase).value,
        "arm": None if r.arm is None else int(r.arm), "params": dump_json(dict(r.params)),
        "status": TrialStatus(r.status).value,
        "coverage": None if r.coverage is None else float(r.coverage),
        "failure": FailureCode(r.failure).value if r.failure else None, "message": r.message,
        "invalid": int(bool(r.invalid)), "invalid_reason": r.invalid_reason, "note": r.note,
        "warnings": dump_json(list(r.warnings)), "durations": dump_json(dict(r.durations_s)),
        "started_at": r.started_at, "finished_at": r.finished_at,
    }


# Resuming reads every trial: dict lookups instead of Enum(value) calls, and no json.loads for the
# common empty lists and dicts, made reading 10,000 bench trials 1.3x faster here.
_PHASES = {p.value: p for p in Phase}
_STATUSES = {s.value: s for s in TrialStatus}
_FAILURES = {f.value: f for f in FailureCode}


def rows_to_records(rows: list[tuple], path: Path) -> list[TrialRecord]:
    """Trial rows (``_TRIAL_COLUMNS`` order) as records; a row that does not parse names the file."""
    try:
        return [TrialRecord(
            idx=idx, phase=_PHASES[phase], params=json.loads(params), arm=arm, status=_STATUSES[status],
            coverage=coverage, failure=_FAILURES[failure] if failure else None, message=message,
            invalid=bool(invalid), invalid_reason=invalid_reason, note=note,
            warnings=tuple(json.loads(warnings)) if warnings != "[]" else (),
            durations_s=json.loads(durations) if durations != "{}" else {}, started_at=started_at,
            finished_at=finished_at)
            for (idx, phase, arm, params, status, coverage, failure, message, invalid, invalid_reason, note,
                 warnings, durations, started_at, finished_at) in rows]
    except (ValueError, KeyError) as exc:
        raise StoreError(f"cannot read trials from {path}: a stored trial is damaged or from an unknown "
                         f"version (bad value {exc})", path) from exc


def dump_json(value: Any) -> str:
    """JSON text of plain data; numpy scalars and arrays become numbers and lists (exact float repr)."""
    return json.dumps(value, separators=(",", ":"), default=_plain)


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot store a {type(value).__name__} in the session log: {value!r:.80}")


# -- image files ----------------------------------------------------------------------------------
def write_png(path: Path, image: Any, *, what: str) -> None:
    """Encode ``image`` (uint8 or bool, HxW or HxWx{1,3,4}) as PNG at ``path``: temp name, fsync, rename,
    fsync the directory."""
    import cv2  # only when an image is stored: OpenCV is slow to import

    arr = np.asarray(image)
    if arr.dtype == np.bool_:
        arr = arr.astype(np.uint8) * 255  # a boolean mask, stored as 0/255
    if arr.dtype != np.uint8 or arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] not in (1, 3, 4)):
        raise ValueError(f"{what}: expected a uint8 image of shape HxW or HxWx3, got {arr.dtype} "
                         f"{arr.shape}")
    ok, encoded = cv2.imencode(".png", arr)
    if not ok:
        raise ValueError(f"{what}: OpenCV could not encode the image as PNG")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with translated(path, f"write the {what} image"):
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            with open(tmp, "wb") as fh:
                fh.write(encoded.tobytes())
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
