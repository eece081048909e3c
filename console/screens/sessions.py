"""Sessions: start a new one, resume an interrupted one (status and progress shown), open a finished one."""

from __future__ import annotations

import logging
from typing import ClassVar

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal
from textual.widgets import Button, DataTable, Footer, Label, Static

from console.components.title import TitleBar
from console.controller import SessionSummary
from console.messages import OpenSessionById, ShowSetupStep
from console.screens.base import ConsoleScreen
from sessions.paths import display_path


class SessionsScreen(ConsoleScreen):
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("n", "new_session", "New", id="sessions.new"),
        Binding("enter,o", "open_selected", "Resume/Open", id="sessions.open"),
        Binding("f5", "refresh", "Refresh", id="sessions.refresh"),
    ]

    def __init__(self) -> None:
        super().__init__()
        self._sessions: list[SessionSummary] = []

    def compose(self) -> ComposeResult:
        yield TitleBar("FlingLab · Sessions")
        yield Static("", id="db-location")
        yield DataTable(id="sessions-table", cursor_type="row", zebra_stripes=True)
        yield Static("", id="session-details")
        yield Label("", id="sessions-error", classes="form-error")
        with Horizontal(classes="buttons"):
            yield Button("New session", id="new", variant="primary", compact=True)
            yield Button("Resume / open", id="open", compact=True)
        yield Footer()

    def on_mount(self) -> None:
        table = self.query_one("#sessions-table", DataTable)
        table.add_columns("id", "garment", "status", "progress", "phase", "updated")
        loc = self.controller.locations()
        self.query_one("#db-location", Static).update(
            f"database {display_path(loc['database'])}  ·  files {display_path(loc['files'])}  ·  "
            f"chosen by {loc['chosen_by']}  ·  backend {self.controller.backend_label}\n"
            f"log {display_path(self.controller.log_path)}")
        self.action_refresh()

    def on_screen_resume(self) -> None:
        self.action_refresh()

    @property
    def sessions(self) -> list[SessionSummary]:
        return list(self._sessions)

    def action_refresh(self) -> None:
        table = self.query_one("#sessions-table", DataTable)
        error = self.query_one("#sessions-error", Label)
        try:
            self._sessions = self.controller.list_sessions()
        except Exception as exc:  # a corrupt/newer/locked database: say which and why
            logging.getLogger(__name__).exception("cannot list the sessions")
            self._sessions = []
            error.update(str(exc))
            return
        error.update("")
        table.clear()
        for s in self._sessions:
            table.add_row(str(s.id), s.garment, s.status, s.progress, s.phase, s.updated, key=str(s.id))
        self._show_details()

    @on(DataTable.RowHighlighted, "#sessions-table")
    def _show_details(self) -> None:
        table = self.query_one("#sessions-table", DataTable)
        text = self._sessions[min(max(table.cursor_row, 0), len(self._sessions) - 1)].details if \
            self._sessions else ""
        self.query_one("#session-details", Static).update(text)

    @on(Button.Pressed, "#new")
    def action_new_session(self) -> None:
        self.post_message(ShowSetupStep("garment"))

    @on(Button.Pressed, "#open")
    def action_open_selected(self) -> None:
        table = self.query_one("#sessions-table", DataTable)
        if not self._sessions:
            self.query_one("#sessions-error", Label).update("no session yet: press n for a new one")
            return
        row = max(0, min(table.cursor_row, len(self._sessions) - 1))
        self.post_message(OpenSessionById(self._sessions[row].id))

    @on(DataTable.RowSelected, "#sessions-table")
    def _selected(self) -> None:
        self.action_open_selected()
