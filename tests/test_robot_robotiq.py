"""robot.robotiq.RobotiqGripper against the emulator's URCap socket (robot.emulator.gripper), and the
executor's grasp checks around a real ur_rtde cycle: open/close round trip, object detected, object
lost during a cycle, a gripper fault, a dropped gripper socket, a gripper that never answers."""

from __future__ import annotations

import contextlib
import socket
import threading
import time

import pytest

from core.params import ParamSpace
from core.protocols import FailureCode
from robot.config import MotionConfig, SafetyLimits
from robot.emulator.gripper import EmulatedRobotiq
from robot.emulator.testing import EmulatorProcess
from robot.executor import ArmFlingExecutor
from robot.gripper import Gripper, GripperError
from robot.primitives import reset_configurations
from robot.robotiq import OBJ_AT_POSITION, OBJ_CONTACT_CLOSING, RobotiqConfig, RobotiqGripper
from robot.safety import SafetyChecker

pytestmark = pytest.mark.timeout(90)


def wait_for(condition, timeout_s: float = 10.0, what: str = "") -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


@pytest.fixture
def emu():
    with EmulatorProcess() as e:
        yield e


def test_connect_activates_then_open_close_round_trip(emu):
    assert emu.state()["gripper"]["sta"] == 0  # a gripper that was never activated
    g = RobotiqGripper(emu.host)
    assert isinstance(g, Gripper) and g.name == f"Robotiq 2F-85 at {emu.host}:63352"
    assert emu.state()["gripper"]["sta"] == 3
    closed = g.close()
    assert (closed.position, closed.object_held, closed.moving, closed.fault) == (255, False, False, "")
    assert closed.opening_mm == 0.0
    opened = g.open()
    assert (opened.position, opened.object_held, opened.opening_mm) == (0, False, 85.0)
    assert emu.state()["gripper"]["requested"] == 0
    g.disconnect()


def test_an_object_between_the_jaws_is_detected_and_its_loss_too(emu):
    g = RobotiqGripper(emu.host, RobotiqConfig(model="hand-e"))
    emu.inject("gripper_object", present=True, contact_position=200)
    held = g.close()
    assert held.object_held and held.position == 200 and held.opening_mm == pytest.approx(50 * 55 / 255)
    assert emu.state()["gripper"]["obj"] == OBJ_CONTACT_CLOSING
    emu.inject("gripper_object", present=False)  # the garment slips out: the fingers close on
    wait_for(lambda: g.state().position == 255, what="the fingers to close on")
    lost = g.state()
    assert lost.object_held is False and emu.state()["gripper"]["obj"] == OBJ_AT_POSITION
    # opening drops what the jaws held: placed again and closed, it is held; opened, it is gone
    g.open()
    emu.inject("gripper_object", present=True)
    assert g.close().object_held
    g.open()
    assert emu.state()["gripper"]["object_present"] is False
    assert g.close().object_held is False


def test_a_fault_is_reported_in_words_and_refuses_motion_until_reactivated(emu):
    g = RobotiqGripper(emu.host)
    emu.inject("gripper_object", present=True)
    g.close()
    emu.inject("gripper_fault", code=0x0E)
    state = g.state()
    assert state.fault == "0x0E overcurrent triggered" and state.describe().startswith("FAULT: 0x0E")
    with pytest.raises(GripperError, match=r"faulted \(0x0E overcurrent triggered\); re-activate"):
        g.open()
    g.activate()  # the fingers sweep open: the garment falls
    state = g.state()
    assert state.fault == "" and state.position == 0 and state.object_held is False


def test_a_dropped_socket_is_an_error_while_refused_and_reconnects_after(emu):
    g = RobotiqGripper(emu.host, RobotiqConfig(timeout_s=1.0))
    emu.inject("gripper_object", present=True)
    assert g.close().object_held
    emu.inject("drop_gripper")  # the URCap's socket drops and comes back at once
    assert g.state().object_held  # the dead socket is replaced on the next call
    emu.inject("drop_gripper", refuse_s=1.5)
    with pytest.raises(GripperError, match=r"cannot connect.*Robotiq URCap installed"):
        g.state()
    wait_for(lambda: _answers(g), what="the gripper socket to come back")
    assert g.state().object_held and emu.state()["gripper"]["sta"] == 3  # not re-activated


def _answers(g: RobotiqGripper) -> bool:
    try:
        g.state()
    except GripperError:
        return False
    return True


def test_a_gripper_that_never_answers_times_out_with_a_clear_error():
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(1)
        accepted = []
        threading.Thread(target=lambda: accepted.append(server.accept()), daemon=True).start()
        config = RobotiqConfig(port=server.getsockname()[1], timeout_s=0.3)
        with pytest.raises(GripperError, match=r"no reply to 'GET STA' within 0.3 s"):
            RobotiqGripper("127.0.0.1", config)
        for conn, _ in accepted:
            conn.close()


