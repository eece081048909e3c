"""The one-line title bar on every screen, with the stop key always on its right — the footer can run
out of width at 80 columns, the title bar cannot lose it."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.containers import Horizontal
from textual.widgets import Label

STOP_HINT = " ^X STOP "


class TitleBar(Horizontal):
    DEFAULT_CSS = """
    TitleBar { height: 1; background: $primary-darken-2; }
    TitleBar > .title-text { width: 1fr; padding: 0 1; text-style: bold; }
    TitleBar > .stop-hint { width: auto; background: $error; color: $text; text-style: bold; }
    """

    def __init__(self, title: str, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self._title = title

    def compose(self) -> ComposeResult:
        yield Label(self._title, classes="title-text")
        yield Label(STOP_HINT, classes="stop-hint")

    def update(self, title: str) -> None:
        if title == self._title:  # unchanged: no relayout (the screens set it on every dashboard)
            return
        self._title = title
        for label in self.query(".title-text").results(Label):
            label.update(title)

    @property
    def text(self) -> str:
        return self._title
