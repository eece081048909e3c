"""Jerk-limited joint-space segments (Ruckig) and the fling P1 -> P2 -> P3 -> P4, sampled at the control
period.

Paper, "Fling Parameterization": Ruckig computes a time-optimal trajectory through the four points with
the requested velocities and accelerations, limiting velocity, acceleration and jerk.  Ruckig's
community edition calls a cloud service for intermediate waypoints, so the fling is three chained
state-to-state segments, each starting from the previous one's end state; Ruckig ignores
position limits, which ``robot.safety`` enforces on the samples.

Choices the paper leaves open: the arm is at rest at P1, P2 and P4; at P3 wrist 1 has theta, v_theta,
a_theta and the other joints are at rest (docs/ARCHITECTURE.md, "Choices"); P1 -> P2 is limited by
``MotionConfig.v12_rad_s``; the 7-D fling uses ``MotionConfig.accel_rad_s2`` on P2 -> P3 and P3 -> P4.
Where (v_theta, a_theta) cannot be reached within the segment's limits, wrist 1's own limit on that
segment is raised just enough (see :func:`_wrist_limits`; over the paper's ranges to at most 2 rad/s and
20 rad/s^2, which the safety limits admit) and the plan's meta says so.  Durations are whole control
periods (Ruckig's discrete durations), so every segment ends exactly on its target state at a sample.

Sample convention (``robot.arm``): the samples of all segments of a plan, concatenated, are the command
stream at the control period; a segment after the first starts one period after the previous one ended.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
import ruckig

from core.params import Params
from robot.arm import JointTrajectory
from robot.config import MotionConfig
from robot.kinematics import planar_ik, planar_to_joints, tcp_positions_m

_RUCKIG: dict[float, ruckig.Ruckig] = {}
_WRIST = 3


class TrajectoryError(ValueError):
    """Ruckig found no trajectory for a segment; the message names the segment and the input."""


@dataclass(frozen=True)
class JointState:
    q_rad: np.ndarray
    qd_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(6))
    qdd_rad_s2: np.ndarray = field(default_factory=lambda: np.zeros(6))

    @classmethod
    def at_rest(cls, q_rad) -> JointState:
        return cls(np.asarray(q_rad, dtype=float).copy())

    @classmethod
    def last_of(cls, traj: JointTrajectory) -> JointState:
        return cls(traj.q_rad[-1].copy(), traj.qd_rad_s[-1].copy(), traj.qdd_rad_s2[-1].copy())


@dataclass(frozen=True)
class Limits:
    """Per-joint velocity, acceleration, jerk limits of one segment (scalars apply to every joint)."""

    speed_rad_s: np.ndarray | float
    accel_rad_s2: np.ndarray | float
    jerk_rad_s3: np.ndarray | float


def _otg(dt_s: float) -> ruckig.Ruckig:
    otg = _RUCKIG.get(dt_s)
    if otg is None:
        otg = _RUCKIG[dt_s] = ruckig.Ruckig(6, dt_s)
    return otg


def _six(x) -> list[float]:
    return [float(x)] * 6 if np.ndim(x) == 0 else [float(v) for v in x]


def plan_segment(name: str, start: JointState, target: JointState, limits: Limits, dt_s: float, *,
                 include_start: bool, phase_sync: bool = False) -> JointTrajectory:
    """One time-optimal jerk-limited segment from ``start`` to ``target``, sampled every ``dt_s``.

    ``include_start``: the first sample is the start state (a plan's first segment) or one period later
    (every later segment; the start is the previous segment's last sample).  ``phase_sync`` makes all
    joints move in proportion (a straight line in joint space, like moveJ) when Ruckig can.
    """
    inp = ruckig.InputParameter(6)
    inp.current_position = start.q_rad.tolist()
    inp.current_velocity = start.qd_rad_s.tolist()
    inp.current_acceleration = start.qdd_rad_s2.tolist()
    inp.target_position = target.q_rad.tolist()
    inp.target_velocity = target.qd_rad_s.tolist()
    inp.target_acceleration = target.qdd_rad_s2.tolist()
    inp.max_velocity = _six(limits.speed_rad_s)
    inp.max_acceleration = _six(limits.accel_rad_s2)
    inp.max_jerk = _six(limits.jerk_rad_s3)
    inp.duration_discretization = ruckig.DurationDiscretization.Discrete
    if phase_sync:
        inp.synchronization = ruckig.Synchronization.Phase
    traj = ruckig.Trajectory(6)
    try:
        result = _otg(dt_s).calculate(inp, traj)
    except RuntimeError as exc:  # ruckig raises for invalid input
        raise TrajectoryError(f"{name}: Ruckig rejected the input: {exc}") from None
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise TrajectoryError(f"{name}: Ruckig found no trajectory ({result.name}) from q "
                              f"{np.round(start.q_rad, 4)} qd {np.round(start.qd_rad_s, 3)} to q "
                              f"{np.round(target.q_rad, 4)} "
                              f"qd {np.round(target.qd_rad_s, 3)} qdd {np.round(target.qdd_rad_s2, 3)}")
    n = round(traj.duration / dt_s)
    times = np.arange(0 if include_start else 1, n + 1) * dt_s
    q, qd, qdd = sample_trajectory(traj, times)
    return JointTrajectory(q, qd, qdd, dt_s)


def sample_trajectory(traj: ruckig.Trajectory,
                      times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Evaluate a one-section Ruckig trajectory at many times at once, (N, 6) each.

    Ruckig's ``at_time`` costs ~0.6 us a call from Python; the profiles are piecewise constant-jerk
    (an optional two-phase brake, seven phases, then constant acceleration after the end, as
    ``at_time`` extrapolates), so numpy evaluates them directly.  Tests compare with ``at_time``.
    """
    t = np.asarray(times_s, dtype=float)
    dts, p0, v0, a0, j = [], [], [], [], []
    for prof in traj.profiles[0]:
        b = prof.brake
        if b.duration > 0.0:
            dts.append([*b.t, *prof.t])
            p0.append([*b.p, *prof.p])
            v0.append([*b.v, *prof.v])
            a0.append([*b.a, *prof.a])
            j.append([*b.j, *prof.j, 0.0])
        else:  # two empty brake phases keep every joint at 10 phases
            dts.append([0.0, 0.0, *prof.t])
            p0.append([prof.p[0], prof.p[0], *prof.p])
            v0.append([prof.v[0], prof.v[0], *prof.v])
            a0.append([prof.a[0], prof.a[0], *prof.a])
            j.append([0.0, 0.0, *prof.j, 0.0])
    starts = np.zeros((6, 10))
    np.cumsum(np.asarray(dts), axis=1, out=starts[:, 1:])
    # One searchsorted for all joints: shift joint k's phase starts and times by k * span.
    span = float(starts[:, -1].max() + (t.max() if t.size else 0.0) + 1.0)
    offs = np.arange(6)[:, None] * span
    query = (t[None, :] + offs).ravel()
    flat = (starts + offs).ravel()
    gi = np.searchsorted(flat, query, side="right") - 1
    tau = query - flat[gi]
    pa, va, aa, ja = (np.asarray(x).ravel()[gi] for x in (p0, v0, a0, j))
    q = (pa + tau * (va + tau * (aa / 2 + tau * ja / 6))).reshape(6, -1).T
    qd = (va + tau * (aa + tau * ja / 2)).reshape(6, -1).T
    qdd = (aa + tau * ja).reshape(6, -1).T
    return np.ascontiguousarray(q), np.ascontiguousarray(qd), np.ascontiguousarray(qdd)


# -- the fling -------------------------------------------------------------------------------------

def fling_waypoints(params: Params, config: MotionConfig) -> dict[str, np.ndarray]:
    """Joint configurations of P1..P4 (6,) each; P3 from the params, the rest from ``config``."""
    fixed = fixed_waypoints(config)
    p3 = planar_ik(params["p3_y"], params["p3_z"], math.radians(params["theta"]), angle_ref="forearm",
                   model=config.robot_model, tool_length_m=config.tool_length_m, elbow_up=config.elbow_up,
                   wrist3_rad=config.wrist3_rad, label="P3")
    return {"p1": fixed["p1"], "p2": fixed["p2"], "p3": p3, "p4": fixed["p4"]}


@functools.lru_cache(maxsize=32)
def fixed_waypoints(config: MotionConfig) -> dict[str, np.ndarray]:
    """P1, P2, P4 joint configurations for ``config`` (cached, read-only: ``config`` is frozen)."""
    kw = {"model": config.robot_model, "tool_length_m": config.tool_length_m, "elbow_up": config.elbow_up,
          "wrist3_rad": config.wrist3_rad, "angle_ref": "pitch"}
    out = {
        "p1": planar_ik(config.p1_y_m, config.p1_z_m, config.p1_pitch_rad, label="P1", **kw),
        "p2": planar_to_joints(*config.p2_planar_rad, wrist3_rad=config.wrist3_rad),
        "p4": planar_ik(config.p4_y_m, config.p4_z_m, config.p4_pitch_rad, label="P4", **kw),
    }
    for q in out.values():
        q.setflags(write=False)
    return out


def _wrist_limits(speed_rad_s: float, accel_rad_s2: float, jerk_rad_s3: float, v_rad_s: float,
                  a_rad_s2: float, arriving: bool) -> tuple[float, float]:
    """Wrist-1 speed and acceleration limits of a segment that admit its boundary state (v, a) at P3.

    Ruckig refuses a target acceleration above the limit (9-D: a_theta = 20 with a23_max = 10).  With
    a jerk limit j, arriving at (v, a) with v and a of opposite signs (slowing into P3), or leaving it
    with equal signs (still speeding up), passes through speed |v| + a^2 / (2 j), so the speed limit
    must admit that too (leaving, Ruckig would otherwise add a brake phase above the limit on its own;
    raising it says so openly).  The 1e-6 headroom is a precaution: Ruckig accepted states exactly at
    the limit in every case tried.
    """
    overshoot = (v_rad_s * a_rad_s2 < 0) if arriving else (v_rad_s * a_rad_s2 > 0)
    need_speed = abs(v_rad_s) + (a_rad_s2 * a_rad_s2 / (2 * jerk_rad_s3) if overshoot else 0.0)
    speed = speed_rad_s if need_speed < speed_rad_s else need_speed * (1 + 1e-6)
    accel = accel_rad_s2 if abs(a_rad_s2) < accel_rad_s2 else abs(a_rad_s2) * (1 + 1e-6)
    return speed, accel


@dataclass(frozen=True)
class FlingTrajectory:
    """The fling's segments (name -> samples), its waypoints, and figures for the console and bench."""

    segments: dict[str, JointTrajectory]
    waypoints_rad: dict[str, np.ndarray]
    peak_speed_rad_s: dict[str, np.ndarray]  # per segment, per joint
    peak_tcp_speed_m_s: float
    wrist_limits_raised: tuple[str, ...]
    duration_s: float  # from the start state to P4 (later segments start one period after a join)


def plan_fling(params: Params, config: MotionConfig, start: JointState | None = None,
               include_start: bool | None = None) -> FlingTrajectory:
    """P1 -> P2 -> P3 -> P4 (plus a first move from ``start`` to P1 when the arm is elsewhere).

    ``include_start`` (default: when ``start`` is None) as in :func:`plan_segment`, for the first segment.

    ``params`` must already be validated (``robot.primitives.plan_cycle`` does it); 9-D params carry
    ``a23_max`` and ``a34_max``, 7-D ones use ``config.accel_rad_s2``.
    """
    dt = float(config.control_period_s)
    wp = fling_waypoints(params, config)
    jerk = config.jerk_rad_s3
    v_theta, a_theta = params["v_theta"], params["a_theta"]
    a23 = params.get("a23_max", config.accel_rad_s2)
    a34 = params.get("a34_max", config.accel_rad_s2)
    # q[3] = -pi - theta, so wrist 1's joint velocity and acceleration are -v_theta and -a_theta.
    p3_qd, p3_qdd = np.zeros(6), np.zeros(6)
    p3_qd[_WRIST], p3_qdd[_WRIST] = -v_theta, -a_theta
    raised = []
    v23 = np.full(6, params["v23_max"])
    acc23 = np.full(6, a23)
    v23[_WRIST], acc23[_WRIST] = _wrist_limits(params["v23_max"], a23, jerk, v_theta, a_theta, arriving=True)
    v34 = np.full(6, params["v34_max"])
    acc34 = np.full(6, a34)
    v34[_WRIST], acc34[_WRIST] = _wrist_limits(params["v34_max"], a34, jerk, v_theta, a_theta, arriving=False)
    if v23[_WRIST] > params["v23_max"] or acc23[_WRIST] > a23:
        raised.append("fling_p2_p3")
    if v34[_WRIST] > params["v34_max"] or acc34[_WRIST] > a34:
        raised.append("fling_p3_p4")

    segs: dict[str, JointTrajectory] = {}
    state = start if start is not None else JointState.at_rest(wp["p1"])
    first = start is None if include_start is None else include_start
    n_periods = -1 if first else 0
    pull_back = Limits(config.v12_rad_s, config.accel_rad_s2, jerk)
    steps = [("fling_p1_p2", JointState.at_rest(wp["p2"]), pull_back),
             ("fling_p2_p3", JointState(wp["p3"], p3_qd, p3_qdd), Limits(v23, acc23, jerk)),
             ("fling_p3_p4", JointState.at_rest(wp["p4"]), Limits(v34, acc34, jerk))]
    if start is not None and not _at(start, wp["p1"]):
        steps.insert(0, ("fling_to_p1", JointState.at_rest(wp["p1"]), pull_back))
    for name, target, limits in steps:
        seg = plan_segment(name, state, target, limits, dt, include_start=first)
        segs[name] = seg
        n_periods += seg.n_samples
        state = JointState.last_of(seg)
        first = False
    peaks = {n: np.abs(s.qd_rad_s).max(axis=0) for n, s in segs.items()}
    peak_tcp = peak_tcp_speed_m_s(np.concatenate([s.q_rad for s in segs.values()]), config)
    return FlingTrajectory(segs, wp, peaks, peak_tcp, tuple(raised), n_periods * dt)


def peak_tcp_speed_m_s(q_samples_rad: np.ndarray, config: MotionConfig) -> float:
    """Largest tool-point speed between consecutive samples (finite differences at the control period)."""
    if len(q_samples_rad) < 2:
        return 0.0
    tcp = tcp_positions_m(q_samples_rad, config.robot_model, config.tool_length_m)
    return float(np.linalg.norm(np.diff(tcp, axis=0), axis=1).max() / config.control_period_s)


def _at(state: JointState, q_rad: np.ndarray, tol_rad: float = 1e-9) -> bool:
    return bool(np.abs(state.q_rad - q_rad).max() <= tol_rad and np.abs(state.qd_rad_s).max() <= tol_rad
                and np.abs(state.qdd_rad_s2).max() <= tol_rad)
