"""SVG snapshots of the main screens at 100x30 and at 80x24, the smallest terminal the README promises
(pytest-textual-snapshot).  Deterministic: the scripted test doubles with fixed seeds, trials held at a
fixed point, an empty database of this run's own (under a home directory of its own, so the Sessions
screen shows the same ``~/...`` path in every run), no clocks on screen.  Regenerate with
``--snapshot-update`` after a deliberate change (or a Textual bump) and look at the SVGs before
committing them."""

from __future__ import annotations

import threading

import pytest
from textual.widgets import Checkbox, Input, Label

from console.app import create_app
from console.testing import (
    ScriptedExecutor,
    ScriptedSensor,
    open_safety_step,
    scripted_backend_factory,
    start_session,
    wait_until,
)
from core.protocols import FailureCode
from core.vocabulary import DEFAULT_GRASP

SIZES = pytest.mark.parametrize("size", [(100, 30), (80, 24)], ids=["100x30", "80x24"])
SMALL = {"stop": {"max_trials": 6, "ei_threshold": 0.3}, "cem": {"iterations": 1}, "cem_repeats": 1,
         "model_trials": 1,
         "execution": {"rule": "zscore", "z": 1.0, "budget": 3}}


@pytest.fixture
def fresh_app(tmp_path, monkeypatch):
    """An app factory on the default database of a home directory made for this test."""
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.delenv("XDG_DATA_HOME", raising=False)
    monkeypatch.delenv("FLINGLAB_DB", raising=False)

    def make(executor=None, recover=None, frame_hw=None):
        executor = executor or ScriptedExecutor()
        sensor = ScriptedSensor(seed=7, frame_hw=frame_hw)
        factory = scripted_backend_factory(executor, sensor, recover=recover)
        return create_app(config_overrides=SMALL, backend_factory=factory)

    return make


@SIZES
def test_sessions_screen(snap_compare, fresh_app, size):
    assert snap_compare(fresh_app(), terminal_size=size)


def test_garment_screen(snap_compare, fresh_app):
    async def fill(pilot):
        await pilot.press("n")
        await wait_until(pilot, lambda: type(pilot.app.screen).__name__ == "GarmentScreen")
        pilot.app.screen.query_one("#name", Input).value = "tshirt-test"
        pilot.app.screen.query_one("#category").value = "tshirt"
        grasp = pilot.app.screen.query_one("#grasp")
        await wait_until(pilot, lambda: grasp.value == DEFAULT_GRASP["tshirt"], what="the t-shirt's grasp")

    assert snap_compare(fresh_app(), terminal_size=(100, 30), run_before=fill)


@SIZES
def test_safety_screen(snap_compare, fresh_app, size):
    async def to_safety(pilot):
        app = pilot.app
        await open_safety_step(pilot, "towel-test")
        await pilot.press("1")
        await wait_until(pilot, lambda: app.screen.query_one("#check-clear", Checkbox).value, what="box 1")
        box = app.screen.query_one("#check-grasp", Checkbox)
        box.focus()
        await wait_until(pilot, lambda: box.has_focus, what="box 2's focus")

    assert snap_compare(fresh_app(), terminal_size=size, run_before=to_safety)


@SIZES
def test_learning_screen_mid_session(snap_compare, fresh_app, size):
    hold = threading.Event()
    hold.set()
    executor = ScriptedExecutor(hold=hold, hold_from=4)

    async def learn(pilot):
        await start_session(pilot, "towel-test")
        await wait_until(pilot, lambda: executor.moving.is_set() and len(pilot.app.records) == 4)
        caption = pilot.app.screen.query_one("#last-caption", Label)
        await wait_until(pilot, lambda: str(caption.render()).startswith("trial 3 "), what="its picture")
        await pilot.pause()

    try:
        assert snap_compare(fresh_app(executor, frame_hw=(90, 160)), terminal_size=size, run_before=learn)
    finally:
        hold.clear()


@SIZES
def test_review_screen_after_execution(snap_compare, fresh_app, size):
    async def finish(pilot):
        await start_session(pilot, "towel-test")
        await wait_until(pilot, lambda: pilot.app.dashboard.finished and pilot.app.current_mode == "review")
        await pilot.pause()

    assert snap_compare(fresh_app(), terminal_size=size, run_before=finish)


def test_protective_stop_modal(snap_compare, fresh_app):
    executor = ScriptedExecutor(failures={1: FailureCode.PROTECTIVE_STOP})

    async def stop(pilot):
        await start_session(pilot, "towel-test")
        await wait_until(pilot, lambda: bool(pilot.app.screen.query("#recover")))
        await pilot.pause()

    assert snap_compare(fresh_app(executor, recover=lambda: "ok"), terminal_size=(100, 30), run_before=stop)
