"""The console on the UR5 backend: the real driver (robot.ur5.UR5Arm over ur_rtde, in its own process,
watchdog at the product's 10 Hz) talking to the loopback controller emulator.  A protective stop
injected mid-motion opens the guided-recovery modal; Recover runs the driver's recovery (5 s wait,
unlock, script reload); Resume goes on; the stop key halts the next cycle.  A lost connection (the
watchdog expired while the driver stalled, the program stopped on the controller, the socket dropped)
opens the connection-lost modal, which says which in an operator's words; Reconnect, then Resume
redoes the failed trial's action."""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time

import cv2
import numpy as np
import pytest
from textual.widgets import Button, Checkbox, Input, Label, Select, Static

from console.app import create_app
from console.components.modals import ConnectionLostModal, ProtectiveStopModal
from console.testing import press_button, showing, sync, wait_until
from core.protocols import FailureCode
from robot.config import MotionConfig
from robot.emulator.testing import EmulatorProcess
from robot.primitives import reset_configurations
from sessions.store import Store
from vision.synthetic import SyntheticGarment, synthetic_frame

pytestmark = pytest.mark.timeout(120)


def replay_folder(path, n=4):
    """A camera replay: frames of a flat red garment on a textured table (vision.synthetic)."""
    path.mkdir()
    rng = np.random.default_rng(0)
    for i in range(n):
        cv2.imwrite(str(path / f"frame-{i:02d}.png"), synthetic_frame(240, 320, SyntheticGarment(), rng)[0])
    return path


def inject_when_streaming(emu: EmulatorProcess, servo_samples: int) -> threading.Thread:
    def run() -> None:
        deadline = time.monotonic() + 60
        while emu.counts()["servo"] < servo_samples and time.monotonic() < deadline:
            time.sleep(0.005)
        emu.inject("protective_stop")

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


@contextlib.asynccontextmanager
async def console_on_the_safety_screen(tmp_path, emu: EmulatorProcess):
    """The console on the emulator, a new session set up up to the Safety screen, its checks ticked."""
    camera = replay_folder(tmp_path / "camera")
    app = create_app(robot="ur5", host=emu.host, camera=str(camera), db=str(tmp_path / "ur5.sqlite"),
                     config_overrides={"stop": {"max_trials": 5}}, gripper="none")
    async with app.run_test(size=(100, 30)) as pilot:
        await pilot.press("n")
        await wait_until(pilot, lambda: showing(app, "GarmentScreen"), what="the Garment screen")
        screen = app.screen
        assert not screen.query("#library")  # a real robot: no twin library
        screen.query_one("#name", Input).value = "red-tshirt-7"
        screen.query_one("#category", Select).value = "tshirt"
        await wait_until(pilot, lambda: screen.query_one("#grasp", Select).value == "back_collar",
                         what="the t-shirt's default grasp point")
        await pilot.press("ctrl+n")
        await wait_until(pilot, lambda: showing(app, "CameraScreen"), what="Camera & HSV")
        await pilot.press("ctrl+t")  # the replayed frame shows the garment laid flat
        # (the first grab also starts the driver process and connects it: seconds on a loaded machine)
        await wait_until(pilot, lambda: app.controller.calibration.problem() == "", 90, "auto-calibration")
        await pilot.press("ctrl+n")
        await wait_until(pilot, lambda: showing(app, "GraspScreen"), what="the Grasp step")
        await pilot.press("ctrl+n")  # --gripper none: the grasp is set by hand, confirmed below
        await wait_until(pilot, lambda: showing(app, "SafetyScreen"), what="Safety check")
        for cid in ("check-clear", "check-grasp", "check-speed"):
            app.screen.query_one(f"#{cid}", Checkbox).value = True
        yield app, pilot


def resting_emulator() -> EmulatorProcess:
    q_up, _ = reset_configurations(MotionConfig())
    return EmulatorProcess(q0_rad=tuple(q_up.tolist()))


