"""The loopback UR controller emulator against the real ur_rtde clients (RTDE receive/control, dashboard).

Every test starts its own emulator process on a free loopback address (``EmulatorProcess()``), so the
file can run beside other emulator users.  Waits poll a condition with a deadline; nothing asserts on
wall-clock durations.
"""

from __future__ import annotations

import contextlib
import math
import time

import dashboard_client
import pytest
import rtde_control
import rtde_receive

from robot.emulator.server import EmulatorServer, check_loopback
from robot.emulator.testing import EmulatorError, EmulatorProcess

pytestmark = pytest.mark.timeout(60)

Q0 = (0.0, -1.57, 1.57, -1.57, -1.57, 0.0)
UNLOCK_DELAY_S = 2.0


def wait_until(condition, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.005)
    return condition()


class Clients:
    """ur_rtde's clients on one host.  Tests reach them through this holder only, so that dropping
    the holder's references destroys them before the emulator goes; their destructors disconnect
    (sleeping 0.5 s each), and an explicit ``disconnect()`` as well would pay that twice."""

    def __init__(self, host: str, control: bool = True) -> None:
        self.c = rtde_control.RTDEControlInterface(host) if control else None
        self.r = rtde_receive.RTDEReceiveInterface(host)

    def close(self) -> None:
        self.c = self.r = None


@contextlib.contextmanager
def clients(host: str, control: bool = True):
    ur = Clients(host, control)
    try:
        yield ur
    finally:
        ur.close()


@pytest.fixture
def emu():
    with EmulatorProcess() as e:
        yield e


def test_refuses_addresses_outside_loopback():
    for bad in ("10.0.0.5", "192.168.1.20", "0.0.0.0", "::1", "robot.local"):
        with pytest.raises(ValueError, match=r"127\.0\.0\.0/8"):
            check_loopback(bad)
        with pytest.raises(ValueError, match=r"127\.0\.0\.0/8"):
            EmulatorServer(bad)
    with pytest.raises(ValueError, match=r"127\.0\.0\.0/8"):
        EmulatorProcess("192.168.1.20")
    assert check_loopback("localhost") == "127.0.0.1"
    assert check_loopback("127.3.2.1") == "127.3.2.1"


def test_second_emulator_on_the_same_address_fails_clearly(emu):
    with pytest.raises(EmulatorError, match="cannot bind"):
        EmulatorProcess(emu.host).start()


def test_receive_interface_reads_the_emulated_state(emu):
    with clients(emu.host, control=False) as ur:
        assert ur.r.isConnected()
        assert ur.r.getActualQ() == pytest.approx(Q0)
        assert ur.r.getSafetyMode() == 1
        assert not ur.r.isProtectiveStopped() and not ur.r.isEmergencyStopped()
        assert ur.r.getRobotMode() == 7
        assert ur.r.getRobotStatus() & 1  # powered, no program yet
        assert not ur.r.getRobotStatus() & 2
        assert ur.r.getSpeedScaling() == 1.0
        t0 = ur.r.getTimestamp()
        assert wait_until(lambda: ur.r.getTimestamp() > t0 + 0.05)
    outputs = [e for e in emu.received()["events"] if e["event"] == "rtde_outputs"]
    assert outputs and outputs[0]["ok"] and "actual_q" in outputs[0]["names"]


@pytest.mark.parametrize(("controller", "hz"), [("cb3", 125), ("e-series", 500)])
def test_client_picks_control_rate_from_controller_version(controller, hz):
    with EmulatorProcess(controller=controller) as e, clients(e.host) as ur:
        assert ur.c.isProgramRunning()
        frequencies = {ev["frequency"] for ev in e.received()["events"] if ev["event"] == "rtde_outputs"}
        assert frequencies == {float(hz)}
        assert e.period_s == pytest.approx(1.0 / hz)


def test_control_script_uploaded_on_30003_and_running(emu):
    with clients(emu.host) as ur:
        assert ur.c.isProgramRunning()
        assert ur.r.getRobotStatus() & 2
        scripts = emu.received()["scripts"]
        assert scripts[-1]["first_line"].startswith("def rtde_control")
        assert emu.state()["script_state"] == 1  # ready for a command


def test_movej_reaches_the_target_with_the_given_speed(emu):
    target = [0.3, -1.3, 1.4, -1.7, -1.5, 0.2]
    with clients(emu.host) as ur:
        assert ur.c.moveJ(target, 3.05, 9.5)
        assert ur.r.getActualQ() == pytest.approx(target, abs=1e-9)
    (move,) = [m for m in emu.received()["commands"] if m["name"] == "movej"]
    assert move["q"] == pytest.approx(target)
    assert (move["speed"], move["accel"], move["asynchronous"]) == (3.05, 9.5, False)


