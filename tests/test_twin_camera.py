"""The twin's overhead camera: known pixel areas, occlusion, geometry helpers, and vision's coverage of
rendered frames against the top-down ground truth."""

import numpy as np
import pytest

from console.backends import TWIN_CORNER_MARKERS_M, TWIN_TABLE_BOX_M
from robot.sim.camera import CameraConfig, OverheadCamera, TableMarker, ground_truth_coverage
from robot.sim.scene import Capsule, TwinScene, flat_grid
from vision.calibration import auto_calibrate
from vision.coverage import measure_coverage
from vision.table import TableRegion, detect_aruco

TABLE_BOX = np.array([[-0.9, 1.45], [0.9, 1.45], [0.9, -0.35], [-0.9, -0.35]])  # TL, TR, BR, BL from above


@pytest.fixture(scope="module")
def cam():
    return OverheadCamera()


def _folded(scene, y_fold, wrinkle_m=0.01, lift_m=0.006):
    """The part beyond y_fold folded back over the rest, with wrinkles (shading) across it."""
    v = scene.vertices_m.copy()
    beyond = v[:, 1] > y_fold
    v[beyond, 1] = 2 * y_fold - v[beyond, 1]
    v[beyond, 2] += lift_m
    v[:, 2] += wrinkle_m * (1 + np.sin(v[:, 0] * 40) * np.cos(v[:, 1] * 30))
    return TwinScene(v, scene.triangles, scene.rgb, scene.flat_area_m2, scene.occluders)


def _crumpled(scene, rng, amp_m=0.06):
    """Pulled in towards the centre unevenly and heaped up: a garment that landed badly."""
    v = scene.vertices_m.copy()
    c = v[:, :2].mean(axis=0)
    ang = np.arctan2(v[:, 1] - c[1], v[:, 0] - c[0])
    shrink = 0.75 + 0.15 * np.sin(3 * ang + rng.uniform(0, 6))
    v[:, :2] = c + (v[:, :2] - c) * shrink[:, None]
    v[:, 2] = 0.003 + amp_m * np.exp(-np.sum((v[:, :2] - c) ** 2, axis=1) / 0.02)
    return TwinScene(v, scene.triangles, scene.rgb, scene.flat_area_m2, scene.occluders)


def test_a_flat_rectangle_has_its_pixel_area(cam):
    scene = flat_grid(0.5, 0.7, 26, 36, centre_xy_m=(0.1, 0.6), z_m=0.002)
    depth = cam.config.position_m[2] - 0.002
    expected_px = scene.flat_area_m2 * (cam.intrinsics[0, 0] / depth) ** 2
    assert cam.garment_mask(scene).sum() == pytest.approx(expected_px, rel=0.02)
    calib, quality = auto_calibrate(cam.render(scene, np.random.default_rng(0)))
    assert quality.ok, quality.warnings
    assert calib.reference_area_px == pytest.approx(expected_px, rel=0.02)
    assert ground_truth_coverage(scene) == pytest.approx(1.0, abs=0.01)


def test_a_capsule_hides_what_it_covers(cam):
    scene = flat_grid(0.5, 0.7, 26, 36)
    arm = Capsule((0.0, 0.35, 0.6), (0.0, 0.75, 0.15), 0.05)
    occluded = TwinScene(scene.vertices_m, scene.triangles, scene.rgb, scene.flat_area_m2, (arm,))
    seen, hidden = cam.garment_mask(scene).sum(), cam.garment_mask(occluded).sum()
    assert hidden < 0.95 * seen
    frame = cam.render(occluded, np.random.default_rng(1))
    u, v = np.rint(cam.project(np.array([[0.0, 0.55, 0.375]]))[0][0]).astype(int)
    b, g, r = frame[v, u].astype(int)
    assert abs(r - g) < 25 and b > r  # blue-grey arm, not the red garment
    assert ground_truth_coverage(occluded, occluded=True) < ground_truth_coverage(occluded) - 0.03


def test_geometry_helpers_agree_and_the_view_covers_the_landing_area(cam):
    pts = np.array([[-0.8, -0.3], [0.8, -0.3], [0.8, 1.4], [-0.8, 1.4], [0.1, 0.6]])
    px = cam.table_to_pixel(pts)
    assert np.all((px >= 0) & (px <= [cam.config.width_px - 1, cam.config.height_px - 1]))
    assert cam.pixel_to_table(px) == pytest.approx(pts, abs=1e-9)
    h = np.column_stack([pts, np.ones(len(pts))]) @ cam.table_homography.T
    assert h[:, :2] / h[:, 2:] == pytest.approx(px, abs=1e-9)
    assert px[4, 1] < px[0, 1]  # further from the robot (+y) is higher in the image
    table = cam.table_polygon_px()
    assert np.all((table >= 0) & (table <= [cam.config.width_px - 1, cam.config.height_px - 1]))
    inside = cam.pixel_to_table(table)
    assert np.all(np.abs(inside[:, 0]) <= 1.0 - 0.02 + 1e-6)  # the floor beyond x = +-1 m is left out
    k = cam.intrinsics
    assert k[0, 0] == k[1, 1] and k[0, 2] == cam.config.width_px / 2


