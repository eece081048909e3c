"""Execution: the best action found, the chosen execution-time stop rule and its threshold, and the
coverage of each repeated fling of that action."""

from __future__ import annotations

from typing import ClassVar

from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.widgets import DataTable, Footer, Static

from console.components.plots import CoveragePlot, PlotPoint
from console.components.title import TitleBar
from console.screens.base import ConsoleScreen, show_text
from console.viewmodel import Dashboard


class ExecutionScreen(ConsoleScreen):
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("l", "app.switch_mode('learning')", "Learning", id="execution.learning"),
        Binding("r", "app.switch_mode('review')", "Review", id="execution.review"),
        Binding("escape", "app.switch_mode('sessions')", "Sessions", id="execution.sessions"),
    ]

    def compose(self) -> ComposeResult:
        yield TitleBar("Execution", id="execution-title")
        yield Static("", id="execution-status")
        yield DataTable(id="best-action", show_cursor=False)
        yield DataTable(id="execution-table", show_cursor=False, zebra_stripes=True)
        yield CoveragePlot(id="execution-plot")
        yield Footer()

    def on_mount(self) -> None:
        if self.lab.closing:
            return
        self.query_one("#best-action", DataTable).add_columns("parameter", "value", "unit")
        self.query_one("#execution-table", DataTable).add_columns("fling", "coverage", "best so far", "note")
        self._shown: tuple = ()
        self.watch(self.app, "dashboard", self._show_dashboard)

    def _show_dashboard(self, d: Dashboard) -> None:
        self.query_one("#execution-title", TitleBar).update(f"Execution · {d.title}")
        show_text(self.query_one("#execution-status", Static), d.execution_text())
        key = (tuple(d.best_action), tuple(d.execution_coverages))
        if key == self._shown:
            return
        self._shown = key
        best = self.query_one("#best-action", DataTable)
        best.clear()
        for name, value, unit in d.best_action:
            best.add_row(name, f"{value:.4g}", unit)
        table = self.query_one("#execution-table", DataTable)
        table.clear()
        running_best = None
        for i, cov in enumerate(d.execution_coverages, start=1):
            note = ""
            if cov is None:
                note = "failed"
            elif running_best is None or cov > running_best:
                running_best, note = cov, "new best"
            table.add_row(str(i), "—" if cov is None else f"{cov * 100:.1f}%",
                          "—" if running_best is None else f"{running_best * 100:.1f}%", note)
        self.query_one("#execution-plot", CoveragePlot).set_points(
            [PlotPoint(c, "execution") for c in d.execution_coverages])
