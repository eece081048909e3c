"""The bandit's arms: posterior mean and std of each arm's coverage, the best marked, and each arm's
expected improvement drawn against the training stop threshold."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from rich.text import Text

from console.components.line_table import LineTable
from console.components.plots import bar_text


@dataclass(frozen=True)
class ArmRow:
    index: int
    label: str
    n: int
    mean: float
    std: float
    ei: float


class ArmTable(LineTable):
    """One row per arm; ★ marks the best posterior mean; the EI bar is full at twice the threshold, so
    the threshold sits at its middle (▏ marks it).  Redrawn after every trial without holding up the
    operator's keys (``console.components.line_table``)."""

    DEFAULT_CSS = """
    ArmTable { height: 1fr; }
    """
    BAR_CELLS = 12
    HEADER = (" ", "arm", "cell", "n", "mean", "std", "EI", "EI vs threshold")

    def __init__(self, *, id: str | None = None, classes: str | None = None):
        super().__init__(cursor="row", zebra=True, id=id, classes=classes)
        self._rows_shown: tuple[ArmRow, ...] = ()
        self._best: int | None = None

    def on_mount(self) -> None:
        self.set_table(self.HEADER, ())

    @property
    def rows_shown(self) -> tuple[ArmRow, ...]:
        return self._rows_shown

    def set_arms(self, rows: Sequence[ArmRow], best: int | None, threshold: float | None) -> None:
        """``threshold`` None (no EI stop): the bars are drawn against the paper's 1.5 % for scale."""
        threshold = PAPER_EI_THRESHOLD if threshold is None else threshold
        rows = tuple(rows)
        if rows == self._rows_shown and best == self._best:
            return
        self._rows_shown, self._best = rows, best
        self.set_table(self.HEADER, [
            (Text("★", style="bold yellow") if r.index == best else "", str(r.index), r.label, str(r.n),
             f"{r.mean * 100:5.1f}%", f"{r.std * 100:5.1f}%", f"{r.ei * 100:5.2f}%",
             ei_bar(r.ei, threshold, self.BAR_CELLS)) for r in rows])


PAPER_EI_THRESHOLD = 0.015


def ei_bar(ei: float, threshold: float, cells: int) -> Text:
    """EI as a bar scaled to twice the threshold, with the threshold's cell marked: green once below it
    (this arm no longer keeps training going), yellow above."""
    bar = bar_text(ei, 2 * threshold, cells, style="green" if ei < threshold else "yellow").plain
    half = cells // 2
    text = Text(bar[:half], style="green" if ei < threshold else "yellow")
    text.append(bar[half] if bar[half] != " " else "┆", style="bold red")
    text.append(bar[half + 1:], style="yellow")
    return text
