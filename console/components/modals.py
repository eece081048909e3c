"""Modal dialogs: confirm, an error that needs reading, a coverage correction with a note, the guided
protective-stop recovery and the reconnect after a lost robot connection."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, TypeVar

from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.message import Message
from textual.screen import ModalScreen
from textual.widgets import Button, Input, Label, Static

from robot.ur5_driver import LostCause


class ConfirmModal(ModalScreen[bool]):
    BINDINGS: ClassVar[list[BindingType]] = [Binding("escape", "dismiss(False)", "Cancel", id="modal.cancel")]

    def __init__(self, title: str, body: str, yes: str = "Yes", no: str = "No"):
        super().__init__()
        self._title, self._body, self._yes, self._no = title, body, yes, no

    def compose(self) -> ComposeResult:
        with Vertical(classes="modal-box"):
            yield Label(self._title, classes="modal-title")
            yield Static(self._body, classes="modal-body")
            with Horizontal(classes="modal-buttons"):
                yield Button(self._yes, id="yes", variant="primary", compact=True)
                yield Button(self._no, id="no", compact=True)

    @on(Button.Pressed)
    def _answer(self, event: Button.Pressed) -> None:
        self.dismiss(event.button.id == "yes")


class ErrorModal(ModalScreen[None]):
    """An error the operator must read (camera or robot lost); names what happened and what is kept,
    and where the operator's log (with the details) is."""

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("escape,enter", "dismiss(None)", "Close", id="modal.close"),
    ]

    def __init__(self, title: str, body: str, log_path: str | None = None):
        super().__init__()
        self._title, self._body = title, body
        if log_path:
            self._body += f"\n\nDetails in the operator's log: {log_path}"

    def compose(self) -> ComposeResult:
        with Vertical(classes="modal-box error"):
            yield Label(self._title, classes="modal-title", id="error-title")
            yield Static(self._body, classes="modal-body", id="error-body")
            with Horizontal(classes="modal-buttons"):
                yield Button("OK", id="ok", variant="error", compact=True)

    @on(Button.Pressed, "#ok")
    def _ok(self) -> None:
        self.dismiss(None)


Result = TypeVar("Result")


class _FormModal(ModalScreen[Result | None]):
    """A small form with Save / Cancel; Escape or Cancel gives None, Save or Enter calls ``_save``."""

    BINDINGS: ClassVar[list[BindingType]] = [Binding("escape", "dismiss(None)", "Cancel", id="modal.cancel")]

    @staticmethod
    def _save_cancel_buttons() -> ComposeResult:
        with Horizontal(classes="modal-buttons"):
            yield Button("Save", id="save", variant="primary", compact=True)
            yield Button("Cancel", id="cancel", compact=True)

    @on(Button.Pressed, "#cancel")
    def _cancel(self) -> None:
        self.dismiss(None)


@dataclass(frozen=True)
class Correction:
    coverage: float
    note: str


class CorrectCoverageModal(_FormModal[Correction]):
    """The operator's corrected coverage (in %) for the last trial, with a mandatory note."""

    def __init__(self, current: float | None):
        super().__init__()
        self._current = current

    def compose(self) -> ComposeResult:
        shown = "none" if self._current is None else f"{self._current * 100:.1f} %"
        with Vertical(classes="modal-box"):
            yield Label("Correct the last trial's coverage", classes="modal-title")
            yield Static(f"Measured: {shown}. Enter the coverage you judge right, in percent, and why.",
                         classes="modal-body")
            yield Input(placeholder="coverage %, e.g. 72.5", id="coverage", type="number", compact=True)
            yield Input(placeholder="note (required), e.g. sleeve folded under, mask missed it", id="note",
                        compact=True)
            yield Label("", id="correct-error", classes="form-error")
            yield from self._save_cancel_buttons()

    @on(Input.Submitted)
    @on(Button.Pressed, "#save")
    def _save(self) -> None:
        raw = self.query_one("#coverage", Input).value.strip()
        note = self.query_one("#note", Input).value.strip()
        error = self.query_one("#correct-error", Label)
        try:
            pct = float(raw)
        except ValueError:
            error.update(f"coverage: {raw!r} is not a number")
            return
        if not 0.0 <= pct <= 150.0:
            error.update(f"coverage: {pct:g} % is outside 0-150 %")
            return
        if not note:
            error.update("note: say why the measured coverage was wrong")
            return
        self.dismiss(Correction(pct / 100.0, note))


