"""The console on the UR5 backend: the real driver (robot.ur5.UR5Arm over ur_rtde) talking to the
loopback controller emulator.  A protective stop injected mid-motion opens the guided-recovery modal;
Recover runs the driver's recovery (5 s wait, unlock, script reload); Resume goes on; the stop key
halts the next cycle."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest
from textual.widgets import Button, Checkbox, Input, Label, Select

from console.app import create_app
from console.components.modals import ProtectiveStopModal
from console.testing import press_button, sync, wait_until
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


@sync
async def test_protective_stop_modal_recovers_through_the_driver(tmp_path):
    camera = replay_folder(tmp_path / "camera")
    q_up, _ = reset_configurations(MotionConfig())
    with EmulatorProcess(q0_rad=tuple(q_up.tolist())) as emu:
        # The product's 10 Hz watchdog: the driver runs in its own process, out of reach of the
        # console's rendering, vision and SQLite.
        app = create_app(robot="ur5", host=emu.host, camera=str(camera), db=str(tmp_path / "ur5.sqlite"),
                         config_overrides={"stop": {"max_trials": 5, "ei_threshold": 0.01}},
                         gripper="none")
        async with app.run_test(size=(100, 30)) as pilot:
            await pilot.press("n")
            screen = app.screen
            assert not screen.query("#library")  # a real robot: no twin library
            screen.query_one("#name", Input).value = "red-tshirt-7"
            screen.query_one("#category", Select).value = "tshirt"
            await pilot.pause()
            assert screen.query_one("#grasp", Select).value == "back_collar"
            await pilot.press("ctrl+n")
            await wait_until(pilot, lambda: type(app.screen).__name__ == "CameraScreen", what="Camera & HSV")
            await pilot.press("ctrl+t")  # the replayed frame shows the garment laid flat
            await wait_until(pilot, lambda: app.controller.calibration.problem() == "",
                             what="auto-calibration")
            await pilot.press("ctrl+n")
            for cid in ("check-clear", "check-grasp", "check-speed"):
                app.screen.query_one(f"#{cid}", Checkbox).value = True
            injector = inject_when_streaming(emu, servo_samples=40)
            await pilot.press("ctrl+g")
            await wait_until(pilot, lambda: isinstance(app.screen, ProtectiveStopModal)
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
