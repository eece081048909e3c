"""XPBD cloth on triangle meshes, jitted with numba: the garment of the digital twin.

Model (one Gauss–Seidel pass per step by default, "small steps" XPBD, Macklin et al. 2019):

- **Stretch**: a distance constraint per mesh edge.  Its stiffness comes from the fabric's in-plane
  tensile rigidity ``E_s`` (N/m): ``k_e = E_s * sum(adjacent triangle areas) / L_e**2``, which makes a
  regular triangle lattice reproduce the sheet modulus and does not depend on the mesh spacing.
- **Bending**: Bergou et al. 2006 isometric bending, one 4-vertex hinge per interior edge.  Its
  constraint ``C = sum_k K_k x_k`` is linear in the positions; ``0.5 * k_b |C|**2`` with
  ``k_b = 3 B / (A0 + A1)`` is the discrete ``B/2 * integral(kappa**2)`` of a plate with bending
  rigidity ``B`` (N m).  The rest shape is the flat pattern.
- **Damping**: stiffness-proportional (Rayleigh) constraint damping with time constants ``tau``
  (s; one for stretch, one for bending), Macklin et al. 2016 eq. 26: ``gamma = tau / h``.  It is
  specified per second, so halving the step changes nothing physical (tested).  Why
  (docs/ARCHITECTURE.md, "Choices"): the near-rigid stretch of the first probes made the effective
  stiffness scale with 1/h**2; a resolvable compliance plus this damping gave a step-independent outcome.
- **Air drag** per triangle, relative to still air: ``F = -0.5 rho A (Cd_n |v_n| v_n + Cd_t |v_t| v_t)``
  at the triangle's mean velocity, split over its vertices, limited so that one step never reverses
  the relative velocity (the explicit step would otherwise overshoot on the lightest vertices).
- **Table** at z = 0 with a contact offset (half the fabric thickness) and Coulomb friction in the
  position-based form of Macklin et al. 2014 (static when the tangential slip of the step is below
  ``mu`` times the penetration depth, otherwise kinetic).
- **Grasp patch**: the gripper's jaws hold a few material points (barycentric points of rest
  triangles, so a grasp is the same on a coarse and a fine mesh); zero-compliance point constraints
  put them on targets given per step by the caller (the TCP pose applied to their jaw-frame offsets)
  before the sweep and again at the end of each step, solved together in one mass-weighted projection
  (least squares where a layout is a few microns off rigid), so the jaws never slip.
- **Cloth–cloth contact** (on by default): a vertex keeps one fabric thickness (twice the contact
  offset) from every triangle it is not part of, on the side it came from — between the two layers of a
  garment and between far-apart parts of one layer (a sleeve on the body, a folded-over flap).  The
  candidates (vertex, triangle: the vertex's projection near the triangle and within the thickness plus
  a margin) come from a spatial hash of triangle centroids every ``contact_every`` steps; each step
  projects every candidate (Gauss–Seidel, one pass, mass-weighted by the barycentric weights).  Pairs
  of one layer that are neighbours in the pattern are left to stretch and bending, and pairs near a
  seam to the seam.
- **Layers that shield each other from the air**: where the two layers of a garment lie together they
  are one plate in the wind, with the pressure and skin drag of one plate on both layers' mass; each
  layer's triangle gets ``layer_shield`` of its own drag when its partner (the same pattern triangle in
  the other layer) is within ``layer_together_m``, blending linearly to its full drag at
  ``layer_apart_m`` (FlingBot's and SoftGym's cloth get one drag per particle for the same reason).

Everything is deterministic: no random numbers are drawn here (the world's reset does that with a
``numpy.random.Generator``), and the Gauss–Seidel order is the constraint order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

# -- parameters ---------------------------------------------------------------------------------------

CONTACT_MODES = ("off", "layers", "all")


@dataclass(frozen=True)
class ClothMaterial:
    """The fabric.  Values per garment live in ``robot.sim.garments``."""

    mass_per_area_kg_m2: float  # one layer; cotton jersey ~0.15, terry towel ~0.4, denim ~0.4
    stretch_rigidity_n_m: float  # in-plane tensile rigidity E*t (see ClothConfig note on its scale)
    bend_rigidity_n_m: float  # B; shirting ~5e-6, terry ~3e-5, denim ~1e-4 (Kawabata 0.05–1 gf cm^2/cm)

    def __post_init__(self) -> None:
        for name in ("mass_per_area_kg_m2", "stretch_rigidity_n_m", "bend_rigidity_n_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ClothMaterial.{name} must be finite and > 0, got {value!r}")


@dataclass(frozen=True)
class ClothConfig:
    """Simulation and environment settings shared by all garments.

    The stretch rigidity of real woven cloth (~1e3–1e4 N/m) is far above what one Gauss–Seidel pass
    resolves at a millisecond step; the garments use 60–150 N/m, the range of loose knits at small
    strain, so that the simulated stiffness is the specified one at every step tested.
    """

    # 4/3 ms: six steps per 8 ms UR5 control period.  At this step the fidelity bench's landscape keeps
    # its significance and ranking at half the step and on a 1.5x finer mesh, and ranks the arms as
    # runs at 1 ms and 0.5 ms do (Spearman 0.86 / 0.83 towel, 0.97 / 0.95 T-shirt); one step costs the
    # same as at 1 ms while every fabric here still needs only one sweep (sweeps_per_step).
    dt_s: float = 1.0 / 750.0
    iterations: int = 1  # at least this many Gauss–Seidel sweeps per step; see sweeps_per_step
    # One sweep carries a disturbance about one edge per step, so the sweep's signal speed L/h must
    # stay above the fabric's stretch wave speed sqrt(E/sigma) (~17-21 m/s here) by this margin, or a
    # finer mesh behaves as a softer cloth: the CFL-like rule of Cloth.sweeps_per_step.
    wave_margin: float = 1.5
    gravity_m_s2: float = 9.81
    air_density_kg_m3: float = 1.2
    drag_normal_cd: float = 1.2  # a thin flat plate face-on (square plate 1.17; Hoerner)
    drag_tangential_cd: float = 0.02  # skin friction of a rough plate, both faces (Hoerner)
    damping_tau_s: float = 0.002  # stretch: stiffness-proportional damping time constant (probe 3)
    # Bending: the same kind of damping, longer, for the large bending hysteresis of fabric
    # (Kawabata 2HB is of the order of B times a curvature of 1/cm): flaps stop flapping within a few
    # tenths of a second instead of ringing for seconds, while swings of the whole garment (a few
    # rad/s) keep a damping ratio of a few per cent.
    bend_damping_tau_s: float = 0.02
    friction_mu: float = 0.3  # cotton on a laminate table top, ~0.2–0.4
    contact_offset_m: float = 0.0015  # half the fabric thickness
    # Cloth-cloth contact (module docstring): "layers" between the two layers of a garment (candidates
    # from the pattern: the other layer's triangles near a vertex's own place), "all" also between
    # far-apart parts of any layer (candidates from a spatial grid: ~3x a step's cost on a two-layer
    # garment, bench twin measures it), "off".
    contact: str = "layers"
    contact_margin_m: float = 0.015  # candidates are found this far beyond one fabric thickness
    contact_every: int = 12  # steps between candidate searches (16 mm of relative motion at 1 m/s)
    # Two layers of one plate within 1 cm share its drag (half each: they are one plate face-on and
    # show one outer face each), separate plates from 3 cm apart (about a triangle's size).
    layer_shield: float = 0.5
    layer_together_m: float = 0.01
    layer_apart_m: float = 0.03

    def __post_init__(self) -> None:
        for name in ("dt_s", "air_density_kg_m3", "contact_offset_m", "contact_margin_m", "wave_margin",
                     "layer_shield", "layer_apart_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ClothConfig.{name} must be finite and > 0, got {value!r}")
        for name in ("drag_normal_cd", "drag_tangential_cd", "damping_tau_s", "bend_damping_tau_s",
                     "friction_mu", "gravity_m_s2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"ClothConfig.{name} must be finite and >= 0, got {value!r}")
        if self.contact not in CONTACT_MODES:
            raise ValueError(f"ClothConfig.contact must be one of {', '.join(CONTACT_MODES)}, got "
                             f"{self.contact!r}")
        for name in ("iterations", "contact_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"ClothConfig.{name} must be a whole number >= 1, got {value!r}")
        if not (self.layer_shield <= 1.0 and 0.0 <= self.layer_together_m < self.layer_apart_m):
            raise ValueError("ClothConfig: need layer_shield <= 1 and 0 <= layer_together_m < layer_apart_m")


# -- mesh topology ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ClothTopology:
    """Constraints derived once from the rest (flat pattern) mesh."""

    edges: np.ndarray  # (E, 2) int
    edge_rest_m: np.ndarray  # (E,)
    edge_compliance: np.ndarray  # (E,) m/N
    hinges: np.ndarray  # (H, 4) int: edge vertices 0, 1; opposite vertices 2, 3
    hinge_k: np.ndarray  # (H, 4) Bergou weights
    hinge_compliance: np.ndarray  # (H,)
    drag_triangles: np.ndarray  # (M, 3) the triangles in colour order, for the drag sweep
    drag_order: np.ndarray  # (M,) drag_triangles = triangles[drag_order]
    tri_rest_area_m2: np.ndarray  # (M,)
    vertex_mass_kg: np.ndarray  # (N,)


def triangle_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def _cot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    cross = np.linalg.norm(np.cross(u, v), axis=1)
    return np.einsum("ij,ij->i", u, v) / np.maximum(cross, 1e-12)


def colour_order(constraints: np.ndarray) -> np.ndarray:
    """An order of the constraints (rows of vertex indices) by greedy colour: consecutive constraints
    then rarely share a vertex, so the Gauss–Seidel sweep does not wait on its own stores (about 1.5x
    faster here).  It is still a deterministic sweep in a fixed order."""
    n_vertices = int(constraints.max()) + 1 if len(constraints) else 0
    used: list[set[int]] = [set() for _ in range(n_vertices)]
    colours = np.zeros(len(constraints), dtype=np.int64)
    for k, row in enumerate(constraints.tolist()):
        taken = set().union(*(used[v] for v in row))
        col = 0
        while col in taken:
            col += 1
        colours[k] = col
        for v in row:
            used[v].add(col)
    return np.argsort(colours, kind="stable")


def build_topology(rest_m: np.ndarray, triangles: np.ndarray, material: ClothMaterial) -> ClothTopology:
    """Edges, hinges, masses and compliances for a mesh whose rest shape is ``rest_m`` (flat)."""
    rest_m = np.asarray(rest_m, dtype=np.float64)
    tris = np.asarray(triangles, dtype=np.int64)
    if rest_m.ndim != 2 or rest_m.shape[1] != 3:
        raise ValueError(f"rest vertices must have shape (N, 3), got {rest_m.shape}")
    if tris.ndim != 2 or tris.shape[1] != 3 or tris.min() < 0 or tris.max() >= len(rest_m):
        raise ValueError("triangles must be (M, 3) indices into the vertices")
    area = triangle_areas(rest_m, tris)
    if np.any(area <= 1e-12):
        raise ValueError(f"{int(np.sum(area <= 1e-12))} degenerate triangle(s) in the rest mesh")
    n = len(rest_m)
    mass = np.zeros(n)
    np.add.at(mass, tris.ravel(), np.repeat(area / 3.0, 3) * material.mass_per_area_kg_m2)

    # Edge -> adjacent triangles (and each triangle's vertex opposite that edge).
    half = np.concatenate([tris[:, [0, 1, 2]], tris[:, [1, 2, 0]], tris[:, [2, 0, 1]]])  # (a, b, opp)
    tri_of = np.tile(np.arange(len(tris)), 3)
    key = np.sort(half[:, :2], axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, half, tri_of = key[order], half[order], tri_of[order]
    first = np.ones(len(key), dtype=bool)
    first[1:] = np.any(key[1:] != key[:-1], axis=1)
    edge_id = np.cumsum(first) - 1
    edges = key[first]
    adj_area = np.zeros(len(edges))
    np.add.at(adj_area, edge_id, area[tri_of])
    rest_len = np.linalg.norm(rest_m[edges[:, 0]] - rest_m[edges[:, 1]], axis=1)
    k_edge = material.stretch_rigidity_n_m * adj_area / rest_len**2
    counts = np.bincount(edge_id, minlength=len(edges))

    # Hinges: edges shared by exactly two triangles whose opposite vertices are distinct in the rest
    # shape (a seam where front and back layers meet folds flat: it gets no hinge).
    pair_start = np.flatnonzero(first)[counts == 2]
    e0, e1 = half[pair_start, 0], half[pair_start, 1]
    o2, o3 = half[pair_start, 2], half[pair_start + 1, 2]
    apart = np.linalg.norm(rest_m[o2] - rest_m[o3], axis=1) > 1e-9
    e0, e1, o2, o3 = e0[apart], e1[apart], o2[apart], o3[apart]
    a_sum = area[tri_of[pair_start]][apart] + area[tri_of[pair_start + 1]][apart]
    x0, x1, x2, x3 = rest_m[e0], rest_m[e1], rest_m[o2], rest_m[o3]
    c01 = _cot(x1 - x0, x2 - x0)
    c02 = _cot(x1 - x0, x3 - x0)
    c03 = _cot(x0 - x1, x2 - x1)
    c04 = _cot(x0 - x1, x3 - x1)
    hinge_k = np.stack([c03 + c04, c01 + c02, -c01 - c03, -c02 - c04], axis=1)
    k_hinge = 3.0 * material.bend_rigidity_n_m / a_sum
    hinges = np.stack([e0, e1, o2, o3], axis=1).astype(np.int64)
    oe, oh, ot = colour_order(edges), colour_order(hinges), colour_order(tris)
    return ClothTopology(
        edges=edges[oe].astype(np.int64), edge_rest_m=rest_len[oe], edge_compliance=1.0 / k_edge[oe],
        hinges=hinges[oh], hinge_k=hinge_k[oh], hinge_compliance=1.0 / k_hinge[oh],
        drag_triangles=tris[ot], drag_order=ot, tri_rest_area_m2=area, vertex_mass_kg=mass,
    )


# -- the jitted step ----------------------------------------------------------------------------------


@numba.njit(cache=True, fastmath=True, error_model="numpy")
def _drag(x, v, tris, tri_inv_mass, partner, shield, together, apart, half_rho_cd_n, half_rho_cd_t, h,
          force, rows):
    """Add each triangle's drag force, a third to each of its vertices, to ``force`` (zeroed by the
    caller).  ``tri_inv_mass`` is the sum of the triangle's inverse vertex masses (for the limit);
    ``partner[t]`` the same pattern triangle in the other layer (-1: none), whose nearness shields it
    (module docstring).  ``rows`` (10, >= M) is scratch.

    In passes rather than one loop, because one triangle's whole computation was a dependency chain
    longer than the processor could overlap with the next triangle's (~80 cycles a triangle): gather
    each triangle's normal, mean velocity and centroid into rows; the layers' shield once per pair;
    the forces from the rows alone (a loop LLVM vectorises); the forces onto the vertices, in triangle
    order."""
    n_tri = tris.shape[0]
    for t in range(n_tri):
        a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
        ax, ay, az = x[0, a], x[1, a], x[2, a]
        bx, by, bz = x[0, b], x[1, b], x[2, b]
        cx, cy, cz = x[0, c], x[1, c], x[2, c]
        ux = bx - ax
        uy = by - ay
        uz = bz - az
        wx = cx - ax
        wy = cy - ay
        wz = cz - az
        # the normal scaled by twice the triangle's area
        rows[0, t] = uy * wz - uz * wy
        rows[1, t] = uz * wx - ux * wz
        rows[2, t] = ux * wy - uy * wx
        rows[3, t] = (v[0, a] + v[0, b] + v[0, c]) * (1.0 / 3.0)
        rows[4, t] = (v[1, a] + v[1, b] + v[1, c]) * (1.0 / 3.0)
        rows[5, t] = (v[2, a] + v[2, b] + v[2, c]) * (1.0 / 3.0)
        rows[6, t] = ax + bx + cx  # three times the centroid
        rows[7, t] = ay + by + cy
        rows[8, t] = az + bz + cz
        rows[9, t] = 1.0  # the share of its own drag it gets
    ramp = 1.0 / (apart - together)
    apart2 = apart * apart
    for t in range(n_tri):
        q = partner[t]
        if q > t:  # each pair once (the partner of a triangle's partner is the triangle)
            dx = (rows[6, t] - rows[6, q]) * (1.0 / 3.0)
            dy = (rows[7, t] - rows[7, q]) * (1.0 / 3.0)
            dz = (rows[8, t] - rows[8, q]) * (1.0 / 3.0)
            apart_by2 = dx * dx + dy * dy + dz * dz
            if apart_by2 < apart2:
                blend = max(0.0, (math.sqrt(apart_by2) - together) * ramp)
                rows[9, t] = rows[9, q] = shield + (1.0 - shield) * blend
    _drag_forces(rows, n_tri, tri_inv_mass, half_rho_cd_n, half_rho_cd_t, h)
    for t in range(n_tri):
        a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
        fx = rows[6, t]
        fy = rows[7, t]
        fz = rows[8, t]
        force[0, a] += fx
        force[1, a] += fy
        force[2, a] += fz
        force[0, b] += fx
        force[1, b] += fy
        force[2, b] += fz
        force[0, c] += fx
        force[1, c] += fy
        force[2, c] += fz


@numba.njit(cache=True, fastmath=True, error_model="numpy")
def _drag_forces(rows, n_tri, tri_inv_mass, half_rho_cd_n, half_rho_cd_t, h):
    """``_drag``'s forces of the ``n_tri`` triangles from rows 0-5 and 9 of ``rows`` (normal times
    twice the area, mean velocity, share): each one's force on each of its vertices, into rows 6-8.
    Without branches (a degenerate triangle gets a scale of 0), so that LLVM vectorises it."""
    nx_, ny_, nz_, vx_, vy_, vz_, share_ = rows[0], rows[1], rows[2], rows[3], rows[4], rows[5], rows[9]
    fx_, fy_, fz_ = rows[6], rows[7], rows[8]
    for t in range(n_tri):
        nx, ny, nz = nx_[t], ny_[t], nz_[t]
        vx, vy, vz = vx_[t], vy_[t], vz_[t]
        twice2 = nx * nx + ny * ny + nz * nz
        vn_twice = vx * nx + vy * ny + vz * nz  # normal speed times twice the area
        # (twice the area times the tangential speed)^2 = |n|^2 |v|^2 - (v.n)^2: no division on the
        # way to the square root
        tt = max(0.0, twice2 * (vx * vx + vy * vy + vz * vz) - vn_twice * vn_twice)
        # force per unit normal (tangential) velocity, N s/m: the area (half of twice) times
        # 0.5 rho Cd |vn| (|vt|); |vn| twice = |vn_twice| and twice |vt| = sqrt(tt)
        an = share_[t] * 0.5 * half_rho_cd_n * abs(vn_twice)
        at = share_[t] * 0.5 * half_rho_cd_t * math.sqrt(tt)
        vn_n = vn_twice / max(twice2, 1e-28)  # normal speed over twice the area
        # Limit: a step's drag may at most stop the triangle relative to the air, never reverse it.
        k_max = tri_inv_mass[t] * h * (an + at) * (1.0 / 3.0)
        scale = (1.0 / 3.0) / max(k_max, 1.0) if twice2 >= 1e-28 else 0.0
        # -(an vn_n n + at v_t) with v_t = v - vn_n n, times the scale
        cn = (an - at) * vn_n * scale
        at *= scale
        fx_[t] = -(cn * nx + at * vx)
        fy_[t] = -(cn * ny + at * vy)
        fz_[t] = -(cn * nz + at * vz)


@numba.njit(inline="always", fastmath=True, error_model="numpy")
def _difference(x, i, j):
    """Position i minus position j of ``x`` (3, N), by component."""
    return x[0, i] - x[0, j], x[1, i] - x[1, j], x[2, i] - x[2, j]


@numba.njit(inline="always", fastmath=True, error_model="numpy")
def _move(p, i, s, dx, dy, dz):
    """Move position i of ``p`` (3, N) by ``s`` times (dx, dy, dz): a projection's correction."""
    p[0, i] += s * dx
    p[1, i] += s * dy
    p[2, i] += s * dz