RECOVERY_STEPS = (
    "1. Look at the robot. Nobody inside the workspace; nothing trapped by the arm or garment.",
    "2. Find the cause (collision, garment caught, speed or force limit) and clear it.",
    "3. Press Recover: the console waits the controller's 5 s, closes the safety popup, unlocks the "
    "protective stop and reloads the control script.",
    "4. When recovery reports success, press Resume to continue the session, or Keep paused.",
)


class _RecoveryModal(ModalScreen[bool]):
    """A fault the operator clears with one action that the backend runs (blocking; it runs in a thread
    worker here), then Resume; dismisses True to resume, False to stay paused.  While the action runs
    the dialog stays: the controller is being worked on, and nobody should think the arm is settled.
    Subclasses name the parts."""

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("escape", "keep_paused", "Keep paused", id="modal.keep_paused"),
    ]
    PREFIX = ""  # of the widget ids
    TITLE = ""
    ACTION = ("", "")  # button id, label
    RUNNING = ""  # status while the action runs

    class Recovered(Message):
        """The action's worker finished: ``ok`` and what to tell the operator."""

        def __init__(self, ok: bool, text: str) -> None:
            super().__init__()
            self.ok, self.text = ok, text

    def __init__(self, message: str, action: Callable[[], str], steps: tuple[str, ...]):
        super().__init__()
        self._message, self._action, self._steps = message, action, steps
        self.recovering = False

    def _what_happened(self) -> ComposeResult:
        yield Static(self._message, classes="modal-body")

    def compose(self) -> ComposeResult:
        p, (action_id, action_label) = self.PREFIX, self.ACTION
        with Vertical(classes="modal-box error", id=f"{p}-box"):
            yield Label(self.TITLE, classes="modal-title", id=f"{p}-title")
            yield from self._what_happened()
            yield Static("\n".join(self._steps), classes="modal-body", id=f"{p}-steps")
            yield Label("The session is paused; every committed trial is kept.", id=f"{p}-status")
            with Horizontal(classes="modal-buttons"):
                yield Button(action_label, id=action_id, variant="warning", compact=True)
                yield Button("Resume", id="resume", variant="primary", disabled=True, compact=True)
                yield Button("Keep paused", id="keep", compact=True)

    @on(Button.Pressed, "#keep")
    def action_keep_paused(self) -> None:
        if self.recovering:
            self.notify(f"{self.ACTION[1]} is running: wait until it reports back", severity="warning")
            return
        self.dismiss(False)

    @on(Button.Pressed, "#resume")
    def _resume(self) -> None:
        self.dismiss(True)

    def on_button_pressed(self, event: Button.Pressed) -> None:
        if event.button.id != self.ACTION[0]:
            return
        self.recovering = True
        for button in (f"#{self.ACTION[0]}", "#keep"):
            self.query_one(button, Button).disabled = True
        self.query_one(f"#{self.PREFIX}-status", Label).update(self.RUNNING)
        self._run_action()

    @work(thread=True, exclusive=True, group="recovery", exit_on_error=False)
    def _run_action(self) -> None:
        try:
            result = self._action()
        except Exception as exc:  # the driver names what failed; show it, allow a retry
            logging.getLogger(__name__).exception("%s failed", self.ACTION[1])
            self.post_message(self.Recovered(False, f"{self.ACTION[1]} failed: {exc}"))
            return
        self.post_message(self.Recovered(True, result or "Done."))

    @on(Recovered)
    def _recovered(self, message: Recovered) -> None:
        self.recovering = False
        self.query_one(f"#{self.PREFIX}-status", Label).update(message.text)
        self.query_one(f"#{self.ACTION[0]}", Button).disabled = message.ok
        self.query_one("#keep", Button).disabled = False
        self.query_one("#resume", Button).disabled = not message.ok


