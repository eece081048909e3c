"""robot.safety: good plans pass; random bad commands never do, and the error names the joint."""

import dataclasses
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from core.params import ParamSpace
from robot.arm import CheckedPlan, CyclePlan, JointTrajectory, Segment, SegmentKind
from robot.config import JOINT_NAMES, MotionConfig, SafetyLimits
from robot.kinematics import POINT_NAMES, UnreachableError
from robot.primitives import plan_cycle
from robot.safety import SafetyChecker, SafetyViolation

CFG = MotionConfig()
LIMITS = SafetyLimits.for_motion(CFG)
CHECKER = SafetyChecker(LIMITS)
PARAMS = ParamSpace.paper().centre()
BASE = plan_cycle(PARAMS, CFG)
START = BASE.segments[0].trajectory.q_rad[0].copy()
FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _copy(plan: CyclePlan) -> CyclePlan:
    """A plan with its own writable sample arrays (the planner shares read-only cached ones)."""
    segs = tuple(dataclasses.replace(s, trajectory=JointTrajectory(
        s.trajectory.q_rad.copy(), s.trajectory.qd_rad_s.copy(), s.trajectory.qdd_rad_s2.copy(),
        s.trajectory.dt_s)) for s in plan.segments)
    return CyclePlan(segs, plan.dt_s, dict(plan.meta))


def test_a_planned_cycle_passes_and_comes_back_frozen():
    plan = _copy(BASE)
    checked = CHECKER.check_plan(plan, START)
    assert isinstance(checked, CheckedPlan) and checked.plan is plan
    assert checked.limits_name == LIMITS.name
    np.testing.assert_array_equal(checked.start_q_rad, START)
    with pytest.raises(ValueError, match="read-only"):
        plan.segments[3].trajectory.q_rad[5, 1] = 0.0
    CHECKER.check_start(checked, START + 1e-4)


def test_violation_message_names_segment_time_joint_value_and_limit():
    plan = _copy(BASE)
    seg = next(s for s in plan.segments if s.name == "fling_p2_p3")
    seg.trajectory.qd_rad_s[51, 3] = 3.31
    with pytest.raises(SafetyViolation) as err:
        CHECKER.check_plan(plan, START)
    v = err.value
    # sample 51 of a later segment is 52 periods after the previous segment's end (robot.arm)
    assert str(v) == "fling_p2_p3 t=0.416 s: wrist1 velocity 3.31 rad/s exceeds limit 3.079 rad/s"
    assert (v.segment, v.joint, v.quantity, v.value) == ("fling_p2_p3", "wrist1", "velocity", 3.31)
    assert v.limit == pytest.approx(np.pi * 0.98) and v.time_s == pytest.approx(0.416)


KINDS = ("nan_q", "inf_qd", "nan_qdd", "above_limit", "below_limit", "jump", "speed_spike", "accel_spike")


@FAST
@given(seg=st.integers(0, len(BASE.segments) - 1), frac=st.floats(0.0, 1.0), joint=st.integers(0, 5),
       kind=st.sampled_from(KINDS), size=st.floats(0.01, 10.0), sign=st.sampled_from((-1.0, 1.0)))
def test_random_bad_commands_never_pass_and_name_the_joint(seg, frac, joint, kind, size, sign):
    plan = _copy(BASE)
    t = plan.segments[seg].trajectory
    k = int(frac * (t.n_samples - 1))
    if kind == "nan_q":
        t.q_rad[k, joint] = np.nan
    elif kind == "inf_qd":
        t.qd_rad_s[k, joint] = sign * np.inf
    elif kind == "nan_qdd":
        t.qdd_rad_s2[k, joint] = np.nan
    elif kind == "above_limit":
        t.q_rad[k:, joint] = LIMITS.joint_max_rad[joint] + 1e-3 * size
    elif kind == "below_limit":
        t.q_rad[k:, joint] = LIMITS.joint_min_rad[joint] - 1e-3 * size
    elif kind == "jump":  # a step the arm cannot follow within one period
        t.q_rad[k:, joint] += sign * (LIMITS.max_speed_rad_s[joint] * plan.dt_s * 1.01 + 0.01 * size)
    elif kind == "speed_spike":
        t.qd_rad_s[k, joint] = sign * LIMITS.max_speed_rad_s[joint] * (1.0 + 0.1 * size)
    else:
        t.qdd_rad_s2[k, joint] = sign * LIMITS.max_accel_rad_s2[joint] * (1.0 + 0.1 * size)
    with pytest.raises(SafetyViolation) as err:
        CHECKER.check_plan(plan, START)
    assert err.value.joint == JOINT_NAMES[joint]
    assert re.search(rf"\b{JOINT_NAMES[joint]}\b", str(err.value))