@numba.njit(inline="always", fastmath=True, error_model="numpy")
def _triangle_edges(x, a, b, c):
    """Triangle (a, b, c) of positions ``x`` (3, N): its edges a->b, a->c (e1, e2), their cross
    product (the normal scaled by twice the area) and its squared length, and the Gram entries
    e1.e1, e1.e2, e2.e2 of the barycentric system."""
    e1x, e1y, e1z = _difference(x, b, a)
    e2x, e2y, e2z = _difference(x, c, a)
    nx = e1y * e2z - e1z * e2y
    ny = e1z * e2x - e1x * e2z
    nz = e1x * e2y - e1y * e2x
    nn = nx * nx + ny * ny + nz * nz
    d00 = e1x * e1x + e1y * e1y + e1z * e1z
    d01 = e1x * e2x + e1y * e2y + e1z * e2z
    d11 = e2x * e2x + e2y * e2y + e2z * e2z
    return e1x, e1y, e1z, e2x, e2y, e2z, nx, ny, nz, nn, d00, d01, d11


@numba.njit(cache=True, fastmath=True, error_model="numpy")
def _point_triangle(px, py, pz, x, a, b, c):
    """(signed distance along the unit normal, barycentric wa, wb, wc of the projection, nx, ny, nz) of
    point p against triangle (a, b, c) of positions ``x`` (3, N); distance NaN if degenerate."""
    e1x, e1y, e1z, e2x, e2y, e2z, nx, ny, nz, nn, d00, d01, d11 = _triangle_edges(x, a, b, c)
    if nn < 1e-24:
        return math.nan, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    inv = 1.0 / math.sqrt(nn)
    nx *= inv
    ny *= inv
    nz *= inv
    rx = px - x[0, a]
    ry = py - x[1, a]
    rz = pz - x[2, a]
    dist = rx * nx + ry * ny + rz * nz
    # barycentric weights of the projection: areas of the sub-triangles over the whole (times |n|)
    d20 = rx * e1x + ry * e1y + rz * e1z
    d21 = rx * e2x + ry * e2y + rz * e2z
    den = d00 * d11 - d01 * d01
    wb = (d11 * d20 - d01 * d21) / den
    wc = (d00 * d21 - d01 * d20) / den
    return dist, 1.0 - wb - wc, wb, wc, nx, ny, nz


