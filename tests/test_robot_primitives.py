"""robot.primitives: the whole cycle (reset, shakes, fling) plans, passes the checker, and the shakes
have the amplitude, repeats and the limit-bound period they should."""

import numpy as np
import pytest

from core.params import ParamError, ParamSpace
from robot.arm import SegmentKind
from robot.config import MotionConfig, SafetyLimits
from robot.kinematics import UnreachableError, tcp_positions_m
from robot.primitives import plan_cycle, reset_configurations
from robot.safety import SafetyChecker

CFG = MotionConfig()
NAMES = ["reset_down", "reset_up", "shake_vertical", "shake_horizontal", "fling_p1_p2", "fling_p2_p3",
         "fling_p3_p4"]


def _check(plan, cfg=CFG):
    return SafetyChecker(SafetyLimits.for_motion(cfg)).check_plan(plan, plan.segments[0].trajectory.q_rad[0])


def _random_params(space, rng, n):
    return [space.from_unit(rng.uniform(0.0, 1.0, space.dims)) for _ in range(n)]


@pytest.mark.parametrize("dims", [7, 9])
def test_every_arm_centre_plans_and_passes_the_checker(dims):
    for arm in ParamSpace.paper(dims).arms():
        plan = plan_cycle(arm.centre, CFG)
        assert [s.name for s in plan.segments] == NAMES
        _check(plan)


@pytest.mark.parametrize("model", ["ur5", "ur5e"])
def test_random_params_plan_and_pass_the_checker(model):
    cfg = MotionConfig(robot_model=model)
    rng = np.random.default_rng(7)
    for dims, n in ((7, 12), (9, 12)):
        for p in _random_params(ParamSpace.paper(dims), rng, n):
            plan = plan_cycle(p, cfg)
            assert plan.dt_s == cfg.control_period_s
            assert plan.meta["dims"] == dims
            _check(plan, cfg)


def test_plan_structure_meta_and_start():
    p = ParamSpace.paper().centre()
    plan = plan_cycle(p, CFG)
    kinds = [s.kind for s in plan.segments]
    assert kinds[:2] == [SegmentKind.MOVE] * 2 and set(kinds[2:]) == {SegmentKind.STREAM}
    q_up, q_down = reset_configurations(CFG)
    np.testing.assert_allclose(plan.segments[0].trajectory.q_rad[0], q_up)
    np.testing.assert_allclose(plan.segments[0].trajectory.q_rad[-1], q_down, atol=1e-12)
    m = plan.meta
    assert set(m["waypoints_rad"]) == {"q_up", "q_down", "p1", "p2", "p3", "p4"}
    assert set(m["durations_s"]) == set(NAMES) and set(m["peak_speed_rad_s"]) == set(NAMES)
    assert sum(m["durations_s"].values()) == pytest.approx(
        (sum(s.trajectory.n_samples for s in plan.segments) - 1) * CFG.control_period_s)
    assert max(max(v) for v in m["peak_speed_rad_s"].values()) <= 3.0 + 1e-9
    assert 0.5 < m["fling_peak_tcp_speed_m_s"] <= m["peak_tcp_speed_m_s"]
    assert m["params"] == ParamSpace.paper().validate(p)
    # from elsewhere: a moveJ to q_up first, starting exactly where the arm is
    start = q_up + np.array([0.2, -0.1, 0.1, 0.0, 0.05, 0.3])
    moved = plan_cycle(p, CFG, start_q_rad=start)
    assert moved.segments[0].name == "reset_to_up" and moved.segments[0].kind is SegmentKind.MOVE
    np.testing.assert_array_equal(moved.segments[0].trajectory.q_rad[0], start)
    SafetyChecker(SafetyLimits.for_motion(CFG)).check_plan(moved, start)


