"""Per-garment HSV calibration: which colours are the garment, and its area laid flat (100 %).

Paper (Sec. IV, after FlingBot): coverage is an HSV threshold on the overhead frame, the garment's
blob, divided by the area of the same garment laid flat.  The paper leaves open how the ranges are
chosen; here they are either typed by the operator or fitted from one frame of the garment laid fully
flat on the table:

1. inside the table region, the pixels are split in two by 2-means on the saturation-weighted hue
   circle and the value, ``(S cos h, S sin h, V)`` (hue only counts where there is colour, and the
   circle makes reds near H = 0 / 179 one cluster);
2. the garment is the cluster that touches the region's border least (the table surrounds it);
3. ranges come from robust percentiles (0.5 / 99.5 %) of the garment's largest blob, hue taken around
   its circular mean (so a red garment gets a wrapped range such as 172..8), value widened downwards
   for the folds and shadows of a crumpled garment, unless that lets in table pixels; a saturation or
   value bound on the table's side goes out to the midpoint between garment and table, so that the
   mixed pixels of the outline split evenly (the downsampled mask averages 2x2 or 4x4 blocks, and
   tight bounds would shave the outline off every blob);
4. the reference area is measured from the same frame by the same pipeline that measures coverage
   (``vision.coverage.segment``), so a flat garment reads 100 % by construction and both share any
   bias of the downsampled mask.

Separation quality: the Fisher ratio of the two clusters along the line joining their centres, the
fraction of table pixels the ranges accept and of garment pixels they reject.  A poor score warns:
the garment's colour is too close to the table's for a threshold to separate them reliably.

OpenCV's 8-bit HSV units throughout: H 0..179 (degrees / 2), S and V 0..255.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np

from vision.camera import check_frame
from vision.table import TableRegion


class CalibrationError(ValueError):
    """The calibration is malformed, does not fit the region, or does not separate garment from table."""


@dataclass(frozen=True)
class HSVRange:
    """Accepts H in [h_lo, h_hi] (wrapping through 179 -> 0 when h_lo > h_hi), S and V in their bounds."""

    h_lo: int
    h_hi: int
    s_lo: int = 0
    s_hi: int = 255
    v_lo: int = 0
    v_hi: int = 255

    def __post_init__(self) -> None:
        for name, top in (("h_lo", 179), ("h_hi", 179), ("s_lo", 255), ("s_hi", 255), ("v_lo", 255),
                          ("v_hi", 255)):
            v = getattr(self, name)
            if not (isinstance(v, int | np.integer) and 0 <= v <= top):
                raise CalibrationError(f"HSVRange.{name} must be an integer in 0..{top} (OpenCV HSV), "
                                       f"got {v!r}")
            object.__setattr__(self, name, int(v))
        if self.s_lo > self.s_hi:
            raise CalibrationError(f"HSVRange: s_lo {self.s_lo} > s_hi {self.s_hi}")
        if self.v_lo > self.v_hi:
            raise CalibrationError(f"HSVRange: v_lo {self.v_lo} > v_hi {self.v_hi}")

    @property
    def wraps(self) -> bool:
        return self.h_lo > self.h_hi

    def mask(self, hsv: np.ndarray) -> np.ndarray:
        """uint8 0/255 mask of the pixels of an HSV image inside this range."""
        if not self.wraps:
            return cv2.inRange(hsv, (self.h_lo, self.s_lo, self.v_lo), (self.h_hi, self.s_hi, self.v_hi))
        upper = cv2.inRange(hsv, (self.h_lo, self.s_lo, self.v_lo), (179, self.s_hi, self.v_hi))
        lower = cv2.inRange(hsv, (0, self.s_lo, self.v_lo), (self.h_hi, self.s_hi, self.v_hi))
        return cv2.bitwise_or(upper, lower)

    def to_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in ("h_lo", "h_hi", "s_lo", "s_hi", "v_lo", "v_hi")}


def _reflected(r: HSVRange) -> tuple[int, int] | None:
    """The hue bounds of a wrapped range on the R/B-swapped image, where H becomes (120 - H) mod 180
    and a range through red no longer wraps; None if it still would (the range holds H = 120)."""
    lo, hi = (120 - r.h_hi) % 180, (120 - r.h_lo) % 180
    return (lo, hi) if lo <= hi else None


def threshold_bgr(bgr: np.ndarray, ranges: tuple[HSVRange, ...]) -> np.ndarray:
    """uint8 0/255 mask of the BGR pixels inside any of the ranges.

    A wrapped (red) range would need two inRange passes and an OR; instead it is tested on the HSV of
    the image read as RGB, where the hue is mirrored (120 - H) and the range is one interval.
    OpenCV's rounding may put a pixel one hue step apart between the two conversions, which matters
    only at a range's very edge (the fitted ranges carry a margin).
    """
    out: np.ndarray | None = None
    hsv = hsv_rb = None
    for r in ranges:
        refl = _reflected(r) if r.wraps else None
        if refl is not None:
            hsv_rb = cv2.cvtColor(bgr, cv2.COLOR_RGB2HSV) if hsv_rb is None else hsv_rb
            m = cv2.inRange(hsv_rb, (refl[0], r.s_lo, r.v_lo), (refl[1], r.s_hi, r.v_hi))
        else:
            hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV) if hsv is None else hsv
            m = r.mask(hsv)
        out = m if out is None else cv2.bitwise_or(out, m)
    assert out is not None  # HSVCalibration guarantees at least one range
    return out


@dataclass(frozen=True)
class HSVCalibration:
    """One garment's colour ranges and flat reference area (in px of the camera frame for a plain region,
    mm^2 for a metric one), with the region it was taken in.  Plain data via to_dict/from_dict."""

    ranges: tuple[HSVRange, ...]
    garment: str = ""
    reference_area_px: float | None = None
    reference_area_mm2: float | None = None
    region: TableRegion | None = None
    quality: float | None = None  # Fisher ratio of the auto-calibration, None when typed by hand

    def __post_init__(self) -> None:
        ranges = tuple(self.ranges)
        if not ranges or not all(isinstance(r, HSVRange) for r in ranges):
            raise CalibrationError("HSVCalibration.ranges must be a non-empty tuple of HSVRange")
        object.__setattr__(self, "ranges", ranges)
        for name in ("reference_area_px", "reference_area_mm2"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise CalibrationError(f"HSVCalibration.{name} must be a positive area, got {v!r}")

    def reference_area(self, region: TableRegion) -> float:
        """The reference area in the unit ``region`` measures in; a clear error if it has none."""
        if region.metric:
            if self.reference_area_mm2 is None:
                raise CalibrationError(f"calibration {self.garment!r} has no reference area in mm^2 but the "
                                       "region is metric: calibrate the flat garment with this region")
            return self.reference_area_mm2
        if self.reference_area_px is None:
            raise CalibrationError(f"calibration {self.garment!r} has no reference area in px but the region "
                                   "is not metric: calibrate the flat garment with this region")
        return self.reference_area_px

    def to_dict(self) -> dict[str, Any]:
        return {"garment": self.garment, "ranges": [r.to_dict() for r in self.ranges],
                "reference_area_px": self.reference_area_px, "reference_area_mm2": self.reference_area_mm2,
                "region": self.region.to_dict() if self.region else None, "quality": self.quality}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> HSVCalibration:
        if "ranges" not in d:
            raise CalibrationError("calibration data lacks field 'ranges'")
        return cls(ranges=tuple(HSVRange(**r) for r in d["ranges"]), garment=d.get("garment", ""),
                   reference_area_px=d.get("reference_area_px"),
                   reference_area_mm2=d.get("reference_area_mm2"),
                   region=TableRegion.from_dict(d["region"]) if d.get("region") else None,
                   quality=d.get("quality"))


@dataclass(frozen=True)
class CalibrationQuality:
    """How well the fitted ranges separate garment from table in the flat frame."""

    fisher_ratio: float  # (m1 - m2)^2 / (v1 + v2) of the two clusters along their centre line
    garment_accepted: float  # fraction of the garment blob's pixels inside the ranges
    table_accepted: float  # fraction of table pixels inside the ranges (false positives)
    touches_border: bool
    warnings: tuple[str, ...] = field(default=())

    @property
    def ok(self) -> bool:
        return not self.warnings


@dataclass(frozen=True)
class AutoSettings:
    """Choices of the automatic fit (see the module docstring)."""

    work_pixels: int = 1_000_000  # the fit runs on the region downsampled to about this many pixels
    samples: int = 40_000  # pixels used for the 2-means
    hue_margin: int = 4
    sv_margin: int = 12
    shadow_factor: float = 0.6  # v_lo = this x the 0.5 % value percentile, for folds and shadows
    min_fisher: float = 6.0
    max_table_accepted: float = 0.005
    min_garment_accepted: float = 0.97


def _two_means(x: np.ndarray, iters: int = 25) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic 2-means: start at the 5th / 95th percentile along the principal axis."""
    mu = x.mean(axis=0)
    _, _, vt = np.linalg.svd(x - mu, full_matrices=False)
    proj = (x - mu) @ vt[0]
    c = np.stack([x[np.argmin(np.abs(proj - np.percentile(proj, q)))] for q in (5, 95)]).astype(np.float64)
    lab = np.zeros(len(x), np.int64)
    for _ in range(iters):
        d = ((x[:, None, :] - c[None]) ** 2).sum(axis=2)
        lab = np.argmin(d, axis=1)
        new = np.stack([x[lab == k].mean(axis=0) if np.any(lab == k) else c[k] for k in (0, 1)])
        if np.allclose(new, c):
            break
        c = new
    return c, lab


