"""The table region of the overhead frame, optionally with a metric (top-down) rectification.

A region is a polygon in camera pixels, set one of three ways (``REGION_KINDS``, recorded with it so a
stored calibration says how it was set): a ``rectangle`` typed as a pixel box, a ``polygon`` of corner
points placed by the operator, or ``aruco``: the centres of four ArUco markers taped at the table's
corners, found in the live frame by :func:`detect_aruco`, which also says where each marker it saw lies
(for the console to draw) and which are missing.  When the table's true size between those four points
is known, the region also carries the homography from camera pixels to a top-down metric view at
``px_per_mm``, so areas are measured in mm^2 and a coverage stays comparable after the camera is moved
or re-aimed.

Coverage never warps the whole frame: it weights each (downsampled) camera pixel by the area it covers
on the table plane, ``|det J_H(u, v)|`` of the homography (``area_weights``), which gives the same
area as counting pixels of the rectified view, for a fraction of the cost.  ``rectify`` still gives
the top-down picture for display.  The homography holds for the table plane; a garment lying on the
table is thin enough for it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

ARUCO_DICTIONARIES = ("DICT_4X4_50", "DICT_4X4_100", "DICT_5X5_50", "DICT_5X5_100", "DICT_6X6_50",
                      "DICT_6X6_250", "DICT_APRILTAG_36h11")
REGION_KINDS = ("rectangle", "polygon", "aruco")
CORNER_NAMES = ("top-left", "top-right", "bottom-right", "bottom-left")  # the order of the four corners


class RegionError(ValueError):
    """The table region is malformed or could not be found in the frame."""


def _polygon_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _crossing_edges(p: np.ndarray) -> tuple[int, int] | None:
    """The first pair of non-adjacent edges (i, j) that cross, or None for a simple polygon (corners
    moved by keys can easily cross two edges: the fill and the area of a bow-tie mean nothing)."""
    k = len(p)

    def orient(a, b, c) -> float:
        return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    for i in range(k):
        a, b = p[i], p[(i + 1) % k]
        for j in range(i + 2, k):
            if i == 0 and j == k - 1:
                continue  # adjacent through the closing edge
            c, d = p[j], p[(j + 1) % k]
            if (orient(a, b, c) * orient(a, b, d) < 0) and (orient(c, d, a) * orient(c, d, b) < 0):
                return i, j
    return None


@dataclass(frozen=True)
class ArucoSpec:
    """Which markers mark the table corners: four distinct ids (TL, TR, BR, BL) of one dictionary."""

    dictionary: str = "DICT_4X4_50"
    marker_ids: tuple[int, int, int, int] = (0, 1, 2, 3)

    def __post_init__(self) -> None:
        if self.dictionary not in ARUCO_DICTIONARIES:
            raise RegionError(f"unknown ArUco dictionary {self.dictionary!r}; "
                              f"one of {', '.join(ARUCO_DICTIONARIES)}")
        ids = tuple(self.marker_ids)
        if len(ids) != 4 or len(set(ids)) != 4 or not all(isinstance(i, int | np.integer) and i >= 0
                                                           for i in ids):
            raise RegionError(f"marker_ids must be 4 distinct ids >= 0 (TL, TR, BR, BL), got {ids}")
        object.__setattr__(self, "marker_ids", tuple(int(i) for i in ids))

    def to_dict(self) -> dict[str, Any]:
        return {"dictionary": self.dictionary, "marker_ids": list(self.marker_ids)}


@dataclass(frozen=True, eq=False)
class TableRegion:
    """Table polygon in camera pixels of a frame of ``frame_size`` = (width, height).

    With ``table_size_mm`` = (width, height), the polygon must have four corners in the order
    top-left, top-right, bottom-right, bottom-left of the table (as seen from above), and
    ``homography`` maps camera pixels to the rectified view of ``px_per_mm`` pixels per mm.
    """

    polygon_px: np.ndarray
    frame_size: tuple[int, int]
    table_size_mm: tuple[float, float] | None = None
    px_per_mm: float = 1.0
    kind: str = "polygon"  # one of REGION_KINDS: how it was set
    aruco: ArucoSpec | None = None  # the markers it was found from (kind "aruco" only)

    def __post_init__(self) -> None:
        p = np.asarray(self.polygon_px, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 3:
            raise RegionError(f"region polygon must be (K>=3, 2) pixel points, got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            raise RegionError("region polygon has non-finite points")
        w, h = (int(v) for v in self.frame_size)
        if w <= 0 or h <= 0:
            raise RegionError(f"frame_size must be positive (width, height), got {self.frame_size}")
        crossing = _crossing_edges(p)
        if crossing is not None:
            (i, j), k = crossing, len(p)
            raise RegionError(f"region polygon crosses itself: the edge from corner {i + 1} to "
                              f"{(i + 1) % k + 1} crosses the edge from corner {j + 1} to {(j + 1) % k + 1} "
                              "(corners out of order)")
        if abs(_polygon_area(p)) < 100.0:
            raise RegionError(f"region polygon is degenerate (area {abs(_polygon_area(p)):.1f} px^2)")
        if self.kind not in REGION_KINDS:
            raise RegionError(f"region kind must be one of {', '.join(REGION_KINDS)}, got {self.kind!r}")
        if (self.kind == "aruco") != (self.aruco is not None):
            raise RegionError("an 'aruco' region, and only one, names the markers it was found from")
        if self.kind == "rectangle" and not _axis_aligned_box(p):
            raise RegionError("a 'rectangle' region is four corners of an axis-aligned box (TL, TR, BR, BL)")
        object.__setattr__(self, "polygon_px", p)
        object.__setattr__(self, "frame_size", (w, h))
        if self.table_size_mm is not None:
            tw, th = (float(v) for v in self.table_size_mm)
            if p.shape[0] != 4:
                raise RegionError("a metric region needs exactly 4 corners (TL, TR, BR, BL), "
                                  f"got {p.shape[0]}")
            if not (tw > 0 and th > 0):
                raise RegionError(f"table_size_mm must be positive, got {self.table_size_mm}")
            if not self.px_per_mm > 0:
                raise RegionError(f"px_per_mm must be positive, got {self.px_per_mm}")
            object.__setattr__(self, "table_size_mm", (tw, th))

    # -- construction ----------------------------------------------------------------------------

    @classmethod
    def rectangle(cls, x0: float, y0: float, x1: float, y1: float,
                  frame_size: tuple[int, int]) -> TableRegion:
        """The pixel box from (x0, y0) to (x1, y1), which must lie inside the frame."""
        w, h = frame_size
        if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
            raise RegionError(f"rectangle ({x0}, {y0})-({x1}, {y1}) must lie inside the {w}x{h} frame with "
                              "x0 < x1 and y0 < y1")
        return cls(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float), (w, h), kind="rectangle")

    @classmethod
    def whole_frame(cls, frame_size: tuple[int, int]) -> TableRegion:
        w, h = frame_size
        return cls.rectangle(0, 0, w, h, (w, h))

    @classmethod
    def from_aruco(cls, frame: np.ndarray, marker_ids: Sequence[int] = (0, 1, 2, 3),
                   dictionary: str = "DICT_4X4_50", table_size_mm: tuple[float, float] | None = None,
                   px_per_mm: float = 1.0) -> TableRegion:
        """Find the four markers ``marker_ids`` (table corners TL, TR, BR, BL) and use their centres."""
        spec = ArucoSpec(dictionary, tuple(marker_ids))
        return detect_aruco(frame, spec).region(table_size_mm, px_per_mm)

    def with_polygon(self, polygon_px: np.ndarray | Sequence[Sequence[float]]) -> TableRegion:
        """The same kind of region (and metric settings) over a new polygon: corners moved by the operator
        make it a ``polygon`` (an ArUco region whose corners were moved no longer follows the markers)."""
        p = np.asarray(polygon_px, float)
        kind = "rectangle" if self.kind == "rectangle" and _axis_aligned_box(p) else "polygon"
        return TableRegion(p, self.frame_size, self.table_size_mm if len(p) == 4 else None, self.px_per_mm,
                           kind=kind)

    # -- geometry --------------------------------------------------------------------------------

    @property
    def metric(self) -> bool:
        return self.table_size_mm is not None

    @property
    def area_unit(self) -> str:
        return "mm2" if self.metric else "px"

    @property
    def rectified_size(self) -> tuple[int, int] | None:
        if self.table_size_mm is None:
            return None
        return (round(self.table_size_mm[0] * self.px_per_mm), round(self.table_size_mm[1] * self.px_per_mm))

    @property
    def homography(self) -> np.ndarray | None:
        """3x3 map from camera pixels to rectified pixels (px_per_mm), or None for a plain polygon."""
        if self.table_size_mm is None:
            return None
        w, h = self.table_size_mm[0] * self.px_per_mm, self.table_size_mm[1] * self.px_per_mm
        dst = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float64)
        return cv2.getPerspectiveTransform(self.polygon_px.astype(np.float32), dst.astype(np.float32))

    def bbox(self) -> tuple[int, int, int, int]:
        """(x0, y0, x1, y1) integer pixel box holding the polygon, clipped to the frame."""
        w, h = self.frame_size
        x0, y0 = np.floor(self.polygon_px.min(axis=0)).astype(int)
        x1, y1 = np.ceil(self.polygon_px.max(axis=0)).astype(int)
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if x1 <= x0 or y1 <= y0:
            raise RegionError(f"region polygon lies outside the {w}x{h} frame")
        return int(x0), int(y0), int(x1), int(y1)

    def check_frame(self, frame: np.ndarray) -> None:
        if (frame.shape[1], frame.shape[0]) != self.frame_size:
            raise RegionError(f"frame is {frame.shape[1]}x{frame.shape[0]} but the table region was set on a "
                              f"{self.frame_size[0]}x{self.frame_size[1]} frame: set the region again")

    def mask(self, scale: int = 1) -> np.ndarray:
        """uint8 0/255 mask of the region over the whole frame, downsampled by integer ``scale``."""
        w, h = self.frame_size
        out = np.zeros((-(-h // scale), -(-w // scale)), np.uint8)
        pts = np.round(self.polygon_px / scale * 16).astype(np.int32)
        cv2.fillPoly(out, [pts], 255, lineType=cv2.LINE_8, shift=4)
        return out

    def area_weights(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """mm^2 of table per camera pixel at pixel centres (xs[j], ys[i]): |det J_H| / px_per_mm^2."""
        H = self.homography
        if H is None:
            raise RegionError("area_weights needs a metric region (table_size_mm)")
        X, Y = np.meshgrid(xs, ys)
        # For x' = (h0.p)/(h2.p), y' = (h1.p)/(h2.p): det J = det(H) / (h2.p)^3.
        wden = H[2, 0] * X + H[2, 1] * Y + H[2, 2]
        return np.abs(np.linalg.det(H) / wden**3) / self.px_per_mm**2

    def rectify(self, frame: np.ndarray) -> np.ndarray:
        """The top-down metric view of the table (display; coverage does not need it)."""
        H = self.homography
        if H is None:
            raise RegionError("rectify needs a metric region (table_size_mm)")
        return cv2.warpPerspective(frame, H, self.rectified_size, flags=cv2.INTER_LINEAR)

    # -- plain data ------------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        return {"polygon_px": self.polygon_px.tolist(), "frame_size": list(self.frame_size),
                "table_size_mm": list(self.table_size_mm) if self.table_size_mm else None,
                "px_per_mm": self.px_per_mm, "kind": self.kind,
                "aruco": self.aruco.to_dict() if self.aruco else None}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TableRegion:
        """Reads what :meth:`to_dict` writes; data stored before regions had a kind reads as a polygon."""
        try:
            aruco = d.get("aruco")
            return cls(np.asarray(d["polygon_px"], float), tuple(d["frame_size"]),
                       tuple(d["table_size_mm"]) if d.get("table_size_mm") else None,
                       float(d.get("px_per_mm", 1.0)), kind=d.get("kind", "polygon"),
                       aruco=ArucoSpec(aruco["dictionary"], tuple(aruco["marker_ids"])) if aruco else None)
        except KeyError as exc:
            raise RegionError(f"table region data lacks field {exc.args[0]!r}") from None

    def key(self) -> tuple:
        """Hashable identity of the geometry (for caches of per-region precomputation)."""
        return (self.polygon_px.tobytes(), self.frame_size, self.table_size_mm, self.px_per_mm)


def _axis_aligned_box(p: np.ndarray) -> bool:
    """Four corners TL, TR, BR, BL of an axis-aligned box (x right, y down)."""
    if p.shape != (4, 2):
        return False
    (x0, y0), (x1, y1b), (x1b, y1), (x0b, y0b) = p
    return bool(x0 == x0b and x1 == x1b and y0 == y1b and y1 == y0b and x0 < x1 and y0 < y1)


@dataclass(frozen=True)
class ArucoMarker:
    """One marker seen in a frame: its id, its four corners in pixels (the marker's own order) and its
    centre (where the diagonals cross)."""

    marker_id: int
    corners_px: np.ndarray
    centre_px: np.ndarray


@dataclass(frozen=True)
class ArucoSearch:
    """What :func:`detect_aruco` found in one frame: every marker of the dictionary it saw (the table's
    four and any others), which of the four are missing, and the region once all four are there."""

    spec: ArucoSpec
    frame_size: tuple[int, int]
    markers: Mapping[int, ArucoMarker]

    @property
    def corners(self) -> tuple[ArucoMarker | None, ...]:
        """The table's four markers in corner order (TL, TR, BR, BL), None where not found."""
        return tuple(self.markers.get(i) for i in self.spec.marker_ids)

    @property
    def missing(self) -> tuple[int, ...]:
        return tuple(i for i in self.spec.marker_ids if i not in self.markers)

    @property
    def complete(self) -> bool:
        return not self.missing

    def describe(self) -> str:
        """One line for the operator: which corner markers are seen, which are not."""
        parts = [f"{name} #{i} {'found' if i in self.markers else 'MISSING'}"
                 for name, i in zip(CORNER_NAMES, self.spec.marker_ids, strict=True)]
        others = sorted(set(self.markers) - set(self.spec.marker_ids))
        extra = f"; other markers seen: {', '.join(map(str, others))}" if others else ""
        return f"ArUco {self.spec.dictionary}: " + ", ".join(parts) + extra

    def region(self, table_size_mm: tuple[float, float] | None = None, px_per_mm: float = 1.0) -> TableRegion:
        """The region through the four markers' centres; :class:`RegionError` naming those not found."""
        if self.missing:
            raise RegionError(f"ArUco markers {list(self.missing)} ({self.spec.dictionary}) not found; "
                              f"found {sorted(self.markers) or 'none'}")
        poly = np.array([m.centre_px for m in self.corners if m is not None])
        return TableRegion(poly, self.frame_size, table_size_mm, px_per_mm, kind="aruco", aruco=self.spec)


def detect_aruco(frame: np.ndarray, spec: ArucoSpec | None = None) -> ArucoSearch:
    """Find the ArUco markers of ``spec``'s dictionary in a BGR or grey frame."""
    spec = spec or ArucoSpec()
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary))
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX  # whole-pixel corners shift a centre ~1 px
    detector = cv2.aruco.ArucoDetector(d, params)
    grey = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    corners, ids, _ = detector.detectMarkers(grey)
    markers: dict[int, ArucoMarker] = {}
    for i, c in zip(() if ids is None else ids.ravel(), corners, strict=True):
        quad = c.reshape(4, 2).astype(np.float64)
        markers[int(i)] = ArucoMarker(int(i), quad, _diagonal_crossing(quad))
    return ArucoSearch(spec, (frame.shape[1], frame.shape[0]), markers)