class ProtectiveStopModal(_RecoveryModal):
    """Guided recovery from a protective stop; ``recover`` is the backend's recovery."""

    PREFIX, TITLE, ACTION = "pstop", "PROTECTIVE STOP", ("recover", "Recover")
    RUNNING = "Recovering… (wait ≥ 5 s, unlock, reload script)"

    def __init__(self, message: str, recover: Callable[[], str]):
        super().__init__(message or "The controller stopped the arm.", recover, RECOVERY_STEPS)


# What a lost connection means, in an operator's words, by robot.ur5_driver.LostCause.
CONNECTION_LOST_WORDS = {
    LostCause.WATCHDOG: (
        "The robot stopped its control program because this PC went quiet for too long: its watchdog "
        "expired. The arm stopped where it was.",
        "Usually the PC was overloaded for a moment. Close heavy programs if any run beside the console."),
    LostCause.PROGRAM_STOPPED: (
        "The control program on the robot was stopped from outside: someone pressed Stop on the teach "
        "pendant, or another program was started on the controller. The arm stopped where it was.",
        "Ask whoever is at the pendant to leave the robot in Remote Control and not to start programs."),
    LostCause.NETWORK: (
        "The network connection to the robot dropped (cable, switch, or the controller restarted). "
        "The arm stops on its own when the link is gone.",
        "Check the Ethernet cable and that the controller is on and reachable."),
    LostCause.DRIVER_EXITED: (
        "The console's robot driver stopped unexpectedly. The robot stops its control program on its own "
        "when the driver is gone.",
        "If it happens again, note the time and report it with the console's log."),
    LostCause.UNRESPONSIVE: (
        "The robot did not carry out a command (a move did not finish, or a command was refused).",
        "Look at the pendant for a message; clear it there."),
}


class ConnectionLostModal(_RecoveryModal):
    """The arm's connection is lost: what happened (``cause``) in an operator's words, the driver's own
    message below it, and Reconnect (``reconnect``: reconnect, re-upload the control script, re-arm the
    watchdog), then Resume, which redoes the failed trial's action."""

    PREFIX, TITLE, ACTION = "lost", "ROBOT CONNECTION LOST", ("reconnect", "Reconnect")
    RUNNING = "Reconnecting… (control script upload, watchdog)"

    def __init__(self, message: str, cause: LostCause | None, reconnect: Callable[[], str]):
        said, advice = CONNECTION_LOST_WORDS.get(cause, (
            "The connection to the robot was lost.", "Check the robot and its network."))
        steps = (f"1. {advice}",
                 "2. Look at the robot: nobody inside the workspace, the garment still held.",
                 "3. Press Reconnect: the console connects again, reloads the control script and arms the "
                 "watchdog.",
                 "4. When it reports success, press Resume: the failed trial's action is redone.")
        super().__init__(message, reconnect, steps)
        self.said = said

    def _what_happened(self) -> ComposeResult:
        yield Static(self.said, classes="modal-body", id="lost-said")
        yield Static(f"Driver: {self._message}", classes="modal-body", id="lost-detail")


class ReasonModal(_FormModal[str]):
    """A short free-text reason (required)."""

    def __init__(self, title: str, body: str):
        super().__init__()
        self._title, self._body = title, body

    def compose(self) -> ComposeResult:
        with Vertical(classes="modal-box"):
            yield Label(self._title, classes="modal-title")
            yield Static(self._body, classes="modal-body")
            yield Input(placeholder="reason, e.g. garment slipped in the gripper", id="reason", compact=True)
            yield Label("", id="reason-error", classes="form-error")
            yield from self._save_cancel_buttons()

    @on(Input.Submitted)
    @on(Button.Pressed, "#save")
    def _save(self) -> None:
        reason = self.query_one("#reason", Input).value.strip()
        if not reason:
            self.query_one("#reason-error", Label).update("reason: required")
            return
        self.dismiss(reason)
