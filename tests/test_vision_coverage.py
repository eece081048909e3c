"""Coverage on synthetic frames of known area; the downsampled mask against full resolution; warnings,
flags and bad input; the CoverageSensor over a frame source."""

from dataclasses import replace

import cv2
import numpy as np
import pytest

from core.protocols import CameraError, CoverageReading, CoverageSensor
from vision.calibration import CalibrationError, HSVCalibration, HSVRange, auto_calibrate
from vision.camera import CallableSource
from vision.coverage import CameraCoverageSensor, CoverageSettings, mask_overlay, measure_coverage
from vision.synthetic import SyntheticGarment, synthetic_frame
from vision.table import TableRegion

H, W = 720, 1280
LAID = [SyntheticGarment(spread=s, angle_deg=a, centre_frac=c)
        for s, a, c in ((1.0, 25, (0.5, 0.5)), (0.6, -15, (0.4, 0.55)), (0.3, 60, (0.6, 0.45)))]


@pytest.fixture(scope="module")
def red():
    """A red garment (hue wrap-around), shadow band and noise, 720p: calibration and its flat truth."""
    rng = np.random.default_rng(21)
    flat, truth = synthetic_frame(H, W, SyntheticGarment(), rng)
    calib, quality = auto_calibrate(flat, garment="red shirt")
    assert quality.ok and calib.ranges[0].wraps
    return calib, int(truth.sum()), rng


def test_coverage_of_known_areas(red):
    calib, flat_px, rng = red
    for g in LAID:
        frame, truth = synthetic_frame(H, W, g, rng)
        r = measure_coverage(frame, calib)
        assert r.coverage == pytest.approx(truth.sum() / flat_px, abs=0.015)
        assert r.unit == "px" and r.warnings == ()
        assert r.over_reference == (r.coverage > 1.0)
        iou = np.logical_and(r.mask > 0, truth).sum() / np.logical_or(r.mask > 0, truth).sum()
        assert iou > 0.97


@pytest.mark.slow
@pytest.mark.parametrize("size", [(1080, 1920), (2160, 3840)])
def test_downsampled_mask_is_within_half_a_point_of_full_resolution(size):
    rng = np.random.default_rng(7)
    full = CoverageSettings(work_pixels=10**9)  # scale 1: every camera pixel
    flat, flat_truth = synthetic_frame(*size, SyntheticGarment(colour_bgr=(170, 60, 40)), rng)
    fast_cal, _ = auto_calibrate(flat)
    full_cal = replace(fast_cal, reference_area_px=measure_coverage(flat, fast_cal, settings=full).area)
    frame, truth = synthetic_frame(*size, replace(LAID[1], colour_bgr=(170, 60, 40)), rng)
    fast = measure_coverage(frame, fast_cal)
    slow = measure_coverage(frame, full_cal, settings=full)
    assert fast.segmentation.geometry.scale >= 2 and slow.segmentation.geometry.scale == 1
    assert slow.coverage == pytest.approx(truth.sum() / flat_truth.sum(), abs=0.015)
    assert abs(fast.coverage - slow.coverage) < 0.005


def test_a_garment_split_in_two_counts_both_pieces(red):
    calib, flat_px, rng = red
    frame, truth = synthetic_frame(H, W, LAID[0], rng, shadow=False)
    band = np.zeros(truth.shape, bool)
    band[:, 600:640] = True  # e.g. the arm lying across it, in the table's colour
    frame[band] = (165, 175, 180)
    r = measure_coverage(frame, calib)
    assert r.coverage == pytest.approx((truth & ~band).sum() / flat_px, abs=0.015)


def test_above_the_reference_is_flagged_not_clamped(red):
    calib, flat_px, rng = red
    frame, _ = synthetic_frame(H, W, SyntheticGarment(), rng)
    small_ref = replace(calib, reference_area_px=0.8 * flat_px)
    r = measure_coverage(frame, small_ref)
    assert r.over_reference and r.coverage > 1.2
    assert any("above the flat reference" in w for w in r.warnings)
    assert r.to_reading().over_reference


def test_touching_the_region_border_warns(red):
    calib, _, rng = red
    frame, _ = synthetic_frame(H, W, SyntheticGarment(centre_frac=(0.5, 0.5)), rng)
    region = TableRegion([(0, 0), (640, 0), (640, 720), (0, 720)], (W, H))  # cuts through the garment
    r = measure_coverage(frame, calib, region)
    assert any("touches the table region's border" in w for w in r.warnings)


