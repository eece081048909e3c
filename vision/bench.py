"""``flinglab bench vision``: coverage speed on synthetic 4K and full-HD frames, against a naive
full-resolution baseline timed in the same run, and the accuracy the speed costs.

Baseline: what one writes first -- ``cvtColor`` to HSV, ``inRange`` (two and an OR for a red range
that wraps), ``connectedComponentsWithStats`` and the largest blob's area, all at full resolution
over the whole frame.  ``measure_coverage`` does more (region, morphology, piece selection,
warnings) and is still timed whole.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import cv2
import numpy as np

from core.timing import time_calls
from vision.calibration import HSVCalibration, auto_calibrate
from vision.coverage import CoverageSettings, measure_coverage
from vision.synthetic import SyntheticGarment, synthetic_frame

SIZES = {"3840x2160": (2160, 3840, 15.0), "1920x1080": (1080, 1920, 4.0)}  # height, width, target ms
GARMENTS = {"blue": (170, 60, 40), "red (hue wraps)": (40, 40, 190)}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeat", type=int, default=40, help="timed calls per case (default 40)")
    parser.add_argument("--threads", type=int, default=None,
                        help="cv2.setNumThreads before timing (default: OpenCV's own choice)")


def naive_coverage(frame: np.ndarray, calibration: HSVCalibration) -> float:
    hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
    mask = calibration.ranges[0].mask(hsv)
    n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    largest = float(stats[1:, cv2.CC_STAT_AREA].max()) if n > 1 else 0.0
    return largest / float(calibration.reference_area_px)


def _ms(summary: dict[str, float]) -> dict[str, float]:
    return {"median_ms": summary["median_us"] / 1e3, "p99_ms": summary["p99_us"] / 1e3, "n": summary["n"]}


def run(args: argparse.Namespace) -> dict:
    repeat = getattr(args, "repeat", 40)
    threads = getattr(args, "threads", None)
    if threads is not None:
        cv2.setNumThreads(threads)
    full = CoverageSettings(work_pixels=10**9)
    out: dict = {"opencv": cv2.__version__, "opencv_threads": cv2.getNumThreads(), "repeat": repeat,
                 "frames": {}}
    for name, (h, w, target_ms) in SIZES.items():
        per: dict = {}
        for garment, colour in GARMENTS.items():
            rng = np.random.default_rng(0)
            flat, flat_truth = synthetic_frame(h, w, SyntheticGarment(colour_bgr=colour), rng)
            calib, _ = auto_calibrate(flat)
            laid = SyntheticGarment(colour_bgr=colour, spread=0.6, angle_deg=-15, centre_frac=(0.4, 0.55))
            frame, truth = synthetic_frame(h, w, laid, rng)
            result = measure_coverage(frame, calib)
            full_calib = replace(calib, reference_area_px=measure_coverage(flat, calib, settings=full).area)
            fast = _ms(time_calls(lambda f=frame, c=calib: measure_coverage(f, c), repeat=repeat))
            base = _ms(time_calls(lambda f=frame, c=calib: naive_coverage(f, c), repeat=repeat))
            per[garment] = {
                "coverage": fast,
                "baseline_full_res": base,
                "speedup_median": base["median_ms"] / fast["median_ms"],
                "target_median_ms": target_ms,
                "meets_target": fast["median_ms"] <= target_ms,
                "working_scale": result.segmentation.geometry.scale,
                "coverage_measured": result.coverage,
                "coverage_full_res_pipeline": measure_coverage(frame, full_calib, settings=full).coverage,
                "coverage_naive": naive_coverage(frame, calib),
                "coverage_true": float(truth.sum() / flat_truth.sum()),
            }
        out["frames"][name] = per
    return out
