"""The per-frame hot path against independent references (issue 12, part 3).

The single-query kernel (one fused gemv) against the batch kernel (the Gram expansions of
``ExampleKeys.sq_distances``), the top-k selection and the corner lookup against plain
formulas, the bind-time closest point against ``closest_on_triangles``, and a whole frame of
``BoundEnricher.enrich`` against the same frame assembled from the batch functions
(``deformation_descriptor`` over two contact points: LAPACK's 3 x 3 algebra, not the
single-window closed forms; ``stamping_frame``; batch weights; ``blend_stamp`` and
``sample_stamp``), to 1e-12.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from ddenrich.descriptors import (
    InvertedDeformationWarning,
    SiteDescriptor,
    deformation_descriptor,
    stamping_frame,
)
from ddenrich.runtime import BlendModel, Enricher, ExampleSet, sample_stamp, use_compiled
from ddenrich.runtime._stamps import bilinear_corners, border_taper
from ddenrich.runtime._surface import TriangleGeometry, closest_on_triangles, project_on_triangles


def _near_key_queries(rng, ex, count=40):
    """Random queries, queries at keys, sharing a key's site or deformation, next to a key,
    at rest and at a rest key."""
    n = ex.n
    out = [(rng.normal(size=ex.site.shape[1]) * 0.1, rng.normal(size=ex.deformation.shape[1]))
           for _ in range(count)]
    for j in range(n):
        s, d = ex.site[j], ex.deformation[j]
        out += [(s.copy(), d.copy()), (s.copy(), rng.normal(size=d.size)),
                (rng.normal(size=s.size) * 0.1, d.copy()), (s + 1e-9 * rng.normal(size=s.size),
                                                            d * (1 + 1e-9)), (s.copy(), 3.0 * d)]
    out += [(ex.site[0].copy(), np.zeros(ex.deformation.shape[1])), (rng.normal(size=ex.site.shape[1]) * 0.1,
                                                                     np.full(ex.deformation.shape[1], 1e-14))]
    return out


@pytest.mark.parametrize("metric", ["ncc", "ncc+magnitude"])
@pytest.mark.parametrize("blend", ["rbf", "shepard"])
@pytest.mark.parametrize("sigmas", [(0.3, 0.4), (0.02, 0.05), (1e-6, 1e-6), (1e-30, 0.3), (3e3, 1e4)])
def test_single_query_weights_equal_the_batch_kernel(rng, syn, metric, blend, sigmas):
    """The single-query log weights (the fused gemv where it applies) against the per-term
    single-query kernel (with the exact differences next to a key) to the rounding of the
    Gram expansion, ``1e-14 (a_rho (|rho_j|^2 + |rho|^2) + 4 a_u + |log w_j|)``, for widths from 1e-30 to
    1e4; and Enricher.weights against the batch path (K queries: ExampleKeys.sq_distances and
    log_weights) to 1e-12 where that rounding is below 1e-12 (sigma >= 0.02: at 1e-30 every
    log weight away from a key is ~ -1e59 with an absolute rounding of ~1e43, and which of two
    keys sharing a site the Shepard weights prefer is rounding in either path)."""
    ex = syn.random_example_set(rng, n=10)
    de = ex.deformation.copy()
    de[4] = 0.0  # an example at rest
    de[6] = de[5] * 2.0  # same direction, other amplitude
    site = ex.site.copy()
    site[8] = site[7]  # a press series: one site, two deformations
    ex = ExampleSet.from_arrays(site, de, ex.stamps, ex.masks)
    model = BlendModel.fit(ex, *sigmas, metric=metric, blend=blend, regularization=1e-3)
    en = Enricher(model)
    a_rho, a_u = 0.5 / sigmas[0] ** 2, 0.5 / sigmas[1] ** 2
    queries = _near_key_queries(rng, ex)
    batch = model.weights(np.array([s for s, _ in queries]), np.array([d for _, d in queries]))
    fused = 0
    for k, (s, d) in enumerate(queries):
        got = en.weights(s, d)
        assert np.isfinite(got).all() and got.min() >= 0.0
        if blend == "rbf":
            assert got.max() <= 1.0
        reference = model._log_kernel_one(s, d)
        logw = model._fused.log_weights(s, d)
        if logw is not None:
            fused += 1
            scale = a_rho * ((ex.site**2).sum(1) + s @ s) + 4 * a_u + np.abs(reference)
            np.testing.assert_array_less(np.abs(logw - reference), 1e-14 * scale)
        if sigmas[0] >= 0.02:
            np.testing.assert_allclose(got, batch[k], rtol=1e-12, atol=1e-300)
    if sigmas[0] > 1e-5:
        assert fused >= 20  # the random queries take the fused product (the test would not see it otherwise)


def test_fused_kernel_leaves_every_query_next_to_a_key_to_the_exact_path(rng, syn):
    """sigma -> 0 at a key: the Gram expansion's rounding (1e-16 / (2 sigma^2)) would decide
    the weight; the fused product hands such queries to the exact differences, and only the
    key's own example counts."""
    ex = syn.random_example_set(rng, n=8)
    model = BlendModel.fit(ex, 1e-12, 1e-12, regularization=1e-3)
    for j in range(ex.n):
        assert model._fused.log_weights(ex.site[j], ex.deformation[j]) is None
        np.testing.assert_array_equal(Enricher(model).weights(ex.site[j], ex.deformation[j]), np.eye(ex.n)[j])


