"""The twin's overhead camera: a calibrated pinhole above the table rendering BGR frames of the scene.

Rendering, chosen for speed on two cores (no OpenGL here): the table is a fixed background image
(computed once per camera: each pixel's ray meets the table plane, where a world-fixed texture is
sampled, so a moved camera sees the same table); garment triangles are painted far-to-near (painter's
order by camera depth: the top layer of a folded garment wins) with ``cv2.fillConvexPoly`` at 1/16 px
sub-pixel precision, each shaded by Lambert's law from its normal (two-sided: cloth has no back);
the arm's capsules are painted last, over what they cover (the arm is above the garment it hides).
All of it on a canvas ``supersample`` times finer, box-filtered down, so outline pixels mix garment
and table as a real sensor's do, and the rasteriser's habit of filling every pixel an edge touches
(+0.5 canvas px around each outline) shrinks in output pixels.  Then Gaussian sensor noise, drawn
from a fixed noise tile at a random offset per frame (generating millions of normals per frame would
cost more than the rest of the render).

Printed ArUco markers lying on the table (``CameraConfig.markers``, none by default) are part of the
table's background image, warped through the same table-plane homography, so the vision code that finds
a real table's corner markers can be tried on twin frames.

``ground_truth_coverage`` is independent of the camera: the garment's triangles projected straight
down onto a 1 mm grid, their union's area (overlapping layers counted once) over the flat area.
``OverheadCamera.garment_mask`` is the camera's noise-free truth: which pixels show garment.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from robot.sim.scene import TwinScene

_SHIFT = 4  # fillPoly fractional bits: 1/16 px
_ARM_RGB = (0.62, 0.66, 0.72)  # UR light blue-grey
_PAPER, _INK = 0.93, 0.08  # reflectance of a printed marker's white and black


@dataclass(frozen=True)
class TableMarker:
    """A printed ArUco marker lying flat on the table: its id, its centre on the table (m) and the side of
    its black square (m); a white quiet zone one module wide surrounds it, as printed markers have."""

    marker_id: int
    centre_xy_m: tuple[float, float]
    side_m: float = 0.07


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole pose and optics, table appearance and sensor noise.

    Default: 1.9 m above (0, 0.55) looking straight down, image up = world +y (away from the robot),
    vertical field of view 51 deg, which sees y in about [-0.36, 1.46] m and x in about [-1.6, 1.6] m.
    """

    width_px: int = 1280
    height_px: int = 720
    position_m: tuple[float, float, float] = (0.0, 0.55, 1.9)
    look_at_m: tuple[float, float, float] = (0.0, 0.55, 0.0)
    up_hint: tuple[float, float, float] = (0.0, 1.0, 0.0)  # world direction that points up in the image
    vfov_deg: float = 51.0
    table_rgb: tuple[float, float, float] = (0.70, 0.69, 0.66)
    table_x_m: tuple[float, float] = (-1.0, 1.0)
    table_y_m: tuple[float, float] = (-0.45, 1.6)
    floor_rgb: tuple[float, float, float] = (0.22, 0.22, 0.24)
    texture_std: float = 5.0  # grey levels, low-frequency blotches of the table top
    light_dir: tuple[float, float, float] = (0.3, -0.4, 1.0)  # towards the light
    ambient: float = 0.45
    diffuse: float = 0.55
    noise_std: float = 2.0  # grey levels
    seed: int = 0
    supersample: int = 0  # render this many times finer and box-filter down; 0: 2 up to 1280 px wide,
    # else 1 (the pixels are small enough already, and a 4K canvas at 2x would be 100 MB)
    markers: tuple[TableMarker, ...] = ()
    marker_dictionary: str = "DICT_4X4_50"  # an OpenCV ArUco dictionary name

    def __post_init__(self) -> None:
        if not (16 <= self.width_px <= 3840 and 16 <= self.height_px <= 2160):
            raise ValueError(f"CameraConfig resolution {self.width_px}x{self.height_px} is outside "
                             "16x16..3840x2160")
        if not 5.0 <= self.vfov_deg <= 150.0:
            raise ValueError(f"CameraConfig.vfov_deg must be in 5..150, got {self.vfov_deg}")
        if self.position_m[2] <= 0:
            raise ValueError(f"CameraConfig.position_m must be above the table (z > 0), "
                             f"got {self.position_m}")
        if self.supersample not in (0, 1, 2, 3, 4):
            raise ValueError(f"CameraConfig.supersample must be 0 (auto) or 1..4, got {self.supersample}")
        if self.noise_std < 0 or self.texture_std < 0:
            raise ValueError("CameraConfig.noise_std and texture_std must be >= 0")
        if self.markers:
            if not hasattr(cv2.aruco, self.marker_dictionary):
                raise ValueError(f"CameraConfig.marker_dictionary {self.marker_dictionary!r} is not an "
                                 "OpenCV ArUco dictionary")
            size = _dictionary(self.marker_dictionary).bytesList.shape[0]
            for m in self.markers:
                (x, y), half = m.centre_xy_m, m.side_m / 2
                if not 0 <= m.marker_id < size:
                    raise ValueError(f"marker id {m.marker_id} is not in {self.marker_dictionary} "
                                     f"(0..{size - 1})")
                if not m.side_m > 0:
                    raise ValueError(f"marker {m.marker_id}: side_m must be > 0, got {m.side_m}")
                if not (self.table_x_m[0] <= x - half and x + half <= self.table_x_m[1]
                        and self.table_y_m[0] <= y - half and y + half <= self.table_y_m[1]):
                    raise ValueError(f"marker {m.marker_id} at {m.centre_xy_m} does not lie on the table")


