"""Site descriptor (docs/METHOD.md §3) against brute force, closed forms and convergence."""

import numpy as np
import pytest

from ddenrich.descriptors import (
    SiteDescriptor,
    UnderResolvedWindowWarning,
    mesh_quadrature,
    site_descriptor,
)
from ddenrich.descriptors.synthetic import box_tet_mesh


@pytest.fixture(scope="module")
def jittered_box():
    nodes, tets = box_tet_mesh([0, 0, 0], [1, 1, 0.6], (10, 10, 6), jitter=0.2, rng=np.random.default_rng(7))
    return mesh_quadrature(nodes, tets)


@pytest.fixture(scope="module")
def cube40():
    """[-1, 1]^3 with 40 cells per edge (spacing 0.05), vertex rule."""
    nodes, tets = box_tet_mesh([-1] * 3, [1] * 3, 40)
    return mesh_quadrature(nodes, tets)


def test_batch_matches_direct_summation(jittered_box, ref, rng):
    points, volumes, _ = jittered_box
    density = rng.uniform(0.5, 2.0, len(points))
    p = np.vstack([rng.uniform([0, 0, 0], [1, 1, 0.6], (5, 3)), [[0.5, 0.5, 0.6], [1, 1, 0.6], [40.0, 0, 0]]])
    for cutoff in (2.5, 5.0, np.inf):
        got = site_descriptor(points, volumes, p, 0.15, order=4, density=density, cutoff=cutoff)
        assert got.vector.shape == (len(p), 1 + 3 + 9 + 27 + 81)
        for k in range(len(p)):
            expected = ref.brute_site(points, volumes, p[k], 0.15, 4, density, cutoff)
            np.testing.assert_allclose(got.vector[k], expected, rtol=1e-11, atol=1e-14)


def test_single_point_equals_the_batch_entry(jittered_box, rng):
    points, volumes, _ = jittered_box
    p = rng.uniform([0, 0, 0], [1, 1, 0.6], (4, 3))
    batch = site_descriptor(points, volumes, p, 0.2)
    for k in range(4):
        one = site_descriptor(points, volumes, p[k], 0.2)
        assert one.batch_shape == ()
        assert [m.shape for m in one.moments] == [(), (3,), (3, 3), (3, 3, 3)]
        np.testing.assert_allclose(one.vector, batch.vector[k], rtol=1e-13, atol=1e-16)
        np.testing.assert_allclose(batch[k].vector, one.vector, rtol=1e-13, atol=1e-16)


