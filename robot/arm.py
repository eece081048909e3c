"""The arm interface shared by the UR5 driver (``robot.ur5``) and the digital twin (``robot.sim.world``).

A fling cycle is planned once (``robot.primitives``) as a :class:`CyclePlan`: an ordered list of
segments, each a joint trajectory sampled at the controller's period.  Every plan passes the safety
checker (``robot.safety``), which wraps it in a :class:`CheckedPlan`, before an arm sees it; an arm
then executes the segments in order and reports how it went as an :class:`ArmResult`.

Sample convention: the samples of all segments, concatenated, are the command stream at the control
period.  The first segment's first sample is where the arm is (at rest); every later segment's first
sample comes one period after the previous segment's last one (no sample is repeated at a join), so
streaming consecutive STREAM segments back to back needs no special case at the joins.  A plan ends
at rest.  Joint order is the UR's: base, shoulder, elbow,
wrist 1, wrist 2, wrist 3 (0-based); "joint 3" of the paper is wrist 1, ``q[3]``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from core.protocols import FailureCode


class SegmentKind(enum.StrEnum):
    MOVE = "move"  # point-to-point; a UR executes it with moveJ to the last sample
    STREAM = "stream"  # streamed sample by sample with servoJ at the control period


@dataclass(frozen=True)
class JointTrajectory:
    """Joint positions, velocities and accelerations sampled every ``dt_s`` seconds, shape (N, 6)."""

    q_rad: np.ndarray
    qd_rad_s: np.ndarray
    qdd_rad_s2: np.ndarray
    dt_s: float

    @property
    def n_samples(self) -> int:
        return int(self.q_rad.shape[0])

    @property
    def duration_s(self) -> float:
        return (self.n_samples - 1) * self.dt_s

    @property
    def end_rad(self) -> np.ndarray:
        return self.q_rad[-1]


@dataclass(frozen=True)
class Segment:
    name: str  # e.g. "reset_up", "shake_vertical", "fling_p2_p3"
    kind: SegmentKind
    trajectory: JointTrajectory
    # For MOVE segments: the joint speed/acceleration a UR's moveJ should use.
    move_speed_rad_s: float = 1.0
    move_accel_rad_s2: float = 1.4


@dataclass(frozen=True)
class CyclePlan:
    """One whole fling cycle: reset, vertical and horizontal shakes, then the fling."""

    segments: tuple[Segment, ...]
    dt_s: float
    meta: dict = field(default_factory=dict)  # e.g. peak joint speeds, peak TCP speed, waypoints

    @property
    def duration_s(self) -> float:
        return sum(s.trajectory.duration_s for s in self.segments)


@dataclass(frozen=True)
class CheckedPlan:
    """A plan that ``robot.safety.SafetyChecker`` approved from ``start_q_rad``.  Only the checker
    creates these; arms accept nothing else, so no unchecked command can reach an arm."""

    plan: CyclePlan
    start_q_rad: np.ndarray
    limits_name: str


@dataclass(frozen=True)
class ArmResult:
    failure: FailureCode | None = None
    message: str = ""
    segments_done: int = 0
    durations_s: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.failure is None


@runtime_checkable
class Arm(Protocol):
    """What the fling executor needs of an arm, real or simulated."""

    @property
    def control_period_s(self) -> float:
        """0.008 s on a CB3 (125 Hz), 0.002 s on an e-Series (500 Hz); the twin's is configurable."""
        ...

    def joint_positions_rad(self) -> np.ndarray:
        ...

    def execute(self, checked: CheckedPlan) -> ArmResult:
        """Run a safety-checked plan; faults come back as an ``ArmResult``, not exceptions.  An arm
        whose joints are no longer at ``checked.start_q_rad`` (within the continuity tolerance)
        refuses the plan with ``FailureCode.SAFETY_REJECTED`` and sends nothing."""
        ...

    def request_stop(self) -> None:
        """Halt motion within one control period (thread-safe)."""
        ...
