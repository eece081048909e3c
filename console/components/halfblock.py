"""A half-block image widget: each terminal cell shows two pixels (upper-half block, foreground = top
pixel, background = bottom pixel).  Works in every truecolor terminal, tmux and SSH included, and renders
deterministically (snapshot tests), which the terminal-probing renderers cannot promise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rich.color import Color
from rich.segment import Segment
from rich.style import Style
from textual.geometry import Size
from textual.strip import Strip
from textual.widget import Widget


def fit_cells(frame_hw: tuple[int, int], box_cells: tuple[int, int]) -> tuple[int, int]:
    """Largest (cols, rows) that shows an ``h x w`` frame inside ``box_cells`` keeping its aspect ratio
    (a cell is two pixels tall)."""
    h, w = frame_hw
    box_w, box_h = max(1, box_cells[0]), max(1, box_cells[1])
    scale = min(box_w / w, 2 * box_h / h)
    return max(1, int(w * scale)), max(1, int(h * scale / 2))


def downsample_rgb(frame_bgr: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """Area-average a BGR frame to ``(2*rows, cols, 3)`` RGB uint8 (box filter over index bins)."""
    if frame_bgr.ndim == 2:
        frame_bgr = np.repeat(frame_bgr[:, :, None], 3, axis=2)
    h, w = frame_bgr.shape[:2]
    ys = np.linspace(0, h, 2 * rows + 1).astype(int)
    xs = np.linspace(0, w, cols + 1).astype(int)
    # Sum over bins with cumulative sums: O(pixels), no per-cell Python loop.
    c = np.zeros((h + 1, w + 1, 3), dtype=np.float64)
    c[1:, 1:] = frame_bgr[:, :, ::-1].astype(np.float64).cumsum(0).cumsum(1)
    y0, y1 = ys[:-1], np.maximum(ys[1:], ys[:-1] + 1)
    x0, x1 = xs[:-1], np.maximum(xs[1:], xs[:-1] + 1)
    y1 = np.minimum(y1, h)
    x1 = np.minimum(x1, w)
    total = (c[y1][:, x1] - c[y0][:, x1] - c[y1][:, x0] + c[y0][:, x0])
    area = ((y1 - y0)[:, None] * (x1 - x0)[None, :])[:, :, None]
    return np.clip(total / np.maximum(area, 1), 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class HalfBlocks:
    """A frame drawn as half blocks for a box of ``box`` (columns, rows): plain data, so a thread
    worker can build it and the event loop only shows it (40 x 20 cells take 10-40 ms to build)."""

    box: tuple[int, int]
    strips: list[Strip]


def half_blocks(frame_bgr: np.ndarray, box: tuple[int, int]) -> HalfBlocks:
    return HalfBlocks(box, half_block_strips(downsample_rgb(frame_bgr, *fit_cells(frame_bgr.shape[:2], box))))


class HalfBlockImage(Widget):
    """Shows a BGR uint8 frame (or a 0/255 mask) as half blocks, scaled to the widget's size."""

    DEFAULT_CSS = """
    HalfBlockImage { width: 1fr; height: 1fr; }
    """

    def __init__(self, *, name: str | None = None, id: str | None = None, classes: str | None = None):
        super().__init__(name=name, id=id, classes=classes)
        self._frame: np.ndarray | None = None
        self._drawn: HalfBlocks | None = None  # the frame drawn for the widget's size (or the last size)

    @property
    def box(self) -> tuple[int, int]:
        """The size a frame is drawn for (read it on the event loop, to build ``half_blocks`` elsewhere)."""
        return self.size.width, self.size.height

    def set_frame(self, frame: np.ndarray | None, drawn: HalfBlocks | None = None) -> None:
        """Show ``frame``; ``drawn`` is it already drawn by :func:`half_blocks` (used if the widget still
        has the size it was drawn for)."""
        self._frame, self._drawn = frame, drawn
        self.refresh()

    @property
    def has_frame(self) -> bool:
        return self._frame is not None

    def get_content_height(self, container: Size, viewport: Size, width: int) -> int:
        if self._frame is None:
            return 1
        return fit_cells(self._frame.shape[:2], (width, viewport.height))[1]

    def render_line(self, y: int) -> Strip:
        if self._frame is None:
            return Strip([Segment("(no frame)")]) if y == 0 else Strip.blank(self.size.width)
        if self._drawn is None or self._drawn.box != self.box:  # once per frame and size
            self._drawn = half_blocks(self._frame, self.box)
        strips = self._drawn.strips
        return strips[y] if y < len(strips) else Strip.blank(self.size.width)


def half_block_strips(pixels_rgb: np.ndarray) -> list[Strip]:
    """One strip per pair of pixel rows of ``(2*rows, cols, 3)`` RGB: ▀ in the top pixel's colour on
    the bottom pixel's; neighbouring cells of the same colours share a segment."""
    strips = []
    for top, bottom in zip(pixels_rgb[0::2].tolist(), pixels_rgb[1::2].tolist(), strict=True):
        segments, run, last = [], 0, None
        for t, b in zip(top, bottom, strict=True):
            if (t, b) != last:
                if run:
                    segments.append(Segment("▀" * run, Style.from_color(Color.from_rgb(*last[0]),
                                                                         Color.from_rgb(*last[1]))))
                last, run = (t, b), 0
            run += 1
        if run:
            segments.append(Segment("▀" * run, Style.from_color(Color.from_rgb(*last[0]),
                                                                 Color.from_rgb(*last[1]))))
        strips.append(Strip(segments, len(top)))
    return strips
