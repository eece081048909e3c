"""The operator's log: a rotating file in the data folder, tracebacks included, the same from the console
and the headless run, its path on the Sessions screen and in every error dialog."""

from __future__ import annotations

import logging
import logging.handlers
import threading

from textual.widgets import Static

from console.app import create_app
from console.cli import build_parser
from console.components.modals import ErrorModal
from console.headless import run_headless
from console.logs import log_path_for, setup_logging
from console.testing import (
    ScriptedExecutor,
    ScriptedSensor,
    scripted_backend_factory,
    showing,
    start_session,
    sync,
    wait_until,
)
from sessions.paths import data_dir_for

SMALL = {"stop": {"max_trials": 6, "ei_threshold": 0.3}, "cem": {"iterations": 1}, "repeats": 1,
         "execution": {"rule": "zscore", "z": 1.0, "budget": 3}}


class BrokenOnSecondCall(ScriptedExecutor):
    """Raises (a bug, not a FailureCode) on its second call, once ``release`` is set."""

    def __init__(self) -> None:
        super().__init__()
        self.release = threading.Event()

    def execute(self, params):
        if self.calls == 1:
            self.calls += 1
            self.release.wait(60)
            raise RuntimeError("scripted bug in the executor")
        return super().execute(params)


def test_setup_writes_a_rotating_file_in_the_data_folder_with_tracebacks(tmp_path):
    path = setup_logging(tmp_path / "data", "INFO")
    assert path == log_path_for(tmp_path / "data") == tmp_path / "data" / "logs" / "flinglab.log"
    again = setup_logging(tmp_path / "data", "WARNING")  # a second setup replaces the first handler
    ours = [h for h in logging.getLogger().handlers if isinstance(h, logging.handlers.RotatingFileHandler)
            and h.baseFilename == str(path)]
    assert again == path and len(ours) == 1 and ours[0].maxBytes > 0 and ours[0].backupCount > 0
    logging.getLogger("robot.somewhere").info("not at WARNING")
    try:
        raise ValueError("the cause")
    except ValueError:
        logging.getLogger("console.somewhere").exception("it failed")
    ours[0].flush()
    text = path.read_text()
    assert "not at WARNING" not in text
    assert "ERROR" in text and "console.somewhere: it failed" in text
    assert "Traceback (most recent call last)" in text and "ValueError: the cause" in text


def test_log_level_option():
    parse = build_parser().parse_args
    assert parse([]).log_level == "INFO"
    assert parse(["--log-level", "DEBUG", "run"]).log_level == "DEBUG"
    assert parse(["run", "--log-level", "WARNING"]).log_level == "WARNING"


@sync
async def test_console_error_dialog_names_the_log_which_holds_the_traceback(tmp_path):
    db = tmp_path / "console.sqlite"
    log_path = log_path_for(data_dir_for(db))
    executor = BrokenOnSecondCall()
    app = create_app(db=str(db), config_overrides=SMALL,
                     backend_factory=scripted_backend_factory(executor, ScriptedSensor()))
    async with app.run_test(size=(100, 30)) as pilot:
        await wait_until(pilot, lambda: f"log {log_path}" in str(app.screen.query_one("#db-location", Static)
                                                                   .render()), what="the log's path")
        await start_session(pilot, "towel-test")
        executor.release.set()
        await wait_until(pilot, lambda: showing(app, ErrorModal)
                         and bool(app.screen.query("#error-body")), what="the error dialog")
        body = str(app.screen.query_one("#error-body", Static).render())
        assert "scripted bug in the executor" in body and f"operator's log: {log_path}" in body
    text = log_path.read_text()
    assert "started session 1 · towel-test" in text and "trial   0 mab" in text  # the session's events
    assert "robot loop stopped on an error" in text
    assert "Traceback (most recent call last)" in text
    assert "RuntimeError: scripted bug in the executor" in text


def test_headless_logs_the_same_way_and_says_where(tmp_path, capsys):
    db = tmp_path / "headless.sqlite"
    args = build_parser().parse_args(["run", "--db", str(db), "--garment", "towel-test", "--algorithm", "mab",
                                      "--seed", "1", "--log-level", "INFO"])
    executor = BrokenOnSecondCall()
    executor.release.set()
    factory = scripted_backend_factory(executor, ScriptedSensor())
    rc = run_headless(args, backend_factory=factory, config_overrides=SMALL)
    log_path = log_path_for(data_dir_for(db))
    err = capsys.readouterr().err
    assert rc == 2 and f"log {log_path}" in err.replace("\n", "")
    text = log_path.read_text()
    assert "headless run started" in text and "trial   0 mab" in text
    assert "Traceback (most recent call last)" in text
    assert "RuntimeError: scripted bug in the executor" in text
