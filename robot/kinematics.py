"""UR5 (CB3) and UR5e kinematics: DH forward kinematics, analytic IK (``ur_analytic_ik``), vectorised
arm-point positions for the safety checker and the twin, and the planar map of the fling.

Paper, "Fling Parameterization": P1..P4 lie in one vertical plane and the fling is controlled through
the tool point's (y, z) and the angle of "joint 3" (the UR's wrist 1, ``q[3]``).  With the base fixed
at -pi/2 and wrist 2 at -pi/2, shoulder, elbow and wrist 1 form a planar 3R chain in the plane
x = -d4 of the base frame, so (y, z, wrist angle) fixes the three joints in closed form
(:func:`planar_ik`).  The angle conventions are in ``robot.config``'s docstring.  The paper does not
say which elbow branch it used; ``elbow_up`` picks the UR's usual one (q[2] >= 0 at the waypoints).

Frames: the DH base frame of the UR (the frame ``ur_analytic_ik`` uses; the ROS ``base_link`` frame is
this one turned by pi about z).  The tool point is ``tool_length_m`` along the flange's z axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import ur_analytic_ik

from robot.config import DEFAULT_TOOL_LENGTH_M

PLANAR_BASE_RAD = -math.pi / 2  # arm plane = the base frame's y-z plane, reaching towards +y
PLANAR_WRIST2_RAD = -math.pi / 2  # flange axis in the arm plane (the UR's usual "tool down" wrist)
POINT_NAMES = ("elbow", "wrist1", "wrist2", "flange", "tcp")


class UnreachableError(ValueError):
    """No joint configuration puts the tool at a requested point; the message names it and says why."""


@dataclass(frozen=True)
class DH:
    """Standard DH parameters (metres, radians) of a UR arm."""

    d: tuple[float, ...]
    a: tuple[float, ...]
    alpha: tuple[float, ...]


_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
MODELS: dict[str, DH] = {
    # Universal Robots' published DH tables (the UR5's and the UR5e's, from the same UR page).
    "ur5": DH(d=(0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823), a=(0.0, -0.425, -0.39225, 0.0, 0.0, 0.0),
              alpha=_ALPHA),
    "ur5e": DH(d=(0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996), a=(0.0, -0.425, -0.3922, 0.0, 0.0, 0.0),
               alpha=_ALPHA),
}
_IK = {"ur5": ur_analytic_ik.ur5, "ur5e": ur_analytic_ik.ur5e}


def dh_params(model: str) -> DH:
    try:
        return MODELS[model]
    except KeyError:
        raise ValueError(f"unknown robot model {model!r}; known: {', '.join(MODELS)}") from None


def _as_q(q_rad) -> np.ndarray:
    q = np.asarray(q_rad, dtype=float)
    if q.shape != (6,):
        raise ValueError(f"a joint configuration has 6 values, got shape {q.shape}")
    return q


def fk(q_rad, model: str = "ur5", tool_length_m: float = 0.0) -> np.ndarray:
    """4x4 pose of the tool point (flange frame moved ``tool_length_m`` along its z) in the base frame."""
    q = _as_q(q_rad)
    dh = dh_params(model)
    T = np.eye(4)
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(dh.alpha[i]), math.sin(dh.alpha[i])
        A = np.array([[ct, -st * ca, st * sa, dh.a[i] * ct],
                      [st, ct * ca, -ct * sa, dh.a[i] * st],
                      [0.0, sa, ca, dh.d[i]],
                      [0.0, 0.0, 0.0, 1.0]])
        T = T @ A
    T[:3, 3] += tool_length_m * T[:3, 2]
    return T


def _flange_pose(T_tool: np.ndarray, tool_length_m: float) -> np.ndarray:
    T = np.array(T_tool, dtype=float, order="C")
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError("a pose must be a finite 4x4 matrix")
    T[:3, 3] -= tool_length_m * T[:3, 2]
    return T


def ik(T_tool, model: str = "ur5", tool_length_m: float = 0.0) -> list[np.ndarray]:
    """All analytic IK solutions (up to 8, each joint in [-pi, pi]) for a tool pose; [] if unreachable."""
    dh_params(model)
    sols = _IK[model].inverse_kinematics(_flange_pose(T_tool, tool_length_m))
    return [np.asarray(s, dtype=float) for s in sols]


def ik_closest(T_tool, q_near_rad, model: str = "ur5", tool_length_m: float = 0.0,
               label: str = "pose") -> np.ndarray:
    """The IK solution nearest ``q_near_rad``, each joint moved by whole turns to lie nearest it."""
    q_near = _as_q(q_near_rad)
    sols = ik(T_tool, model, tool_length_m)
    if not sols:
        p = np.asarray(T_tool)[:3, 3]
        raise UnreachableError(f"{label} at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m has no IK solution "
                               f"for the {model} with a {tool_length_m:.3f} m tool")
    unwrapped = [q_near + _wrap(s - q_near) for s in sols]
    return min(unwrapped, key=lambda s: float(np.abs(s - q_near).max()))


def _wrap(x):
    """Angle(s) into [-pi, pi)."""
    return (np.asarray(x) + np.pi) % (2 * np.pi) - np.pi


def arm_points_m(q_samples_rad, model: str = "ur5",
                 tool_length_m: float = DEFAULT_TOOL_LENGTH_M) -> np.ndarray:
    """Positions of the elbow, wrist 1, wrist 2, flange and tool point, shape (N, 5, 3), from (N, 6).

    Closed form of the DH chain (the origins of DH frames 2, 4, 5, 6 and the tool point), vectorised
    over samples; ``tests/test_robot_kinematics.py`` checks it against :func:`fk`.
    """
    q = np.asarray(q_samples_rad, dtype=float)
    if q.ndim != 2 or q.shape[1] != 6:
        raise ValueError(f"joint samples must have shape (N, 6), got {q.shape}")
    return arm_points_by_joint_m(np.ascontiguousarray(q.T), model, tool_length_m).transpose(2, 0, 1)


def arm_points_by_joint_m(q_by_joint_rad: np.ndarray, model: str = "ur5",
                          tool_length_m: float = DEFAULT_TOOL_LENGTH_M, tcp_only: bool = False,
                          float32_trig: bool = False) -> np.ndarray:
    """:func:`arm_points_m` for joints given as rows, (6, N) -> (5, 3, N) (or (1, 3, N) with
    ``tcp_only``): contiguous rows keep numpy's trig and arithmetic fast for long streams.

    ``float32_trig``: sines and cosines in single precision (numpy vectorises those, ~14x faster than
    double here), the rest in double; positions are then off by < 1e-6 m within 2 m of the base (the
    safety checker's use: its clearances are centimetres).
    """
    q = q_by_joint_rad
    dh = dh_params(model)
    d1, d4, d5, d6 = dh.d[0], dh.d[3], dh.d[4], dh.d[5]
    a2, a3 = dh.a[1], dh.a[2]
    q23 = q[1] + q[2]
    q234 = q23 + q[3]
    angles = np.stack((q[0], q[1], q23, q234, q[4]))
    if float32_trig:
        angles = angles.astype(np.float32)
    cos, sin = np.cos(angles).astype(float, copy=False), np.sin(angles).astype(float, copy=False)
    (c1, c2, c23, c234, c5), (s1, s2, s23, s234, s5) = cos, sin
    # In-plane reach r along h = (c1, s1, 0) and height z; n = (s1, -c1, 0) is the joint-2..4 axis.
    r_elbow = a2 * c2
    z_elbow = d1 + a2 * s2
    r_w1 = r_elbow + a3 * c23
    z_w1 = z_elbow + a3 * s23
    r_w2 = r_w1 + d5 * s234  # z4 = s234 h - c234 e_z
    z_w2 = z_w1 - d5 * c234
    # z5 = c5 n - s5 x4 with x4 = c234 h + s234 e_z
    z5_r, z5_z = -s5 * c234, -s5 * s234
    tip = d6 + tool_length_m
    points = [(r_w2 + tip * z5_r, d4 + tip * c5, z_w2 + tip * z5_z)]
    if not tcp_only:
        points = [(r_elbow, 0.0, z_elbow), (r_w1, d4, z_w1), (r_w2, d4, z_w2),
                  (r_w2 + d6 * z5_r, d4 + d6 * c5, z_w2 + d6 * z5_z), *points]
    out = np.empty((len(points), 3, q.shape[1]))
    for k, (r, n_off, z) in enumerate(points):
        out[k, 0] = r * c1 + n_off * s1
        out[k, 1] = r * s1 - n_off * c1
        out[k, 2] = z
    return out


def tcp_positions_m(q_samples_rad, model: str = "ur5",
                    tool_length_m: float = DEFAULT_TOOL_LENGTH_M) -> np.ndarray:
    """Tool-point positions (N, 3) in the base frame for joint samples (N, 6)."""
    q = np.asarray(q_samples_rad, dtype=float)
    if q.ndim != 2 or q.shape[1] != 6:
        raise ValueError(f"joint samples must have shape (N, 6), got {q.shape}")
    return arm_points_by_joint_m(np.ascontiguousarray(q.T), model, tool_length_m, tcp_only=True)[0].T


# -- the planar map of the fling -------------------------------------------------------------------

def planar_to_joints(shoulder_rad: float, elbow_rad: float, wrist_rad: float,
                     wrist3_rad: float = 0.0) -> np.ndarray:
    """UR joints for planar angles (robot.config's convention); q[3] = -pi - wrist, wrist in [-pi, pi)."""
    return np.array([PLANAR_BASE_RAD, -shoulder_rad, -elbow_rad, -math.pi - float(_wrap(wrist_rad)),
                     PLANAR_WRIST2_RAD, wrist3_rad])


def joints_to_planar(q_rad) -> tuple[float, float, float]:
    """(shoulder, elbow, wrist) planar angles of a configuration in the fling plane."""
    q = _as_q(q_rad)
    return float(-q[1]), float(-q[2]), float(_wrap(-math.pi - q[3]))


def fling_plane_x_m(model: str = "ur5") -> float:
    """x of the fling plane in the base frame (the UR's offset d4, on the -x side)."""
    return -dh_params(model).d[3]


def planar_ik(p_y_m: float, p_z_m: float, wrist_angle_rad: float, *, angle_ref: str = "forearm",
              model: str = "ur5", tool_length_m: float = DEFAULT_TOOL_LENGTH_M, elbow_up: bool = True,
              wrist3_rad: float = 0.0, label: str = "point") -> np.ndarray:
    """Joints that put the tool point at (y, z) in the fling plane with the given wrist angle.

    ``angle_ref="forearm"``: ``wrist_angle_rad`` is theta, wrist 1 relative to the forearm (the paper's
    angle of joint 3 at P3).  ``angle_ref="pitch"``: it is the tool's pitch from +y (P1, P4).
    Closed form: the upper arm (|a2|) plus one rigid link from the elbow to the tool point (the
    forearm, the d5 offset and the flange-plus-tool, whose shape is fixed once the wrist angle relative
    to the forearm is) is a 2R chain; for a given pitch the wrist-1 point is fixed and the forearm is the
    second link.  Raises :class:`UnreachableError` naming the point when it is out of reach.
    """
    dh = dh_params(model)
    l1, a3 = -dh.a[1], -dh.a[2]
    d1, d5, hand = dh.d[0], dh.d[4], dh.d[5] + tool_length_m
    values = (p_y_m, p_z_m, wrist_angle_rad)
    if not all(math.isfinite(v) for v in values):
        raise UnreachableError(f"{label}: non-finite target (y {p_y_m}, z {p_z_m}, angle {wrist_angle_rad})")
    if angle_ref == "forearm":
        cw, sw = math.cos(wrist_angle_rad), math.sin(wrist_angle_rad)
        vx, vy = a3 + cw * hand - sw * d5, sw * hand + cw * d5  # elbow -> tool point, forearm frame
        dy, dz = p_y_m, p_z_m - d1
    elif angle_ref == "pitch":
        cp, sp = math.cos(wrist_angle_rad), math.sin(wrist_angle_rad)
        vx, vy = a3, 0.0
        dy, dz = p_y_m - (cp * hand - sp * d5), p_z_m - d1 - (sp * hand + cp * d5)  # the wrist-1 point
    else:
        raise ValueError(f"angle_ref must be 'forearm' or 'pitch', got {angle_ref!r}")
    l2, psi = math.hypot(vx, vy), math.atan2(vy, vx)
    r = math.hypot(dy, dz)
    cos_beta = (r * r - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    if not -1.0 <= cos_beta <= 1.0:
        what = "wrist-1 point" if angle_ref == "pitch" else "tool point"
        raise UnreachableError(
            f"{label} (y {p_y_m:.3f} m, z {p_z_m:.3f} m, {angle_ref} angle "
            f"{math.degrees(wrist_angle_rad):.1f} deg) "
            f"is out of the {model}'s reach: its {what} is {r:.3f} m from the shoulder, the arm reaches "
            f"{abs(l1 - l2):.3f} to {l1 + l2:.3f} m with a {tool_length_m:.3f} m tool")
    beta = -math.acos(cos_beta) if elbow_up else math.acos(cos_beta)
    shoulder = math.atan2(dz, dy) - math.atan2(l2 * math.sin(beta), l1 + l2 * math.cos(beta))
    elbow = beta - psi
    wrist = wrist_angle_rad if angle_ref == "forearm" else wrist_angle_rad - shoulder - elbow
    return planar_to_joints(shoulder, elbow, wrist, wrist3_rad)