def test_async_movej_returns_before_the_arm_arrives(emu):
    target = [1.0, -1.0, 1.0, -1.0, -1.0, 1.0]
    with clients(emu.host) as ur:
        assert ur.c.moveJ(target, 0.5, 0.5, True)
        assert ur.r.getActualQ() != pytest.approx(target, abs=1e-3)
        assert ur.c.getAsyncOperationProgressEx().isAsyncOperationRunning()
        ur.c.stopJ(2.0)
        assert not ur.c.getAsyncOperationProgressEx().isAsyncOperationRunning()
        q_stopped = ur.r.getActualQ()
        time.sleep(0.05)
        assert ur.r.getActualQ() == pytest.approx(q_stopped, abs=1e-9)


@pytest.mark.parametrize("controller", ["cb3", "e-series"])
def test_servoj_stream_arrives_in_order_with_its_arguments(controller):
    n = 60
    with EmulatorProcess(controller=controller) as e, clients(e.host) as ur:
        dt = e.period_s
        sent = []
        for i in range(n):
            t_start = ur.c.initPeriod()
            q = list(Q0)
            q[0] = 0.05 * math.sin(math.pi * i / n)
            q[3] = Q0[3] + 0.02 * i / n
            assert ur.c.servoJ(q, 0.0, 0.0, dt, 0.1, 300.0)
            sent.append(q)
            ur.c.waitPeriod(t_start)
        assert ur.c.servoStop()
        # servoj lags one period behind its target; servoStop halts the arm where it is.
        assert ur.r.getActualQ() == pytest.approx(sent[-1], abs=0.01)
        rec = e.received()
    servo = rec["servo"]
    assert len(servo) == n
    for row, q in zip(servo, sent, strict=True):
        assert row[1:7] == pytest.approx(q, abs=0)
        assert row[9:12] == pytest.approx([dt, 0.1, 300.0])
    stops = [m for m in rec["commands"] if m["name"] == "servo_stop"]
    assert len(stops) == 1 and stops[0]["t"] > servo[-1][0]


def test_watchdog_expiry_stops_the_program(emu):
    with clients(emu.host) as ur:
        # 5 Hz: an update of the command register every 200 ms; kicked every 10 ms for two of its periods
        # (a 200 ms gap between two kicks would take a badly overloaded machine)
        assert ur.c.setWatchdog(5.0)
        t_end = time.monotonic() + 0.4
        while time.monotonic() < t_end:
            assert ur.c.kickWatchdog()
            time.sleep(0.01)
        assert ur.c.isProgramRunning()
        assert wait_until(lambda: not ur.c.isProgramRunning(), 2.0)
        assert wait_until(lambda: not ur.r.getRobotStatus() & 2)
        assert not ur.c.servoJ(list(Q0), 0.0, 0.0, 0.008, 0.1, 300.0)  # refused: no script to run it
        events = [ev["event"] for ev in emu.received()["events"]]
    assert "watchdog_expired" in events
    assert events.count("program_started") == 1
    assert not emu.received()["servo"]


def test_protective_stop_refuses_motion_until_unlocked_and_reuploaded():
    # The early unlock must come within the controller's pause after the stop: 2 s leaves room for a
    # loaded machine between the injection and that attempt.
    with EmulatorProcess(unlock_delay_s=UNLOCK_DELAY_S) as e, clients(e.host) as ur:
        db = dashboard_client.DashboardClient(e.host)
        db.connect()
        try:
            e.inject("protective_stop")
            assert wait_until(ur.r.isProtectiveStopped)
            assert ur.r.getSafetyMode() == 3
            assert ur.r.getSafetyStatusBits() & (1 << 2)
            # The control client's script state arrives on its own stream, after the receive client's.
            assert wait_until(lambda: not ur.c.isProgramRunning())
            assert not ur.c.moveJ([0.1, *Q0[1:]], 1.0, 1.0)
            with pytest.raises(RuntimeError, match="Cannot unlock protective stop"):
                db.unlockProtectiveStop()  # too early: the controller insists on a pause
            assert ur.r.isProtectiveStopped()
            time.sleep(UNLOCK_DELAY_S)  # the pause the controller insists on (counted from the stop)
            db.closeSafetyPopup()
            db.unlockProtectiveStop()
            assert wait_until(lambda: not ur.r.isProtectiveStopped())
            assert ur.c.reuploadScript()
            assert wait_until(ur.c.isProgramRunning)
            assert ur.c.moveJ([0.1, *Q0[1:]], 1.0, 1.0)
        finally:
            db.disconnect()
        replies = [d["reply"] for d in e.received()["dashboard"] if d["command"] == "unlock protective stop"]
    assert replies[0].startswith("Cannot unlock protective stop")
    assert replies[-1] == "Protective stop releasing"


