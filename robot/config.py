"""Every motion setting and every safety limit of the fling cycle, in one place, with units in the names.

Frames and angles (used by ``robot.kinematics``, ``robot.trajectory``, ``robot.primitives``):

- Base frame: the UR's DH base frame, metres; the robot base sits 0.25 m above the table, so the table
  plane is z = -0.25 m; y points forward (to where the garment lands), z up, x to the side.
- The fling plane (paper, "Fling Parameterization": all four points lie on the yz-plane): with the base
  joint at -pi/2 the shoulder, elbow and wrist-1 axes point along -x and the arm moves in the plane
  x = -d4 (UR5: -0.10915 m; the UR's shoulder/wrist offset d4 cannot be rotated away), which is the
  paper's "x = 0" plane.  P1..P4 are given by their (y, z) in that plane.
- Planar angles are measured in the fling plane from +y towards +z (counter-clockwise seen from +x):
  ``shoulder`` is the upper arm's direction, ``elbow`` the forearm's direction relative to the upper arm,
  ``wrist`` (= theta) the tool axis relative to the forearm, ``pitch`` the tool axis relative to +y
  (pitch = shoulder + elbow + wrist; -90 deg is "tool down").  UR joints from planar angles:
  q = (-pi/2, -shoulder, -elbow, -pi - wrist, -pi/2, wrist3), with wrist in [-pi, pi) so that q[3] lies
  in (-2 pi, 0]; theta = -pi - q[3].  The wrist-2 angle -pi/2 turns the flange into the fling plane (the
  UR's usual "tool down" wrist), so the tool is the flange axis plus ``tool_length_m``, offset sideways by
  d5 within the plane.  v_theta = d(theta)/dt = -d(q[3])/dt and a_theta likewise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

ROBOT_MODELS = ("ur5", "ur5e")
CONTROL_PERIOD_S = {"ur5": 0.008, "ur5e": 0.002}  # CB3 125 Hz, e-Series 500 Hz
DEFAULT_TOOL_LENGTH_M = 0.15  # flange to the grasp point along the flange axis (gripper)
TABLE_Z_M = -0.25  # the table plane in the base frame: the base is 0.25 m above the table
JOINT_NAMES = ("base", "shoulder", "elbow", "wrist1", "wrist2", "wrist3")
UR_MAX_SPEED_RAD_S = math.pi  # 180 deg/s on every joint of a UR5 / UR5e


def _check_model(model: str) -> None:
    if model not in ROBOT_MODELS:
        raise ValueError(f"robot_model {model!r} is not one of {', '.join(ROBOT_MODELS)}")


def _check_positive(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(f"{type(obj).__name__}.{name} must be a positive finite number, got {value!r}")


def _check_joint_tuple(obj: object, name: str, allow_none: bool = False, size: int = 6) -> None:
    """Check a per-joint field and store it as a tuple of floats (configs are hashable: caches)."""
    value = getattr(obj, name)
    if value is None and allow_none:
        return
    try:
        values = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        values = ()
    if len(values) != size or not all(math.isfinite(v) for v in values):
        what = "6 finite joint values" if size == 6 else f"{size} finite numbers"
        raise ValueError(f"{type(obj).__name__}.{name} must be {what}, got {value!r}")
    object.__setattr__(obj, name, values)


@dataclass(frozen=True)
class MotionConfig:
    """How the fling cycle moves (paper, "Motion Primitives and Pipeline").

    What the paper leaves open and is chosen here (planar probes: docs/ARCHITECTURE.md, "Choices"):
    P1 (0.30, 0.62) tool down, P2 fixed in joint space (the probe's planar angles; its tool point
    differs from the probe's because the real wrist has the d5/d6 offsets), 20 rad/s^2 and 200 rad/s^3
    on the streamed segments, P1->P2 at ``v12_rad_s``, shoulder and elbow at rest at P3, and a reset
    that ends at P1 so that the shakes and the fling start where it ends.

    P4 is "pulled back" as in those probes, 8 cm above the table, but at (0.20, -0.17) with
    the tool down rather than (0.15, -0.17) at pitch -60 deg: with the UR5's real wrist (0.25 m from
    wrist 1 to the grasp point, not the probe's 0.15 m) that P4 folds the elbow to 164 deg and the
    joint-space P3 -> P4 stroke swings the tool point through the table (down to 0.15 m below its
    surface at the parameter-range corners) and the elbow down to it.  At (0.20, -0.17) tool down,
    over every corner of the 7-D and 9-D ranges, the whole cycle keeps the tool point >= 7 cm (UR5;
    5.8 cm on a UR5e) and the other arm points >= 20 cm above the table.
    """

    robot_model: str = "ur5"
    control_period_s: float | None = None  # None: the model's controller period (CONTROL_PERIOD_S)
    tool_length_m: float = DEFAULT_TOOL_LENGTH_M
    elbow_up: bool = True  # planar branch: q[2] >= 0 (planar elbow <= 0) at every fling waypoint
    wrist3_rad: float = 0.0
    # Fling waypoints in the fling plane (see the module docstring for the angle conventions).
    p1_y_m: float = 0.30
    p1_z_m: float = 0.62
    p1_pitch_deg: float = -90.0
    p2_planar_deg: tuple[float, float, float] = (125.0, -20.0, -60.0)  # shoulder, elbow, wrist
    p4_y_m: float = 0.20
    p4_z_m: float = -0.17
    p4_pitch_deg: float = -90.0
    # Streamed segments (shakes, P1->P2, and P2->P3 / P3->P4 unless a23_max / a34_max are given).
    v12_rad_s: float = 1.5
    accel_rad_s2: float = 20.0
    jerk_rad_s3: float = 200.0
    # Reset (moveJ on a UR).  None: q_up is P1's configuration, q_down is the tool down at down_y/z.
    q_up_rad: tuple[float, ...] | None = None
    q_down_rad: tuple[float, ...] | None = None
    down_y_m: float = 0.40
    down_z_m: float = -0.10
    move_speed_rad_s: float = 1.0
    move_accel_rad_s2: float = 1.4
    move_jerk_rad_s3: float = 40.0
    # Shakes about q_up: the tool translated +-amplitude up/down, then sideways (x), repeats each.
    shake_vertical_amplitude_m: float = 0.05
    shake_horizontal_amplitude_m: float = 0.05
    shake_repeats: int = 3
    shake_speed_rad_s: float = 3.0

    def __post_init__(self) -> None:
        _check_model(self.robot_model)
        if self.control_period_s is None:
            object.__setattr__(self, "control_period_s", CONTROL_PERIOD_S[self.robot_model])
        _check_positive(self, "control_period_s", "tool_length_m", "v12_rad_s", "accel_rad_s2", "jerk_rad_s3",
                        "move_speed_rad_s", "move_accel_rad_s2", "move_jerk_rad_s3",
                        "shake_vertical_amplitude_m", "shake_horizontal_amplitude_m", "shake_speed_rad_s")
        if not isinstance(self.shake_repeats, int) or self.shake_repeats < 1:
            raise ValueError(f"MotionConfig.shake_repeats must be a whole number >= 1, "
                             f"got {self.shake_repeats!r}")
        _check_joint_tuple(self, "p2_planar_deg", size=3)  # (shoulder, elbow, wrist)
        _check_joint_tuple(self, "q_up_rad", allow_none=True)
        _check_joint_tuple(self, "q_down_rad", allow_none=True)

    @property
    def p1_pitch_rad(self) -> float:
        return math.radians(self.p1_pitch_deg)

    @property
    def p4_pitch_rad(self) -> float:
        return math.radians(self.p4_pitch_deg)

    @property
    def p2_planar_rad(self) -> tuple[float, float, float]:
        return tuple(math.radians(a) for a in self.p2_planar_deg)  # type: ignore[return-value]

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, data: dict) -> MotionConfig:
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()})


def _default_joint_min() -> tuple[float, ...]:
    # ur_description's limits: +-2 pi on every joint, the elbow +-pi (self-collision).
    return (-2 * math.pi, -2 * math.pi, -math.pi, -2 * math.pi, -2 * math.pi, -2 * math.pi)


def _default_joint_max() -> tuple[float, ...]:
    return tuple(-v for v in _default_joint_min())


@dataclass(frozen=True)
class SafetyLimits:
    """What ``robot.safety.SafetyChecker`` lets through to an arm.

    Velocities and accelerations must stay ``margin_frac`` below the limits (headroom for servoJ
    tracking).  The workspace box is in the base frame; every checked point (elbow, wrists, flange,
    tool point) must be inside it, the tool point at least ``table_clearance_m`` and the others at least
    ``link_clearance_m`` above the table plane.
    ``robot_model`` and ``tool_length_m`` must match the ``MotionConfig`` the plans come from (the
    executor checks): see :meth:`for_motion`.
    """

    name: str = "ur5-default"
    robot_model: str = "ur5"
    tool_length_m: float = DEFAULT_TOOL_LENGTH_M
    joint_min_rad: tuple[float, ...] = field(default_factory=_default_joint_min)
    joint_max_rad: tuple[float, ...] = field(default_factory=_default_joint_max)
    max_speed_rad_s: tuple[float, ...] = (UR_MAX_SPEED_RAD_S,) * 6
    max_accel_rad_s2: tuple[float, ...] = (40.0,) * 6
    margin_frac: float = 0.02
    table_z_m: float = TABLE_Z_M
    table_clearance_m: float = 0.03  # tool point
    link_clearance_m: float = 0.06  # elbow, wrists, flange: their DH points sit inside ~4.5 cm housings
    workspace_min_m: tuple[float, float] = (-0.60, -0.60)  # x, y
    workspace_max_m: tuple[float, float, float] = (0.40, 1.00, 1.20)  # x, y, z
    continuity_tol_rad: float = 2e-3  # plan start vs. the arm's joints
    start_speed_tol_rad_s: float = 1e-3  # a plan starts at rest
    consistency_tol_rad: float = 1e-3  # q step vs. the trapezoid of the sampled velocities
    consistency_tol_rad_s: float = 0.05  # qd step vs. the trapezoid of the sampled accelerations

    def __post_init__(self) -> None:
        _check_model(self.robot_model)
        for name in ("joint_min_rad", "joint_max_rad", "max_speed_rad_s", "max_accel_rad_s2"):
            _check_joint_tuple(self, name)
        _check_joint_tuple(self, "workspace_min_m", size=2)
        _check_joint_tuple(self, "workspace_max_m", size=3)
        bad = [i for i in range(6) if not self.joint_min_rad[i] < self.joint_max_rad[i]]
        if bad:
            raise ValueError(f"SafetyLimits: joint_min_rad >= joint_max_rad for {JOINT_NAMES[bad[0]]}")
        if not 0.0 <= self.margin_frac < 0.5:
            raise ValueError(f"SafetyLimits.margin_frac must be in [0, 0.5), got {self.margin_frac!r}")
        _check_positive(self, "tool_length_m", "table_clearance_m", "link_clearance_m", "continuity_tol_rad",
                        "start_speed_tol_rad_s",
                        "consistency_tol_rad", "consistency_tol_rad_s")
        if min(self.max_speed_rad_s) <= 0 or min(self.max_accel_rad_s2) <= 0:
            raise ValueError("SafetyLimits: speed and acceleration limits must be positive")
        if not self.table_z_m + max(self.table_clearance_m, self.link_clearance_m) < self.workspace_max_m[2]:
            raise ValueError("SafetyLimits: the workspace top is below the table clearance")

    @classmethod
    def for_motion(cls, config: MotionConfig, **changes) -> SafetyLimits:
        """Default limits for the robot model and tool of ``config`` (plus any ``changes``)."""
        fields = {"robot_model": config.robot_model, "tool_length_m": config.tool_length_m,
                  "name": f"{config.robot_model}-default", **changes}
        return replace(cls(), **fields)

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, data: dict) -> SafetyLimits:
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()})
