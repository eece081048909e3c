"""The whole console flow on the digital twin, driven with Textual's pilot: a new session (garment,
auto-calibration from the twin's flat garment, safety check), learning to the stop rule, CEM, execution
and review with export — and resuming a session whose process was killed mid-trial, from the Sessions
screen.  The twin is kept small (coarse mesh, few trials) so the tests stay quick."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

from textual.widgets import Label, Static

from console.app import create_app
from console.components.arm_table import ArmTable
from console.components.modals import ConfirmModal
from console.testing import drive_new_session, press_button, showing, sync, wait_until
from core.protocols import FailureCode, TrialStatus
from sessions.store import Store

TWIN = {"refine": 0.6}
SHORT = {"stop": {"max_trials": 4, "ei_threshold": 0.5}, "cem": {"iterations": 1, "samples": 3, "elites": 2},
         "cem_repeats": 1, "model_trials": 1, "execution": {"rule": "zscore", "z": 1.0, "budget": 2}}
SIZE = (100, 30)


@sync
async def test_twin_flow_new_session_to_review_and_export(tmp_path):
    db = tmp_path / "twin.sqlite"
    app = create_app(db=str(db), config_overrides=SHORT, twin_overrides=TWIN)
    async with app.run_test(size=SIZE) as pilot:
        await drive_new_session(pilot, "towel-test", settle_s=60)
        cal = app.controller.calibration.summary()
        assert "100 % reference" in cal.text and not cal.warning
        await wait_until(pilot, lambda: any(r.phase.value == "cem" for r in app.records), 60, "CEM trials")
        mab = [r for r in app.records if r.phase.value == "mab"]
        assert 1 <= len(mab) <= 4 and all(r.status is TrialStatus.DONE for r in mab)
        await wait_until(pilot, lambda: app.dashboard.finished, 60, "the session to finish")
        await wait_until(pilot, lambda: app.current_mode == "review", what="the Review screen")
        app.switch_mode("execution")
        flings = [r for r in app.records if r.phase.value == "execution"]
        await wait_until(pilot, lambda: showing(app, "ExecutionScreen")
                         and app.screen.query_one("#execution-table").row_count == len(flings) >= 1,
                         what="the Execution screen's flings")
        assert "zscore" in str(app.screen.query_one("#execution-status", Static).render())
        assert app.screen.query_one("#best-action").row_count == 7  # the 7 fling parameters
        app.switch_mode("review")
        await wait_until(pilot, lambda: showing(app, "ReviewScreen"), what="the Review screen")
        summary = str(app.screen.query_one("#review-summary", Static).render())
        details = str(app.screen.query_one("#review-settings", Static).render())
        assert "finished" in summary and "best action: v23_max=" in details
        await pilot.press("g")  # the arms as a table
        view = app.screen.query_one("#review-arms-view")
        await wait_until(pilot, lambda: view.current == "review-arms", what="the arms' table")
        arms = app.screen.query_one("#review-arms", ArmTable).rows_shown
        assert sum(a.n for a in arms) == len(mab)  # every MAB trial is in the posterior
        await pilot.press("x")
        export_status = app.screen.query_one("#export-status", Label)
        await wait_until(pilot, lambda: "wrote" in str(export_status.render()), what="the export")
        path = Path(str(export_status.render()).removeprefix("wrote "))
        assert path.exists() and path.read_text().count("\n") == len(app.records) + 1  # header + trials
        await pilot.press("escape")  # Sessions: the finished session is listed and opens for review
        await wait_until(pilot, lambda: app.current_mode == "sessions", what="the Sessions screen")
        row = [str(c) for c in app.screen.query_one("#sessions-table").get_row_at(0)]
        assert row[2] == "finished" and row[3] == f"{len(app.records)}/{len(app.records)} counted"
        app.switch_mode("learning")  # leave, then open it again from the list
        app.switch_mode("sessions")
        await wait_until(pilot, lambda: showing(app, "SessionsScreen"), what="the Sessions screen again")
        await pilot.press("enter")
        await wait_until(pilot, lambda: app.current_mode == "review" and app.controller.session.read_only,
                         what="review")
        assert "finished" in str(app.screen.query_one("#review-summary", Static).render())
    coverages = [r.coverage for r in app.records]
    assert all(c is not None and 0.0 < c < 1.2 for c in coverages)
    assert len(set(coverages)) == len(coverages)  # measured from rendered frames, trial by trial
    with Store(db) as store:
        info = store.get_session(1)
        assert info.status == "finished" and info.backend == "twin"
        assert info.n_trials == len(app.records) and info.n_counted == len(app.records)
        phases = [r.phase.value for r in store.open_log(1, writer=False).records()]
        assert phases == [r.phase.value for r in app.records] and phases[-1] == "execution"
        assert "cem" in phases
        assert all(p.exists() for p in store.open_log(1, writer=False).image_paths(0).values())


CRASHING_RUN = """
import sys
from types import SimpleNamespace
from console.headless import run_headless
args = SimpleNamespace(robot="twin", host=None, camera=None, db=sys.argv[1], session=None,
                       garment="towel-test", category=None, algorithm="mab+cem", repeats=None,
                       prior="uninformed", max_trials=None, seed=3, json=False)