@FAST
@given(which=st.sampled_from(("down_z_m", "p4_z_m")), z=st.floats(-0.60, -0.225))
def test_plans_that_go_below_the_table_never_pass(which, z):
    """q_down or P4 moved below the table clearance: the planner plans it, the checker refuses it."""
    try:
        plan = plan_cycle(PARAMS, MotionConfig(**{which: z}))
    except UnreachableError:
        assume(False)
    with pytest.raises(SafetyViolation) as err:
        CHECKER.check_plan(plan, plan.segments[0].trajectory.q_rad[0])
    assert err.value.joint in POINT_NAMES
    assert err.value.quantity == "z position"
    assert f"{err.value.joint} z " in str(err.value) and "below the table clearance" in str(err.value)


def test_workspace_box_sides():
    narrow = SafetyChecker(dataclasses.replace(LIMITS, workspace_min_m=(-0.12, -0.60)))
    with pytest.raises(SafetyViolation, match=r"shake_horizontal t=.* x -0\.1\d\d m is below the workspace"):
        narrow.check_plan(BASE, START)
    low_roof = SafetyChecker(dataclasses.replace(LIMITS, workspace_max_m=(0.40, 1.00, 0.80)))
    with pytest.raises(SafetyViolation, match=r"is above the workspace box limit 0\.800 m"):
        low_roof.check_plan(BASE, START)


def test_continuity_with_the_arm_and_between_samples():
    with pytest.raises(SafetyViolation, match=r"reset_down t=0.000 s: elbow starts at .* off by 0.0100 rad"):
        CHECKER.check_plan(BASE, START + np.array([0, 0, 0.01, 0, 0, 0]))
    with pytest.raises(SafetyViolation, match="current joint positions: wrist2 is nan"):
        CHECKER.check_plan(BASE, [0, 0, 0, 0, np.nan, 0])
    plan = _copy(BASE)  # velocities that lie about the motion (half of what the positions do)
    seg = next(s for s in plan.segments if s.name == "fling_p3_p4")
    seg.trajectory.qd_rad_s[:] *= 0.5
    with pytest.raises(SafetyViolation, match=r"position step vs\. sampled velocity"):
        CHECKER.check_plan(plan, START)
    plan = _copy(BASE)  # a plan that ends moving
    last = plan.segments[-1].trajectory
    last.qd_rad_s[-1, 1] = 0.2
    with pytest.raises(SafetyViolation, match=r"fling_p3_p4 .* shoulder ends moving at 0\.2000 rad/s"):
        CHECKER.check_plan(plan, START)


def test_structure_and_moves():
    with pytest.raises(SafetyViolation, match="no segments"):
        CHECKER.check_plan(CyclePlan((), 0.008), START)
    t = BASE.segments[0].trajectory
    odd_traj = JointTrajectory(t.q_rad, t.qd_rad_s, t.qdd_rad_s2, 0.002)
    odd = CyclePlan((Segment("x", SegmentKind.STREAM, odd_traj),), 0.008)
    with pytest.raises(SafetyViolation, match=r"x: sampled every 0\.002 s, the plan every 0\.008 s"):
        CHECKER.check_plan(odd, START)
    fast_move = CyclePlan((dataclasses.replace(BASE.segments[0], move_speed_rad_s=4.0), *BASE.segments[1:]),
                          BASE.dt_s)
    with pytest.raises(SafetyViolation, match=r"reset_down: moveJ speed 4\.0 exceeds limit"):
        CHECKER.check_plan(fast_move, START)


def test_check_start_refuses_moved_arms_forged_plans_and_other_limits():
    checked = CHECKER.check_plan(BASE, START)
    moved = START + np.array([0, 0, 0, 0, 0, 0.05])
    with pytest.raises(SafetyViolation, match=r"reset_down t=0\.000 s: wrist3 is at .* off by 0\.05") as err:
        CHECKER.check_start(checked, moved)
    assert err.value.joint == "wrist3"
    forged = CheckedPlan(BASE, START.copy(), LIMITS.name)
    with pytest.raises(SafetyViolation, match="not approved"):
        CHECKER.check_start(forged, START)
    other = SafetyChecker(dataclasses.replace(LIMITS, name="strict"))
    with pytest.raises(SafetyViolation, match="checked against limits 'ur5-default'"):
        other.check_start(checked, START)
    with pytest.raises(SafetyViolation, match="expected a CheckedPlan"):
        CHECKER.check_start(BASE, START)