@numba.njit(cache=True, fastmath=True, error_model="numpy")
def _contact_candidates(x, inv_mass, tris, tri_layer, tri_seam, tri_rest_centroid, layer, seam, rest, skip2,
                        cell_m, reach, slack, cand, n_cand, grid, cell_items):
    """For every free vertex the triangles (at most ``cand.shape[1]``, lowest index first) it might
    touch: not its own, not a pattern neighbour of the same layer (rest distance^2 < ``skip2``) nor one
    by a seam, its projection inside the triangle grown by ``slack`` (barycentric) and within ``reach``
    of its plane.  Each triangle's box grown by ``reach`` goes into the cells of a dense grid over the
    cloth's box that it overlaps (cells of at least ``cell_m``); a vertex then looks in its own cell.
    Returns 0, or the storage the cells need when ``grid`` / ``cell_items`` are too small."""
    n = x.shape[1]
    n_tri = tris.shape[0]
    k_max = cand.shape[1]
    lo = np.empty(3)
    hi = np.empty(3)
    for d in range(3):
        lo[d] = x[d, 0]
        hi[d] = x[d, 0]
    for i in range(n):
        for d in range(3):
            lo[d] = min(lo[d], x[d, i])
            hi[d] = max(hi[d], x[d, i])
    size = cell_m
    while True:  # cells no finer than the grid's storage allows
        dims_x = int((hi[0] - lo[0] + 2 * reach) / size) + 1
        dims_y = int((hi[1] - lo[1] + 2 * reach) / size) + 1
        dims_z = int((hi[2] - lo[2] + 2 * reach) / size) + 1
        if dims_x * dims_y * dims_z + 1 <= grid.shape[0]:
            break
        size *= 1.5
    inv = 1.0 / size
    ox = lo[0] - reach
    oy = lo[1] - reach
    oz = lo[2] - reach
    n_cells = dims_x * dims_y * dims_z
    near = size + reach  # a triangle's centroid is within ~0.6 of an edge of any point on it
    near2 = near * near
    for i in range(n_cells + 1):
        grid[i] = 0
    for sweep in range(2):  # count, then fill (grid then holds each cell's start)
        for t in range(n_tri):
            a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
            lo_x = int((min(x[0, a], min(x[0, b], x[0, c])) - reach - ox) * inv)
            lo_y = int((min(x[1, a], min(x[1, b], x[1, c])) - reach - oy) * inv)
            lo_z = int((min(x[2, a], min(x[2, b], x[2, c])) - reach - oz) * inv)
            hi_x = min(int((max(x[0, a], max(x[0, b], x[0, c])) + reach - ox) * inv), dims_x - 1)
            hi_y = min(int((max(x[1, a], max(x[1, b], x[1, c])) + reach - oy) * inv), dims_y - 1)
            hi_z = min(int((max(x[2, a], max(x[2, b], x[2, c])) + reach - oz) * inv), dims_z - 1)
            for cz in range(lo_z, hi_z + 1):
                for cy in range(lo_y, hi_y + 1):
                    base = (cz * dims_y + cy) * dims_x
                    for cx in range(lo_x, hi_x + 1):
                        if sweep == 0:
                            grid[base + cx + 1] += 1
                        else:
                            cell_items[grid[base + cx]] = t
                            grid[base + cx] += 1
        if sweep == 0:
            for i in range(n_cells):
                grid[i + 1] += grid[i]
            if grid[n_cells] > cell_items.shape[0]:
                return grid[n_cells]
    # after the fill, grid[k] is where cell k ends (and where cell k + 1 starts)
    for v in range(n):
        n_cand[v] = 0
        if inv_mass[v] == 0.0:
            continue
        px, py, pz = x[0, v], x[1, v], x[2, v]
        cell = (int((pz - oz) * inv) * dims_y + int((py - oy) * inv)) * dims_x + int((px - ox) * inv)
        first = grid[cell - 1] if cell > 0 else 0
        vu = np.uint64(v)
        for slot in range(first, grid[cell]):
            t = cell_items[slot]
            a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
            if a == vu or b == vu or c == vu:
                continue
            ex = px - (x[0, a] + x[0, b] + x[0, c]) * (1.0 / 3.0)
            ey = py - (x[1, a] + x[1, b] + x[1, c]) * (1.0 / 3.0)
            ez = pz - (x[2, a] + x[2, b] + x[2, c]) * (1.0 / 3.0)
            if ex * ex + ey * ey + ez * ez > near2:
                continue
            ru = rest[v, 0] - tri_rest_centroid[t, 0]
            rv = rest[v, 1] - tri_rest_centroid[t, 1]
            if ru * ru + rv * rv < skip2 and (tri_layer[t] == layer[v] or seam[v] != 0 or tri_seam[t] != 0):
                continue
            dist, wa, wb, wc, _, _, _ = _point_triangle(px, py, pz, x, a, b, c)
            if not (abs(dist) <= reach) or wa < -slack or wb < -slack or wc < -slack:
                continue
            m = n_cand[v]  # keep the list sorted by triangle index (the order of the projections)
            if m == k_max and t > cand[v, m - 1]:
                continue
            if m < k_max:
                n_cand[v] = m + 1
            else:
                m -= 1
            while m > 0 and cand[v, m - 1] > t:
                cand[v, m] = cand[v, m - 1]
                m -= 1
            cand[v, m] = t
    return 0