class OverheadCamera:
    def __init__(self, config: CameraConfig | None = None):
        self.config = c = config or CameraConfig()
        pos, at = np.asarray(c.position_m, float), np.asarray(c.look_at_m, float)
        z = at - pos
        if np.linalg.norm(z) < 1e-6:
            raise ValueError("CameraConfig.look_at_m equals position_m")
        z /= np.linalg.norm(z)
        up = np.asarray(c.up_hint, float)
        y = -(up - up.dot(z) * z)  # image y points down
        if np.linalg.norm(y) < 1e-6:
            raise ValueError("CameraConfig.up_hint is parallel to the viewing direction")
        y /= np.linalg.norm(y)
        x = np.cross(y, z)
        self.R = np.stack([x, y, z])  # world -> camera rotation (rows: camera axes in world)
        self.t = -self.R @ pos
        f = (c.height_px / 2) / np.tan(np.deg2rad(c.vfov_deg) / 2)
        self.K = np.array([[f, 0, c.width_px / 2], [0, f, c.height_px / 2], [0, 0, 1.0]])
        self._light = np.asarray(c.light_dir, float) / np.linalg.norm(c.light_dir)
        self.ss = c.supersample or (2 if c.width_px <= 1280 else 1)
        # output pixel (centre convention) -> supersampled canvas pixel
        half = (self.ss - 1) / 2
        self._to_ss = np.array([[self.ss, 0, half], [0, self.ss, half], [0, 0, 1.0]])

    # -- geometry --------------------------------------------------------------------------------

    @property
    def intrinsics(self) -> np.ndarray:
        """3x3 K (pixels), principal point at the image centre; pixel centres at integer coordinates."""
        return self.K.copy()

    def project(self, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) pixel coordinates and (N,) depths in metres of world points (N, 3)."""
        pc = np.asarray(points_m, float) @ self.R.T + self.t
        depth = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (pc[:, :2] / depth[:, None]) * np.diag(self.K)[:2] + self.K[:2, 2] - 0.5
        return uv, depth

    @property
    def table_homography(self) -> np.ndarray:
        """3x3 map from table-plane points (x_m, y_m, 1) to pixels (u, v, 1), up to scale."""
        H = self.K @ np.column_stack([self.R[:, 0], self.R[:, 1], self.t])
        return np.array([[1, 0, -0.5], [0, 1, -0.5], [0, 0, 1.0]]) @ H

    def table_to_pixel(self, points_xy_m: np.ndarray) -> np.ndarray:
        """(N, 2) pixel coordinates of table points (N, 2) in metres."""
        p = np.asarray(points_xy_m, float).reshape(-1, 2)
        return self.project(np.column_stack([p, np.zeros(len(p))]))[0]

    def pixel_to_table(self, points_px: np.ndarray) -> np.ndarray:
        """(N, 2) table-plane points in metres seen at pixels (N, 2)."""
        p = np.asarray(points_px, float).reshape(-1, 2)
        q = np.column_stack([p, np.ones(len(p))]) @ np.linalg.inv(self.table_homography).T
        return q[:, :2] / q[:, 2:]

    def table_polygon_px(self, inset_m: float = 0.02) -> np.ndarray:
        """The visible part of the table top (inset by ``inset_m``) as a convex pixel polygon: the region
        to hand to vision's ``TableRegion`` for twin frames."""
        c = self.config
        (x0, x1), (y0, y1) = c.table_x_m, c.table_y_m
        table = self.table_to_pixel(np.array([[x0 + inset_m, y1 - inset_m], [x1 - inset_m, y1 - inset_m],
                                              [x1 - inset_m, y0 + inset_m], [x0 + inset_m, y0 + inset_m]]))
        w, h = c.width_px - 1, c.height_px - 1
        frame = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float32)
        area, poly = cv2.intersectConvexConvex(table.astype(np.float32), frame)
        if area <= 0 or poly is None:
            raise ValueError("the table is not in the camera's view")
        return poly.reshape(-1, 2).astype(np.float64)

    # -- rendering -------------------------------------------------------------------------------

    def prepare(self) -> None:
        """Build the static table image now (about half a second), so that the first frame, which a
        camera read waits for with a timeout, does not pay it."""
        _ = self._background, self._noise

    @cached_property
    def _background(self) -> np.ndarray:
        c = self.config
        rng = np.random.default_rng(c.seed)
        res = 0.01  # texture cells of 1 cm, smoothed to blotches of a few cm, fixed in the world
        (x0, x1), (y0, y1) = c.table_x_m, c.table_y_m
        tex = rng.normal(0.0, 1.0, (int((y1 - y0) / res) + 2, int((x1 - x0) / res) + 2)).astype(np.float32)
        tex = cv2.GaussianBlur(tex, (0, 0), 2.5)
        tex *= c.texture_std / max(float(tex.std()), 1e-6)
        # Texture cell (i, j) -> table point (x0 + j res, y0 + i res) -> pixel: one perspective warp.
        to_px = self._to_ss @ self.table_homography @ np.array([[res, 0, x0], [0, res, y0], [0, 0, 1.0]])
        size = (c.width_px * self.ss, c.height_px * self.ss)
        blotch = cv2.warpPerspective(tex, to_px, size, flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_REPLICATE)
        table = np.ones(tex.shape, np.uint8)
        on_table = cv2.warpPerspective(table, to_px, size, flags=cv2.INTER_NEAREST) > 0
        img = np.empty((size[1], size[0], 3), np.float32)
        for ch in range(3):  # BGR from RGB
            img[..., ch] = np.where(on_table, 255 * c.table_rgb[2 - ch] + blotch, 255 * c.floor_rgb[2 - ch])
        for marker in c.markers:
            self._paint_marker(img, marker)
        return np.clip(img, 0, 255).astype(np.uint8)

    def _paint_marker(self, img: np.ndarray, marker: TableMarker) -> None:
        """Warp the marker's printed image (quiet zone included) onto the canvas through the table plane;
        image rows run towards -y, as the camera sees the table (image up = +y)."""
        d = _dictionary(self.config.marker_dictionary)
        modules = d.markerSize + 2  # the data bits and the black border
        module_px = 16
        printed = cv2.aruco.generateImageMarker(d, marker.marker_id, modules * module_px)
        printed = cv2.copyMakeBorder(printed, module_px, module_px, module_px, module_px, cv2.BORDER_CONSTANT,
                                     value=255)
        side_px = printed.shape[0]
        res = marker.side_m / (modules * module_px)  # m per printed pixel
        half = res * side_px / 2
        x, y = marker.centre_xy_m
        # printed pixel centre (j, i) -> table point (x - half + (j + 0.5) res, y + half - (i + 0.5) res)
        to_table = np.array([[res, 0, x - half + res / 2], [0, -res, y + half - res / 2], [0, 0, 1.0]])
        to_px = self._to_ss @ self.table_homography @ to_table
        corners = np.array([[0, 0], [side_px, 0], [side_px, side_px], [0, side_px]], np.float64) - 0.5
        uv = cv2.perspectiveTransform(corners[None], to_px)[0]
        x0, y0 = np.maximum(np.floor(uv.min(axis=0)).astype(int) - 1, 0)
        x1, y1 = np.minimum(np.ceil(uv.max(axis=0)).astype(int) + 2, [img.shape[1], img.shape[0]])
        if x1 <= x0 or y1 <= y0:
            return  # out of view
        to_roi = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1.0]]) @ to_px  # warp only the marker's box
        size = (int(x1 - x0), int(y1 - y0))
        ink = cv2.warpPerspective(printed.astype(np.float32) / 255, to_roi, size, flags=cv2.INTER_LINEAR)
        inside = cv2.warpPerspective(np.ones(printed.shape, np.uint8), to_roi, size,
                                     flags=cv2.INTER_NEAREST) > 0
        roi = img[y0:y1, x0:x1]
        roi[inside] = (255 * (_INK + (_PAPER - _INK) * ink[inside]))[:, None]

    @cached_property
    def _noise(self) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        rng = np.random.default_rng(c.seed + 1)
        pad = 64
        n = rng.standard_normal((c.height_px + pad, c.width_px + pad, 3), dtype=np.float32) * c.noise_std
        n = np.rint(n).clip(-127, 127)
        return np.maximum(n, 0).astype(np.uint8), np.maximum(-n, 0).astype(np.uint8)

    def _garment_polys(self, scene: TwinScene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Triangles in painter's order: (M', 3, 2) int canvas points << _SHIFT, their order, depths."""
        uv, depth = self.project(scene.vertices_m)
        uv = uv * self.ss + (self.ss - 1) / 2
        tri = scene.triangles
        visible = np.all(depth[tri] > 1e-3, axis=1)
        order = np.flatnonzero(visible)
        order = order[np.argsort(-depth[tri[order]].mean(axis=1), kind="stable")]
        pts = np.rint(uv[tri[order]] * (1 << _SHIFT)).astype(np.int32)
        return pts, order, depth

    def _shade(self, scene: TwinScene, order: np.ndarray) -> np.ndarray:
        v = scene.vertices_m[scene.triangles[order]]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        lam = self.config.ambient + self.config.diffuse * np.abs(n @ self._light)
        rgb = scene.triangle_rgb()[order] * lam[:, None]
        return np.clip(255 * rgb[:, ::-1], 0, 255).round().astype(np.int32)  # BGR

    def _paint_capsules(self, img: np.ndarray, scene: TwinScene, colour) -> None:
        """Paint the capsules far to near, each as its two end discs and the quad between them."""
        f = self.K[0, 0] * self.ss
        caps = []
        for cap in scene.occluders:
            uv, d = self.project(np.stack([cap.p0_m, cap.p1_m]))
            if np.all(d > 1e-3):
                caps.append((float(d.mean()), uv * self.ss + (self.ss - 1) / 2, f * cap.radius_m / d))
        for _, uv, r in sorted(caps, key=lambda e: -e[0]):
            _paint_capsule(img, uv[0], uv[1], r[0], r[1], colour)

    def render(self, scene: TwinScene, rng: np.random.Generator) -> np.ndarray:
        """BGR uint8 frame of the scene; ``rng`` draws this frame's sensor noise."""
        img = self._background.copy()
        pts, order, _ = self._garment_polys(scene)
        colours = self._shade(scene, order)
        for p, col in zip(pts, colours.tolist(), strict=True):
            cv2.fillConvexPoly(img, p, col, cv2.LINE_8, _SHIFT)
        self._paint_capsules(img, scene, tuple(255 * v for v in _ARM_RGB[::-1]))
        img = self._downsample(img)
        if self.config.noise_std > 0:
            pos, neg = self._noise
            dy, dx = (int(v) for v in rng.integers(0, 64, 2))
            h, w = img.shape[:2]
            cv2.add(img, pos[dy:dy + h, dx:dx + w], dst=img)
            cv2.subtract(img, neg[dy:dy + h, dx:dx + w], dst=img)
        return img

    def garment_mask(self, scene: TwinScene) -> np.ndarray:
        """bool (H, W): pixels that show garment (the arm's capsules hide what they cover), no noise."""
        c = self.config
        m = np.zeros((c.height_px * self.ss, c.width_px * self.ss), np.uint8)
        pts, _, _ = self._garment_polys(scene)
        for p in pts:  # one call per triangle: a multi-polygon fillPoly would XOR the overlaps
            cv2.fillConvexPoly(m, p, 255, cv2.LINE_8, _SHIFT)
        self._paint_capsules(m, scene, 0)
        return self._downsample(m) >= 128  # at least half the pixel shows garment

    def _downsample(self, canvas: np.ndarray) -> np.ndarray:
        if self.ss == 1:
            return canvas
        return cv2.resize(canvas, (self.config.width_px, self.config.height_px), interpolation=cv2.INTER_AREA)