def test_the_emulated_urcap_refuses_what_it_does_not_know():
    dev = EmulatedRobotiq()
    assert dev.handle("GET XYZ") == "?" and dev.handle("SET POS 300") == "?" and dev.handle("HELLO") == "?"
    assert dev.handle("SET POS 10 SPE 20") == "ack" and dev.handle("GET PRE") == "PRE 10"
    assert dev.handle("SET GTO 1") == "ack" and dev.handle("GET FLT") == "FLT 7"  # not activated
    with pytest.raises(ValueError, match="0x05-0x0F"):
        dev.inject_fault(1)
    with pytest.raises(ValueError):
        RobotiqConfig(force=300)


@pytest.mark.slow
def test_the_executor_verifies_the_grasp_around_a_ur_rtde_cycle():
    """Held: the cycle runs; the garment lost during the fling: GARMENT_DROPPED after it; open jaws:
    GRASP_LOST and nothing reaches the controller; a fault or a refused socket: GRIPPER_FAILED."""
    from robot.ur5 import UR5Arm

    config = MotionConfig(move_speed_rad_s=3.0, move_accel_rad_s2=10.0, move_jerk_rad_s3=200.0,
                          shake_repeats=1)
    checker = SafetyChecker(SafetyLimits.for_motion(config))
    q_up, _ = reset_configurations(config)
    params = ParamSpace.paper().centre()
    with EmulatorProcess(q0_rad=tuple(q_up.tolist()), gripper_object=True) as emu:
        arm = UR5Arm(emu.host, checker=checker)
        gripper = RobotiqGripper(emu.host)
        try:
            ex = ArmFlingExecutor(arm, config, checker, gripper)
            assert gripper.close().object_held
            assert ex.execute(params).ok
            streamed = emu.counts()["servo"]
            with _when(lambda: emu.counts()["servo"] > streamed + 40,
                       lambda: emu.inject("gripper_object", present=False)):
                out = ex.execute(params)
            assert out.failure is FailureCode.GARMENT_DROPPED, out.message
            assert "lost the garment during the cycle" in out.message
            gripper.open()
            sent = emu.counts()["commands"]
            out = ex.execute(params)
            assert out.failure is FailureCode.GRASP_LOST and emu.counts()["commands"] == sent
            emu.inject("gripper_object", present=True)
            gripper.close()
            emu.inject("gripper_fault", code=0x08)
            out = ex.execute(params)
            assert out.failure is FailureCode.GRIPPER_FAILED
            assert "maximum operating temperature" in out.message
            gripper.activate()
            emu.inject("gripper_object", present=True)
            gripper.close()
            emu.inject("drop_gripper", refuse_s=2.0)
            out = ex.execute(params)
            assert out.failure is FailureCode.GRIPPER_FAILED and "did not answer" in out.message
            assert emu.counts()["commands"] == sent
        finally:
            gripper.disconnect()
            arm.close()


@contextlib.contextmanager
def _when(condition, action):
    """Run ``action`` from another thread once ``condition()`` holds (while the block runs)."""
    done = threading.Event()

    def run() -> None:
        while not condition() and not done.is_set():
            time.sleep(0.005)
        if not done.is_set():
            action()

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join(5)


def test_grip_force_and_speed_from_the_command_line_reach_the_gripper(emu, capsys):
    """``--gripper-force`` / ``--gripper-speed``: checked by the parser, refused without a Robotiq, and
    sent with every move (SET POS SPE FOR GTO)."""
    from console.backends import BackendError, BackendOptions, _robotiq, gripper_overrides_from_args
    from console.cli import build_parser

    parser = build_parser()
    args = parser.parse_args(["--robot", "ur5", "--host", emu.host, "--camera", "0", "--gripper-force", "40",
                              "run", "--gripper-speed", "10"])
    options = BackendOptions(robot="ur5", host=emu.host, camera="0",
                             gripper_overrides=gripper_overrides_from_args(args))
    assert options.gripper_overrides == {"force": 40, "speed": 10}
    g = _robotiq(options)
    try:
        g.close()
        snap = emu.state()["gripper"]
        assert (snap["force"], snap["speed"]) == (40, 10)
        g.open()
    finally:
        g.disconnect()
    for bad, words in (("256", "outside 0-255"), ("-1", "outside 0-255"), ("hard", "not a whole number")):
        with pytest.raises(SystemExit):
            parser.parse_args(["--gripper-force", bad])
        assert words in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parser.parse_args(["run", "--gripper-speed", "300"])
    assert "--gripper-speed: 300 is outside 0-255" in capsys.readouterr().err
    with pytest.raises(BackendError, match=r"--gripper-force: .*no Robotiq"):
        BackendOptions(robot="ur5", host=emu.host, camera="0", gripper="none",
                       gripper_overrides={"force": 40})
    with pytest.raises(ValueError, match="force must be a whole number 0-255"):
        RobotiqConfig(force=300)