@numba.njit(cache=True, fastmath=True, error_model="numpy")
def _triangle_frames(x, tris, frame):
    """Per triangle, what ``_point_triangle`` needs of it alone, once for all the points tested against
    it: ``frame[t]`` = (corner a, unit normal, edge a->b, edge a->c, d00, d01, d11 and 1 / det of the
    barycentric system, and 1 (0: degenerate, no point touches it)."""
    for t in range(tris.shape[0]):
        a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
        e1x, e1y, e1z, e2x, e2y, e2z, nx, ny, nz, nn, d00, d01, d11 = _triangle_edges(x, a, b, c)
        ok = nn >= 1e-24
        inv = 1.0 / math.sqrt(nn) if ok else 0.0
        frame[t, 0] = x[0, a]
        frame[t, 1] = x[1, a]
        frame[t, 2] = x[2, a]
        frame[t, 3] = nx * inv
        frame[t, 4] = ny * inv
        frame[t, 5] = nz * inv
        frame[t, 6] = e1x
        frame[t, 7] = e1y
        frame[t, 8] = e1z
        frame[t, 9] = e2x
        frame[t, 10] = e2y
        frame[t, 11] = e2z
        frame[t, 12] = d00
        frame[t, 13] = d01
        frame[t, 14] = d11
        frame[t, 15] = 1.0 / (d00 * d11 - d01 * d01) if ok else 0.0
        frame[t, 16] = 1.0 if ok else 0.0


@numba.njit(cache=True, fastmath=True, error_model="numpy")
def _layer_candidates(x, inv_mass, tris, near_start, near_tris, reach, slack, cand, n_cand, frame):
    """``_contact_candidates`` for the two layers only: each vertex's candidates come from its
    pattern list (``near_tris[near_start[v]:near_start[v + 1]]``, the other layer's triangles near its
    own place), kept where the vertex is within ``reach`` of the triangle's plane and projects inside
    it grown by ``slack``; first ``cand.shape[1]`` by triangle index.  ``frame`` (M, 17) is scratch
    for ``_triangle_frames``."""
    if near_tris.shape[0] > 0:  # a one-layer cloth's vertices have no lists: no frame is looked at
        _triangle_frames(x, tris, frame)
    n = x.shape[1]
    k_max = cand.shape[1]
    for v in range(n):
        n_cand[v] = 0
        if inv_mass[v] == 0.0:
            continue
        px, py, pz = x[0, v], x[1, v], x[2, v]
        m = 0
        for slot in range(near_start[v], near_start[v + 1]):
            t = near_tris[slot]
            rx = px - frame[t, 0]
            ry = py - frame[t, 1]
            rz = pz - frame[t, 2]
            dist = rx * frame[t, 3] + ry * frame[t, 4] + rz * frame[t, 5]
            d20 = rx * frame[t, 6] + ry * frame[t, 7] + rz * frame[t, 8]
            d21 = rx * frame[t, 9] + ry * frame[t, 10] + rz * frame[t, 11]
            wb = (frame[t, 14] * d20 - frame[t, 13] * d21) * frame[t, 15]
            wc = (frame[t, 12] * d21 - frame[t, 13] * d20) * frame[t, 15]
            # Written always and counted when kept (most are not, in no order a branch predictor
            # learns); a degenerate triangle's frame is all zeros but its flag.
            cand[v, m] = t
            m += (frame[t, 16] != 0.0) & (abs(dist) <= reach) & (wb >= -slack) & (wc >= -slack) & (
                1.0 - wb - wc >= -slack)
            if m == k_max:
                break
        n_cand[v] = m


