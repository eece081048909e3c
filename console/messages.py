"""Typed messages: the robot worker's reports to the App, and the screens' commands to the App.

Workers never touch a widget: they post a message (``post_message`` is thread-safe) and the handler runs
on the UI thread.  The robot worker posts ``RunnerEvent``, ``LoopEnded`` and ``LoopFailed`` to the App; a
screen's own workers (camera preview, calibration, export, recovery) post the screen's nested messages to
that screen.  A screen asks the App to act on the session by posting one of the commands below from
itself (``self.post_message(TogglePause())``): they bubble from the screen to the App.
"""

from __future__ import annotations

from typing import Any

from textual.message import Message

# -- from the robot worker -------------------------------------------------------------------------


class RunnerEvent(Message):
    """A ``core.runner`` event (TrialStarted, TrialFinished, PhaseChanged, SessionPaused,
    SessionFinished), carried unchanged."""

    def __init__(self, event: Any) -> None:
        super().__init__()
        self.event = event


class LoopEnded(Message):
    """The robot worker returned: the runner finished, was paused or aborted, or nothing was left."""

    def __init__(self, reason: str) -> None:
        super().__init__()
        self.reason = reason


class LoopFailed(Message):
    """The robot worker stopped on an error.  ``kind`` is "camera", "robot", "store" or "internal";
    the session stays resumable (every committed trial is in the database)."""

    def __init__(self, kind: str, error: BaseException) -> None:
        super().__init__()
        self.kind = kind
        self.error = error


# -- from a screen's own workers (shared by more than one screen) -----------------------------------


class PictureReady(Message):
    """A screen's picture worker read a trial's stored frame and mask (``console.pictures.TrialPicture``)."""

    def __init__(self, picture: Any) -> None:
        super().__init__()
        self.picture = picture


# -- commands from the screens ---------------------------------------------------------------------


class ShowSetupStep(Message):
    """Open a step of the new-session setup: one of ``FlingLabApp.SETUP_STEPS`` ("garment", "camera",
    "grasp", "safety"), as a fresh screen on top of the current one."""

    def __init__(self, step: str) -> None:
        super().__init__()
        self.step = step


class StartSession(Message):
    """The Safety check is confirmed: store the new session and start learning."""


class OpenSessionById(Message):
    """Resume an unfinished session, or open a finished one for review."""

    def __init__(self, session_id: int, take_over: bool = False) -> None:
        super().__init__()
        self.session_id = session_id
        self.take_over = take_over


class EvaluateSession(Message):
    """Review's Evaluate: fling the open finished session's MAB-best and final actions ``n`` times each
    (the paper's Table 1), as trials of that session."""

    def __init__(self, n: int) -> None:
        super().__init__()
        self.n = n


class TogglePause(Message):
    """Pause after the trial in motion, or continue a paused session."""


class AbortSession(Message):
    """Stop the arm and close the session for good (the operator has confirmed)."""


class MarkLastInvalid(Message):
    def __init__(self, reason: str) -> None:
        super().__init__()
        self.reason = reason


class CorrectLastCoverage(Message):
    def __init__(self, coverage: float, note: str) -> None:
        super().__init__()
        self.coverage = coverage
        self.note = note


class GripperCommand(Message):
    """Move or read the gripper (the Grasp step, the re-grasp dialog): ``action`` is "open", "close",
    "place" (twin), "activate" or "state".  The App refuses a move while the arm runs a cycle, runs it
    in its gripper worker, and sets ``FlingLabApp.gripper_reading``, which every gripper panel watches."""

    def __init__(self, action: str) -> None:
        super().__init__()
        self.action = action


class GripperRead(Message):
    """The App's gripper worker read the gripper after ``action`` (``console.grasp.GraspReading``)."""

    def __init__(self, reading: Any, action: str) -> None:
        super().__init__()
        self.reading = reading
        self.action = action

