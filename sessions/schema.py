"""The database file: opening it safely, its schema, and forward-only migrations.

The schema version lives in SQLite's ``user_version`` header field, written in the same transaction
as the migration that reaches it; ``application_id`` marks the file as FlingLab's.  Before anything
writes to an existing file it is inspected through a read-only connection: a file that is not SQLite,
not FlingLab's, damaged (``PRAGMA quick_check``) or written by a newer FlingLab is refused and left
byte-for-byte untouched.  Migrations only ever go forward.

Every connection runs in WAL mode with ``synchronous=FULL``: a commit returns only after the WAL is on
disk, so a kill -9 or a power cut after ``commit`` returns loses nothing (tests/test_sessions_resume.py).
"""

from __future__ import annotations

import sqlite3
import urllib.parse
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import sqlite_utils

from sessions.errors import NotADatabase, SchemaTooNew, StoreError, translated

APPLICATION_ID = 0x464C4E47  # "FLNG"
SQLITE_MAGIC = b"SQLite format 3\x00"

_READONLY, _CANTOPEN = 8, 14  # SQLite result codes

SESSION_STATUSES = ("created", "running", "paused", "finished", "aborted")

# Each migration: (version it produces, what it does, statements).  Append only; never edit a released one.
MIGRATIONS: tuple[tuple[int, str, tuple[str, ...]], ...] = (
    (1, "garments, calibrations, sessions, trials, learner snapshots, session locks", (
        """CREATE TABLE garments (
            id INTEGER PRIMARY KEY,
            name TEXT NOT NULL UNIQUE CHECK (length(name) > 0),
            category TEXT NOT NULL CHECK (length(category) > 0),
            role TEXT NOT NULL CHECK (role IN ('train', 'test')),
            notes TEXT NOT NULL DEFAULT '',
            created_at REAL NOT NULL
        ) STRICT""",
        """CREATE TABLE calibrations (
            id INTEGER PRIMARY KEY,
            garment_id INTEGER NOT NULL REFERENCES garments(id),
            created_at REAL NOT NULL,
            hsv_ranges TEXT,          -- JSON
            reference_area REAL,
            reference_unit TEXT,      -- 'px' or 'mm2'
            table_region TEXT,        -- JSON
            quality REAL,
            frame_path TEXT,          -- relative to the database's directory
            data TEXT NOT NULL        -- JSON: the calibration's own to_dict(), for an exact round trip
        ) STRICT""",
        "CREATE INDEX calibrations_garment ON calibrations(garment_id, created_at)",
        f"""CREATE TABLE sessions (
            id INTEGER PRIMARY KEY,
            garment_id INTEGER NOT NULL REFERENCES garments(id),
            calibration_id INTEGER REFERENCES calibrations(id),
            grasp_point TEXT NOT NULL DEFAULT '',
            prior_kind TEXT NOT NULL,
            algorithm TEXT NOT NULL,
            n_arms INTEGER,
            config TEXT NOT NULL,     -- JSON: core.runner.SessionConfig.to_dict()
            backend TEXT NOT NULL,
            operator TEXT NOT NULL DEFAULT '',
            status TEXT NOT NULL CHECK (status IN {SESSION_STATUSES!r}),
            status_reason TEXT NOT NULL DEFAULT '',
            created_at REAL NOT NULL,
            started_at REAL,
            updated_at REAL NOT NULL,
            finished_at REAL
        ) STRICT""",
        "CREATE INDEX sessions_garment ON sessions(garment_id)",
        """CREATE TABLE trials (
            session_id INTEGER NOT NULL REFERENCES sessions(id),
            idx INTEGER NOT NULL CHECK (idx >= 0),
            phase TEXT NOT NULL,
            arm INTEGER,
            params TEXT NOT NULL,     -- JSON: every fling parameter, name -> value
            status TEXT NOT NULL,
            coverage REAL,
            failure TEXT,
            message TEXT NOT NULL DEFAULT '',
            invalid INTEGER NOT NULL DEFAULT 0 CHECK (invalid IN (0, 1)),
            invalid_reason TEXT NOT NULL DEFAULT '',
            note TEXT NOT NULL DEFAULT '',
            warnings TEXT NOT NULL DEFAULT '[]',   -- JSON list
            durations TEXT NOT NULL DEFAULT '{}',  -- JSON: stage -> seconds
            started_at REAL,
            finished_at REAL,
            frame_path TEXT,          -- relative to the database's directory
            mask_path TEXT,
            PRIMARY KEY (session_id, idx)
        ) STRICT, WITHOUT ROWID""",
        """CREATE TABLE snapshots (
            session_id INTEGER NOT NULL REFERENCES sessions(id),
            idx INTEGER NOT NULL CHECK (idx >= -1),  -- -1: the initial snapshot, before any trial
            state TEXT NOT NULL,      -- JSON: learner state, RNG included
            created_at REAL NOT NULL,
            PRIMARY KEY (session_id, idx)
        ) STRICT, WITHOUT ROWID""",
        """CREATE TABLE session_locks (
            session_id INTEGER PRIMARY KEY REFERENCES sessions(id),
            host TEXT NOT NULL,
            pid INTEGER NOT NULL,
            since REAL NOT NULL,
            token TEXT NOT NULL
        ) STRICT""",
    )),
    (2, "study runs: which session ran which run of a study (flinglab study)", (
        """CREATE TABLE study_runs (
            study TEXT NOT NULL CHECK (length(study) > 0),
            run_key TEXT NOT NULL CHECK (length(run_key) > 0),
            session_id INTEGER NOT NULL UNIQUE REFERENCES sessions(id),
            spec TEXT NOT NULL,       -- JSON: the run's specification; a rerun must match it
            created_at REAL NOT NULL,
            PRIMARY KEY (study, run_key)
        ) STRICT""",
    )),
    # Trials may now be in the phases 'model' and 'evaluation' and session configurations carry more
    # settings (core.runner.SessionConfig.from_dict reads the older ones); a FlingLab of version 2
    # would misread both, so it is refused by the version check.  The index serves evaluation rows and
    # the prior library, which read trials by phase.
    (3, "trials by phase; model and evaluation phases", (
        "CREATE INDEX IF NOT EXISTS trials_phase ON trials(session_id, phase)",
    )),
)
SCHEMA_VERSION = MIGRATIONS[-1][0]
INITIAL_SNAPSHOT_IDX = -1