def test_speckle_is_discarded_and_flagged_as_noise(red):
    calib, flat_px, rng = red
    frame, truth = synthetic_frame(H, W, LAID[1], rng, shadow=False)
    for x, y in rng.integers([0, 0], [W, H], (200, 2)):
        if not truth[max(y - 12, 0):y + 12, max(x - 12, 0):x + 12].any():
            cv2.circle(frame, (int(x), int(y)), int(rng.integers(2, 5)), (40, 40, 190), -1)  # red crumbs
    r = measure_coverage(frame, calib)
    assert any("noisy mask" in w for w in r.warnings)
    assert r.coverage == pytest.approx(truth.sum() / flat_px, abs=0.015)


def test_no_garment_reads_zero_with_a_warning(red):
    calib, _, rng = red
    frame, _ = synthetic_frame(H, W, None, rng)
    r = measure_coverage(frame, calib)
    assert r.coverage == 0.0 and "no garment pixels found in the table region" in r.warnings


def test_bad_input_gets_clear_errors(red):
    calib, _, rng = red
    with pytest.raises(ValueError, match="is empty"):
        measure_coverage(np.zeros((0, 0, 3), np.uint8), calib)
    with pytest.raises(ValueError, match="dtype uint8"):
        measure_coverage(np.zeros((H, W, 3), np.float64), calib)
    with pytest.raises(ValueError, match=r"shape \(H, W, 3\)"):
        measure_coverage(np.zeros((H, W), np.uint8), calib)
    with pytest.raises(CameraError, match="black frame"):
        measure_coverage(rng.integers(0, 5, (H, W, 3), dtype=np.uint8), calib)
    frame, _ = synthetic_frame(H, W, LAID[0], rng)
    everything = replace(calib, ranges=(HSVRange(0, 179, 0, 255, 0, 255),))
    with pytest.raises(CalibrationError, match="selects 100 % of the table region: its HSV ranges match"):
        measure_coverage(frame, everything)
    with pytest.raises(CalibrationError, match="no reference area in mm\\^2 but the region is metric"):
        measure_coverage(frame, calib, TableRegion([(0, 0), (W, 0), (W, H), (0, H)], (W, H), (1600.0, 900.0)))
    with pytest.raises(CalibrationError, match="no reference area in px"):
        measure_coverage(frame, HSVCalibration(calib.ranges))
    with pytest.raises(ValueError, match="frame is 640x360 but the table region was set on a 1280x720"):
        measure_coverage(np.full((360, 640, 3), 128, np.uint8), calib)


def test_overlay_tints_the_mask(red):
    calib, _, rng = red
    frame, _ = synthetic_frame(H, W, LAID[2], rng)
    r = measure_coverage(frame, calib)
    over = r.overlay()
    assert over.shape == frame.shape and over.dtype == np.uint8
    inside = r.mask > 0
    assert np.abs(over[inside].astype(int) - frame[inside]).mean() > 20
    far = np.zeros_like(inside)
    far[H // 2 - 50:H // 2 + 50, 20:60] = True
    assert not (far & inside).any() and np.array_equal(over[far], frame[far])
    # a session's stored frame and mask (PNG: lossless) give the picture the live measurement gave
    _, png = cv2.imencode(".png", r.mask)
    stored = cv2.imdecode(png, cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(mask_overlay(frame, stored, f"{100 * r.coverage:.1f} %"), over)
    with pytest.raises(ValueError, match="mask is 640x360 but the frame is 1280x720"):
        mask_overlay(frame, stored[::2, ::2])


def test_camera_coverage_sensor_over_a_callable_source(red):
    calib, flat_px, rng = red
    frames = iter([synthetic_frame(H, W, g, rng) for g in LAID[:2]])
    truths = []

    def grab():
        frame, truth = next(frames)
        truths.append(truth)
        return frame

    sensor = CameraCoverageSensor(CallableSource(grab, name="twin"), calib)
    assert isinstance(sensor, CoverageSensor)
    for _ in range(2):
        reading = sensor.measure()
        assert isinstance(reading, CoverageReading)
        assert reading.coverage == pytest.approx(truths[-1].sum() / flat_px, abs=0.015)
        assert reading.frame.shape == (H, W, 3) and reading.mask.shape == (H, W)
        assert set(np.unique(reading.mask)) <= {0, 255}
    assert sensor.last_result is not None
    dark = CameraCoverageSensor(CallableSource(lambda: np.zeros((H, W, 3), np.uint8), name="cam0"), calib)
    with pytest.raises(CameraError, match="cam0: black frame"):
        dark.measure()


def test_the_bench_baseline_measures_the_same_thing(red):
    from vision.bench import naive_coverage

    calib, flat_px, rng = red
    frame, truth = synthetic_frame(H, W, LAID[1], rng, shadow=False)
    assert naive_coverage(frame, calib) == pytest.approx(truth.sum() / flat_px, abs=0.015)
