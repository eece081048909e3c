"""robot.trajectory: the vectorised Ruckig sampler, and the chained fling P1 -> P2 -> P3 -> P4."""

import itertools
import math

import numpy as np
import pytest
import ruckig

from core.params import ParamSpace
from robot.config import MotionConfig
from robot.trajectory import JointState, Limits, plan_fling, plan_segment, sample_trajectory

CFG = MotionConfig()
SPACE7 = ParamSpace.paper(7)
SPACE9 = ParamSpace.paper(9)


def _corners(space):
    return [space.from_vector(c) for c in itertools.product(*zip(space.low, space.high, strict=True))]


def _stream(fling):
    segs = list(fling.segments.values())
    return (np.concatenate([s.q_rad for s in segs]), np.concatenate([s.qd_rad_s for s in segs]),
            np.concatenate([s.qdd_rad_s2 for s in segs]))


@pytest.mark.parametrize("with_brake", [False, True])
def test_sampler_matches_ruckig_at_time(with_brake):
    otg = ruckig.Ruckig(6, 0.008)
    inp = ruckig.InputParameter(6)
    inp.current_position = [0.0, 0.1, -0.2, 0.3, 0.0, 0.0]
    inp.current_velocity = [0.0, 0.0, 0.0, 1.0 if with_brake else 0.2, 0.0, 0.0]
    inp.current_acceleration = [0.0, 0.0, 0.0, 20.0 if with_brake else 0.0, 0.0, 0.0]
    inp.target_position = [1.0, 0.5, 0.2, 0.3, 0.0, -0.4]
    inp.target_velocity = [0.0, 0.0, 0.3, 0.0, 0.0, 0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [1.0] * 6, [10.0] * 6, [200.0] * 6
    traj = ruckig.Trajectory(6)
    otg.calculate(inp, traj)
    assert (traj.profiles[0][3].brake.duration > 0) == with_brake
    t = np.linspace(0.0, traj.duration + 0.05, 401)  # past the end too: Ruckig extrapolates
    q, qd, qdd = sample_trajectory(traj, t)
    ref = np.array([traj.at_time(x) for x in t])  # (N, 3, 6)
    np.testing.assert_allclose(q, ref[:, 0], atol=1e-12)
    np.testing.assert_allclose(qd, ref[:, 1], atol=1e-11)
    np.testing.assert_allclose(qdd, ref[:, 2], atol=1e-9)


def test_segment_ends_exactly_on_its_target_at_a_sample():
    start = JointState.at_rest(np.zeros(6))
    target = JointState(np.full(6, 0.5), np.array([0, 0, 0, 1.0, 0, 0]), np.array([0, 0, 0, -5.0, 0, 0]))
    seg = plan_segment("s", start, target, Limits(2.0, 20.0, 200.0), 0.008, include_start=True)
    np.testing.assert_allclose(seg.q_rad[0], 0.0)
    np.testing.assert_allclose(seg.q_rad[-1], target.q_rad, atol=1e-12)
    np.testing.assert_allclose(seg.qd_rad_s[-1], target.qd_rad_s, atol=1e-10)
    np.testing.assert_allclose(seg.qdd_rad_s2[-1], target.qdd_rad_s2, atol=1e-8)
    later = plan_segment("s", start, target, Limits(2.0, 20.0, 200.0), 0.008, include_start=False)
    assert later.n_samples == seg.n_samples - 1
    np.testing.assert_allclose(later.q_rad, seg.q_rad[1:])


@pytest.mark.parametrize("model", ["ur5", "ur5e"])
def test_fling_is_continuous_and_within_its_limits(model):
    cfg = MotionConfig(robot_model=model)
    dt = cfg.control_period_s
    for p in [SPACE7.centre(), *_corners(SPACE7)[::9]]:
        fling = plan_fling(p, cfg)
        q, qd, qdd = _stream(fling)
        # Continuity everywhere, joins included: steps agree with the sampled velocity/acceleration.
        np.testing.assert_allclose(np.diff(q, axis=0), (qd[1:] + qd[:-1]) * dt / 2, atol=1e-5)
        np.testing.assert_allclose(np.diff(qd, axis=0), (qdd[1:] + qdd[:-1]) * dt / 2, atol=0.02)
        assert np.abs(np.diff(qdd, axis=0)).max() / dt <= cfg.jerk_rad_s3 * (1 + 1e-6)
        s23, s34 = fling.segments["fling_p2_p3"], fling.segments["fling_p3_p4"]
        others = [0, 1, 2, 4, 5]
        assert np.abs(s23.qd_rad_s[:, others]).max() <= p["v23_max"] * (1 + 1e-9)
        assert np.abs(s34.qd_rad_s[:, others]).max() <= p["v34_max"] * (1 + 1e-9)
        assert np.abs(np.concatenate([s23.qdd_rad_s2, s34.qdd_rad_s2])).max() <= 20.0 * (1 + 1e-6)
        p12 = fling.segments["fling_p1_p2"]
        assert np.abs(p12.qd_rad_s).max() <= cfg.v12_rad_s * (1 + 1e-9)
        for seg in fling.segments.values():  # whole control periods
            assert seg.q_rad.shape[0] >= 2


@pytest.mark.parametrize("params", [SPACE7.centre(), *_corners(SPACE7)[::7]])
def test_wrist1_reaches_p3_with_the_requested_state_and_p4_is_reached(params):
    fling = plan_fling(params, CFG)
    end23 = fling.segments["fling_p2_p3"]
    wp = fling.waypoints_rad
    np.testing.assert_allclose(end23.q_rad[-1], wp["p3"], atol=1e-9)
    # q[3] = -pi - theta, so wrist 1 turns at -v_theta, -a_theta (robot.config's convention)
    assert end23.qd_rad_s[-1, 3] == pytest.approx(-params["v_theta"], abs=1e-8)
    assert end23.qdd_rad_s2[-1, 3] == pytest.approx(-params["a_theta"], abs=1e-6)
    np.testing.assert_allclose(end23.qd_rad_s[-1, [0, 1, 2, 4, 5]], 0.0, atol=1e-9)  # others at rest
    assert -math.pi - end23.q_rad[-1, 3] == pytest.approx(math.radians(params["theta"]))
    end = fling.segments["fling_p3_p4"]
    np.testing.assert_allclose(end.q_rad[-1], wp["p4"], atol=1e-9)
    np.testing.assert_allclose(end.qd_rad_s[-1], 0.0, atol=1e-9)
    np.testing.assert_allclose(end.qdd_rad_s2[-1], 0.0, atol=1e-7)


def test_a_theta_at_the_acceleration_limit_is_planned_with_the_wrist_limit_raised_minimally():
    """a_theta = +-20 rad/s^2 with the 20 rad/s^2 limit, and v_theta against a_theta at v23 = 2, are the
    edge of what Ruckig accepts: the wrist's limits are raised by 1e-6 (relative) and meta says so."""
    p = {**SPACE7.centre(), "v23_max": 2.0, "v34_max": 1.0, "v_theta": 1.0, "a_theta": -20.0}
    fling = plan_fling(p, CFG)
    assert fling.wrist_limits_raised == ("fling_p2_p3", "fling_p3_p4")
    s23 = fling.segments["fling_p2_p3"]
    assert s23.qdd_rad_s2[-1, 3] == pytest.approx(20.0, abs=1e-6)
    assert np.abs(s23.qd_rad_s).max() <= 2.0 * (1 + 2e-6)
    p = {**p, "v34_max": 1.0, "v_theta": -1.0, "a_theta": -20.0}  # leaving with v and a the same way
    fling = plan_fling(p, CFG)
    # leaving P3 still speeding up: |v| + a^2 / (2 j) = 1 + 400 / 400 = 2 rad/s, above v34 = 1
    s34 = fling.segments["fling_p3_p4"]
    assert np.abs(s34.qd_rad_s[:, 3]).max() == pytest.approx(2.0, rel=1e-3)
    assert np.abs(s34.qd_rad_s[:, [0, 1, 2, 4, 5]]).max() <= 1.0 * (1 + 1e-9)
    inside = {**SPACE7.centre(), "v_theta": 0.5, "a_theta": 10.0}
    assert plan_fling(inside, CFG).wrist_limits_raised == ()
    # 9-D: a_theta above a23_max raises only the wrist's acceleration limit on that segment
    p9 = {**SPACE9.centre(), "a23_max": 10.0, "a_theta": 20.0, "v_theta": 0.5}
    fling = plan_fling(p9, CFG)
    s23 = fling.segments["fling_p2_p3"]
    assert "fling_p2_p3" in fling.wrist_limits_raised
    assert np.abs(s23.qdd_rad_s2[:, [0, 1, 2, 4, 5]]).max() <= 10.0 * (1 + 1e-6)
    assert s23.qdd_rad_s2[-1, 3] == pytest.approx(-20.0, abs=1e-6)


def test_v23_max_is_actually_reached():
    """P2 must be far enough from P3 that v23_max is reached (docs/ARCHITECTURE.md, "Choices").
    Measured: >= 98 % at the 16 arm centres, >= 93 % over every 7-D corner (theta = -40 deg with
    v23 = 3 is the shortest stroke), >= 87 % in 9-D (a23_max = 10 rad/s^2 needs longer to get there)."""
    for arm in SPACE7.arms():
        p = arm.centre
        peak = plan_fling(p, CFG).peak_speed_rad_s["fling_p2_p3"].max()
        assert peak >= 0.98 * p["v23_max"]
    for space, floor in ((SPACE7, 0.93), (SPACE9, 0.87)):
        for p in _corners(space)[::5]:
            peak = plan_fling(p, CFG).peak_speed_rad_s["fling_p2_p3"].max()
            assert floor * p["v23_max"] <= peak <= p["v23_max"] * (1 + 1e-9)
    # and v23_max does matter: faster setting, faster fling
    slow, fast = ({**SPACE7.centre(), "v23_max": v} for v in (2.0, 3.0))
    assert (plan_fling(fast, CFG).segments["fling_p2_p3"].n_samples
            < plan_fling(slow, CFG).segments["fling_p2_p3"].n_samples)


def test_start_elsewhere_adds_a_move_to_p1():
    fling = plan_fling(SPACE7.centre(), CFG)
    p1 = fling.waypoints_rad["p1"]
    start = JointState.at_rest(p1 + 0.05)
    moved = plan_fling(SPACE7.centre(), CFG, start, include_start=True)
    assert list(moved.segments) == ["fling_to_p1", "fling_p1_p2", "fling_p2_p3", "fling_p3_p4"]
    np.testing.assert_allclose(moved.segments["fling_to_p1"].q_rad[0], p1 + 0.05)
    n = sum(s.n_samples for s in moved.segments.values())
    assert moved.duration_s == pytest.approx((n - 1) * CFG.control_period_s)
    assert fling.peak_tcp_speed_m_s > 0.5
