"""robot.executor.ArmFlingExecutor: plan -> check -> arm, with a recording fake arm (a test double)."""

import dataclasses

import numpy as np
import pytest

from core.params import ParamSpace
from core.protocols import FailureCode, FlingExecutor
from robot.arm import ArmResult, CheckedPlan
from robot.config import MotionConfig, SafetyLimits
from robot.executor import ArmFlingExecutor
from robot.gripper import GripperError, GripperState, ManualGripper
from robot.primitives import plan_cycle, reset_configurations
from robot.safety import SafetyChecker

CFG = MotionConfig()
PARAMS = ParamSpace.paper().centre()


class FakeArm:
    """Test double: reports fixed joints, records what it is given, answers with a canned result."""

    def __init__(self, q_rad, result: ArmResult | None = None, period_s: float = 0.008) -> None:
        self.q = np.asarray(q_rad, dtype=float)
        self.result = result or ArmResult(None, "", 0, {"stream": 12.5})
        self.period_s = period_s
        self.executed: list[CheckedPlan] = []
        self.stops = 0

    @property
    def control_period_s(self) -> float:
        return self.period_s

    def joint_positions_rad(self) -> np.ndarray:
        return self.q.copy()

    def execute(self, checked: CheckedPlan) -> ArmResult:
        self.executed.append(checked)
        return self.result

    def request_stop(self) -> None:
        self.stops += 1


def _executor(arm, config=CFG, **limit_changes):
    return ArmFlingExecutor(arm, config, SafetyChecker(SafetyLimits.for_motion(config, **limit_changes)))


def test_a_cycle_is_planned_from_the_arms_joints_checked_and_executed():
    q_now = reset_configurations(CFG)[0] + np.array([0.1, -0.05, 0.05, 0.0, 0.0, 0.2])
    arm = FakeArm(q_now)
    ex = _executor(arm)
    assert isinstance(ex, FlingExecutor)
    out = ex.execute(PARAMS)
    assert out.ok and out.message == ""
    (checked,) = arm.executed
    assert isinstance(checked, CheckedPlan)
    np.testing.assert_array_equal(checked.start_q_rad, q_now)
    assert checked.plan.segments[0].name == "reset_to_up"
    np.testing.assert_array_equal(checked.plan.segments[0].trajectory.q_rad[0], q_now)
    assert {"plan_s", "check_s", "motion_s", "planned_motion_s", "arm_stream"} <= set(out.durations_s)
    assert out.durations_s["arm_stream"] == 12.5
    assert out.durations_s["planned_motion_s"] == pytest.approx(checked.plan.duration_s + 0.008 * (
        len(checked.plan.segments) - 1))


def test_arm_failures_pass_through():
    arm = FakeArm(reset_configurations(CFG)[0],
                  ArmResult(FailureCode.PROTECTIVE_STOP, "protective stop in fling_p2_p3", 5))
    out = _executor(arm).execute(PARAMS)
    assert out.failure is FailureCode.PROTECTIVE_STOP
    assert out.message == "protective stop in fling_p2_p3"
    assert len(arm.executed) == 1


def test_safety_rejection_sends_nothing_and_says_why():
    arm = FakeArm(reset_configurations(CFG)[0])
    out = _executor(arm, max_speed_rad_s=(2.0,) * 6).execute(PARAMS)
    assert out.failure is FailureCode.SAFETY_REJECTED
    assert "safety check failed, nothing sent" in out.message and "exceeds limit 1.96 rad/s" in out.message
    assert arm.executed == []


def test_unreachable_and_invalid_params_send_nothing():
    arm = FakeArm(reset_configurations(CFG)[0])
    out = _executor(arm, MotionConfig(p4_y_m=1.2)).execute(PARAMS)
    assert out.failure is FailureCode.UNREACHABLE and out.message.startswith("unreachable: P4 (y 1.200 m")
    out = _executor(arm).execute({**PARAMS, "p3_y": 0.9})
    assert out.failure is FailureCode.SAFETY_REJECTED and "p3_y = 0.9 m is outside" in out.message
    broken = FakeArm([0.0, np.nan, 0.0, 0.0, 0.0, 0.0])
    out = _executor(broken).execute(PARAMS)
    assert out.failure is FailureCode.SAFETY_REJECTED and "finite" in out.message
    assert arm.executed == [] and broken.executed == []


def test_plans_at_the_arms_control_period_and_forwards_stop():
    arm = FakeArm(reset_configurations(CFG)[0], period_s=0.002)  # an e-Series controller
    ex = _executor(arm)
    assert ex.execute(PARAMS).ok
    plan = arm.executed[0].plan
    assert plan.dt_s == 0.002 and all(s.trajectory.dt_s == 0.002 for s in plan.segments)
    ex.request_stop()
    assert arm.stops == 1


