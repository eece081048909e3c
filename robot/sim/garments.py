"""The twin's garment library: 2-D sewing patterns, their triangle meshes, fabrics and grasp points.

Paper, "Experiments": 36 garments in six categories (towels, T-shirts, long-sleeve shirts, dresses,
sweat pants, jeans), 5 training + 1 test garment per category; grasp points from "Workspace
Definition" (back collar of shirts and dresses, centre back of the waistband of pants and jeans,
centre top of a towel) and the eight T-shirt points of "Results for Different Grasp Points".

Construction (the paper leaves all of it open):

- Each garment is one flat outline polygon in pattern coordinates ``(u, v)`` metres: ``u`` across
  (x on the table), ``v`` up the garment (towards collar or waistband).  It is triangulated with a
  near-equilateral lattice whose rows hit the bottom and the top edge exactly; a triangle is kept when
  its centroid lies inside the outline (the outline is resolved to the lattice spacing).
- Towels are one layer.  Every other garment is a front and a back layer cut from the same outline and
  **sewn at the outline except its openings** (neck, hem, cuffs, waistband, leg hems): a boundary vertex
  on a seam is one shared vertex, a boundary vertex on an opening is two.  The cloth keeps the layers
  apart (its cloth-cloth contact) and lets a layer shield its partner triangle from the air where the
  two lie together (``triangle_partner``).
- The flat area (``flat_area_m2``) is the area of one layer of the mesh, i.e. the garment laid flat.
- Grasps: the jaws hold a 3 x 2 grid of material points (4 cm across the pads, 1.5 cm deep, from the
  grasp point into the garment) in the layer(s) named by the grasp point, each as barycentric weights
  in a rest triangle, so the same cloth is held on a coarse and on a refined mesh.
- Fabrics: mass per area of one layer, tensile rigidity (see ``robot.sim.cloth.ClothConfig`` for why
  it is that of a loose knit), and bending rigidity from the fabric's **bending length** ``c``, the
  cantilever measure of drape stiffness (Peirce 1930; ASTM D1388, ISO 9073-7): ``B = w c**3`` with
  ``w`` the fabric's weight per area (N/m^2).  Each category's ``c`` lies in the range textile data give
  for its fabric (``_CATS``); within those ranges it was calibrated against the paper's Table 1 (the
  twin's coverage rises with ``c`` for the light fabrics, see ``_CATS``).  Variation within a
  category: size ±12 %, mass ±15 %, stiffness ×/÷ 1.5, drawn from a generator seeded by the garment's
  name so the library is the same on every machine.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field, replace
from functools import cache

import numpy as np

from core.vocabulary import CATEGORIES, DEFAULT_GRASP, TSHIRT_GRASP_STUDY  # noqa: F401 (re-exported)
from robot.sim.cloth import ClothMaterial, triangle_areas

N_TRAIN = 5  # training garments per category (paper: "the training set G_train includes 5 garments")

# The jaws (the paper leaves the gripper open): pads 4 cm wide holding the cloth 1.5 cm deep, as a
# 3 x 2 grid of material points per layer held.
JAW_HALF_WIDTH_M = 0.02
JAW_DEPTH_M = 0.015


@dataclass(frozen=True)
class GraspPoint:
    """A point of the pattern and which layer(s) the jaws take: "back", "front" or "both"."""

    u_m: float
    v_m: float
    layers: str = "back"


@dataclass(frozen=True)
class JawPoints:
    """The material points the jaws hold: barycentric in rest triangles of the chosen layer(s)."""

    idx: np.ndarray  # (A, 3) vertex indices
    weights: np.ndarray  # (A, 3) barycentric weights
    uv_m: np.ndarray  # (A, 2) pattern coordinates of the points
    layer: np.ndarray  # (A,) 0 front / single, 1 back
    into_uv: np.ndarray  # (2,) unit pattern direction from the grasp point into the garment (jaw depth)

    def jaw_coordinates(self, uv_m: np.ndarray, origin_uv_m) -> np.ndarray:
        """(N, 2) (across the pads, depth into the jaws) of pattern points, from the grasp point."""
        rel = np.asarray(uv_m) - np.asarray(origin_uv_m)
        d = self.into_uv
        return np.stack([rel @ np.array([d[1], -d[0]]), rel @ d], axis=1)

    @property
    def vertices(self) -> np.ndarray:
        return np.unique(self.idx[self.weights > 0])


@dataclass(frozen=True)
class GarmentMesh:
    rest_m: np.ndarray  # (N, 3): pattern (u, v, 0); both layers at the same place
    triangles: np.ndarray  # (M, 3)
    layer: np.ndarray  # (N,) 0 front (or the only layer), 1 back; shared seam vertices count as 0
    triangle_layer: np.ndarray  # (M,) 0 front (or the only layer), 1 back
    triangle_partner: np.ndarray  # (M,) the same pattern triangle in the other layer; -1 on one layer
    flat_area_m2: float
    grasps: dict[str, JawPoints]  # grasp name -> what the jaws hold

    @property
    def n_vertices(self) -> int:
        return len(self.rest_m)


@dataclass(frozen=True)
class GarmentSpec:
    name: str
    category: str
    role: str  # "train" or "test"
    outline_m: tuple[tuple[float, float], ...]  # counter-clockwise polygon (u, v)
    openings: tuple[tuple[tuple[float, float], tuple[float, float]], ...]  # unsewn outline segments
    two_layers: bool
    material: ClothMaterial
    rgb: tuple[float, float, float]
    spacing_m: float  # mesh edge length at refine = 1
    grasp_points: dict[str, GraspPoint] = field(default_factory=dict, hash=False, compare=False)
    default_grasp: str = ""

    @property
    def size_m(self) -> tuple[float, float]:
        uv = np.array(self.outline_m)
        return float(np.ptp(uv[:, 0])), float(np.ptp(uv[:, 1]))

    def mesh(self, refine: float = 1.0) -> GarmentMesh:
        """The triangle mesh; ``refine`` divides the edge length (1.5 = 1.5x finer per side)."""
        if not (math.isfinite(refine) and refine > 0):
            raise ValueError(f"refine must be finite and > 0, got {refine!r}")
        return _mesh(self.outline_m, self.openings, self.two_layers, self.spacing_m,
                     tuple(self.grasp_points.items()), float(refine))

    def with_material(self, **changes: float) -> GarmentSpec:
        return replace(self, material=replace(self.material, **changes))


# -- triangulation ------------------------------------------------------------------------------------


def _inside(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even–odd ray casting for many points against one polygon."""
    x, y = points[:, 0][:, None], points[:, 1][:, None]
    x0, y0 = poly[:, 0][None, :], poly[:, 1][None, :]
    x1, y1 = np.roll(poly[:, 0], -1)[None, :], np.roll(poly[:, 1], -1)[None, :]
    crosses = ((y0 > y) != (y1 > y)) & (x < x0 + (y - y0) * (x1 - x0) / np.where(y1 == y0, 1e-30, y1 - y0))
    return np.count_nonzero(crosses, axis=1) % 2 == 1


