"""Bind-time geometry: neighbour lists per cell and the two-ring of triangles."""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.runtime._surface import (
    CellLists,
    TriangleGeometry,
    closest_on_triangles,
    project_on_triangles,
    radius_neighbours,
    two_ring_triangles,
    vertex_triangles,
)


def test_radius_neighbours_equal_brute_force(rng):
    P, Q = rng.uniform(size=(200, 3)), rng.uniform(size=(50, 3))
    nb = radius_neighbours(Q, P, 0.2)
    d = np.linalg.norm(Q[:, None] - P[None], axis=2)
    for i in range(50):
        np.testing.assert_array_equal(nb.row(i), np.flatnonzero(d[i] <= 0.2))


def test_cell_lists_hold_every_neighbour_of_points_near_a_source(rng):
    S, T = rng.uniform(size=(300, 3)), rng.uniform(size=(400, 3))
    radius, reach = 0.15, 0.03
    cells = CellLists(S, T, radius + reach, 0.05)
    for _ in range(200):
        v = rng.integers(300)
        q = S[v] + rng.normal(size=3) * reach / 3
        if np.linalg.norm(q - S[v]) > reach:
            continue
        need = np.flatnonzero(np.linalg.norm(T - q, axis=1) <= radius)
        assert set(need) <= set(cells.row(v))


def test_two_ring_equals_a_loop(syn):
    slab = syn.slab(divisions=(5, 4, 2))
    tri, S = slab.surface_triangles, slab.surface_points.shape[0]
    got = two_ring_triangles(tri, S)
    inc = vertex_triangles(tri, S)
    for v in range(S):
        ring = set(tri[inc.row(v)].ravel()) | {v}
        expect = sorted(set(np.concatenate([inc.row(u) for u in ring])))
        np.testing.assert_array_equal(got.row(v), expect)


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
    k, bary, h2 = project_on_triangles(p, a[:1], b[:1], c[:1])
    assert k == 0 and h2 < 1e-24
    np.testing.assert_allclose(bary, [0.2, 0.3, 0.5], atol=1e-12)
    # the bind-time form of the same projection
    points = np.concatenate([a, b, c])
    tris = np.arange(60).reshape(3, 20).T
    geo = TriangleGeometry(points, tris)
    n = np.cross(b[0] - a[0], c[0] - a[0])
    k, bary2, h2 = geo.project(p + 1e-3 * n / np.linalg.norm(n), np.array([0]))
    assert k == 0 and h2 == pytest.approx(1e-6, rel=1e-9)
    np.testing.assert_allclose(bary2, [0.2, 0.3, 0.5], atol=1e-12)