def test_share_of_window_on_a_face_an_edge_and_a_corner(cube40, ref):
    # rho_0 = share of the Gaussian window inside the cube: 1/2, 1/4, 1/8 (h = 0.2, the
    # box extends 10 h from the contact points, so the closed form equals these to 1e-6).
    points, volumes, _ = cube40
    p = np.array([[0, 0, 1.0], [0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    d = site_descriptor(points, volumes, p, 0.2, cutoff=np.inf)
    np.testing.assert_allclose(d.moments[0], [1 / 2, 1 / 4, 1 / 8], atol=5e-3)
    for k in range(3):
        exact = ref.box_site_exact([-1] * 3, [1] * 3, p[k], 0.2, 3)
        np.testing.assert_allclose(d.vector[k], exact, atol=5e-3)
    # the first moment points into the material: int_{z<0} phi(z) z dz = -phi(0) on a face
    assert d.moments[1][0] == pytest.approx([0, 0, -1 / np.sqrt(2 * np.pi)], abs=5e-3)


@pytest.mark.parametrize("rule", ["vertex", "midpoint"])
def test_moments_converge_at_second_order_as_the_mesh_refines(rule, ref):
    """Observed rate of ||rho - rho_exact|| on [0, 1]^3, h = 0.25, p at a face, an edge,
    a corner and a generic point, Kuhn meshes with 4, 8, 16, 32 cells per edge (midpoint
    rule: 4, 8, 16): 2.00 +- 0.1 for both rules (measured per refinement: vertex
    2.02-2.03 / 2.00-2.01 / 2.00, midpoint 2.07-2.10 / 2.02). Printed with -s."""
    p = np.array([[0.5, 0.5, 1.0], [0.5, 1.0, 1.0], [1.0, 1.0, 1.0], [0.37, 0.61, 0.93]])
    exact = np.array([ref.box_site_exact([0] * 3, [1] * 3, q, 0.25, 3) for q in p])
    errors = []
    divisions = (4, 8, 16, 32) if rule == "vertex" else (4, 8, 16)  # midpoint: 6 points per cell
    for n in divisions:
        nodes, tets = box_tet_mesh([0] * 3, [1] * 3, n)
        points, volumes, _ = mesh_quadrature(nodes, tets, rule=rule)
        d = site_descriptor(points, volumes, p, 0.25, cutoff=np.inf)
        errors.append(np.linalg.norm(d.vector - exact, axis=1))
    errors = np.array(errors)
    rates = np.log2(errors[:-1] / errors[1:])
    print(f"\n{rule} rule, observed convergence rates (rows: refinements; cols: face, edge, corner, "
          f"generic):\n{rates}")
    assert np.all(rates > 1.8) and np.all(rates < 2.3)
    assert np.all(errors[-1] < 2e-3)
    assert np.all(np.diff(errors, axis=0) < 0)


def test_paper_normalization_is_eq8_with_analytic_window_derivatives(jittered_box):
    # eq. (8): rho_n = eta_n sum rho_m grad^n omega_m, eta_n = (-1)^n / (sqrt(n!) sum omega_m),
    # with equal weights. grad omega = -r omega, grad grad omega = (r r^T - I) omega.
    points, _, _ = jittered_box
    volumes = np.full(len(points), 1e-3)  # equal weights (the paper's uniform mesh)
    p = np.array([0.5, 0.4, 0.6])
    h = 0.2
    d = site_descriptor(points, volumes, p, h, order=2, normalization="paper", cutoff=np.inf)
    r = (points - p) / h
    w = np.exp(-0.5 * np.sum(r * r, axis=1))
    grad = -r * w[:, None]
    hess = (r[:, :, None] * r[:, None, :] - np.eye(3)) * w[:, None, None]
    assert d.moments[0] == pytest.approx(1.0, rel=1e-14)
    np.testing.assert_allclose(d.moments[1], -grad.sum(0) / w.sum(), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(d.moments[2], hess.sum(0) / (np.sqrt(2) * w.sum()), rtol=1e-12, atol=1e-15)
    assert d.normalization == "paper"


def test_paper_normalization_is_the_quadrature_moments_over_the_window_volume(jittered_box):
    points, volumes, _ = jittered_box
    p = np.array([[0.5, 0.4, 0.6], [0.0, 0.2, 0.3]])
    quad = site_descriptor(points, volumes, p, 0.2)
    paper = site_descriptor(points, volumes, p, 0.2, normalization="paper")
    np.testing.assert_allclose(paper.vector, quad.vector / quad.moments[0][:, None], rtol=1e-13)


def test_far_away_contact_points_give_exactly_zero_without_nan(jittered_box):
    points, volumes, _ = jittered_box
    p = np.array([[1e3, 0, 0], [-1e12, 5, 5]])
    for normalization in ("quadrature", "paper"):
        for cutoff in (5.0, np.inf):
            d = site_descriptor(points, volumes, p, 0.1, normalization=normalization, cutoff=cutoff)
            assert np.all(d.vector == 0.0)


def test_window_below_the_point_spacing_warns(jittered_box):
    points, volumes, _ = jittered_box  # spacing 0.1
    with pytest.warns(UnderResolvedWindowWarning, match="smaller than the local point spacing"):
        site_descriptor(points, volumes, [0.5, 0.5, 0.6], 0.03)


def test_well_resolved_window_does_not_warn(jittered_box, recwarn):
    points, volumes, _ = jittered_box
    site_descriptor(points, volumes, [0.5, 0.5, 0.6], 0.2)
    assert not [w for w in recwarn if issubclass(w.category, UnderResolvedWindowWarning)]


def test_descriptor_vector_round_trip_and_frames(jittered_box, ref, rng):
    points, volumes, _ = jittered_box
    d = site_descriptor(points, volumes, rng.uniform(0, 0.6, (3, 3)), 0.2, order=3)
    assert d.order == 3 and len(d) == 3 and d.vector.shape == (3, 40)
    back = SiteDescriptor.from_vector(d.vector, 3, d.h)
    np.testing.assert_array_equal(back.vector, d.vector)
    B = np.stack([ref.random_rotation(rng) for _ in range(3)])
    local = d.in_frame(B)
    np.testing.assert_array_equal(local.frame, B)
    for k in range(3):
        for n in range(4):
            np.testing.assert_allclose(local.moments[n][k], ref.rotate_brute(d.moments[n][k], B[k].T),
                                       atol=1e-14)
    again = local.in_frame(np.eye(3))
    np.testing.assert_allclose(again.vector, d.vector, atol=1e-14)
    # rho_0 and the norm of each moment are frame invariant
    np.testing.assert_allclose(np.linalg.norm(local.vector, axis=1), np.linalg.norm(d.vector, axis=1))


def test_single_descriptor_has_no_len():
    d = SiteDescriptor((np.array(0.5), np.zeros(3)))
    with pytest.raises(TypeError, match="no len"):
        len(d)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"points": np.zeros((5, 2))}, ValueError, "points: expected an array of shape"),
        ({"points": np.full((5, 3), np.nan)}, ValueError, "points: expected finite values"),
        ({"volumes": -np.ones(5)}, ValueError, "volumes: expected values >= 0"),
        ({"volumes": np.ones(4)}, ValueError, r"volumes: expected an array of shape \(5,\)"),
        ({"p": np.zeros((2, 2))}, ValueError, "p: expected an array of shape"),
        ({"h": 0.0}, ValueError, "h: expected a finite number > 0"),
        ({"h": -1.0}, ValueError, "h: expected a finite number > 0"),
        ({"h": np.nan}, ValueError, "h: expected a finite number > 0"),
        ({"h": np.inf}, ValueError, "h: expected a finite number > 0"),
        ({"h": 1e-200}, ValueError, "rescale the lengths"),
        ({"h": True}, TypeError, "h: expected a real number"),
        ({"order": -1}, ValueError, "order"),
        ({"density": np.ones(3)}, ValueError, "density: expected an array of shape"),
        ({"density": -np.ones(5)}, ValueError, "density: expected values >= 0"),
        ({"normalization": "mean"}, ValueError, "normalization: expected one of"),
        ({"cutoff": 0.0}, ValueError, "cutoff"),
    ],
)
def test_invalid_input_names_the_argument(kwargs, error, match, rng):
    args = {"points": rng.random((5, 3)), "volumes": np.ones(5), "p": np.zeros(3), "h": 0.5}
    args.update(kwargs)
    with pytest.raises(error, match=match):
        site_descriptor(**args)
