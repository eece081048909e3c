"""UR5Arm (robot.ur5: the driver in its own process) through the real ur_rtde library against the
loopback emulator; the driver in the test's own process (robot.ur5_driver.URDriver, the bench's
baseline) where a test says so.  Processes are killed with SIGKILL for real.

Plans come from ``robot.primitives.plan_cycle`` and pass ``robot.safety.SafetyChecker``, as in a
session.  Every test has its own emulator on a free loopback address.  Latency and "nothing more was
sent" are judged by counting the commands the emulator received, never by wall-clock durations.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import pickle
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from core.params import ParamSpace
from core.protocols import FailureCode
from robot.arm import CheckedPlan, CyclePlan, SegmentKind
from robot.config import MotionConfig, SafetyLimits
from robot.emulator.testing import EmulatorError, EmulatorProcess
from robot.primitives import plan_cycle, reset_configurations
from robot.safety import SafetyChecker
from robot.ur5 import LostCause, RecoveryError, UR5Arm, URConnectionError, URDriver, URSettings

pytestmark = pytest.mark.timeout(90)

PARAMS = ParamSpace().centre()
SERVOJ = 11


def motion(model: str) -> MotionConfig:
    # Faster resets and two shakes of each kind keep the file short; the fling is the default one.
    return MotionConfig(robot_model=model, move_speed_rad_s=3.0, move_accel_rad_s2=10.0,
                        move_jerk_rad_s3=200.0, shake_repeats=2)


@contextlib.contextmanager
def rig(controller: str = "cb3", in_process: bool = False, **arm_kw):
    """An emulator with the arm resting at q_up, and a UR5Arm (or, ``in_process``, a URDriver)
    connected to it."""
    config = motion("ur5" if controller == "cb3" else "ur5e")
    checker = SafetyChecker(SafetyLimits.for_motion(config))
    q_up, _ = reset_configurations(config)
    with EmulatorProcess(controller=controller, q0_rad=tuple(q_up.tolist())) as emu:
        arm = (URDriver(URSettings(emu.host, **arm_kw), checker) if in_process
               else UR5Arm(emu.host, checker=checker, **arm_kw))
        try:
            yield emu, arm, config
        finally:
            arm.close()


def whole_cycle(arm: UR5Arm, config: MotionConfig):
    q = arm.joint_positions_rad()
    return arm.checker.check_plan(plan_cycle(PARAMS, config, start_q_rad=q), q)


def streams_only(arm: UR5Arm, config: MotionConfig):
    """The shakes and the fling of a cycle, from q_up (where the emulator's arm rests): a ~4-8 s stream.
    In a whole plan the first shake continues from the reset; alone it needs its rest sample back."""
    plan = plan_cycle(PARAMS, config)
    first, *rest = [s for s in plan.segments if s.kind is SegmentKind.STREAM]
    tr = first.trajectory
    zero = np.zeros((1, 6))
    lead = replace(tr, q_rad=np.vstack([reset_configurations(config)[0], tr.q_rad]),
                   qd_rad_s=np.vstack([zero, tr.qd_rad_s]), qdd_rad_s2=np.vstack([zero, tr.qdd_rad_s2]))
    streams = (replace(first, trajectory=lead), *rest)
    return arm.checker.check_plan(CyclePlan(streams, plan.dt_s), arm.joint_positions_rad())


def when_servo_count(emu: EmulatorProcess, n: int, action, what: str = "servo") -> dict:
    """Run ``action()`` from another thread once the emulator's record holds ``n`` entries of ``what``
    (servoJ commands by default)."""
    out: dict = {}

    def run() -> None:
        deadline = time.monotonic() + 20
        try:
            while emu.counts()[what] < n and time.monotonic() < deadline:
                time.sleep(0.003)
            action()
            out["t"] = time.monotonic()  # after: the request is certainly in effect by then
        except EmulatorError as e:  # the test ended (and stopped the emulator) first
            out["error"] = str(e)

    out["thread"] = threading.Thread(target=run, daemon=True)
    out["thread"].start()
    return out


def fault_time(rec: dict, kind: str) -> float:
    return next(e["t"] for e in rec["events"] if e["event"] == "fault" and e["kind"] == kind)


@pytest.mark.parametrize(("controller", "frequency_hz", "period_s"),
                         [("cb3", None, 0.008), ("e-series", None, 0.002), ("e-series", 125.0, 0.008)])
def test_connect_takes_the_period_from_the_controller_or_the_caller(controller, frequency_hz, period_s):
    with rig(controller, frequency_hz=frequency_hz) as (emu, arm, config):
        assert arm.control_period_s == period_s
        q_up, _ = reset_configurations(config)
        assert arm.joint_positions_rad() == pytest.approx(q_up)
        rec = emu.received()
    assert rec["scripts"][0]["first_line"].startswith("def rtde_control")
    assert [c["min_hz"] for c in rec["commands"] if c["name"] == "set_watchdog"] == [10.0]


@pytest.mark.parametrize(("controller", "in_process"), [("cb3", False), ("e-series", False),
                                                        ("e-series", True)])
def test_whole_cycle_reaches_the_emulator_exactly_as_planned(controller, in_process):
    # In the test's own process (the bench's baseline) nothing guards the stream's timing: under load
    # this process can be descheduled past the 10 Hz watchdog, which is why the product drives from a
    # process of its own.  This test is about what arrives, so that variant runs without a watchdog.
    unguarded = {"watchdog_min_hz": None} if in_process else {}
    with rig(controller, in_process, **unguarded) as (emu, arm, config):
        checked = whole_cycle(arm, config)
        result = arm.execute(checked)
        assert result.ok, result.message
        rec = emu.received()
        q_end = np.asarray(emu.state()["q_rad"])
    plan = checked.plan
    assert result.segments_done == len(plan.segments)
    assert set(result.durations_s) == {s.name for s in plan.segments}
    moves = [m for m in rec["commands"] if m["name"] == "movej"]
    planned_moves = [s for s in plan.segments if s.kind is SegmentKind.MOVE]
    assert len(moves) == len(planned_moves) >= 2
    for m, s in zip(moves, planned_moves, strict=True):
        assert m["q"] == pytest.approx(s.trajectory.end_rad.tolist(), abs=1e-12)
        assert (m["speed"], m["accel"], m["asynchronous"]) == (s.move_speed_rad_s, s.move_accel_rad_s2, True)
    streamed = np.concatenate([s.trajectory.q_rad for s in plan.segments if s.kind is SegmentKind.STREAM])
    servo = np.asarray(rec["servo"])
    assert servo.shape == (len(streamed), 12)
    np.testing.assert_array_equal(servo[:, 1:7], streamed)  # every sample, in order, bit for bit
    np.testing.assert_allclose(servo[:, 9:12], [[plan.dt_s, 0.1, 300.0]] * len(servo))
    assert np.all(np.diff(servo[:, 0]) > 0)
    stops = [m for m in rec["commands"] if m["name"] == "servo_stop"]
    assert len(stops) == 1 and stops[0]["t"] > servo[-1, 0]  # one stream, stopped once at its end
    assert np.abs(q_end - plan.segments[-1].trajectory.end_rad).max() < 0.05  # servoj lags one sample
    assert len(arm.last_stream_send_times_s) == len(streamed)


def test_refuses_unchecked_foreign_and_discontinuous_plans():
    with rig() as (emu, arm, config):
        plan = plan_cycle(PARAMS, config)
        r = arm.execute(plan)  # a bare CyclePlan
        assert r.failure is FailureCode.SAFETY_REJECTED and "CheckedPlan" in r.message
        q = arm.joint_positions_rad()
        fast_config = MotionConfig(robot_model="ur5", control_period_s=0.002)  # an e-Series rate on a CB3
        r = arm.execute(arm.checker.check_plan(plan_cycle(PARAMS, fast_config, start_q_rad=q), q))
        assert r.failure is FailureCode.SAFETY_REJECTED and "0.002" in r.message and "0.008" in r.message
        elsewhere = q + np.array([0.0, 0.0, 0.0, 0.05, 0.0, 0.0])
        moved = arm.checker.check_plan(plan_cycle(PARAMS, config, start_q_rad=elsewhere), elsewhere)
        r = arm.execute(moved)
        assert r.failure is FailureCode.SAFETY_REJECTED and "wrist1" in r.message
        forged = CheckedPlan(plan, q, arm.checker.limits.name)  # not from the checker
        r = arm.execute(forged)
        assert r.failure is FailureCode.SAFETY_REJECTED and "CheckedPlan" in r.message
        with pytest.raises(pickle.PicklingError, match="approved"):
            pickle.dumps(forged)  # so it cannot reach the driver process by another way either
        counts = emu.counts()
        commands = [c["name"] for c in emu.received()["commands"]]
    assert counts["servo"] == 0 and commands == ["set_watchdog"]


@pytest.mark.parametrize("controller", ["cb3", "e-series"])
def test_stop_request_takes_effect_within_one_control_period(controller):
    with rig(controller) as (emu, arm, config):
        checked = streams_only(arm, config)
        req = when_servo_count(emu, 40, arm.request_stop)
        result = arm.execute(checked)
        req["thread"].join()
        rec = emu.received()
    assert result.failure is FailureCode.STOPPED, result.message
    sent_after = [t for t in arm.last_stream_send_times_s if t > req["t"]]
    assert len(sent_after) <= 1  # the loop checks for a stop before every sample
    # What arrived is what the driver says it sent, sample for sample (the emulator's arrival stamps
    # would add its own scheduling delay on a loaded machine, which says nothing about the driver).
    streamed = np.concatenate([s.trajectory.q_rad for s in checked.plan.segments])
    servo = np.asarray(rec["servo"])
    assert len(servo) == len(arm.last_stream_send_times_s) < 200
    np.testing.assert_array_equal(servo[:, 1:7], streamed[:len(servo)])
    stops = [m for m in rec["commands"] if m["name"] == "servo_stop"]
    assert len(stops) == 1 and stops[0]["t"] > rec["servo"][-1][0]


def test_stop_between_cycles_is_not_lost_and_a_stop_during_a_reset_halts_the_move():
    with rig() as (emu, arm, config):
        checked = whole_cycle(arm, config)
        arm.request_stop()
        result = arm.execute(checked)
        assert result.failure is FailureCode.STOPPED and "nothing was sent" in result.message
        assert [c["name"] for c in emu.received()["commands"]] == ["set_watchdog"]  # no moveJ
        when_servo_count(emu, 2, arm.request_stop, what="commands")  # set_watchdog, then the first movej
        result = arm.execute(checked)
        assert result.failure is FailureCode.STOPPED and "reset_down" in result.message
        time.sleep(0.05)
        rec, state = emu.received(), emu.state()
    assert [c["name"] for c in rec["commands"]] == ["set_watchdog", "movej", "stopj"]
    assert state["q_rad"] != pytest.approx(checked.plan.segments[0].trajectory.end_rad.tolist(), abs=1e-3)
    assert not rec["servo"]


def test_protective_stop_mid_fling_aborts_sends_nothing_more_and_recovers_with_confirmation():
    with rig() as (emu, arm, config):
        checked = streams_only(arm, config)
        when_servo_count(emu, 40, lambda: emu.inject("protective_stop"))
        result = arm.execute(checked)
        rec = emu.received()
        assert result.failure is FailureCode.PROTECTIVE_STOP, result.message
        t_fault = fault_time(rec, "protective_stop")
        assert rec["inputs"][-1][2] == SERVOJ  # the last thing sent was a sample: no stop, no clear
        assert len([row for row in rec["servo"] if row[0] > t_fault]) <= 3
        assert len(rec["servo"]) == len(arm.last_stream_send_times_s)
        assert not [m for m in rec["commands"] if m["name"] == "servo_stop"]

        questions = []
        with pytest.raises(RecoveryError, match="did not confirm"):
            arm.recover_protective_stop(lambda q: questions.append(q) or False)
        assert emu.state()["safety_mode"] == 3
        assert "protective-stopped" in questions[0]
        message = arm.recover_protective_stop(lambda q: True)
        assert "unlocked" in message
        state = emu.state()
        assert state["safety_mode"] == 1 and state["program_running"]
        rec = emu.received()
    unlocks = [d for d in rec["dashboard"] if d["command"] == "unlock protective stop"]
    assert len(unlocks) == 1 and unlocks[0]["reply"] == "Protective stop releasing"
    assert unlocks[0]["t"] - t_fault >= 5.0  # the wait UR prescribes
    assert any(d["command"] == "close safety popup" for d in rec["dashboard"])
    assert len(rec["scripts"]) == 2  # reuploadScript


def test_emergency_stop_mid_stream_is_reported_and_not_recovered_here():
    with rig() as (emu, arm, config):
        checked = streams_only(arm, config)
        when_servo_count(emu, 30, lambda: emu.inject("emergency_stop"))
        result = arm.execute(checked)
        assert result.failure is FailureCode.EMERGENCY_STOP, result.message
        rec = emu.received()
        assert rec["inputs"][-1][2] == SERVOJ
        with pytest.raises(RecoveryError, match="emergency"):
            arm.recover_protective_stop(lambda q: True)


def _lengthen_record(host: str, entries: int, batch: int = 500) -> None:
    """Make the emulator's record as long as many cycles leave it (dashboard queries, answered)."""
    with socket.create_connection((host, 29999), timeout=10) as s, s.makefile("rb") as f:
        f.readline()  # the server's greeting
        for k in range(0, entries, batch):
            n = min(batch, entries - k)
            s.sendall(b"robotmode\n" * n)
            for _ in range(n):
                f.readline()


def test_reading_a_long_record_right_after_a_stop_lets_the_script_and_the_watchdog_run():
    """A test that reads the emulator's record right after a cycle must not hold up the controller's
    periods: a keep-alive kick then waits in ur_rtde for the "ready" that the tick after servoStop
    writes, and a tick that comes late finds no update and expires the watchdog.  (Encoding the whole
    record at once did this: 30,000 entries stalled it for over 100 ms at load 7.)"""
    with rig("e-series") as (emu, arm, config):
        _lengthen_record(emu.host, 60_000)
        when_servo_count(emu, 30, arm.request_stop)
        result = arm.execute(streams_only(arm, config))
        assert result.failure is FailureCode.STOPPED, result.message
        for _ in range(3):  # at once, while the keep-alive starts kicking after the servoStop
            assert len(emu.received()["dashboard"]) >= 60_000
        running = emu.state()["program_running"]
        rec = emu.received()
    assert not [e for e in rec["events"] if e["event"] == "watchdog_expired"] and running
    stop = next(c["t"] for c in rec["commands"] if c["name"] == "servo_stop")
    fed = [t for t, _recipe, _cmd in rec["inputs"] if t > stop]
    assert max(np.diff(fed)) < 0.1, "the command register went unfed for a watchdog period"


def test_watchdog_expires_when_the_driver_stalls():
    with rig() as (emu, arm, config):  # watchdog at 10 Hz, fed every 25 ms while idle
        time.sleep(0.5)  # idle for 5 watchdog periods: the keep-alive feeds it
        assert emu.state()["program_running"]
        os.kill(arm.driver_pid, signal.SIGSTOP)  # a stalled driver process
        try:
            assert _wait(lambda: not emu.state()["program_running"], 5.0)
        finally:
            os.kill(arm.driver_pid, signal.SIGCONT)
        events = [e["event"] for e in emu.received()["events"]]
        assert "watchdog_expired" in events
        result = arm.execute(streams_only(arm, config))
        assert result.failure is FailureCode.CONNECTION_LOST and "watchdog expired" in result.message
        assert arm.lost_cause is LostCause.WATCHDOG
        assert emu.counts()["servo"] == 0
        arm.reconnect()
        assert emu.state()["program_running"] and arm.lost_cause is None
        when_servo_count(emu, 20, arm.request_stop)
        result = arm.execute(streams_only(arm, config))
        assert result.failure is FailureCode.STOPPED, result.message  # streaming again
        watchdogs = [c["min_hz"] for c in emu.received()["commands"] if c["name"] == "set_watchdog"]
        assert watchdogs == [10.0, 10.0]


def test_program_stopped_on_the_controller_is_told_from_a_watchdog_expiry():
    with rig() as (emu, arm, config):
        checked = streams_only(arm, config)
        when_servo_count(emu, 30, lambda: emu.inject("stop_program"))
        result = arm.execute(checked)
        assert result.failure is FailureCode.CONNECTION_LOST, result.message
        assert arm.lost_cause is LostCause.PROGRAM_STOPPED and "pendant" in result.message
        assert "watchdog_expired" not in [e["event"] for e in emu.received()["events"]]
        arm.reconnect()
        assert emu.state()["program_running"]


def test_dropped_connection_mid_stream_then_reconnect():
    with rig() as (emu, arm, config):
        checked = streams_only(arm, config)
        when_servo_count(emu, 30, lambda: emu.inject("drop_connection", refuse_s=0.5))
        result = arm.execute(checked)
        assert result.failure is FailureCode.CONNECTION_LOST, result.message
        assert arm.lost_cause is LostCause.NETWORK
        rec = emu.received()
        t_drop = fault_time(rec, "drop_connection")
        assert not [row for row in rec["servo"] if row[0] > t_drop]  # ur_rtde did not sneak one in
        with pytest.raises(URConnectionError):
            arm.joint_positions_rad()
        assert _wait(lambda: emu.state()["listening"], 10.0)  # the emulator accepts connections again
        arm.reconnect()
        q = arm.joint_positions_rad()
        assert np.isfinite(q).all()
        assert emu.state()["program_running"]
        assert len(emu.received()["scripts"]) >= 2


def test_speed_scaling_below_one_refuses_or_aborts_the_fling():
    with rig() as (emu, arm, config):
        checked = streams_only(arm, config)
        emu.inject("speed_scaling", value=0.7)
        assert _wait(lambda: arm.speed_scaling() == pytest.approx(0.7), 10.0), "the driver never read 70 %"
        result = arm.execute(checked)
        assert result.failure is FailureCode.SPEED_SCALING and "70%" in result.message
        assert emu.counts()["servo"] == 0
        emu.inject("speed_scaling", value=1.0)
        assert _wait(lambda: arm.speed_scaling() == 1.0, 10.0), "the driver never read 100 % again"
        when_servo_count(emu, 30, lambda: emu.inject("speed_scaling", value=0.5))
        result = arm.execute(checked)
        assert result.failure is FailureCode.SPEED_SCALING, result.message
        rec = emu.received()
    stops = [m for m in rec["commands"] if m["name"] == "servo_stop"]
    assert len(stops) == 1 and stops[0]["t"] > rec["servo"][-1][0]  # the stream was halted, not left running


class _Clock:
    """time.monotonic and time.sleep of a virtual clock; the controller's packages come every
    ``period`` from ``offset``."""

    def __init__(self, t: float, period: float, offset: float) -> None:
        self.t, self.period, self.offset = t, period, offset

    def monotonic(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += max(seconds, 0.0)

    def package_s(self) -> float:  # the latest package by now
        return self.offset + ((self.t - self.offset) // self.period) * self.period


def test_stream_ticks_lock_half_a_period_after_the_controllers_packages(monkeypatch):
    from robot import ur5_driver

    period = 0.002
    clock = _Clock(10.0, period, offset=0.0003)
    monkeypatch.setattr(ur5_driver, "time", clock)

    def phase(t: float) -> float:
        return (t - clock.offset) % period

    tick = ur5_driver._Ticks(period, clock.package_s)
    assert phase(clock.t) == pytest.approx(period / 2, abs=1e-9)  # the first sample waits for it
    assert 0 < clock.t - 10.0 < period
    times = []
    for _ in range(20):
        tick.wait()
        times.append(clock.t)
    np.testing.assert_allclose(np.diff(times), period, atol=1e-9)  # locked: a fixed schedule
    assert [phase(t) for t in times] == pytest.approx([period / 2] * 20, abs=1e-9)

    clock.offset += 0.0008  # the controller's cycle moves (a clock that drifts, a restart)
    times = [clock.t]
    for _ in range(1500):
        tick.wait()
        times.append(clock.t)
    steps = np.diff(times) - period
    assert np.abs(steps).max() <= period / 1000 + 1e-9  # followed without a jump in the stream
    assert np.abs(steps).max() > 0
    assert phase(times[-1]) == pytest.approx(period / 2, abs=1e-6)

    clock = _Clock(10.0, period, offset=0.0003)  # no package (yet): free-running from now, as before
    monkeypatch.setattr(ur5_driver, "time", clock)
    tick = ur5_driver._Ticks(period, lambda: None)
    assert clock.t == 10.0
    times = []
    for _ in range(5):
        tick.wait()
        times.append(clock.t)
    assert times == pytest.approx([10.0 + period * (k + 1) for k in range(5)], abs=1e-12)


def test_bad_settings_are_refused_with_the_field_named():
    for kw, field in (({"lookahead_time_s": 0.5}, "lookahead_time_s"), ({"gain": 50}, "gain"),
                      ({"frequency_hz": 1000}, "frequency_hz"), ({"protective_stop_wait_s": 1.0},
                                                                  "protective_stop_wait_s")):
        with pytest.raises(ValueError, match=field):
            UR5Arm("127.0.0.1", connect=False, **kw)
    with pytest.raises(URConnectionError, match=r"127\.1\.255\.254"):
        UR5Arm("127.1.255.254")  # nothing listens there


def test_the_driver_runs_in_a_spawned_process_and_leaves_none_behind():
    with rig() as (_emu, arm, _config):
        pid = arm.driver_pid
        assert pid != os.getpid()
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            cmdline = f.read().split(b"\0")
        assert b"from multiprocessing.spawn import spawn_main" in b" ".join(cmdline)  # not a fork
        assert "SCHED_FIFO" in arm.realtime or "refused" in arm.realtime
    assert not _running(pid)


CLAIM_SCRIPT = textwrap.dedent("""
    import sys
    from robot.ur5 import _claim_core
    print(*_claim_core([0, 1], sys.argv[1]), flush=True)
    sys.stdin.read()  # holds its core until the test closes stdin
""")


def test_driver_processes_are_pinned_to_different_cores_while_there_are_any(tmp_path):
    # Two drivers on one core at the same real-time priority starve each other (robot.ur5._claim_core).
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

    def claimant():
        return subprocess.Popen([sys.executable, "-c", CLAIM_SCRIPT, str(tmp_path)], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, text=True, cwd=root)

    procs = [claimant() for _ in range(3)]
    try:
        got = sorted(tuple(p.stdout.readline().split()) for p in procs)
        assert got == [("0", "True"), ("1", "False"), ("1", "True")]  # the third shares: none is left
    finally:
        for p in procs:
            p.stdin.close()
            p.wait(10)
    later = claimant()  # the cores are free again once their drivers have exited
    try:
        assert later.stdout.readline().split() == ["1", "True"]
    finally:
        later.stdin.close()
        later.wait(10)


def test_driver_killed_mid_stream_gives_connection_lost_and_a_new_driver_goes_on():
    with rig() as (emu, arm, config):
        pid = arm.driver_pid
        kill = when_servo_count(emu, 40, lambda: os.kill(pid, signal.SIGKILL))
        result = arm.execute(streams_only(arm, config))
        kill["thread"].join()
        assert result.failure is FailureCode.CONNECTION_LOST and "SIGKILL" in result.message
        assert arm.lost_cause is LostCause.DRIVER_EXITED
        assert not _running(pid)  # reaped: no zombie either
        assert _wait(lambda: not emu.state()["program_running"], 5.0)  # the controller's watchdog
        rec = emu.received()
        assert len([row for row in rec["servo"] if row[0] > kill["t"]]) <= 1  # one may have been on its way
        with pytest.raises(URConnectionError, match="gone"):
            arm.joint_positions_rad()
        arm.reconnect()
        assert arm.driver_pid not in (None, pid) and emu.state()["program_running"]
        when_servo_count(emu, len(rec["servo"]) + 20, arm.request_stop)
        # the arm stopped where the killed stream left it: plan from there, as a session would
        assert arm.execute(whole_cycle(arm, config)).failure is FailureCode.STOPPED


PARENT_SCRIPT = textwrap.dedent("""
    import sys
    from tests.test_robot_ur5 import rig_arm, whole_cycle
    arm, config = rig_arm(sys.argv[1])
    print(arm.driver_pid, flush=True)
    arm.execute(whole_cycle(arm, config))
""")


def rig_arm(host: str):
    """What ``rig`` connects, for a separate parent process."""
    config = motion("ur5")
    return UR5Arm(host, checker=SafetyChecker(SafetyLimits.for_motion(config))), config


def test_parent_killed_mid_stream_the_driver_halts_the_arm_and_exits():
    config = motion("ur5")
    q_up, _ = reset_configurations(config)
    libc = ctypes.CDLL(None, use_errno=True)
    pr_set_child_subreaper = 36
    with EmulatorProcess(q0_rad=tuple(q_up.tolist())) as emu:
        # The orphaned driver is re-parented to this process, which can then collect its exit status.
        assert libc.prctl(pr_set_child_subreaper, 1, 0, 0, 0) == 0
        parent = subprocess.Popen([sys.executable, "-c", PARENT_SCRIPT, emu.host], stdout=subprocess.PIPE,
                                  cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        try:
            driver_pid = int(parent.stdout.readline())
            deadline = time.monotonic() + 60
            while emu.counts()["servo"] < 40 and time.monotonic() < deadline:
                time.sleep(0.003)
            t_kill = time.monotonic()
            parent.kill()
            parent.wait(10)
            status = _wait_child(driver_pid, 20.0)
        finally:
            libc.prctl(pr_set_child_subreaper, 0, 0, 0, 0)
            if parent.poll() is None:
                parent.kill()
        rec = emu.received()
    assert os.waitstatus_to_exitcode(status) == 0  # it exited on its own, cleanly
    stops = [c for c in rec["commands"] if c["name"] == "servo_stop"]
    assert len(stops) == 1 and stops[0]["t"] > t_kill
    assert all(row[0] < stops[0]["t"] for row in rec["servo"])  # nothing after the stop
    # Seen within one watchdog period (the driver's 10 Hz): the kernel reparents the driver only once
    # the killed parent has finished exiting, so the bound is the watchdog's, not a control period.
    assert stops[0]["t"] - t_kill < 0.1
    expiries = [e["t"] for e in rec["events"] if e["event"] == "watchdog_expired"]
    assert all(t > stops[0]["t"] for t in expiries)  # the driver halted the arm, not the watchdog


def _wait_child(pid: int, timeout_s: float) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return status
        time.sleep(0.01)
    os.kill(pid, signal.SIGKILL)
    raise AssertionError(f"the orphaned driver process {pid} did not exit within {timeout_s} s")


def _running(pid: int) -> bool:
    """Whether ``pid`` exists as a process that has not exited (a zombie counts as exited)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _wait(condition, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return condition()
