"""Grasp: after calibration (the garment lay flat), the operator takes it up at the grasp point with the
gripper: open, place the grasp point between the jaws, close, check.  The gripper's own reading decides
the check; with ``--gripper none`` the operator confirms the grasp on the Safety check."""

from __future__ import annotations

from typing import ClassVar

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, VerticalScroll
from textual.widgets import Button, Footer, Label, Static

from console.components.grasp import GRASP_BINDINGS, GraspActions, GripperPanel
from console.components.title import TitleBar
from console.guidance import GUIDANCE
from console.messages import ShowSetupStep
from console.screens.base import ConsoleScreen


class GraspScreen(GraspActions, ConsoleScreen):
    BINDINGS: ClassVar[list[BindingType]] = [
        *GRASP_BINDINGS,
        Binding("escape", "back", "Back", id="grasp.back"),
        Binding("ctrl+n", "next", "Next: safety", id="grasp.next"),
    ]

    def compose(self) -> ComposeResult:
        controller = self.controller
        garment = controller.garment
        yield TitleBar("New session · 3/4 Grasp")
        with VerticalScroll(id="grasp-form"):
            yield Static(f"{garment.name} ({garment.category}) · grasp point: "
                         f"{garment.grasp_point.replace('_', ' ')}", classes="hint")
            yield Static(GUIDANCE.get(garment.category, ""), id="grasp-category-guidance")
            yield GripperPanel(controller.gripper(), garment.grasp_point)
        yield Label("", id="grasp-error", classes="form-error")
        with Horizontal(classes="buttons"):
            yield Button("Next: safety", id="next", variant="primary", compact=True)
            yield Button("Back", id="back", compact=True)
        yield Footer()

    @on(Button.Pressed, "#next")
    def action_next(self) -> None:
        panel = self.query_one(GripperPanel)
        if not panel.grasp_ok:
            reading = panel.reading
            self.query_one("#grasp-error", Label).update(
                "the gripper does not report the garment held" + (f" ({reading.text})" if reading else "")
                + ": open, place the grasp point between the jaws, close")
            return
        self.query_one("#grasp-error", Label).update("")
        self.post_message(ShowSetupStep("safety"))

    @on(Button.Pressed, "#back")
    def action_back(self) -> None:
        self.app.pop_screen()
