"""What the twin's overhead camera sees: the garment mesh and the arm's links as capsules.

World frame (docs/ARCHITECTURE.md, "Conventions"): metres, table surface z = 0, robot base at
(0, 0, 0.25), y forward towards where the garment lands, z up.  The twin's world builds a
``TwinScene`` after each fling; the camera (``robot.sim.camera``) renders it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _vec3(name: str, v) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite coordinates in metres, got {v!r}")
    a.setflags(write=False)
    return a


# The part of the twin's table the overhead camera sees (world frame, m): TL, TR, BR, BL from above; the
# table region every twin session measures coverage in (the console's and the studies').
TABLE_BOX_M = np.array([[-0.9, 1.45], [0.9, 1.45], [0.9, -0.35], [-0.9, -0.35]])
# ArUco markers DICT_4X4_50 #0..3 taped at the twin table's corners (TL, TR, BR, BL), just outside the
# default region (so they never enter its coverage) and inside the camera's view: an ArUco region can be
# tried on the twin as on a real table.
CORNER_MARKERS_M = ((-0.95, 1.38), (0.95, 1.38), (0.95, -0.28), (-0.95, -0.28))

@dataclass(frozen=True, eq=False)
class Capsule:
    """A segment p0 -> p1 swept by a sphere of ``radius_m``: an arm link or the gripper."""

    p0_m: np.ndarray
    p1_m: np.ndarray
    radius_m: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "p0_m", _vec3("Capsule.p0_m", self.p0_m))
        object.__setattr__(self, "p1_m", _vec3("Capsule.p1_m", self.p1_m))
        if not (np.isfinite(self.radius_m) and self.radius_m > 0):
            raise ValueError(f"Capsule.radius_m must be positive, got {self.radius_m!r}")


@dataclass(frozen=True, eq=False)
class TwinScene:
    """The garment as a triangle mesh (one side's area laid flat in ``flat_area_m2``) plus occluders.

    ``rgb`` is the garment colour in 0..1, one (3,) colour or one per vertex (N, 3).
    """

    vertices_m: np.ndarray
    triangles: np.ndarray
    rgb: np.ndarray
    flat_area_m2: float
    occluders: tuple[Capsule, ...] = ()

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices_m, dtype=np.float64)
        t = np.asarray(self.triangles)
        c = np.asarray(self.rgb, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 3:
            raise ValueError(f"TwinScene.vertices_m must be (N>=3, 3) metres, got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("TwinScene.vertices_m holds non-finite coordinates (a blown-up simulation?)")
        if t.ndim != 2 or t.shape[1] != 3 or t.shape[0] < 1 or not np.issubdtype(t.dtype, np.integer):
            raise ValueError(f"TwinScene.triangles must be (M>=1, 3) integer indices, "
                             f"got {t.shape} {t.dtype}")
        if t.min() < 0 or t.max() >= v.shape[0]:
            raise ValueError(f"TwinScene.triangles index vertices {t.min()}..{t.max()} "
                             f"but there are {v.shape[0]}")
        if c.shape not in ((3,), v.shape) or not np.all((c >= 0) & (c <= 1)):
            raise ValueError(f"TwinScene.rgb must be (3,) or (N, 3) = {v.shape} in 0..1, got shape {c.shape}")
        if not (np.isfinite(self.flat_area_m2) and self.flat_area_m2 > 0):
            raise ValueError(f"TwinScene.flat_area_m2 must be positive, got {self.flat_area_m2!r}")
        occ = tuple(self.occluders)
        if not all(isinstance(o, Capsule) for o in occ):
            raise ValueError("TwinScene.occluders must be Capsule instances")
        for name, a in (("vertices_m", v), ("triangles", t.astype(np.int64)), ("rgb", c)):
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "occluders", occ)

    def triangle_rgb(self) -> np.ndarray:
        """(M, 3) colour per triangle: the mean of its vertices' colours, or the one garment colour."""
        if self.rgb.ndim == 1:
            return np.broadcast_to(self.rgb, (self.triangles.shape[0], 3))
        return self.rgb[self.triangles].mean(axis=1)


def flat_grid(width_m: float, length_m: float, nx: int, ny: int, centre_xy_m=(0.0, 0.7),
              z_m: float = 0.002, rgb=(0.8, 0.15, 0.1)) -> TwinScene:
    """A rectangle of cloth laid flat on the table as an nx x ny vertex grid (tests, calibration frames)."""
    xs = np.linspace(-width_m / 2, width_m / 2, nx) + centre_xy_m[0]
    ys = np.linspace(-length_m / 2, length_m / 2, ny) + centre_xy_m[1]
    X, Y = np.meshgrid(xs, ys)
    verts = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z_m)], axis=1)
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return TwinScene(verts, tris, np.asarray(rgb, float), width_m * length_m)
