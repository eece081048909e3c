"""Review: the session's summary and every setting it ran with, its Table 1 row (evaluation runs of
the MAB-best and final actions, which Evaluate starts), its coverage history and final posteriors, and
export to CSV/JSON."""

from __future__ import annotations

import logging
from typing import ClassVar

from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal
from textual.message import Message
from textual.widgets import Button, Footer, Input, Label, Static

from console.components.arm_table import ArmTable
from console.components.plots import CoveragePlot
from console.components.title import TitleBar
from console.messages import EvaluateSession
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
        yield Static("", id="review-settings")
        yield Static("", id="review-table1")
        yield ArmTable(id="review-arms")
        yield CoveragePlot(id="review-plot")
        yield Label("", id="export-status", classes="hint")
        with Horizontal(classes="buttons"):
            yield Button("Export CSV", id="export-csv", compact=True)
            yield Button("Export JSON", id="export-json", compact=True)
            yield Button("Evaluate (Table 1)", id="evaluate", compact=True)
            yield Input("20", id="evaluate-n", compact=True, tooltip="flings per action (the paper's 20)")
            yield Button("Sessions", id="to-sessions", compact=True)
        yield Footer()

    def on_mount(self) -> None:
        self.watch(self.app, "dashboard", self._show_dashboard)

    def _show_dashboard(self, d: Dashboard) -> None:
        self.query_one("#review-title", TitleBar).update(f"Review · {d.title}")
        self.query_one("#review-summary", Static).update(d.summary_text())
        self.query_one("#review-settings", Static).update(d.settings_text())
        self.query_one("#review-table1", Static).update(d.table1_text())
        self.query_one("#review-arms", ArmTable).set_arms(d.arms, d.best_arm, d.ei_threshold)
        self.query_one("#review-plot", CoveragePlot).set_points(d.points)

    @on(Button.Pressed, "#evaluate")
    def action_evaluate(self) -> None:
        raw = self.query_one("#evaluate-n", Input).value.strip()
        if not raw.isdigit() or int(raw) < 2:
            self.query_one("#export-status", Label).update(
                f"flings per action: {raw!r} is not a whole number >= 2 (a std needs two)")
            return
        self.post_message(EvaluateSession(int(raw)))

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
            logging.getLogger(__name__).exception("export of the session as %s failed", fmt)
            self.post_message(self.Exported(f"export failed: {exc}"))
            return
        logging.getLogger(__name__).info("exported the session to %s", path)
        self.post_message(self.Exported(f"wrote {path}"))

    @on(Exported)
    def _exported(self, message: Exported) -> None:
        self.query_one("#export-status", Label).update(message.text)

    @on(Button.Pressed, "#to-sessions")
    def _to_sessions(self) -> None:
        self.app.switch_mode("sessions")
