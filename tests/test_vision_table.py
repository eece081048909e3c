"""Table region: the three ways to set it (rectangle, polygon, ArUco markers found in the frame), metric
rectification round trip, masks, plain data and its round trip through a stored calibration, bad input."""

import cv2
import numpy as np
import pytest

from sessions.store import Store
from vision.calibration import HSVCalibration, HSVRange
from vision.coverage import measure_coverage
from vision.table import ArucoSpec, RegionError, TableRegion, detect_aruco, draw_region

TABLE_MM = (900.0, 600.0)  # between the marker centres
OFFSET = 100  # canvas px (= mm) from the canvas corner to the top-left marker centre
RED = HSVCalibration(ranges=(HSVRange(170, 10, 100, 255, 60, 255),), garment="red")


def _canvas():
    """Top-down table at 1 px/mm with markers 0..3 at TL, TR, BR, BL and a red garment of known area."""
    w, h = int(TABLE_MM[0]) + 2 * OFFSET, int(TABLE_MM[1]) + 2 * OFFSET
    canvas = np.full((h, w, 3), (200, 205, 210), np.uint8)
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    centres = [(OFFSET, OFFSET), (w - OFFSET, OFFSET), (w - OFFSET, h - OFFSET), (OFFSET, h - OFFSET)]
    for i, (cx, cy) in enumerate(centres):
        marker = cv2.cvtColor(cv2.aruco.generateImageMarker(d, i, 60), cv2.COLOR_GRAY2BGR)
        canvas[cy - 50:cy + 50, cx - 50:cx + 50] = 255  # quiet zone
        canvas[cy - 30:cy + 30, cx - 30:cx + 30] = marker
    garment = np.zeros((h, w), np.uint8)
    poly = np.array([(350, 250), (700, 230), (760, 520), (520, 600), (330, 480)], np.int32)
    cv2.fillPoly(garment, [poly], 255)
    canvas[garment > 0] = (30, 30, 200)
    return canvas, int(cv2.countNonZero(garment))


def _view(canvas, quad):
    """The canvas seen by a camera: its corners land on ``quad`` in a 1600x1200 frame."""
    h, w = canvas.shape[:2]
    H = cv2.getPerspectiveTransform(np.float32([(0, 0), (w, 0), (w, h), (0, h)]), np.float32(quad))
    return cv2.warpPerspective(canvas, H, (1600, 1200), flags=cv2.INTER_LINEAR, borderValue=(90, 90, 90)), H


POSES = [
    [(150, 120), (1450, 180), (1380, 1100), (220, 1050)],  # mild perspective
    [(300, 300), (1300, 250), (1550, 1150), (80, 1100)],  # stronger tilt, different scale
]


@pytest.mark.parametrize("quad", POSES)
def test_aruco_rectification_round_trip(quad):
    canvas, _ = _canvas()
    frame, H_true = _view(canvas, quad)
    region = TableRegion.from_aruco(frame, table_size_mm=TABLE_MM, px_per_mm=1.0)
    rng = np.random.default_rng(0)
    pts = rng.uniform([OFFSET, OFFSET], [OFFSET + TABLE_MM[0], OFFSET + TABLE_MM[1]], (50, 2))
    cam = cv2.perspectiveTransform(pts[None], H_true)[0]
    back = cv2.perspectiveTransform(cam[None], region.homography)[0]
    assert np.max(np.linalg.norm(back - (pts - OFFSET), axis=1)) < 1.5  # mm
    top = region.rectify(frame)
    assert top.shape[:2] == (600, 900)


def test_metric_area_is_preserved_when_the_camera_moves():
    canvas, true_mm2 = _canvas()
    calib = HSVCalibration(ranges=RED.ranges, garment="red", reference_area_mm2=float(true_mm2),
                           reference_area_px=float(true_mm2))
    metric, plain = [], []
    for quad in POSES:
        frame, _ = _view(canvas, quad)
        region = TableRegion.from_aruco(frame, table_size_mm=TABLE_MM)
        metric.append(measure_coverage(frame, calib, region).coverage)
        plain_region = TableRegion(region.polygon_px, region.frame_size)
        plain.append(measure_coverage(frame, calib, plain_region).area)
    assert all(abs(c - 1.0) < 0.015 for c in metric), metric
    assert abs(plain[0] / plain[1] - 1) > 0.1  # pixel counts alone would not be comparable across poses