def test_shakes_have_the_amplitude_repeats_and_a_limit_bound_period():
    cfg = MotionConfig(shake_vertical_amplitude_m=0.04, shake_horizontal_amplitude_m=0.06)
    plan = plan_cycle(ParamSpace.paper().centre(), cfg)
    segs = {s.name: s.trajectory for s in plan.segments}
    q_up, _ = reset_configurations(cfg)
    tcp0 = tcp_positions_m(q_up[None])[0]
    for name, lo, hi in (("shake_vertical", -0.08, 0.0), ("shake_horizontal", -0.06, 0.06)):
        traj = segs[name]
        tcp = tcp_positions_m(traj.q_rad) - tcp0
        if name == "shake_vertical":  # straight down and up, the tool's pitch kept
            along, across = tcp[:, 2], np.linalg.norm(tcp[:, :2], axis=1)
        else:  # sideways: the base turns, the tool point moves along the arc at constant height
            side = np.array([-tcp0[1], tcp0[0]]) / np.linalg.norm(tcp0[:2])
            along, across = tcp[:, :2] @ side, np.abs(tcp[:, 2])
        assert along.min() == pytest.approx(lo, abs=2e-3)
        assert along.max() == pytest.approx(hi, abs=2e-3)
        assert across.max() < 0.01
        # 3 repeats: the tool reverses at the far extreme 3 times (velocity zero there, at rest)
        far = along <= along.min() + 1e-3
        runs = np.flatnonzero(np.diff(far.astype(int)) == 1)
        assert len(runs) == 3
        np.testing.assert_allclose(traj.q_rad[-1], q_up, atol=1e-12)  # ends back at q_up, at rest
        # shortest period the limits allow: the strokes run at a limit (speed, acceleration or jerk;
        # whole control periods stretch them by < 1 period, hence 5 %)
        peaks = (np.abs(traj.qd_rad_s).max() / cfg.shake_speed_rad_s,
                 np.abs(traj.qdd_rad_s2).max() / cfg.accel_rad_s2,
                 np.abs(np.diff(traj.qdd_rad_s2, axis=0)).max() / cfg.control_period_s / cfg.jerk_rad_s3)
        assert max(peaks) >= 0.95 and max(peaks) <= 1 + 1e-6, peaks
    # the measured period (time between successive arrivals at the far extreme) is the reported one
    period = plan.meta["shake_period_s"]["vertical"]
    z = tcp_positions_m(segs["shake_vertical"].q_rad)[:, 2]
    arrivals = np.flatnonzero((z[1:-1] < z[:-2]) & (z[1:-1] <= z[2:]))
    assert np.diff(arrivals) * cfg.control_period_s == pytest.approx([period, period],
                                                                     abs=2 * cfg.control_period_s)
    # a larger amplitude takes longer: the period is set by the limits, not fixed
    big = plan_cycle(ParamSpace.paper().centre(), MotionConfig(shake_vertical_amplitude_m=0.08))
    assert big.meta["shake_period_s"]["vertical"] > period


def test_bad_params_are_refused_naming_the_field():
    p = ParamSpace.paper().centre()
    with pytest.raises(ParamError, match=r"v23_max = 3.5 rad/s is outside \[2, 3\]"):
        plan_cycle({**p, "v23_max": 3.5}, CFG)
    with pytest.raises(ParamError, match=r"missing parameter.*a34_max"):
        plan_cycle({**p, "a23_max": 20.0}, CFG)  # one 9-D key makes it 9-D
    with pytest.raises(ParamError, match="unknown parameter name"):
        plan_cycle({**p, "speed": 1.0}, CFG)
    with pytest.raises(ValueError, match="start_q_rad must be 6 finite"):
        plan_cycle(p, CFG, start_q_rad=[0.0, np.nan, 0, 0, 0, 0])


def test_unreachable_waypoints_raise():
    p = ParamSpace.paper().centre()
    with pytest.raises(UnreachableError, match=r"^P1 \(y 0.300 m, z 1.200 m"):
        plan_cycle(p, MotionConfig(p1_z_m=1.2))
    with pytest.raises(UnreachableError, match=r"^P4 \(y 1.100 m"):
        plan_cycle(p, MotionConfig(p4_y_m=1.1))
    with pytest.raises(UnreachableError, match="not in the fling plane"):
        plan_cycle(p, MotionConfig(q_up_rad=(0.0, -1.5, 1.5, -1.5, -1.5, 0.0)))


def test_motion_config_defaults_validation_and_plain_data():
    assert MotionConfig().control_period_s == 0.008
    assert MotionConfig(robot_model="ur5e").control_period_s == 0.002
    with pytest.raises(ValueError, match="robot_model 'ur10' is not one of ur5, ur5e"):
        MotionConfig(robot_model="ur10")
    with pytest.raises(ValueError, match=r"MotionConfig\.accel_rad_s2 must be a positive finite number"):
        MotionConfig(accel_rad_s2=-1.0)
    with pytest.raises(ValueError, match="shake_repeats"):
        MotionConfig(shake_repeats=0)
    with pytest.raises(ValueError, match="q_up_rad must be 6 finite joint values"):
        MotionConfig(q_up_rad=(0.0, 1.0))
    cfg = MotionConfig(robot_model="ur5e", p4_y_m=0.25, q_down_rad=[-1.57, -1.2, 2.0, -2.4, -1.57, 0.0])
    assert cfg.q_down_rad == (-1.57, -1.2, 2.0, -2.4, -1.57, 0.0) and hash(cfg)  # stored as a tuple
    assert MotionConfig.from_dict(cfg.to_dict()) == cfg
    limits = SafetyLimits.for_motion(cfg, margin_frac=0.05)
    assert (limits.robot_model, limits.tool_length_m, limits.margin_frac) == ("ur5e", 0.15, 0.05)
    assert SafetyLimits.from_dict(limits.to_dict()) == limits
    with pytest.raises(ValueError, match="joint_min_rad >= joint_max_rad for elbow"):
        SafetyLimits(joint_min_rad=(-6, -6, 4, -6, -6, -6))
