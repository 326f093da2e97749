"""Tensor rotation (eq. 18) and the stamping frame (docs/METHOD.md §5): rules and invariance."""

import numpy as np
import pytest

from ddenrich.descriptors import (
    FRAME_RULES,
    boundary_surface,
    deformation_descriptor,
    deformation_distance,
    mesh_quadrature,
    rotate,
    site_descriptor,
    site_distance,
    stamping_frame,
)
from ddenrich.descriptors.synthetic import box_tet_mesh

H = 0.25


@pytest.fixture(scope="module")
def cube():
    """[-1, 1]^3, 32 cells per edge (spacing 0.0625): points, volumes, surface."""
    nodes, tets = box_tet_mesh([-1] * 3, [1] * 3, 32)
    points, volumes, _ = mesh_quadrature(nodes, tets)
    return points, volumes, boundary_surface(nodes, tets)


def vertex_at(surface, x):
    """The surface vertex nearest to x."""
    return int(np.argmin(np.linalg.norm(surface.points - x, axis=1)))


def dent(points, centre, angle=0.0, drag=0.0):
    """Elongated dent at `centre` on the top face, long axis at `angle` from x; `drag`
    adds a tangential push along the long axis (breaks the 180 degree symmetry)."""
    c, s = np.cos(angle), np.sin(angle)
    d = points - centre
    a = c * d[:, 0] + s * d[:, 1]
    b = -s * d[:, 0] + c * d[:, 1]
    bump = np.exp(-0.5 * (a / 0.35) ** 2 - 0.5 * (b / 0.15) ** 2) * np.exp(d[:, 2] / 0.3)
    u = np.zeros_like(points)
    u[:, 2] = -0.04 * bump
    u[:, 0] = drag * c * bump * (1 + a)
    u[:, 1] = drag * s * bump * (1 + a)
    return u


@pytest.mark.parametrize("order", [0, 1, 2, 3, 4])
def test_rotate_matches_eq18_loops(order, ref, rng):
    G = rng.normal(size=(3,) * order)
    T = rng.normal(size=(3, 3))
    np.testing.assert_allclose(rotate(G, T), ref.rotate_brute(G, T), rtol=1e-12, atol=1e-12)


def test_rotate_batches_inverts_and_preserves_norms(ref, rng):
    G = rng.normal(size=(4, 3, 3, 3))
    Q = np.stack([ref.random_rotation(rng) for _ in range(4)])
    R = rotate(G, Q)
    for k in range(4):
        np.testing.assert_allclose(R[k], ref.rotate_brute(G[k], Q[k]), atol=1e-12)
    np.testing.assert_allclose(rotate(R, np.swapaxes(Q, 1, 2)), G, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(R.reshape(4, -1), axis=1),
                               np.linalg.norm(G.reshape(4, -1), axis=1))
    # one matrix for a whole array rotates every axis of it
    np.testing.assert_allclose(rotate(G[0], Q[0]), R[0])
    with pytest.raises(ValueError, match="T must have shape"):
        rotate(G, np.eye(2))
    with pytest.raises(ValueError, match="batch shape"):
        rotate(G, Q[:3])


