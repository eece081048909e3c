"""Safety check: before any motion the operator confirms that the workspace is clear, the grasp is set
and the speed limits are the ones shown.  Nothing moves until all three are ticked.  Each confirmation
has its own key (1, 2, 3), so ticking one never depends on where Tab has put the focus.  Where the
gripper senses the grasp, its reading ticks "Grasp set" (or refuses it), not the operator, and its key
does nothing; the reading is taken in the App's gripper worker (a real gripper answers in about a
second, which the event loop must not wait for).  The executor checks the grasp again before every
cycle."""

from __future__ import annotations

from typing import ClassVar

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.widgets import Button, Checkbox, Footer, Label, Static

from console import grasp
from console.components.title import TitleBar
from console.messages import GripperCommand, StartSession
from console.screens.base import ConsoleScreen

CHECKS = (  # (widget id, its key, what the operator confirms); each fits an 80-column line
    ("check-clear", "1", "Workspace clear: nobody in reach, the table bare but for the garment"),
    ("check-grasp", "2", "Grasp set: jaws closed on the garment at the grasp point shown"),
    ("check-speed", "3", "Speed limits: I have read the limits below and they suit this cell"),
)

GRASP_KEY = next(key for cid, key, _ in CHECKS if cid == "check-grasp")


class SafetyScreen(ConsoleScreen):
    grasp_known = False  # the gripper's reading has come (or nothing senses the grasp)
    BINDINGS: ClassVar[list[BindingType]] = [
        *(Binding(key, f"toggle_check('{cid}')", text.split(":")[0], id=f"safety.{cid}")
          for cid, key, text in CHECKS),
        Binding("escape", "back", "Back", id="safety.back"),
        Binding("ctrl+g", "start", "Start learning", id="safety.start"),
    ]

    def compose(self) -> ComposeResult:
        controller = self.controller
        yield TitleBar("New session · 4/4 Safety check")
        yield Static(controller.setup_summary(), classes="hint", id="safety-summary")
        with Vertical(id="safety-list"):
            for cid, key, text in CHECKS:
                yield Checkbox(f"[b]{key}[/b] {text}", id=cid, compact=True)
        yield Static(controller.safety_limits_text(), id="safety-limits")
        yield Label("", id="safety-error", classes="form-error")
        with Horizontal(classes="buttons"):
            yield Button("Start learning", id="start", variant="warning", disabled=True, compact=True)
            yield Button("Back", id="back", compact=True)
        yield Footer()

    def on_mount(self) -> None:
        self._gripper = self.controller.gripper()
        self.grasp_known = not grasp.senses(self._gripper)  # --gripper none: the operator confirms by hand
        if self.grasp_known:
            return
        box = self.query_one("#check-grasp", Checkbox)
        box.disabled = True  # the gripper's reading, not the operator, ticks it; nothing is ticked before
        box.label = f"[b]{GRASP_KEY}[/b] Grasp set: reading {self._gripper.name}…"
        self.watch(self.app, "gripper_reading", self._grasp_read, init=False)
        self.post_message(GripperCommand("state"))  # read in the App's gripper worker, not on this thread

    def _grasp_read(self, reading: grasp.GraspReading | None) -> None:
        if reading is None or not self.is_attached:  # a reading that came after the screen closed
            return
        box = self.query_one("#check-grasp", Checkbox)
        box.value = reading.held is True
        box.label = f"[b]{GRASP_KEY}[/b] " + (
            f"Grasp set: {self._gripper.name} reports the garment held ({reading.text})" if box.value
            else f"Grasp NOT set: {self._gripper.name}: {reading.text}. Go back (Esc) to the Grasp step")
        self.grasp_known = True

    @property
    def all_confirmed(self) -> bool:
        return all(self.query_one(f"#{cid}", Checkbox).value for cid, _, _ in CHECKS)

    def action_toggle_check(self, cid: str) -> None:
        box = self.query_one(f"#{cid}", Checkbox)
        if not box.disabled:  # the gripper's reading, not the operator, sets a disabled box
            box.toggle()

    @on(Checkbox.Changed)
    def _changed(self) -> None:
        self.query_one("#start", Button).disabled = not self.all_confirmed

    @on(Button.Pressed, "#start")
    def action_start(self) -> None:
        if not self.all_confirmed:
            missing = [text.split(":")[0] for cid, _, text in CHECKS
                       if not self.query_one(f"#{cid}", Checkbox).value]
            self.query_one("#safety-error", Label).update(f"not confirmed: {', '.join(missing)}")
            return
        self.post_message(StartSession())

    @on(Button.Pressed, "#back")
    def action_back(self) -> None:
        self.app.pop_screen()
