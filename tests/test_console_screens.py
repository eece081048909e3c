"""Pilot tests of the console's screens and behaviour, with the runner driven by the scripted test
doubles of ``console.testing`` (no physics: their coverage ignores the fling parameters).  The whole
flow on the digital twin is in ``test_console_twin.py``."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
import threading

import pytest
from textual.widgets import Button, Input, Label, RadioButton, Select, Static

from console.app import create_app, prepare_terminal
from console.components.arm_grid import ArmGrid
from console.components.arm_table import ArmTable
from console.components.modals import (
    ConfirmModal,
    CorrectCoverageModal,
    ErrorModal,
    ProtectiveStopModal,
    ReasonModal,
)
from console.messages import LoopEnded, RunnerEvent, StartSession
from console.testing import (
    ScriptedExecutor,
    ScriptedSensor,
    drive_new_session,
    notified,
    open_safety_step,
    press_button,
    scripted_backend_factory,
    showing,
    start_session,
    sync,
    wait_until,
)
from core.protocols import FailureCode, TrialStatus
from sessions.store import Store

SMALL = {"stop": {"max_trials": 6, "ei_threshold": 0.3}, "cem": {"iterations": 1}, "cem_repeats": 1,
         "model_trials": 1,
         "execution": {"rule": "zscore", "z": 1.0, "budget": 3}}
LONG = {**SMALL, "stop": {"max_trials": 20, "ei_threshold": 0.001}}
SIZE = (100, 30)


def make_app(tmp_path, executor=None, sensor=None, recover=None, overrides=SMALL):
    executor = executor or ScriptedExecutor()
    sensor = sensor or ScriptedSensor()
    app = create_app(db=str(tmp_path / "console.sqlite"),
                     backend_factory=scripted_backend_factory(executor, sensor, recover=recover),
                     config_overrides=overrides)
    return app, executor, sensor


def text_of(widget) -> str:
    return str(widget.render())


def has_words(app, selector: str, *words: str) -> bool:
    """The widget ``selector`` of the screen on top shows every one of ``words``."""
    text = text_of(app.screen.query_one(selector))
    return all(w in text for w in words)


@sync
async def test_new_session_runs_to_review_and_navigation_keeps_the_loop(tmp_path):
    hold = threading.Event()
    hold.set()  # the first trial stays "in motion" while we navigate away and back
    app, ex, _ = make_app(tmp_path, ScriptedExecutor(motion_s=0.01, hold=hold))
    events = []  # the typed messages the robot worker posted, in the order the App received them

    def hook(message) -> None:
        if isinstance(message, RunnerEvent):
            events.append(type(message.event).__name__)
        elif isinstance(message, LoopEnded):
            events.append(f"LoopEnded:{message.reason}")

    async with app.run_test(size=SIZE, message_hook=hook) as pilot:
        await drive_new_session(pilot, "towel-test")
        await wait_until(pilot, ex.moving.is_set, what="the first trial to start")
        await pilot.press("escape")  # to Sessions while the arm moves
        await wait_until(pilot, lambda: app.current_mode == "sessions", what="the Sessions screen")
        assert app.robot_busy, "navigating away must not stop the robot worker"
        hold.clear()
        await wait_until(pilot, lambda: len(app.records) >= 3, what="trials while on the Sessions screen")
        ex.hold_from = ex.calls + 1
        hold.set()  # hold a coming trial in motion while we look at the Learning screen
        app.switch_mode("learning")
        await wait_until(pilot, lambda: has_words(app, "#learning-status", "phase", "last coverage"),
                         what="the Learning screen's status")
        grid = app.screen.query_one("#arm-grid", ArmGrid)
        await wait_until(pilot, lambda: grid.row_count == 4, what="the grid")
        assert sorted(grid.layout_shown.positions) == list(range(16))
        await pilot.press("g")  # the table shows them too
        arms = app.screen.query_one("#arm-table", ArmTable)
        await wait_until(pilot, lambda: len(arms.rows_shown) == 16 and arms.row_count == 16, what="the table")
        hold.clear()
        await wait_until(pilot, lambda: app.dashboard.finished, what="the session to finish")
        await wait_until(pilot, lambda: app.current_mode == "review", what="the Review screen")
        await wait_until(pilot, lambda: has_words(app, "#review-summary", "finished", "execution"),
                         what="the review's summary")
    n = len(app.records)
    assert events.count("TrialStarted") == events.count("TrialFinished") == n
    assert events.count("PhaseChanged") == 4  # mab -> cem -> model -> execution -> done
    assert events[-3:] == ["PhaseChanged", "SessionFinished", "LoopEnded:finished"]
    phases = [r.phase.value for r in app.records]
    assert phases[:6] == ["mab"] * 6 and "cem" in phases and phases[-1] == "execution"
    with Store(tmp_path / "console.sqlite") as store:
        info = store.get_session(1)
        assert info.status == "finished"
        assert info.n_trials == len(app.records) == ex.calls
        assert info.grasp_point == "centre_top" and info.garment == "towel-test"
        cal = store.get_calibration(info.calibration_id)
        assert cal.reference_area and cal.reference_area > 0 and cal.frame_path is not None


@sync
async def test_stop_key_halts_motion_even_from_a_text_field(tmp_path):
    hold = threading.Event()
    hold.set()
    app, ex, _ = make_app(tmp_path, ScriptedExecutor(hold=hold, hold_from=2), overrides=LONG)
    async with app.run_test(size=SIZE) as pilot:
        await start_session(pilot, "towel-test")
        await wait_until(pilot, ex.moving.is_set, what="a trial in motion")
        app.push_screen(CorrectCoverageModal(None))  # an Input has the focus now
        await wait_until(pilot, lambda: showing(app, CorrectCoverageModal) and isinstance(app.focused, Input),
                         what="the modal's field to have the focus")
        await pilot.press("ctrl+x")
        # the worker ends, then the App reads its last reports (the stopped trial, the pause)
        await wait_until(pilot, lambda: not app.robot_busy and app.dashboard.state == "paused",
                         what="the worker to stop and the session to pause")
        assert ex.stop_requests >= 1
        last = app.records[-1]
        assert last.status is TrialStatus.FAILED and last.failure is FailureCode.STOPPED
        assert app.dashboard.state == "paused"
        n = len(app.records)
        hold.clear()
        await pilot.press("escape")  # close the modal
        await wait_until(pilot, lambda: not showing(app, CorrectCoverageModal), what="the modal to close")
        app.switch_mode("learning")
        await wait_until(pilot, lambda: showing(app, "LearningScreen"), what="the Learning screen")
        await pilot.press("p")  # resume: the stopped action is redone, the session goes on
        await wait_until(pilot, lambda: len(app.records) > n + 1, what="trials after resuming")
        assert app.records[n].params == last.params
    with Store(tmp_path / "console.sqlite") as store:
        failed = [r for r in store.open_log(1, writer=False).records() if r.failure is FailureCode.STOPPED]
        assert len(failed) == 1


@sync
async def test_protective_stop_opens_guided_recovery_and_resumes(tmp_path):
    recovered, unlocked = [], threading.Event()

    def recover() -> str:
        recovered.append(1)
        unlocked.wait(60)  # the controller's unlock takes its time
        return "protective stop cleared"

    app, _, _ = make_app(tmp_path, ScriptedExecutor(failures={2: FailureCode.PROTECTIVE_STOP}),
                         recover=recover)
    async with app.run_test(size=SIZE) as pilot:
        await start_session(pilot, "towel-test")
        await wait_until(pilot, lambda: showing(app, ProtectiveStopModal), what="the modal")
        assert not app.robot_busy and len(app.records) == 3
        modal = app.screen
        assert modal.query_one("#resume", Button).disabled  # no resuming before recovery
        await press_button(pilot, "#recover")
        await wait_until(pilot, lambda: recovered == [1], what="the recovery to start")
        await pilot.press("escape")  # while the recovery runs, the dialog stays and says why
        await wait_until(pilot, lambda: notified(app, "Recover is running"), what="the refusal to close")
        assert app.screen is modal and modal.recovering and modal.query_one("#keep", Button).disabled
        unlocked.set()
        await wait_until(pilot, lambda: not modal.query_one("#resume", Button).disabled, what="recovery")
        assert recovered == [1]
        assert "cleared" in text_of(modal.query_one("#pstop-status", Label))
        await press_button(pilot, "#resume")
        await wait_until(pilot, lambda: len(app.records) >= 5, what="trials after recovery")
        assert app.records[3].params == app.records[2].params  # the stopped action is redone
    with Store(tmp_path / "console.sqlite") as store:
        assert [r.failure for r in store.open_log(1, writer=False).records()].count(
            FailureCode.PROTECTIVE_STOP) == 1


@pytest.mark.parametrize("lost", ["camera", "robot"])
@sync
async def test_losing_the_camera_or_the_robot_says_so_and_leaves_the_session_resumable(tmp_path, lost):
    if lost == "camera":
        app, _, _ = make_app(tmp_path, sensor=ScriptedSensor(camera_failures=(1,)))
        title = "Camera lost"
    else:
        app, _, _ = make_app(tmp_path, ScriptedExecutor(failures={1: FailureCode.CONNECTION_LOST}))
        title = "Robot lost"
    async with app.run_test(size=SIZE) as pilot:
        await start_session(pilot, "towel-test")
        await wait_until(pilot, lambda: showing(app, ErrorModal), what=f"the {lost}-lost message")
        await wait_until(pilot, lambda: bool(app.screen.query("#error-title")))
        assert title in text_of(app.screen.query_one("#error-title", Label))
        body = text_of(app.screen.query_one("#error-body", Static))
        assert "scripted" in body and "resum" in body  # the driver's/camera's own words, and what next
    with Store(tmp_path / "console.sqlite") as store:
        info = store.get_session(1)
        assert info.status == "paused" and info.n_failed == 1 and info.n_counted == 1


@sync
async def test_mark_invalid_and_correct_coverage_reach_the_database(tmp_path):
    hold = threading.Event()
    hold.set()
    app, ex, _ = make_app(tmp_path, ScriptedExecutor(hold=hold, hold_from=2), overrides=LONG)
    async with app.run_test(size=SIZE) as pilot:
        await start_session(pilot, "towel-test")
        await wait_until(pilot, ex.moving.is_set, what="the third trial in motion")
        await pilot.press("p")  # pause between trials: the one in motion finishes first
        hold.clear()
        await wait_until(pilot, lambda: not app.robot_busy, what="the pause")
        assert len(app.records) == 3 and app.dashboard.state == "paused"
        await pilot.press("c")
        await wait_until(pilot, lambda: showing(app, CorrectCoverageModal), what="the correction dialog")
        app.screen.query_one("#coverage", Input).value = "150.5"
        await press_button(pilot, "#save")
        error = app.screen.query_one("#correct-error", Label)
        await wait_until(pilot, lambda: "outside" in text_of(error), what="the range error")
        app.screen.query_one("#coverage", Input).value = "71.5"
        note = app.screen.query_one("#note", Input)
        note.value = "sleeve folded under, mask missed it"
        note.focus()
        await pilot.press("enter")
        await wait_until(pilot, lambda: app.records[-1].coverage == pytest.approx(0.715) and not showing(
            app, CorrectCoverageModal), what="the corrected coverage")
        corrected = app.records[-1]
        await pilot.press("i")
        await wait_until(pilot, lambda: showing(app, ReasonModal), what="the reason dialog")
        app.screen.query_one("#reason", Input).value = "garment slipped in the gripper"
        await pilot.press("enter")
        await wait_until(pilot, lambda: app.records[-1].invalid and not showing(app, ReasonModal),
                         what="the trial marked invalid")
        await pilot.press("a")  # abort: asks first, then closes the session for good
        await wait_until(pilot, lambda: showing(app, ConfirmModal), what="the abort question")
        await press_button(pilot, "#yes")
        await wait_until(pilot, lambda: app.current_mode == "review", what="the aborted session's review")
        assert "aborted" in text_of(app.screen.query_one("#review-summary", Static))
    with Store(tmp_path / "console.sqlite") as store:
        assert store.get_session(1).status == "aborted"
        last = store.open_log(1, writer=False).records()[corrected.idx]
        assert last.coverage == pytest.approx(0.715) and last.note.startswith("sleeve")
        assert last.invalid and last.invalid_reason == "garment slipped in the gripper"


@sync
async def test_a_session_open_elsewhere_is_refused_with_the_holder_named(tmp_path):
    hold = threading.Event()
    hold.set()
    app, ex, _ = make_app(tmp_path, ScriptedExecutor(hold=hold, hold_from=1), overrides=LONG)
    async with app.run_test(size=SIZE) as pilot:  # a first console runs one trial, then is stopped
        await start_session(pilot, "towel-test")
        await wait_until(pilot, ex.moving.is_set, what="the second trial in motion")
        await pilot.press("ctrl+x")
        await wait_until(pilot, lambda: not app.robot_busy, what="the stop")
    with Store(tmp_path / "console.sqlite") as store, store.open_log(1):  # another writer has it now
        second, _, _ = make_app(tmp_path)
        async with second.run_test(size=SIZE) as pilot:
            await wait_until(pilot, lambda: showing(second, "SessionsScreen")
                             and second.screen.query_one("#sessions-table").row_count == 1, what="session 1")
            await pilot.press("enter")
            await wait_until(pilot, lambda: bool(second.screen.query("#error-body")), what="the refusal")
            body = text_of(second.screen.query_one("#error-body", Static))
            assert f"process {os.getpid()} on this computer" in body and "open in another console" in body
            assert second.controller.session is None


@sync
async def test_garment_form_names_the_bad_field(tmp_path):
    app, _, _ = make_app(tmp_path)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("n")
        await wait_until(pilot, lambda: showing(app, "GarmentScreen"), what="the Garment screen")
        screen = app.screen

        async def refused(words: str) -> None:
            await pilot.press("ctrl+n")
            await wait_until(pilot, lambda: words in text_of(screen.query_one("#garment-error", Label)),
                             what=f"the error naming {words!r}")
            assert app.screen is screen  # refused: still the Garment screen

        await refused("name")
        screen.query_one("#name", Input).value = "no-such-garment"
        await refused("twin's library")
        screen.query_one("#name", Input).value = "tshirt-test"  # a twin garment typed by name
        await wait_until(pilot, lambda: screen.query_one("#category", Select).value == "tshirt",
                         what="the library's category")
        assert screen.query_one("#grasp", Select).value == "back_collar"
        assert screen.query_one("#role-test", RadioButton).value
        screen.query_one("#category", Select).value = "jeans"
        await refused("category")
        screen.query_one("#name", Input).value = "towel-test"
        await wait_until(pilot, lambda: screen.query_one("#category", Select).value == "towel",
                         what="towel-test's category from the library")
        screen.query_one("#max-trials", Input).value = "0"
        await refused("MAB trials")


@sync
async def test_hsv_ranges_by_keys_and_typed(tmp_path):
    app, _, _ = make_app(tmp_path)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("n")
        await wait_until(pilot, lambda: showing(app, "GarmentScreen"), what="the Garment screen")
        app.screen.query_one("#name", Input).value = "towel-test"
        await pilot.press("ctrl+n")
        await wait_until(pilot, lambda: showing(app, "CameraScreen")
                         and app.screen.query_one("#frame-image").has_frame, what="a preview")
        screen = app.screen
        field = screen.query_one("#hsv-s_lo", Input)
        field.focus()
        await wait_until(pilot, lambda: field.has_focus, what="the field to have the focus")
        before = app.controller.calibration.hsv_ranges()["s_lo"]
        await pilot.press("up", "up", "pageup")
        await wait_until(pilot, lambda: app.controller.calibration.hsv_ranges()["s_lo"] == before + 12,
                         what="up, up, page up to raise s_lo by 1 + 1 + 10")
        field.value = "300"
        await pilot.press("enter")
        warning = screen.query_one("#camera-warning", Label)
        await wait_until(pilot, lambda: "outside 0-255" in text_of(warning), what="the range warning")
        assert app.controller.calibration.hsv_ranges()["s_lo"] == before + 12
        await pilot.press("ctrl+n")  # no reference yet: refused, with the reason
        await wait_until(pilot, lambda: "100 % reference" in text_of(warning), what="the refusal's reason")
        assert app.screen is screen


@sync
async def test_poor_calibration_is_flagged_and_the_reference_can_be_captured_by_hand(tmp_path):
    factory = scripted_backend_factory(ScriptedExecutor(), ScriptedSensor(), garment_bgr=(150, 160, 170))
    app = create_app(db=str(tmp_path / "console.sqlite"), backend_factory=factory, config_overrides=SMALL)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("n")
        await wait_until(pilot, lambda: showing(app, "GarmentScreen"), what="the Garment screen")
        app.screen.query_one("#name", Input).value = "towel-test"
        await pilot.press("ctrl+n")
        await wait_until(pilot, lambda: showing(app, "CameraScreen"), what="Camera & HSV")
        await pilot.press("ctrl+t")  # a garment nearly the table's colour
        warning = app.screen.query_one("#camera-warning", Label)
        await wait_until(pilot, lambda: "POOR CALIBRATION" in text_of(warning), what="the quality warning")
        assert "table" in text_of(warning)
        await pilot.press("ctrl+r")  # the operator sets the reference from the ranges as they are
        info = app.screen.query_one("#calibration-info", Static)
        await wait_until(pilot, lambda: "100 % reference" in text_of(info) and "quality" not in text_of(info),
                         what="the hand-captured reference")
        assert app.controller.calibration.problem() == ""


def test_truecolor_is_set_only_when_the_terminal_says_nothing():
    env = {}
    prepare_terminal(env)
    assert env["COLORTERM"] == "truecolor"
    env = {"COLORTERM": "24bit"}
    prepare_terminal(env)
    assert env["COLORTERM"] == "24bit"


def test_the_console_repaints_up_to_1000_times_a_second_unless_the_operator_says_otherwise():
    # Textual reads TEXTUAL_FPS when first imported: a fresh interpreter, as the CLI starts the console.
    code = "import console.app, textual.constants as c; print(c.MAX_FPS)"
    env = {k: v for k, v in os.environ.items() if k != "TEXTUAL_FPS"}

    def fps(**extra) -> str:
        out = subprocess.run([sys.executable, "-c", code], env={**env, **extra}, capture_output=True,
                             text=True, check=True)
        return out.stdout.strip()

    assert fps() == "1000"
    assert fps(TEXTUAL_FPS="45") == "45"


@sync
async def test_what_a_runs_first_trial_finds_alive_is_frozen_once(tmp_path, monkeypatch):
    import console.app

    frozen = []
    monkeypatch.setattr(console.app, "freeze_young", lambda: frozen.append(len(app.records)))
    hold = threading.Event()
    hold.set()  # the fifth trial stays in motion, so the pause lands mid-run however slow the machine
    app, ex, _ = make_app(tmp_path, ScriptedExecutor(motion_s=0.01, hold=hold, hold_from=4), overrides=LONG)
    async with app.run_test(size=SIZE) as pilot:
        await start_session(pilot, "towel-test")
        await wait_until(pilot, lambda: len(app.records) >= 4 and ex.moving.is_set(), what="the fifth trial")
        await pilot.press("p")
        await wait_until(pilot, lambda: app.dashboard.state == "stopping", what="the pause request")
        hold.clear()
        await wait_until(pilot, lambda: not app.robot_busy and app.dashboard.state == "paused",
                         what="the pause")
        assert frozen == [0]  # as the first trial was shown, before it joined the records; not again
        await pilot.press("p")  # a new run
        await wait_until(pilot, lambda: len(frozen) == 2, what="the resumed run's first trial")


class SlowToHalt(ScriptedExecutor):
    """An arm that comes to rest after a stop request only once the event loop has run one more callback:
    a shutdown that blocked the loop while waiting for the arm would wait out its whole timeout."""

    def __init__(self, hold: threading.Event, loop: asyncio.AbstractEventLoop):
        super().__init__(hold=hold, hold_from=1)
        self.loop = loop
        self.halted = threading.Event()

    def request_stop(self) -> None:
        self.stop_requests += 1
        self.loop.call_soon_threadsafe(self.halted.set)
        threading.Thread(target=lambda: self.halted.wait(60) and self._stop.set(), daemon=True).start()


@sync
async def test_exit_while_the_arm_halts_keeps_the_event_loop_running_and_closes_once_committed(tmp_path):
    hold = threading.Event()
    hold.set()
    ex = SlowToHalt(hold, asyncio.get_running_loop())
    app, _, _ = make_app(tmp_path, ex, overrides=LONG)
    async with app.run_test(size=SIZE) as pilot:
        await start_session(pilot, "towel-test")
        await wait_until(pilot, ex.moving.is_set, what="the second trial in motion")
        app.exit()  # the stop request comes from the App's shutdown
    assert ex.stop_requests >= 1 and ex.halted.is_set()
    assert app.controller.backend is None and app.controller.session is None  # closed once committed
    with Store(tmp_path / "console.sqlite") as store:
        info = store.get_session(1)
        assert info.lock_state == "free" and info.status == "paused"
        assert store.open_log(1, writer=False).records()[1].failure is FailureCode.STOPPED


@sync
async def test_each_safety_confirmation_has_its_own_key_wherever_the_focus_is(tmp_path):
    from textual.widgets import Checkbox

    app, ex, _ = make_app(tmp_path)
    async with app.run_test(size=(80, 24)) as pilot:
        await open_safety_step(pilot, "towel-test")
        screen = app.screen
        screen.query_one("#back", Button).focus()  # Tab has walked past the boxes
        def ticked() -> tuple[bool, ...]:
            return tuple(screen.query_one(f"#{c}", Checkbox).value
                         for c in ("check-clear", "check-grasp", "check-speed"))

        start = screen.query_one("#start", Button)
        await pilot.press("1", "3")
        await wait_until(pilot, lambda: ticked() == (True, False, True), what="boxes 1 and 3 ticked")
        assert start.disabled
        await pilot.press("ctrl+g")
        error = screen.query_one("#safety-error", Label)
        await wait_until(pilot, lambda: "not confirmed: Grasp set" in text_of(error), what="the refusal")
        assert app.controller.session is None and ex.calls == 0  # nothing moved
        await pilot.press("2")
        await wait_until(pilot, lambda: ticked() == (True, True, True), what="box 2 ticked")
        assert not start.disabled
        await pilot.press("3")  # a key unticks what it ticked
        await wait_until(pilot, lambda: ticked() == (True, True, False), what="box 3 unticked")
        assert start.disabled
        await pilot.press("3", "ctrl+g")
        await wait_until(pilot, lambda: app.controller.session is not None, what="the session")


@sync
async def test_at_80x24_learning_shows_every_arm_and_the_last_trials_picture(tmp_path):
    from console.components.halfblock import HalfBlockImage

    hold = threading.Event()
    hold.set()
    app, ex, _ = make_app(tmp_path, ScriptedExecutor(hold=hold, hold_from=3),
                          sensor=ScriptedSensor(frame_hw=(90, 160)), overrides=LONG)
    async with app.run_test(size=(80, 24)) as pilot:
        await start_session(pilot, "towel-test")
        await wait_until(pilot, lambda: ex.moving.is_set() and len(app.records) == 3, what="trial 3 moving")
        screen = app.screen
        grid = screen.query_one("#arm-grid", ArmGrid)
        await wait_until(pilot, lambda: grid.row_count == 4, what="the grid")
        assert grid.region.right <= 80 and grid.region.bottom <= 24 and grid.size.height >= 10  # all 16 arms
        d = app.dashboard
        for arm in d.arms:
            assert f"{arm.mean * 100:4.1f}±{arm.std * 100:.1f} n{arm.n}" in grid.cell_text(arm.index)
            assert f"EI {arm.ei * 100:.2f}%" in grid.cell_text(arm.index)
        assert grid.cell_text(d.best_arm).startswith("★")
        caption = screen.query_one("#last-caption", Label)
        last = app.records[-1]  # the last finished trial (trial 3 is in motion)
        await wait_until(pilot, lambda: text_of(caption).startswith(f"trial {last.idx} "), what="the picture")
        assert f"coverage {last.coverage:.1%}" in text_of(caption)
        image = screen.query_one("#last-frame", HalfBlockImage)
        assert image.has_frame and image.region.bottom <= 24 and image.size.height >= 3
        arms = screen.query_one("#arms")
        await pilot.press("g")  # today's table, then back
        await wait_until(pilot, lambda: arms.current == "arm-table", what="the table")
        table = screen.query_one("#arm-table", ArmTable)
        assert [r.index for r in table.rows_shown] == list(range(16))
        await pilot.press("g")
        await wait_until(pilot, lambda: arms.current == "arm-grid", what="the grid again")
        await pilot.press("p")
        hold.clear()
        await wait_until(pilot, lambda: not app.robot_busy, what="the pause")
        await pilot.press("i")
        await wait_until(pilot, lambda: showing(app, ReasonModal), what="the reason dialog")
        app.screen.query_one("#reason", Input).value = "garment slipped"
        await pilot.press("enter")
        await wait_until(pilot, lambda: "INVALID: garment slipped" in text_of(caption), what="the caption")


@sync
async def test_review_pages_through_every_trials_frame_and_mask(tmp_path):
    from console.components.halfblock import HalfBlockImage

    app, _, _ = make_app(tmp_path, ScriptedExecutor(failures={1: FailureCode.UNREACHABLE}),
                         sensor=ScriptedSensor(frame_hw=(90, 160)))
    async with app.run_test(size=(80, 24)) as pilot:
        await start_session(pilot, "towel-test")
        await wait_until(pilot, lambda: app.dashboard.state == "paused", what="the pause after the failure")
        await pilot.press("p")
        await wait_until(pilot, lambda: app.current_mode == "review", 60, "the review")
        screen = app.screen
        # The overview at 80x24: the summary, the Table 1 row and all 16 arms at once, above the buttons.
        grid = screen.query_one("#review-grid", ArmGrid)
        await wait_until(pilot, lambda: grid.row_count == 4, what="the grid")
        above = screen.query_one("#export-status").region.y
        summary = screen.query_one("#review-summary", Static)
        table1 = screen.query_one("#review-table1", Static)
        for widget in (summary, table1, grid):
            assert widget.region.height > 0 and widget.region.bottom <= above, widget
        assert grid.size.height >= grid.virtual_size.height == 10 and grid.region.right <= 80
        assert "finished" in text_of(summary) and text_of(table1).startswith("Table 1")
        await pilot.press("d")  # the details: the best action in full and every setting
        details = screen.query_one("#review-settings", Static)
        await wait_until(pilot, lambda: details.region.height > 0, what="the details")
        assert "best action: v23_max=" in text_of(details) and "settings: protocol" in text_of(details)
        views = screen.query_one("#review-views")
        await pilot.press("d")
        await wait_until(pilot, lambda: views.current == "review-overview", what="the overview again")
        caption = screen.query_one("#trial-caption", Label)
        image = screen.query_one("#trial-frame", HalfBlockImage)
        await pilot.press("f")
        await wait_until(pilot, lambda: views.current == "review-trials", what="the trials' pictures")
        records = sorted(app.records, key=lambda r: r.idx)
        await wait_until(pilot, lambda: text_of(caption).startswith("trial 0 ·"), what="trial 0's picture")
        assert f"coverage {records[0].coverage:.1%}" in text_of(caption) and image.has_frame
        await pilot.press("right_square_bracket")
        await wait_until(pilot, lambda: text_of(caption).startswith("trial 1 ·"), what="trial 1's picture")
        assert "failed (unreachable) · no frame stored" in text_of(caption) and not image.has_frame
        for r in records[2:]:  # every trial, one key each
            await pilot.press("right_square_bracket")
            await wait_until(pilot, lambda r=r: text_of(caption).startswith(f"trial {r.idx} ·"),
                             what=f"trial {r.idx}'s picture")
            assert image.has_frame
        await pilot.press("right_square_bracket")  # the last stays
        await pilot.press("left_square_bracket")
        await wait_until(pilot, lambda: text_of(caption).startswith(f"trial {records[-2].idx} ·"),
                         what="the one before")
        await pilot.press("f")
        await wait_until(pilot, lambda: views.current == "review-overview", what="the overview")


async def _to_camera(pilot, app) -> None:
    await pilot.press("n")
    await wait_until(pilot, lambda: showing(app, "GarmentScreen"), what="the Garment screen")
    app.screen.query_one("#name", Input).value = "towel-test"
    await pilot.press("ctrl+n")
    await wait_until(pilot, lambda: showing(app, "CameraScreen"), what="Camera & HSV")
    await wait_until(pilot, lambda: app.controller.calibration.region is not None, what="the first frame")


async def _calibrate_and_start(pilot, app) -> None:
    """Auto-calibrate on the Camera screen, then start as the Safety screen does (the Grasp and Safety
    steps have their own tests)."""
    await pilot.press("ctrl+t")
    await wait_until(pilot, lambda: app.controller.calibration.problem() == "", what="auto-calibration")
    app.post_message(StartSession())
    await wait_until(pilot, lambda: app.controller.session is not None, what="the session")


@sync
async def test_table_polygon_corners_by_keys_are_stored_with_the_calibration(tmp_path):
    import numpy as np

    from vision.table import TableRegion

    app, _, _ = make_app(tmp_path)
    async with app.run_test(size=(80, 24)) as pilot:
        await _to_camera(pilot, app)
        bench = app.controller.calibration
        assert bench.region_method == "rectangle" and bench.region.kind == "rectangle"  # whole frame
        editor = app.screen.query_one("#region-polygon")
        await pilot.press("ctrl+o")
        await wait_until(pilot, lambda: bench.region_method == "polygon" and editor.has_focus,
                         what="the polygon editor")
        await pilot.press("right_square_bracket", "left", "left", "down", "shift+down")  # corner 2 (TR)
        await wait_until(pilot, lambda: bench.region.kind == "polygon" and bench.region.polygon_px.tolist()
                         == [[0, 0], [156, 3], [160, 120], [0, 120]], what="corner 2 moved by 2 px steps")
        await pilot.press("plus")  # halfway along the edge after corner 2
        await wait_until(pilot, lambda: len(bench.region.polygon_px) == 5, what="a fifth corner")
        assert bench.region.polygon_px[2].tolist() == [158.0, 61.5] and bench.corner == 2
        await pilot.press("left", "left", "left")
        await wait_until(pilot, lambda: "corner 3 of 5 at (152, 62)" in text_of(editor), what="corner 3")
        await pilot.press("minus", "minus")
        await wait_until(pilot, lambda: len(bench.region.polygon_px) == 3, what="two corners removed")
        await pilot.press("minus")  # three corners at least
        warning = app.screen.query_one("#camera-warning", Label)
        await wait_until(pilot, lambda: "at least 3 corners" in text_of(warning), what="the refusal")
        await pilot.press("plus")
        await wait_until(pilot, lambda: len(bench.region.polygon_px) == 4, what="a fourth corner")
        shown = bench.region.polygon_px.copy()
        await _calibrate_and_start(pilot, app)
    with Store(tmp_path / "console.sqlite") as store:
        stored = TableRegion.from_dict(store.latest_calibration("towel-test").table_region)
    assert stored.kind == "polygon" and np.array_equal(stored.polygon_px, shown)


@sync
async def test_aruco_markers_are_found_in_the_live_frame_and_become_the_region(tmp_path):
    import numpy as np

    from console.testing import corner_markers
    from vision.table import TableRegion

    executor, sensor = ScriptedExecutor(), ScriptedSensor()
    app = create_app(db=str(tmp_path / "console.sqlite"), config_overrides=SMALL,
                     backend_factory=scripted_backend_factory(executor, sensor, frame_hw=(360, 480),
                                                              marker_px=48))
    truth = corner_markers(np.zeros((360, 480, 3), np.uint8), 48)
    async with app.run_test(size=(80, 24)) as pilot:
        await _to_camera(pilot, app)
        bench = app.controller.calibration
        await pilot.press("ctrl+l")  # ^L goes to the ArUco method first
        await wait_until(pilot, lambda: bench.region_method == "aruco", what="the ArUco method")
        assert bench.region.kind == "rectangle"  # not taken yet
        status = app.screen.query_one("#region-aruco", Label)
        await wait_until(pilot, lambda: "bottom-left #3 found" in text_of(status), what="the markers")
        assert "MISSING" not in text_of(status) and "^L: use them" in text_of(status)
        await pilot.press("ctrl+l")
        await wait_until(pilot, lambda: bench.region.kind == "aruco", what="the markers taken as the region")
        assert np.abs(bench.region.polygon_px - np.array(truth)).max() < 1.0
        await _calibrate_and_start(pilot, app)
    with Store(tmp_path / "console.sqlite") as store:
        stored = TableRegion.from_dict(store.latest_calibration("towel-test").table_region)
    assert stored.kind == "aruco" and stored.aruco.marker_ids == (0, 1, 2, 3)


@sync
async def test_garment_screen_picks_the_protocol_from_the_role_and_lets_the_operator_choose(tmp_path):
    app, _, _ = make_app(tmp_path, overrides={})
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("n")
        await wait_until(pilot, lambda: showing(app, "GarmentScreen"), what="Garment")
        screen = app.screen
        screen.query_one("#name", Input).value = "tshirt-train-1"
        await wait_until(pilot, lambda: screen.query_one("#category", Select).value == "tshirt",
                         what="the library's category for the typed name")
        assert screen.query_one("#protocol", Select).value == "train"
        assert "from the garment's role" in text_of(screen.query_one("#protocol-text", Static))
        assert screen.query_one("#algorithm", Select).disabled
        assert screen.query_one("#ei-threshold", Input).value == "off"
        garment, settings = screen.read_form()
        app.controller.choose_garment(garment, settings)
        chosen = app.controller.settings
        assert (chosen.protocol, chosen.execution_rule) == ("train", "none")
        screen.query_one("#protocol", Select).value = "test"  # the operator chooses otherwise
        protocol_text = screen.query_one("#protocol-text", Static)
        await wait_until(pilot, lambda: "chosen" in text_of(protocol_text), what="the chosen protocol")
        assert not screen.query_one("#algorithm", Select).disabled
        screen.query_one("#cem-samples", Input).value = "x"
        await pilot.press("ctrl+n")
        await wait_until(pilot, lambda: "CEM samples: 'x' is not a whole number"
                         in text_of(screen.query_one("#garment-error", Label)), what="the CEM samples error")
        screen.query_one("#cem-samples", Input).value = "4"
        screen.query_one("#dims", Select).value = "9"
        garment, settings = screen.read_form()
        app.controller.choose_garment(garment, settings)
        chosen = app.controller.settings
        assert (chosen.protocol, chosen.algorithm, chosen.cem_samples, chosen.dims) == (
            "test", "mab+cem", 4, 9)


@sync
async def test_review_shows_the_settings_and_runs_the_table_1_evaluation(tmp_path):
    app, _, _ = make_app(tmp_path)
    async with app.run_test(size=SIZE) as pilot:
        await start_session(pilot, "towel-test")
        await wait_until(pilot, lambda: app.dashboard.finished and app.current_mode == "review", 60, "review")
        screen = app.screen
        assert "protocol test" in text_of(screen.query_one("#review-settings", Static))
        assert "not evaluated yet" in text_of(screen.query_one("#review-table1", Static))
        screen.query_one("#evaluate-n", Input).value = "1"
        await press_button(pilot, "#evaluate")
        status = screen.query_one("#export-status", Label)
        await wait_until(pilot, lambda: "not a whole number >= 2" in text_of(status), what="n 1 refused")
        screen.query_one("#evaluate-n", Input).value = "2"
        await press_button(pilot, "#evaluate")
        await wait_until(pilot, lambda: app.dashboard.finished and "p " in app.dashboard.table1_text()
                         and app.current_mode == "review", 60, "the evaluation")
        row = text_of(app.screen.query_one("#review-table1", Static))
        assert "mab-best" in row and "final" in row and "(n 2)" in row
        sid = app.controller.session.id
    with Store(tmp_path / "console.sqlite") as store:
        assert store.get_session(sid).status == "finished"
        phases = [r.phase.value for r in store.open_log(sid, writer=False).records()]
    assert phases[-4:] == ["evaluation"] * 4