@pytest.mark.parametrize("rgb", [(0.8, 0.15, 0.1), (0.15, 0.35, 0.8), "per-vertex"])
def test_vision_agrees_with_ground_truth_within_two_points(cam, rgb):
    rng = np.random.default_rng(5)
    flat = flat_grid(0.55, 0.75, 28, 38, rgb=(0.2, 0.5, 0.25) if rgb == "per-vertex" else rgb)
    if rgb == "per-vertex":  # a print: the green varies from vertex to vertex
        tint = 1 + 0.1 * rng.standard_normal((flat.vertices_m.shape[0], 1))
        flat = TwinScene(flat.vertices_m, flat.triangles, np.clip(flat.rgb * tint, 0, 1), flat.flat_area_m2)
    region = TableRegion(cam.table_polygon_px(), (cam.config.width_px, cam.config.height_px))
    calib, quality = auto_calibrate(cam.render(flat, rng), region)
    assert quality.ok, quality.warnings
    scenes = [_folded(flat, y) for y in (0.9, 0.75, 0.6)] + [_crumpled(flat, rng)]
    for scene in scenes:
        truth = ground_truth_coverage(scene)
        measured = measure_coverage(cam.render(scene, rng), calib, region).coverage
        assert measured == pytest.approx(truth, abs=0.02), (truth, measured)
    assert min(ground_truth_coverage(s) for s in scenes) < 0.7  # the scenes span a real range


def test_occluded_frames_agree_with_the_cameras_own_truth(cam):
    rng = np.random.default_rng(6)
    flat = flat_grid(0.5, 0.7, 26, 36)
    calib, _ = auto_calibrate(cam.render(flat, rng))
    scene = _folded(flat, 0.8)
    arm = (Capsule((0.05, 0.3, 0.9), (0.0, 0.6, 0.2), 0.045),  # forearm down to the wrist
           Capsule((0.0, 0.6, 0.2), (0.0, 0.62, 0.08), 0.03))  # gripper
    scene = TwinScene(scene.vertices_m, scene.triangles, scene.rgb, scene.flat_area_m2, arm)
    seen_px = cam.garment_mask(scene).sum() / cam.garment_mask(flat).sum()
    measured = measure_coverage(cam.render(scene, rng), calib).coverage
    # Outline pixels half garment, half table are a coin toss for both: 1.5 points covers a long straight
    # fold edge that happens to split a pixel row in two.
    assert measured == pytest.approx(seen_px, abs=0.015)
    assert measured < ground_truth_coverage(scene) - 0.03


def test_a_tilted_camera_with_a_metric_region_measures_square_millimetres():
    cam = OverheadCamera(CameraConfig(position_m=(0.4, -0.3, 1.6), look_at_m=(0.0, 0.6, 0.0), vfov_deg=60))
    region = TableRegion(cam.table_to_pixel(TABLE_BOX), (cam.config.width_px, cam.config.height_px),
                         table_size_mm=(1800.0, 1800.0), px_per_mm=0.5)
    rng = np.random.default_rng(8)
    flat = flat_grid(0.5, 0.7, 26, 36, centre_xy_m=(0.0, 0.7))
    calib, _ = auto_calibrate(cam.render(flat, rng), region)
    assert calib.reference_area_mm2 == pytest.approx(flat.flat_area_m2 * 1e6, rel=0.02)
    moved = flat_grid(0.5, 0.7, 26, 36, centre_xy_m=(-0.3, 0.3))  # nearer the camera's foot: more pixels
    r = measure_coverage(cam.render(moved, rng), calib, region)
    assert r.unit == "mm2" and r.coverage == pytest.approx(1.0, abs=0.02)
    assert cam.garment_mask(moved).sum() > 1.1 * cam.garment_mask(flat).sum()


def test_rendering_is_deterministic_for_a_seed(cam):
    scene = _folded(flat_grid(0.5, 0.7, 26, 36), 0.8)
    a = cam.render(scene, np.random.default_rng(3))
    b = cam.render(scene, np.random.default_rng(3))
    c = cam.render(scene, np.random.default_rng(4))
    assert a.dtype == np.uint8 and a.shape == (720, 1280, 3)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    quiet = OverheadCamera(CameraConfig(noise_std=0.0))
    assert np.abs(c.astype(int) - quiet.render(scene, np.random.default_rng(0))).mean() < 3


