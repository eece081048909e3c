"""The gripper in the console's loop, against the loopback emulator's Robotiq URCap socket and the
real ur_rtde driver: connect, open, place, close, verify, learn, lose the grasp during a fling,
re-grasp in the modal, resume (the same action redone).  And on the twin: jaws opened at the Grasp
step keep the setup from going on."""

from __future__ import annotations

import threading
import time

import pytest
from test_console_ur5 import replay_folder
from textual.widgets import Button, Checkbox, Input, Label, Select

from console.app import create_app
from console.components.grasp import GripperPanel, RegraspModal
from console.messages import GripperCommand
from console.testing import press_button, showing, sync, wait_until
from core.protocols import FailureCode
from core.vocabulary import DEFAULT_GRASP
from robot.config import MotionConfig
from robot.emulator.testing import EmulatorProcess
from robot.primitives import reset_configurations
from sessions.store import Store

pytestmark = pytest.mark.timeout(240)


def panel_text(app) -> str:
    panel = app.screen.query_one(GripperPanel)
    return " ".join(str(panel.query_one(f"#{i}").render()) for i in ("gripper-state", "grasp-steps"))


def learning_status(app) -> str:
    return str(app.screen.query_one("#learning-status").render())


def held(app) -> bool:
    panel = app.screen.query_one(GripperPanel)
    return panel.reading is not None and panel.reading.held is True


def when(condition, action) -> threading.Thread:
    def run() -> None:
        deadline = time.monotonic() + 90
        while not condition() and time.monotonic() < deadline:
            time.sleep(0.005)
        action()

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


@pytest.mark.slow
@sync
async def test_ur5_grasp_setup_learn_lose_the_grasp_regrasp_and_resume(tmp_path):
    camera = replay_folder(tmp_path / "camera")
    q_up, _ = reset_configurations(MotionConfig())
    with EmulatorProcess(q0_rad=tuple(q_up.tolist())) as emu:
        app = create_app(robot="ur5", host=emu.host, camera=str(camera), db=str(tmp_path / "g.sqlite"),
                         config_overrides={"stop": {"max_trials": 6}})  # the product's 10 Hz watchdog
        async with app.run_test(size=(110, 36)) as pilot:
            await pilot.press("n")
            await wait_until(pilot, lambda: showing(app, "GarmentScreen"), what="the Garment screen")
            app.screen.query_one("#name", Input).value = "blue-towel-2"
            app.screen.query_one("#category", Select).value = "towel"
            grasp = app.screen.query_one("#grasp", Select)
            await wait_until(pilot, lambda: grasp.value == DEFAULT_GRASP["towel"], what="the towel's grasp")
            await pilot.press("ctrl+n")
            await wait_until(pilot, lambda: showing(app, "CameraScreen"), what="Camera & HSV")
            await pilot.press("ctrl+t")
            await wait_until(pilot, lambda: app.controller.calibration.problem() == "", 120,
                             "auto-calibration")
            # connect: building the backend connected the Robotiq and activated it
            assert emu.state()["gripper"]["sta"] == 3
            await pilot.press("ctrl+n")
            await wait_until(pilot, lambda: showing(app, "GraspScreen"), what="the Grasp step")
            await wait_until(pilot, lambda: "position 0/255" in panel_text(app), what="open jaws")
            assert "▶ 2 place" in panel_text(app)
            await pilot.press("ctrl+n")  # nothing between the jaws yet: refused
            error = app.screen.query_one("#grasp-error", Label)
            await wait_until(pilot, lambda: "does not report the garment held" in str(error.render()),
                             what="the refusal")
            assert type(app.screen).__name__ == "GraspScreen"
            # close on nothing, open, place, close, check
            await pilot.press("c")
            await wait_until(pilot, lambda: "position 255/255" in panel_text(app), what="the empty close")
            assert "▶ 1 open" in panel_text(app)
            await pilot.press("o")
            await wait_until(pilot, lambda: "▶ 2 place" in panel_text(app), what="open jaws")
            emu.inject("gripper_object", present=True)  # the technician holds the towel between the jaws
            await pilot.press("c")
            await wait_until(pilot, lambda: held(app), what="the gripper to report the towel held")
            assert "✓ 4 check" in panel_text(app) and "object held" in panel_text(app)
            await pilot.press("ctrl+n")
            await wait_until(pilot, lambda: showing(app, "SafetyScreen") and app.screen.grasp_known,
                             what="Safety check and its gripper reading")
            grasp_box = app.screen.query_one("#check-grasp", Checkbox)
            assert grasp_box.value and grasp_box.disabled
            assert "reports the garment held" in str(grasp_box.label)
            for cid in ("check-clear", "check-speed"):
                app.screen.query_one(f"#{cid}", Checkbox).value = True
            await pilot.pause()
            # learn: one trial, then the towel slips out of the jaws during the next fling
            streamed = threading.Event()
            await pilot.press("ctrl+g")
            await wait_until(pilot, lambda: any(r.coverage is not None for r in app.records), 90,
                             "the first trial's coverage")
            # the Learning dashboard shows the executor's latest grasp check (after a cycle, or before
            # the next one if it already started)
            await wait_until(pilot, lambda: "· object held (read " in learning_status(app),
                             what="the gripper's reading on the Learning screen")
            base = emu.counts()["servo"]
            slip = when(lambda: emu.counts()["servo"] > base + 40,
                        lambda: (emu.inject("gripper_object", present=False), streamed.set()))
            await wait_until(pilot, lambda: showing(app, RegraspModal), 90, "the re-grasp modal")
            slip.join(5)
            assert streamed.is_set()
            dropped = app.records[-1]
            assert dropped.failure is FailureCode.GARMENT_DROPPED and dropped.coverage is None
            modal = app.screen
            assert "Garment lost during the cycle" in str(modal.query_one("#regrasp-title", Label).render())
            assert "lost the garment during the cycle" in str(modal.query_one("#regrasp-body").render())
            await wait_until(pilot, lambda: "no object held" in panel_text(app), what="the lost reading")
            assert "no object held (read after the last cycle)" in app.dashboard.gripper
            assert modal.query_one("#resume", Button).disabled
            # re-grasp: open, place, close; then resume redoes the same action
            await pilot.press("o")
            await wait_until(pilot, lambda: "▶ 2 place" in panel_text(app), what="open jaws in the modal")
            emu.inject("gripper_object", present=True)
            await pilot.press("c")
            await wait_until(pilot, lambda: held(app), what="the re-grasp")
            n_before = len(app.records)
            await press_button(pilot, "#resume")
            await wait_until(pilot, lambda: len(app.records) > n_before
                             and app.records[-1].coverage is not None, 90, "the redone trial")
            await pilot.press("ctrl+x")
            await wait_until(pilot, lambda: not app.robot_busy, 30, "the stop")
            t_closing = time.monotonic()  # (closing the driver lets its watchdog expire: the script stops)
        rec = emu.received()
    assert {c["min_hz"] for c in rec["commands"] if c["name"] == "set_watchdog"} == {10.0}
    assert not [e for e in rec["events"] if e["event"] == "watchdog_expired" and e["t"] < t_closing]
    with Store(tmp_path / "g.sqlite") as store:
        records = store.open_log(1, writer=False).records()
    failed = next(i for i, r in enumerate(records) if r.failure is FailureCode.GARMENT_DROPPED)
    assert records[0].coverage is not None and failed >= 1
    assert records[failed + 1].params == records[failed].params and records[failed + 1].coverage is not None
    assert not any(r.counts and r.failure for r in records)


