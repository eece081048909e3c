"""The whole fling cycle as one plan: reset, vertical and horizontal shakes, then the fling.

Paper, "Motion Primitives and Pipeline": the reset lifts the garment to a fixed configuration q_up,
places it down at q_down and returns to q_up; two shakes (vertical, then horizontal) with a predefined
amplitude, each repeated 3 times, with the period "as brief as possible subject to robot motion control
constraints"; then the parameterised fling (``robot.trajectory``).

Choices the paper leaves open:
- The reset segments are MOVE segments (a UR runs them with moveJ to their last sample); their samples
  are a jerk-limited, phase-synchronised Ruckig move at the moveJ speed and acceleration, which is what
  the twin follows and the safety checker checks.
- Shakes start and end at q_up: the vertical one between the tool at q_up and 2 x amplitude below it,
  tool pitch kept (P1, the default q_up, is within 3 cm of the UR5's upward reach with the tool down,
  so the shake cannot centre on it), the horizontal one between +-amplitude sideways by the base joint
  (see :func:`shake_extremes`).  Strokes are straight lines in joint space.  Each stroke is a
  time-optimal rest-to-rest Ruckig move within ``shake_speed_rad_s``, ``accel_rad_s2`` and
  ``jerk_rad_s3``, so the period is the shortest those limits allow for a shake that reverses at rest;
  the horizontal shake's ramp-in (q_up -> +x) and ramp-out (-x -> q_up) are half strokes of the same
  kind.
- The fling starts from q_up at rest (P1 by default; another q_up adds a move to P1).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from core.params import Params, ParamSpace
from robot.arm import CyclePlan, JointTrajectory, Segment, SegmentKind
from robot.config import MotionConfig
from robot.kinematics import (
    PLANAR_BASE_RAD,
    PLANAR_WRIST2_RAD,
    UnreachableError,
    joints_to_planar,
    planar_ik,
    tcp_positions_m,
)
from robot.trajectory import JointState, Limits, fixed_waypoints, peak_tcp_speed_m_s, plan_fling, plan_segment

RESET_DOWN = "reset_down"  # the reset's lowering to q_down: where a cycle's garment state begins (twin)
SPACE_7D = ParamSpace.paper(7)
SPACE_9D = ParamSpace.paper(9)
_NINE_D_KEYS = frozenset(("a23_max", "a34_max"))


def validate_params(params: Params) -> Params:
    """7-D or 9-D by the keys given (any of a23_max / a34_max means 9-D); raises ``ParamError``."""
    space = SPACE_9D if _NINE_D_KEYS & set(params) else SPACE_7D
    return space.validate(params)


@functools.lru_cache(maxsize=32)
def reset_configurations(config: MotionConfig) -> tuple[np.ndarray, np.ndarray]:
    """(q_up, q_down): from the config, or P1's configuration and the tool down at down_y/down_z
    (cached, read-only)."""
    q_up = (np.asarray(config.q_up_rad, dtype=float) if config.q_up_rad is not None
            else fixed_waypoints(config)["p1"])
    if config.q_down_rad is not None:
        q_down = np.asarray(config.q_down_rad, dtype=float)
    else:
        q_down = planar_ik(config.down_y_m, config.down_z_m, config.p1_pitch_rad, angle_ref="pitch",
                           model=config.robot_model, tool_length_m=config.tool_length_m,
                           elbow_up=config.elbow_up, wrist3_rad=config.wrist3_rad, label="q_down")
    q_down.setflags(write=False)
    q_up.setflags(write=False)
    return q_up, q_down


@functools.lru_cache(maxsize=32)
def shake_extremes(config: MotionConfig) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{"vertical": (q_up, 2 A below), "horizontal": (+A sideways, -A sideways)} for ``config``.

    Vertical: the planar map at q_up's tool pitch and elbow branch (q_up must lie in the fling
    plane).  Horizontal: the base joint turned by +-A / r, r the tool point's distance from the base
    axis, which moves the tool point A along its arc about the base axis (sideways, mostly along x at
    the default q_up) and turns the garment slightly about the vertical, the twist the paper's
    horizontal shake is for.
    """
    q_up, _ = reset_configurations(config)
    if abs(q_up[0] - PLANAR_BASE_RAD) > 1e-9 or abs(q_up[4] - PLANAR_WRIST2_RAD) > 1e-9:
        raise UnreachableError(f"q_up {np.round(q_up, 4).tolist()} is not in the fling plane (base and "
                               "wrist 2 "
                               "at -pi/2): the vertical shake is planned in that plane")
    shoulder, elbow, wrist = joints_to_planar(q_up)
    tcp = tcp_positions_m(q_up[None], config.robot_model, config.tool_length_m)[0]
    q_bottom = planar_ik(tcp[1], tcp[2] - 2 * config.shake_vertical_amplitude_m, shoulder + elbow + wrist,
                         angle_ref="pitch", model=config.robot_model, tool_length_m=config.tool_length_m,
                         elbow_up=q_up[2] >= 0, wrist3_rad=q_up[5], label="vertical shake bottom")
    q_bottom[3] = q_up[3] + float(np.remainder(q_bottom[3] - q_up[3] + np.pi, 2 * np.pi) - np.pi)
    turn = config.shake_horizontal_amplitude_m / float(np.hypot(tcp[0], tcp[1]))
    side = [q_up.copy(), q_up.copy()]
    side[0][0] += turn
    side[1][0] -= turn
    for q in (q_bottom, *side):
        q.setflags(write=False)
    return {"vertical": (q_up, q_bottom), "horizontal": (side[0], side[1])}


