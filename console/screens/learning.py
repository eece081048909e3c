"""Learning: phase, trial n of the cap, last coverage, the coverage history, every arm's posterior mean
and std (best marked) and EI against the stop threshold, CEM progress; pause, abort, mark the last trial
invalid, correct a coverage with a note."""

from __future__ import annotations

from typing import ClassVar

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal
from textual.screen import Screen
from textual.widgets import Button, Footer, ProgressBar, RichLog, Static

from console.components.arm_table import ArmTable
from console.components.modals import ConfirmModal, CorrectCoverageModal, Correction, ReasonModal
from console.components.plots import CoveragePlot
from console.components.title import TitleBar
from console.viewmodel import Dashboard


class LearningScreen(Screen):
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("p", "toggle_pause", "Pause/resume", id="learning.pause"),
        Binding("a", "abort", "Abort", id="learning.abort"),
        Binding("i", "mark_invalid", "Last invalid", id="learning.invalid"),
        Binding("c", "correct", "Correct coverage", id="learning.correct"),
        Binding("e", "show_execution", "Execution", id="learning.execution"),
        Binding("escape", "sessions", "Sessions", id="learning.sessions"),
    ]

    def compose(self) -> ComposeResult:
        yield TitleBar("Learning", id="learning-title")
        yield Static("", id="learning-status")
        yield ProgressBar(id="cem-progress", show_eta=False, total=1)
        yield ArmTable(id="arm-table")
        yield CoveragePlot(id="coverage-plot")
        yield RichLog(id="event-log", max_lines=200, wrap=False, markup=True)
        with Horizontal(classes="buttons"):
            yield Button("Pause", id="pause", compact=True)
            yield Button("Mark last invalid", id="invalid", compact=True)
            yield Button("Correct coverage", id="correct", compact=True)
            yield Button("Abort", id="abort", variant="error", compact=True)
        yield Footer()

    def on_mount(self) -> None:
        self.update_dashboard(self.app.dashboard)
        for line in self.app.event_lines:
            self.query_one("#event-log", RichLog).write(line)

    # -- updates from the App (its thread) ----------------------------------------------------------
    def update_dashboard(self, d: Dashboard) -> None:
        self.query_one("#learning-title", TitleBar).update(f"Learning · {d.title}")
        self.query_one("#learning-status", Static).update(d.status_text())
        bar = self.query_one("#cem-progress", ProgressBar)
        bar.update(total=max(1, d.cem_total), progress=d.cem_done)
        bar.display = d.cem_total > 0
        self.query_one("#arm-table", ArmTable).set_arms(d.arms, d.best_arm, d.ei_threshold)
        self.query_one("#coverage-plot", CoveragePlot).set_points(d.points)
        self.query_one("#pause", Button).label = "Pause" if d.state in ("running", "stopping") else "Resume"

    def clear_log(self) -> None:
        for log in self.query("#event-log").results(RichLog):  # none before the screen is composed
            log.clear()

    def log_line(self, line: str) -> None:
        for log in self.query("#event-log").results(RichLog):
            log.write(line)

    # -- operator actions -----------------------------------------------------------------------
    @on(Button.Pressed, "#pause")
    def action_toggle_pause(self) -> None:
        self.app.toggle_pause()

    @on(Button.Pressed, "#abort")
    def action_abort(self) -> None:
        def answered(yes: bool | None) -> None:
            if yes:
                self.app.abort_session()

        self.app.push_screen(ConfirmModal(
            "Abort the session?", "The arm stops and the session is closed as aborted: every committed trial "
            "is kept for review and export, but it cannot be continued. To stop and continue later, use "
            "Pause (p) or the STOP key (^X).", yes="Abort", no="Keep going"), answered)

    @on(Button.Pressed, "#invalid")
    def action_mark_invalid(self) -> None:
        def answered(reason: str | None) -> None:
            if reason:
                self.app.mark_last_invalid(reason)

        self.app.push_screen(ReasonModal("Mark the last trial invalid",
                                         "It stays in the log but the learner forgets it. Why?"), answered)

    @on(Button.Pressed, "#correct")
    def action_correct(self) -> None:
        def answered(c: Correction | None) -> None:
            if c is not None:
                self.app.correct_last(c.coverage, c.note)

        self.app.push_screen(CorrectCoverageModal(self.app.dashboard.last_coverage), answered)

    def action_show_execution(self) -> None:
        self.app.show_execution()

    def action_sessions(self) -> None:
        self.app.show_sessions()
