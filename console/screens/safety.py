"""Safety check: before any motion the operator confirms that the workspace is clear, the grasp is set
and the speed limits are the ones shown.  Nothing moves until all three are ticked.  Where the gripper
senses the grasp, its reading ticks "Grasp set" (or refuses it), not the operator; the executor checks
it again before every cycle."""

from __future__ import annotations

from typing import ClassVar

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.widgets import Button, Checkbox, Footer, Label, Static

from console import grasp
from console.components.title import TitleBar
from console.messages import StartSession
from console.screens.base import ConsoleScreen

CHECKS = (
    ("check-clear", "Workspace clear: nobody within the arm's reach, the table empty but for the garment"),
    ("check-grasp", "Grasp set: the gripper holds the garment at the grasp point shown, jaws closed"),
    ("check-speed", "Speed limits: I have read the limits below and they are right for this cell"),
)


class SafetyScreen(ConsoleScreen):
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("escape", "back", "Back", id="safety.back"),
        Binding("ctrl+g", "start", "Start learning", id="safety.start"),
    ]

    def compose(self) -> ComposeResult:
        controller = self.controller
        yield TitleBar("New session · 4/4 Safety check")
        yield Static(controller.setup_summary(), classes="hint", id="safety-summary")
        with Vertical(id="safety-list"):
            for cid, text in CHECKS:
                yield Checkbox(text, id=cid, compact=True)
        yield Static(controller.safety_limits_text(), id="safety-limits")
        yield Label("", id="safety-error", classes="form-error")
        with Horizontal(classes="buttons"):
            yield Button("Start learning", id="start", variant="warning", disabled=True, compact=True)
            yield Button("Back", id="back", compact=True)
        yield Footer()

    def on_mount(self) -> None:
        gripper = self.controller.gripper()
        if not grasp.senses(gripper):
            return  # --gripper none: the operator confirms the grasp by hand, as the box says
        reading = grasp.read(gripper)
        box = self.query_one("#check-grasp", Checkbox)
        box.value = reading.held is True
        box.disabled = True
        box.label = (f"Grasp set: {gripper.name} reports the garment held ({reading.text})" if box.value
                     else f"Grasp NOT set: {gripper.name}: {reading.text}. Go back (Esc) to the Grasp step")

    @property
    def all_confirmed(self) -> bool:
        return all(self.query_one(f"#{cid}", Checkbox).value for cid, _ in CHECKS)

    @on(Checkbox.Changed)
    def _changed(self) -> None:
        self.query_one("#start", Button).disabled = not self.all_confirmed

    @on(Button.Pressed, "#start")
    def action_start(self) -> None:
        if not self.all_confirmed:
            missing = [text.split(":")[0] for cid, text in CHECKS
                       if not self.query_one(f"#{cid}", Checkbox).value]
            self.query_one("#safety-error", Label).update(f"not confirmed: {', '.join(missing)}")
            return
        self.post_message(StartSession())

    @on(Button.Pressed, "#back")
    def action_back(self) -> None:
        self.app.pop_screen()
