"""Typed messages from the robot worker thread to the UI.

The worker never touches a widget: it posts one of these (``App.post_message`` is thread-safe) and the
App, on its own thread, stores the state and tells the screens (DESIGN.md, Textual facts).
"""

from __future__ import annotations

from typing import Any

from textual.message import Message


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
