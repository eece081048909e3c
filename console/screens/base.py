"""The base of every console screen: a typed way to the App (``self.lab``, ``self.controller``) for what
a screen reads; what it asks the App to do it posts as a command of ``console.messages``
(``self.post_message(TogglePause())``)."""

from __future__ import annotations

from typing import TYPE_CHECKING, cast

from textual.screen import Screen
from textual.widgets import Static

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



def show_text(widget: Static, text: str) -> None:
    """Update ``widget`` only when its text changes: every update lays the screen out again."""
    if widget.content != text:
        widget.update(text)
