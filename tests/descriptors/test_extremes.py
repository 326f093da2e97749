"""Numerical extremes: a defined result or a clear warning/error, never NaN."""

import numpy as np
import pytest

from ddenrich.descriptors import (
    DegenerateWindowWarning,
    UnderResolvedWindowWarning,
    deformation_descriptor,
    deformation_distance,
    mesh_quadrature,
    site_descriptor,
    stamping_frame,
)
from ddenrich.descriptors.synthetic import box_tet_mesh


@pytest.fixture(scope="module")
def block():
    nodes, tets = box_tet_mesh([0, 0, 0], [1, 1, 0.5], (8, 8, 4), jitter=0.2, rng=np.random.default_rng(11))
    points, volumes, _ = mesh_quadrature(nodes, tets)
    return points, volumes


def test_order_6_site_descriptor_in_float64_matches_brute_force(block, ref):
    points, volumes = block
    p = np.array([[0.5, 0.5, 0.5], [0.0, 0.0, 0.0]])
    d = site_descriptor(points, volumes, p, 0.2, order=6, cutoff=np.inf)
    assert d.vector.shape == (2, sum(3**n for n in range(7)))
    for k in range(2):
        expected = ref.brute_site(points, volumes, p[k], 0.2, 6, cutoff=np.inf)
        np.testing.assert_allclose(d.vector[k], expected, rtol=1e-10, atol=1e-14)


def test_order_6_deformation_descriptor_is_finite_and_matches_brute_force(block, ref):
    points, volumes = block
    u = 0.01 * np.sin(4 * points)
    p = np.array([0.5, 0.5, 0.5])
    d = deformation_descriptor(points, volumes, u, p, 0.2, order=6)
    vec, *_ = ref.brute_deformation(points, volumes, u, p, 0.2, 6)
    np.testing.assert_allclose(d.vector, vec, rtol=1e-9, atol=1e-14)


def test_points_far_away_with_no_cutoff_give_zero_not_nan(block):
    # |r| up to 1e7: omega underflows to 0 and He_6(r) would be ~1e42; no inf * 0.
    points, volumes = block
    far = np.vstack([points, [[1e6, 0, 0], [0, -1e6, 3e5]]])
    vol = np.append(volumes, [1.0, 1.0])
    near = site_descriptor(points, volumes, [0.5, 0.5, 0.5], 0.2, order=6, cutoff=np.inf)
    with_far = site_descriptor(far, vol, [0.5, 0.5, 0.5], 0.2, order=6, cutoff=np.inf)
    np.testing.assert_array_equal(with_far.vector, near.vector)
    alone = site_descriptor(far, vol, [1e7, 1e7, 1e7], 0.2, order=6, cutoff=np.inf)
    assert np.all(alone.vector == 0.0)


def test_contact_point_far_from_the_object(block):
    points, volumes = block
    u = 0.01 * np.ones_like(points)
    site = site_descriptor(points, volumes, [50.0, 0, 0], 0.1)
    assert np.all(site.vector == 0.0)
    with pytest.warns(DegenerateWindowWarning, match="0 of 3 directions"):
        mu = deformation_descriptor(points, volumes, u, [50.0, 0, 0], 0.1)
    assert np.all(mu.vector == 0.0) and mu.degenerate
    B, rule = stamping_frame([1.0, 0, 0], site, mu, return_rule=True)
    assert rule == "reference" and np.all(np.isfinite(B))


def test_zero_density_everywhere_is_defined(block):
    points, volumes = block
    d = site_descriptor(points, volumes, [0.5, 0.5, 0.5], 0.2, density=np.zeros(len(points)))
    assert np.all(d.vector == 0.0)
    paper = site_descriptor(points, volumes, [0.5, 0.5, 0.5], 0.2, density=0.0, normalization="paper")
    assert np.all(paper.vector == 0.0)
    assert stamping_frame([0, 0, 1.0], d, return_rule=True)[1] == "reference"


def test_window_below_the_point_spacing_warns_for_both_descriptors(block):
    points, volumes = block  # spacing ~ 0.125
    with pytest.warns(UnderResolvedWindowWarning):
        site_descriptor(points, volumes, points[:3], 0.04)
    with pytest.warns(UnderResolvedWindowWarning):
        deformation_descriptor(points, volumes, np.zeros_like(points), points[100], 0.04)


def test_object_far_from_the_origin_gives_the_same_descriptors(block):
    points, volumes = block
    u = 0.02 * np.cos(3 * points)
    shift = np.array([1e6, -2e6, 5e5])
    p = np.array([0.5, 0.5, 0.5])
    a = site_descriptor(points, volumes, p, 0.2)
    b = site_descriptor(points + shift, volumes, p + shift, 0.2)
    np.testing.assert_allclose(b.vector, a.vector, atol=1e-8)
    ma = deformation_descriptor(points, volumes, u, p, 0.2)
    mb = deformation_descriptor(points + shift, volumes, u, p + shift, 0.2)
    np.testing.assert_allclose(mb.vector, ma.vector, atol=1e-8)


def test_large_translation_and_amplitude_stay_finite(block):
    points, volumes = block
    u = 1e6 + 1e3 * np.sin(points)  # absurd, but must not produce NaN
    d = deformation_descriptor(points, volumes, u, [0.5, 0.5, 0.5], 0.2)
    assert np.all(np.isfinite(d.vector)) and np.isfinite(d.det_F)
    assert np.isfinite(deformation_distance(d, d))


def test_empty_batches_are_empty_results(block):
    points, volumes = block
    none = np.zeros((0, 3))
    site = site_descriptor(points, volumes, none, 0.2)
    mu = deformation_descriptor(points, volumes, np.zeros_like(points), none, 0.2)
    B, rules = stamping_frame(none, site, mu, return_rule=True)
    assert site.vector.shape == (0, 40) and mu.vector.shape == (0, 36) and len(site) == 0
    assert B.shape == (0, 3, 3) and rules.shape == (0,)
    assert site.in_frame(B).vector.shape == (0, 40)
    assert deformation_distance(mu, mu).shape == (0,)
