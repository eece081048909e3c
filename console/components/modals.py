"""Modal dialogs: confirm, an error that needs reading, a coverage correction with a note, and the
guided protective-stop recovery."""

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


class ProtectiveStopModal(ModalScreen[bool]):
    """Guided recovery from a protective stop.  ``recover`` is the backend's recovery (blocking; it runs
    in a thread worker here); dismisses True to resume, False to stay paused.  While the recovery runs
    the dialog stays: the controller is being unlocked, and nobody should think the arm is settled."""

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("escape", "keep_paused", "Keep paused", id="modal.keep_paused"),
    ]

    class Recovered(Message):
        """The recovery worker finished: ``ok`` and what to tell the operator."""

        def __init__(self, ok: bool, text: str) -> None:
            super().__init__()
            self.ok, self.text = ok, text

    def __init__(self, message: str, recover: Callable[[], str]):
        super().__init__()
        self._message, self._recover = message, recover
        self.recovering = False

    def compose(self) -> ComposeResult:
        with Vertical(classes="modal-box error", id="pstop-box"):
            yield Label("PROTECTIVE STOP", classes="modal-title", id="pstop-title")
            yield Static(self._message or "The controller stopped the arm.", classes="modal-body")
            yield Static("\n".join(RECOVERY_STEPS), classes="modal-body", id="pstop-steps")
            yield Label("The session is paused; every committed trial is kept.", id="pstop-status")
            with Horizontal(classes="modal-buttons"):
                yield Button("Recover", id="recover", variant="warning", compact=True)
                yield Button("Resume", id="resume", variant="primary", disabled=True, compact=True)
                yield Button("Keep paused", id="keep", compact=True)

    @on(Button.Pressed, "#keep")
    def action_keep_paused(self) -> None:
        if self.recovering:
            self.notify("Recovery is running: wait until it reports back", severity="warning")
            return
        self.dismiss(False)

    @on(Button.Pressed, "#resume")
    def _resume(self) -> None:
        self.dismiss(True)

    @on(Button.Pressed, "#recover")
    def _start_recovery(self) -> None:
        self.recovering = True
        for button in ("#recover", "#keep"):
            self.query_one(button, Button).disabled = True
        self.query_one("#pstop-status", Label).update("Recovering… (wait ≥ 5 s, unlock, reload script)")
        self._run_recovery()

    @work(thread=True, exclusive=True, group="recovery", exit_on_error=False)
    def _run_recovery(self) -> None:
        try:
            result = self._recover()
        except Exception as exc:  # the driver names what failed; show it, allow a retry
            logging.getLogger(__name__).exception("protective-stop recovery failed")
            self.post_message(self.Recovered(False, f"Recovery failed: {exc}"))
            return
        self.post_message(self.Recovered(True, result or "Recovered."))

    @on(Recovered)
    def _recovered(self, message: Recovered) -> None:
        self.recovering = False
        self.query_one("#pstop-status", Label).update(message.text)
        self.query_one("#recover", Button).disabled = message.ok
        self.query_one("#keep", Button).disabled = False
        self.query_one("#resume", Button).disabled = not message.ok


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