@sync
async def test_twin_jaws_opened_at_the_grasp_step_hold_the_setup(tmp_path):
    app = create_app(db=str(tmp_path / "t.sqlite"), twin_overrides={"refine": 0.75})
    async with app.run_test(size=(110, 36)) as pilot:
        await pilot.press("n")
        await wait_until(pilot, lambda: showing(app, "GarmentScreen"), what="the Garment screen")
        app.screen.query_one("#name", Input).value = "towel-test"
        await pilot.press("ctrl+n")
        await wait_until(pilot, lambda: showing(app, "CameraScreen"), what="Camera & HSV")
        await pilot.press("ctrl+t")
        await wait_until(pilot, lambda: app.controller.calibration.problem() == "", 60, "auto-calibration")
        await pilot.press("ctrl+n")
        await wait_until(pilot, lambda: showing(app, "GraspScreen"), what="the Grasp step")
        await wait_until(pilot, lambda: held(app), what="the twin's closed jaws holding the towel")
        commands: list[str] = []  # the panel asks the App (typed messages); it never drives the gripper
        post = app.post_message
        app.post_message = lambda m: (isinstance(m, GripperCommand) and commands.append(m.action)) or post(m)
        await pilot.press("o")
        await wait_until(pilot, lambda: "▶ 2 place" in panel_text(app), what="open jaws")
        assert "open" in commands
        world_held = app.controller.backend.gripper.world.holding
        await pilot.press("ctrl+n")
        error = app.screen.query_one("#grasp-error", Label)
        await wait_until(pilot, lambda: "does not report the garment held" in str(error.render()),
                         what="the refusal")
        assert type(app.screen).__name__ == "GraspScreen" and not world_held
        await pilot.press("l")  # the twin's technician hangs the towel between the jaws
        await pilot.press("c")
        await wait_until(pilot, lambda: held(app), what="the towel held again")
        # the Safety screen reads the jaws too: through the App's gripper worker, not on the event loop
        gripper = app.controller.backend.gripper
        read_on: list[str] = []
        state = gripper.state
        gripper.state = lambda: (read_on.append(threading.current_thread().name), state())[1]
        await pilot.press("ctrl+n")
        await wait_until(pilot, lambda: showing(app, "SafetyScreen") and app.screen.grasp_known,
                         what="Safety check and its gripper reading")
        box = app.screen.query_one("#check-grasp", Checkbox)
        assert box.value and box.disabled and "reports the garment held" in str(box.label)
        assert read_on and threading.main_thread().name not in read_on