def test_bad_scenes_and_configs_are_refused():
    v = np.zeros((4, 3))
    tris = np.array([[0, 1, 2]])
    with pytest.raises(ValueError, match="non-finite"):
        TwinScene(np.full((4, 3), np.nan), tris, np.array([0.5, 0.5, 0.5]), 1.0)
    with pytest.raises(ValueError, match=r"index vertices 0..7 but there are 4"):
        TwinScene(v, np.array([[0, 1, 7]]), np.array([0.5, 0.5, 0.5]), 1.0)
    with pytest.raises(ValueError, match="rgb must be"):
        TwinScene(v, tris, np.array([255, 0, 0]), 1.0)
    with pytest.raises(ValueError, match="flat_area_m2 must be positive"):
        TwinScene(v, tris, np.array([0.5, 0.5, 0.5]), 0.0)
    with pytest.raises(ValueError, match="radius_m must be positive"):
        Capsule((0, 0, 0), (0, 0, 1), -0.1)
    with pytest.raises(ValueError, match=r"outside 16x16\.\.3840x2160"):
        CameraConfig(width_px=7680, height_px=4320)
    with pytest.raises(ValueError, match="above the table"):
        CameraConfig(position_m=(0.0, 0.5, -1.0))


def test_corner_markers_are_found_where_they_lie_and_stay_outside_the_default_region():
    markers = tuple(TableMarker(i, xy) for i, xy in enumerate(TWIN_CORNER_MARKERS_M))
    cam = OverheadCamera(CameraConfig(markers=markers))
    rng = np.random.default_rng(9)
    flat = flat_grid(0.5, 0.7, 26, 36)
    frame = cam.render(flat, rng)
    search = detect_aruco(frame)
    assert search.complete, search.describe()
    truth = cam.table_to_pixel(np.array(TWIN_CORNER_MARKERS_M))
    for marker, centre in zip(search.corners, truth, strict=True):
        assert np.linalg.norm(marker.centre_px - centre) < 1.0
    size = (cam.config.width_px, cam.config.height_px)
    default = TableRegion(cam.table_to_pixel(TWIN_TABLE_BOX_M), size)
    outline = np.concatenate([m.corners_px for m in search.corners])
    assert not np.any(default.mask()[np.rint(outline[:, 1]).astype(int), np.rint(outline[:, 0]).astype(int)])
    plain = OverheadCamera(CameraConfig())
    assert np.array_equal(plain.render(flat, np.random.default_rng(1))[default.mask() > 0],
                          cam.render(flat, np.random.default_rng(1))[default.mask() > 0])  # same inside
    aruco = search.region()
    calib, quality = auto_calibrate(frame, aruco)
    assert quality.ok, quality.warnings
    assert measure_coverage(cam.render(_folded(flat, 0.75), rng), calib).coverage == pytest.approx(
        ground_truth_coverage(_folded(flat, 0.75)), abs=0.02)


def test_markers_that_cannot_be_printed_or_do_not_lie_on_the_table_are_refused():
    with pytest.raises(ValueError, match=r"marker id 60 is not in DICT_4X4_50 \(0..49\)"):
        CameraConfig(markers=(TableMarker(60, (0.0, 0.5)),))
    with pytest.raises(ValueError, match=r"marker 1 at \(1.2, 0.5\) does not lie on the table"):
        CameraConfig(markers=(TableMarker(1, (1.2, 0.5)),))
    with pytest.raises(ValueError, match="not an OpenCV ArUco dictionary"):
        CameraConfig(markers=(TableMarker(1, (0.0, 0.5)),), marker_dictionary="DICT_9X9")


def test_the_twin_camera_has_no_wall_clock_deadline_while_a_real_one_keeps_its_own(cam):
    """A twin frame that takes longer than the read's timeout to render (a busy CPU) is still the frame
    of the simulated moment; a real camera's source with the same slow grab still times out."""
    import time

    from core.protocols import CameraError
    from vision.camera import CallableSource, SimulatedSource

    scene = flat_grid(0.5, 0.7, 26, 36, centre_xy_m=(0.1, 0.6), z_m=0.002)

    def slow_render():
        time.sleep(0.3)  # longer than the 0.05 s deadline below
        return cam.render(scene, np.random.default_rng(3))

    twin = SimulatedSource(slow_render, name="twin overhead camera")
    np.testing.assert_array_equal(twin.read(timeout_s=0.05), cam.render(scene, np.random.default_rng(3)))
    real = CallableSource(slow_render, name="slow cam")
    with pytest.raises(CameraError, match=r"slow cam: no frame within 0\.05 s"):
        real.read(timeout_s=0.05)
    real.close()
    black = SimulatedSource(lambda: np.zeros((90, 120, 3), np.uint8), name="twin overhead camera")
    with pytest.raises(CameraError, match="twin overhead camera: black frame"):
        black.read()
    twin.close()
    with pytest.raises(CameraError, match="read after close"):
        twin.read()
