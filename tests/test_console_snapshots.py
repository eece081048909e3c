"""SVG snapshots of the main screens at 100x30 (pytest-textual-snapshot).  Deterministic: the scripted
test doubles with fixed seeds, trials held at a fixed point, an empty database at a fixed path (the
Sessions screen shows where it writes), no clocks on screen.  Regenerate with ``--snapshot-update``
after a deliberate change (or a Textual bump) and look at the SVGs before committing them."""

from __future__ import annotations

import shutil
import threading
from pathlib import Path

from textual.widgets import Checkbox, Input

from console.app import create_app
from console.components.grasp import GripperPanel
from console.testing import (
    ScriptedExecutor,
    ScriptedSensor,
    drive_new_session,
    scripted_backend_factory,
    wait_until,
)
from core.protocols import FailureCode

SIZE = (100, 30)
SNAP_DB = Path("/tmp/flinglab-snapshots/console.sqlite")
SMALL = {"stop": {"max_trials": 6, "ei_threshold": 0.3}, "cem": {"iterations": 1}, "cem_repeats": 1,
         "model_trials": 1,
         "execution": {"rule": "zscore", "z": 1.0, "budget": 3}}


def fresh_app(executor=None, recover=None):
    shutil.rmtree(SNAP_DB.parent, ignore_errors=True)
    executor = executor or ScriptedExecutor()
    factory = scripted_backend_factory(executor, ScriptedSensor(seed=7), recover=recover)
    return create_app(db=str(SNAP_DB), config_overrides=SMALL, backend_factory=factory)


def test_sessions_screen(snap_compare):
    assert snap_compare(fresh_app(), terminal_size=SIZE)


def test_garment_screen(snap_compare):
    async def fill(pilot):
        await pilot.press("n")
        await wait_until(pilot, lambda: type(pilot.app.screen).__name__ == "GarmentScreen")
        pilot.app.screen.query_one("#name", Input).value = "tshirt-test"
        pilot.app.screen.query_one("#category").value = "tshirt"
        await pilot.pause()

    assert snap_compare(fresh_app(), terminal_size=SIZE, run_before=fill)


def test_safety_screen(snap_compare):
    async def to_safety(pilot):
        app = pilot.app
        await pilot.press("n")
        app.screen.query_one("#name", Input).value = "towel-test"
        await pilot.press("ctrl+n")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "CameraScreen")
        await pilot.press("ctrl+t")
        await wait_until(pilot, lambda: app.controller.calibration.problem() == "")
        await pilot.press("ctrl+n")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "GraspScreen")
        await wait_until(pilot, lambda: app.screen.query_one(GripperPanel).grasp_ok)
        await pilot.press("ctrl+n")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "SafetyScreen")
        app.screen.query_one("#check-clear", Checkbox).value = True
        app.screen.query_one("#check-grasp", Checkbox).focus()
        await pilot.pause()

    assert snap_compare(fresh_app(), terminal_size=SIZE, run_before=to_safety)


def test_learning_screen_mid_session(snap_compare):
    hold = threading.Event()
    hold.set()
    executor = ScriptedExecutor(hold=hold, hold_from=4)

    async def learn(pilot):
        await drive_new_session(pilot, "towel-test")
        await wait_until(pilot, lambda: executor.moving.is_set() and len(pilot.app.records) == 4)
        await pilot.pause()

    try:
        assert snap_compare(fresh_app(executor), terminal_size=SIZE, run_before=learn)
    finally:
        hold.clear()


def test_review_screen_after_execution(snap_compare):
    async def finish(pilot):
        await drive_new_session(pilot, "towel-test")
        await wait_until(pilot, lambda: pilot.app.dashboard.finished and pilot.app.current_mode == "review")
        await pilot.pause()

    assert snap_compare(fresh_app(), terminal_size=SIZE, run_before=finish)


def test_protective_stop_modal(snap_compare):
    executor = ScriptedExecutor(failures={1: FailureCode.PROTECTIVE_STOP})

    async def stop(pilot):
        await drive_new_session(pilot, "towel-test")
        await wait_until(pilot, lambda: bool(pilot.app.screen.query("#recover")))
        await pilot.pause()

    assert snap_compare(fresh_app(executor, recover=lambda: "ok"), terminal_size=SIZE, run_before=stop)