def _dictionary(name: str):
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def _paint_capsule(img: np.ndarray, a: np.ndarray, b: np.ndarray, ra: float, rb: float, colour) -> None:
    """A capsule's image: discs of radius ra at a and rb at b (pixels) and the quad joining them."""
    axis = b - a
    normal = np.array([-axis[1], axis[0]]) / max(float(np.linalg.norm(axis)), 1e-9)
    quad = np.array([a + normal * ra, b + normal * rb, b - normal * rb, a - normal * ra])
    cv2.fillConvexPoly(img, np.rint(quad * (1 << _SHIFT)).astype(np.int32), colour, cv2.LINE_8, _SHIFT)
    for c, r in ((a, ra), (b, rb)):
        centre = tuple(int(v) for v in np.rint(c * (1 << _SHIFT)))
        cv2.circle(img, centre, round(r * (1 << _SHIFT)), colour, -1, cv2.LINE_8, _SHIFT)


def ground_truth_coverage(scene: TwinScene, resolution_m: float = 0.001, occluded: bool = False) -> float:
    """Top-down visible garment area / flat area: triangles projected straight down onto the table,
    overlapping layers counted once.  With ``occluded``, the capsules' top-down footprints are removed
    (what a camera straight above would not see).  The raster counts edge pixels in full, which adds
    about half the outline times ``resolution_m`` (well under 1 % of a garment at 1 mm)."""
    xy = scene.vertices_m[:, :2]
    lo = xy.min(axis=0) - 2 * resolution_m
    size = np.ceil((xy.max(axis=0) + 2 * resolution_m - lo) / resolution_m).astype(int) + 1
    grid = np.zeros((size[1], size[0]), np.uint8)
    pts = np.rint((xy[scene.triangles] - lo) / resolution_m * (1 << _SHIFT)).astype(np.int32)
    for p in pts:  # one call per triangle: a multi-polygon fillPoly would XOR the overlaps
        cv2.fillConvexPoly(grid, p, 255, cv2.LINE_8, _SHIFT)
    if occluded:
        for cap in scene.occluders:
            a, b = ((p[:2] - lo) / resolution_m for p in (cap.p0_m, cap.p1_m))
            r = cap.radius_m / resolution_m
            _paint_capsule(grid, a, b, r, r, 0)
    return cv2.countNonZero(grid) * resolution_m**2 / scene.flat_area_m2