def test_polygon_mask_and_plain_data_round_trip():
    region = TableRegion([(10, 10), (90, 12), (85, 70), (12, 65)], (100, 80))
    m = region.mask()
    assert m.shape == (80, 100) and m[40, 50] == 255 and m[2, 2] == 0
    assert abs(cv2.countNonZero(m) - 78 * 56) < 0.1 * 78 * 56
    again = TableRegion.from_dict(region.to_dict())
    assert again.key() == region.key() and not again.metric
    metric = TableRegion([(0, 0), (100, 0), (100, 80), (0, 80)], (100, 80), (1000.0, 800.0), 0.1)
    assert TableRegion.from_dict(metric.to_dict()).homography == pytest.approx(metric.homography)
    assert metric.area_weights(np.array([5.0]), np.array([5.0]))[0, 0] == pytest.approx(100.0)  # mm^2/px


def test_bad_regions_are_refused_clearly():
    with pytest.raises(RegionError, match=r"\(K>=3, 2\)"):
        TableRegion([(0, 0), (1, 1)], (100, 100))
    with pytest.raises(RegionError, match="degenerate"):
        TableRegion([(0, 0), (50, 50), (100, 100)], (100, 100))
    with pytest.raises(RegionError, match="exactly 4 corners"):
        TableRegion([(0, 0), (50, 0), (60, 50), (30, 80), (0, 50)], (100, 100), (500.0, 500.0))
    blank = np.full((300, 400, 3), 200, np.uint8)
    with pytest.raises(RegionError, match=r"ArUco markers \[0, 1, 2, 3\] \(DICT_4X4_50\) not found"):
        TableRegion.from_aruco(blank)
    with pytest.raises(RegionError, match="unknown ArUco dictionary"):
        TableRegion.from_aruco(blank, dictionary="DICT_9X9")
    region = TableRegion.whole_frame((400, 300))
    with pytest.raises(RegionError, match="frame is 200x100 but the table region was set on a 400x300"):
        region.check_frame(np.zeros((100, 200, 3), np.uint8))
    with pytest.raises(RegionError, match="lacks field 'frame_size'"):
        TableRegion.from_dict({"polygon_px": [[0, 0], [10, 0], [10, 10]]})


def test_aruco_detection_says_where_each_marker_is_and_which_are_missing():
    canvas, _ = _canvas()
    frame, H_true = _view(canvas, POSES[0])
    search = detect_aruco(frame)
    assert search.complete and search.missing == ()
    h, w = canvas.shape[:2]
    centres = [(OFFSET, OFFSET), (w - OFFSET, OFFSET), (w - OFFSET, h - OFFSET), (OFFSET, h - OFFSET)]
    truth = cv2.perspectiveTransform(np.float64([centres]), H_true)[0]
    for marker, centre in zip(search.corners, truth, strict=True):
        assert np.linalg.norm(marker.centre_px - centre) < 1.0
        assert marker.corners_px.shape == (4, 2)  # the outline the console draws
        assert cv2.pointPolygonTest(marker.corners_px.astype(np.float32), tuple(centre), False) > 0
    region = search.region()
    assert region.kind == "aruco" and region.aruco == ArucoSpec()
    assert "top-left #0 found" in search.describe()

    hidden = canvas.copy()
    hidden[h - OFFSET - 50:h - OFFSET + 50, w - OFFSET - 50:w - OFFSET + 50] = (30, 30, 200)  # cloth over #2
    search = detect_aruco(_view(hidden, POSES[0])[0])
    assert search.missing == (2,) and search.corners[2] is None and not search.complete
    assert "bottom-right #2 MISSING" in search.describe()
    with pytest.raises(RegionError, match=r"markers \[2\] \(DICT_4X4_50\) not found; found \[0, 1, 3\]"):
        search.region()
    other = detect_aruco(frame, ArucoSpec(marker_ids=(3, 2, 1, 0)))  # taped the other way round
    assert np.allclose(other.region().polygon_px, region.polygon_px[::-1])


