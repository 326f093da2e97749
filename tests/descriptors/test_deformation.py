"""Deformation descriptor (docs/METHOD.md §4) against brute force and exact cases."""

import numpy as np
import pytest

from ddenrich.descriptors import (
    DeformationDescriptor,
    DegenerateWindowWarning,
    InvertedDeformationWarning,
    deformation_descriptor,
    mesh_quadrature,
    rotate,
    site_descriptor,
)
from ddenrich.descriptors.synthetic import box_tet_mesh


@pytest.fixture(scope="module")
def slab():
    """Jittered box [0, 1] x [0, 1] x [0, 0.6], spacing 0.1, vertex rule."""
    nodes, tets = box_tet_mesh([0, 0, 0], [1, 1, 0.6], (10, 10, 6), jitter=0.2, rng=np.random.default_rng(3))
    points, volumes, _ = mesh_quadrature(nodes, tets)
    return points, volumes


def smooth_field(points):
    x, y, z = points.T
    return 0.03 * np.stack([np.sin(2 * x) * z, x * y - z * z, np.cos(3 * y) + x * z], axis=1)


def test_matches_weighted_lstsq_and_scipy_polar(slab, ref):
    points, volumes = slab
    u = smooth_field(points)
    p = np.array([[0.5, 0.5, 0.6], [0.2, 0.7, 0.6], [0.9, 0.1, 0.3]])
    for cutoff in (3.0, np.inf):
        d = deformation_descriptor(points, volumes, u, p, 0.25, order=3, cutoff=cutoff)
        for k in range(len(p)):
            vec, F, R, t = ref.brute_deformation(points, volumes, u, p[k], 0.25, 3, cutoff)
            np.testing.assert_allclose(d.F[k], F, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(d.R[k], R, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(d.t[k], t, rtol=1e-10, atol=1e-13)
            np.testing.assert_allclose(d.vector[k], vec, rtol=1e-9, atol=1e-13)
    assert d.vector.shape == (3, 9 + 27 + 81)


def test_rigid_motion_gives_zero_moments_and_recovers_the_motion(slab, ref, rng):
    points, volumes = slab
    p = np.array([[0.5, 0.5, 0.6], [0.0, 0.3, 0.2]])
    for angle in (0.3, 2.9):  # a small and an almost half-turn rotation
        Q = ref.rotation_about(rng.normal(size=3), angle)
        c = rng.normal(size=3) * 5.0
        u = points @ Q.T + c - points
        d = deformation_descriptor(points, volumes, u, p, 0.2, order=3)
        np.testing.assert_allclose(d.vector, 0.0, atol=1e-12)
        np.testing.assert_allclose(d.R, np.broadcast_to(Q, (2, 3, 3)), atol=1e-12)
        np.testing.assert_allclose(d.F, np.broadcast_to(Q, (2, 3, 3)), atol=1e-12)
        np.testing.assert_allclose(d.t, p @ Q.T + c - p, atol=1e-12)
        assert not np.any(d.inverted)


def test_affine_stretch_is_captured_exactly(slab):
    # u = A X with A symmetric positive: MLS is exact (F = I + A), R = I, ubar = A (X - p)
    # and, because r_i r_j = sqrt(2) H_2[ij] + delta_ij,
    # mu_1 = A (sqrt(2) rho_2 + rho_0 I) with rho from the same quadrature.
    points, volumes = slab
    A = np.array([[0.05, 0.01, 0.0], [0.01, -0.02, 0.005], [0.0, 0.005, 0.03]])
    u = points @ A.T + np.array([0.1, -0.2, 0.3])
    p = np.array([0.4, 0.6, 0.6])
    d = deformation_descriptor(points, volumes, u, p, 0.2, order=2)
    rho = site_descriptor(points, volumes, p, 0.2, order=2)
    np.testing.assert_allclose(d.F, np.eye(3) + A, atol=1e-13)
    np.testing.assert_allclose(d.R, np.eye(3), atol=1e-13)
    np.testing.assert_allclose(d.moments[0], A @ (np.sqrt(2) * rho.moments[2] + rho.moments[0] * np.eye(3)),
                               atol=1e-13)


def test_descriptor_rotates_with_the_object(slab, ref, rng):
    # Rotating points, displacement and p by Q rotates every index of mu_n by Q.
    points, volumes = slab
    u = smooth_field(points)
    p = np.array([0.5, 0.5, 0.6])
    Q = ref.random_rotation(rng)
    c = rng.normal(size=3)
    d = deformation_descriptor(points, volumes, u, p, 0.25, order=2)
    moved = deformation_descriptor(points @ Q.T + c, volumes, u @ Q.T, Q @ p + c, 0.25, order=2)
    for a, b in zip(d.moments, moved.moments):
        np.testing.assert_allclose(b, ref.rotate_brute(a, Q), atol=1e-12)
    np.testing.assert_allclose(moved.F, Q @ d.F @ Q.T, atol=1e-12)


def test_zero_displacement_is_exactly_the_rest_state(slab):
    points, volumes = slab
    d = deformation_descriptor(points, volumes, np.zeros_like(points), [0.5, 0.5, 0.6], 0.2)
    assert np.all(d.vector == 0.0) and d.norm == 0.0
    np.testing.assert_array_equal(d.F, np.eye(3))
    np.testing.assert_array_equal(d.R, np.eye(3))
    np.testing.assert_array_equal(d.t, np.zeros(3))
    assert d.det_F == 1.0 and d.inverted is False and d.degenerate is False


def test_inverted_state_is_reported_with_a_proper_rotation(slab):
    points, volumes = slab
    u = np.zeros_like(points)
    u[:, 0] = -2.0 * points[:, 0]  # F = diag(-1, 1, 1)
    with pytest.warns(InvertedDeformationWarning, match="det F"):
        d = deformation_descriptor(points, volumes, u, [0.5, 0.5, 0.6], 0.2)
    assert d.inverted is True
    assert d.det_F == pytest.approx(-1.0, abs=1e-12)
    assert np.linalg.det(d.R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(d.R @ d.R.T, np.eye(3), atol=1e-12)
    assert np.all(np.isfinite(d.vector)) and d.norm > 0


def test_singular_gradient_is_inverted_and_finite(slab):
    points, volumes = slab
    u = np.zeros_like(points)
    u[:, 2] = -points[:, 2]  # F = diag(1, 1, 0): flattened
    with pytest.warns(InvertedDeformationWarning):
        d = deformation_descriptor(points, volumes, u, [0.5, 0.5, 0.6], 0.2)
    assert d.inverted is True and abs(d.det_F) < 1e-12
    assert np.linalg.det(d.R) == pytest.approx(1.0)
    assert np.all(np.isfinite(d.vector))


def test_coplanar_points_give_a_defined_minimum_norm_fit(rng):
    # A flat sheet of points (z = 0): no information about d/dz. G has no z column, the
    # result is finite and flagged.
    g = np.linspace(-1, 1, 21)
    X, Y = np.meshgrid(g, g, indexing="ij")
    points = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    volumes = np.full(len(points), 0.01)
    u = np.stack([0.1 * points[:, 0], 0.05 * points[:, 1] ** 2, 0.02 * points[:, 0]], axis=1)
    with pytest.warns(DegenerateWindowWarning, match="2 of 3 directions"):
        d = deformation_descriptor(points, volumes, u, [0, 0, 0], 0.3)
    assert d.degenerate is True
    assert np.all(np.isfinite(d.vector))
    np.testing.assert_allclose(d.F[:, 2], [0, 0, 1], atol=1e-12)
    assert d.F[0, 0] == pytest.approx(1.1)


def test_collinear_points_give_a_rank_one_fit():
    points = np.stack([np.linspace(-1, 1, 41), np.zeros(41), np.zeros(41)], axis=1)
    u = np.stack([0.1 * points[:, 0], 0.02 * points[:, 0], np.zeros(41)], axis=1)
    with pytest.warns(DegenerateWindowWarning, match="1 of 3 directions"):
        d = deformation_descriptor(points, np.full(41, 1e-3), u, [0, 0, 0], 0.3)
    assert d.degenerate is True and np.all(np.isfinite(d.vector))
    np.testing.assert_allclose(d.F, [[1.1, 0, 0], [0.02, 1, 0], [0, 0, 1]], atol=1e-12)


def test_too_few_points_and_an_empty_window_are_defined():
    points = np.array([[0.0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]])
    volumes = np.full(3, 1e-3)
    u = np.array([[0.0, 0, 0.01], [0.0, 0, 0.02], [0.0, 0.01, 0]])
    with pytest.warns(DegenerateWindowWarning):
        d = deformation_descriptor(points, volumes, u, [[0, 0, 0], [50.0, 0, 0]], 0.1)
    assert list(d.degenerate) == [True, True]
    assert np.all(np.isfinite(d.vector))
    far = d[1]
    assert np.all(far.vector == 0.0)
    np.testing.assert_array_equal(far.F, np.eye(3))
    np.testing.assert_array_equal(far.t, np.zeros(3))


def test_vector_round_trip_indexing_and_frames(slab, ref, rng):
    points, volumes = slab
    u = smooth_field(points)
    d = deformation_descriptor(points, volumes, u, rng.uniform(0, 0.6, (3, 3)), 0.25, order=2)
    assert d.order == 2 and len(d) == 3 and d.vector.shape == (3, 36)
    np.testing.assert_allclose(d.norm, np.linalg.norm(d.vector, axis=1))
    back = DeformationDescriptor.from_vector(d.vector, 2, d.h)
    np.testing.assert_array_equal(back.vector, d.vector)
    assert back.F is None and back.inverted is False
    B = np.stack([ref.random_rotation(rng) for _ in range(3)])
    local = d.in_frame(B)
    for k in range(3):
        # every index rotates, the displacement index included
        np.testing.assert_allclose(local.moments[1][k], ref.rotate_brute(d.moments[1][k], B[k].T), atol=1e-14)
        np.testing.assert_allclose(local[k].vector, d[k].in_frame(B[k]).vector, atol=1e-14)
    np.testing.assert_allclose(local.in_frame(np.eye(3)).vector, d.vector, atol=1e-14)
    np.testing.assert_allclose(rotate(d.moments[0], np.eye(3)[None].repeat(3, 0)), d.moments[0])


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"displacement": np.zeros((4, 3))}, ValueError,
         r"displacement: expected an array of shape \(5, 3\)"),
        ({"displacement": np.full((5, 3), np.inf)}, ValueError, "displacement: expected finite values"),
        ({"volumes": np.array([1, 1, -1, 1, 1.0])}, ValueError, "volumes: expected values >= 0"),
        ({"h": 0}, ValueError, "h: expected"),
        ({"order": 0}, ValueError, "order: expected an integer >= 1"),
        ({"p": [0, 0]}, ValueError, "p: expected an array of shape"),
    ],
)
def test_invalid_input_names_the_argument(kwargs, error, match, rng):
    args = {
        "points": rng.random((5, 3)),
        "volumes": np.ones(5),
        "displacement": np.zeros((5, 3)),
        "p": np.zeros(3),
        "h": 0.5,
    }
    args.update(kwargs)
    with pytest.raises(error, match=match):
        deformation_descriptor(**args)