def _concat(parts: list[JointTrajectory], dt_s: float) -> JointTrajectory:
    return JointTrajectory(np.concatenate([p.q_rad for p in parts]),
                           np.concatenate([p.qd_rad_s for p in parts]),
                           np.concatenate([p.qdd_rad_s2 for p in parts]), dt_s)


def plan_shake(name: str, config: MotionConfig, q_centre_rad: np.ndarray, q_a_rad: np.ndarray,
               q_b_rad: np.ndarray, include_start: bool) -> tuple[JointTrajectory, float]:
    """centre -> (a -> b -> a) x repeats ... -> centre, each stroke at rest at both ends; a stroke
    to or from the centre is left out where the centre is an extreme.  Returns samples and period (s)."""
    dt = float(config.control_period_s)
    lim = Limits(config.shake_speed_rad_s, config.accel_rad_s2, config.jerk_rad_s3)
    ends = [q_centre_rad, *([q_a_rad, q_b_rad] * config.shake_repeats), q_centre_rad]
    ends = [q for k, q in enumerate(ends) if k == 0 or np.abs(q - ends[k - 1]).max() > 1e-12]
    strokes: dict[tuple, JointTrajectory] = {}  # identical strokes are planned once

    def stroke(q_from: np.ndarray, q_to: np.ndarray, first: bool = False) -> JointTrajectory:
        key = (q_from.tobytes(), q_to.tobytes(), first)
        if key not in strokes:
            strokes[key] = plan_segment(name, JointState.at_rest(q_from), JointState.at_rest(q_to), lim, dt,
                                        include_start=first, phase_sync=True)
        return strokes[key]

    parts = [stroke(ends[k - 1], ends[k], include_start and k == 1) for k in range(1, len(ends))]
    # One period = a -> b -> a, planned here even when a single repeat never runs b -> a.
    period = (stroke(q_a_rad, q_b_rad).n_samples + stroke(q_b_rad, q_a_rad).n_samples) * dt
    return _concat(parts, dt), period


def _move(name: str, q_from: np.ndarray, q_to: np.ndarray, config: MotionConfig,
          include_start: bool) -> Segment:
    lim = Limits(config.move_speed_rad_s, config.move_accel_rad_s2, config.move_jerk_rad_s3)
    traj = plan_segment(name, JointState.at_rest(q_from), JointState.at_rest(q_to), lim,
                        float(config.control_period_s), include_start=include_start, phase_sync=True)
    return Segment(name, SegmentKind.MOVE, traj, config.move_speed_rad_s, config.move_accel_rad_s2)


@dataclass(frozen=True)
class _FixedPart:
    segments: tuple[Segment, ...]
    shake_period_s: dict[str, float]
    peak_tcp_speed_m_s: float
    peak_speed_rad_s: dict[str, list[float]]


