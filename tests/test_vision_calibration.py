"""HSV calibration: manual ranges with hue wrap, automatic fit from a flat frame, quality, plain data."""

import cv2
import numpy as np
import pytest

from vision.calibration import CalibrationError, HSVCalibration, HSVRange, auto_calibrate, threshold_bgr
from vision.synthetic import SyntheticGarment, synthetic_frame
from vision.table import TableRegion


@pytest.mark.parametrize("colour, size", [
    ((40, 40, 190), (720, 1280)),  # red: hue near 0/179
    ((170, 60, 40), (720, 1280)),  # blue
    ((60, 150, 50), (1080, 1920)),  # green, full HD
    ((235, 235, 235), (720, 1280)),  # white: hue carries nothing, saturation and value must do
])
def test_auto_calibration_recovers_the_flat_area_within_2_percent(colour, size):
    rng = np.random.default_rng(11)
    table = (165, 175, 180) if colour != (235, 235, 235) else (70, 80, 95)
    frame, truth = synthetic_frame(*size, SyntheticGarment(colour_bgr=colour, angle_deg=10), rng,
                                   table_bgr=table)
    calib, quality = auto_calibrate(frame, garment="shirt")
    assert calib.reference_area_px == pytest.approx(truth.sum(), rel=0.02)
    assert quality.ok, quality.warnings
    assert quality.table_accepted < 0.005 and quality.garment_accepted > 0.97
    if colour == (40, 40, 190):
        assert calib.ranges[0].wraps  # e.g. 174..6


def test_auto_calibration_in_a_polygon_region_ignores_what_lies_outside():
    rng = np.random.default_rng(2)
    frame, truth = synthetic_frame(720, 1280, SyntheticGarment(centre_frac=(0.45, 0.5)), rng)
    frame[:, 1150:] = (40, 40, 190)  # a red strip outside the table region
    region = TableRegion([(100, 40), (1100, 40), (1120, 690), (80, 680)], (1280, 720))
    calib, _ = auto_calibrate(frame, region)
    assert calib.region is region
    assert calib.reference_area_px == pytest.approx(truth.sum(), rel=0.02)


@pytest.mark.parametrize("shadow, expected", [(False, "poor garment/table separation"),
                                               (True, "touches the table region's border")])
def test_a_garment_coloured_like_the_table_warns(shadow, expected):
    rng = np.random.default_rng(4)
    frame, _ = synthetic_frame(720, 1280, SyntheticGarment(colour_bgr=(150, 165, 178)), rng, shadow=shadow)
    _, quality = auto_calibrate(frame)
    assert not quality.ok
    assert any(expected in w for w in quality.warnings), quality.warnings


def test_hue_wrap_accepts_both_ends_and_the_fast_path_agrees():
    hues = np.array([[175, 179, 0, 5, 10, 11, 90, 169]], np.uint8)
    hsv = np.stack([hues, np.full_like(hues, 200), np.full_like(hues, 200)], axis=2)
    r = HSVRange(170, 10, 50, 255, 50, 255)
    assert r.wraps
    assert (r.mask(hsv)[0] > 0).tolist() == [True, True, True, True, True, False, False, False]
    rng = np.random.default_rng(0)
    bgr = rng.integers(0, 256, (300, 300, 3), dtype=np.uint8)
    generic = r.mask(cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)) > 0
    fast = threshold_bgr(bgr, (r,)) > 0
    assert np.mean(generic != fast) < 0.01  # only pixels one hue step from an edge may differ
    h = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)[..., 0].astype(int)
    away = np.minimum(np.abs(h - 170), np.abs(h - 10)) >= 2
    assert np.array_equal(generic[away], fast[away])


@pytest.mark.parametrize("kwargs, message", [
    ({"h_lo": 180, "h_hi": 10}, r"HSVRange.h_lo must be an integer in 0..179"),
    ({"h_lo": 0, "h_hi": 10, "s_lo": 300}, r"HSVRange.s_lo must be an integer in 0..255"),
    ({"h_lo": 0, "h_hi": 10, "v_lo": 200, "v_hi": 100}, "v_lo 200 > v_hi 100"),
    ({"h_lo": 0.5, "h_hi": 10}, "h_lo must be an integer"),
])
def test_bad_manual_ranges_are_refused(kwargs, message):
    with pytest.raises(CalibrationError, match=message):
        HSVRange(**kwargs)


def test_plain_data_round_trip_and_unit_mismatch():
    region = TableRegion([(0, 0), (640, 0), (640, 480), (0, 480)], (640, 480), (1200.0, 900.0), 0.5)
    calib = HSVCalibration((HSVRange(170, 10, 80, 255, 40, 255), HSVRange(100, 120)), garment="towel",
                           reference_area_mm2=250_000.0, region=region, quality=42.0)
    again = HSVCalibration.from_dict(calib.to_dict())
    assert again.to_dict() == calib.to_dict()
    assert again.reference_area(region) == 250_000.0
    with pytest.raises(CalibrationError, match="no reference area in px but the region is not metric"):
        again.reference_area(TableRegion.whole_frame((640, 480)))
    with pytest.raises(CalibrationError, match="lacks field 'ranges'"):
        HSVCalibration.from_dict({"garment": "x"})
    with pytest.raises(CalibrationError, match="reference_area_px must be a positive area"):
        HSVCalibration((HSVRange(0, 10),), reference_area_px=-5.0)


@pytest.mark.parametrize("shadow", [False, True])
def test_a_flat_frame_without_a_garment_warns(shadow):
    rng = np.random.default_rng(5)
    frame, _ = synthetic_frame(360, 640, None, rng, shadow=shadow)
    _, quality = auto_calibrate(frame)
    assert not quality.ok and quality.touches_border