@numba.njit(cache=True, fastmath=True, error_model="numpy")
def _contact_pairs(tris, tri_layer, layer, cand, n_cand, pairs):
    """The candidates as one list in projection order (by vertex, then as listed): per pair the vertex,
    the triangle's corners and whether the triangle is of the other layer, so that the projections
    read them in sequence instead of through the triangle table.  Returns the number of pairs."""
    n_pairs = 0
    for v in range(cand.shape[0]):
        for k in range(n_cand[v]):
            t = cand[v, k]
            pairs[n_pairs, 0] = v
            pairs[n_pairs, 1] = tris[t, 0]
            pairs[n_pairs, 2] = tris[t, 1]
            pairs[n_pairs, 3] = tris[t, 2]
            pairs[n_pairs, 4] = tri_layer[t] != layer[v]
            n_pairs += 1
    return n_pairs


@numba.njit(cache=True, fastmath=True, error_model="numpy")
def _cloth_contact(p, x, inv_mass, pairs, n_pairs, thickness, reach):
    """Project every candidate (vertex, triangle; ``pairs[:n_pairs]`` of ``_contact_pairs``) to one
    fabric thickness apart, on the side of the triangle the vertex was on at the start of the step (the
    other layer's side, for a pair that starts exactly in one plane: each layer's normals face out of
    the garment)."""
    far_thick2 = thickness * thickness * (1.0 + 1e-9)
    for k in range(n_pairs):
        v, a, b, c = pairs[k, 0], pairs[k, 1], pairs[k, 2], pairs[k, 3]
        e1x, e1y, e1z, e2x, e2y, e2z, nx, ny, nz, nn, d00, d01, d11 = _triangle_edges(p, a, b, c)
        if nn < 1e-24:
            continue
        rx, ry, rz = _difference(p, v, a)
        bx, by, bz = _difference(x, v, a)
        # Most candidates are apart: decide that on the unnormalised normal, without the square
        # root and division (a margin of 1e-9 keeps every doubtful pair for the exact test below).
        # (A pair beyond reach on either side needs no test of its own: the exact test drops it.)
        dist_n = rx * nx + ry * ny + rz * nz  # |n| times the distance
        dist_n2 = dist_n * dist_n
        before_n = bx * nx + by * ny + bz * nz
        # (one branch on the three tests, & rather than and: each of them alone is unpredictable)
        if ((before_n * before_n > 1e-18 * (bx * bx + by * by + bz * bz) * nn)
                & ((dist_n > 0.0) == (before_n > 0.0)) & (dist_n2 > far_thick2 * nn)):
            continue  # more than a thickness away on the side it came from
        inv = 1.0 / math.sqrt(nn)
        nx *= inv
        ny *= inv
        nz *= inv
        dist = rx * nx + ry * ny + rz * nz
        before = bx * nx + by * ny + bz * nz
        side = 1.0
        if before < 0.0 or (before == 0.0 and pairs[k, 4] != 0):
            side = -1.0
        gap = side * dist
        if gap >= thickness or gap < -reach:  # apart, or through by more than a step could carry
            continue
        # barycentric weights of the projection (a point on an edge may round to just outside)
        d20 = rx * e1x + ry * e1y + rz * e1z
        d21 = rx * e2x + ry * e2y + rz * e2z
        den_b = d00 * d11 - d01 * d01
        wb = (d11 * d20 - d01 * d21) / den_b
        wc = (d00 * d21 - d01 * d20) / den_b
        wa = 1.0 - wb - wc
        if wa < -0.02 or wb < -0.02 or wc < -0.02:
            continue
        w_v = inv_mass[v]
        w_a = wa * inv_mass[a]
        w_b = wb * inv_mass[b]
        w_c = wc * inv_mass[c]
        den = w_v + wa * w_a + wb * w_b + wc * w_c
        if den <= 0.0:
            continue
        lam = (thickness - gap) / den * side
        lx = lam * nx
        ly = lam * ny
        lz = lam * nz
        _move(p, v, w_v, lx, ly, lz)
        _move(p, a, -w_a, lx, ly, lz)
        _move(p, b, -w_b, lx, ly, lz)
        _move(p, c, -w_c, lx, ly, lz)


@numba.njit(cache=True, fastmath=True, error_model="numpy")
def _attach(p, held, attach_map, gain, targets, residual):
    """Put the jaws' material points on their targets in one projection: with ``attach_map`` (A, H)
    the points as combinations of the held vertices, the residual ``r = targets - attach_map @ p[held]``
    and the precomputed mass-weighted least-change ``gain`` (H, A), ``p[held] += gain @ r``."""
    n_points = attach_map.shape[0]
    n_held = held.shape[0]
    for a in range(n_points):
        for d in range(3):
            acc = targets[a, d]
            for k in range(n_held):
                acc -= attach_map[a, k] * p[d, held[k]]
            residual[a, d] = acc
    for k in range(n_held):
        vi = held[k]
        for d in range(3):
            acc = 0.0
            for a in range(n_points):
                acc += gain[k, a] * residual[a, d]
            p[d, vi] += acc


@numba.njit(cache=True, nogil=True)
def _transpose(src, dst):
    """``dst[:, :] = src.T`` as plain loops (numba compiles its array expressions far slower)."""
    for i in range(src.shape[0]):
        for k in range(src.shape[1]):
            dst[k, i] = src[i, k]


