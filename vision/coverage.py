"""Coverage of one overhead frame: HSV mask -> morphology -> the garment's blobs -> area / flat area.

Paper (Sec. IV): coverage = visible garment area / area of the garment laid flat.  Choices the paper
leaves open, made here:

* **Working resolution.**  The mask is computed on the table region's bounding box, filtered down
  by a power of two ``scale`` until it has about ``CoverageSettings.work_pixels`` pixels (a 4K frame:
  4x4 blocks, each represented by the mean of its central 2x2; full HD: 2x2 means), and each working
  pixel counts for ``scale**2`` camera pixels (or the mm^2 it covers on the table, for a metric
  region).  A block counts as garment when its mean colour is in range: outline blocks are split
  roughly evenly (the fitted ranges put the table-side bounds midway) and the area error stays
  well under a coverage point (``tests/test_vision_coverage.py`` checks 0.5 points
  against the full-resolution count), in a fifth to a twentieth of the time of a naive
  full-resolution pass (``flinglab bench vision`` measures both).  The reference
  area is measured by this same pipeline (``auto_calibrate``), so a flat garment reads 100 %.
* **Blobs.**  The largest connected component plus every other piece of at least ``min_piece_frac``
  of the reference area (a garment split in two by the arm still counts whole; specks do not).
* **Above 100 %** is reported (``over_reference``), never clamped; more than 3 points above warns:
  the reference or the ranges are off, and the operator should know.
* Warnings: the garment touches the region's border (part of it may be outside), the mask is noisy
  (many small components, or much of the selected area thrown away), no garment found.  A calibration
  whose ranges select most of the table raises ``CalibrationError``: its numbers would mean nothing.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np

from core.protocols import CameraError, CoverageReading
from vision.calibration import CalibrationError, HSVCalibration, HSVRange, threshold_bgr
from vision.camera import FrameSource, check_frame
from vision.table import TableRegion


@dataclass(frozen=True)
class CoverageSettings:
    work_pixels: int = 600_000  # the working crop is halved until it has at most this many pixels
    morph_px: int = 3  # open then close with this square kernel at the working scale (0: none)
    min_piece_frac: float = 0.01  # of the reference area (of the largest blob when there is none)
    noisy_components: int = 30  # more small discarded components than this: "noisy mask"
    noisy_discarded_frac: float = 0.02  # discarded specks above this fraction of the kept area: noisy
    whole_table_frac: float = 0.9  # a mask over this fraction of the region: CalibrationError
    black_level: int = 12
    over_warning: float = 0.03  # warn above 100 % + this (a re-laid flat garment reads 100 +- 1 %)


@dataclass(frozen=True)
class Geometry:
    """Per (region, frame size, scale) precomputation: the crop, the region's mask and border ring at
    the working scale, and for a metric region the mm^2 each working pixel covers."""

    scale: int
    crop: tuple[int, int, int, int]  # x0, y0, x1, y1 in camera pixels (multiples of scale apart)
    region_mask: np.ndarray
    ring: np.ndarray
    ring_idx: np.ndarray  # flat indices of the ring's pixels
    weights_mm2: np.ndarray | None
    region_px: int
    full: bool  # the region covers the whole crop: no masking needed


_GEOMETRY: OrderedDict[tuple, Geometry] = OrderedDict()
_GEOMETRY_LOCK = threading.Lock()  # the runner's thread and the console's may measure at once


def _geometry(region: TableRegion, work_pixels: int) -> Geometry:
    key = (region.key(), work_pixels)
    with _GEOMETRY_LOCK:
        geom = _GEOMETRY.get(key)
        if geom is not None:
            _GEOMETRY.move_to_end(key)
            return geom
    w, h = region.frame_size
    bx0, by0, bx1, by1 = region.bbox()
    scale = 1
    while (bx1 - bx0) * (by1 - by0) / scale**2 > work_pixels and scale < 64:
        scale *= 2

    def align(lo: int, hi: int, size: int) -> tuple[int, int]:
        lo = lo // scale * scale
        hi = lo + -(-(hi - lo) // scale) * scale
        while hi > size:
            hi -= scale
        return lo, hi

    x0, x1 = align(bx0, bx1, w)
    y0, y1 = align(by0, by1, h)
    if x1 <= x0 or y1 <= y0:
        raise CalibrationError(f"table region {region.bbox()} is smaller than one {scale}x{scale} "
                               "working block")
    ws, hs = (x1 - x0) // scale, (y1 - y0) // scale
    # Working pixel j covers camera pixels [x0 + j*s, x0 + (j+1)*s): its centre is at x0 + j*s + (s-1)/2.
    poly = (region.polygon_px - np.array([x0, y0]) - (scale - 1) / 2) / scale
    region_mask = np.zeros((hs, ws), np.uint8)
    cv2.fillPoly(region_mask, [np.round(poly * 16).astype(np.int32)], 255, lineType=cv2.LINE_8, shift=4)
    eroded = cv2.erode(region_mask, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    ring = cv2.subtract(region_mask, eroded)
    weights = None
    if region.metric:
        xs = x0 + np.arange(ws) * scale + (scale - 1) / 2
        ys = y0 + np.arange(hs) * scale + (scale - 1) / 2
        weights = (region.area_weights(xs, ys) * scale**2).astype(np.float32)
    region_px = int(cv2.countNonZero(region_mask))
    geom = Geometry(scale, (x0, y0, x1, y1), region_mask, ring, np.flatnonzero(ring), weights, region_px,
                    region_px == ws * hs)
    with _GEOMETRY_LOCK:
        _GEOMETRY[key] = geom
        while len(_GEOMETRY) > 8:
            _GEOMETRY.popitem(last=False)
    return geom


def downsample(frame: np.ndarray, region: TableRegion, work_pixels: int) -> tuple[np.ndarray, Geometry]:
    """The region's bounding box of ``frame``, box-filtered down to the working scale, and its geometry."""
    geom = _geometry(region, work_pixels)
    x0, y0, x1, y1 = geom.crop
    small = frame[y0:y1, x0:x1]
    s = geom.scale
    while s >= 4:  # INTER_LINEAR at exactly 1/4 is the mean of each 4x4 block's central 2x2: a third of
        # the cost of two 2x2 means, centred where the geometry puts the block's centre (4j + 1.5)
        small = cv2.resize(small, (small.shape[1] // 4, small.shape[0] // 4), interpolation=cv2.INTER_LINEAR)
        s //= 4
    if s == 2:  # INTER_AREA at exactly 1/2 is OpenCV's fast 2x2 mean
        small = cv2.resize(small, (small.shape[1] // 2, small.shape[0] // 2), interpolation=cv2.INTER_AREA)
    return small, geom


@dataclass(frozen=True)
class Segmentation:
    area: float  # camera px, or mm^2 for a metric region
    mask: np.ndarray  # kept blobs, uint8 0/255 at the working scale over the crop
    selected_frac: float  # fraction of the region's pixels inside the ranges (before blob selection)
    n_small: int  # components discarded as too small
    discarded_frac: float  # their area plus the specks the opening removed / the kept area
    touches_border: bool
    geometry: Geometry


def segment(frame: np.ndarray, ranges: tuple[HSVRange, ...], region: TableRegion,
            settings: CoverageSettings, reference_area: float | None = None) -> Segmentation:
    small, geom = downsample(frame, region, settings.work_pixels)
    mask = threshold_bgr(small, ranges)
    if not geom.full:
        cv2.bitwise_and(mask, geom.region_mask, dst=mask)
    selected = cv2.countNonZero(mask) / max(geom.region_px, 1)
    if selected < 0.01 or selected > settings.whole_table_frac:  # nothing found, or everything: black?
        lv = settings.black_level
        dark = cv2.countNonZero(cv2.inRange(small, (0, 0, 0), (lv, lv, lv)))
        if dark >= 0.99 * small.shape[0] * small.shape[1]:
            raise CameraError(f"black frame: over 99 % of the table region at or below grey level {lv} "
                              "(lens covered, lights off or sensor not streaming)")
    specks = 0  # selected pixels that the opening removed
    if settings.morph_px > 1:
        k = np.ones((settings.morph_px, settings.morph_px), np.uint8)
        before = cv2.countNonZero(mask)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, k)
        specks = before - cv2.countNonZero(mask)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, k)  # may add a pixel outside a concave border
    try:  # 16-bit labels: OpenCV's fastest path here (measured 2-3x over 32-bit under load)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_16U)
    except cv2.error:  # more than 65535 components
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    px_area = float(geom.scale**2)
    if n < 2:
        return Segmentation(0.0, mask, selected, 0, float(specks > 0), False, geom)  # all specks, if any
    areas = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
    if reference_area is not None:
        mean_px = px_area if geom.weights_mm2 is None else float(geom.weights_mm2.mean())
        min_px = settings.min_piece_frac * reference_area / mean_px
    else:
        min_px = settings.min_piece_frac * areas.max()
    keep = areas >= min(min_px, areas.max())
    kept = mask
    for i in np.flatnonzero(~keep) + 1:  # discarded pieces are small: clear each within its own box
        x, y, w, h = stats[i, :4]
        box = kept[y:y + h, x:x + w]
        box[labels[y:y + h, x:x + w] == i] = 0
    kept_px = float(areas[keep].sum())
    if geom.weights_mm2 is None:
        area = kept_px * px_area
    else:
        area = float(cv2.mean(geom.weights_mm2, mask=kept)[0]) * kept_px
    touches = bool(kept.ravel()[geom.ring_idx].any())
    return Segmentation(area, kept, selected, int(np.count_nonzero(~keep)),
                        float((areas[~keep].sum() + specks) / max(kept_px, 1.0)), touches, geom)


@dataclass(eq=False)
class CoverageResult:
    coverage: float
    area: float
    reference_area: float
    unit: str  # "px" (camera pixels) or "mm2"
    over_reference: bool
    warnings: tuple[str, ...]
    frame: np.ndarray = field(repr=False)
    segmentation: Segmentation = field(repr=False)

    @cached_property
    def mask(self) -> np.ndarray:
        """The kept garment pixels, uint8 0/255, at the frame's full size."""
        g = self.segmentation.geometry
        x0, y0, x1, y1 = g.crop
        full = np.zeros(self.frame.shape[:2], np.uint8)
        full[y0:y1, x0:x1] = cv2.resize(self.segmentation.mask, (x1 - x0, y1 - y0),
                                        interpolation=cv2.INTER_NEAREST)
        return full

    def overlay(self, color_bgr: tuple[int, int, int] = (255, 0, 255), alpha: float = 0.45) -> np.ndarray:
        """The frame with the garment mask tinted, its contour drawn and the coverage written."""
        text = f"{100 * self.coverage:.1f} %" + (" (over reference)" if self.over_reference else "")
        return mask_overlay(self.frame, self.mask, text, color_bgr, alpha)

    def to_reading(self) -> CoverageReading:
        return CoverageReading(coverage=self.coverage, warnings=self.warnings,
                               over_reference=self.over_reference, frame=self.frame, mask=self.mask)


def mask_overlay(frame: np.ndarray, mask: np.ndarray, text: str = "",
                 color_bgr: tuple[int, int, int] = (255, 0, 255), alpha: float = 0.45) -> np.ndarray:
    """``frame`` with ``mask`` (0/255 or bool, the frame's size) tinted, its outline drawn and ``text``
    written: a live measurement, or one read back from a session's stored frame and mask."""
    if mask.shape[:2] != frame.shape[:2]:
        raise ValueError(f"mask is {mask.shape[1]}x{mask.shape[0]} but the frame is "
                         f"{frame.shape[1]}x{frame.shape[0]}")
    out = frame.copy() if frame.ndim == 3 else cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    m = np.asarray(mask) > 0
    tint = np.array(color_bgr, np.float32)
    out[m] = (out[m].astype(np.float32) * (1 - alpha) + tint * alpha).astype(np.uint8)
    contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    thick = max(2, frame.shape[0] // 360)
    cv2.drawContours(out, contours, -1, color_bgr, thick)
    if text:
        cv2.putText(out, text, (20, 20 + 20 * thick), cv2.FONT_HERSHEY_SIMPLEX, thick / 2, (255, 255, 255),
                    thick, cv2.LINE_AA)
    return out


def measure_coverage(frame: np.ndarray, calibration: HSVCalibration, region: TableRegion | None = None,
                     settings: CoverageSettings | None = None) -> CoverageResult:
    """Coverage of ``frame``: region defaults to the calibration's, then to the whole frame."""
    cfg = settings or CoverageSettings()
    check_frame(frame)
    region = region or calibration.region or TableRegion.whole_frame((frame.shape[1], frame.shape[0]))
    region.check_frame(frame)
    ref = calibration.reference_area(region)
    seg = segment(frame, calibration.ranges, region, cfg, ref)
    if seg.selected_frac > cfg.whole_table_frac:
        raise CalibrationError(f"calibration {calibration.garment!r} selects "
                               f"{100 * seg.selected_frac:.0f} % of the table region: its HSV ranges "
                               "match the table, not only the garment (calibrate again)")
    coverage = seg.area / ref
    warnings = []
    if seg.area == 0:
        warnings.append("no garment pixels found in the table region")
    if seg.touches_border:
        warnings.append("the garment touches the table region's border: part of it may lie outside")
    if seg.n_small > cfg.noisy_components or seg.discarded_frac > cfg.noisy_discarded_frac:
        warnings.append(f"noisy mask: specks and {seg.n_small} small components discarded, "
                        f"{100 * seg.discarded_frac:.1f} % of the kept area; check lighting and HSV ranges")
    over = coverage > 1.0
    if coverage > 1.0 + cfg.over_warning:
        warnings.append(f"coverage {100 * coverage:.1f} % is above the flat reference: recalibrate the "
                        "reference or the HSV ranges")
    return CoverageResult(coverage, seg.area, ref, region.area_unit, over, tuple(warnings), frame, seg)


class CameraCoverageSensor:
    """``core.protocols.CoverageSensor`` over a frame source; keeps the last result for the console."""

    def __init__(self, source: FrameSource, calibration: HSVCalibration, region: TableRegion | None = None,
                 timeout_s: float = 2.0, settings: CoverageSettings | None = None):
        self.source = source
        self.calibration = calibration
        self.region = region
        self.timeout_s = timeout_s
        self.settings = settings
        self.last_result: CoverageResult | None = None

    def measure(self) -> CoverageReading:
        frame = self.source.read(self.timeout_s)  # raises CameraError for dead / frozen / black / timeout
        self.last_result = measure_coverage(frame, self.calibration, self.region, self.settings)
        return self.last_result.to_reading()