def connect(path: Path, *, busy_timeout_s: float) -> sqlite_utils.Database:
    """A read-write connection with the store's pragmas (WAL, synchronous=FULL, foreign keys, busy timeout).

    ``check_same_thread=False`` only so that :meth:`Store.close` can close every thread's connection
    from one thread; each connection is still used by the one thread that opened it.
    """
    with translated(path, "open database"):
        conn = sqlite3.connect(str(path), timeout=busy_timeout_s, check_same_thread=False)
        try:
            conn.execute(f"PRAGMA busy_timeout = {int(busy_timeout_s * 1000)}")
            mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise StoreError(f"cannot open database {path}: its file system does not support SQLite's "
                                 f"WAL mode (journal mode stayed {mode!r}); use a local disk", path)
            conn.execute("PRAGMA synchronous = FULL")
            conn.execute("PRAGMA foreign_keys = ON")
        except BaseException:
            conn.close()
            raise
    return sqlite_utils.Database(conn, execute_plugins=False)


def inspect_existing(path: Path, *, busy_timeout_s: float) -> int:
    """Check an existing file without writing to it; return its schema version (0 for an empty file).

    Raises :class:`NotADatabase` (not SQLite, not FlingLab's, damaged) or :class:`SchemaTooNew`.
    """
    with translated(path, "read database"), open(path, "rb") as fh:
        header = fh.read(100)
    if not header:
        return 0  # an empty file is an empty database to SQLite
    if len(header) < 100 or not header.startswith(SQLITE_MAGIC):
        raise NotADatabase(f"cannot open database {path}: it is not a SQLite database (it starts with "
                           f"{header[:16]!r}); it was not modified — choose another --db", path)
    uri = f"file:{urllib.parse.quote(str(path))}?mode=ro"
    with translated(path, "check database"):
        ro = None
        try:
            try:
                ro = sqlite3.connect(uri, uri=True, timeout=busy_timeout_s)
                version = ro.execute("PRAGMA user_version").fetchone()[0]
                app_id = ro.execute("PRAGMA application_id").fetchone()[0]
                tables = [r[0] for r in ro.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
            except sqlite3.OperationalError as exc:
                if (getattr(exc, "sqlite_errorcode", 0) & 0xFF) not in (_READONLY, _CANTOPEN):
                    raise
                # A WAL database in a directory we cannot write has no -shm to read through; the caller's
                # read-write open then fails with a clear message.  Check the header fields meanwhile.
                return _header_checks(path, header)
            _check_identity(path, version, app_id, tables)
            problems = [r[0] for r in ro.execute("PRAGMA quick_check(5)")]
        finally:
            if ro is not None:
                ro.close()
    if problems != ["ok"]:
        raise NotADatabase(f"cannot open database {path}: the file is damaged (quick_check: "
                           f"{'; '.join(problems)}); it was not modified — restore it from a backup", path)
    return version


def _header_checks(path: Path, header: bytes) -> int:
    version = int.from_bytes(header[60:64], "big")
    app_id = int.from_bytes(header[68:72], "big")
    _check_identity(path, version, app_id, tables=None)
    return version


def _check_identity(path: Path, version: int, app_id: int, tables: list[str] | None) -> None:
    if app_id != APPLICATION_ID and (app_id != 0 or version != 0 or tables):
        what = f"tables {', '.join(tables[:6])}" if tables else f"application_id {app_id:#x}"
        raise NotADatabase(f"cannot open database {path}: it is a SQLite database but not a FlingLab one "
                           f"({what}); it was not modified — choose another --db", path)
    if version > SCHEMA_VERSION:
        raise SchemaTooNew(f"cannot open database {path}: it has schema version {version}, written by a "
                           f"newer FlingLab; this one understands versions up to {SCHEMA_VERSION}. "
                           "Upgrade FlingLab; the file was not modified.", path)


@contextmanager
def write_transaction(db: sqlite_utils.Database) -> Iterator[sqlite_utils.Database]:
    """One write transaction that takes SQLite's write lock first (``BEGIN IMMEDIATE``), so another
    writer only makes it wait (the busy timeout).  sqlite-utils' ``atomic()`` begins a deferred
    transaction: when its first statement reads (``upsert`` does), a writer that commits before its
    first write makes that write fail at once with "database is locked" (WAL's stale snapshot), whatever
    the timeout.  Inside an open transaction it is a savepoint, as ``atomic()`` is."""
    if db.conn.in_transaction:
        with db.atomic():
            yield db
        return
    db.conn.execute("BEGIN IMMEDIATE")
    try:
        yield db
        db.conn.execute("COMMIT")
    except BaseException:
        if db.conn.in_transaction:
            db.conn.execute("ROLLBACK")
        raise


def migrate(db: sqlite_utils.Database, path: Path) -> int:
    """Bring the schema up to :data:`SCHEMA_VERSION` in one transaction; return the version found."""
    with translated(path, "migrate database"), write_transaction(db):  # the lock before the version
        found = db.conn.execute("PRAGMA user_version").fetchone()[0]
        app_id = db.conn.execute("PRAGMA application_id").fetchone()[0]
        tables = None if app_id == APPLICATION_ID else [
            r[0] for r in db.conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
        _check_identity(path, found, app_id, tables)
        for version, _what, statements in MIGRATIONS:
            if version <= found:
                continue
            for sql in statements:
                db.conn.execute(sql)
            db.conn.execute(f"PRAGMA user_version = {version}")
        if found < SCHEMA_VERSION:
            db.conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
    return found