def draw_region(frame: np.ndarray, polygon_px: np.ndarray | None, *, markers: Sequence[ArucoMarker] = (),
                selected: int | None = None, thickness_px: int = 2) -> np.ndarray:
    """A copy of ``frame`` with the region's outline and numbered corners (``selected`` ringed), and the
    outline and id of each ArUco marker found: what the operator checks before calibrating.  Lines are
    ``thickness_px`` wide: a preview in a terminal shows many frame pixels per cell."""
    out = frame.copy() if frame.ndim == 3 else cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    t = max(1, int(thickness_px))
    for m in markers:
        cv2.polylines(out, [np.round(m.corners_px).astype(np.int32)], True, (0, 200, 255), t, cv2.LINE_AA)
        x, y = np.round(m.centre_px).astype(int)
        cv2.putText(out, str(m.marker_id), (x + 2 * t, y - 2 * t), cv2.FONT_HERSHEY_SIMPLEX, t / 3,
                    (0, 200, 255), max(1, t // 2), cv2.LINE_AA)
    if polygon_px is not None:
        pts = np.round(np.asarray(polygon_px, float)).astype(np.int32)
        cv2.polylines(out, [pts], True, (0, 255, 0), t, cv2.LINE_AA)
        for i, (x, y) in enumerate(pts):
            colour = (0, 0, 255) if i == selected else (0, 255, 0)
            cv2.circle(out, (int(x), int(y)), 3 * t if i == selected else 2 * t, colour, -1, cv2.LINE_AA)
            cv2.putText(out, str(i + 1), (int(x) + 3 * t, int(y) + 3 * t), cv2.FONT_HERSHEY_SIMPLEX, t / 3,
                        colour, max(1, t // 2), cv2.LINE_AA)
    return out


def _diagonal_crossing(c: np.ndarray) -> np.ndarray:
    """Where the marker's diagonals cross: its true centre under perspective (the corners' mean is not)."""
    d1, d2 = c[2] - c[0], c[3] - c[1]
    t = np.linalg.solve(np.column_stack([d1, -d2]), c[1] - c[0])[0]
    return c[0] + t * d1
