"""Errors of the session store.  Every message names the database file and the cause, so an operator
who sees one on the console knows which file to look at and what went wrong.
"""

from __future__ import annotations

import sqlite3
from contextlib import contextmanager
from pathlib import Path


class StoreError(RuntimeError):
    """The session database could not be used; ``path`` is the file concerned."""

    def __init__(self, message: str, path: Path | str | None = None) -> None:
        super().__init__(message)
        self.path = Path(path) if path is not None else None


class NotADatabase(StoreError):
    """The file is not a SQLite database, not a FlingLab one, or it is damaged."""


class SchemaTooNew(StoreError):
    """The database was written by a newer FlingLab; it is left untouched."""


class DatabaseBusy(StoreError):
    """Another program holds a lock on the database file for longer than the busy timeout."""


class ReadOnlyDatabase(StoreError):
    """The database, or the directory it lives in, cannot be written."""


class DiskFull(StoreError):
    """The disk (or the database's page limit) is full; the write was rolled back."""


class UnknownSession(StoreError, LookupError):
    """No session with that id."""


class UnknownGarment(StoreError, LookupError):
    """No garment with that name."""


class ReadOnlyLog(StoreError):
    """A write was attempted on a trial log opened with ``writer=False``."""


# SQLite primary result codes (https://sqlite.org/rescode.html); extended codes carry them in the low byte.
_BUSY, _LOCKED, _READONLY, _IOERR, _CORRUPT, _FULL, _CANTOPEN, _NOTADB = 5, 6, 8, 10, 11, 13, 14, 26


def translate(exc: sqlite3.Error, path: Path | str, action: str) -> StoreError:
    """Map a ``sqlite3`` error raised while doing ``action`` on ``path`` to a specific :class:`StoreError`."""
    code = (getattr(exc, "sqlite_errorcode", None) or 0) & 0xFF
    cause = str(exc)
    where = f"{action} {path}"
    if code in (_BUSY, _LOCKED) or "database is locked" in cause:
        return DatabaseBusy(f"cannot {where}: another program holds a lock on the file ({cause}); "
                            "close it (another console, a sqlite3 shell, a backup tool) and retry", path)
    if code == _FULL or "disk is full" in cause:
        return DiskFull(f"cannot {where}: the disk or the database's size limit is full ({cause}); the "
                        "write was rolled back, everything committed before is intact — free space and "
                        "retry", path)
    if code == _READONLY or "readonly" in cause:
        return ReadOnlyDatabase(f"cannot {where}: the file or its directory is read-only ({cause}); "
                                "SQLite needs write access to the file and to its directory "
                                "(for the -wal and -shm files)", path)
    if code == _CANTOPEN or "unable to open" in cause:
        return ReadOnlyDatabase(f"cannot {where}: the file cannot be opened or created ({cause}); check "
                                "that the directory exists and is writable", path)
    if code in (_NOTADB, _CORRUPT) or "not a database" in cause or "malformed" in cause:
        return NotADatabase(f"cannot {where}: the file is not a usable SQLite database ({cause}); it was "
                            "not modified — restore it from a backup or choose another --db", path)
    if code == _IOERR:
        return StoreError(f"cannot {where}: disk I/O error ({cause})", path)
    return StoreError(f"cannot {where}: {cause}", path)


@contextmanager
def translated(path: Path | str, action: str):
    """Re-raise ``sqlite3`` and OS errors inside the block as :class:`StoreError` naming ``path``."""
    try:
        yield
    except sqlite3.Error as exc:
        raise translate(exc, path, action) from exc
    except PermissionError as exc:
        raise ReadOnlyDatabase(f"cannot {action} {path}: permission denied ({exc})", path) from exc
    except OSError as exc:
        if exc.errno == 28:  # ENOSPC
            raise DiskFull(f"cannot {action} {path}: no space left on device ({exc})", path) from exc
        raise StoreError(f"cannot {action} {path}: {exc}", path) from exc