def _features(h: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    ang = h.astype(np.float32) * np.float32(np.pi / 90.0)
    s = s.astype(np.float32)
    return np.stack([s * np.cos(ang), s * np.sin(ang), v.astype(np.float32)], axis=1)


def _hue_bounds(h: np.ndarray, margin: int) -> tuple[int, int]:
    ang = h.astype(np.float64) * (np.pi / 90.0)
    mean = np.arctan2(np.sin(ang).mean(), np.cos(ang).mean()) * (90.0 / np.pi)
    dev = (h - mean + 90.0) % 180.0 - 90.0
    lo, hi = mean + np.percentile(dev, 0.5) - margin, mean + np.percentile(dev, 99.5) + margin
    if hi - lo >= 179:
        return 0, 179
    return int(np.floor(lo)) % 180, int(np.ceil(hi)) % 180


def auto_calibrate(flat_frame: np.ndarray, region: TableRegion | None = None, garment: str = "",
                   settings: AutoSettings | None = None, rng: np.random.Generator | None = None,
                   ) -> tuple[HSVCalibration, CalibrationQuality]:
    """Fit HSV ranges and the 100 % reference area from one frame of the garment laid fully flat.

    ``rng`` picks the pixels the 2-means runs on (default: a fixed seed, so a frame always gives the
    same calibration)."""
    from vision.coverage import CoverageSettings, downsample, segment  # coverage imports this module

    cfg = settings or AutoSettings()
    check_frame(flat_frame, "flat frame")
    region = region or TableRegion.whole_frame((flat_frame.shape[1], flat_frame.shape[0]))
    region.check_frame(flat_frame)
    small, geom = downsample(flat_frame, region, cfg.work_pixels)
    hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
    inside = geom.region_mask > 0
    h, s, v = (hsv[..., i][inside] for i in range(3))
    if h.size < 100:
        raise CalibrationError(f"the table region holds only {h.size} pixels at the working scale")
    feats = _features(h, s, v)
    rng = rng or np.random.default_rng(0)
    pick = rng.choice(feats.shape[0], size=min(cfg.samples, feats.shape[0]), replace=False)
    centres, lab_s = _two_means(feats[pick])
    d = ((feats[:, None, :] - centres[None].astype(np.float32)) ** 2).sum(axis=2)
    lab = np.argmin(d, axis=1)

    ring = geom.ring[inside] > 0
    share = [np.count_nonzero(ring & (lab == k)) / max(np.count_nonzero(lab == k), 1) for k in (0, 1)]
    g = int(np.argmin(share))
    raw = np.zeros(small.shape[:2], np.uint8)
    raw[inside] = np.where(lab == g, 255, 0).astype(np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    raw = cv2.morphologyEx(cv2.morphologyEx(raw, cv2.MORPH_OPEN, kernel), cv2.MORPH_CLOSE, kernel)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(raw, connectivity=8)
    if n < 2:
        raise CalibrationError("no garment found in the flat frame: the region looks uniform")
    blob = labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    table = inside & ~(cv2.dilate(blob.astype(np.uint8), kernel, iterations=2) > 0)
    gh, gs, gv = hsv[..., 0][blob], hsv[..., 1][blob], hsv[..., 2][blob]

    # Fisher ratio along the centre line, on the sampled pixels.
    axis = centres[1] - centres[0]
    axis /= max(np.linalg.norm(axis), 1e-9)
    p = feats[pick] @ axis.astype(np.float32)
    p0, p1 = p[lab_s == 0], p[lab_s == 1]
    fisher = 0.0
    if p0.size and p1.size:
        fisher = float((p0.mean() - p1.mean()) ** 2 / max(p0.var() + p1.var(), 1e-9))

    ts, tv = hsv[..., 1][table], hsv[..., 2][table]

    def bounds(g: np.ndarray, t: np.ndarray, margin: int, lo_factor: float = 1.0) -> tuple[int, int]:
        """Garment percentiles plus margin; on the side where the table lies, out to the midpoint of
        the two medians (a pixel half garment, half table then counts about half the time: the mask's
        outline is not biased inwards), but never into the table's own 99.5 % range."""
        g_lo, g_hi = np.percentile(g, (0.5, 99.5))
        lo, hi = g_lo * lo_factor - margin, g_hi + margin
        if t.size:
            t_lo, t_hi, t_med, g_med = *np.percentile(t, (0.5, 99.5, 50)), np.median(g)
            if t_med < g_lo:
                lo = min(lo, max((t_med + g_med) / 2, t_hi + margin))
            elif t_med > g_hi:
                hi = max(hi, min((t_med + g_med) / 2, t_lo - margin))
        return max(0, int(np.floor(lo))), min(255, int(np.ceil(hi)))

    def fit(hue_m: int, sv_m: int, shadow: float) -> HSVRange:
        if np.median(gs) < 40:  # grey/white/black garment: hue carries no information
            h_lo, h_hi = 0, 179
        else:
            h_lo, h_hi = _hue_bounds(gh, hue_m)
        return HSVRange(h_lo, h_hi, *bounds(gs, ts, sv_m), *bounds(gv, tv, sv_m, shadow))

    def accepted(r: HSVRange) -> tuple[float, float]:
        m = threshold_bgr(small, (r,)) > 0
        return np.count_nonzero(m & blob) / blob.sum(), np.count_nonzero(m & table) / max(table.sum(), 1)

    candidates = [fit(cfg.hue_margin, cfg.sv_margin, cfg.shadow_factor),
                  fit(cfg.hue_margin, cfg.sv_margin, 1.0), fit(0, 0, 1.0)]
    for chosen in candidates:  # the widest ranges that keep the table out
        g_acc, t_acc = accepted(chosen)
        if t_acc <= cfg.max_table_accepted:
            break
    touches = bool(np.any(blob & (geom.ring > 0)))
    warnings = []
    if fisher < cfg.min_fisher:
        warnings.append(f"poor garment/table separation: Fisher ratio {fisher:.1f} < {cfg.min_fisher:g} "
                        "(garment colour close to the table's; use a contrasting table cover)")
    if t_acc > cfg.max_table_accepted:
        warnings.append(f"the ranges accept {100 * t_acc:.1f} % of the table's pixels")
    if g_acc < cfg.min_garment_accepted:
        warnings.append(f"the ranges accept only {100 * g_acc:.1f} % of the garment's pixels")
    if chosen is not candidates[0] and t_acc <= cfg.max_table_accepted:
        warnings.append("the value range could not be widened for folds and shadows without taking in the "
                        "table: shaded parts of a crumpled garment will be missed (use a contrasting table)")
    if touches:
        warnings.append("the flat garment touches the table region's border: it extends past the region, or "
                        "what was found is not the garment (a shadow, or a garment coloured like the table)")
    quality = CalibrationQuality(fisher, float(g_acc), float(t_acc), touches, tuple(warnings))

    calib = HSVCalibration(ranges=(chosen,), garment=garment, region=region, quality=fisher)
    seg = segment(flat_frame, calib.ranges, region, CoverageSettings())
    if seg.area <= 0:
        raise CalibrationError("the fitted ranges select no garment in the flat frame")
    key = "reference_area_mm2" if region.metric else "reference_area_px"
    return replace(calib, **{key: seg.area}), quality