@pytest.mark.parametrize("compiled", [False, True], ids=["numpy", "compiled"])
def test_single_query_validation_is_kept(rng, syn, compiled):
    """The cheap per-call checks still name the argument: NaN, huge, wrong length, dtype;
    with the compiled weights too (runtime/_compiled.py), whose good answer is numpy's."""
    model = BlendModel.fit(syn.random_example_set(rng, n=5), 0.3, 0.4)
    en = Enricher(model)
    s, d = rng.normal(size=40), rng.normal(size=36)
    reference = en.weights(s, d)
    previous = use_compiled(compiled)
    try:
        _check_validation(en, s, d)
        np.testing.assert_allclose(en.weights(s, d), reference, rtol=1e-12, atol=1e-300)
    finally:
        use_compiled(previous)


def _check_validation(en, s, d):
    for bad, match in ((np.full(40, np.nan), "site"), (np.full(40, 1e150), "site"), (np.zeros(39), "site")):
        with pytest.raises(ValueError, match=match):
            en.weights(bad, d)
    with pytest.raises(ValueError, match="deformation"):
        en.weights(s, np.r_[d[:-1], np.inf])
    with pytest.raises(TypeError, match="deformation"):
        en.weights(s, d.astype(complex))
    np.testing.assert_allclose(en.weights(s.astype(np.float32), d.astype(np.float32)),
                               en.weights(s.astype(np.float32).astype(float),
                                          d.astype(np.float32).astype(float)),
                               rtol=1e-15)


def test_top_k_selection_equals_sorting(rng):
    """select: the k largest by a full sort, plus every weight within 1e-6 of the k-th;
    any k of the largest when the k-th weight is 0; None for k >= N."""
    ex = ExampleSet.from_arrays(np.eye(30, 4), np.eye(30, 9), np.zeros((30, 2, 2, 3)))
    model = BlendModel.fit(ex, 1.0, 1.0, top_k=6)
    for trial in range(200):
        beta = rng.random(30) ** 3
        if trial % 4 == 1:
            beta[rng.integers(30, size=5)] = beta[rng.integers(30)]  # exact ties
        if trial % 4 == 2:
            beta[rng.random(30) < 0.9] = 0.0  # the k-th weight is 0
        kth = np.sort(beta)[-6]
        got = model.select(beta)
        if kth > 0:
            np.testing.assert_array_equal(got, np.flatnonzero(beta >= kth * (1 - 1e-6)))
        else:
            assert got.size == 6 and beta[got].min() >= beta[np.setdiff1d(np.arange(30), got)].max()
    assert BlendModel.fit(ex, 1.0, 1.0, top_k=30).select(rng.random(30)) is None


