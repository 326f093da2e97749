"""The runtime's tie rules (docs/METHOD.md §5.7) at exact ties and at ties perturbed by
+-1e-15 relative (both sides of the rounding), on the numpy, batch (``fast=False``) and
compiled paths: the top-k selection, the contact's nearest vertex and triangle, and a whole
frame at an inverted and at a singular F.

The expected winners are written out from the documented rules (the lowest index, the
first triangle, R = I for F = diag(1, 1, -1)); just beyond each tolerance the other
candidate must win, so a rule that ignored the tie would fail.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from ddenrich.descriptors import InvertedDeformationWarning
from ddenrich.descriptors._ties import first_nearest
from ddenrich.runtime import BlendModel, Enricher, ExampleSet
from ddenrich.runtime._surface import (
    TriangleGeometry,
    closest_on_triangles,
    coordinate_scale,
    project_on_triangles,
)

SIDES = [0.0, 1e-15, -1e-15]
SIDE_IDS = ["exact", "plus", "minus"]


def _select_model(top_k):
    ex = ExampleSet.from_arrays(np.eye(30, 4), np.eye(30, 9), np.zeros((30, 2, 2, 3)))
    return BlendModel.fit(ex, 1.0, 1.0, top_k=top_k)


def test_top_k_with_a_zero_kth_weight_takes_the_positive_and_the_lowest_index_zeros():
    model = _select_model(6)
    beta = np.zeros(30)
    beta[[4, 17, 25]] = [0.3, 0.1, 0.2]
    np.testing.assert_array_equal(model.select(beta), [0, 1, 2, 4, 17, 25])
    beta[[0, 1]] = 0.05  # five positive: one zero, the lowest
    np.testing.assert_array_equal(model.select(beta), [0, 1, 2, 4, 17, 25])
    beta[2] = 0.01  # six positive: the k-th is positive
    np.testing.assert_array_equal(model.select(beta), [0, 1, 2, 4, 17, 25])


@pytest.mark.parametrize("side", SIDES, ids=SIDE_IDS)
def test_top_k_keeps_every_weight_tied_with_the_kth(side):
    model = _select_model(6)
    beta = np.full(30, 0.1)
    beta[[1, 2, 5, 7]] = 0.9
    beta[[3, 9, 20]] = [0.7, 0.7 * (1 + side), 0.7 * (1 - side)]  # the 5th-7th largest tie
    np.testing.assert_array_equal(model.select(beta), [1, 2, 3, 5, 7, 9, 20])
    beta[20] = 0.7 * (1 - 2e-6)  # beyond the 1e-6 tie tolerance: the 7th is left out
    np.testing.assert_array_equal(model.select(beta), [1, 2, 3, 5, 7, 9])


# -- the contact's nearest vertex ---------------------------------------------------------


def _edge_on_top(slab):
    """Two top-face vertices one spacing apart along x near the middle (i < j or i > j)."""
    P = slab.surface_points
    top = np.flatnonzero(np.abs(P[:, 2]) < 1e-12)
    i = int(top[np.argmin(np.linalg.norm(P[top] - [0.5, 0.5, 0.0], axis=1))])
    step = np.sort(np.unique(np.round(P[top, 0], 12)))
    dx = float(step[1] - step[0])
    j = int(top[np.argmin(np.linalg.norm(P[top] - (P[i] + [dx, 0.0, 0.0]), axis=1))])
    assert np.linalg.norm(P[j] - P[i]) == pytest.approx(dx, rel=1e-12)
    return i, j


@pytest.mark.parametrize("side", SIDES, ids=SIDE_IDS)
@pytest.mark.parametrize("triangles", [True, False], ids=["triangles", "vertices"])
def test_contact_between_two_vertices_goes_to_the_lower_index(slab, slab_examples, path, side, triangles):
    """A contact at the middle of an edge, moved along it by 1e-15 relative either way: both
    vertices tie and the lower index is the contact vertex on every path; 1e-9 of the edge
    towards the higher index, that one."""
    ex, _ = slab_examples
    model = BlendModel.fit(ex, 0.05, 0.5, regularization=1e-6)
    i, j = _edge_on_top(slab)
    low, high = min(i, j), max(i, j)
    P = slab.surface_points
    mid = 0.5 * (P[i] + P[j])
    along = (P[high] - P[low]) / np.linalg.norm(P[high] - P[low])
    args = (slab.points, slab.volumes, P, slab.surface_normals, slab.surface_triangles if triangles else None)
    u = np.zeros_like(slab.points)
    for fast in (True, False):
        bound = Enricher(model).bind(*args, fast=fast)
        assert bound.enrich(mid + side * np.abs(mid).max() * along, u).contact_vertex == low
        assert bound.enrich(mid + 1e-9 * np.linalg.norm(P[high] - P[low]) * along, u).contact_vertex == high


# -- the contact's triangle ---------------------------------------------------------------



def _moved(X):
    """X rotated (0.4 rad about x, then 0.7 about z) and translated by (0.3, 0.7, 0.1): a
    rigid motion keeps every tie exact and gives each triangle's arithmetic its own rounding."""
    c, s, c2, s2 = np.cos(0.7), np.sin(0.7), np.cos(0.4), np.sin(0.4)
    Q = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.array([[1.0, 0, 0], [0, c2, -s2],
                                                                           [0, s2, c2]])
    return np.asarray(X, dtype=float) @ Q.T + np.array([0.3, 0.7, 0.1])


#: Two triangles sharing the edge (0, 1), on the x axis before _moved: a ridge sloping down
#: to +y and -y, and the same two in one plane.
RIDGE = _moved([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 1.0, -0.5], [0.5, -1.0, -0.5]])
FLAT = _moved([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 1.0, 0.0], [0.5, -1.0, 0.0]])


