"""The session's event lines in a fixed box, newest at the bottom, drawn with the line API.

A RichLog grows its virtual size with every line it is given, and each growth lays the whole screen out
again: 10-30 ms of the event loop on the Learning screen, once or twice per trial, in the way of the
operator's keys.  Here a new line repaints this box and nothing else.  The box shows the newest lines;
focused, the arrow keys, PageUp/PageDown, Home/End (or the wheel) page back through the older ones, and
while it is paged back the view stays where the operator put it as new lines arrive.
"""

from __future__ import annotations

from collections import deque
from typing import ClassVar

from rich.segment import Segment
from rich.style import Style
from rich.text import Text
from textual import events
from textual.binding import Binding, BindingType
from textual.strip import Strip
from textual.widget import Widget

from console.components.strips import fit


class EventLogView(Widget, can_focus=True):
    DEFAULT_CSS = """
    EventLogView {
        height: 4; background: $surface; color: $foreground;
        &:focus { background-tint: $foreground 5%; }
        & > .event-log--newer { color: $text-muted; text-style: italic; }
    }
    """
    COMPONENT_CLASSES: ClassVar[set[str]] = {"event-log--newer"}
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("up", "back(1)", "Older", show=False, id="event-log.older"),
        Binding("down", "back(-1)", "Newer", show=False, id="event-log.newer"),
        Binding("pageup", "page(1)", "Page older", show=False, id="event-log.page-older"),
        Binding("pagedown", "page(-1)", "Page newer", show=False, id="event-log.page-newer"),
        Binding("home", "back(1_000_000)", "Oldest", show=False, id="event-log.oldest"),
        Binding("end", "back(-1_000_000)", "Newest", show=False, id="event-log.newest"),
    ]

    def __init__(self, *, max_lines: int = 200, id: str | None = None, classes: str | None = None) -> None:
        super().__init__(id=id, classes=classes)
        self._lines: deque[list[Segment]] = deque(maxlen=max_lines)  # rendered once, without the box's style
        self._back = 0  # how many of the newest lines are below the view (0: it shows the newest)
        self._styles: dict[bool, tuple[Style, Style]] = {}  # by focus: the box's style and the note's

    @property
    def lines(self) -> list[str]:
        """The plain text of every line kept, oldest first."""
        return ["".join(seg.text for seg in line) for line in self._lines]

    def write(self, markup: str) -> None:
        """Add one line (console markup; cropped at the box's width, never wrapped)."""
        self._lines.append(list(Text.from_markup(markup).render(self.app.console, end="")))
        if self._back:  # paged back: the operator's lines stay in view
            self._back = min(self._back + 1, self._max_back())
        self.refresh()

    def clear(self) -> None:
        self._lines.clear()
        self._back = 0
        self.refresh()

    def _max_back(self) -> int:
        return max(0, len(self._lines) - self.size.height)

    def action_back(self, lines: int) -> None:
        back = max(0, min(self._back + lines, self._max_back()))
        if back != self._back:
            self._back = back
            self.refresh()

    def action_page(self, pages: int) -> None:
        self.action_back(pages * max(1, self.size.height - 1))

    def _on_mouse_scroll_up(self, event: events.MouseScrollUp) -> None:
        event.stop()
        self.action_back(1)

    def _on_mouse_scroll_down(self, event: events.MouseScrollDown) -> None:
        event.stop()
        self.action_back(-1)

    def notify_style_update(self) -> None:
        super().notify_style_update()
        self._styles.clear()

    def render_line(self, y: int) -> Strip:
        width, height = self.size
        # the styles are looked up once per focus, not per line (each walks the CSS: 40 us)
        styles = self._styles.get(self.has_focus)
        if styles is None:
            styles = self._styles[self.has_focus] = (self.rich_style,
                                                     self.get_component_rich_style("event-log--newer"))
        base, note = styles
        if self._back and y == height - 1:  # where the newest line would be: say what is below
            text = f" ↓ {self._back} newer line{'s' * (self._back != 1)} (End)"
            return fit(Strip([Segment(text, base + note)]), 0, width, base)
        top = max(0, len(self._lines) - height - self._back)
        i = top + y
        if i >= len(self._lines) - self._back:
            return Strip.blank(width, base)
        return fit(Strip(Segment.apply_style(self._lines[i], base)), 0, width, base)
