"""The small protocols through which the session runner drives one learning session.

The runner (``core.runner``) never knows whether the arm is a real UR5 or the digital twin, nor
whether coverage comes from a webcam or a rendered frame: it only sees these interfaces.  Data flows
one way through a trial (docs/ARCHITECTURE.md): the learner proposes parameters -> the
``FlingExecutor`` plans, checks and runs one whole fling cycle -> the ``CoverageSensor`` measures
coverage -> the ``TrialLog`` commits the trial together with the learner snapshot -> the learner is
updated.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from core.params import Params


class FailureCode(enum.StrEnum):
    """Why a fling cycle produced no usable coverage.  Stored as text in the trial log."""

    PROTECTIVE_STOP = "protective_stop"
    EMERGENCY_STOP = "emergency_stop"
    SAFETY_REJECTED = "safety_rejected"  # a planned command failed the safety checks; nothing was sent
    UNREACHABLE = "unreachable"  # the kinematics found no configuration for a waypoint
    SPEED_SCALING = "speed_scaling"  # speed scaled below 100 %: not the planned fling
    CONNECTION_LOST = "connection_lost"
    GARMENT_DROPPED = "garment_dropped"  # the garment left the gripper during the cycle
    GRASP_LOST = "grasp_lost"  # before a cycle the gripper held no garment; nothing was sent
    GRIPPER_FAILED = "gripper_failed"  # the gripper reported a fault or did not answer
    CAMERA_FAILED = "camera_failed"
    STOPPED = "stopped"  # the operator's stop request halted the motion
    INTERRUPTED = "interrupted"  # the process died while the trial was running (set on resume)


class Phase(enum.StrEnum):
    MAB = "mab"
    CEM = "cem"
    MODEL = "model"  # flings of CEM's final action that estimate its coverage distribution
    BASELINE = "baseline"
    EXECUTION = "execution"
    EVALUATION = "evaluation"  # a finished session's flings of its MAB-best and final actions (Table 1)
    DONE = "done"


@dataclass(frozen=True)
class FlingOutcome:
    """Result of one fling cycle (reset, shakes, fling, settle) on an arm."""

    failure: FailureCode | None = None
    message: str = ""
    durations_s: Mapping[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.failure is None


@dataclass(frozen=True)
class CoverageReading:
    """Coverage measured from one overhead frame.

    ``coverage`` is visible area / flat reference area; it may exceed 1.0, and then ``over_reference``
    says so rather than clamping silently.  ``frame`` and ``mask`` are optional images (BGR uint8 and
    uint8 0/255) that the trial log may store as files.
    """

    coverage: float
    warnings: tuple[str, ...] = ()
    over_reference: bool = False
    frame: Any = None
    mask: Any = None


class CameraError(RuntimeError):
    """The camera is missing, frozen, black or otherwise gave no usable frame."""


@runtime_checkable
class FlingExecutor(Protocol):
    def execute(self, params: Params) -> FlingOutcome:
        """Run one whole fling cycle with these (validated) parameters; never raises for arm faults."""
        ...

    def request_stop(self) -> None:
        """Ask a running cycle to halt as soon as possible (thread-safe; within one control period)."""
        ...


@runtime_checkable
class SeededExecutor(Protocol):
    """A ``FlingExecutor`` whose cycles draw physical randomness (the digital twin: how the garment
    hangs when the reset begins).  The runner hands it each trial's seed (``core.runner.trial_seed``)
    just before ``execute``, so that a trial's outcome depends on its action and its place in the
    session only, and a resumed session redoes exactly what the uninterrupted one did.  A real arm
    has no such method: its randomness is the world's."""

    def begin_trial(self, seed: int) -> None:
        ...


@runtime_checkable
class CoverageSensor(Protocol):
    def measure(self) -> CoverageReading:
        """Grab a frame and measure coverage; raises :class:`CameraError` when no usable frame came."""
        ...


class TrialStatus(enum.StrEnum):
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"
    INTERRUPTED = "interrupted"


@dataclass
class TrialRecord:
    """One row of the trial log.  ``idx`` counts from 0 and never repeats within a session."""

    idx: int
    phase: Phase
    params: Params
    arm: int | None = None
    status: TrialStatus = TrialStatus.RUNNING
    coverage: float | None = None
    failure: FailureCode | None = None
    message: str = ""
    invalid: bool = False
    invalid_reason: str = ""
    note: str = ""
    warnings: tuple[str, ...] = ()
    durations_s: dict[str, float] = field(default_factory=dict)
    started_at: float | None = None
    finished_at: float | None = None

    @property
    def counts(self) -> bool:
        """Whether the learner was fed this trial."""
        return self.status is TrialStatus.DONE and not self.invalid and self.coverage is not None

    def to_dict(self) -> dict[str, Any]:
        return {
            "idx": self.idx, "phase": self.phase.value, "params": dict(self.params), "arm": self.arm,
            "status": self.status.value, "coverage": self.coverage,
            "failure": self.failure.value if self.failure else None, "message": self.message,
            "invalid": self.invalid, "invalid_reason": self.invalid_reason, "note": self.note,
            "warnings": list(self.warnings), "durations_s": dict(self.durations_s),
            "started_at": self.started_at, "finished_at": self.finished_at,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TrialRecord:
        return cls(
            idx=int(d["idx"]), phase=Phase(d["phase"]), params=dict(d["params"]), arm=d.get("arm"),
            status=TrialStatus(d.get("status", "done")), coverage=d.get("coverage"),
            failure=FailureCode(d["failure"]) if d.get("failure") else None,
            message=d.get("message", ""), invalid=bool(d.get("invalid", False)),
            invalid_reason=d.get("invalid_reason", ""), note=d.get("note", ""),
            warnings=tuple(d.get("warnings", ())), durations_s=dict(d.get("durations_s", {})),
            started_at=d.get("started_at"), finished_at=d.get("finished_at"),
        )


@runtime_checkable
class TrialLog(Protocol):
    """Durable record of a session's trials and of the learner state after each of them.

    ``snapshot`` is plain JSON-able data (the learner state, its RNG included).  An implementation
    must commit a record and its snapshot in one transaction, and ``commit`` of an ``idx`` that already
    exists replaces that row (so a replay is idempotent).
    """

    def records(self) -> list[TrialRecord]:
        ...

    def latest_snapshot(self, before_idx: int | None = None) -> dict | None:
        """Snapshot committed with the newest trial whose idx < ``before_idx`` (any idx if None);
        the session's initial snapshot (stored by ``commit_initial``) when there is none."""
        ...

    def commit_initial(self, snapshot: dict) -> None:
        """Store the learner state before the first trial (once per session)."""
        ...

    def mark_interrupted(self) -> list[int]:
        """Turn rows still RUNNING (the process died during them) into INTERRUPTED; their idx."""
        ...

    def begin(self, record: TrialRecord) -> None:
        """Durably note that a trial is about to move the arm (status RUNNING)."""
        ...

    def commit(self, record: TrialRecord, snapshot: dict, images: Mapping[str, Any] | None = None) -> None:
        """Store the finished record, the learner snapshot after it, and optional images, atomically."""
        ...
