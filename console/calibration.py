"""The calibration bench: the Camera & HSV step of a new session, without any UI.  It owns the HSV
ranges, the table region, the live preview, the auto-calibration and the 100 % reference of one garment,
and hands the result (calibration, region, flat frame, quality) to the session that is started with it.

Thread use: the preview and the calibrations run in the Camera screen's thread workers; the setters are
called from the UI thread between them (one operator, one bench).  The preview and a calibration may
read the camera at once: a frame source serves concurrent readers (``vision.camera``), each with a
frame grabbed after it asked.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from dataclasses import replace as dc_replace

import numpy as np

from console.backends import Backend
from console.settings import SettingsError

HSV_FIELDS = (("h_lo", 179), ("h_hi", 179), ("s_lo", 255), ("s_hi", 255), ("v_lo", 255), ("v_hi", 255))
DEFAULT_RANGES = {"h_lo": 0, "h_hi": 179, "s_lo": 60, "s_hi": 255, "v_lo": 40, "v_hi": 255}
# How the operator sets the table region (vision.table.REGION_KINDS), in the Camera screen's words.
REGION_METHODS = (("rectangle", "rectangle x0 y0 x1 y1"), ("polygon", "polygon, corners by keys"),
                  ("aruco", "ArUco markers at the corners"))
CORNER_STEP_FRAC = 0.01  # an arrow key moves a corner by 1 % of the frame's width (shift: 1 px)


@dataclass(frozen=True)
class Preview:
    frame: np.ndarray
    overlay: np.ndarray
    coverage: float | None
    warnings: tuple[str, ...]


@dataclass(frozen=True)
class CalibrationInfo:
    text: str
    warning: str


class CalibrationBench:
    """``backend()`` gives the chosen garment's backend (camera, flat frame, default table region)."""

    def __init__(self, backend: Callable[[], Backend]) -> None:
        self._backend = backend
        self.garment = ""
        self.calibration = None  # vision.calibration.HSVCalibration
        self.quality = None  # vision.calibration.CalibrationQuality of the last auto-calibration
        self.flat_frame: np.ndarray | None = None
        self.region = None  # vision.table.TableRegion
        self.region_method = "rectangle"  # one of REGION_METHODS: the editor the operator uses
        self.corner = 0  # the polygon corner the keys move
        self.markers = None  # vision.table.ArucoSearch of the last preview frame (ArUco method)
        self._ranges = dict(DEFAULT_RANGES)
        self._last_frame_size: tuple[int, int] | None = None

    def reset(self, garment: str) -> None:
        """A different garment: what was measured for the last one no longer holds."""
        self.garment = garment
        self.calibration, self.quality, self.flat_frame, self.region = None, None, None, None
        self.markers, self._last_frame_size = None, None  # the next frame sets the default region again

    # -- ranges and region ------------------------------------------------------------------------
    def hsv_ranges(self) -> dict[str, int]:
        return dict(self._ranges)

    def set_hsv(self, key: str, raw: str) -> None:
        high = dict(HSV_FIELDS)[key]
        try:
            value = int(raw)
        except ValueError:
            raise SettingsError(f"{key}: {raw!r} is not a whole number") from None
        if not 0 <= value <= high:
            raise SettingsError(f"{key}: {value} is outside 0-{high}")
        self._ranges[key] = value
        self.calibration = self._from_ranges(keep_reference=True)
        self.quality = None  # the auto-calibration's score described the ranges it fitted

    def region_box(self) -> tuple[int, int, int, int]:
        if self.region is None:
            w, h = self._last_frame_size or (0, 0)
            return (0, 0, w, h)
        x0, y0, x1, y1 = self.region.bbox()
        return (int(x0), int(y0), int(x1), int(y1))

    def set_region_box(self, text: str) -> None:
        from vision.table import RegionError, TableRegion

        parts = text.replace(",", " ").split()
        if len(parts) != 4:
            raise SettingsError(f"table region: need four numbers x0 y0 x1 y1, got {text!r}")
        try:
            x0, y0, x1, y1 = (int(p) for p in parts)
        except ValueError:
            raise SettingsError(f"table region: {text!r} holds a value that is not a whole number") from None
        if self._last_frame_size is None:
            raise SettingsError("table region: no camera frame yet, so its size is unknown")
        w, h = self._last_frame_size
        if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
            raise SettingsError(f"table region: ({x0}, {y0})-({x1}, {y1}) must lie inside the {w}x{h} frame "
                                "with x0 < x1 and y0 < y1")
        try:
            self._set_region(TableRegion.rectangle(x0, y0, x1, y1, (w, h)))
        except RegionError as exc:
            raise SettingsError(f"table region: {exc}") from None

    def _set_region(self, region) -> None:
        if self.region is not None and region.key() == self.region.key() and region.kind == self.region.kind:
            return
        self.region = region
        self.corner = min(self.corner, len(region.polygon_px) - 1)
        if self.calibration is not None:  # the reference area belongs to the old region
            self.calibration = self._from_ranges(keep_reference=False)

    def set_region_method(self, method: str) -> None:
        """Choose how the region is set; the region itself changes only when the operator edits it."""
        if method not in dict(REGION_METHODS):
            raise SettingsError(f"table region: {method!r} is not one of {', '.join(dict(REGION_METHODS))}")
        self.region_method, self.markers = method, None

    # -- polygon corners by keys -------------------------------------------------------------------
    def select_corner(self, step: int) -> None:
        if self.region is not None:
            self.corner = (self.corner + step) % len(self.region.polygon_px)

    def move_corner(self, dx_steps: float, dy_steps: float, fine: bool = False) -> None:
        """Move the selected corner by arrow steps (1 % of the frame's width; ``fine``: 1 px), kept
        inside the frame."""
        region = self._editable_region()
        w, h = region.frame_size
        step = 1.0 if fine else max(1.0, round(CORNER_STEP_FRAC * w))
        pts = region.polygon_px.copy()
        pts[self.corner] = np.clip(pts[self.corner] + step * np.array([dx_steps, dy_steps]), 0, [w, h])
        self._edit(region, pts)

    def add_corner(self) -> None:
        """A new corner halfway along the edge after the selected one, selected."""
        region = self._editable_region()
        pts, i = region.polygon_px, self.corner
        mid = (pts[i] + pts[(i + 1) % len(pts)]) / 2
        self._edit(region, np.insert(pts, i + 1, mid, axis=0))
        self.corner = i + 1

    def remove_corner(self) -> None:
        region = self._editable_region()
        if len(region.polygon_px) <= 3:
            raise SettingsError("table region: a polygon needs at least 3 corners")
        self._edit(region, np.delete(region.polygon_px, self.corner, axis=0))
        self.corner = min(self.corner, len(self.region.polygon_px) - 1)

    def corner_text(self) -> str:
        if self.region is None:
            return "no camera frame yet"
        pts = self.region.polygon_px
        x, y = pts[min(self.corner, len(pts) - 1)]
        return (f"corner {self.corner + 1} of {len(pts)} at ({x:.0f}, {y:.0f}) px · [ ] corner · arrows "
                "move (shift: 1 px) · + add · - remove")

    def _editable_region(self):
        if self.region is None:
            raise SettingsError("table region: no camera frame yet, so its size is unknown")
        return self.region

    def _edit(self, region, pts: np.ndarray) -> None:
        from vision.table import RegionError

        try:
            self._set_region(region.with_polygon(pts))
        except RegionError as exc:
            raise SettingsError(f"table region: {exc}") from None

    # -- ArUco markers -----------------------------------------------------------------------------
    def markers_text(self) -> str:
        if self.markers is None:
            return "looking for the four ArUco markers in the next frame…"
        done = " · ^L: use them" if self.markers.complete else ""
        return self.markers.describe() + done

    def use_markers(self) -> None:
        """The region through the centres of the four markers found in the last preview frame."""
        from vision.table import RegionError

        if self.markers is None:
            raise SettingsError("table region: no frame searched for markers yet")
        try:
            self._set_region(self.markers.region())
        except RegionError as exc:
            raise SettingsError(f"table region: {exc}") from None

    # -- frames -----------------------------------------------------------------------------------
    def _grab(self) -> np.ndarray:
        backend = self._backend()
        frame = backend.source.read(2.0)
        size = (frame.shape[1], frame.shape[0])
        if self._last_frame_size != size:
            self._last_frame_size = size
            self.region = backend.default_region(size)
            self.region_method, self.corner = self.region.kind, 0  # a perspective quad is a polygon
        return frame

    def _flat(self) -> np.ndarray:
        """A frame of the garment laid flat: the twin renders one; on the UR5 the operator has laid it
        flat and this is the next camera frame."""
        backend = self._backend()
        if backend.flat_frame is None:
            return self._grab()
        self._grab()  # sets the frame size and the default region
        return backend.flat_frame()

    def _from_ranges(self, keep_reference: bool):
        from vision.calibration import HSVCalibration, HSVRange

        rng = HSVRange(**self._ranges)
        old = self.calibration
        others = tuple(old.ranges[1:]) if old is not None else ()
        ref_px = old.reference_area_px if (old is not None and keep_reference) else None
        ref_mm2 = old.reference_area_mm2 if (old is not None and keep_reference) else None
        return HSVCalibration((rng, *others), garment=self.garment, reference_area_px=ref_px,
                              reference_area_mm2=ref_mm2, region=self.region, quality=None)

    def preview(self) -> Preview:
        """One frame with the current ranges: its mask tinted, and coverage once a reference exists."""
        from vision.calibration import threshold_bgr
        from vision.coverage import measure_coverage

        frame = self._grab()
        shown = self._with_region(frame)
        cal = self.calibration or self._from_ranges(keep_reference=False)
        has_ref = (cal.reference_area_mm2 if self.region.metric else cal.reference_area_px) is not None
        if has_ref:
            result = measure_coverage(frame, cal, self.region)
            return Preview(shown, result.overlay(), result.coverage, result.warnings)
        mask = (threshold_bgr(frame, cal.ranges) > 0) & (self.region.mask() > 0)
        overlay = frame.copy()
        overlay[mask] = (overlay[mask] * 0.55 + np.array((255, 160, 0)) * 0.45).astype(np.uint8)
        return Preview(shown, overlay, None, ())

    def _with_region(self, frame: np.ndarray) -> np.ndarray:
        """The frame with the region drawn (its corners numbered, the selected one ringed when they are
        moved by keys) and, for the ArUco method, the markers found in it."""
        from vision.table import detect_aruco, draw_region

        markers = ()
        if self.region_method == "aruco":
            self.markers = detect_aruco(frame)
            markers = tuple(self.markers.markers.values())
        selected = self.corner if self.region_method == "polygon" else None
        # a half-block preview shows ~1/40 of the frame's width per cell: lines must be that thick
        return draw_region(frame, self.region.polygon_px, markers=markers, selected=selected,
                           thickness_px=max(2, frame.shape[1] // 120))

    # -- calibrating ------------------------------------------------------------------------------
    def auto_calibrate(self) -> None:
        """Fit HSV ranges and the 100 % reference from one frame of the garment laid flat."""
        from vision.calibration import auto_calibrate

        frame = self._flat()
        cal, quality = auto_calibrate(frame, self.region, garment=self.garment)
        self.calibration, self.quality, self.flat_frame = cal, quality, frame
        r = cal.ranges[0]
        self._ranges = {k: int(getattr(r, k)) for k, _ in HSV_FIELDS}

    def capture_reference(self) -> None:
        """The garment lies flat now: its measured area with the current ranges is the 100 % reference."""
        from vision.coverage import measure_coverage

        frame = self._flat()
        cal = self._from_ranges(keep_reference=False)
        unit = "reference_area_mm2" if self.region.metric else "reference_area_px"
        probe = measure_coverage(frame, dc_replace(cal, **{unit: 1.0}), self.region)  # area in its unit
        if probe.area <= 0:
            raise SettingsError("reference: no garment pixels with these HSV ranges; adjust them first")
        self.calibration = dc_replace(cal, **{unit: float(probe.area)})
        self.flat_frame = frame
        self.quality = None

    def use_stored(self, store) -> None:
        """The garment's latest stored calibration (headless runs on a real robot calibrate in the
        console first: a person lays the garment flat)."""
        from sessions.errors import UnknownGarment
        from vision.calibration import HSVCalibration
        from vision.table import TableRegion

        try:
            stored = store.latest_calibration(self.garment)
        except UnknownGarment:
            stored = None
        if stored is None:
            raise SettingsError(f"garment {self.garment!r} has no stored calibration: calibrate it in "
                                "the console (Camera & HSV) first")
        self.calibration = HSVCalibration.from_dict(stored.data)
        self.region = (TableRegion.from_dict(stored.table_region) if stored.table_region
                       else self.calibration.region)
        if self.region is not None:
            self.region_method = self.region.kind
        self.quality = None

    # -- what the operator reads ------------------------------------------------------------------
    def summary(self) -> CalibrationInfo:
        cal, q = self.calibration, self.quality
        if cal is None:
            return CalibrationInfo("not calibrated: lay the garment flat, then Auto-calibrate (or set the "
                                   "ranges and Capture 100 %)", "")
        area = cal.reference_area_mm2 if cal.reference_area_mm2 is not None else cal.reference_area_px
        unit = "mm²" if cal.reference_area_mm2 is not None else "px"
        ref = "no 100 % reference yet" if area is None else f"100 % reference {area:,.0f} {unit}"
        text = f"{ref} · ranges {len(cal.ranges)}"
        warning = ""
        if q is not None:
            text += (f" · quality: Fisher {q.fisher_ratio:.1f}, garment accepted "
                     f"{q.garment_accepted * 100:.1f}%, table accepted {q.table_accepted * 100:.2f}%")
            if not q.ok:
                why = "; ".join(q.warnings) or "garment and table barely separate"
                warning = f"POOR CALIBRATION: {why}"
        return CalibrationInfo(text, warning)

    def problem(self) -> str:
        """Why learning cannot start with this calibration yet ("" when it can)."""
        cal = self.calibration
        if cal is None:
            return "calibrate first: Auto-calibrate from the flat garment, or set ranges and Capture 100 %"
        if cal.reference_area_px is None and cal.reference_area_mm2 is None:
            return "capture the 100 % reference (garment laid flat) before learning"
        return ""