def test_bilinear_corners_equal_the_formula(rng):
    """Corner indices and weights against the bilinear formula point by point, on nodes,
    borders and outside the square."""
    for R, G in ((0.06, 48), (1.0, 2), (0.3, 13)):
        xy = rng.uniform(-1.2 * R, 1.2 * R, size=(400, 2))
        xy[:40] = rng.choice([-R, R, 0.0, R * (1 - 1e-16)], size=(40, 2))
        index, weight = bilinear_corners(R, G, xy)
        h = 2 * R / (G - 1)
        for (x, y), idx, w in zip(xy, index, weight):
            if not (-R <= x <= R and -R <= y <= R) or (x + R) / h > G - 1 or (y + R) / h > G - 1:
                np.testing.assert_array_equal(w, 0.0)
                continue
            i, j = min(int((x + R) / h), G - 2), min(int((y + R) / h), G - 2)
            s, t = (x + R) / h - i, (y + R) / h - j
            np.testing.assert_array_equal(idx, [i * G + j, i * G + j + 1, (i + 1) * G + j,
                                                (i + 1) * G + j + 1])
            np.testing.assert_allclose(w, [(1 - s) * (1 - t), (1 - s) * t, s * (1 - t), s * t], rtol=0,
                                       atol=1e-14)


@pytest.mark.parametrize("top_k", [3, None])
def test_corner_lookup_equals_the_blended_stamp_with_partial_masks(rng, syn, top_k):
    ex = syn.random_example_set(rng, n=7, G=10, mask_fraction=0.4)
    model = BlendModel.fit(ex, 0.5, 0.7, top_k=top_k)
    beta = model.weights(rng.normal(size=40) * 0.1, rng.normal(size=36))
    stamp, coverage = model.blend_stamp(beta)
    for K in (5, 60):  # 4K < G^2: the corners gathered; else the whole stamp blended first
        coords = rng.uniform(-0.55, 0.55, size=(K, 2))
        idx, wgt = bilinear_corners(ex.stamp_radius, 10, coords)
        np.testing.assert_allclose(model.sample(beta, idx, wgt),
                                   sample_stamp(stamp, ex.stamp_radius, coords, mask=coverage), rtol=1e-12,
                                   atol=1e-14)


def test_closest_point_from_bind_time_constants_equals_closest_on_triangles(rng):
    """TriangleGeometry.closest / nearest against closest_on_triangles + argmin and
    project_on_triangles, degenerate triangles and shared edges included."""
    pts = rng.normal(size=(60, 3))
    tris = rng.integers(0, 60, size=(80, 3))
    tris[5] = [3, 3, 7]  # a degenerate (zero-area) triangle
    tris[6] = [1, 2, 4]
    tris[7] = [2, 1, 9]  # shares the edge (1, 2) with triangle 6
    pts[11] = 0.5 * (pts[10] + pts[12])
    tris[8] = [10, 11, 12]  # collinear corners
    geo = TriangleGeometry(pts, tris)
    for trial in range(300):
        sub = np.sort(rng.choice(80, size=rng.integers(1, 25), replace=False))
        if trial < 20:
            sub = np.union1d(sub, [5, 6, 7, 8])
        p = rng.normal(size=3)
        if trial % 3 == 0:  # on a triangle, or on the shared edge
            k0 = sub[rng.integers(sub.size)]
            lam = rng.dirichlet([1, 1, 1]) if trial % 2 else np.array([0.3, 0.7, 0.0])
            p = lam @ pts[tris[k0]]
        d2, bary = closest_on_triangles(p, pts[tris[sub, 0]], pts[tris[sub, 1]], pts[tris[sub, 2]])
        k_ref = int(np.argmin(d2))
        k, b, dist2 = geo.closest(p, sub)
        q, q_ref = b @ pts[tris[sub[k]]], bary[k_ref] @ pts[tris[sub[k_ref]]]
        np.testing.assert_allclose(dist2, d2[k_ref], rtol=1e-10, atol=1e-24)
        np.testing.assert_allclose(q, q_ref, rtol=0, atol=1e-12)
        if sub.size == 1 or np.sort(d2)[1] - d2[k_ref] > 1e-9:  # no tie between triangles: the same one
            assert k == k_ref
            np.testing.assert_allclose(b, bary[k_ref], rtol=0, atol=1e-12)
        # nearest: the plane projection onto the "incident" subset first
        incident = np.arange(0, sub.size, 2)
        k2, b2, h2, projected = geo.nearest(p, sub, incident, 1e-20)
        kp, bp, hp = project_on_triangles(p, *(pts[tris[sub[incident], c]] for c in range(3)))
        if kp is not None and hp <= 1e-20:
            assert projected and sub[k2] == sub[incident[kp]]
            np.testing.assert_allclose(b2, bp, rtol=0, atol=1e-12)
        else:
            assert not projected and k2 == k
            np.testing.assert_allclose(b2, b, rtol=0, atol=0)


