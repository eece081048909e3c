"""Text plots for a terminal: a coverage-history bar chart and an EI-against-threshold bar.

No plotting library: one column per trial, eighth-block characters for sub-cell resolution, so the plot
reads the same in tmux over SSH as locally and renders deterministically for snapshot tests.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from rich.segment import Segment
from rich.style import Style
from rich.text import Text
from textual.strip import Strip
from textual.widget import Widget

from console.components.strips import fit

_EIGHTHS = " ▁▂▃▄▅▆▇█"
PHASE_STYLE = {"mab": "cyan", "cem": "magenta", "baseline": "cyan", "execution": "green", "done": "green"}


@dataclass(frozen=True)
class PlotPoint:
    """One trial in the history: coverage (None for a failed trial), its phase, and whether it counts."""

    coverage: float | None
    phase: str
    counts: bool = True


def bar_text(value: float, scale: float, width: int, style: str = "green") -> Text:
    """A horizontal bar of ``value / scale`` over ``width`` cells (eighth-cell resolution)."""
    frac = 0.0 if scale <= 0 else max(0.0, min(1.0, value / scale))
    eighths = round(frac * width * 8)
    full, part = divmod(eighths, 8)
    bar = "█" * full + ("▏▎▍▌▋▊▉"[part - 1] if part else "")
    return Text(bar.ljust(width), style=style)


def history_lines(points: Sequence[PlotPoint], width: int, height: int, y_max: float = 1.0) -> list[Text]:
    """Render the last ``width - 5`` trials as vertical bars; a 4-char y axis on the left."""
    cols = max(1, width - 5)
    shown = list(points)[-cols:]
    lines: list[Text] = []
    for row in range(height):  # row 0 is the top
        level_hi = y_max * (height - row) / height
        level_lo = y_max * (height - row - 1) / height
        label = f"{level_hi * 100:3.0f}%" if row in (0, height // 2) else "    "
        line = Text(label + "│", style="dim")
        run, run_style = [], ""
        for p in shown:
            if p.coverage is None or not p.counts:
                ch, style = ("×" if row == height - 1 else " "), "red"
            else:
                c = min(p.coverage, y_max)
                if c >= level_hi:
                    ch = "█"
                elif c <= level_lo:
                    ch = " "
                else:
                    ch = _EIGHTHS[round((c - level_lo) / (level_hi - level_lo) * 8)]
                style = PHASE_STYLE.get(p.phase, "white")
            if style != run_style and run:  # one span per run of a colour, not per trial
                line.append("".join(run), style=run_style)
                run = []
            run.append(ch)
            run_style = style
        if run:
            line.append("".join(run), style=run_style)
        lines.append(line)
    axis = Text("  0%└" + "─" * len(shown), style="dim")
    lines.append(axis)
    return lines


class CoveragePlot(Widget):
    """Coverage of every trial so far (failed or invalid trials drawn as a red ×).  Drawn with the line
    API from strips kept until the points or the size change: the plot changes once per trial, but
    the screen around it is redrawn more often."""

    DEFAULT_CSS = """
    CoveragePlot { height: 8; }
    """

    def __init__(self, *, id: str | None = None, classes: str | None = None):
        super().__init__(id=id, classes=classes)
        self._points: tuple[PlotPoint, ...] = ()
        self._strips: list[Strip] = []
        self._strips_key: tuple = ()
        self._base: Style | None = None  # the widget's style, looked up once (it walks the CSS: 40 us)

    @property
    def points(self) -> list[PlotPoint]:
        return list(self._points)

    def set_points(self, points: Sequence[PlotPoint]) -> None:
        points = tuple(points)
        if points != self._points:
            self._points = points
            self.refresh()

    def notify_style_update(self) -> None:
        super().notify_style_update()
        self._strips_key, self._base = (), None

    def render_line(self, y: int) -> Strip:
        width, height = self.size
        if self._base is None:
            self._base = self.rich_style
        base = self._base
        key = (self._points, width, height, base)
        if key != self._strips_key:
            if self._points:
                lines = history_lines(self._points, width, max(2, height - 1))
            else:
                lines = [Text("no trials yet", style="dim")]
            console = self.app.console
            self._strips = [Strip(Segment.apply_style(line.render(console, end=""), base)) for line in lines]
            self._strips_key = key
        if y >= len(self._strips):
            return Strip.blank(width, base)
        return fit(self._strips[y], 0, width, base)
