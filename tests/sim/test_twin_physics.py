"""Physics sanity of the digital twin's plate, gauges and electronics, and the dataset format."""

from __future__ import annotations

import numpy as np
import pytest
from shapesense.models.dataset import Dataset, DatasetError
from shapesense.sim import dataset_gen
from shapesense.sim.physics import plate
from shapesense.sim.physics.sensor_array import ArrayParams, Electronics, builtin_array, gauge_layout, gauge_strains

NEIGHBOUR_STRETCH = 0.01  # a doubly curved level-5 shape keeps neighbour distances within this of h (sim/README.md)

REFERENCE = ArrayParams()  # the ideal layout, no variations


def bend(kappa: float, phi: float = 0.0) -> plate.Deformation:
    return plate.Deformation("bend_long", 1, (("bend", kappa, (phi,)),))


def test_numbering_puts_point_11_next_to_the_centre():
    st = plate.feature_points_flat()
    assert st.shape == (20, 2)
    assert np.allclose(st[10], [0.0, 6.0])  # point 11: centre column, 6 mm off centre
    assert np.allclose(st[:4, 0], -24.0) and np.allclose(st[:4, 1], [-18, -6, 6, 18])  # column 1 first
    assert np.allclose(plate.feature_points(plate.FLAT)[10], 0.0)


def test_flat_patch_gives_zero_strain():
    assert np.allclose(gauge_strains(plate.FLAT, REFERENCE), 0.0)


def test_bending_along_one_axis_flips_sign_across_it():
    up, down = gauge_strains(bend(1 / 60), REFERENCE), gauge_strains(bend(-1 / 60), REFERENCE)
    assert np.all(up[[0, 3]] > 0) and np.allclose(up, -down)
    # Radial gauges at 0° and 180° lie along the bend: ε = (t/2)κ exactly for a pure bend.
    assert up[0] == pytest.approx(0.3 / 60, rel=1e-6)


def test_strain_is_linear_in_curvature_for_small_bends():
    base = gauge_strains(bend(1e-4, 0.3), REFERENCE)
    for k in (2, 5, 10):
        assert np.allclose(gauge_strains(bend(k * 1e-4, 0.3), REFERENCE), k * base, rtol=1e-9, atol=1e-15)


def twist(kappa: float) -> plate.Deformation:
    return plate.Deformation("twist", 1, (("twist", kappa, ()),))


def test_twist_bends_only_the_sixty_degree_gauges():
    # the bending part is odd in the twist's sign; the membrane part (even) is tested below
    up, down = gauge_strains(twist(1e-3), REFERENCE), gauge_strains(twist(-1e-3), REFERENCE)
    bending = (up - down) / 2
    assert abs(bending[0]) < 1e-12 and abs(bending[3]) < 1e-12
    assert bending[1] == pytest.approx(-bending[2]) and abs(bending[1]) > 1e-5


def test_a_single_bend_or_fold_is_developable_and_does_not_stretch():
    rng = np.random.default_rng(2)
    s, t = rng.uniform(-30, 30, 200), rng.uniform(-25, 25, 200)
    angle = rng.uniform(0, np.pi, 200)
    fold = plate.Deformation("fold", 5, (("lift", 1 / 40, (2.2, -5.0, 4.0)),))
    for deformation in (bend(1 / 45, 0.7), bend(-1 / 50, 2.0), fold):
        assert np.abs(plate.membrane_strain(deformation, s, t, angle)).max() < 1e-6
        # exactly isometric: a short material segment in any direction keeps its length
        d = 0.01 * np.stack([np.cos(angle), np.sin(angle)], 1)
        st = np.stack([s, t], 1)
        moved = plate.surface_points(deformation, st + d) - plate.surface_points(deformation, st)
        length = np.linalg.norm(moved, axis=1)
        assert np.allclose(length, 0.01, rtol=1e-3)


def test_twist_stretches_the_mid_surface_and_the_gauges_read_it():
    kappa = 2e-3
    s, t = np.array([7.0, -7.0, 14.0, 10.0]), np.array([12.1, 12.1, 0.0, -10.0])
    angle = np.array([np.pi / 3, 2 * np.pi / 3, 0.0, 0.4])
    expected = -(kappa**2) * s * t * np.cos(angle) * np.sin(angle)  # second order: ε = −κ² s t cosθ sinθ
    assert np.allclose(plate.membrane_strain(twist(kappa), s, t, angle), expected, rtol=0.02, atol=1e-9)
    up, down = gauge_strains(twist(1 / 75), REFERENCE), gauge_strains(twist(-1 / 75), REFERENCE)
    stretch = (up + down) / 2  # the even part: what the mid-surface stretch adds to each gauge
    assert np.all(stretch[[1, 2, 4, 5]] < -5e-4) and np.abs(stretch[[0, 3]]).max() < 1e-5
    combined = plate.Deformation("combined", 5, (("bend", 0.6 / 45, (0.0,)), ("bend", 0.6 / 45, (np.pi / 2,))))
    assert np.abs(plate.membrane_strain(combined, s, t, angle)).max() > 1e-4  # two bends at 90°: doubly curved


@pytest.mark.parametrize("family", plate.FAMILIES)
def test_inextensibility_keeps_neighbour_distances_within_one_percent(family):
    rng = np.random.default_rng(5)
    for _ in range(20):
        points = plate.feature_points(plate.random_deformation(rng, family, level=5))
        grid = points.reshape(plate.GRID_COLUMNS, plate.GRID_ROWS, 3)
        along_s = np.linalg.norm(np.diff(grid, axis=0), axis=-1)
        along_t = np.linalg.norm(np.diff(grid, axis=1), axis=-1)
        assert np.allclose(along_s, plate.GRID_SPACING_MM, rtol=NEIGHBOUR_STRETCH)
        assert np.allclose(along_t, plate.GRID_SPACING_MM, rtol=NEIGHBOUR_STRETCH)


