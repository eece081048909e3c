"""Where FlingLab keeps its session database and the image files that belong to it.

Default location (XDG base directory spec): ``$XDG_DATA_HOME/flinglab/flinglab.sqlite``, or
``~/.local/share/flinglab/flinglab.sqlite`` when ``XDG_DATA_HOME`` is unset or empty.  The environment
variable ``FLINGLAB_DB`` overrides the default, and the ``--db`` option overrides both.  The directory
is created on first use.

Frames and masks live beside the database, under ``<db stem>-data/`` (so two databases in one folder
never share files): ``flinglab-data/images/session-0003/trial-00012-frame.png``; the trial rows store
these paths relative to the database's directory, so the database and its data folder can be moved
together.  Lock sidecar files for the single-writer lock are in ``<db stem>-data/locks/``.
"""

from __future__ import annotations

import os
from pathlib import Path

from sessions.errors import ReadOnlyDatabase

DB_FILENAME = "flinglab.sqlite"
ENV_DB = "FLINGLAB_DB"


def default_data_dir() -> Path:
    """``$XDG_DATA_HOME/flinglab`` or ``~/.local/share/flinglab`` (not created here)."""
    xdg = os.environ.get("XDG_DATA_HOME", "").strip()
    base = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".local" / "share"
    return base / "flinglab"


def default_db_path() -> Path:
    """``$FLINGLAB_DB`` if set, else the database file in :func:`default_data_dir` (not created here)."""
    env = os.environ.get(ENV_DB, "").strip()
    return Path(env).expanduser() if env else default_data_dir() / DB_FILENAME


def resolve_db_path(db: str | os.PathLike | None = None, *, create_dir: bool = True) -> Path:
    """The database the command works on: ``--db`` if given, else :func:`default_db_path`.

    Creates the containing directory (first run) unless ``create_dir`` is false; raises
    :class:`~sessions.errors.ReadOnlyDatabase` naming the directory when it cannot.
    """
    path = Path(db).expanduser() if db not in (None, "") else default_db_path()
    path = path.absolute()
    if create_dir:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ReadOnlyDatabase(f"cannot create the data directory {path.parent} for database "
                                   f"{path.name}: {exc.strerror or exc}", path) from exc
    return path


def data_dir_for(db_path: Path) -> Path:
    """The folder of image files and lock files that belongs to ``db_path``."""
    return db_path.parent / f"{db_path.stem}-data"


def describe_locations(db_path: Path) -> dict[str, str]:
    """What the console shows under "where am I writing": the database, its data folder, and why."""
    if os.environ.get(ENV_DB, "").strip() and Path(os.environ[ENV_DB]).expanduser().absolute() == db_path:
        source = f"${ENV_DB}"
    elif db_path == (default_data_dir() / DB_FILENAME).absolute():
        source = "default (XDG data directory)"
    else:
        source = "--db"
    return {"database": str(db_path), "files": str(data_dir_for(db_path)), "chosen_by": source}


def display_path(path: str | os.PathLike) -> str:
    """``path`` as the operator reads it: under the home directory as ``~/...`` (shorter in an 80-column
    terminal), else absolute."""
    p = Path(path).absolute()
    try:
        return "~/" + p.relative_to(Path.home()).as_posix()
    except ValueError:
        return str(p)
