"""What a trial's measurement looked like: its stored overhead frame with the garment mask laid over it,
read back from the session's files, shrunk for a half-block view.  The Learning screen shows the last
trial's (so a wrong measurement is marked invalid or corrected on sight), Review pages through them all.

Reading, shrinking and drawing run in a thread worker: a PNG decode and an area resize of a 4K frame take
tens of milliseconds, and drawing the half blocks as many again, which the UI thread must not pay (it only
shows the strips).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from console.components.halfblock import HalfBlocks, half_blocks
from core.protocols import TrialRecord, TrialStatus

MAX_WIDTH_PX = 320  # a half-block view of 160 columns; any terminal shows fewer


@dataclass(frozen=True)
class TrialPicture:
    idx: int
    image: np.ndarray | None  # BGR, at most MAX_WIDTH_PX wide; None when nothing was stored
    caption: str
    drawn: HalfBlocks | None = None  # the image drawn for the box it was read for (off the event loop)


def caption(record: TrialRecord) -> str:
    """``trial 12 · mab · coverage 63.2 %`` with what the operator did to it (invalid, corrected)."""
    head = f"trial {record.idx} · {record.phase.value}"
    if record.status is TrialStatus.DONE and record.coverage is not None:
        head += f" · coverage {record.coverage:.1%}"
    else:
        head += f" · {record.status.value}" + (f" ({record.failure.value})" if record.failure else "")
    if record.invalid:
        head += f" · INVALID: {record.invalid_reason}"
    if record.note:
        head += f" · note: {record.note}"
    return head


def trial_picture(record: TrialRecord, paths: dict[str, Path], max_width_px: int = MAX_WIDTH_PX
                  ) -> TrialPicture:
    """The picture of ``record`` from its stored image ``paths`` (``SqliteTrialLog.image_paths``)."""
    import cv2

    from vision.coverage import mask_overlay

    text = caption(record)
    frame_path = paths.get("frame")
    frame = cv2.imread(str(frame_path), cv2.IMREAD_COLOR) if frame_path else None
    if frame is None:
        why = "no frame stored" if not frame_path else f"cannot read {frame_path}"
        return TrialPicture(record.idx, None, f"{text} · {why}")
    mask_path = paths.get("mask")
    mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE) if mask_path else None
    if mask is not None and mask.shape == frame.shape[:2]:
        frame = mask_overlay(frame, mask)
    else:
        text += " · no mask stored"
    h, w = frame.shape[:2]
    if w > max_width_px:
        frame = cv2.resize(frame, (max_width_px, max(1, round(h * max_width_px / w))),
                           interpolation=cv2.INTER_AREA)
    return TrialPicture(record.idx, frame, text)


def read_picture(log, record: TrialRecord, box: tuple[int, int] | None = None) -> TrialPicture:
    """``record``'s picture from a session's log (``sessions.log.SqliteTrialLog``), drawn for a
    ``HalfBlockImage`` of ``box`` cells if given; a file that is gone or unreadable is said where the
    picture would be."""
    try:
        picture = trial_picture(record, log.image_paths(record.idx))
        if box is not None and picture.image is not None:
            picture = dataclasses.replace(picture, drawn=half_blocks(picture.image, box))
        return picture
    except Exception as exc:
        logging.getLogger(__name__).warning("cannot show trial %d's frame", record.idx, exc_info=True)
        return TrialPicture(record.idx, None, f"{caption(record)} · cannot show its frame: {exc}")