def test_emergency_stop_then_release_and_power_on():
    with EmulatorProcess(controller="e-series") as emu, clients(emu.host) as ur:
        emu.inject("emergency_stop")
        assert wait_until(ur.r.isEmergencyStopped)
        assert wait_until(lambda: not ur.c.isProgramRunning())
        db = dashboard_client.DashboardClient(emu.host)
        db.connect()
        try:
            assert "ROBOT_EMERGENCY_STOP" in db.safetystatus()
            emu.inject("release_emergency_stop")
            assert wait_until(lambda: not ur.r.isEmergencyStopped())
            assert "POWER_OFF" in db.robotmode()
            db.powerOn()
            db.brakeRelease()
            assert "RUNNING" in db.robotmode()
            assert db.isInRemoteControl()
            assert db.polyscopeVersion().startswith("5.11")
        finally:
            db.disconnect()


def test_dropped_connection_is_seen_and_reconnect_works(emu):
    with clients(emu.host, control=False) as ur:
        emu.inject("drop_connection", refuse_s=0.3)
        assert wait_until(lambda: not ur.r.isConnected())
        assert wait_until(lambda: emu.state()["listening"])  # the refusal is over
        assert ur.r.reconnect()
        assert ur.r.isConnected()
        t0 = ur.r.getTimestamp()
        assert wait_until(lambda: ur.r.getTimestamp() > t0)


def test_speed_scaling_and_late_cycles_are_reported(emu):
    with clients(emu.host, control=False) as ur:
        emu.inject("speed_scaling", value=0.4)
        assert wait_until(lambda: ur.r.getSpeedScaling() == pytest.approx(0.4))
        emu.inject("late_cycles", count=3, delay_s=0.06)
        assert wait_until(lambda: emu.state()["overruns"] >= 1)
        with pytest.raises(EmulatorError, match=r"\[0, 1\]"):
            emu.inject("speed_scaling", value=1.5)
        with pytest.raises(EmulatorError, match="unknown fault"):
            emu.inject("meteor_strike")


def test_a_pardoned_stall_is_recorded_only_where_the_client_was_silent_too():
    """The emulator forgives its own stalls (a controller's cycle never stalls), but where the client
    was silent past the watchdog as well, the record counts the pardon, so a bench can report it."""
    from robot.emulator.controller import Controller, ControllerModel

    ctrl = Controller(ControllerModel.named("e-series"))
    ctrl.program_running, ctrl.watchdog_min_hz = True, 10.0
    clock = [100.0]
    ctrl.now = lambda: clock[0]
    ctrl.watchdog_last = 99.99  # kicked 10 ms ago, then the emulator stalled 150 ms
    clock[0] = 100.15
    ctrl.pardon(0.15)
    ctrl.step(ctrl.model.period_s)
    assert [e["event"] for e in ctrl.record.events] == ["watchdog_pardoned"]
    assert ctrl.record.events[0]["client_silent_s"] == pytest.approx(0.16)
    assert ctrl.program_running  # forgiven: no expiry

    ctrl.record.events.clear()
    ctrl.watchdog_last = clock[0] = 200.0  # just kicked: a stall changes nothing, nothing recorded
    ctrl.pardon(0.15)
    assert not ctrl.record.events


def test_the_emulators_loop_waits_for_its_tick_to_the_microsecond():
    # A controller's cycle is 2 ms on an e-Series: a wait rounded up to whole milliseconds (epoll's)
    # made every tick 0-1 ms late and the state packages came 1.1-2.9 ms apart.
    from robot.emulator.testing import _free_loopback_host

    server = EmulatorServer(_free_loopback_host(), "e-series")
    try:
        waits = []
        for _ in range(20):
            t0 = time.monotonic()
            server.sel.select(0.0003)  # nothing to read: it waits out the timeout
            waits.append(time.monotonic() - t0)
    finally:
        server.close()
    assert min(waits) < 0.0009, waits  # (epoll: never less than 1 ms)