def _reference_frame(model, bound, slab, p, u):
    """One enrich frame from the batch functions (module docstring)."""
    P, N, tri = slab.surface_points, slab.surface_normals, slab.surface_triangles
    d2, bary = closest_on_triangles(p, P[tri[:, 0]], P[tri[:, 1]], P[tri[:, 2]])
    k = int(np.argmin(d2))
    q = bary[k] @ P[tri[k]]
    site_vec = bary[k] @ bound.site_world[tri[k]]
    n = bary[k] @ N[tri[k]]
    n /= np.linalg.norm(n)
    far = np.array([0.5, 0.5, -0.2])  # a second contact inside the slab: the batch (LAPACK) arithmetic
    mu = deformation_descriptor(slab.points, slab.volumes, u, np.stack([q, far]), model.h,
                                order=model.deformation_order)[0]
    site = SiteDescriptor.from_vector(site_vec, model.site_order, model.h)
    B = stamping_frame(n, site, mu)
    s_q, d_q = site.in_frame(B).vector, mu.in_frame(B).vector
    a = np.linalg.norm(d_q)
    weighed = (d_q * (model.load_floor / a) if model.load_scaling != "none" and 0 < a < model.load_floor
               else d_q)
    beta = model.weights(s_q[None], weighed[None])[0]
    stamp, coverage = model.blend_stamp(beta)
    stamp = stamp * _reference_load_scale(model, beta, d_q)
    local = (P - q) @ B
    R = model.stamp_radius
    keep = (np.abs(local) <= R).all(axis=1) & (N @ B[:, 2] > 1e-6)
    offsets = np.zeros_like(P)
    # docs/METHOD.md §8.4
    depth = border_taper(local[keep, 2], R, model.descriptor.get("taper", 0.2))[:, None]
    offsets[keep] = depth * (sample_stamp(stamp, R, local[keep, :2], mask=coverage) @ (mu.R @ B).T)
    return offsets, beta, B, mu.R, q


def _reference_load_scale(model, beta, d_q):
    """docs/METHOD.md §7.7 written out: |mu_q| over the |beta|-weighted mean |mu_j| of the
    selected examples, clipped to [0, s_max] (1 without scaling); beta of the query weighed
    at the load floor when it lies below."""
    if model.load_scaling == "none":
        return 1.0
    idx = model.select(beta)
    idx = np.arange(model.n) if idx is None else idx
    b = np.abs(beta[idx])
    m = b @ np.linalg.norm(model.keys.deformation[idx], axis=1) / b.sum()
    return min(np.linalg.norm(d_q) / m, 1.0 if model.load_scaling == "below" else model.load_scale_max)