def test_headless_grasp_step_prompts_on_stdin_or_checks_and_refuses():
    """``flinglab run --grasp ask|check`` on a UR5, against the emulated Robotiq: the prompt opens and
    closes the jaws until the gripper reports the garment held (Enter before that does not go on); the
    check refuses an empty gripper, and so do end of input and quit."""
    import io

    from rich.console import Console

    from console.cli import build_parser
    from console.headless import GraspNotSet, grasp_mode, grasp_step
    from robot.robotiq import RobotiqGripper

    out = io.StringIO()
    err = Console(file=out, width=200)
    with EmulatorProcess() as emu:
        g = RobotiqGripper(emu.host)
        try:
            with pytest.raises(GraspNotSet, match=r"does not report the garment held.*nothing moved"):
                grasp_step(g, "centre_top", "check", err)
            # the operator closes on nothing, presses Enter (refused), opens, places the towel, closes
            answers = iter([lambda: "c", lambda: "", lambda: "o",
                            lambda: (emu.inject("gripper_object", present=True), "c")[1], lambda: ""])
            prompts: list[str] = []

            def ask(prompt: str) -> str:
                prompts.append(prompt)
                return next(answers)()

            grasp_step(g, "centre_top", "ask", err, ask)
            assert len(prompts) == 5 and prompts[-1].startswith("[Enter] go on")
            assert not prompts[1].startswith("[Enter]")  # not held yet: Enter is not offered
            assert "Enter goes on once the garment is held" in out.getvalue()
            assert emu.state()["gripper"]["obj"] == 2  # closed on the towel
            grasp_step(g, "centre_top", "check", err)  # held: the check goes on
            assert "reports the garment held" in out.getvalue()
            g.open()

            def eof(prompt: str) -> str:
                raise EOFError

            with pytest.raises(GraspNotSet, match="end of input"):
                grasp_step(g, "centre_top", "ask", err, eof)
            with pytest.raises(GraspNotSet, match="operator quit"):
                grasp_step(g, "centre_top", "ask", err, lambda prompt: "q")
        finally:
            g.disconnect()
    parser = build_parser()

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    assert grasp_mode(parser.parse_args(["run"]), stdin=Tty()) == "ask"
    assert grasp_mode(parser.parse_args(["run"]), stdin=io.StringIO()) == "check"
    assert grasp_mode(parser.parse_args(["run", "--grasp", "check"]), stdin=Tty()) == "check"
    with pytest.raises(SystemExit):
        parser.parse_args(["run", "--grasp", "maybe"])


def test_headless_ur5_run_without_the_grasp_moves_nothing_and_stores_no_session(tmp_path, capsys):
    """``flinglab --robot ur5 ... run --grasp check`` with empty jaws: refused before the session is
    created (exit 2), naming what to do; the arm got no motion command."""
    import cv2

    from console.cli import main
    from vision.calibration import auto_calibrate

    camera = replay_folder(tmp_path / "camera")
    db = tmp_path / "h.sqlite"
    calibration, _ = auto_calibrate(cv2.imread(str(camera / "frame-00.png")), garment="blue-towel-2")
    with Store(db) as store:  # calibrated in the console earlier (a person laid the towel flat)
        store.ensure_garment("blue-towel-2", "towel", "test")
        store.add_calibration("blue-towel-2", calibration)
    q_up, _ = reset_configurations(MotionConfig())
    with EmulatorProcess(q0_rad=tuple(q_up.tolist())) as emu:
        rc = main(["--robot", "ur5", "--host", emu.host, "--camera", str(camera), "--db", str(db), "run",
                   "--garment", "blue-towel-2", "--category", "towel", "--grasp", "check"])
        rec = emu.received()
    assert rc == 2
    said = " ".join(capsys.readouterr().err.split())  # (rich wraps it to the terminal's width)
    assert "does not report the garment held" in said and "--grasp ask" in said
    assert [c["name"] for c in rec["commands"]] == ["set_watchdog"] and not rec["servo"]
    with Store(db) as store:
        assert store.list_sessions() == []