def test_limits_for_another_robot_or_tool_are_refused():
    arm = FakeArm(reset_configurations(CFG)[0])
    with pytest.raises(ValueError, match=r"use SafetyLimits\.for_motion"):
        ArmFlingExecutor(arm, CFG, SafetyChecker(SafetyLimits(tool_length_m=0.10)))
    with pytest.raises(ValueError, match="ur5e"):
        ArmFlingExecutor(arm, dataclasses.replace(CFG, robot_model="ur5e"), SafetyChecker(SafetyLimits()))


def test_a_lost_controller_is_an_outcome_not_an_exception():
    class DroppedArm(FakeArm):
        def joint_positions_rad(self):
            raise ConnectionError("RTDE receive interface is not connected")

    arm = DroppedArm(reset_configurations(CFG)[0])
    out = _executor(arm).execute(PARAMS)
    assert out.failure is FailureCode.CONNECTION_LOST
    assert "not connected" in out.message and arm.executed == []


def test_a_single_shake_repeat_plans_with_its_period():
    plan = plan_cycle(PARAMS, dataclasses.replace(CFG, shake_repeats=1))
    assert set(plan.meta["shake_period_s"]) == {"vertical", "horizontal"}
    assert all(p > 0 for p in plan.meta["shake_period_s"].values())


class ScriptedGripper:
    """Test double: answers state() with the next of ``states`` (a GripperError instance is raised)."""

    name = "scripted"
    controllable = True

    def __init__(self, *states) -> None:
        self.states = list(states)
        self.reads = 0

    def state(self):
        self.reads += 1
        s = self.states.pop(0)
        if isinstance(s, Exception):
            raise s
        return s


HELD = GripperState(position=228, object_held=True)
EMPTY = GripperState(position=255, object_held=False)


def test_no_object_held_before_a_cycle_is_grasp_lost_and_nothing_is_planned_or_sent():
    arm = FakeArm(reset_configurations(CFG)[0])
    out = ArmFlingExecutor(arm, CFG, SafetyChecker(SafetyLimits.for_motion(CFG)),
                           ScriptedGripper(EMPTY)).execute(PARAMS)
    assert out.failure is FailureCode.GRASP_LOST
    assert "holds no garment (position 255/255 · no object held); nothing sent" in out.message
    assert arm.executed == []


@pytest.mark.parametrize("before", [GripperError("no reply to 'GET STA' within 2 s"),
                                    GripperState(228, True, fault="0x0E overcurrent triggered"),
                                    GripperState(0, False, activated=False)])
def test_a_gripper_fault_silence_or_inactivity_before_a_cycle_sends_nothing(before):
    arm = FakeArm(reset_configurations(CFG)[0])
    out = ArmFlingExecutor(arm, CFG, SafetyChecker(SafetyLimits.for_motion(CFG)),
                           ScriptedGripper(before)).execute(PARAMS)
    assert out.failure is FailureCode.GRIPPER_FAILED and "before the cycle, nothing sent" in out.message
    assert ("within 2 s" in out.message or "overcurrent" in out.message or "not activated" in out.message)
    assert arm.executed == []


def test_a_garment_lost_during_the_cycle_fails_the_trial_after_it_ran():
    arm = FakeArm(reset_configurations(CFG)[0])
    gripper = ScriptedGripper(HELD, EMPTY)
    out = ArmFlingExecutor(arm, CFG, SafetyChecker(SafetyLimits.for_motion(CFG)), gripper).execute(PARAMS)
    assert out.failure is FailureCode.GARMENT_DROPPED and "lost the garment during the cycle" in out.message
    assert len(arm.executed) == 1 and gripper.reads == 2 and "motion_s" in out.durations_s


def test_a_held_garment_and_a_manual_gripper_let_the_cycle_run():
    for gripper in (ScriptedGripper(HELD, HELD), ManualGripper()):
        arm = FakeArm(reset_configurations(CFG)[0])
        out = ArmFlingExecutor(arm, CFG, SafetyChecker(SafetyLimits.for_motion(CFG)), gripper).execute(PARAMS)
        assert out.ok and len(arm.executed) == 1
    with pytest.raises(GripperError, match="--gripper none"):
        ManualGripper().close()


def test_an_arm_failure_is_reported_before_the_grasp():
    arm = FakeArm(reset_configurations(CFG)[0], ArmResult(FailureCode.PROTECTIVE_STOP, "protective stop", 2))
    gripper = ScriptedGripper(HELD, EMPTY)
    out = ArmFlingExecutor(arm, CFG, SafetyChecker(SafetyLimits.for_motion(CFG)), gripper).execute(PARAMS)
    assert out.failure is FailureCode.PROTECTIVE_STOP and gripper.reads == 1
