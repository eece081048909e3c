"""A table of styled cells drawn with Textual's line API from strips built once per change.

The arm grid and the arm table change after every trial, while the operator types.  As DataTables they
took 40-100 ms of the event loop per change (every cell of every row re-rendered through Rich's padding
and line splitting, whatever changed), and a key pressed meanwhile waited as long.  Here a change of
the numbers renders each cell's text once; a cursor move, a focus change or a scroll only restyles or
crops the strips already built.  The header stays in place while the body scrolls; leading label
columns (``label_columns``) are drawn bold and skipped by a cell cursor.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import ClassVar, Literal

from rich.segment import Segment
from rich.style import Style
from rich.text import Text
from textual import events
from textual.binding import Binding, BindingType
from textual.geometry import Region, Size
from textual.reactive import reactive
from textual.scroll_view import ScrollView
from textual.strip import Strip

from console.components.strips import fit

Cell = Text | str


class LineTable(ScrollView, can_focus=True):
    DEFAULT_CSS = """
    LineTable {
        height: auto; max-height: 100%; background: $surface; color: $foreground;
        & > .line-table--header { text-style: bold; background: $panel; color: $foreground; }
        & > .line-table--label { text-style: bold; }
        & > .line-table--even-row { background: $surface-lighten-1 50%; }
        & > .line-table--cursor {
            background: $block-cursor-blurred-background; color: $block-cursor-blurred-foreground;
        }
        &:focus > .line-table--cursor {
            background: $block-cursor-background; color: $block-cursor-foreground;
        }
    }
    """
    COMPONENT_CLASSES: ClassVar[set[str]] = {
        "line-table--header", "line-table--label", "line-table--even-row", "line-table--cursor"}
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("up", "cursor(-1, 0)", "Up", show=False, id="line-table.up"),
        Binding("down", "cursor(1, 0)", "Down", show=False, id="line-table.down"),
        Binding("left", "cursor(0, -1)", "Left", show=False, id="line-table.left"),
        Binding("right", "cursor(0, 1)", "Right", show=False, id="line-table.right"),
    ]
    cursor_row: reactive[int] = reactive(0, repaint=False)  # the watchers repaint just the rows
    cursor_column: reactive[int] = reactive(0, repaint=False)  # counts the columns after the labels

    def __init__(self, *, cursor: Literal["row", "cell"] = "row", zebra: bool = False, label_columns: int = 0,
                 id: str | None = None, classes: str | None = None) -> None:
        super().__init__(id=id, classes=classes)
        self._cursor_kind, self._zebra, self._label_columns = cursor, zebra, label_columns
        self._header: tuple[Cell, ...] = ()
        self._rows: tuple[tuple[Cell, ...], ...] = ()
        self._row_height = 1
        self._columns: tuple[list[list[list[Segment]]], list[int], int] | None = None
        self._strips: tuple[list[Strip], list[Strip]] | None = None  # header lines, body lines
        self._strips_key: tuple = ()  # the cursor's place and focus its lines were drawn for
        self._cursor_lines: list[Strip] = []
        self._base_style = Style()
        self._table_styles: dict[bool, dict[str, Style]] = {}  # by focus: the cursor's colours differ
        # a cell's (text, spans, style, height) -> its lines' segments and its width
        self._cell_segments: dict[tuple, tuple[list[list[Segment]], int]] = {}
        self._widest: tuple[tuple[Cell, ...], list[int]] = ((), [])  # the header, its columns' widest yet

    # -- content ----------------------------------------------------------------------------------
    @property
    def row_count(self) -> int:
        return len(self._rows)

    def set_table(self, header: Sequence[Cell], rows: Sequence[Sequence[Cell]], row_height: int = 1) -> None:
        """Show ``rows`` (each as many cells as ``header``; a cell may span ``row_height`` lines)."""
        header, rows = tuple(header), tuple(tuple(r) for r in rows)
        if (header, rows, row_height) == (self._header, self._rows, self._row_height):
            return
        self._header, self._rows, self._row_height = header, rows, row_height
        self._columns = self._strips = None
        if rows:
            self.cursor_row = min(self.cursor_row, len(rows) - 1)
            self.cursor_column = min(self.cursor_column, max(0, len(header) - self._label_columns - 1))
        _, widths, header_h = self._column_lines()
        size = Size(sum(widths), header_h + row_height * len(rows))
        resized = size != self.virtual_size
        self.virtual_size = size
        self.refresh(layout=resized)

    # -- the cursor -------------------------------------------------------------------------------
    def action_cursor(self, rows: int, columns: int) -> None:
        if not self._rows:
            return
        self.cursor_row = max(0, min(self.cursor_row + rows, len(self._rows) - 1))
        if self._cursor_kind == "cell":
            last = len(self._header) - self._label_columns - 1
            self.cursor_column = max(0, min(self.cursor_column + columns, last))
        elif columns:
            self.scroll_relative(x=4 * columns, animate=False)

    def move_cursor(self, row: int) -> None:
        self.action_cursor(row - self.cursor_row, 0)

    def watch_cursor_row(self, old: int, new: int) -> None:
        self._scroll_to_cursor()
        self._refresh_rows(old, new)

    def watch_cursor_column(self) -> None:
        self._refresh_rows(self.cursor_row)

    def _refresh_rows(self, *rows: int) -> None:
        """Repaint just these rows' lines: a cursor move must not redraw (nor restyle) the table."""
        if self._columns is None:
            return
        header_h, scroll_y = self._columns[2], int(self.scroll_y)
        for row in rows:
            y = header_h + row * self._row_height - scroll_y
            if y + self._row_height > header_h and y < self.size.height:
                self.refresh(Region(0, max(y, header_h), self.size.width, self._row_height))

    def _scroll_to_cursor(self) -> None:
        if self._columns is None or not self._rows:
            return
        header_h = self._columns[2]
        top = header_h + self.cursor_row * self._row_height
        # the header hides the top of the view: keep the row below it
        self.scroll_to_region(Region(0, top - header_h, 1, self._row_height + header_h), animate=False,
                              immediate=True)

    def on_click(self, event: events.Click) -> None:
        if self._columns is None or event.y < self._columns[2]:
            return
        row = (event.y - self._columns[2] + int(self.scroll_y)) // self._row_height
        if 0 <= row < len(self._rows):
            self.cursor_row = row
        if self._cursor_kind == "cell":
            x = int(self.scroll_x) + event.x
            for i, edge in enumerate(itertools.accumulate(self._columns[1])):
                if x < edge:
                    if i >= self._label_columns:
                        self.cursor_column = i - self._label_columns
                    break

    def notify_style_update(self) -> None:
        super().notify_style_update()
        self._strips = None  # a theme change: other colours
        self._table_styles.clear()

    def _on_focus(self, event: events.Focus) -> None:
        self._refresh_rows(self.cursor_row)

    def _on_blur(self, event: events.Blur) -> None:
        self._refresh_rows(self.cursor_row)

    # -- drawing ----------------------------------------------------------------------------------
    def _column_lines(self) -> tuple[list[list[list[Segment]]], list[int], int]:
        """Per column its lines (header first) as segments without the table's own styles, each
        column's width, and the header's height; rendered once per change of the content."""
        if self._columns is None:
            console = self.app.console
            done, cache = self._cell_segments, {}

            def lines(cell: Cell, height: int) -> tuple[list[list[Segment]], int]:
                # A cell renders once while it stays the same: a trial changes a few of the grid's
                # numbers, not its labels and headers (and most cells are one-line strings).
                key = ((cell, height) if isinstance(cell, str)
                       else (cell.plain, tuple(cell.spans), cell.style, height))
                drawn = cache.get(key) or done.get(key)
                if drawn is None:
                    text = cell if isinstance(cell, Text) else Text(cell)
                    parts = ([*text.split("\n")] if "\n" in text.plain else [text])[:height]
                    parts += [Text("")] * (height - len(parts))
                    drawn = ([list(p.render(console, end="")) for p in parts],
                             max((p.cell_len for p in parts), default=0))
                cache[key] = drawn
                return drawn

            header_h = max((len((h if isinstance(h, Text) else Text(h)).split("\n")) for h in self._header),
                           default=0)
            columns, widths = [], []
            for ci, h in enumerate(self._header):
                drawn = [lines(h, header_h), *(lines(row[ci], self._row_height) for row in self._rows)]
                columns.append([line for cell_lines, _ in drawn for line in cell_lines])
                widths.append(max(width for _, width in drawn) + 2)
            # Under one header a column never narrows: a trial's numbers gain or lose a digit now and
            # then (n 9 -> 10, std 10.2 -> 9.8), and each change of the table's width laid the whole
            # screen out again (10-50 ms of the event loop, in the way of the operator's keys).
            if self._widest[0] == self._header:
                widths = [max(w, old) for w, old in zip(widths, self._widest[1], strict=True)]
            self._widest = (self._header, widths)
            self._cell_segments = cache
            self._columns = (columns, widths, header_h)
        return self._columns

    def _styles(self) -> dict[str, Style]:
        """The table's styles, computed once per theme and focus (walking the CSS for them took a
        millisecond of every cursor move)."""
        styles = self._table_styles.get(self.has_focus)
        if styles is None:
            base = self.rich_style
            styles = {"base": base, **{name: base + self.get_component_rich_style(f"line-table--{name}")
                                       for name in ("header", "label", "even-row", "cursor")}}
            self._table_styles[self.has_focus] = styles
        return styles

    def _line(self, y: int, styles: dict[str, Style], cursor: bool) -> Strip:
        """Line ``y`` of the table (the header's first), its cells in ``styles`` (the cursor's where
        ``cursor`` and the cursor covers them)."""
        columns, widths, header_h = self._column_lines()
        row = (y - header_h) // self._row_height
        out: list[Segment] = []
        for ci, (col, width) in enumerate(zip(columns, widths, strict=True)):
            if y < header_h:
                style = styles["header"]
            elif cursor and (self._cursor_kind == "row" or ci - self._label_columns == self.cursor_column):
                style = styles["cursor"]
            elif ci < self._label_columns:
                style = styles["label"]
            else:
                style = styles["even-row"] if self._zebra and row % 2 else styles["base"]
            used = 1
            out.append(Segment(" ", style))
            for seg in col[y]:
                out.append(Segment(seg.text, style + seg.style if seg.style else style))
                used += seg.cell_length
            out.append(Segment(" " * (width - used), style))
        return Strip(out, sum(widths))

    def render_line(self, y: int) -> Strip:
        width = self.size.width
        if self._strips is None:  # the content or the theme changed: every line, without the cursor
            styles = self._styles()
            self._base_style = styles["base"]
            columns, _, header_h = self._column_lines()
            lines = [self._line(i, styles, False) for i in range(len(columns[0]) if columns else 0)]
            self._strips, self._strips_key = (lines[:header_h], lines[header_h:]), ()
        head, body = self._strips
        if y < len(head):
            strip = head[y]
        else:
            i = y - len(head) + int(self.scroll_y)
            if not 0 <= i < len(body):
                return Strip.blank(width, self._base_style)
            if i // self._row_height == self.cursor_row:  # the cursor's lines: restyled on a move
                key = (self.cursor_row, self.cursor_column, self.has_focus)
                if key != self._strips_key:
                    styles = self._styles()
                    self._cursor_lines = [self._line(len(head) + self.cursor_row * self._row_height + k,
                                                     styles, True) for k in range(self._row_height)]
                    self._strips_key = key
                strip = self._cursor_lines[i % self._row_height]
            else:
                strip = body[i]
        x = int(self.scroll_x)
        return fit(strip, x, x + width, self._base_style)
