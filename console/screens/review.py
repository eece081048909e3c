"""Review: the session's summary, its coverage history and final posteriors, and export to CSV/JSON."""

from __future__ import annotations

from typing import ClassVar

from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal
from textual.message import Message
from textual.widgets import Button, Footer, Label, Static

from console.components.arm_table import ArmTable
from console.components.plots import CoveragePlot
from console.components.title import TitleBar
from console.screens.base import ConsoleScreen
from console.viewmodel import Dashboard


class ReviewScreen(ConsoleScreen):
    class Exported(Message):
        """The export worker's outcome, in words."""

        def __init__(self, text: str) -> None:
            super().__init__()
            self.text = text

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("x", "export('csv')", "Export CSV", id="review.export_csv"),
        Binding("j", "export('json')", "Export JSON", id="review.export_json"),
        Binding("escape", "app.switch_mode('sessions')", "Sessions", id="review.sessions"),
    ]

    def compose(self) -> ComposeResult:
        yield TitleBar("Review", id="review-title")
        yield Static("", id="review-summary")
        yield ArmTable(id="review-arms")
        yield CoveragePlot(id="review-plot")
        yield Label("", id="export-status", classes="hint")
        with Horizontal(classes="buttons"):
            yield Button("Export CSV", id="export-csv", compact=True)
            yield Button("Export JSON", id="export-json", compact=True)
            yield Button("Sessions", id="to-sessions", compact=True)
        yield Footer()

    def on_mount(self) -> None:
        self.watch(self.app, "dashboard", self._show_dashboard)

    def _show_dashboard(self, d: Dashboard) -> None:
        self.query_one("#review-title", TitleBar).update(f"Review · {d.title}")
        self.query_one("#review-summary", Static).update(d.summary_text())
        self.query_one("#review-arms", ArmTable).set_arms(d.arms, d.best_arm, d.ei_threshold)
        self.query_one("#review-plot", CoveragePlot).set_points(d.points)

    @on(Button.Pressed, "#export-csv")
    def _csv(self) -> None:
        self.action_export("csv")

    @on(Button.Pressed, "#export-json")
    def _json(self) -> None:
        self.action_export("json")

    def action_export(self, fmt: str) -> None:
        self.query_one("#export-status", Label).update(f"exporting {fmt}…")
        self._export(fmt)

    @work(thread=True, exclusive=True, group="export", exit_on_error=False)
    def _export(self, fmt: str) -> None:
        try:
            path = self.controller.export(fmt)
        except Exception as exc:
            self.post_message(self.Exported(f"export failed: {exc}"))
            return
        self.post_message(self.Exported(f"wrote {path}"))

    @on(Exported)
    def _exported(self, message: Exported) -> None:
        self.query_one("#export-status", Label).update(message.text)

    @on(Button.Pressed, "#to-sessions")
    def _to_sessions(self) -> None:
        self.app.switch_mode("sessions")