@pytest.mark.parametrize("metric", ["ncc", "ncc+magnitude"])
@pytest.mark.parametrize("load_scaling", ["none", "below", "linear"])
def test_frame_equals_the_batch_functions(slab, slab_examples, syn, rng, metric, load_scaling, path):
    """A whole frame (contacts on and just off the surface, dents with drags) equals the
    reference assembled from the batch functions (weights to 1e-12, offsets to 1e-11 of their
    largest: the rbf coefficients of regularization 1e-6 amplify the weights' rounding, up to
    4e-13, to 1.2e-12 of the offsets with numpy's SSE-only kernels and OpenBLAS's Prescott
    ones), with top-k and with partial masks; on the numpy and the compiled path."""
    ex, _ = slab_examples
    masks = ex.masks.copy()
    masks[::3, :4] = False
    ex = ExampleSet.from_arrays(ex.site, ex.deformation, ex.stamps * masks[..., None], masks,
                                stamp_radius=ex.stamp_radius, h=ex.h, site_order=ex.site_order,
                                deformation_order=ex.deformation_order)
    model = BlendModel.fit(ex, 0.05, 0.5, metric=metric, regularization=1e-6, top_k=5,
                           load_scaling=load_scaling)
    bound = Enricher(model).bind(slab.points, slab.volumes, slab.surface_points, slab.surface_normals,
                                 slab.surface_triangles)
    for trial in range(10):
        p = np.array([rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.8), 0.0 if trial % 2 else 0.01])
        u = syn.dent(slab.points, p, rng.uniform(0.005, 0.03), rng.uniform(0.06, 0.14),
                     rng.uniform(-0.02, 0.02, size=2))
        res = bound.enrich(p, u)
        if path:  # the frame took the compiled window (not its numpy fallback)
            assert bound._compiled_window(bound.window.row(res.contact_vertex), res.contact_point,
                                          u) is not None
        offsets, beta, B, R, q = _reference_frame(model, bound, slab, p, u)
        scale = np.abs(offsets).max()
        assert scale > 0
        np.testing.assert_allclose(res.offsets, offsets, rtol=0, atol=1e-11 * scale)
        np.testing.assert_allclose(res.weights, beta, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(res.frame, B, rtol=0, atol=1e-13)
        np.testing.assert_allclose(res.rotation, R, rtol=0, atol=1e-13)
        np.testing.assert_allclose(res.contact_point, q, rtol=0, atol=1e-14)


def test_inverted_frame_warns_and_equals_the_batch_functions(slab, slab_examples, path):
    """det F <= 0 at the contact: the frame goes through the descriptor (its warning) and
    equals the batch path (fast=False); the compiled window hands it to numpy."""
    ex, _ = slab_examples
    model = BlendModel.fit(ex, 0.05, 0.5, metric="ncc+magnitude", regularization=1e-6)
    args = (slab.points, slab.volumes, slab.surface_points, slab.surface_normals, slab.surface_triangles)
    fast, ref = Enricher(model).bind(*args), Enricher(model).bind(*args, fast=False)
    p = np.array([0.5, 0.5, 0.0])
    u = np.zeros_like(slab.points)
    u[:, 2] = -2.0 * slab.points[:, 2]  # z -> -z: F = diag(1, 1, -1)
    with pytest.warns(InvertedDeformationWarning):
        a = fast.enrich(p, u)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InvertedDeformationWarning)
        b = ref.enrich(p, u)
    assert a.inverted and b.inverted and a.rule == b.rule
    np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-13)
    np.testing.assert_allclose(a.offsets, b.offsets, rtol=0, atol=1e-12 * max(np.abs(b.offsets).max(),
                                                                              1e-300))