@functools.lru_cache(maxsize=32)
def _fixed_part(config: MotionConfig, include_start: bool) -> _FixedPart:
    """Reset and shakes from q_up back to q_up: the same for every cycle of a config (cached; the
    sample arrays are read-only because plans share them)."""
    q_up, q_down = reset_configurations(config)
    segs = [_move(RESET_DOWN, q_up, q_down, config, include_start),
            _move("reset_up", q_down, q_up, config, False)]
    periods = {}
    for name, (qa, qb) in shake_extremes(config).items():
        traj, periods[name] = plan_shake(f"shake_{name}", config, q_up, qa, qb, include_start=False)
        segs.append(Segment(f"shake_{name}", SegmentKind.STREAM, traj))
    for seg in segs:
        for a in (seg.trajectory.q_rad, seg.trajectory.qd_rad_s, seg.trajectory.qdd_rad_s2):
            a.setflags(write=False)
    peak = peak_tcp_speed_m_s(np.concatenate([s.trajectory.q_rad for s in segs]), config)
    return _FixedPart(tuple(segs), periods, peak, {s.name: _peak_speeds(s) for s in segs})


def _peak_speeds(seg: Segment) -> list[float]:
    return np.abs(seg.trajectory.qd_rad_s).max(axis=0).tolist()


def plan_cycle(params: Params, config: MotionConfig, start_q_rad=None) -> CyclePlan:
    """Reset, vertical shake, horizontal shake and fling as one :class:`CyclePlan`.

    ``start_q_rad``: where the arm is now (the plan's first sample); None starts at q_up.  Raises
    ``core.params.ParamError`` for bad params, ``robot.kinematics.UnreachableError`` for a waypoint out
    of reach and ``robot.trajectory.TrajectoryError`` when Ruckig finds no segment.  The plan is not
    checked: ``robot.safety.SafetyChecker.check_plan`` does that.
    """
    p = validate_params(params)
    dt = float(config.control_period_s)
    q_up, q_down = reset_configurations(config)
    segments: list[Segment] = []
    peaks_tcp = []
    if start_q_rad is not None:
        start = np.asarray(start_q_rad, dtype=float)
        if start.shape != (6,) or not np.isfinite(start).all():
            raise ValueError(f"start_q_rad must be 6 finite joint angles, got {start_q_rad!r}")
        if np.abs(start - q_up).max() > 1e-9:
            segments.append(_move("reset_to_up", start, q_up, config, include_start=True))
            peaks_tcp.append(peak_tcp_speed_m_s(segments[0].trajectory.q_rad, config))
    fixed = _fixed_part(config, include_start=not segments)
    segments += fixed.segments
    fling = plan_fling(p, config, JointState.at_rest(q_up), include_start=False)
    segments += [Segment(n, SegmentKind.STREAM, t) for n, t in fling.segments.items()]
    peaks_tcp += [fixed.peak_tcp_speed_m_s, fling.peak_tcp_speed_m_s]
    known = {**fixed.peak_speed_rad_s, **{n: v.tolist() for n, v in fling.peak_speed_rad_s.items()}}

    meta = {
        "params": p,
        "dims": len(p),
        "robot_model": config.robot_model,
        "control_period_s": dt,
        "waypoints_rad": {"q_up": q_up.tolist(), "q_down": q_down.tolist(),
                          **{k: v.tolist() for k, v in fling.waypoints_rad.items()}},
        # A segment after the first starts one period after its predecessor ends (robot.arm).
        "durations_s": {s.name: (s.trajectory.n_samples - (k == 0)) * dt for k, s in enumerate(segments)},
        "peak_speed_rad_s": {s.name: known[s.name] if s.name in known else _peak_speeds(s) for s in segments},
        "peak_tcp_speed_m_s": max(peaks_tcp),
        "fling_peak_tcp_speed_m_s": fling.peak_tcp_speed_m_s,
        "fling_duration_s": fling.duration_s,  # from q_up
        "shake_period_s": dict(fixed.shake_period_s),
        "wrist_limits_raised": list(fling.wrist_limits_raised),
    }
    return CyclePlan(tuple(segments), dt, meta)
