"""The gripper panel (state, the four grasp steps, open/close/place keys) and the re-grasp modal that
the console opens when the executor refused a cycle for want of a grasp, or the garment left the jaws
during one.  The panel serves the Grasp screen of the setup too (``console.screens.grasp``)."""

from __future__ import annotations

from typing import Any, ClassVar

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.message import Message
from textual.reactive import reactive
from textual.screen import ModalScreen
from textual.widgets import Button, Label, Static

from console import grasp
from console.grasp import GraspReading
from console.messages import GripperCommand

GRIPPER_GROUP = "gripper"
POLL_S = 1.0  # the panel reads the gripper this often while it is shown and nothing moves

GRASP_BINDINGS: list[BindingType] = [
    Binding("o", "grasp('open')", "Open jaws", id="grasp.open"),
    Binding("c", "grasp('close')", "Close jaws", id="grasp.close"),
    Binding("l", "grasp('place')", "Place (twin)", id="grasp.place"),
    Binding("r", "grasp('state')", "Read gripper", id="grasp.read"),
    Binding("a", "grasp('activate')", "Activate", id="grasp.activate"),
]


class GripperPanel(Vertical):
    """What the gripper reports and what the operator does next.  ``run(action)`` posts a
    :class:`~console.messages.GripperCommand` to the App, which moves the gripper in its worker and sets
    ``gripper_reading``; the panel shows each reading and posts :class:`GripperPanel.Read`."""

    DEFAULT_CSS = """
    GripperPanel { height: auto; border: round $primary; padding: 0 1; }
    GripperPanel > #gripper-state { text-style: bold; }
    GripperPanel > #grasp-guidance { color: $text-muted; }
    """

    class Read(Message):
        """A reading of the gripper arrived: the panel's screen may act on it."""

        def __init__(self, reading: GraspReading) -> None:
            super().__init__()
            self.reading = reading

    reading: reactive[GraspReading | None] = reactive(None, always_update=True)

    def __init__(self, gripper: Any, grasp_point: str, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.gripper = gripper
        self.grasp_point = grasp_point

    def compose(self) -> ComposeResult:
        yield Static(f"gripper: {self.gripper.name}", id="gripper-name")
        yield Static("reading…", id="gripper-state")
        yield Static("", id="grasp-steps")
        yield Static("", id="grasp-guidance")

    def on_mount(self) -> None:
        self.watch(self.app, "gripper_reading", self._app_read, init=False)
        self.run("state")
        self.set_interval(POLL_S, self._poll)

    def can(self, action: str) -> bool:
        if action in ("open", "close"):
            return grasp.senses(self.gripper)
        if action in ("place", "activate"):
            return hasattr(self.gripper, action)
        return True

    def run(self, action: str) -> None:
        if not self.can(action):
            return
        if action != "state":
            self.query_one("#gripper-state", Static).update(f"{action}…")
        self.post_message(GripperCommand(action))

    def _poll(self) -> None:
        if self.is_attached and self.screen.is_current:
            self.run("state")

    def _app_read(self, reading: GraspReading | None) -> None:
        if reading is None or not self.is_attached:
            return
        self.reading = reading
        self.post_message(self.Read(reading))

    def watch_reading(self, reading: GraspReading | None) -> None:
        if reading is None or not self.is_attached:  # a reading that came after the screen closed
            return
        step, guidance = grasp.next_step(reading, self.gripper, self.grasp_point)
        at = grasp.STEPS.index(step)
        marks = [f"{'✓' if i < at else '▶' if i == at else ' '} {i + 1} {name}"
                 for i, name in enumerate(grasp.STEPS)]
        if step == "check" and reading.held:
            marks[-1] = "✓ 4 check"
        self.query_one("#gripper-state", Static).update(reading.text)
        self.query_one("#grasp-steps", Static).update("   ".join(marks))
        self.query_one("#grasp-guidance", Static).update(guidance)

    @property
    def grasp_ok(self) -> bool:
        """Held as the gripper reports it, or nothing senses it (the operator confirms by hand)."""
        if not grasp.senses(self.gripper):
            return True
        return self.reading is not None and self.reading.held is True


class GraspActions:
    """The grasp keys of a screen that shows a :class:`GripperPanel`."""

    def action_grasp(self, action: str) -> None:
        self.query_one(GripperPanel).run(action)

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        if action == "grasp" and self.query(GripperPanel):
            return self.query_one(GripperPanel).can(str(parameters[0]))
        return True


class RegraspModal(GraspActions, ModalScreen[bool]):
    """After GRASP_LOST, GARMENT_DROPPED or GRIPPER_FAILED: says what happened, guides the re-grasp,
    and resumes (True) once the gripper holds the garment; Later (False) leaves the session paused."""

    BINDINGS: ClassVar[list[BindingType]] = [
        *GRASP_BINDINGS,
        Binding("ctrl+g", "resume", "Resume", id="regrasp.resume"),
        Binding("escape", "dismiss(False)", "Later", id="regrasp.later"),
    ]

    def __init__(self, failure: Any, message: str, gripper: Any, grasp_point: str) -> None:
        super().__init__()
        self._failure, self._message = failure, message
        self._gripper, self._grasp_point = gripper, grasp_point

    def compose(self) -> ComposeResult:
        title = grasp.REGRASP_TITLES.get(self._failure, "Grasp")
        outcome = ("The trial was recorded as failed: its coverage is not a result." if
                   self._failure is not None and self._failure.value == "garment_dropped"
                   else "No motion was sent.")
        with Vertical(classes="modal-box error", id="regrasp"):
            yield Label(title, classes="modal-title", id="regrasp-title")
            yield Static(f"{self._message}\n\n{outcome} The session is paused and the same action is "
                         "redone after the re-grasp; every committed trial is kept.",
                         classes="modal-body", id="regrasp-body")
            yield GripperPanel(self._gripper, self._grasp_point)
            with Horizontal(classes="modal-buttons"):
                yield Button("Resume", id="resume", variant="primary", disabled=True, compact=True)
                yield Button("Later", id="later", compact=True)

    @on(GripperPanel.Read)
    def _gripper_read(self) -> None:
        self.query_one("#resume", Button).disabled = not self.query_one(GripperPanel).grasp_ok

    @on(Button.Pressed, "#resume")
    def action_resume(self) -> None:
        if self.query_one(GripperPanel).grasp_ok:
            self.dismiss(True)

    @on(Button.Pressed, "#later")
    def _later(self) -> None:
        self.dismiss(False)