@pytest.mark.slow
@sync
async def test_protective_stop_modal_recovers_through_the_driver(tmp_path):
    with resting_emulator() as emu:
        async with console_on_the_safety_screen(tmp_path, emu) as (app, pilot):
            injector = inject_when_streaming(emu, servo_samples=40)
            await pilot.press("ctrl+g")
            await wait_until(pilot, lambda: showing(app, ProtectiveStopModal)
                             and bool(app.screen.query("#recover")), 60, "the protective-stop modal")
            injector.join(1)
            modal = app.screen
            assert app.records[0].failure is FailureCode.PROTECTIVE_STOP
            assert emu.state()["safety_mode"] == 3
            await press_button(pilot, "#recover")
            status = modal.query_one("#pstop-status", Label)
            await wait_until(pilot, lambda: not modal.query_one("#resume", Button).disabled
                             or "failed" in str(status.render()), 30, "recovery")
            assert "unlocked" in str(modal.query_one("#pstop-status", Label).render())
            state = emu.state()
            assert state["safety_mode"] == 1 and state["program_running"]
            commands_before = emu.counts()["commands"]
            await press_button(pilot, "#resume")
            await wait_until(pilot, lambda: len(app.records) == 1 and app.robot_busy, 10, "the next cycle")
            await wait_until(pilot, lambda: emu.counts()["commands"] > commands_before, 30, "the reset moveJ")
            await pilot.press("ctrl+x")  # the stop key during the next cycle's reset
            await wait_until(pilot, lambda: not app.robot_busy, 30, "the stop")
        rec = emu.received()
    unlocks = [d for d in rec["dashboard"] if d["command"] == "unlock protective stop"]
    assert len(unlocks) == 1
    after_recovery = [c["name"] for c in rec["commands"] if c["t"] > unlocks[0]["t"]]
    assert after_recovery[-1] == "stopj"  # the stop key halted the moveJ
    with Store(tmp_path / "ur5.sqlite") as store:
        records = store.open_log(1, writer=False).records()
        assert [r.failure for r in records] == [FailureCode.PROTECTIVE_STOP, FailureCode.STOPPED]
        assert records[1].params == records[0].params  # the same action, redone after recovery
        assert store.get_session(1).status == "paused" and store.get_session(1).backend == "ur5"


def stall_the_driver(emu: EmulatorProcess, arm) -> None:
    """Freeze the driver process until the controller's watchdog has stopped the control script."""
    os.kill(arm.driver_pid, signal.SIGSTOP)
    try:
        wait_for(lambda: not emu.state()["program_running"])
    finally:
        os.kill(arm.driver_pid, signal.SIGCONT)


def stop_the_program(emu: EmulatorProcess, arm) -> None:
    emu.inject("stop_program")
    wait_for(lambda: not emu.state()["program_running"])


def drop_the_socket(emu: EmulatorProcess, arm) -> None:
    emu.inject("drop_connection", refuse_s=0.5)
    wait_for(lambda: emu.state()["listening"])  # accepting again, so that Reconnect can succeed


def wait_for(condition, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "the fault did not take effect"
        time.sleep(0.01)


@pytest.mark.parametrize(("fault", "words", "cause"), [
    (stall_the_driver, "watchdog expired", "watchdog"),
    (stop_the_program, "teach pendant", "program_stopped"),
    (drop_the_socket, "network connection to the robot dropped", "network"),
])
@sync
async def test_lost_connection_modal_says_why_reconnects_and_redoes_the_action(tmp_path, fault, words, cause):
    with resting_emulator() as emu:
        async with console_on_the_safety_screen(tmp_path, emu) as (app, pilot):
            arm = app.controller.backend.executor.arm
            fault(emu, arm)  # while the console sits on the Safety screen
            await pilot.press("ctrl+g")
            await wait_until(pilot, lambda: showing(app, ConnectionLostModal), 60,
                             "the connection-lost modal")
            modal = app.screen
            assert app.records[0].failure is FailureCode.CONNECTION_LOST
            assert arm.lost_cause == cause
            assert words in str(modal.query_one("#lost-said", Static).render())
            assert "reconnect()" not in str(modal.query_one("#lost-detail", Static).render())
            assert modal.query_one("#resume", Button).disabled
            scripts_before = emu.counts()["scripts"]
            t_reconnect = time.monotonic()  # the emulator stamps with the same clock
            await press_button(pilot, "#reconnect")
            status = modal.query_one("#lost-status", Label)
            await wait_until(pilot, lambda: not modal.query_one("#resume", Button).disabled
                             or "failed" in str(status.render()), 60, "the reconnect")
            assert "reconnected" in str(status.render())
            assert emu.state()["program_running"] and emu.counts()["scripts"] == scripts_before + 1
            commands_before = emu.counts()["commands"]
            await press_button(pilot, "#resume")
            await wait_until(pilot, lambda: emu.counts()["commands"] > commands_before, 30, "the reset moveJ")
            await pilot.press("ctrl+x")  # the stop key during the redone cycle's reset
            await wait_until(pilot, lambda: not app.robot_busy, 30, "the stop")
        rec = emu.received()
    watchdogs = [c for c in rec["commands"] if c["name"] == "set_watchdog"]
    assert {c["min_hz"] for c in watchdogs} == {10.0}  # the product's rate, always
    assert [c for c in watchdogs if c["t"] > t_reconnect]  # armed again by the reconnect
    assert [c["name"] for c in rec["commands"] if c["t"] > watchdogs[-1]["t"]][-1] == "stopj"
    with Store(tmp_path / "ur5.sqlite") as store:
        records = store.open_log(1, writer=False).records()
        assert [r.failure for r in records] == [FailureCode.CONNECTION_LOST, FailureCode.STOPPED]
        assert records[1].params == records[0].params  # the failed trial's action, redone
        assert store.get_session(1).status == "paused"
