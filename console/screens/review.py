"""Review: the session's summary, its Table 1 row (evaluation runs of the MAB-best and final actions,
which Evaluate starts), its final posteriors (grid or table, g) and coverage history -- all of it at
80x24 --, the best action in full and every setting it ran with (d), every trial's frame with its mask
laid over it (f shows them; [ and ] page, or move in the list of trials), and export to CSV/JSON."""

from __future__ import annotations

import logging
from typing import ClassVar

from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical, VerticalScroll
from textual.message import Message
from textual.widgets import Button, ContentSwitcher, DataTable, Footer, Input, Label, Static

from console.components.arms_view import ArmsView
from console.components.halfblock import HalfBlockImage
from console.components.plots import CoveragePlot
from console.components.title import TitleBar
from console.messages import EvaluateSession, PictureReady
from console.screens.base import PictureScreen, show_text
from console.viewmodel import Dashboard
from core.protocols import TrialRecord


class ReviewScreen(PictureScreen):
    class Exported(Message):
        """The export worker's outcome, in words."""

        def __init__(self, text: str) -> None:
            super().__init__()
            self.text = text

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("x", "export('csv')", "Export CSV", id="review.export_csv"),
        Binding("j", "export('json')", "Export JSON", id="review.export_json"),
        Binding("f", "toggle_frames", "Frames", id="review.frames"),
        Binding("d", "toggle_details", "Details", id="review.details"),
        Binding("left_square_bracket", "page(-1)", "Prev trial", key_display="[", id="review.previous"),
        Binding("right_square_bracket", "page(1)", "Next trial", key_display="]", id="review.next"),
        Binding("g", "toggle_arms", "Grid/table", id="review.arms"),
        Binding("escape", "app.switch_mode('sessions')", "Sessions", id="review.sessions"),
    ]

    def compose(self) -> ComposeResult:
        yield TitleBar("Review", id="review-title")
        # Three views, so each fits 80x24: the overview (how it went, the Table 1 row, every arm, the
        # coverage history), the details (d: the best action in full and every setting), the frames (f).
        with ContentSwitcher(initial="review-overview", id="review-views"):
            with Vertical(id="review-overview"):
                yield Static("", id="review-summary")
                yield Static("", id="review-table1")
                yield ArmsView(grid_id="review-grid", table_id="review-arms", id="review-arms-view")
                yield CoveragePlot(id="review-plot")
            with VerticalScroll(id="review-details"):
                yield Static("", id="review-settings")
            with Horizontal(id="review-trials"):
                yield DataTable(id="trials-table", cursor_type="row", zebra_stripes=True)
                with Vertical(id="trial-picture"):
                    yield Label("", id="trial-caption")
                    yield HalfBlockImage(id="trial-frame")
        yield Label("", id="export-status", classes="hint")
        with Horizontal(classes="buttons"):
            yield Button("Export CSV", id="export-csv", compact=True)
            yield Button("Export JSON", id="export-json", compact=True)
            yield Button("Evaluate (Table 1)", id="evaluate", compact=True)
            yield Input("20", id="evaluate-n", compact=True, tooltip="flings per action (the paper's 20)")
            yield Button("Sessions", id="to-sessions", compact=True)
        yield Footer()

    def on_mount(self) -> None:
        if self.lab.closing:
            return
        self._trials: list[TrialRecord] = []
        self._wanted: int | None = None  # the trial whose picture should be on screen
        self.query_one("#trials-table", DataTable).add_columns("#", "phase", "arm", "result", "marked")
        self.watch(self.app, "dashboard", self._show_dashboard)

    def _show_dashboard(self, d: Dashboard) -> None:
        self.query_one("#review-title", TitleBar).update(f"Review · {d.title}")
        show_text(self.query_one("#review-summary", Static), d.summary_text())
        show_text(self.query_one("#review-settings", Static), d.details_text())
        show_text(self.query_one("#review-table1", Static), d.table1_text())
        self.query_one("#review-arms-view", ArmsView).show(d)
        self.query_one("#review-plot", CoveragePlot).set_points(d.points)
        self._show_trials()

    # -- every trial's picture --------------------------------------------------------------------
    def _show_trials(self) -> None:
        trials = sorted(self.lab.records, key=lambda r: r.idx)
        if trials == self._trials:
            return
        self._trials = trials
        table = self.query_one("#trials-table", DataTable)
        row = table.cursor_row
        table.clear()
        for r in trials:
            result = (f"{r.coverage:.1%}" if r.coverage is not None
                      else (r.failure.value if r.failure else r.status.value))
            marked = "invalid" if r.invalid else ("corrected" if r.note else "")  # a note: a correction
            table.add_row(str(r.idx), r.phase.value, "" if r.arm is None else str(r.arm), result, marked,
                          key=str(r.idx))
        if trials:
            table.move_cursor(row=min(max(row, 0), len(trials) - 1))

    def _toggle_view(self, view: str) -> str:
        """Show ``view``, or the overview if it is showing; returns the view now shown."""
        views = self.query_one("#review-views", ContentSwitcher)
        views.current = "review-overview" if views.current == view else view
        return views.current

    def action_toggle_frames(self) -> None:
        if self._toggle_view("review-trials") == "review-trials":
            self.query_one("#trials-table", DataTable).focus()
            self._want_picture()

    def action_toggle_details(self) -> None:
        self._toggle_view("review-details")

    def action_page(self, step: int) -> None:
        views = self.query_one("#review-views", ContentSwitcher)
        if views.current != "review-trials":
            self.action_toggle_frames()
            return
        table = self.query_one("#trials-table", DataTable)
        if self._trials:
            table.move_cursor(row=min(max(table.cursor_row + step, 0), len(self._trials) - 1))

    def action_toggle_arms(self) -> None:
        if not self.query_one("#review-arms-view", ArmsView).toggle():
            self.notify("this grid is too wide for the terminal: the table shows every arm")

    @on(DataTable.RowHighlighted, "#trials-table")
    def _highlighted(self) -> None:
        self._want_picture()

    def _want_picture(self) -> None:
        table = self.query_one("#trials-table", DataTable)
        if not self._trials or self.controller.session is None:
            return
        record = self._trials[min(max(table.cursor_row, 0), len(self._trials) - 1)]
        if record.idx == self._wanted:
            return
        self._wanted = record.idx
        self.query_one("#trial-caption", Label).update(f"trial {record.idx}: reading its frame…")
        self.fetch_picture(record, self.query_one("#trial-frame", HalfBlockImage).box)

    @on(PictureReady)
    def _show_picture(self, message: PictureReady) -> None:
        if message.picture.idx != self._wanted:
            return  # paged on meanwhile: that trial's picture is on its way
        self.query_one("#trial-caption", Label).update(message.picture.caption)
        self.query_one("#trial-frame", HalfBlockImage).set_frame(message.picture.image, message.picture.drawn)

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
