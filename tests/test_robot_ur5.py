"""UR5Arm (robot.ur5) through the real ur_rtde library against the loopback emulator.

Plans come from ``robot.primitives.plan_cycle`` and pass ``robot.safety.SafetyChecker``, as in a
session.  Every test has its own emulator on a free loopback address.  Latency and "nothing more was
sent" are judged by counting the commands the emulator received, never by wall-clock durations.
"""

from __future__ import annotations

import contextlib
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from core.params import ParamSpace
from core.protocols import FailureCode
from robot.arm import CyclePlan, SegmentKind
from robot.config import MotionConfig, SafetyLimits
from robot.emulator.testing import EmulatorError, EmulatorProcess
from robot.primitives import plan_cycle, reset_configurations
from robot.safety import SafetyChecker
from robot.ur5 import RecoveryError, UR5Arm, URConnectionError

pytestmark = pytest.mark.timeout(90)

PARAMS = ParamSpace().centre()
SERVOJ = 11


def motion(model: str) -> MotionConfig:
    # Faster resets and two shakes of each kind keep the file short; the fling is the default one.
    return MotionConfig(robot_model=model, move_speed_rad_s=3.0, move_accel_rad_s2=10.0,
                        move_jerk_rad_s3=200.0, shake_repeats=2)


@contextlib.contextmanager
def rig(controller: str = "cb3", **arm_kw):
    """An emulator with the arm resting at q_up, and a UR5Arm connected to it."""
    config = motion("ur5" if controller == "cb3" else "ur5e")
    checker = SafetyChecker(SafetyLimits.for_motion(config))
    q_up, _ = reset_configurations(config)
    with EmulatorProcess(controller=controller, q0_rad=tuple(q_up.tolist())) as emu:
        arm = UR5Arm(emu.host, checker=checker, **arm_kw)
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


@pytest.mark.parametrize("controller", ["cb3", "e-series"])
def test_whole_cycle_reaches_the_emulator_exactly_as_planned(controller):
    with rig(controller) as (emu, arm, config):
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
    received_after = [row for row in rec["servo"] if row[0] > req["t"]]
    assert len(sent_after) <= 1  # the loop checks for a stop before every sample
    assert len(received_after) <= 2  # ... plus the one that was on its way
    assert len(rec["servo"]) == len(arm.last_stream_send_times_s) < 200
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


def test_watchdog_expires_when_the_driver_stalls():
    with rig() as (emu, arm, config):  # watchdog at 10 Hz, fed every 25 ms while idle
        time.sleep(0.5)  # idle for 5 watchdog periods: the keep-alive feeds it
        assert emu.state()["program_running"]
        with arm._lock:  # what a stalled cycle holds: the keep-alive stands aside
            assert _wait(lambda: not emu.state()["program_running"], 2.0)
        events = [e["event"] for e in emu.received()["events"]]
        assert "watchdog_expired" in events
        result = arm.execute(streams_only(arm, config))
        assert result.failure is FailureCode.CONNECTION_LOST and "control script" in result.message
        assert emu.counts()["servo"] == 0
        arm.reconnect()
        assert emu.state()["program_running"]
        when_servo_count(emu, 20, arm.request_stop)
        assert arm.execute(streams_only(arm, config)).failure is FailureCode.STOPPED  # streaming again


def test_dropped_connection_mid_stream_then_reconnect():
    with rig() as (emu, arm, config):
        checked = streams_only(arm, config)
        when_servo_count(emu, 30, lambda: emu.inject("drop_connection", refuse_s=0.5))
        result = arm.execute(checked)
        assert result.failure is FailureCode.CONNECTION_LOST, result.message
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
        time.sleep(0.05)
        result = arm.execute(checked)
        assert result.failure is FailureCode.SPEED_SCALING and "70%" in result.message
        assert emu.counts()["servo"] == 0
        emu.inject("speed_scaling", value=1.0)
        time.sleep(0.05)
        when_servo_count(emu, 30, lambda: emu.inject("speed_scaling", value=0.5))
        result = arm.execute(checked)
        assert result.failure is FailureCode.SPEED_SCALING, result.message
        rec = emu.received()
    stops = [m for m in rec["commands"] if m["name"] == "servo_stop"]
    assert len(stops) == 1 and stops[0]["t"] > rec["servo"][-1][0]  # the stream was halted, not left running


def test_bad_settings_are_refused_with_the_field_named():
    for kw, field in (({"lookahead_time_s": 0.5}, "lookahead_time_s"), ({"gain": 50}, "gain"),
                      ({"frequency_hz": 1000}, "frequency_hz"), ({"protective_stop_wait_s": 1.0},
                                                                  "protective_stop_wait_s")):
        with pytest.raises(ValueError, match=field):
            UR5Arm("127.0.0.1", connect=False, **kw)
    with pytest.raises(URConnectionError, match=r"127\.1\.255\.254"):
        UR5Arm("127.1.255.254")  # nothing listens there


def _wait(condition, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return condition()