def _symmetrized(rng, n, site_order=3, deformation_order=2):
    """Random keys with the descriptors' index symmetry (site moments symmetric, deformation
    moments symmetric in all but the first index), as sums over the index permutations."""
    import itertools

    def sym(t, free):
        axes = list(range(t.ndim))
        perms = list(itertools.permutations(axes[1 + free:]))
        return sum(np.transpose(t, axes[:1 + free] + list(p)) for p in perms) / len(perms)

    site = [rng.normal(size=(n,))] + [sym(rng.normal(size=(n,) + (3,) * k), 0)
                                      for k in range(1, site_order + 1)]
    de = [sym(rng.normal(size=(n,) + (3,) * (k + 1)), 1) for k in range(1, deformation_order + 1)]
    return np.concatenate([a.reshape(n, -1) for a in site], 1), np.concatenate([a.reshape(n, -1) for a in de],
                                                                               1)


@pytest.mark.parametrize("metric", ["ncc", "ncc+magnitude"])
def test_orbit_compressed_kernel_equals_the_full_one(rng, metric):
    """N >= 256 keys with the descriptors' symmetry: the kernel on their index orbits (49 of
    78 columns) equals the per-term kernel and the batch path; keys without it (random
    arrays) are not compressed."""
    site, de = _symmetrized(rng, 300)
    site *= 0.1
    stamps = rng.normal(size=(300, 3, 3, 3))
    model = BlendModel.fit(ExampleSet.from_arrays(site, de, stamps), 0.3, 0.5, metric=metric,
                           regularization=1e-3)
    assert model._fused.orbit_sums is not None and model._fused.matrix.shape[1] == 49
    S = rng.normal(size=(30, 40)) * 0.1  # arbitrary (unsymmetric) queries
    D = rng.normal(size=(30, 36))
    S[:5], D[:5] = site[:5], de[:5] * 2.0  # at keys' sites, same direction
    batch = model.weights(S, D)
    for k in range(30):
        np.testing.assert_allclose(Enricher(model).weights(S[k], D[k]), batch[k], rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(Enricher(model).weights(S[k], D[k]), np.exp(model._log_kernel_one(S[k],
                                                                                                     D[k])),
                                   rtol=1e-12, atol=1e-300)
    plain = BlendModel.fit(ExampleSet.from_arrays(rng.normal(size=(300, 40)), de, stamps), 0.3, 0.5,
                           metric=metric, regularization=1e-3)
    assert plain._fused.orbit_sums is None and plain._fused.matrix.shape[1] == 78


def test_site_order_zero_frame_equals_the_batch_functions(slab, slab_examples, syn, path):
    """A model of site order 0 (rho_0 only, no rho_1 for the frame's site rule) enriches on
    the fast path as on the batch path (fast=False), where the blended frame takes no site
    direction; it raised a shape error on the fast path."""
    ex, _ = slab_examples
    ex0 = ExampleSet.from_arrays(ex.site[:, :1], ex.deformation, ex.stamps, ex.masks,
                                 stamp_radius=ex.stamp_radius, h=ex.h, site_order=0,
                                 deformation_order=ex.deformation_order)
    model = BlendModel.fit(ex0, 0.05, 0.5, metric="ncc+magnitude", regularization=1e-6)
    model = dataclasses.replace(model, descriptor={**model.descriptor, "frame_mode": "blend"})
    args = (slab.points, slab.volumes, slab.surface_points, slab.surface_normals, slab.surface_triangles)
    fast, ref = Enricher(model).bind(*args), Enricher(model).bind(*args, fast=False)
    p = np.array([0.4, 0.6, 0.0])
    u = syn.dent(slab.points, p, 0.02, 0.1, np.array([0.01, 0.0]))
    a, b = fast.enrich(p, u), ref.enrich(p, u)
    assert a.rule == b.rule and np.abs(b.offsets).max() > 0
    np.testing.assert_allclose(a.frame, b.frame, rtol=0, atol=1e-13)
    np.testing.assert_allclose(a.offsets, b.offsets, rtol=0, atol=1e-11 * np.abs(b.offsets).max())