#: The two triangles, the second listing the shared edge the other way round (so that its
#: distances carry other rounding).
TRIANGLES = np.array([[0, 1, 2], [1, 0, 3]])
#: Points along the shared edge (its x).
ALONG = np.linspace(0.05, 0.95, 19)


@pytest.mark.parametrize("side", SIDES, ids=SIDE_IDS)
@pytest.mark.parametrize("order", [(0, 1), (1, 0)], ids=["plus_y_first", "minus_y_first"])
def test_point_over_a_ridge_goes_to_the_first_triangle(side, order):
    """p above the ridge ((x, 0, 0.3) before _moved), moved in y by 1e-15 relative: both triangles' closest
    point is the shared edge's (x, 0, 0), a tie that rounding would decide; the first listed
    wins on the batch path (closest_on_triangles + first_nearest) and the runtime's
    (TriangleGeometry.closest and .nearest); p at y = 0.2 projects inside the +y triangle,
    which wins in either order."""
    tris = TRIANGLES[list(order)]
    geo = TriangleGeometry(RIDGE, tris)
    every = np.arange(2)
    a, b, c = (RIDGE[tris[:, k]] for k in range(3))
    cases = [(_moved([x, 0.3 * side, 0.3]), 0, True) for x in ALONG] + [(_moved([0.5, 0.2, 0.3]),
                                                                         order.index(0), False)]
    for p, winner, tie in cases:
        d2, bary = closest_on_triangles(p, a, b, c)
        k_batch = first_nearest(d2, coordinate_scale(p, a, b, c))
        k, lam, _ = geo.closest(p, every)
        k2, lam2, _, projected = geo.nearest(p, every, np.zeros(0, dtype=np.int64), 1e-20)
        assert k_batch == k == k2 == winner and not projected
        if tie:  # the shared edge's point: x along the edge (0, 1)
            x = (p - RIDGE[0]) @ (RIDGE[1] - RIDGE[0])
            for weights, t in ((bary[k_batch], tris[k_batch]), (lam, tris[k]), (lam2, tris[k2])):
                np.testing.assert_allclose(weights @ RIDGE[t], RIDGE[0] + x * (RIDGE[1] - RIDGE[0]),
                                           atol=1e-14)


@pytest.mark.parametrize("side", SIDES, ids=SIDE_IDS)
@pytest.mark.parametrize("order", [(0, 1), (1, 0)], ids=["plus_y_first", "minus_y_first"])
def test_projection_onto_coplanar_triangles_at_a_shared_edge_goes_to_the_first(side, order):
    """p = (x, +-1e-15 relative, 0.3) (before _moved) over the shared edge of two coplanar triangles: it
    projects inside both (barycentric tolerance 1e-12) at the same height, a tie; the first
    listed wins (project_on_triangles, TriangleGeometry.project and .nearest); at y = 0.2
    only the +y triangle contains the projection."""
    tris = TRIANGLES[list(order)]
    geo = TriangleGeometry(FLAT, tris)
    every = np.arange(2)
    cases = [(_moved([x, 0.3 * side, 0.3]), 0) for x in ALONG] + [(_moved([0.5, 0.2, 0.3]), order.index(0))]
    for p, winner in cases:
        k_batch, _, h2 = project_on_triangles(p, *(FLAT[tris[:, k]] for k in range(3)))
        k, _, _ = geo.project(p, every)
        k2, _, _, projected = geo.nearest(p, every, every, 1.0)
        assert k_batch == k == k2 == winner and projected
        assert h2 == pytest.approx(0.09, rel=1e-12)


# -- a whole frame at an inverted or singular F ------------------------------------------


def _both_paths(slab, slab_examples, u):
    ex, _ = slab_examples
    model = BlendModel.fit(ex, 0.05, 0.5, metric="ncc+magnitude", regularization=1e-6)
    args = (slab.points, slab.volumes, slab.surface_points, slab.surface_normals, slab.surface_triangles)
    p = np.array([0.5, 0.5, 0.0])
    with pytest.warns(InvertedDeformationWarning):
        a = Enricher(model).bind(*args).enrich(p, u)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InvertedDeformationWarning)
        b = Enricher(model).bind(*args, fast=False).enrich(p, u)
    return a, b


@pytest.mark.parametrize("side", SIDES, ids=SIDE_IDS)
@pytest.mark.parametrize("f_zz", [-1.0, 0.0], ids=["inverted", "singular"])
def test_inverted_and_singular_frames_follow_the_tie_rule_on_every_path(slab, slab_examples, path, side,
                                                                        f_zz):
    """u_z = (f_zz (1 + side) - 1 -+ side) z: F = diag(1, 1, -1) (three tied singular values)
    or diag(1, 1, ~1e-15) (det F rounding-sized): inverted on the fast, batch and compiled
    paths, R = I (the proper rotation nearest the identity; for the singular F the only one
    nearest), the same rule (the site and the deformation are isotropic about the normal:
    "reference") and the same offsets."""
    u = np.zeros_like(slab.points)
    u[:, 2] = (f_zz * (1 + side) - 1.0 + (side if f_zz == 0.0 else 0.0)) * slab.points[:, 2]
    a, b = _both_paths(slab, slab_examples, u)
    assert a.inverted and b.inverted
    assert a.rule == b.rule == "reference"
    np.testing.assert_allclose(a.rotation, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(b.rotation, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(a.frame, b.frame, atol=1e-12)
    np.testing.assert_allclose(a.offsets, b.offsets, rtol=0, atol=1e-12 * max(np.abs(b.offsets).max(),
                                                                              1e-300))