@numba.njit(cache=True, fastmath=True, error_model="numpy", nogil=True)
def simulate(x_m, v_m_s, inv_mass, edges, edge_rest, edge_compl, hinges, hinge_k, hinge_compl, tris,
             held, attach_map, attach_gain, grasp_targets, h, iterations, gravity, rho, cd_n, cd_t, tau,
             tau_b, mu, offset, partner, shield, together, apart, contact, contact_every, margin,
             cell_m, tri_layer, tri_seam, tri_rest_centroid, layer, seam, rest, skip2, near_start, near_tris,
             cand, n_cand, stop_flag, check_every):
    """Advance ``x_m``, ``v_m_s`` (in place) by ``grasp_targets.shape[0]`` steps of ``h`` seconds.

    ``grasp_targets[s, a]`` is where the jaws hold attachment point ``a`` (the material point
    ``sum_k attach_map[a, k] * x[held[k]]``) at the end of step ``s``.  Every ``check_every``
    steps the kernel looks at ``stop_flag[0]`` (another thread may set it: the kernel runs without
    the GIL) and returns early when it is non-zero.  Returns the
    number of steps done; the caller checks finiteness.
    """
    n = x_m.shape[0]
    n_edges = edges.shape[0]
    n_hinges = hinges.shape[0]
    # The sweeps work on coordinate-major copies (3, N): a vertex's coordinate is then one array
    # row plus the vertex index, with no multiply by a run-time row stride per gathered vertex.
    x = np.empty((3, n))
    v = np.empty((3, n))
    _transpose(x_m, x)
    _transpose(v_m_s, v)
    p = np.empty_like(x)
    force = np.empty_like(x)
    fall = np.where(inv_mass > 0.0, h * gravity, 0.0)  # a step's gravity on the free vertices' velocity
    tri_inv_mass = np.empty(tris.shape[0])
    # The drag's scratch, rows 128 bytes apart modulo 4 KiB: rows a multiple of 4 KiB long put a
    # triangle's entries in one cache set and its loads behind unrelated stores (the towel's 513
    # triangles made the drag 20 % slower).
    drag_rows = np.empty((10, tris.shape[0] + (16 - tris.shape[0]) % 512))
    for t in range(tris.shape[0]):
        tri_inv_mass[t] = inv_mass[tris[t, 0]] + inv_mass[tris[t, 1]] + inv_mass[tris[t, 2]]
    lam_e = np.empty(n_edges)
    lam_h = np.empty((n_hinges, 3))
    multi_sweep = iterations > 1
    gamma = tau / h
    one_gamma = 1.0 + gamma
    gamma_b = tau_b / h
    inv_h2 = 1.0 / (h * h)
    # Per-constraint XPBD terms that do not change during a call: alpha~ = alpha / h^2 and the
    # reciprocal of the denominator (1 + gamma) * sum(w |grad C|^2) + alpha~ (0 when nothing moves).
    edge_alpha = edge_compl * inv_h2
    edge_den = np.zeros(n_edges)
    for e in range(n_edges):
        wsum = inv_mass[edges[e, 0]] + inv_mass[edges[e, 1]]
        if wsum > 0.0:
            edge_den[e] = 1.0 / (one_gamma * wsum + edge_alpha[e])
    # the two vertices' inverse masses times den, in sweep order (0 for an edge whose ends are both
    # held: it moves nothing)
    edge_w = np.empty((n_edges, 2))
    for e in range(n_edges):
        edge_w[e, 0] = inv_mass[edges[e, 0]] * edge_den[e]
        edge_w[e, 1] = inv_mass[edges[e, 1]] * edge_den[e]
    hinge_alpha = hinge_compl * inv_h2
    hinge_den = np.zeros(n_hinges)
    for b in range(n_hinges):
        wsum = 0.0
        for k in range(4):
            wsum += inv_mass[hinges[b, k]] * hinge_k[b, k] ** 2
        if wsum > 0.0:
            hinge_den[b] = 1.0 / ((1.0 + gamma_b) * wsum + hinge_alpha[b])
    # The multiplier step is dlam = d_c u with d_c = (1 + gamma_b) den and
    # u = gamma_b / (1 + gamma_b) sum_k K_k x_k - C (- alpha~ / (1 + gamma_b) lambda, multi-sweep only);
    # per hinge: the four Bergou weights, then each vertex's inverse mass times its weight times d_c,
    # so that a vertex moves by its factor times u and a sweep loads no per-hinge factor of its own.
    damp_b = gamma_b / (1.0 + gamma_b)
    hinge_kw = np.empty((n_hinges, 8))
    hinge_dc = (1.0 + gamma_b) * hinge_den
    hinge_a = hinge_alpha * (1.0 / (1.0 + gamma_b))
    for b in range(n_hinges):
        for k in range(4):
            hinge_kw[b, k] = hinge_k[b, k]
            hinge_kw[b, 4 + k] = inv_mass[hinges[b, k]] * hinge_k[b, k] * hinge_dc[b]
    n_tri = tris.shape[0]
    grid = np.zeros(64 * n_tri + 1, dtype=np.int64)
    cell_items = np.zeros(16 * n_tri, dtype=np.int64)
    frame = np.empty((n_tri if contact == 1 else 0, 17))
    thickness = 2.0 * offset  # one fabric: two half-thicknesses
    reach = thickness + margin
    slack = 0.25  # candidates may project this far outside a triangle (barycentric)
    residual = np.empty((attach_map.shape[0], 3))
    pairs = np.empty((cand.size, 5), dtype=np.uint64)
    n_pairs = 0
    n_steps = grasp_targets.shape[0]
    force[:, :] = 0.0  # the drag adds to it; the update of the velocities reads it and clears it
    inv_h = 1.0 / h
    for s in range(n_steps):
        if s % check_every == 0 and stop_flag[0] != 0:
            _transpose(x, x_m)
            _transpose(v, v_m_s)
            return s
        _drag(x, v, tris, tri_inv_mass, partner, shield, together, apart, 0.5 * rho * cd_n, 0.5 * rho * cd_t,
              h, force, drag_rows)
        if contact == 1 and s % contact_every == 0:
            _layer_candidates(x, inv_mass, tris, near_start, near_tris, reach, slack, cand, n_cand, frame)
        elif contact == 2 and s % contact_every == 0:
            while True:
                need = _contact_candidates(x, inv_mass, tris, tri_layer, tri_seam, tri_rest_centroid, layer,
                                           seam, rest, skip2, cell_m, reach, slack, cand, n_cand, grid,
                                           cell_items)
                if need == 0:
                    break
                cell_items = np.zeros(2 * need, dtype=np.int64)
        if contact != 0 and s % contact_every == 0:
            n_pairs = _contact_pairs(tris, tri_layer, layer, cand, n_cand, pairs)
        for i in range(n):
            # no branch on the held vertices (their velocity gains exactly 0; it is recomputed at
            # the end of the step anyway), so that LLVM vectorises the loop
            s_i = h * inv_mass[i]
            v[0, i] += s_i * force[0, i]
            v[1, i] += s_i * force[1, i]
            v[2, i] += s_i * force[2, i] - fall[i]
            force[0, i] = 0.0
            force[1, i] = 0.0
            force[2, i] = 0.0
            p[0, i] = x[0, i] + h * v[0, i]
            p[1, i] = x[1, i] + h * v[1, i]
            p[2, i] = x[2, i] + h * v[2, i]
        _attach(p, held, attach_map, attach_gain, grasp_targets[s], residual)
        # The multipliers start each step at 0; with one sweep (the garments' case) they are never
        # read again, so they are neither cleared nor kept.
        if multi_sweep:
            lam_e[:] = 0.0
            lam_h[:, :] = 0.0
        for _it in range(iterations):
            for e in range(n_edges):
                i = edges[e, 0]
                j = edges[e, 1]
                dx, dy, dz = _difference(p, i, j)
                length2 = dx * dx + dy * dy + dz * dz
                if length2 < 1e-24:
                    continue
                length = math.sqrt(length2)
                # 1 / |d|^2 rather than 1 / |d|: the division then runs beside the square root
                # instead of after it, on the sweep's critical path (~30 % of the edges' time).
                inv_len2 = 1.0 / length2
                # Damping term: the constraint's rate over the step, grad C . (p - x)
                # = |d| - d . (x_i - x_j) / |d|; the step along d is dlam / |d|, so with
                # dlam = (rest - A - |d| - gamma * rate) * den (A = alpha~ lambda, multi-sweep only):
                # dlam / |d| = ((rest - A) |d| + gamma d . (x_i - x_j)) / |d|^2 - (1 + gamma), times den
                # (which edge_w holds).
                moved = dx * (x[0, i] - x[0, j]) + dy * (x[1, i] - x[1, j]) + dz * (x[2, i] - x[2, j])
                target = edge_rest[e]
                if multi_sweep:
                    target -= edge_alpha[e] * lam_e[e]
                step_len = (target * length + gamma * moved) * inv_len2 - one_gamma
                if multi_sweep:
                    lam_e[e] += step_len * length * edge_den[e]
                s_i = edge_w[e, 0] * step_len
                s_j = edge_w[e, 1] * step_len
                _move(p, i, s_i, dx, dy, dz)
                _move(p, j, -s_j, dx, dy, dz)
            for b in range(n_hinges):
                # C = sum_k K_k p_k and its damping term gamma_b * (C - sum_k K_k x_k)
                cx = 0.0
                cy = 0.0
                cz = 0.0
                ox = 0.0
                oy = 0.0
                oz = 0.0
                for k in range(4):
                    vi = hinges[b, k]
                    kk = hinge_kw[b, k]
                    cx += kk * p[0, vi]
                    cy += kk * p[1, vi]
                    cz += kk * p[2, vi]
                    ox += kk * x[0, vi]
                    oy += kk * x[1, vi]
                    oz += kk * x[2, vi]
                lx = damp_b * ox - cx
                ly = damp_b * oy - cy
                lz = damp_b * oz - cz
                if multi_sweep:
                    a_b = hinge_a[b]
                    lx -= a_b * lam_h[b, 0]
                    ly -= a_b * lam_h[b, 1]
                    lz -= a_b * lam_h[b, 2]
                    d_c = hinge_dc[b]
                    lam_h[b, 0] += d_c * lx
                    lam_h[b, 1] += d_c * ly
                    lam_h[b, 2] += d_c * lz
                for k in range(4):
                    vi = hinges[b, k]
                    s_k = hinge_kw[b, 4 + k]
                    p[0, vi] += s_k * lx
                    p[1, vi] += s_k * ly
                    p[2, vi] += s_k * lz
        if contact != 0:
            _cloth_contact(p, x, inv_mass, pairs, n_pairs, thickness, reach)
        # Table contact with Coulomb friction (position level, Macklin et al. 2014), and the step's
        # velocities (the held vertices' again below, once the jaws have moved them).
        for i in range(n):
            if inv_mass[i] != 0.0 and p[2, i] < offset:
                depth = offset - p[2, i]
                p[2, i] = offset
                sx = p[0, i] - x[0, i]
                sy = p[1, i] - x[1, i]
                slip = math.sqrt(sx * sx + sy * sy)
                limit = mu * depth
                if slip <= limit:
                    p[0, i] = x[0, i]
                    p[1, i] = x[1, i]
                else:
                    f = limit / slip
                    p[0, i] -= f * sx
                    p[1, i] -= f * sy
            v[0, i] = (p[0, i] - x[0, i]) * inv_h
            v[1, i] = (p[1, i] - x[1, i]) * inv_h
            v[2, i] = (p[2, i] - x[2, i]) * inv_h
        # The jaws have the last word: their material points end the step where the gripper is.
        _attach(p, held, attach_map, attach_gain, grasp_targets[s], residual)
        for k in range(held.shape[0]):
            i = held[k]
            v[0, i] = (p[0, i] - x[0, i]) * inv_h
            v[1, i] = (p[1, i] - x[1, i]) * inv_h
            v[2, i] = (p[2, i] - x[2, i]) * inv_h
        x, p = p, x  # the step's end positions are the next step's start
    _transpose(x, x_m)
    _transpose(v, v_m_s)
    return n_steps


