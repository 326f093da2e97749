"""Bind-time geometry: neighbour lists per cell and the two-ring of triangles."""

from __future__ import annotations

import numpy as np

from ddenrich.runtime._surface import CellLists, radius_neighbours, two_ring_triangles, vertex_triangles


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