def test_rectangle_polygon_and_aruco_regions_keep_their_kind_through_a_stored_calibration(tmp_path):
    canvas, true_px = _canvas()
    rect = TableRegion.rectangle(20, 20, canvas.shape[1] - 20, canvas.shape[0] - 20,
                                 (canvas.shape[1], canvas.shape[0]))
    poly = rect.with_polygon([(20, 20), (canvas.shape[1] - 20, 40), (canvas.shape[1] - 40, 600), (30, 650),
                              (10, 300)])
    aruco = TableRegion.from_aruco(canvas)
    assert (rect.kind, poly.kind, aruco.kind) == ("rectangle", "polygon", "aruco")
    assert TableRegion.whole_frame((400, 300)).kind == "rectangle"
    assert aruco.with_polygon(aruco.polygon_px + np.array([[5, 0], [0, 0], [0, 0], [0, 0]])).kind == "polygon"
    with Store(tmp_path / "lab.sqlite") as store:
        store.add_garment("red", "towel")
        for region in (rect, poly, aruco):
            calib = HSVCalibration(RED.ranges, "red", reference_area_px=float(true_px), region=region)
            store.add_calibration("red", calib, table_region=region)
            stored = store.latest_calibration("red")
            again = TableRegion.from_dict(stored.table_region)
            assert (again.kind, again.aruco, again.key()) == (region.kind, region.aruco, region.key())
            back = HSVCalibration.from_dict(stored.data)
            assert back.region.kind == region.kind
            # coverage measures inside the stored region: the garment lies wholly inside all three
            assert measure_coverage(canvas, back).coverage == pytest.approx(1.0, abs=0.01)
    cut = TableRegion.rectangle(0, 0, 500, canvas.shape[0], (canvas.shape[1], canvas.shape[0]))
    half = measure_coverage(canvas, HSVCalibration(RED.ranges, "red", float(true_px), region=cut))
    assert 0.2 < half.coverage < 0.8  # a region through the garment measures only its part


def test_region_data_stored_before_regions_had_a_kind_reads_as_a_polygon():
    old = {"polygon_px": [[0, 0], [100, 0], [100, 80], [0, 80]], "frame_size": [100, 80],
           "table_size_mm": None, "px_per_mm": 1.0}
    region = TableRegion.from_dict(old)
    assert region.kind == "polygon" and region.aruco is None


def test_regions_set_wrongly_are_refused_naming_the_problem():
    with pytest.raises(RegionError, match="edge from corner 2 to 3 crosses the edge from corner 4 to 1"):
        TableRegion([(0, 0), (100, 0), (0, 100), (100, 100)], (200, 200))  # TL, TR, BL, BR: a bow-tie
    with pytest.raises(RegionError, match=r"must lie inside the 200x100 frame"):
        TableRegion.rectangle(10, 10, 250, 90, (200, 100))
    with pytest.raises(RegionError, match="axis-aligned box"):
        TableRegion([(0, 0), (100, 5), (100, 100), (0, 100)], (200, 200), kind="rectangle")
    with pytest.raises(RegionError, match="kind must be one of rectangle, polygon, aruco"):
        TableRegion([(0, 0), (100, 0), (100, 100)], (200, 200), kind="circle")
    with pytest.raises(RegionError, match="names the markers"):
        TableRegion([(0, 0), (100, 0), (100, 100)], (200, 200), kind="aruco")
    with pytest.raises(RegionError, match="4 distinct ids"):
        ArucoSpec(marker_ids=(0, 1, 1, 2))


def test_the_region_and_the_markers_found_are_drawn_where_they_lie():
    canvas, _ = _canvas()
    frame, _ = _view(canvas, POSES[0])
    search = detect_aruco(frame)
    region = search.region()
    drawn = draw_region(frame, region.polygon_px, markers=[m for m in search.corners if m], selected=2,
                        thickness_px=6)
    assert drawn.shape == frame.shape and not np.array_equal(drawn, frame)
    x, y = np.round(region.polygon_px[2]).astype(int)
    assert tuple(drawn[y, x]) == (0, 0, 255)  # the selected corner, red
    x, y = np.round(region.polygon_px[0]).astype(int)
    assert tuple(drawn[y, x]) == (0, 255, 0)  # another corner, green
    mid = np.round(search.corners[1].corners_px[:2].mean(axis=0)).astype(int)  # on marker 1's outline
    assert tuple(drawn[mid[1], mid[0]]) == (0, 200, 255)
    far = (slice(5, 40), slice(5, 40))  # nothing drawn far from the region and markers
    assert np.array_equal(drawn[far], frame[far])