sys.exit(run_headless(args, config_overrides={short}, twin_overrides={twin}))
"""


def _running_trial_after(db: Path, n: int) -> bool:
    """Read-only peek (no schema work, no lock): a RUNNING trial with more than ``n`` trials before it."""
    if not db.exists():
        return False
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1.0) as con:
            rows = con.execute("SELECT idx FROM trials WHERE status = 'running'").fetchall()
    except sqlite3.Error:  # the schema is not there yet
        return False
    return any(idx >= n for (idx,) in rows)


def _kill_mid_trial(db: Path, after_trials: int) -> None:
    """Run a headless twin session in its own process and SIGKILL it while a trial runs."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    code = CRASHING_RUN.format(short=repr(SHORT), twin=repr(TWIN))
    proc = subprocess.Popen([sys.executable, "-c", code, str(db)], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if _running_trial_after(db, after_trials):
                break
            if proc.poll() is not None:
                raise AssertionError(f"the headless run ended (rc {proc.returncode}) before it was killed: "
                                     f"{proc.stderr.read()[-2000:]}")
            time.sleep(0.02)
        else:
            raise AssertionError("no trial in motion within 120 s")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()


@sync
async def test_resume_an_interrupted_session_from_the_sessions_screen(tmp_path):
    db = tmp_path / "crash.sqlite"
    _kill_mid_trial(db, after_trials=2)
    with Store(db) as store:
        before = store.open_log(1, writer=False).records()
    running = [r for r in before if r.status is TrialStatus.RUNNING]
    assert len(running) == 1
    app = create_app(db=str(db), config_overrides=SHORT, twin_overrides=TWIN)
    async with app.run_test(size=SIZE) as pilot:
        await wait_until(pilot, lambda: app.screen.query_one("#sessions-table").row_count == 1,
                         what="the sessions' list")
        table = app.screen.query_one("#sessions-table")
        row = [str(c) for c in table.get_row_at(0)]
        assert row[1] == "towel-test" and row[2] == "interrupted"
        assert row[3].endswith(f"/{len(before)} counted")
        details = str(app.screen.query_one("#session-details").render())
        assert "session 1: towel-test (towel, " in details and f"of {len(before)} trials" in details
        await pilot.press("enter")
        await wait_until(pilot, lambda: showing(app, ConfirmModal), 60, "the take-over question")
        body = str(app.screen.query_one(".modal-body", Static).render())
        assert "left open by a console that is no longer running" in body and "take_over" not in body
        await press_button(pilot, "#yes")
        await wait_until(pilot, lambda: app.current_mode == "learning", 60, "the resumed session")
        status = str(app.screen.query_one("#learning-status", Static).render())
        assert "interrupted" in status and "paused" in status
        assert len(app.records) == len(before)
        await pilot.press("p")
        await wait_until(pilot, lambda: app.dashboard.finished, 90, "the resumed session to finish")
    with Store(db) as store:
        after = store.open_log(1, writer=False).records()
        info = store.get_session(1)
    assert info.status == "finished"
    k = running[0].idx
    assert after[k].status is TrialStatus.INTERRUPTED and after[k].failure is FailureCode.INTERRUPTED
    assert after[k + 1].params == after[k].params  # the interrupted action is redone, not skipped
    assert [r.to_dict() for r in after[:k]] == [r.to_dict() for r in before[:k]]  # nothing committed lost
    assert json.dumps([r.idx for r in after]) == json.dumps(list(range(len(after))))
