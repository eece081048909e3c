"""The operator's log: one rotating file in the data folder, ``<data dir>/logs/flinglab.log``, written
through the standard ``logging`` module by every package (each module logs to ``logging.getLogger(
__name__)``), tracebacks included.  The console and the headless run set it up the same way; the
Sessions screen and every error dialog show where it is.
"""

from __future__ import annotations

import logging
import logging.handlers
from pathlib import Path

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
MAX_BYTES = 5 * 2**20  # five files of 5 MiB: weeks of sessions, and never a full disk
BACKUPS = 4
_FORMAT = "%(asctime)s %(levelname)-7s pid %(process)d %(threadName)s %(name)s: %(message)s"


def log_path_for(data_dir: Path) -> Path:
    return data_dir / "logs" / "flinglab.log"


class _OperatorLog(logging.handlers.RotatingFileHandler):
    """Marks the handler this module installed, so that setting up again replaces it."""


def setup_logging(data_dir: Path, level: str = "INFO") -> Path:
    """Send every record at ``level`` or above to the operator's log of ``data_dir``; its path."""
    if level not in LOG_LEVELS:
        raise ValueError(f"log level must be one of {', '.join(LOG_LEVELS)}, got {level!r}")
    path = log_path_for(data_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    root = logging.getLogger()
    for old in [h for h in root.handlers if isinstance(h, _OperatorLog)]:
        root.removeHandler(old)
        old.close()
    handler = _OperatorLog(path, maxBytes=MAX_BYTES, backupCount=BACKUPS, encoding="utf-8")
    handler.setFormatter(logging.Formatter(_FORMAT))
    root.addHandler(handler)
    root.setLevel(level)
    logging.captureWarnings(True)
    return path


def plain(markup: str) -> str:
    """A console line without its Rich markup, for the log file."""
    from rich.text import Text

    return Text.from_markup(markup).plain
