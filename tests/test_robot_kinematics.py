"""robot.kinematics: DH forward kinematics against ur_analytic_ik, IK round trips, the vectorised arm
points, and the planar fling map with its angle convention."""

import math

import numpy as np
import pytest
import ur_analytic_ik

from robot.config import MotionConfig
from robot.kinematics import (
    MODELS,
    UnreachableError,
    arm_points_m,
    fk,
    fling_plane_x_m,
    ik,
    ik_closest,
    joints_to_planar,
    planar_ik,
    planar_to_joints,
    tcp_positions_m,
)

MODELS_ = ("ur5", "ur5e")


def _wrapped_close(a, b, tol=1e-7) -> bool:
    d = (np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi
    return bool(np.abs(d).max() < tol)


def _dh_origins(q, model):
    """Independent reference: origins of DH frames 2, 4, 5, 6 by multiplying the DH matrices."""
    dh = MODELS[model]
    T = np.eye(4)
    origins = []
    for i in range(6):
        ct, st, ca, sa = math.cos(q[i]), math.sin(q[i]), math.cos(dh.alpha[i]), math.sin(dh.alpha[i])
        T = T @ np.array([[ct, -st * ca, st * sa, dh.a[i] * ct], [st, ct * ca, -ct * sa, dh.a[i] * st],
                          [0, sa, ca, dh.d[i]], [0, 0, 0, 1]])
        origins.append(T[:3, 3].copy())
    return [origins[1], origins[3], origins[4], origins[5]], T


@pytest.mark.parametrize("model", MODELS_)
def test_fk_matches_ur_analytic_ik(model):
    rng = np.random.default_rng(1)
    lib = getattr(ur_analytic_ik, model)
    for q in rng.uniform(-np.pi, np.pi, (50, 6)):
        np.testing.assert_allclose(fk(q, model), lib.forward_kinematics(*q), atol=1e-12)


@pytest.mark.parametrize("model", MODELS_)
@pytest.mark.parametrize("tool_m", [0.0, 0.15])
def test_ik_round_trip_through_fk(model, tool_m):
    rng = np.random.default_rng(2)
    for q in rng.uniform(-np.pi, np.pi, (40, 6)):
        if abs(math.sin(q[4])) < 0.1:  # wrist singularity: IK returns another, equally valid, wrist split
            continue
        T = fk(q, model, tool_m)
        sols = ik(T, model, tool_m)
        assert sols, f"no IK solution for a pose FK produced from {q}"
        for s in sols:
            np.testing.assert_allclose(fk(s, model, tool_m), T, atol=1e-8)
        assert any(_wrapped_close(s, q, 1e-6) for s in sols)
        near = ik_closest(T, q + 0.01, model, tool_m)
        np.testing.assert_allclose(near, q, atol=1e-6)


def test_ik_closest_unwraps_to_the_nearest_turn():
    q = np.array([-1.5, -2.0, 1.2, -4.0, -1.57, 0.3])  # q[3] outside [-pi, pi], as the planar map gives
    sol = ik_closest(fk(q, "ur5", 0.15), q, "ur5", 0.15)
    np.testing.assert_allclose(sol, q, atol=1e-7)


def test_ik_unreachable_pose():
    T = np.eye(4)
    T[:3, 3] = [3.0, 0.0, 0.0]
    assert ik(T) == []
    with pytest.raises(UnreachableError, match=r"shake extreme at \(3\.000, 0\.000, 0\.000\) m has no IK"):
        ik_closest(T, np.zeros(6), label="shake extreme")


@pytest.mark.parametrize("model", MODELS_)
def test_arm_points_match_the_dh_chain(model):
    rng = np.random.default_rng(3)
    q = rng.uniform(-2 * np.pi, 2 * np.pi, (30, 6))
    pts = arm_points_m(q, model, 0.15)
    assert pts.shape == (30, 5, 3)
    for k in range(len(q)):
        origins, T = _dh_origins(q[k], model)
        np.testing.assert_allclose(pts[k, :4], np.array(origins), atol=1e-12)
        np.testing.assert_allclose(pts[k, 4], T[:3, 3] + 0.15 * T[:3, 2], atol=1e-12)
    np.testing.assert_allclose(tcp_positions_m(q, model, 0.15), pts[:, 4])


@pytest.mark.parametrize("model", MODELS_)
def test_planar_map_round_trip_through_fk(model):
    """(y, z, theta) -> q -> FK: the tool point lands at (plane x, y, z), theta relative to the forearm."""
    tool = 0.15
    for y in np.linspace(0.55, 0.70, 4):
        for z in np.linspace(0.40, 0.55, 4):
            for theta_deg in (-40.0, -10.0, 20.0):
                q = planar_ik(y, z, math.radians(theta_deg), model=model, tool_length_m=tool)
                tcp = fk(q, model, tool)[:3, 3]
                np.testing.assert_allclose(tcp, [fling_plane_x_m(model), y, z], atol=1e-9)
                shoulder, elbow, wrist = joints_to_planar(q)
                assert math.degrees(wrist) == pytest.approx(theta_deg)
                assert q[3] == pytest.approx(-math.pi - math.radians(theta_deg))  # the documented mapping
                assert q[2] >= 0  # elbow up
                # the tool axis points along shoulder + elbow + wrist in the plane (from +y towards +z)
                axis = fk(q, model, tool)[:3, 2]
                pitch = shoulder + elbow + wrist
                np.testing.assert_allclose(axis, [0.0, math.cos(pitch), math.sin(pitch)], atol=1e-9)


@pytest.mark.parametrize("pitch_deg", [-90.0, -60.0, -30.0])
def test_planar_map_with_a_tool_pitch(pitch_deg):
    q = planar_ik(0.30, 0.20, math.radians(pitch_deg), angle_ref="pitch")
    T = fk(q, "ur5", 0.15)
    np.testing.assert_allclose(T[:3, 3], [fling_plane_x_m(), 0.30, 0.20], atol=1e-9)
    p = math.radians(pitch_deg)
    np.testing.assert_allclose(T[:3, 2], [0.0, math.cos(p), math.sin(p)], atol=1e-9)


def test_planar_angles_round_trip_and_p2():
    s, e, w = (math.radians(a) for a in MotionConfig().p2_planar_deg)
    q = planar_to_joints(s, e, w)
    np.testing.assert_allclose(q, np.radians([-90, -125, 20, -120, -90, 0]), atol=1e-12)
    np.testing.assert_allclose(joints_to_planar(q), (s, e, w), atol=1e-12)


def test_unreachable_point_names_it_and_says_why():
    with pytest.raises(UnreachableError) as err:
        planar_ik(1.20, 0.50, 0.0, label="P3")
    msg = str(err.value)
    assert isinstance(err.value, ValueError)
    assert msg.startswith("P3 (y 1.200 m, z 0.500 m")
    assert "out of the ur5's reach" in msg and "m from the shoulder" in msg
    with pytest.raises(UnreachableError, match="non-finite"):
        planar_ik(float("nan"), 0.5, 0.0)


def test_bad_inputs():
    with pytest.raises(ValueError, match="unknown robot model"):
        fk(np.zeros(6), "ur10")
    with pytest.raises(ValueError, match=r"shape \(N, 6\)"):
        arm_points_m(np.zeros(6))
    with pytest.raises(ValueError, match="angle_ref"):
        planar_ik(0.5, 0.5, 0.0, angle_ref="world")
