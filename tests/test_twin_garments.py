"""The twin's garment library: 36 garments, the paper's roles and grasp points, sewn two-layer meshes."""

from __future__ import annotations

import numpy as np
import pytest

from robot.sim.garments import (
    CATEGORIES,
    DEFAULT_GRASP,
    TSHIRT_GRASP_STUDY,
    garment_library,
    get_garment,
)


def _polygon_area(outline) -> float:
    uv = np.asarray(outline)
    return 0.5 * abs(float(np.dot(uv[:, 0], np.roll(uv[:, 1], -1)) - np.dot(uv[:, 1], np.roll(uv[:, 0], -1))))


def test_library_has_36_garments_5_train_1_test_per_category():
    lib = garment_library()
    assert len(lib) == 36
    assert len({g.name for g in lib}) == 36
    assert CATEGORIES == ("towel", "tshirt", "longsleeve", "dress", "sweatpants", "jeans")
    for cat in CATEGORIES:
        members = [g for g in lib if g.category == cat]
        train = sorted(g.name for g in members if g.role == "train")
        assert train == [f"{cat}-train-{k}" for k in range(1, 6)]
        assert [g.name for g in members if g.role == "test"] == [f"{cat}-test"]


def test_library_is_deterministic_and_varies_within_a_category():
    again = [get_garment(g.name) for g in garment_library()]
    assert [g.material for g in again] == [g.material for g in garment_library()]
    for cat in CATEGORIES:
        members = [g for g in garment_library() if g.category == cat]
        sizes = np.array([g.size_m for g in members])
        masses = np.array([g.material.mass_per_area_kg_m2 for g in members])
        bends = np.array([g.material.bend_rigidity_n_m for g in members])
        assert np.ptp(sizes[:, 1]) / sizes[:, 1].mean() > 0.03
        assert np.ptp(masses) / masses.mean() > 0.05
        assert bends.max() / bends.min() > 1.1


def test_unknown_name_is_explained():
    with pytest.raises(KeyError, match="towel-test"):
        get_garment("towel-7")


def test_fabrics_are_plausible():
    for g in garment_library():
        m = g.material
        assert 0.08 <= m.mass_per_area_kg_m2 <= 0.5, g.name
        # bending length c = (B / w)^(1/3) of the cantilever test: 1.5 cm (limp knits) to 6 cm (denim)
        c_m = (m.bend_rigidity_n_m / (m.mass_per_area_kg_m2 * 9.81)) ** (1 / 3)
        assert 0.015 <= c_m <= 0.06, (g.name, c_m)
    heavy = np.mean([g.material.bend_rigidity_n_m for g in garment_library() if g.category == "jeans"])
    light = np.mean([g.material.bend_rigidity_n_m for g in garment_library() if g.category == "tshirt"])
    assert heavy > 5 * light  # denim is far stiffer than jersey


@pytest.mark.parametrize("name", [f"{c}-test" for c in CATEGORIES])
def test_meshes_are_sewn_and_have_the_paper_grasp(name):
    g = get_garment(name)
    mesh = g.mesh()
    assert g.default_grasp == DEFAULT_GRASP[g.category]
    jaw = mesh.grasps[g.default_grasp]
    assert len(jaw.idx) == 6 and len(jaw.vertices) >= 3
    np.testing.assert_allclose(jaw.weights.sum(axis=1), 1.0)
    # The held points are where the pads are: reconstructed from their triangles, on the pattern.
    np.testing.assert_allclose(np.einsum("ak,akd->ad", jaw.weights, mesh.rest_m[jaw.idx, :2]), jaw.uv_m,
                               atol=0.6 * g.spacing_m)
    # The flat area is the outline's, to the lattice's resolution.
    assert mesh.flat_area_m2 == pytest.approx(_polygon_area(g.outline_m), rel=0.12)
    n_layer = int(np.sum(mesh.layer == 0))
    if g.category == "towel":
        assert not g.two_layers and mesh.n_vertices == n_layer
        return
    # Two layers joined at the seams: fewer vertices than two loose copies, more than one.
    n_back = mesh.n_vertices - n_layer
    assert 0.6 * n_layer < n_back < n_layer
    # Each layer's triangles use shared (seam) vertices and their own; the back layer is not isolated.
    back_tris = mesh.triangles[len(mesh.triangles) // 2:]
    assert np.any(mesh.layer[back_tris] == 0) and np.any(mesh.layer[back_tris] == 1)
    # The collar / waistband grasp takes the back layer only.
    assert np.all(jaw.layer == 1)
    assert np.all(mesh.layer[jaw.vertices] == 1) or g.category == "towel"


def test_tshirt_has_the_eight_grasp_points_of_the_study():
    mesh = get_garment("tshirt-test").mesh()
    assert set(TSHIRT_GRASP_STUDY) <= set(mesh.grasps)
    one = mesh.grasps["bottom_centre_1layer"]
    two = mesh.grasps["bottom_centre_2layer"]
    assert set(one.vertices) < set(two.vertices)
    assert set(two.layer) == {0, 1} and set(one.layer) == {1}
    assert set(mesh.layer[one.vertices]) == {1}
    # Bottom grasps hold the cloth above them (into the garment), the collar the cloth below it.
    assert one.into_uv[1] > 0.9 and mesh.grasps["back_collar"].into_uv[1] < -0.9
    # Distinct places on the garment.
    centres = {k: mesh.grasps[k].uv_m.mean(axis=0) for k in TSHIRT_GRASP_STUDY}
    names = [k for k in TSHIRT_GRASP_STUDY if k != "bottom_centre_2layer"]
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert np.linalg.norm(centres[a] - centres[b]) > 0.04, (a, b)


def test_refine_scales_the_mesh():
    g = get_garment("towel-test")
    coarse, fine = g.mesh(), g.mesh(1.5)
    assert fine.n_vertices / coarse.n_vertices == pytest.approx(1.5**2, rel=0.2)
    assert fine.flat_area_m2 == pytest.approx(coarse.flat_area_m2, rel=0.06)
    with pytest.raises(ValueError, match="refine"):
        g.mesh(0.0)
