"""Fitting a drawn line to a widget's width without a reference cycle.

``Strip.crop_extend`` keeps its result in the strip's own cache, and a strip that already fits comes
back as itself: the strip then refers to itself, and only the cyclic garbage collector frees it (a strip
and its eight caches, for every line a widget redraws).  While trials stream that garbage makes the
collections that hold every thread, the event loop's included, longer and more frequent.
"""

from __future__ import annotations

from rich.style import Style
from textual.strip import Strip


def fit(strip: Strip, start: int, end: int, style: Style | None) -> Strip:
    """Cells ``start`` to ``end`` of ``strip``, padded with ``style`` where it is shorter."""
    return strip.extend_cell_length(end, style).crop(start, end)
