"""Property tests (issue 7, hypothesis) that tests/descriptors and tests/runtime lack.

Already there (not repeated): deformation distances finite, symmetric and bounded for any
magnitudes (tests/descriptors/test_distance.py); in-frame descriptors invariant under one
seeded rigid motion at two sites (test_frame.py); kernel matrices symmetric, weights and
blends finite, LOO errors never NaN, stamp sampling finite, enrichment covariant under a
rigid motion of the *deformed state* (tests/runtime/test_properties.py).

Added here:

- the site distance is a metric (symmetric, zero on the diagonal, triangle inequality), and
  both distances are invariant when both descriptors are rotated by the same random Q;
- site and deformation descriptors in their own stamping frames are invariant under random
  rigid motions of the object and its displacement, at any surface vertex of a jittered
  mesh (faces, edges, corners), and the frame rotates with the object (B' = Q B);
- descriptors and frames are finite (R a rotation, B right-handed with b_z the normal) for
  random valid point clouds, displacements, windows and contact points;
- the runtime, loaded from a database file: the weights are invariant and the offsets
  rotate with the object when the *rest* object is moved rigidly (bound anew), and
  enrichment stays finite for random rough displacement fields.

Examples are bounded (25-40 per test, no deadline) so the module runs in well under 30 s.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from ddenrich.descriptors import (
    DeformationDescriptor,
    DescriptorWarning,
    SiteDescriptor,
    boundary_surface,
    deformation_descriptor,
    deformation_distance,
    mesh_quadrature,
    site_descriptor,
    site_distance,
    stamping_frame,
)
from ddenrich.descriptors.synthetic import box_tet_mesh
from ddenrich.runtime import Enricher
from tests import synthetic

SETTINGS = settings(max_examples=30, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False, width=64)


@st.composite
def rotations(draw):
    """A proper rotation from a random unit quaternion (uniform enough, never degenerate)."""
    q = np.array([draw(st.floats(-1, 1)) for _ in range(4)])
    assume(np.linalg.norm(q) > 0.1)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


translations = st.tuples(*[st.floats(-50, 50)] * 3).map(np.array)


# -- distances -----------------------------------------------------------------------------


@SETTINGS
@given(a=arrays(np.float64, 40, elements=finite), b=arrays(np.float64, 40, elements=finite),
       c=arrays(np.float64, 40, elements=finite))
def test_site_distance_is_a_metric(a, b, c):
    dab, dba = site_distance(a, b), site_distance(b, a)
    assert dab == dba and dab >= 0 and site_distance(a, a) == 0.0
    assert site_distance(a, c) <= (dab + site_distance(b, c)) * (1 + 1e-12) + 1e-300
    # one query against many is the same as one at a time, in either order
    batch = np.stack([b, c])
    np.testing.assert_array_equal(site_distance(a, batch), [dab, site_distance(a, c)])
    np.testing.assert_array_equal(site_distance(batch, a), [dba, site_distance(c, a)])


def _site(rng_vec) -> SiteDescriptor:
    return SiteDescriptor.from_vector(rng_vec, 3, 1.0)


def _deformation(vec) -> DeformationDescriptor:
    return DeformationDescriptor.from_vector(vec, 2, 1.0)


@SETTINGS
@given(a=arrays(np.float64, 40, elements=finite), b=arrays(np.float64, 40, elements=finite),
       x=arrays(np.float64, 36, elements=finite), y=arrays(np.float64, 36, elements=finite),
       Q=rotations(), metric=st.sampled_from(["ncc", "ncc+magnitude"]))
def test_distances_are_invariant_when_both_descriptors_rotate(a, b, x, y, Q, metric):
    sa, sb = _site(a), _site(b)
    d = site_distance(sa, sb)
    assert site_distance(sa.in_frame(Q), sb.in_frame(Q)) == pytest.approx(d, rel=1e-9, abs=1e-9)
    ua, ub = _deformation(x), _deformation(y)
    e = deformation_distance(ua, ub, metric=metric)
    turned = deformation_distance(ua.in_frame(Q), ub.in_frame(Q), metric=metric)
    assert np.isfinite(turned) and turned == pytest.approx(e, abs=1e-7)
    assert deformation_distance(ub, ua, metric=metric) == pytest.approx(e, abs=1e-12)


# -- descriptors in their own frames ---------------------------------------------------------

WINDOW = 0.3
THRESHOLD = 0.03  # descriptors.frame_threshold's default


@pytest.fixture(scope="module")
def block():
    """A jittered box [-1, 1] x [-0.75, 0.75] x [0, 0.75] (spacing 0.125): points, volumes, surface."""
    nodes, tets = box_tet_mesh([-1, -0.75, 0], [1, 0.75, 0.75], (16, 12, 6), jitter=0.2,
                               rng=np.random.default_rng(11))
    points, volumes, _ = mesh_quadrature(nodes, tets)
    return points, volumes, boundary_surface(nodes, tets)


def press(points, p, n, tangent, depth, drag, width):
    """A coarse displacement: a dent at p along -n, elongated along ``tangent`` (a clear
    principal direction) and dragged along it (no symmetry under the half-turn about n,
    which would leave the frame's sign to the world reference axis, see stamping_frame)."""
    t = tangent - (tangent @ n) * n
    t = t / np.linalg.norm(t)
    s = np.cross(n, t)
    d = points - p
    a, b, z = d @ t, d @ s, d @ n
    bump = np.exp(-0.5 * (a / (1.6 * width)) ** 2 - 0.5 * (b / width) ** 2 + np.minimum(z, 0) / width)
    return bump[:, None] * (-depth * n + drag * t)


def local(points, volumes, u, p, n):
    """Site and deformation descriptors in their stamping frame (no cut-off: exact invariance)."""
    site = site_descriptor(points, volumes, p, WINDOW, 3, cutoff=np.inf)
    mu = deformation_descriptor(points, volumes, u, p, WINDOW, 2, cutoff=np.inf)
    B, rule = stamping_frame(n, site, mu, threshold=THRESHOLD, return_rule=True)
    return site.in_frame(B).vector, mu.in_frame(B).vector, B, rule


@settings(max_examples=int(__import__("os").environ.get("DDENRICH_HYPOTHESIS_EXAMPLES", 40)), deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(Q=rotations(), c=translations, data=st.data(), depth=st.floats(0.005, 0.05),
       drag=st.floats(0.01, 0.03), width=st.floats(0.15, 0.4), tangent=st.tuples(*[st.floats(-1, 1)] * 3))
def test_descriptors_in_their_frames_are_invariant_under_rigid_motions(block, Q, c, data, depth, drag, width,
                                                                       tangent):
    points, volumes, surf = block
    v = data.draw(st.integers(0, len(surf.points) - 1), label="surface vertex")
    p, n = surf.points[v], surf.normals[v]
    tangent = np.asarray(tangent)
    assume(np.linalg.norm(tangent - (tangent @ n) * n) > 0.1)
    u = press(points, p, n, tangent, depth, drag, width)
    s0, m0, B0, rule0 = local(points, volumes, u, p, n)
    s1, m1, B1, rule1 = local(points @ Q.T + c, volumes, u @ Q.T, Q @ p + c, Q @ n)
    # the reference rule is deterministic but not covariant (isotropic site and deformation)
    assume(rule0 == rule1 and rule0 != "reference")
    if not np.allclose(B1, Q @ B0, atol=1e-8):
        # the one non-covariance allowed: the deformation rule's true tie (every odd component of
        # mu within threshold ||mu|| of zero: a deformation symmetric under the half-turn about
        # b_z), broken by the world axis; both frames then give the same descriptor to that bound
        assert rule0 == "deformation"
        np.testing.assert_allclose(B1, Q @ B0 @ np.diag([-1.0, -1.0, 1.0]), atol=1e-8)
        assert np.abs(m1 - m0).max() <= 2 * THRESHOLD * np.linalg.norm(m0) + 1e-12
        event("frame sign tie: half-turn about b_z of a half-turn-symmetric deformation")
        return
    np.testing.assert_allclose(s1, s0, rtol=0, atol=1e-9 * max(1.0, np.abs(s0).max()))
    np.testing.assert_allclose(m1, m0, rtol=0, atol=1e-9 * np.abs(m0).max())
    assert np.abs(m0).max() > 0


def test_frame_sign_tie_is_covariant_at_an_edge(block):
    """Found by the property test above: a dent dragged along an edge of the jittered box
    (vertex 306, bisector normal), the object turned by a half-turn about z. The odd
    signature (a sum) cancels there; the leading odd component breaks the tie covariantly
    (it used to be the world axis, and the frame did not turn with the object)."""
    points, volumes, surf = block
    p, n = surf.points[306], surf.normals[306]
    u = press(points, p, n, np.array([-1.0, 0.0, 0.0]), 0.03125, 0.015625, 0.25)
    Q = np.diag([-1.0, -1.0, 1.0])
    _, _, B0, rule0 = local(points, volumes, u, p, n)
    _, _, B1, rule1 = local(points @ Q.T, volumes, u @ Q.T, Q @ p, Q @ n)
    assert rule0 == rule1 == "deformation"
    np.testing.assert_allclose(B1, Q @ B0, atol=1e-8)


@SETTINGS
@given(data=st.data(), n_points=st.integers(4, 40), h=st.floats(0.01, 10.0))
def test_descriptors_and_frames_are_finite_for_random_valid_inputs(data, n_points, h):
    points = data.draw(arrays(np.float64, (n_points, 3), elements=st.floats(-5, 5)), label="points")
    volumes = data.draw(arrays(np.float64, n_points, elements=st.floats(1e-6, 1.0)), label="volumes")
    u = data.draw(arrays(np.float64, (n_points, 3), elements=st.floats(-1, 1)), label="displacement")
    p = data.draw(arrays(np.float64, 3, elements=st.floats(-10, 10)), label="contact")
    normal = data.draw(arrays(np.float64, 3, elements=st.floats(-1, 1)), label="normal")
    assume(np.linalg.norm(normal) > 1e-3)
    # an empty, flat, under-resolved or inverted window is reported, and defined
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DescriptorWarning)
        site = site_descriptor(points, volumes, p, h, 3)
        mu = deformation_descriptor(points, volumes, u, p, h, 2)
    assert np.isfinite(site.vector).all() and np.isfinite(mu.vector).all()
    assert np.isfinite(mu.F).all() and np.isfinite(mu.t).all()
    np.testing.assert_allclose(mu.R @ mu.R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(mu.R) == pytest.approx(1.0, abs=1e-9)
    for B in (stamping_frame(normal, site, mu, threshold=THRESHOLD), stamping_frame(normal, site)):
        assert np.isfinite(B).all()
        np.testing.assert_allclose(B.T @ B, np.eye(3), atol=1e-12)
        assert np.linalg.det(B) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(B[:, 2], normal / np.linalg.norm(normal), atol=1e-12)


# -- the runtime, loaded from a database file --------------------------------------------------


@pytest.fixture(scope="module")
def enricher(fitted_db):
    return Enricher.load(fitted_db)


@pytest.fixture(scope="module")
def bound(enricher, slab):
    return enricher.bind(slab.points, slab.volumes, slab.surface_points, slab.surface_normals,
                         slab.surface_triangles)


def _dent(points, p, depth, width, drag):
    return synthetic.dent(points, p, depth, width, drag)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(Q=rotations(), c=translations, x=st.floats(0.15, 0.85), y=st.floats(0.15, 0.85),
       depth=st.floats(0.005, 0.04), width=st.floats(0.06, 0.2), drag=st.floats(0.01, 0.03),
       angle=st.floats(0, 2 * np.pi))
def test_weights_are_invariant_and_offsets_rotate_with_the_object(enricher, bound, slab, Q, c, x, y, depth,
                                                                  width, drag, angle):
    """(With a drag: a dent symmetric under the half-turn about the normal leaves the frame's
    sign to the world reference axis, which does not turn with the object -- documented in
    stamping_frame; the descriptor is then the same up to the frame threshold.)"""
    p = np.array([x, y, 0.0])
    u = _dent(slab.points, p, depth, width, (drag * np.cos(angle), drag * np.sin(angle)))
    res = bound.enrich(p, u)
    moved = enricher.bind(slab.points @ Q.T + c, slab.volumes, slab.surface_points @ Q.T + c,
                          slab.surface_normals @ Q.T, slab.surface_triangles)
    turned = moved.enrich(Q @ p + c, u @ Q.T)
    assume(res.rule == turned.rule and res.rule != "reference")
    if not np.allclose(turned.frame, Q @ res.frame, atol=1e-8):  # the frame sign tie, as above
        np.testing.assert_allclose(turned.frame, Q @ res.frame @ np.diag([-1.0, -1.0, 1.0]), atol=1e-8)
        event("frame sign tie: half-turn about b_z")
        return
    np.testing.assert_allclose(turned.weights, res.weights, rtol=0,
                               atol=1e-8 * max(1.0, np.abs(res.weights).max()))
    scale = max(1e-12, np.abs(res.offsets).max())
    np.testing.assert_allclose(turned.offsets, res.offsets @ Q.T, rtol=0, atol=1e-6 * scale)
    assert np.isfinite(res.offsets).all()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(data=st.data(), x=st.floats(0.0, 1.0), y=st.floats(0.0, 1.0), amplitude=st.floats(0.0, 0.05),
       Q=rotations(), c=translations)
def test_enrichment_is_finite_for_rough_displacement_fields(bound, slab, data, x, y, amplitude, Q, c):
    """Any finite field: noise (locally inverted states included) on a rigid motion."""
    noise = data.draw(arrays(np.float64, slab.points.shape, elements=st.floats(-1, 1)), label="noise")
    X = slab.points
    u = (X @ Q.T + c - X) + amplitude * noise
    res = bound.enrich(np.array([x, y, 0.0]), u)
    assert np.isfinite(res.offsets).all() and np.isfinite(res.weights).all() and np.isfinite(res.frame).all()
    assert res.offsets.shape == slab.surface_points.shape