# -- the Python-facing object -------------------------------------------------------------------------


class Cloth:
    """A cloth mesh with its state (positions ``x_m``, velocities ``v_m_s``) and the jaws' hold.

    ``rest_m`` is the flat pattern (z = 0 for every vertex; two layers of a garment share positions
    there), ``layer`` the layer index of each vertex (0 front or the only layer, 1 back; a seam vertex,
    shared by both, 0), ``triangle_layer`` each triangle's and ``triangle_partner`` the same pattern
    triangle in the other layer (-1: none), for contact and the layers' drag.  The jaws hold
    *attachment points*: material points ``sum_k attach_w[a, k] * x[attach_idx[a, k]]`` (barycentric
    in a rest triangle, so a grasp does not depend on where the mesh happens to have vertices);
    ``step(targets)`` runs ``len(targets)`` steps of ``config.dt_s`` with the points on the targets;
    with ``released`` set (the jaws open) nothing is held and the cloth falls freely.
    """

    def __init__(self, rest_m: np.ndarray, triangles: np.ndarray, material: ClothMaterial,
                 config: ClothConfig | None = None, attach_idx: np.ndarray | None = None,
                 attach_w: np.ndarray | None = None, layer: np.ndarray | None = None,
                 triangle_layer: np.ndarray | None = None,
                 triangle_partner: np.ndarray | None = None) -> None:
        self.config = config or ClothConfig()
        self.material = material
        self.rest_m = np.ascontiguousarray(rest_m, dtype=np.float64)
        self.triangles = np.ascontiguousarray(triangles, dtype=np.int64)
        self.topology = build_topology(self.rest_m, self.triangles, material)
        n = len(self.rest_m)
        self.layer = (np.zeros(n, dtype=np.int64) if layer is None
                      else np.ascontiguousarray(layer, dtype=np.int64))
        if attach_idx is None:
            attach_idx, attach_w = np.zeros((0, 3), dtype=np.int64), np.zeros((0, 3))
        self.attach_idx = np.ascontiguousarray(attach_idx, dtype=np.int64).reshape(-1, 3)
        self.attach_w = np.ascontiguousarray(attach_w, dtype=np.float64).reshape(-1, 3)
        if self.attach_idx.shape != self.attach_w.shape or (
                len(self.attach_idx) and (self.attach_idx.min() < 0 or self.attach_idx.max() >= n)):
            raise ValueError("attachments need matching (A, 3) vertex indices and weights")
        self.inv_mass = 1.0 / self.topology.vertex_mass_kg
        self.sweeps_per_step = self._sweeps_per_step()
        self.x_m = self.rest_m.copy()
        self.v_m_s = np.zeros_like(self.x_m)
        self._contact = self._contact_arrays(triangle_layer, triangle_partner)
        self._no_stop = np.zeros(1, dtype=np.int8)
        self.held_vertices = np.unique(self.attach_idx[self.attach_w > 0])  # what the jaws move
        self.attach_map, self.attach_gain = self._attach_projection()
        self.released = False  # open jaws: no point is held and the targets are ignored
        self._released_hold = (np.zeros(0, dtype=np.uint64), np.zeros((0, 0)), np.zeros((0, 0)))
        # The kernel indexes with unsigned copies of the index arrays: numba then skips its
        # negative-index wrap-around on every gathered vertex (~6 % of a step), same arithmetic.
        t = self.topology
        self._kernel_index = tuple(np.ascontiguousarray(a, dtype=np.uint64) for a in (
            t.edges, t.hinges, t.drag_triangles, self.held_vertices))

    @classmethod
    def held_at_vertices(cls, rest_m, triangles, material, vertices, config=None, layer=None) -> Cloth:
        """A cloth whose jaws hold whole vertices (tests and simple set-ups)."""
        idx = np.repeat(np.asarray(vertices, dtype=np.int64)[:, None], 3, axis=1)
        w = np.zeros(idx.shape)
        w[:, 0] = 1.0
        return cls(rest_m, triangles, material, config, idx, w, layer)

    def _contact_arrays(self, triangle_layer, triangle_partner) -> tuple:
        """Per triangle in the kernel's (colour) order: partner, layer, seam flag; the hash's cell size
        (the mean edge); rest centroids; per vertex the seam flag; the pattern-neighbour radius^2;
        candidate storage."""
        t = self.topology
        m = len(self.triangles)
        layer_t = (np.zeros(m, dtype=np.int64) if triangle_layer is None
                   else np.asarray(triangle_layer, dtype=np.int64))
        partner = (-np.ones(m, dtype=np.int64) if triangle_partner is None
                   else np.asarray(triangle_partner, dtype=np.int64))
        if layer_t.shape != (m,) or partner.shape != (m,) or partner.max(initial=-1) >= m:
            raise ValueError(f"triangle_layer and triangle_partner need one entry per triangle ({m})")
        order = t.drag_order
        position = np.empty(m, dtype=np.int64)
        position[order] = np.arange(m)
        partner_k = np.where(partner[order] >= 0, position[np.maximum(partner[order], 0)], -1)
        seam = np.zeros(self.n_vertices, dtype=np.int64)
        for lay in (0, 1):
            used = np.zeros(self.n_vertices, dtype=bool)
            used[self.triangles[layer_t == lay].ravel()] = True
            seam += used
        seam = (seam > 1).astype(np.int64)  # a vertex of triangles of both layers
        tris = t.drag_triangles
        rest_c = self.rest_m[tris].mean(axis=1)
        edge = float(np.mean(t.edge_rest_m))
        skip = 1.5 * edge  # pattern neighbours: the vertex's ring and the next
        cand = np.zeros((self.n_vertices, 8), dtype=np.int64)
        tri_seam = seam[tris].max(axis=1)
        layer_k = layer_t[order]
        # "layers" mode: per vertex, the other layer's triangles whose rest centroid is within 1.2
        # edges of it (the layers may slide that far before the pattern loses track), none by a seam.
        d2 = np.sum((self.rest_m[:, None, :2] - rest_c[None, :, :2]) ** 2, axis=2)
        near = (d2 < (1.2 * edge) ** 2) & (layer_k[None, :] != self.layer[:, None]) & (
            tri_seam[None, :] == 0) & (seam[:, None] == 0)
        near_start = np.concatenate([[0], np.cumsum(near.sum(axis=1))]).astype(np.int64)
        near_tris = np.nonzero(near)[1].astype(np.int64)  # row-major: by vertex, then triangle index
        return (np.ascontiguousarray(partner_k), np.ascontiguousarray(layer_k),
                np.ascontiguousarray(tri_seam), edge,
                np.ascontiguousarray(rest_c[:, :2]), seam, skip * skip, near_start, near_tris, cand,
                np.zeros(self.n_vertices, dtype=np.int64))

    def _attach_projection(self) -> tuple[np.ndarray, np.ndarray]:
        """``(attach_map, gain)``: the points as combinations of the held vertices (A, H), and the
        mass-weighted least-change correction (H, A) that puts every point on its target,
        ``M^-1 W^T (W M^-1 W^T)^+``.  The points of one jaw share vertices, so projecting them one at a
        time would need tens of passes to converge to this; where a layout is slightly inconsistent
        (more points than held vertices, a target layout a few microns off rigid) it is the
        least-squares fit."""
        held = self.held_vertices
        column = {int(v): k for k, v in enumerate(held)}
        attach_map = np.zeros((self.n_attachments, len(held)))
        for a in range(self.n_attachments):
            for vi, wk in zip(self.attach_idx[a], self.attach_w[a], strict=True):
                if wk > 0:
                    attach_map[a, column[int(vi)]] += wk
        inv_m = self.inv_mass[held]
        gain = (inv_m[:, None] * attach_map.T) @ np.linalg.pinv((attach_map * inv_m) @ attach_map.T)
        return np.ascontiguousarray(attach_map), np.ascontiguousarray(gain)

    def _sweeps_per_step(self) -> int:
        """``max(config.iterations, ceil(wave_margin * c * h / L))`` with ``c = sqrt(E / sigma)`` the
        stretch wave speed and ``L`` the mean rest edge length: the same physics on a finer mesh or
        a longer step gets the sweeps it needs to carry tension as fast as the fabric does."""
        c = math.sqrt(self.material.stretch_rigidity_n_m / self.material.mass_per_area_kg_m2)
        length = float(np.mean(self.topology.edge_rest_m))
        need = math.ceil(self.config.wave_margin * c * self.config.dt_s / length - 1e-9)
        return max(self.config.iterations, need)

    @property
    def n_vertices(self) -> int:
        return len(self.x_m)

    @property
    def n_attachments(self) -> int:
        return len(self.attach_idx)

    @property
    def mass_kg(self) -> float:
        return float(self.topology.vertex_mass_kg.sum())

    def attached_points_m(self) -> np.ndarray:
        """(A, 3) current positions of the held material points."""
        return np.einsum("ak,akd->ad", self.attach_w, self.x_m[self.attach_idx])

    def set_state(self, x_m: np.ndarray, v_m_s: np.ndarray | None = None) -> None:
        x_m = np.asarray(x_m, dtype=np.float64)
        if x_m.shape != self.x_m.shape:
            raise ValueError(f"state shape {x_m.shape} != mesh shape {self.x_m.shape}")
        self.x_m = np.ascontiguousarray(x_m).copy()
        self.v_m_s = np.zeros_like(self.x_m) if v_m_s is None else np.ascontiguousarray(v_m_s).copy()

    def step(self, grasp_targets_m: np.ndarray, stop_flag: np.ndarray | None = None,
             check_every: int = 1) -> int:
        """Run one step per row of ``grasp_targets_m`` (shape (S, n_attachments, 3)); returns the steps
        done, fewer when ``stop_flag[0]`` (an int8 array another thread may set) became non-zero —
        it is looked at every ``check_every`` steps."""
        targets = np.ascontiguousarray(grasp_targets_m, dtype=np.float64)
        if targets.ndim != 3 or targets.shape[1:] != (self.n_attachments, 3):
            raise ValueError(f"grasp targets must have shape (S, {self.n_attachments}, 3), "
                             f"got {targets.shape}")
        flag = self._no_stop if stop_flag is None else stop_flag
        c, t = self.config, self.topology
        edges, hinges, tris, held = self._kernel_index
        (partner, tri_layer, tri_seam, cell_m, rest_c, seam, skip2, near_start, near_tris, cand,
         n_cand) = self._contact
        attach_map, attach_gain = self.attach_map, self.attach_gain
        if self.released:
            held, attach_map, attach_gain = self._released_hold
            targets = np.ascontiguousarray(targets[:, :0])
        return int(simulate(self.x_m, self.v_m_s, self.inv_mass, edges, t.edge_rest_m,
                            t.edge_compliance, hinges, t.hinge_k, t.hinge_compliance, tris,
                            held, attach_map, attach_gain, targets,
                            c.dt_s, self.sweeps_per_step, c.gravity_m_s2, c.air_density_kg_m3,
                            c.drag_normal_cd, c.drag_tangential_cd, c.damping_tau_s, c.bend_damping_tau_s,
                            c.friction_mu, c.contact_offset_m, partner, c.layer_shield, c.layer_together_m,
                            c.layer_apart_m, CONTACT_MODES.index(c.contact), c.contact_every,
                            c.contact_margin_m, cell_m, tri_layer, tri_seam, rest_c, self.layer, seam,
                            self.rest_m, skip2, near_start, near_tris, cand, n_cand,
                            flag, max(1, int(check_every))))

    def hold(self, n_steps: int) -> None:
        """Run ``n_steps`` with the jaws where they are (released: the cloth falls freely)."""
        here = self.attached_points_m()
        self.step(np.broadcast_to(here, (n_steps, *here.shape)))

    def is_finite(self) -> bool:
        return bool(np.isfinite(self.x_m).all() and np.isfinite(self.v_m_s).all())

    def kinetic_energy_j(self) -> float:
        m = self.topology.vertex_mass_kg
        return float(0.5 * np.sum(m * np.sum(self.v_m_s**2, axis=1)))

    def potential_energy_j(self) -> float:
        """Gravity (height above the table) plus stretch and bending energy."""
        t = self.topology
        grav = float(np.sum(t.vertex_mass_kg * self.config.gravity_m_s2 * self.x_m[:, 2]))
        d = np.linalg.norm(self.x_m[t.edges[:, 0]] - self.x_m[t.edges[:, 1]], axis=1) - t.edge_rest_m
        stretch = float(0.5 * np.sum(d**2 / t.edge_compliance))
        c = np.einsum("hk,hkd->hd", t.hinge_k, self.x_m[t.hinges])
        bend = float(0.5 * np.sum(np.sum(c**2, axis=1) / t.hinge_compliance))
        return grav + stretch + bend

    def max_strain(self) -> float:
        t = self.topology
        d = np.linalg.norm(self.x_m[t.edges[:, 0]] - self.x_m[t.edges[:, 1]], axis=1)
        return float(np.max(d / t.edge_rest_m - 1.0))
