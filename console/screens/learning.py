"""Learning: phase, trial n of the cap, last coverage, the coverage history, every arm's posterior mean
and std (best marked) and EI against the stop threshold, CEM progress; pause, abort, mark the last trial
invalid, correct a coverage with a note."""

from __future__ import annotations

from typing import ClassVar

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal
from textual.widgets import Button, Footer, ProgressBar, RichLog, Static

from console.components.arm_table import ArmTable
from console.components.modals import ConfirmModal, CorrectCoverageModal, Correction, ReasonModal
from console.components.plots import CoveragePlot
from console.components.title import TitleBar
from console.messages import AbortSession, CorrectLastCoverage, MarkLastInvalid, TogglePause
from console.screens.base import ConsoleScreen
from console.viewmodel import Dashboard, EventLog, SessionState


class LearningScreen(ConsoleScreen):
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("p", "toggle_pause", "Pause/resume", id="learning.pause"),
        Binding("a", "abort", "Abort", id="learning.abort"),
        Binding("i", "mark_invalid", "Last invalid", id="learning.invalid"),
        Binding("c", "correct", "Correct coverage", id="learning.correct"),
        Binding("e", "app.switch_mode('execution')", "Execution", id="learning.execution"),
        Binding("escape", "app.switch_mode('sessions')", "Sessions", id="learning.sessions"),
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
        self._log_epoch, self._log_written = -1, 0
        self.watch(self.app, "dashboard", self._show_dashboard)
        self.watch(self.app, "events", self._show_events)

    # -- what the App publishes -------------------------------------------------------------------
    def _show_dashboard(self, d: Dashboard) -> None:
        self.query_one("#learning-title", TitleBar).update(f"Learning · {d.title}")
        self.query_one("#learning-status", Static).update(d.status_text())
        bar = self.query_one("#cem-progress", ProgressBar)
        bar.update(total=max(1, d.cem_total), progress=d.cem_done)
        bar.display = d.cem_total > 0
        self.query_one("#arm-table", ArmTable).set_arms(d.arms, d.best_arm, d.ei_threshold)
        self.query_one("#coverage-plot", CoveragePlot).set_points(d.points)
        running = d.state in (SessionState.RUNNING, SessionState.STOPPING)
        self.query_one("#pause", Button).label = "Pause" if running else "Resume"

    def _show_events(self, events: EventLog) -> None:
        log = self.query_one("#event-log", RichLog)
        if events.epoch != self._log_epoch:  # another session: its own log
            log.clear()
            self._log_epoch, self._log_written = events.epoch, 0
        for line in events.since(self._log_written):
            log.write(line)
        self._log_written = events.total

    # -- operator actions -----------------------------------------------------------------------
    @on(Button.Pressed, "#pause")
    def action_toggle_pause(self) -> None:
        self.post_message(TogglePause())

    @on(Button.Pressed, "#abort")
    def action_abort(self) -> None:
        def answered(yes: bool | None) -> None:
            if yes:
                self.post_message(AbortSession())

        self.app.push_screen(ConfirmModal(
            "Abort the session?", "The arm stops and the session is closed as aborted: every committed trial "
            "is kept for review and export, but it cannot be continued. To stop and continue later, use "
            "Pause (p) or the STOP key (^X).", yes="Abort", no="Keep going"), answered)

    @on(Button.Pressed, "#invalid")
    def action_mark_invalid(self) -> None:
        def answered(reason: str | None) -> None:
            if reason:
                self.post_message(MarkLastInvalid(reason))

        self.app.push_screen(ReasonModal("Mark the last trial invalid",
                                         "It stays in the log but the learner forgets it. Why?"), answered)

    @on(Button.Pressed, "#correct")
    def action_correct(self) -> None:
        def answered(c: Correction | None) -> None:
            if c is not None:
                self.post_message(CorrectLastCoverage(c.coverage, c.note))

        self.app.push_screen(CorrectCoverageModal(self.lab.dashboard.last_coverage), answered)
