"""The gripper interface shared by the Robotiq client (``robot.robotiq``), the twin's jaws
(``robot.sim.world.TwinGripper``) and :class:`ManualGripper` (``--gripper none``).

Paper: "During experiments, the initial grasp is set by a human", and the gripper stays closed through
every cycle.  The executor (``robot.executor``) reads :meth:`Gripper.state` before every cycle (no
object held: the cycle does not start) and after it (the garment was lost during the fling).

Positions follow Robotiq's convention, 0 = fully open to 255 = fully closed, so one scale serves every
gripper; ``opening_mm`` is the distance between the fingers where the gripper knows its stroke.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

POSITION_CLOSED = 255  # Robotiq's scale: 0 = fully open, 255 = fully closed


class GripperError(RuntimeError):
    """The gripper did not answer, refused a command, or did not finish a motion in time."""


@dataclass(frozen=True)
class GripperState:
    """One reading of the gripper.

    ``object_held``: True when the gripper reports an object between its closed fingers, False when it
    reports none (open, closed on nothing, or the object was lost), None when nothing senses it (the
    operator confirms the grasp by hand).  ``fault`` is "" or the gripper's fault, in words.
    """

    position: int | None  # 0 (open) .. 255 (closed); None when unknown
    object_held: bool | None
    moving: bool = False
    fault: str = ""
    activated: bool = True
    opening_mm: float | None = None

    def describe(self) -> str:
        """One line for the operator: position, opening and what the fingers hold."""
        if self.fault:
            return f"FAULT: {self.fault}"
        if not self.activated:
            return "not activated"
        parts = []
        if self.position is not None:
            parts.append(f"position {self.position}/{POSITION_CLOSED}")
        if self.opening_mm is not None:
            parts.append(f"opening {self.opening_mm:.0f} mm")
        if self.moving:
            parts.append("moving")
        elif self.object_held is None:
            parts.append("grasp not sensed: the operator confirms it")
        else:
            parts.append("object held" if self.object_held else "no object held")
        return " · ".join(parts)


@runtime_checkable
class Gripper(Protocol):
    """What the executor and the console need of a gripper."""

    @property
    def name(self) -> str:
        """e.g. "Robotiq 2F-85 at 192.168.1.10:63352", "twin jaws", "none (confirmed by hand)"."""
        ...

    @property
    def controllable(self) -> bool:
        """Whether :meth:`open` and :meth:`close` move anything (False for ``--gripper none``)."""
        ...

    def open(self) -> GripperState:
        """Open fully and wait for the fingers to stop; raises :class:`GripperError`."""
        ...

    def close(self) -> GripperState:
        """Close until the fingers stop on an object or fully closed; raises :class:`GripperError`."""
        ...

    def state(self) -> GripperState:
        """Read position, object detection and fault now; raises :class:`GripperError`."""
        ...

    def disconnect(self) -> None:
        """Release the connection (idempotent)."""
        ...


class ManualGripper:
    """``--gripper none``: a cell without a controllable gripper.  Nothing senses the grasp; the operator
    sets it by hand and confirms it on the Safety screen, and the executor does not check it."""

    name = "none (grasp set and confirmed by hand)"
    controllable = False

    def open(self) -> GripperState:
        raise GripperError("--gripper none: this cell has no controllable gripper; open it by hand")

    def close(self) -> GripperState:
        raise GripperError("--gripper none: this cell has no controllable gripper; close it by hand")

    def state(self) -> GripperState:
        return GripperState(position=None, object_held=None)

    def disconnect(self) -> None:
        pass


GRIPPERS = ("robotiq", "none")  # --gripper; the twin's own jaws when not given on the twin
