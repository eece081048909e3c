"""The twin's XPBD cloth: stability, determinism, and that its damping, drag and friction are physical."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot.sim.cloth import Cloth, ClothConfig, ClothMaterial, build_topology
from robot.sim.garments import GarmentSpec

TOWEL = ClothMaterial(mass_per_area_kg_m2=0.4, stretch_rigidity_n_m=120.0, bend_rigidity_n_m=3e-5)


def _sheet(width=0.3, length=0.4, spacing=0.04) -> tuple[np.ndarray, np.ndarray]:
    spec = GarmentSpec("sheet", "towel", "test", ((-width / 2, 0.0), (width / 2, 0.0), (width / 2, length),
                                                   (-width / 2, length)), (), False, TOWEL, (1.0, 0.0, 0.0),
                       spacing)
    mesh = spec.mesh()
    return mesh.rest_m, mesh.triangles


def _top_centre(rest: np.ndarray, k: int = 2) -> np.ndarray:
    d = np.linalg.norm(rest[:, :2] - [0.0, rest[:, 1].max()], axis=1)
    return np.argsort(d)[:k]


def _hanging(config: ClothConfig | None = None, height=1.5) -> Cloth:
    rest, tris = _sheet()
    cloth = Cloth.held_at_vertices(rest, tris, TOWEL, _top_centre(rest), config)
    x = rest.copy()
    x[:, 2] = height + rest[:, 1] - rest[:, 1].max()
    x[:, 1] = 0.0
    cloth.set_state(x)
    return cloth


def test_topology_masses_and_hinges():
    rest, tris = _sheet()
    topo = build_topology(rest, tris, TOWEL)
    area = 0.3 * 0.4
    assert topo.vertex_mass_kg.sum() == pytest.approx(TOWEL.mass_per_area_kg_m2 * area, rel=0.15)
    # Flat rest shape: every bending constraint is satisfied there.
    c = np.einsum("hk,hkd->hd", topo.hinge_k, rest[topo.hinges])
    assert np.abs(c).max() < 1e-12
    assert len(topo.hinges) > 0 and len(topo.edges) > len(tris)


def test_bad_material_and_config_are_named():
    with pytest.raises(ValueError, match="mass_per_area_kg_m2"):
        ClothMaterial(0.0, 100.0, 1e-5)
    with pytest.raises(ValueError, match="dt_s"):
        ClothConfig(dt_s=-1.0)
    with pytest.raises(ValueError, match="iterations"):
        ClothConfig(iterations=0)


def test_no_blow_up_at_3_m_s():
    """The jaws whip the sheet round a 0.5 m circle at 3 m/s, then stop dead."""
    cloth = _hanging()
    h = cloth.config.dt_s
    t = np.arange(1, round(1.2 / h) + 1) * h
    speed = 3.0 * np.clip(t / 0.2, 0.0, 1.0)  # ramp up over 0.2 s
    angle = np.cumsum(speed * h) / 0.5
    held = cloth.attached_points_m()
    centre = held.mean(axis=0) - [0.0, 0.5, 0.0]
    offsets = held - held.mean(axis=0)
    path = centre + 0.5 * np.stack([np.zeros_like(angle), np.cos(angle), np.sin(angle)], axis=1)
    cloth.step(path[:, None, :] + offsets[None])
    assert cloth.is_finite()
    assert cloth.max_strain() < 1.0
    cloth.hold(round(0.5 / h))
    assert cloth.is_finite()
    assert np.abs(cloth.v_m_s).max() < 5.0
    assert cloth.max_strain() < 0.5


def test_same_seed_same_result():
    runs = []
    for _ in range(2):
        cloth = _hanging()
        rng = np.random.default_rng(7)
        cloth.set_state(cloth.x_m + rng.normal(0, 0.01, cloth.x_m.shape))
        cloth.hold(400)
        runs.append(cloth.x_m.copy())
    np.testing.assert_array_equal(runs[0], runs[1])


def test_jaw_points_follow_their_targets_also_between_vertices():
    rest, tris = _sheet()
    top = _top_centre(rest, 2)
    # A point a third of the way between two top vertices, and one inside a triangle.
    tri = tris[np.flatnonzero(np.isin(tris, top).sum(axis=1) == 2)[0]]
    idx = np.array([[top[0], top[1], top[1]], tri])
    w = np.array([[2 / 3, 1 / 3, 0.0], [0.2, 0.3, 0.5]])
    cloth = Cloth(rest, tris, TOWEL, None, idx, w)
    start = cloth.attached_points_m()
    path = start[None] + np.linspace(0, 1, 300)[:, None, None] * np.array([0.0, 0.2, 0.3])
    cloth.step(path)
    np.testing.assert_allclose(cloth.attached_points_m(), path[-1], atol=1e-12)
    assert cloth.is_finite() and cloth.max_strain() < 0.5


def test_grasp_vertices_follow_their_targets():
    cloth = _hanging()
    start = cloth.attached_points_m()
    steps = np.linspace(0, 1, 200)[:, None, None] * np.array([0.3, -0.2, 0.1]) + start[None]
    cloth.step(steps)
    np.testing.assert_allclose(cloth.attached_points_m(), steps[-1], atol=1e-12)
    free = np.setdiff1d(np.arange(cloth.n_vertices), cloth.held_vertices)
    assert np.linalg.norm(cloth.x_m[free].mean(axis=0) - start.mean(axis=0)) > 0.05  # the rest follows


def _swing_decay_per_s(dt_s: float) -> float:
    """Energy decay rate (1/s) of a sheet swinging from its jaws, measured from 0.3 s to 1.3 s."""
    cloth = _hanging(ClothConfig(dt_s=dt_s))
    pivot = cloth.attached_points_m().mean(axis=0)
    a = math.radians(40.0)
    rot = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    cloth.set_state((cloth.x_m - pivot) @ rot.T + pivot)
    e_floor = None
    energies = []
    for _ in range(13):
        cloth.hold(round(0.1 / dt_s))
        energies.append(cloth.kinetic_energy_j() + cloth.potential_energy_j())
    # The floor: the same sheet hanging at rest long after.
    cloth.hold(round(6.0 / dt_s))
    e_floor = cloth.kinetic_energy_j() + cloth.potential_energy_j()
    e = np.array(energies) - e_floor
    return float(np.log(e[2] / e[12]) / 1.0)


def test_energy_decays_at_the_same_rate_per_second_when_the_step_is_halved():
    rate_1ms = _swing_decay_per_s(0.001)
    rate_half = _swing_decay_per_s(0.0005)
    assert rate_1ms > 0.05  # it does decay (air drag and constraint damping)
    assert rate_half == pytest.approx(rate_1ms, rel=0.15)


@pytest.mark.slow
def test_horizontal_sheet_falls_at_its_drag_terminal_speed():
    """A sheet falling face-on reaches v = sqrt(2 sigma g / (rho Cd))."""
    rest, tris = _sheet()
    cfg = ClothConfig()
    cloth = Cloth(rest, tris, TOWEL, cfg)
    cloth.set_state(rest + np.array([0.0, 0.0, 20.0]))
    cloth.hold(round(2.5 / cfg.dt_s))
    sigma = TOWEL.mass_per_area_kg_m2
    expected = math.sqrt(2 * sigma * cfg.gravity_m_s2 / (cfg.air_density_kg_m3 * cfg.drag_normal_cd))
    assert -cloth.v_m_s[:, 2].mean() == pytest.approx(expected, rel=0.08)


def test_sliding_sheet_stops_within_coulomb_distance():
    """A sheet sliding flat on the table at 1 m/s stops after about v^2 / (2 mu g)."""
    rest, tris = _sheet()
    cfg = ClothConfig()
    cloth = Cloth(rest, tris, TOWEL, cfg)
    slide = np.tile([1.0, 0.0, 0.0], (len(rest), 1))
    cloth.set_state(rest + np.array([0.0, 0.0, cfg.contact_offset_m]), slide)
    x0 = cloth.x_m[:, 0].mean()
    cloth.hold(round(1.0 / cfg.dt_s))
    travelled = cloth.x_m[:, 0].mean() - x0
    assert np.abs(cloth.v_m_s).max() < 1e-3
    assert travelled == pytest.approx(1.0 / (2 * cfg.friction_mu * cfg.gravity_m_s2), rel=0.1)


def test_contact_keeps_two_stacked_sheets_apart():
    rest, tris = _sheet(0.2, 0.2, 0.04)
    two = np.concatenate([rest, rest])
    both = np.concatenate([tris, tris + len(rest)])
    layer = np.repeat([0, 1], len(rest))
    cfg = ClothConfig()
    assert cfg.contact == "layers"
    cloth = Cloth(two, both, TOWEL, cfg, layer=layer, triangle_layer=np.repeat([0, 1], len(tris)))
    x = two.copy()
    x[:, 2] = cfg.contact_offset_m
    x[len(rest):, 2] += 0.03  # the upper sheet starts 3 cm above the lower one
    cloth.set_state(x)
    cloth.hold(600)
    thickness = 2 * cfg.contact_offset_m
    gap = cloth.x_m[len(rest):, 2] - cloth.x_m[: len(rest), 2]
    inner = (np.abs(rest[:, 0]) < np.abs(rest[:, 0]).max() - 1e-9) & (rest[:, 1] > 0) & (
        rest[:, 1] < rest[:, 1].max())  # a rim vertex may slide off the sheet below
    assert gap[inner].min() >= 0.9 * thickness
    off = Cloth(two, both, TOWEL, ClothConfig(contact="off"), layer=layer)
    off.set_state(x)
    off.hold(600)
    assert np.mean(off.x_m[len(rest):, 2] - off.x_m[: len(rest), 2]) < 0.2 * thickness


def test_sweeps_keep_up_with_the_stretch_wave_on_finer_meshes():
    wave = math.sqrt(TOWEL.stretch_rigidity_n_m / TOWEL.mass_per_area_kg_m2)
    for spacing in (0.04, 0.02, 0.01):
        rest, tris = _sheet(0.2, 0.2, spacing)
        cloth = Cloth(rest, tris, TOWEL)
        sweep_speed = cloth.sweeps_per_step * float(np.mean(cloth.topology.edge_rest_m)) / cloth.config.dt_s
        assert sweep_speed >= cloth.config.wave_margin * wave
    assert Cloth(*_sheet(0.2, 0.2, 0.04), TOWEL).sweeps_per_step == 1


@pytest.mark.parametrize("category", ["towel", "tshirt", "longsleeve", "dress", "sweatpants", "jeans"])
def test_a_cantilever_on_each_garment_mesh_droops_to_its_bending_length(category):
    """Peirce's cantilever (ASTM D1388): a strip clamped flat with an overhang of twice its bending
    length c = (B / w)^(1/3) droops until the chord to its tip is 41.5 deg below the horizontal, so
    c = l (cos(theta / 2) / (8 tan theta))^(1/3) measures the bending a mesh really has.  On each
    category's own mesh spacing the twin's cloth has its B's c within 10 % (a fabric of c = 7.5 cm, so
    that the 15 cm overhang spans several rows; the discrete bending scales with B / w alone).  (Finer
    meshes are softer: at 2.5 cm the same strip gives 0.83 c, at 2.33 cm, the towel's 1.5x mesh, 0.72 c.)"""
    from robot.sim.garments import _CATS

    spacing, overhang, c_m = _CATS[category].spacing_m, 0.15, 0.075
    rest, tris = _sheet(0.2, overhang + 1.1 * spacing, spacing)
    rest = rest - [0.0, 1.1 * spacing, 0.0]  # the clamped rows (at least two, which fix the slope) at v <= 0
    w = 0.139 * 9.81
    cloth = Cloth.held_at_vertices(rest, tris, ClothMaterial(0.139, 60.0, w * c_m**3),
                                   np.flatnonzero(rest[:, 1] <= 1e-9), ClothConfig(contact="off"))
    x = rest.copy()
    x[:, 2] += 0.5
    cloth.set_state(x)
    cloth.hold(round(4.0 / cloth.config.dt_s))
    x = cloth.x_m
    tip = (rest[:, 1] >= rest[:, 1].max() - 1e-9) & (np.abs(rest[:, 0]) < 0.06)  # away from the free sides
    edge = rest[:, 1] == rest[rest[:, 1] <= 1e-9, 1].max()  # the last clamped row
    theta = math.atan2(x[edge, 2].mean() - x[tip, 2].mean(), x[tip, 1].mean() - x[edge, 1].mean())
    length = float(rest[tip, 1].mean() - rest[edge, 1].mean())
    c_sim = length * (math.cos(theta / 2) / (8 * math.tan(theta))) ** (1 / 3)
    assert c_sim == pytest.approx(c_m, rel=0.10), (length, math.degrees(theta))