def test_frame_is_right_handed_with_the_normal_as_b_z(cube, rng):
    points, volumes, surface = cube
    idx = rng.choice(len(surface.points), 40, replace=False)
    site = site_descriptor(points, volumes, surface.points[idx], H)
    B, rules = stamping_frame(surface.normals[idx] * 3.0, site, return_rule=True)
    assert B.shape == (40, 3, 3) and rules.shape == (40,)
    assert set(rules) <= set(FRAME_RULES)
    np.testing.assert_allclose(np.swapaxes(B, 1, 2) @ B, np.broadcast_to(np.eye(3), B.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(B), 1.0, atol=1e-14)
    np.testing.assert_allclose(B[:, :, 2], surface.normals[idx], atol=1e-15)
    for k in range(0, 40, 7):
        Bk, rule = stamping_frame(surface.normals[idx[k]] * 3.0, site[k], return_rule=True)
        np.testing.assert_array_equal(Bk, B[k])
        assert rule == rules[k]


def test_site_rule_takes_b_x_along_the_tangential_first_moment(cube):
    points, volumes, surface = cube
    p = np.array([0.875, 0.0, 1.0])  # near the edge x = 1 of the top face
    site = site_descriptor(points, volumes, p, H)
    B, rule = stamping_frame([0, 0, 1], site, return_rule=True)
    assert rule == "site"
    # towards the material (the Kuhn mesh is not mirror symmetric: 1e-5 noise)
    np.testing.assert_allclose(B[:, 0], [-1, 0, 0], atol=1e-4)
    np.testing.assert_allclose(B[:, 1], [0, -1, 0], atol=1e-4)


def test_face_centre_falls_back_to_the_deformation_then_to_the_reference(cube):
    points, volumes, surface = cube
    p = np.array([0.0, 0.0, 1.0])
    site = site_descriptor(points, volumes, p, H)
    rest = deformation_descriptor(points, volumes, np.zeros_like(points), p, H)
    B, rule = stamping_frame([0, 0, 1], site, rest, return_rule=True)
    assert rule == "reference"
    np.testing.assert_allclose(B, np.eye(3), atol=1e-15)
    assert stamping_frame([0, 0, 1], site, return_rule=True)[1] == "reference"
    moving = deformation_descriptor(points, volumes, dent(points, p, angle=0.5, drag=0.01), p, H)
    B, rule = stamping_frame([0, 0, 1], site, moving, return_rule=True)
    assert rule == "deformation"
    # the principal direction is along the dent's axes (short axis: largest curvature)
    axis = np.array([np.cos(0.5), np.sin(0.5), 0.0])
    # (within the 3e-6 rad the Kuhn mesh's anisotropy allows)
    assert abs(abs(B[:, 0] @ axis) - 1) < 1e-4 or abs(B[:, 0] @ axis) < 1e-4


@pytest.mark.parametrize("drag", [0.0, 0.01])
@pytest.mark.parametrize("angle", [0.4, 1.3, 2.5, np.pi])
def test_deformation_rotated_about_the_normal_at_an_isotropic_site_gives_du_zero(cube, drag, angle):
    points, volumes, _ = cube
    p = np.array([0.0, 0.0, 1.0])
    site = site_descriptor(points, volumes, p, H)
    a = deformation_descriptor(points, volumes, dent(points, p, 0.0, drag), p, H)
    b = deformation_descriptor(points, volumes, dent(points, p, angle, drag), p, H)
    Ba, rule_a = stamping_frame([0, 0, 1], site, a, return_rule=True)
    Bb, rule_b = stamping_frame([0, 0, 1], site, b, return_rule=True)
    assert rule_a == rule_b == "deformation"
    # in the world frame the two differ (except the symmetric dent turned by pi) ...
    if drag or angle != np.pi:
        assert deformation_distance(a, b) > 1e-3
    # ... in their own frames they are the same
    assert deformation_distance(a.in_frame(Ba), b.in_frame(Bb)) < 1e-7
    np.testing.assert_allclose(b.in_frame(Bb).vector, a.in_frame(Ba).vector, atol=1e-6)


@pytest.mark.parametrize("where", ["edge", "face"])
def test_in_frame_descriptors_are_invariant_under_rigid_motion_of_the_object(where, ref, rng):
    nodes, tets = box_tet_mesh([-1] * 3, [1] * 3, 24)
    if where == "edge":  # a site-rule point on a jittered mesh
        nodes, tets = box_tet_mesh([-1] * 3, [1] * 3, 24, jitter=0.15, rng=rng)
    points, volumes, _ = mesh_quadrature(nodes, tets)
    surface = boundary_surface(nodes, tets)
    target = np.array([0.75, 1 / 12, 1.0]) if where == "edge" else np.array([0.0, 0.0, 1.0])
    k = vertex_at(surface, target)
    u = dent(points, surface.points[k], angle=0.7, drag=0.01)
    Q = ref.random_rotation(rng)
    c = rng.normal(size=3) * 10

    # h = 0.26: no lattice point lies at exactly 5 h from p, where the hard cut-off would
    # make rounding decide (a jump of omega(5) V / h^3 ~ 1e-7 per point)
    def local(points_, u_, p_, n_):
        site = site_descriptor(points_, volumes, p_, 0.26)
        mu = deformation_descriptor(points_, volumes, u_, p_, 0.26)
        B, rule = stamping_frame(n_, site, mu, return_rule=True)
        return site.in_frame(B), mu.in_frame(B), rule

    s0, m0, rule0 = local(points, u, surface.points[k], surface.normals[k])
    s1, m1, rule1 = local(points @ Q.T + c, u @ Q.T, Q @ surface.points[k] + c, Q @ surface.normals[k])
    assert rule0 == rule1 == ("site" if where == "edge" else "deformation")
    assert site_distance(s0, s1) < 1e-10
    np.testing.assert_allclose(m1.vector, m0.vector, atol=1e-10)


def test_frame_changes_continuously_away_from_ties(cube, rng):
    points, volumes, _ = cube
    p = np.array([0.0, 0.0, 1.0])
    site = site_descriptor(points, volumes, p, H)
    u = dent(points, p, angle=0.3, drag=0.01)
    noise = rng.normal(size=3) * np.sin(points @ rng.normal(size=(3, 3)))
    B0 = stamping_frame([0, 0, 1], site, deformation_descriptor(points, volumes, u, p, H))
    for eps in (1e-7, 1e-5):
        mu = deformation_descriptor(points, volumes, u + eps * noise, p, H)
        B, rule = stamping_frame([0, 0, 1], site, mu, return_rule=True)
        assert rule == "deformation"
        assert np.linalg.norm(B - B0) < 1e3 * eps


def test_threshold_is_relative_to_rho_0(cube):
    points, volumes, _ = cube
    p = np.array([0.0, 0.0, 1.0])
    site = site_descriptor(points, volumes, p, H)
    tau = 2e-3
    moments = list(site.moments)
    moments[1] = moments[1] + np.array([tau * moments[0], 0, 0])
    from ddenrich.descriptors import SiteDescriptor

    tilted = SiteDescriptor(tuple(moments), h=H)
    assert stamping_frame([0, 0, 1], tilted, threshold=1e-3, return_rule=True)[1] == "site"
    assert stamping_frame([0, 0, 1], tilted, threshold=4e-3, return_rule=True)[1] == "reference"
    # scaling the density scales rho_0 and rho_1 alike: same rule
    scaled = SiteDescriptor(tuple(10 * m for m in moments), h=H)
    assert stamping_frame([0, 0, 1], scaled, threshold=1e-3, return_rule=True)[1] == "site"


def test_invalid_frame_inputs(cube):
    points, volumes, _ = cube
    site = site_descriptor(points, volumes, [[0, 0, 1.0], [0, 0.5, 1.0]], H)
    with pytest.raises(ValueError, match="normal must be non-zero"):
        stamping_frame(np.zeros((2, 3)), site)
    with pytest.raises(ValueError, match="site must have batch shape"):
        stamping_frame(np.ones((3, 3)), site)
    with pytest.raises(TypeError, match="site must be a SiteDescriptor"):
        stamping_frame([0, 0, 1], site.vector[0])
    with pytest.raises(ValueError, match="threshold"):
        stamping_frame(np.ones((2, 3)), site, threshold=0)


def test_deformation_rule_is_homogeneous_in_mu_and_never_nan(cube):
    points, volumes, _ = cube
    p = np.array([0.0, 0.0, 1.0])
    site = site_descriptor(points, volumes, p, H)
    mu = deformation_descriptor(points, volumes, dent(points, p, angle=0.9, drag=0.01), p, H)
    B, rule = stamping_frame([0, 0, 1], site, mu, return_rule=True)
    from ddenrich.descriptors import DeformationDescriptor

    for factor in (1e-9, 1e150):
        scaled = DeformationDescriptor.from_vector(factor * mu.vector, mu.order, H)
        Bs, rule_s = stamping_frame([0, 0, 1], site, scaled, return_rule=True)
        assert rule_s == rule == "deformation"
        np.testing.assert_allclose(Bs, B, atol=1e-12)
    tiny = DeformationDescriptor.from_vector(1e-14 * mu.vector / mu.norm, mu.order, H)
    assert stamping_frame([0, 0, 1], site, tiny, return_rule=True)[1] == "reference"
