"""Learning: phase, trial n of the cap, last coverage, the coverage history, every arm's posterior mean
and std (best marked) and EI against the stop threshold — as the bandit's 4x4 grid, which fits 80x24,
or as a table (g switches) — CEM progress, and the last trial's frame with its mask laid over it, so a
wrong measurement is seen at once; pause, abort, mark the last trial invalid, correct a coverage with a
note."""

from __future__ import annotations

import time
from typing import ClassVar

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.widgets import Button, Footer, Label, ProgressBar, Static

from console.components.arms_view import ArmsView
from console.components.event_log import EventLogView
from console.components.halfblock import HalfBlockImage
from console.components.modals import ConfirmModal, CorrectCoverageModal, Correction, ReasonModal
from console.components.plots import CoveragePlot
from console.components.title import TitleBar
from console.messages import AbortSession, CorrectLastCoverage, MarkLastInvalid, PictureReady, TogglePause
from console.screens.base import PictureScreen, show_text
from console.viewmodel import EVENT_LOG_LINES, Dashboard, EventLog, SessionState
from core.protocols import TrialStatus

PICTURE_PERIOD_S = 1.0  # the last trial's picture is read at most this often (a PNG decode per trial)


class LearningScreen(PictureScreen):
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("p", "toggle_pause", "Pause/resume", id="learning.pause"),
        Binding("a", "abort", "Abort", id="learning.abort"),
        Binding("i", "mark_invalid", "Last invalid", id="learning.invalid"),
        Binding("c", "correct", "Correct coverage", id="learning.correct"),
        Binding("g", "toggle_arms", "Grid/table", id="learning.arms"),
        Binding("e", "app.switch_mode('execution')", "Execution", id="learning.execution"),
        Binding("escape", "app.switch_mode('sessions')", "Sessions", id="learning.sessions"),
    ]

    def compose(self) -> ComposeResult:
        yield TitleBar("Learning", id="learning-title")
        yield Static("", id="learning-status")
        yield ProgressBar(id="cem-progress", show_eta=False, total=1)
        yield ArmsView(grid_id="arm-grid", table_id="arm-table", id="arms")
        with Horizontal(id="learning-bottom"):
            with Vertical(id="last-trial"):
                yield Label("no trial yet", id="last-caption")
                yield HalfBlockImage(id="last-frame")
            with Vertical(id="learning-history"):
                yield CoveragePlot(id="coverage-plot")
                yield EventLogView(id="event-log", max_lines=EVENT_LOG_LINES)
        with Horizontal(classes="buttons"):
            yield Button("Pause", id="pause", compact=True)
            yield Button("Mark last invalid", id="invalid", compact=True)
            yield Button("Correct coverage", id="correct", compact=True)
            yield Button("Abort", id="abort", variant="error", compact=True)
        yield Footer()

    def on_mount(self) -> None:
        if self.lab.closing:
            return
        self._log_epoch, self._log_written = -1, 0
        self._picture_key: tuple | None = None  # the trial (and its amendments) shown or being read
        self._picture_busy, self._picture_at = False, 0.0
        self.watch(self.app, "dashboard", self._show_dashboard)
        self.watch(self.app, "events", self._show_events)
        self.set_interval(PICTURE_PERIOD_S / 4, self._picture_tick)

    # -- what the App publishes -------------------------------------------------------------------
    def _show_dashboard(self, d: Dashboard) -> None:
        self.query_one("#learning-title", TitleBar).update(f"Learning · {d.title}")
        show_text(self.query_one("#learning-status", Static), d.status_text())
        bar = self.query_one("#cem-progress", ProgressBar)
        bar.update(total=max(1, d.cem_total), progress=d.cem_done)
        bar.display = d.cem_total > 0
        self.query_one("#arms", ArmsView).show(d)
        self.query_one("#coverage-plot", CoveragePlot).set_points(d.points)
        running = d.state in (SessionState.RUNNING, SessionState.STOPPING)
        self.query_one("#pause", Button).label = "Pause" if running else "Resume"

    def _show_events(self, events: EventLog) -> None:
        log = self.query_one("#event-log", EventLogView)
        if events.epoch != self._log_epoch:  # another session: its own log
            log.clear()
            self._log_epoch, self._log_written = events.epoch, 0
        for line in events.since(self._log_written):
            log.write(line)
        self._log_written = events.total

    # -- the last trial's picture, at most once per PICTURE_PERIOD_S ------------------------------
    def _picture_tick(self) -> None:
        finished = [r for r in self.lab.records if r.status in (TrialStatus.DONE, TrialStatus.FAILED)]
        if not finished or self._picture_busy or self.controller.session is None:
            return
        last = finished[-1]
        key = (self.controller.session.id, last.idx, last.coverage, last.invalid, last.note)
        if key == self._picture_key or time.monotonic() - self._picture_at < PICTURE_PERIOD_S:
            return
        self._picture_key, self._picture_busy, self._picture_at = key, True, time.monotonic()
        self.fetch_picture(last, self.query_one("#last-frame", HalfBlockImage).box)

    @on(PictureReady)
    def _show_picture(self, message: PictureReady) -> None:
        self._picture_busy = False
        show_text(self.query_one("#last-caption", Label), message.picture.caption)
        self.query_one("#last-frame", HalfBlockImage).set_frame(message.picture.image, message.picture.drawn)

    # -- operator actions -----------------------------------------------------------------------
    def action_toggle_arms(self) -> None:
        if not self.query_one("#arms", ArmsView).toggle():
            self.notify("this grid is too wide for the terminal: the table shows every arm")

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
