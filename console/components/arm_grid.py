"""The bandit's arms laid out as its grid: rows are the cells of the first half of the gridded axes
(v23 x v34 in the paper's space), columns those of the second half (p3_y x p3_z), so all 16 arms fit an
80x24 terminal.  Each cell shows the arm's posterior mean ± std of coverage, its pulls, and its EI with
a bar against the training stop threshold; ★ marks the best posterior mean."""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

from rich.text import Text

from console.components.arm_table import PAPER_EI_THRESHOLD, ArmRow, ei_bar
from console.components.line_table import LineTable
from core.params import ParamSpace

MAX_GRID_COLUMNS = 4  # wider than this and 80 columns cannot hold the cells: the table is shown instead


def _short(name: str) -> str:
    return name.replace("_max", "").replace("_", "")


@dataclass(frozen=True)
class GridLayout:
    """Where each arm sits: ``positions[arm index] = (row, column)``, with the labels of rows and columns
    (e.g. ``v23- v34+`` and ``p3y+ p3z-``; - is an axis's low cell) and the axes each spans."""

    row_axes: tuple[str, ...]
    col_axes: tuple[str, ...]
    row_labels: tuple[str, ...]
    col_labels: tuple[str, ...]
    positions: dict[int, tuple[int, int]]

    @property
    def corner(self) -> str:
        """The top-left header, two lines: the row axes (down) and the column axes (across)."""
        return f"{' '.join(map(_short, self.row_axes))} ↓\n{' '.join(map(_short, self.col_axes))} →"


@functools.lru_cache(maxsize=8)  # the dashboard asks after every trial; a session keeps its space
def grid_layout(space: ParamSpace) -> GridLayout | None:
    """The grid of ``space``'s arms, or None when it has fewer than two gridded axes or more columns
    than fit (:data:`MAX_GRID_COLUMNS`)."""
    gridded = [(i, r) for i, r in enumerate(space.ranges) if r.cells > 1]
    if len(gridded) < 2:
        return None
    half = len(gridded) // 2
    rows_part, cols_part = gridded[:half], gridded[half:]
    if math.prod(r.cells for _, r in cols_part) > MAX_GRID_COLUMNS:
        return None

    def combos(part):
        return list(itertools.product(*(range(r.cells) for _, r in part)))

    def label(part, combo) -> str:
        return " ".join(f"{_short(r.name)}{'-+'[k] if r.cells == 2 else k}"
                        for (_, r), k in zip(part, combo, strict=True))

    row_combos, col_combos = combos(rows_part), combos(cols_part)
    positions = {}
    for arm in space.arms():
        r = row_combos.index(tuple(arm.cell[i] for i, _ in rows_part))
        c = col_combos.index(tuple(arm.cell[i] for i, _ in cols_part))
        positions[arm.index] = (r, c)
    return GridLayout(tuple(r.name for _, r in rows_part), tuple(r.name for _, r in cols_part),
                      tuple(label(rows_part, c) for c in row_combos),
                      tuple(label(cols_part, c) for c in col_combos), positions)


class ArmGrid(LineTable):
    """All arms at once, two lines per cell: ``★ 62.1±4.0 n3`` and ``EI 1.23% ██┆``; the arrow keys move
    a cell cursor (``console.components.line_table``: redrawn after every trial without holding up the
    operator's keys)."""

    DEFAULT_CSS = """
    ArmGrid { height: auto; width: auto; max-height: 1fr; }
    """
    BAR_CELLS = 5

    def __init__(self, *, id: str | None = None, classes: str | None = None):
        super().__init__(cursor="cell", label_columns=1, id=id, classes=classes)
        self._layout: GridLayout | None = None
        self._shown: tuple = ()
        self._cells: dict[tuple[int, int], Text] = {}  # (row, column) -> the arm's two-line cell

    @property
    def layout_shown(self) -> GridLayout | None:
        return self._layout

    @property
    def cursor_arm(self) -> int | None:
        """The arm under the cursor (None without a grid)."""
        if self._layout is None:
            return None
        at = {pos: arm for arm, pos in self._layout.positions.items()}
        return at.get((self.cursor_row, self.cursor_column))

    def cell_text(self, arm: int) -> str:
        """The plain text of an arm's cell (for tests and for reading the screen)."""
        if self._layout is None:
            return ""
        return self._cells[self._layout.positions[arm]].plain

    def set_arms(self, layout: GridLayout | None, rows: Sequence[ArmRow], best: int | None,
                 threshold: float | None) -> None:
        """``threshold`` None (no EI stop, a training protocol): coloured and barred against the
        paper's 1.5 % for scale, as the table does."""
        threshold = PAPER_EI_THRESHOLD if threshold is None else threshold
        shown = (layout, tuple(rows), best, threshold)
        if shown == self._shown:
            return
        self._shown, self._layout, self._cells = shown, layout, {}
        if layout is None:
            self.set_table((), ())
            return
        by_index = {r.index: r for r in rows}
        for arm, pos in layout.positions.items():
            self._cells[pos] = _cell(by_index.get(arm), arm == best, threshold, self.BAR_CELLS)
        body = [[Text(label), *(self._cells.get((ri, ci), Text("—")) for ci in range(len(layout.col_labels)))]
                for ri, label in enumerate(layout.row_labels)]
        self.set_table([layout.corner, *layout.col_labels], body, row_height=2)


def _cell(row: ArmRow | None, best: bool, threshold: float, bar_cells: int) -> Text:
    if row is None:
        return Text("—")
    text = Text("★" if best else " ", style="bold yellow")
    text.append(f"{row.mean * 100:4.1f}±{row.std * 100:.1f} n{row.n}")
    text.append("\n")
    text.append(f"EI {row.ei * 100:.2f}% ", style="green" if row.ei < threshold else "yellow")
    text.append_text(ei_bar(row.ei, threshold, bar_cells))
    return text