def test_bending_moves_points_in_plane_too():
    points = plate.feature_points(bend(1 / 50))
    flat = plate.feature_points(plate.FLAT)
    assert abs(points[0, 0]) < abs(flat[0, 0]) - 0.1  # the ends pull in
    assert points[0, 2] > 5.0


def test_gauge_layout_is_sixty_degrees_around_the_centre():
    centres, axis = gauge_layout(REFERENCE)
    assert np.allclose(np.linalg.norm(centres, axis=1), 14.0)
    assert np.allclose(np.diff(np.rad2deg(axis)), 60.0)


def test_electronics_counts_scale_and_saturate():
    electronics = Electronics(ArrayParams(noise_counts=0.0, drift_counts_per_s=0.0), np.random.default_rng(0))
    counts = electronics.counts(np.array([[1e-3, -1e-3, 0, 0.02, -0.02, 0]]))[0]
    assert counts[0] == pytest.approx(1e-3 * 2 / 4 / (0.5 / 128) * 2**23, abs=1)
    assert counts[1] == -counts[0] and counts[2] == 0
    assert counts[3] == 2**23 - 1 and counts[4] == -(2**23)


def test_arrays_differ_and_round_trip_through_json(tmp_path):
    a, c = builtin_array("a"), builtin_array("c")
    assert a.gain != c.gain and a.position_error_mm != c.position_error_mm
    path = tmp_path / "c.json"
    path.write_text(c.to_json())
    assert ArrayParams.load(path) == c
    with pytest.raises(ValueError):
        builtin_array("z")


def test_datasets_are_reproducible_from_the_seed_and_round_trip(tmp_path):
    params = builtin_array("b")
    one, two = dataset_gen.generate(params, 200, seed=3), dataset_gen.generate(params, 200, seed=3)
    assert np.array_equal(one.strain_counts, two.strain_counts) and np.array_equal(one.points_mm, two.points_mm)
    assert not np.array_equal(one.strain_counts, dataset_gen.generate(params, 200, seed=4).strain_counts)
    path = tmp_path / "b.npz"
    one.save(path)
    back = Dataset.load(path)
    assert back.content_hash() == one.content_hash() and back.array_id == "b"
    assert np.allclose(back.points_mm[:, 10], 0.0)
    assert set(np.unique(back.family)) <= set(range(-1, len(plate.FAMILIES)))


def test_a_corrupt_dataset_file_gives_a_clear_error(tmp_path):
    path = tmp_path / "broken.npz"
    path.write_bytes(b"not a zip file")
    with pytest.raises(DatasetError, match="cannot read dataset"):
        Dataset.load(path)


def test_sim_dataset_command_writes_a_custom_array(tmp_path, capsys):
    from shapesense.main import main

    params = tmp_path / "mine.json"
    assert main(["sim", "array", "d", "--out", str(params)]) == 0
    out = tmp_path / "mine.npz"
    assert main(["sim", "dataset", "--array-params", str(params), "--samples", "50", "--out", str(out)]) == 0
    assert len(Dataset.load(out)) == 50 and Dataset.load(out).array_id == "d"
    assert main(["sim", "dataset", "--array", "nope", "--out", str(out)]) == 2


def test_a_cached_blend_is_the_same_physics_as_its_scaled_terms():
    rng = np.random.default_rng(8)
    params = builtin_array("c")
    first, second = plate.FieldCache(plate.random_deformation(rng, "twist", 4)), None
    for family in ("combined", "fold", "multi_corner"):
        second = plate.FieldCache(plate.random_deformation(rng, family, 5))
        for weight in (0.0, 0.3, 0.9):
            blend = plate.Blend.of(first, second, weight)
            plain = plate.Deformation(blend.family, blend.level, blend.terms)
            for _ in range(2):  # the second evaluation comes from the cache
                assert np.allclose(gauge_strains(blend, params), gauge_strains(plain, params), rtol=1e-12, atol=1e-15)
                assert np.allclose(plate.feature_points(blend), plate.feature_points(plain), rtol=1e-12, atol=1e-12)
        first = second
    assert second._fields  # the gauge and feature-point quadratures were remembered


@pytest.mark.parametrize("family", ["twist", "corner", "multi_corner", "fold"])
def test_the_renderers_grid_integration_matches_the_points_quadrature(family):
    s_axis, t_axis = np.arange(-72, 73) * 0.5, np.arange(-60, 61) * 0.5  # the renderer's mesh: 0.5 mm, through 0
    rng = np.random.default_rng(8)
    for _ in range(3):
        deformation = plate.random_deformation(rng, family, level=5)
        grid = plate.surface_grid(deformation, s_axis, t_axis)  # (Nt, Ns, 3)
        pick = rng.integers(0, [len(t_axis), len(s_axis)], (200, 2))
        st = np.stack([s_axis[pick[:, 1]], t_axis[pick[:, 0]]], axis=1)
        exact = plate.surface_points(deformation, st)  # 64-point quadrature along each grid line
        assert np.abs(grid[pick[:, 0], pick[:, 1]] - exact).max() < 1e-3  # mm; labels are good to ~0.02 mm
        assert np.abs(grid[..., :2] - np.stack(np.meshgrid(s_axis, t_axis), -1)).max() > 0.01  # it does pull in
