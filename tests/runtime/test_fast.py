"""The single-point hot path of the enricher against the ddenrich.descriptors reference."""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.descriptors import (
    DeformationDescriptor,
    SiteDescriptor,
    deformation_descriptor,
    rotate,
    site_descriptor,
    stamping_frame,
)
from ddenrich.runtime import _fast
from ddenrich.runtime._surface import closest_on_triangles


def _rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _field(rng, X, amplitude=0.03):
    """A smooth non-affine displacement plus a large rigid motion."""
    A = rng.normal(size=(3, 3)) * amplitude
    k = rng.normal(size=(3, 3))
    u = X @ A.T + amplitude * np.sin(X @ k.T * 3.0)
    Q = _rotation(rng)
    return (X @ Q.T - X) + u @ Q.T + rng.normal(size=3)


@pytest.mark.parametrize("order", [1, 2, 3])
def test_deformation_vector_equals_the_descriptor(rng, slab, order):
    X, V = slab.points, slab.volumes
    for _ in range(5):
        p = np.array([rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.8), 0.0])
        U = _field(rng, X)
        ref = deformation_descriptor(X, V, U, p, slab.h, order=order)
        vec, R = _fast.deformation_vector(X, V, U, p, slab.h, order, 5.0)
        scale = np.abs(ref.vector).max()
        np.testing.assert_allclose(vec, ref.vector, rtol=0, atol=1e-11 * scale)
        np.testing.assert_allclose(R, ref.R, rtol=0, atol=1e-12)


def test_deformation_vector_ignores_points_beyond_the_cutoff(rng, slab):
    X, V = slab.points, slab.volumes
    p = np.array([0.5, 0.5, 0.0])
    U = _field(rng, X)
    ref = deformation_descriptor(X, V, U, p, slab.h, order=2, cutoff=2.0)
    vec, _ = _fast.deformation_vector(X, V, U, p, slab.h, 2, 2.0)
    np.testing.assert_allclose(vec, ref.vector, rtol=0, atol=1e-11 * np.abs(ref.vector).max())


def test_degenerate_and_inverted_windows_are_left_to_the_reference(rng):
    X = np.c_[rng.uniform(size=(50, 2)), np.zeros(50)]  # coplanar: rank 2
    assert _fast.deformation_vector(X, np.ones(50), rng.normal(size=(50, 3)), np.zeros(3), 0.3, 2, 5.0)[0] is None
    X = rng.uniform(size=(60, 3))
    U = -2.0 * X  # F = -I: inverted
    assert _fast.deformation_vector(X, np.ones(60), U, X.mean(0), 0.5, 2, 5.0)[0] is None
    assert _fast.deformation_vector(X[:3], np.ones(3), U[:3], X[0], 0.5, 2, 5.0)[0] is None


@pytest.mark.parametrize("ranks", [[0, 1, 2, 3], [2, 3], [2, 3, 4]])
def test_rotation_matrix_equals_eq18(rng, ranks):
    T = _rotation(rng)
    parts = [rng.normal(size=(3,) * k) for k in ranks]
    vec = np.concatenate([p.ravel() for p in parts])
    expect = np.concatenate([rotate(p, T).ravel() if k else p.ravel() for p, k in zip(parts, ranks)])
    np.testing.assert_allclose(_fast.rotation_matrix(T, ranks) @ vec, expect, rtol=0, atol=1e-13)


def _world(site_order, h):
    return lambda v: SiteDescriptor.from_vector(v, site_order, h)


def test_frame_equals_stamping_frame_for_every_rule(rng, slab):
    X, V, h = slab.points, slab.volumes, slab.h
    ranks = [2, 3]
    odd = _fast.odd_masks(ranks)
    n = np.array([0.0, 0.0, 1.0])
    cases = []
    # site rule: near the slab's edge; deformation rule: centre with a drag; reference: at rest
    for p, drag in (((0.1, 0.5, 0.0), 0.02), ((0.5, 0.5, 0.0), 0.02), ((0.5, 0.5, 0.0), 0.0),
                    ((0.5, 0.5, 0.0), -0.03), ((0.45, 0.52, 0.0), 0.01)):
        p = np.asarray(p)
        site = site_descriptor(X, V, p, h)
        r = X - p
        g = np.exp(-(r[:, 0] ** 2 + 2 * r[:, 1] ** 2) / (2 * 0.08**2))
        U = np.zeros_like(X)
        U[:, 0] = drag * g
        U[:, 2] = -0.02 * g if drag else 0.0
        mu = deformation_descriptor(X, V, U, p, h)
        cases.append((p, site, mu))
    rules = set()
    for p, site, mu in cases:
        B_ref, rule_ref = stamping_frame(n, site, mu, return_rule=True)
        B, rule = _fast.frame(n, site.vector, mu.vector, ranks, odd, 1e-3)
        assert rule == rule_ref
        np.testing.assert_allclose(B, B_ref, rtol=0, atol=1e-12)
        rules.add(rule)
    assert rules == {"site", "deformation", "reference"}


def test_frame_equals_stamping_frame_on_random_moments(rng):
    ranks = [2, 3]
    odd = _fast.odd_masks(ranks)
    for _ in range(30):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        site_vec = np.concatenate([[0.5], rng.normal(size=3) * 10.0 ** rng.uniform(-6, -1), rng.normal(size=36)])
        mu_vec = rng.normal(size=36) * 10.0 ** rng.uniform(-3, 0)
        site = SiteDescriptor.from_vector(site_vec, 3, 1.0)
        mu = DeformationDescriptor.from_vector(mu_vec, 2, 1.0)
        B_ref, rule_ref = stamping_frame(n, site, mu, return_rule=True)
        B, rule = _fast.frame(n, site_vec, mu_vec, ranks, odd, 1e-3)
        assert rule == rule_ref
        np.testing.assert_allclose(B, B_ref, rtol=0, atol=1e-12)


def test_projection_onto_triangles(rng):
    a, b, c = rng.normal(size=(3, 20, 3))
    for _ in range(6):
        p = rng.normal(size=3)
        d2, bary = closest_on_triangles(p, a, b, c)
        # Reference: dense barycentric sampling of each triangle.
        s = np.linspace(0, 1, 201)
        S, T = np.meshgrid(s, s)
        keep = S + T <= 1
        L = np.stack([1 - S[keep] - T[keep], S[keep], T[keep]], 1)
        for k in range(20):
            pts = L @ np.stack([a[k], b[k], c[k]])
            dense = ((pts - p) ** 2).sum(1).min()
            assert d2[k] <= dense + 1e-12 and d2[k] >= dense - 2e-2 * np.sqrt(dense) - 1e-4
        q = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
        np.testing.assert_allclose(((q - p) ** 2).sum(1), d2, rtol=1e-12)
    # a point inside a triangle, slightly off its plane: the plane projection
    p = 0.2 * a[0] + 0.3 * b[0] + 0.5 * c[0]
    k, bary, h2 = _fast.project_on_triangles(p, a[:1], b[:1], c[:1])
    assert k == 0 and h2 < 1e-24
    np.testing.assert_allclose(bary, [0.2, 0.3, 0.5], atol=1e-12)
