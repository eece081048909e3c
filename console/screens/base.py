"""The base of every console screen: a typed way to the App (``self.lab``, ``self.controller``) for what
a screen reads; what it asks the App to do it posts as a command of ``console.messages``
(``self.post_message(TogglePause())``)."""

from __future__ import annotations

from typing import TYPE_CHECKING, cast

from textual import work
from textual.screen import Screen
from textual.widgets import Static

from console.messages import PictureReady
from console.pictures import read_picture

if TYPE_CHECKING:
    from console.app import FlingLabApp
    from console.controller import Controller


class ConsoleScreen(Screen):
    @property
    def lab(self) -> FlingLabApp:
        return cast("FlingLabApp", self.app)

    @property
    def controller(self) -> Controller:
        return self.lab.controller


class PictureScreen(ConsoleScreen):
    """A screen that shows trials' stored frames (Learning: the last; Review: any): read and drawn for
    a ``HalfBlockImage`` of ``box`` cells in a thread worker, delivered as ``PictureReady``."""

    @work(thread=True, exclusive=True, group="pictures", exit_on_error=False)
    def fetch_picture(self, record, box: tuple[int, int]) -> None:
        self.post_message(PictureReady(read_picture(self.controller.session.log, record, box)))



def show_text(widget: Static, text: str) -> None:
    """Update ``widget`` only when its text changes, and lay the screen out again only when its size
    changes with the text: a layout pass costs the event loop 10-30 ms on the Learning screen, once per
    trial, in the way of the operator's keys.  A widget whose width is set (not ``auto``) keeps it, so
    only the wrapped height can change, and then only when its height is ``auto``."""
    if widget.content == text:
        return
    styles = widget.styles
    if not widget.is_mounted or (styles.has_rule("width") and styles.width.is_auto):
        widget.update(text)
        return
    height = widget.content_size.height
    widget.update(text, layout=False)
    if styles.has_rule("height") and styles.height.is_auto and widget.get_content_height(
            widget.container_size, widget.app.size, widget.content_size.width) != height:
        widget.refresh(layout=True)
