"""Grasp setup without UI: what the gripper reports and which step of open -> place -> close -> check
comes next, for the Grasp screen and the re-grasp modal alike.

Paper: "During experiments, the initial grasp is set by a human".  The console guides that person with
the gripper's own readings (``robot.gripper.GripperState``); where nothing senses the grasp
(``--gripper none``) the operator sets it by hand and confirms it on the Safety check.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from core.protocols import FailureCode

STEPS = ("open", "place", "close", "check")
_OPEN_BELOW = 128  # a position under half the stroke counts as open (0 = fully open)

# Failures after which the console asks for a re-grasp, and how it titles them.
REGRASP_TITLES = {
    FailureCode.GRASP_LOST: "No garment in the gripper",
    FailureCode.GARMENT_DROPPED: "Garment lost during the cycle",
    FailureCode.GRIPPER_FAILED: "Gripper problem",
}


@dataclass(frozen=True)
class GraspReading:
    """One reading of the gripper, or why there is none (``error``)."""

    state: Any = None  # robot.gripper.GripperState
    error: str = ""

    @property
    def held(self) -> bool | None:
        """True/False as the gripper reports it; None when nothing senses it or there is no reading."""
        if self.error or self.state is None or self.state.fault or not self.state.activated:
            return None
        return self.state.object_held

    @property
    def text(self) -> str:
        return f"no reading: {self.error}" if self.error else self.state.describe()


def read(gripper: Any, action: str = "state") -> GraspReading:
    """Run ``action`` ("state", "open", "close", "place", "activate") on the gripper and read it; an error
    becomes the reading's ``error`` (nothing here raises for the gripper's sake)."""
    from robot.gripper import GripperError

    call: Callable[[], Any] = getattr(gripper, action)
    try:
        result = call()
        state = result if action != "activate" else gripper.state()
    except GripperError as exc:
        return GraspReading(error=str(exc))
    return GraspReading(state=state)


def senses(gripper: Any) -> bool:
    """Whether the gripper reports the grasp (False for ``--gripper none``)."""
    return bool(getattr(gripper, "controllable", False))


def next_step(reading: GraspReading, gripper: Any, grasp_point: str) -> tuple[str, str]:
    """(step, guidance): the step of ``STEPS`` the operator is at, and what to do now.  Steps before it
    are done."""
    point = grasp_point.replace("_", " ") or "the grasp point"
    if not senses(gripper):
        return "check", (f"No controllable gripper (--gripper none): set the grasp at the {point} by hand, "
                         "jaws closed, and confirm it on the Safety check.")
    if reading.error:
        return "open", f"The gripper did not answer: {reading.error}. Check it, then read it again (r)."
    state = reading.state
    if state.fault:
        return "open", f"Gripper fault {state.fault}: clear it (a re-activation, a, opens the jaws)."
    if not state.activated:
        return "open", "The gripper is not activated: activate it (a); the jaws open."
    if state.moving:
        return "close", "The jaws are moving…"
    if state.object_held:
        return "check", f"The gripper holds the garment ({state.describe()}). Go on."
    if state.position is not None and state.position < _OPEN_BELOW:
        how = "(l: the twin hangs it there)" if hasattr(gripper, "place") else "and hold it there"
        return "place", f"Jaws open. Place the {point} between the jaws {how}, then close them (c)."
    return "open", "The jaws are closed on nothing: open them (o)."


def check_line(check: Any) -> str:
    """The executor's last grasp check (``robot.executor.GraspCheck``) in one line for the Learning
    screen; "" before the first, and where nothing senses the grasp (``--gripper none``)."""
    if check is None:
        return ""
    when = "after the last cycle" if check.after_cycle else "before the latest cycle"
    if check.state is None:
        return f"gripper: [b]no answer[/b] {when}: {check.error}"
    if check.state.object_held is None and not check.state.fault and check.state.activated:
        return ""
    return f"gripper: {check.state.describe()} (read {when})"