def _near_segment(points: np.ndarray, a: np.ndarray, b: np.ndarray, tol: float) -> np.ndarray:
    ab = b - a
    t = np.clip(((points - a) @ ab) / max(float(ab @ ab), 1e-30), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1) <= tol


def _lattice(outline: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Near-equilateral lattice over the outline's bounding box, rows exactly at its bottom and top."""
    u_lo, v_lo = outline.min(axis=0)
    u_hi, v_hi = outline.max(axis=0)
    n_rows = max(2, round((v_hi - v_lo) / (spacing * math.sqrt(3) / 2)) + 1)
    vs = np.linspace(v_lo, v_hi, n_rows)
    half_cols = math.ceil(max(abs(u_lo), abs(u_hi)) / spacing) + 1
    cols = np.arange(-half_cols, half_cols + 1)
    pts, index = [], {}
    for r, v in enumerate(vs):
        shift = 0.0 if (n_rows - 1 - r) % 2 == 0 else 0.5  # the top row has a point at u = 0
        for c in cols:
            index[(r, int(c))] = len(pts)
            pts.append(((c + shift) * spacing, v))
    tris = []
    for r in range(n_rows - 1):
        upper_shifted = (n_rows - 1 - (r + 1)) % 2 == 1
        lower_shifted = not upper_shifted
        for c in cols[:-1]:
            c = int(c)
            a, b = index[(r, c)], index[(r, c + 1)]
            ua, ub = index[(r + 1, c)], index[(r + 1, c + 1)]
            if lower_shifted:  # lower row sits half a step right of the upper one
                tris += [(a, b, ub), (a, ub, ua)]
            else:
                tris += [(a, b, ua), (b, ub, ua)]
    pts_arr = np.array(pts)
    tris_arr = np.array(tris, dtype=np.int64)
    centroids = pts_arr[tris_arr].mean(axis=1)
    tris_arr = tris_arr[_inside(centroids, outline)]
    used = np.unique(tris_arr)
    remap = -np.ones(len(pts_arr), dtype=np.int64)
    remap[used] = np.arange(len(used))
    return pts_arr[used], remap[tris_arr]


def _boundary_vertices(tris: np.ndarray) -> np.ndarray:
    e = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    return np.unique(uniq[counts == 1])


@cache
def _mesh(outline_m: tuple, openings: tuple, two_layers: bool, spacing_m: float,
          grasp_points: tuple[tuple[str, GraspPoint], ...], refine: float) -> GarmentMesh:
    outline = np.array(outline_m)
    spacing = spacing_m / refine
    uv, tris = _lattice(outline, spacing)
    flat_area = float(triangle_areas(np.c_[uv, np.zeros(len(uv))], tris).sum())
    n = len(uv)
    if two_layers:
        boundary = _boundary_vertices(tris)
        opening = np.zeros(n, dtype=bool)
        for a, b in openings:
            opening |= _near_segment(uv, np.array(a), np.array(b), 0.6 * spacing)
        seam = np.zeros(n, dtype=bool)
        seam[boundary] = True
        seam &= ~opening
        back_of = np.arange(n, 2 * n)
        back_of[seam] = np.flatnonzero(seam)  # sewn: the back layer uses the front vertex
        keep_back = ~seam
        back_index = np.where(keep_back, n + np.cumsum(keep_back) - 1, back_of)
        rest_uv = np.concatenate([uv, uv[keep_back]])
        layer = np.concatenate([np.zeros(n, dtype=np.int64), np.ones(int(keep_back.sum()), dtype=np.int64)])
        back_tris = back_index[tris][:, ::-1]  # reversed: the back layer's normals face outwards
        all_tris = np.concatenate([tris, back_tris])
        m = len(tris)
        tri_layer = np.repeat(np.array([0, 1], dtype=np.int64), m)
        partner = np.concatenate([np.arange(m, 2 * m), np.arange(m)])
    else:
        rest_uv, layer, all_tris, back_index = uv, np.zeros(n, dtype=np.int64), tris, np.arange(n)
        tri_layer, partner = np.zeros(len(tris), dtype=np.int64), -np.ones(len(tris), dtype=np.int64)
    rest = np.c_[rest_uv, np.zeros(len(rest_uv))]
    layer_tris = {0: tris, 1: back_index[tris]}
    grasp = {gname: _jaw_points(rest_uv, layer_tris, gp, two_layers) for gname, gp in grasp_points}
    return GarmentMesh(rest_m=rest, triangles=all_tris, layer=layer, triangle_layer=tri_layer,
                       triangle_partner=partner, flat_area_m2=flat_area, grasps=grasp)


def _jaw_points(uv: np.ndarray, layer_tris: dict[int, np.ndarray], gp: GraspPoint, two_layers: bool,
                ) -> JawPoints:
    """The jaws' 3 x 2 grid of points from the grasp point into the garment (towards the pattern's
    centroid), in each layer taken, each as barycentric weights of the rest triangle that holds it
    (the nearest one, clamped, where the lattice's resolved outline leaves a point just outside)."""
    origin = np.array([gp.u_m, gp.v_m])
    into = uv.mean(axis=0) - origin
    into /= np.linalg.norm(into)
    across = np.array([into[1], -into[0]])
    pts = [origin + du * across + dv * into for dv in (0.0, JAW_DEPTH_M)
           for du in (-JAW_HALF_WIDTH_M, 0.0, JAW_HALF_WIDTH_M)]
    layers = {"front": (0,), "back": (1,), "both": (0, 1)}[gp.layers] if two_layers else (0,)
    idx, wts, uvs, lay = [], [], [], []
    for la in layers:
        tris = layer_tris[la]
        a, b, c = uv[tris[:, 0]], uv[tris[:, 1]], uv[tris[:, 2]]  # the pattern is the same in both layers
        for q in pts:
            bary = _barycentric(q, a, b, c)
            best = int(np.argmax(bary.min(axis=1)))
            w = np.clip(bary[best], 0.0, None)
            idx.append(tris[best])
            wts.append(w / w.sum())
            uvs.append(q)
            lay.append(la)
    return JawPoints(np.array(idx, dtype=np.int64), np.array(wts), np.array(uvs),
                     np.array(lay, dtype=np.int64), into)


def _barycentric(q: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    v0, v1, v2 = b - a, c - a, q - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    wb = (d11 * d20 - d01 * d21) / den
    wc = (d00 * d21 - d01 * d20) / den
    return np.stack([1.0 - wb - wc, wb, wc], axis=1)


# -- patterns -----------------------------------------------------------------------------------------


def _mirror(right_half: list[tuple[float, float]]) -> tuple[tuple[float, float], ...]:
    """A polygon symmetric about u = 0 from its right half, given counter-clockwise from a point on
    the centre line at the bottom to one at the top; the result is counter-clockwise."""
    left = [(-u, v) for u, v in reversed(right_half[1:-1])]
    return tuple((float(u), float(v)) for u, v in [*right_half, *left])


def _shirt(width: float, length: float, sleeve_len: float, sleeve_angle_deg: float, cuff: float,
           neck: float, hem_flare: float = 0.0) -> tuple[tuple, tuple, dict[str, GraspPoint]]:
    """Body, set-in sleeves at an angle below horizontal, neck opening on the top edge."""
    w2 = width / 2
    hem2 = w2 + hem_flare
    armhole = 0.22 * length if length < 0.9 else 0.2
    shoulder = (w2 - 0.02, length - 0.03)
    armpit = (w2, length - armhole)
    phi = math.radians(sleeve_angle_deg)
    d = np.array([math.cos(phi), -math.sin(phi)])  # outwards and down (right half, mirrored later)
    down = np.array([math.sin(phi), math.cos(phi)]) * -1.0  # perpendicular, towards the underarm
    top_end = np.array(shoulder) + sleeve_len * d
    bottom_end = top_end + cuff * down
    half = [(0.0, 0.0), (hem2, 0.0), armpit, tuple(bottom_end), tuple(top_end), shoulder, (neck / 2, length),
            (0.0, length)]
    outline = _mirror(half)
    openings = (((-hem2, 0.0), (hem2, 0.0)), ((-neck / 2, length), (neck / 2, length)),
                (tuple(bottom_end), tuple(top_end)),
                ((-bottom_end[0], bottom_end[1]), (-top_end[0], top_end[1])))
    cuff_mid = 0.5 * (top_end + bottom_end)
    grasp = {
        "back_collar": GraspPoint(0.0, length, "back"),
        "sleeve_hem": GraspPoint(-float(cuff_mid[0]), float(cuff_mid[1]), "back"),
        "sleeve_joint": GraspPoint(-w2, length - 0.5 * armhole, "both"),
        "shoulder": GraspPoint(-(0.5 * (shoulder[0] + neck / 2)), length - 0.015, "both"),
        "side_seam": GraspPoint(-0.5 * (w2 + hem2), 0.45 * length, "both"),
        "bottom_centre_1layer": GraspPoint(0.0, 0.0, "back"),
        "bottom_centre_2layer": GraspPoint(0.0, 0.0, "both"),
        "bottom_corner": GraspPoint(-hem2, 0.0, "both"),
    }
    return outline, openings, grasp


def _pants(waist: float, length: float, rise: float, hem: float, hip_flare: float,
           ) -> tuple[tuple, tuple, dict]:
    w2 = waist / 2
    hip = w2 + hip_flare
    crotch_gap = 0.03
    half = [(0.0, length - rise), (crotch_gap, 0.0 + length - rise - 0.05), (crotch_gap + 0.01, 0.0),
            (crotch_gap + 0.01 + hem, 0.0), (hip, length - rise), (w2, length), (0.0, length)]
    outline = _mirror(half)
    x_in, x_out = crotch_gap + 0.01, crotch_gap + 0.01 + hem
    openings = (((-w2, length), (w2, length)), ((x_in, 0.0), (x_out, 0.0)), ((-x_out, 0.0), (-x_in, 0.0)))
    grasp = {"waist_back_centre": GraspPoint(0.0, length, "back")}
    return outline, openings, grasp


GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class _Category:
    """Nominal size and fabric of a category, and how a member is drawn around it."""

    mass_kg_m2: float
    stretch_n_m: float
    bending_length_m: float  # c of the cantilever test; B = mass * g * c**3 (module docstring)
    spacing_m: float
    hues: tuple[tuple[float, float, float], ...]

    @property
    def bend_n_m(self) -> float:
        return self.mass_kg_m2 * GRAVITY_M_S2 * self.bending_length_m**3


_CATS = {
    # Nominal fabrics, one layer: mass per area (typical GSM of the garment type) and bending length c,
    # with the range textile data give for that fabric in brackets (cantilever test, ASTM D1388 /
    # Peirce; knits are the limpest, denim the stiffest).  Calibration (bench twin, 4 arms x 3 seeds,
    # 2026-12-16): at the previous, Kawabata-style B (c 1.5 cm for jersey, 1.3 cm for the dress fabric,
    # 1.9 cm for fleece) the T-shirt, dress, long sleeve and sweat pants landed as narrow strips, 25, 18,
    # 20 and 39 % on average, 30-60 points under Table 1; coverage rose steadily with c (T-shirt: 37 %
    # at c 2.5 cm, 47 % at 3.2 cm), while the towel and jeans, already stiff, did not move.  So the
    # light fabrics sit at the stiff end of their ranges, the heavy ones in the middle.
    # - towel: cotton terry, 400 g/m^2, c 3.0 cm [2.5-4]: B 1.06e-4 N m
    # - tshirt: cotton single jersey, 160 g/m^2, c 3.0 cm [1.5-3]: B 4.2e-5 N m
    # - longsleeve: cotton jersey, 180 g/m^2, c 3.0 cm [1.5-3]: B 4.8e-5 N m
    # - dress: medium-weight woven (cotton twill / chambray / light denim, 7-8 oz; dressmakers'
    #   weight guides put "medium weight" at 200-270 g/m^2), 260 g/m^2, c 3.8 cm [3.5-4.5]:
    #   B 1.4e-4 N m; stretch 120 N/m, the towel's at a like mass, so that it hangs with the strain it
    #   had.  Why not a light woven (130 g/m^2, c 3.0 cm, the previous choice; the paper names no
    #   fabric): such a dress is drag-dominated in the fling and never whipped over the jaws (0 of 32
    #   trials landed with the hem 25 cm ahead of the grasp, T-shirt 28 of 32; with no air drag 25 of
    #   32), so it was always laid down behind the jaws, where the pull back to P4 folds a 0.96 m
    #   garment into ~0.5 m (best arm 0.52-0.57, Table 1 79 %).  Twice the mass at the same stiffness
    #   whipped over in 23 of 32 but landed limp (0.41); the medium weight at its own c landed
    #   0.49 -> 0.56 mean, best arm 0.52 -> 0.62 (seeds 5000-5007, 16 arms, stretch unchanged; with
    #   120 N/m on 5004-5007 0.515 -> 0.552; 2026-12-22).  Those explorations had seams and hems as
    #   stiff ribs (branch s9-twin, not landed); this entry's own judgement is in its commit message.
    # - sweatpants: cotton-polyester fleece, 280 g/m^2, c 3.5 cm [2.5-4]: B 1.2e-4 N m
    # - jeans: 12 oz denim, 400 g/m^2, c 4.0 cm [3.5-6]: B 2.5e-4 N m
    # Spacing: 300-500 vertices (a long sleeve at the T-shirt's 4.5 cm had 426-606; at 4.7 cm 398-536).
    "towel": _Category(0.40, 120.0, 0.030, 0.035, ((0.85, 0.2, 0.2), (0.2, 0.45, 0.85), (0.95, 0.8, 0.2))),
    "tshirt": _Category(0.16, 70.0, 0.030, 0.045, ((0.15, 0.3, 0.8), (0.2, 0.65, 0.3), (0.85, 0.35, 0.1))),
    "longsleeve": _Category(0.18, 70.0, 0.030, 0.047, ((0.55, 0.1, 0.5), (0.1, 0.55, 0.6), (0.7, 0.6, 0.1))),
    "dress": _Category(0.26, 120.0, 0.038, 0.05, ((0.8, 0.15, 0.45), (0.3, 0.2, 0.7), (0.2, 0.6, 0.5))),
    "sweatpants": _Category(0.28, 80.0, 0.035, 0.05, ((0.45, 0.45, 0.5), (0.1, 0.15, 0.4), (0.5, 0.1, 0.1))),
    "jeans": _Category(0.40, 150.0, 0.040, 0.05, ((0.15, 0.25, 0.55), (0.25, 0.35, 0.6), (0.1, 0.1, 0.2))),
}


def _make(category: str, role: str, index: int) -> GarmentSpec:
    name = f"{category}-{role}" if role == "test" else f"{category}-train-{index}"
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    cat = _CATS[category]

    def size(nominal: float) -> float:
        return nominal * float(rng.uniform(0.88, 1.12))

    if category == "towel":
        w, h = size(0.45), size(0.65)
        outline = ((-w / 2, 0.0), (w / 2, 0.0), (w / 2, h), (-w / 2, h))
        openings: tuple = ()
        grasp = {"centre_top": GraspPoint(0.0, h, "back")}
    elif category == "tshirt":
        outline, openings, grasp = _shirt(size(0.50), size(0.68), size(0.20), 25.0, size(0.16), 0.17)
    elif category == "longsleeve":
        outline, openings, grasp = _shirt(size(0.50), size(0.70), size(0.58), 50.0, size(0.11), 0.17)
    elif category == "dress":
        outline, openings, grasp = _shirt(size(0.44), size(0.95), size(0.12), 30.0, size(0.13), 0.18,
                                          hem_flare=size(0.12))
    else:
        nominal = {"sweatpants": (0.40, 0.95, 0.30, 0.20, 0.07),
                   "jeans": (0.38, 1.0, 0.27, 0.18, 0.06)}[category]
        outline, openings, grasp = _pants(*(size(x) for x in nominal))
    material = ClothMaterial(
        mass_per_area_kg_m2=cat.mass_kg_m2 * float(rng.uniform(0.85, 1.15)),
        stretch_rigidity_n_m=cat.stretch_n_m * float(np.exp(rng.uniform(-0.2, 0.2))),
        bend_rigidity_n_m=cat.bend_n_m * float(np.exp(rng.uniform(-math.log(1.5), math.log(1.5)))),
    )
    base = np.array(cat.hues[int(rng.integers(len(cat.hues)))])
    rgb = tuple(float(c) for c in np.clip(base + rng.uniform(-0.05, 0.05, 3), 0.0, 1.0))
    return GarmentSpec(name=name, category=category, role=role, outline_m=outline, openings=openings,
                       two_layers=category != "towel", material=material, rgb=rgb,
                       spacing_m=cat.spacing_m, grasp_points=grasp, default_grasp=DEFAULT_GRASP[category])


@cache
def garment_library() -> tuple[GarmentSpec, ...]:
    """All 36 garments: per category ``<category>-train-1`` … ``-train-5`` and ``<category>-test``."""
    return tuple(_make(cat, role, i) for cat in CATEGORIES
                 for role, i in [*(("train", k) for k in range(1, N_TRAIN + 1)), ("test", 0)])


def get_garment(name: str) -> GarmentSpec:
    for spec in garment_library():
        if spec.name == name:
            return spec
    known = ", ".join(s.name for s in garment_library()[N_TRAIN:: N_TRAIN + 1])
    raise KeyError(f"no twin garment named {name!r}; names are <category>-train-1..{N_TRAIN} or "
                   f"<category>-test, e.g. {known}")
