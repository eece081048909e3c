"""``core.protocols.FlingExecutor`` over any ``robot.arm.Arm`` (the UR5 driver or the twin's SimArm).

One fling cycle (paper, "Motion Primitives and Pipeline") = plan from the arm's current joints
(``robot.primitives.plan_cycle``) -> safety check (``robot.safety``) -> ``arm.execute``.  Nothing
reaches the arm unless the checker approved it.  Planning failures come back as outcomes, not
exceptions, so the session runner records them and goes on: an unreachable waypoint is UNREACHABLE,
parameters that fail validation, a segment Ruckig cannot plan and a safety violation are
SAFETY_REJECTED (nothing was sent); the arm's own failures pass through with its message.

The grasp is verified around every cycle (paper: the gripper stays closed through every cycle) when a
``robot.gripper.Gripper`` that senses objects is given: before the cycle, no object held is
GRASP_LOST and a fault or a gripper that does not answer is GRIPPER_FAILED, and nothing is planned or
sent; after a cycle that went well, no object held is GARMENT_DROPPED (the garment left the jaws
during the fling: the trial failed, its coverage is not a result).  A gripper that reports
``object_held=None`` (``--gripper none``) is not checked: the operator confirmed the grasp by hand.

The plan is made at the arm's control period (``arm.control_period_s``: the driver reads it from the
controller) even if ``config.control_period_s`` says otherwise, so a CB3 config on an e-Series arm
still streams at 500 Hz.
"""

from __future__ import annotations

import dataclasses
import logging
import time

from core.params import Params
from core.protocols import FailureCode, FlingOutcome
from robot.arm import Arm
from robot.config import MotionConfig
from robot.gripper import Gripper, GripperError, GripperState
from robot.kinematics import UnreachableError
from robot.primitives import plan_cycle
from robot.safety import SafetyChecker, SafetyViolation

_log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class GraspCheck:
    """The executor's last reading of the gripper: its state (None when it did not answer: ``error``),
    and whether it was read after a cycle or before one."""

    state: GripperState | None
    after_cycle: bool
    error: str = ""


class ArmFlingExecutor:
    def __init__(self, arm: Arm, config: MotionConfig, checker: SafetyChecker,
                 gripper: Gripper | None = None) -> None:
        lim = checker.limits
        if (lim.robot_model, lim.tool_length_m) != (config.robot_model, config.tool_length_m):
            raise ValueError(f"the safety limits are for a {lim.robot_model} with a {lim.tool_length_m} m "
                             f"tool, the motion config for a {config.robot_model} with a "
                             f"{config.tool_length_m} m tool: use SafetyLimits.for_motion(config)")
        self.arm = arm
        self.config = config
        self.checker = checker
        self.gripper = gripper
        self.last_grasp: GraspCheck | None = None  # read by the console after each trial

    def _config_for_arm(self) -> MotionConfig:
        period = float(self.arm.control_period_s)
        if period == self.config.control_period_s:
            return self.config
        return dataclasses.replace(self.config, control_period_s=period)

    def _grasp_problem(self, after_cycle: bool) -> tuple[FailureCode, str] | None:
        """None when the gripper holds the garment (or nothing senses it), else why not."""
        if self.gripper is None:
            return None
        when = "after the cycle" if after_cycle else "before the cycle, nothing sent"
        try:
            state = self.gripper.state()
        except GripperError as exc:
            self.last_grasp = GraspCheck(None, after_cycle, str(exc))
            return FailureCode.GRIPPER_FAILED, f"the gripper did not answer {when}: {exc}"
        self.last_grasp = GraspCheck(state, after_cycle)
        if state.fault or not state.activated:
            return FailureCode.GRIPPER_FAILED, f"gripper {when}: {state.describe()}"
        if state.object_held is None or state.object_held:
            return None
        if after_cycle:
            return FailureCode.GARMENT_DROPPED, ("the gripper lost the garment during the cycle "
                                                 f"({state.describe()}); re-grasp it")
        return FailureCode.GRASP_LOST, (f"the gripper holds no garment ({state.describe()}); nothing sent: "
                                        "re-grasp it")

    def execute(self, params: Params) -> FlingOutcome:
        t0 = time.perf_counter()
        problem = self._grasp_problem(after_cycle=False)
        if problem is not None:
            return self._refused(*problem, t0)
        try:
            q_now = self.arm.joint_positions_rad()
        except Exception as exc:  # a driver that lost the controller; the protocol says: never raise
            _log.exception("could not read the joints")
            return self._refused(FailureCode.CONNECTION_LOST, f"could not read the joints, nothing sent: "
                                 f"{type(exc).__name__}: {exc}", t0)
        try:
            plan = plan_cycle(params, self._config_for_arm(), start_q_rad=q_now)
        except UnreachableError as exc:
            return self._refused(FailureCode.UNREACHABLE, f"unreachable: {exc}", t0)
        except ValueError as exc:  # ParamError, TrajectoryError, or the arm reported non-finite joints
            return self._refused(FailureCode.SAFETY_REJECTED, f"not planned, nothing sent: {exc}", t0)
        t1 = time.perf_counter()
        try:
            checked = self.checker.check_plan(plan, q_now)
        except SafetyViolation as exc:
            return self._refused(FailureCode.SAFETY_REJECTED, f"safety check failed, nothing sent: {exc}",
                                 t0, plan_s=t1 - t0)
        t2 = time.perf_counter()
        result = self.arm.execute(checked)
        t3 = time.perf_counter()
        durations = {"plan_s": t1 - t0, "check_s": t2 - t1, "motion_s": t3 - t2,
                     "planned_motion_s": float(sum(plan.meta["durations_s"].values()))}
        durations.update({f"arm_{k}": float(v) for k, v in result.durations_s.items()})
        if result.ok:
            problem = self._grasp_problem(after_cycle=True)
            if problem is not None:
                return FlingOutcome(*problem, durations)
        return FlingOutcome(result.failure, result.message, durations)

    def request_stop(self) -> None:
        self.arm.request_stop()

    @staticmethod
    def _refused(code: FailureCode, message: str, t0: float, **durations: float) -> FlingOutcome:
        durations.setdefault("plan_s", time.perf_counter() - t0)
        return FlingOutcome(code, message, durations)
