"""Moving the table polygon's corners with the keyboard: the widget has the focus and turns keys into
commands for its screen (``CornerEditor.Command``); it shows the selected corner and the keys."""

from __future__ import annotations

from typing import ClassVar

from textual.binding import Binding, BindingType
from textual.message import Message
from textual.widgets import Static


class CornerEditor(Static, can_focus=True):
    class Command(Message):
        """``action``: "select" (``dx`` = -1 or +1), "move" (``dx``, ``dy`` in arrow steps, ``fine``: 1 px
        steps), "add" or "remove"."""

        def __init__(self, action: str, dx: int = 0, dy: int = 0, fine: bool = False) -> None:
            super().__init__()
            self.action, self.dx, self.dy, self.fine = action, dx, dy, fine

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("left_square_bracket", "command('select', -1)", "Prev corner", key_display="[",
                id="corners.previous"),
        Binding("right_square_bracket", "command('select', 1)", "Next corner", key_display="]",
                id="corners.next"),
        Binding("left", "command('move', -1, 0)", "Left", show=False, id="corners.left"),
        Binding("right", "command('move', 1, 0)", "Right", show=False, id="corners.right"),
        Binding("up", "command('move', 0, -1)", "Up", show=False, id="corners.up"),
        Binding("down", "command('move', 0, 1)", "Down", show=False, id="corners.down"),
        Binding("shift+left", "command('move', -1, 0, True)", "Left 1 px", show=False,
                id="corners.fine_left"),
        Binding("shift+right", "command('move', 1, 0, True)", "Right 1 px", show=False,
                id="corners.fine_right"),
        Binding("shift+up", "command('move', 0, -1, True)", "Up 1 px", show=False, id="corners.fine_up"),
        Binding("shift+down", "command('move', 0, 1, True)", "Down 1 px", show=False, id="corners.fine_down"),
        Binding("plus,equals_sign", "command('add')", "Add corner", key_display="+", id="corners.add"),
        Binding("minus", "command('remove')", "Remove corner", key_display="-", id="corners.remove"),
    ]

    def action_command(self, action: str, dx: int = 0, dy: int = 0, fine: bool = False) -> None:
        self.post_message(self.Command(action, dx, dy, fine))
