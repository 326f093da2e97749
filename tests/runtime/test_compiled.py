"""The optional compiled path (runtime/_compiled.py, numba) against the numpy reference.

The compiled weights must return what the numpy fused kernel returns, decline the same
queries (next to a key, at rest, NaN, huge), and leave the public results unchanged, for
every width the hot-path tests use and for keys on the index orbits (N >= 256). The
compiled deformation window's one-pass sums must equal the numpy WindowSet's, and a
non-finite displacement must still be named. The per-call validation and whole frames with
the compiled path on are tested in test_hot_path.py. numba is in the test extra, so these
run in CI; the import error without it is checked by hiding the module.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

from ddenrich.runtime import BlendModel, Enricher, ExampleSet, _compiled

from .test_hot_path import _near_key_queries, _symmetrized


def _both(model, s, d):
    """(numpy fused weights or None, compiled fused weights or None, Enricher.weights numpy, compiled)."""
    shepard = model.blend == "shepard"
    previous = _compiled.use_compiled(False)
    try:
        ref = model._fused.weights(s, d, shepard)
        ref_public = Enricher(model).weights(s, d)
        _compiled.use_compiled(True)
        got = model._fused.weights(s, d, shepard)
        got_public = Enricher(model).weights(s, d)
    finally:
        _compiled.use_compiled(previous)
    return ref, got, ref_public, got_public


@pytest.mark.parametrize("metric", ["ncc", "ncc+magnitude"])
@pytest.mark.parametrize("blend", ["rbf", "shepard"])
@pytest.mark.parametrize("sigmas", [(0.3, 0.4), (0.02, 0.05), (1e-6, 1e-6), (1e-30, 0.3), (3e3, 1e4)])
def test_compiled_weights_equal_the_numpy_kernel(rng, syn, metric, blend, sigmas):
    """Same queries as the hot-path test (random, at keys, sharing a site or a deformation,
    next to a key, at rest): the compiled loop declines exactly where numpy does and agrees
    to 1e-12 (relative, atol 1e-300) elsewhere; the public weights agree the same way."""
    ex = syn.random_example_set(rng, n=10)
    de = ex.deformation.copy()
    de[4] = 0.0
    de[6] = de[5] * 2.0
    site = ex.site.copy()
    site[8] = site[7]
    ex = ExampleSet.from_arrays(site, de, ex.stamps, ex.masks)
    model = BlendModel.fit(ex, *sigmas, metric=metric, blend=blend, regularization=1e-3)
    # sigma_rho = 1e-30: every log weight away from a key is ~ -1e59 with a rounding of ~1e43
    # in either summation order, so which of the two keys sharing a site wins is rounding
    # (as in the hot-path test); there only the declines and the weights' range are compared.
    exact = sigmas[0] >= 0.02
    taken = 0
    for s, d in _near_key_queries(rng, ex):
        ref, got, ref_public, got_public = _both(model, s, d)
        assert (ref is None) == (got is None)
        if ref is not None:
            taken += 1
            if exact:
                np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-300)
        assert np.isfinite(got_public).all() and got_public.min() >= 0.0
        if blend == "shepard":
            assert abs(got_public.sum() - 1.0) < 1e-13
        else:
            assert got_public.max() <= 1.0
        if exact:
            np.testing.assert_allclose(got_public, ref_public, rtol=1e-12, atol=1e-300)
    if sigmas[0] > 1e-5:
        assert taken >= 20  # the compiled loop was exercised, not only its declines


@pytest.mark.parametrize("metric", ["ncc", "ncc+magnitude"])
def test_compiled_weights_on_the_index_orbits(rng, metric):
    """N = 300 symmetric keys (the fused matrix on 49 orbit columns): the compiled loop sums
    the query onto the orbits itself and matches the numpy kernel and the batch path."""
    site, de = _symmetrized(rng, 300)
    site *= 0.1
    model = BlendModel.fit(ExampleSet.from_arrays(site, de, rng.normal(size=(300, 3, 3, 3))), 0.3, 0.5,
                           metric=metric, blend="shepard", regularization=1e-3)
    assert model._fused.orbit_sums is not None
    S, D = rng.normal(size=(20, 40)) * 0.1, rng.normal(size=(20, 36))
    batch = model.weights(S, D)
    for k in range(20):
        ref, got, _, got_public = _both(model, S[k], D[k])
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(got_public, batch[k], rtol=1e-12, atol=1e-300)


def test_use_compiled_reports_the_previous_setting_and_a_missing_numba(monkeypatch):
    """use_compiled returns what was set before; without numba it names the extra."""
    previous = _compiled.use_compiled(False)
    try:
        assert _compiled.use_compiled(True) is False and _compiled.compiled_enabled()
        assert _compiled.use_compiled(False) is True and not _compiled.compiled_enabled()
        monkeypatch.setitem(_compiled._state, "kernel", None)
        monkeypatch.setitem(sys.modules, "numba", None)  # import numba -> ImportError
        assert not _compiled.available()
        with pytest.raises(ImportError, match=r"ddenrich\[compiled\]"):
            _compiled.use_compiled(True)
        assert not _compiled.compiled_enabled()
    finally:
        monkeypatch.undo()
        _compiled.use_compiled(previous)


@pytest.mark.parametrize("order", [1, 2])
def test_compiled_window_sums_equal_the_numpy_window(rng, order):
    """The one-pass window sums against the numpy WindowSet (single_window) on a random cloud
    with a cutoff that drops some candidates: the rest sums, the total and the descriptor
    (from_sums + evaluate_sums) agree to 1e-12; the window size is numpy's count; a NaN on a
    candidate row is reported as not finite."""
    from ddenrich.descriptors import prepare_window
    from ddenrich.descriptors._mls import WindowSet, single_window

    X = rng.uniform(-1.0, 1.0, size=(400, 3))
    V = rng.uniform(1e-3, 1e-2, 400)  # a point spacing below h (no resolution warning)
    U = 0.05 * rng.normal(size=(400, 3)) + np.array([3.0, -2.0, 1.0])  # a large translation too
    q, h, cutoff = np.array([0.1, -0.2, 0.05]), 0.3, 2.5
    rows = np.arange(0, 400, 2, dtype=np.int64)  # candidates: every other point
    previous = _compiled.use_compiled(True)
    try:
        window_sums, nearest_row = _compiled.window_kernels()
    finally:
        _compiled.use_compiled(previous)
    full, hermite, total, sums, ref, count, finite = window_sums(X, V, rows, q, U,
                                                                 _compiled.window_parameters(h, cutoff,
                                                                                             order))
    numpy_window, index = single_window(X[rows], V[rows], q, h, order, cutoff)
    assert finite and count == index.size and 0 < count < rows.size
    np.testing.assert_allclose(total, numpy_window.total[0], rtol=1e-12)
    np.testing.assert_allclose(full[:, 1:], numpy_window.rest_moments[0], rtol=1e-12, atol=1e-14 * abs(total))
    np.testing.assert_allclose(hermite, numpy_window.hermite_sums[0], rtol=1e-12, atol=1e-14 * abs(total))
    windows = WindowSet.from_sums(full, hermite, total, order)
    vectors, _, R, t, det = windows.evaluate_sums(sums[None], ref[None])
    mu, R_ref, det_ref, degenerate, t_ref = prepare_window(X[rows], V[rows], q, h, order,
                                                           cutoff=cutoff).evaluate(U[rows])
    assert not degenerate and windows.rank[0] == 3
    np.testing.assert_allclose(vectors[0], mu, rtol=1e-10, atol=1e-12 * np.abs(mu).max())
    np.testing.assert_allclose(R[0], R_ref, atol=1e-13)
    np.testing.assert_allclose(det[0], det_ref, rtol=1e-12)
    np.testing.assert_allclose(t[0] * h, t_ref, rtol=1e-12)
    bad = U.copy()
    bad[rows[-1], 1] = np.nan
    assert not window_sums(X, V, rows, q, bad, _compiled.window_parameters(h, cutoff, order))[-1]
    k, d2 = nearest_row(X, q, 1.0, 1e-12)
    dist = ((X - q) ** 2).sum(axis=1)
    assert k == int(np.argmin(dist)) and d2 == pytest.approx(dist.min(), rel=1e-14)  # no tie here


def test_compiled_frame_names_a_non_finite_displacement(slab, slab_examples):
    """A NaN in the displacement with the compiled path on: the frame falls back to numpy's
    check, which names the row."""
    ex, _ = slab_examples
    model = BlendModel.fit(ex, 0.05, 0.5, metric="ncc+magnitude", regularization=1e-6)
    bound = Enricher(model).bind(slab.points, slab.volumes, slab.surface_points, slab.surface_normals,
                                 slab.surface_triangles)
    p = np.array([0.5, 0.5, 0.0])
    u = np.zeros_like(slab.points)
    row = int(np.argmin(((slab.points - p) ** 2).sum(axis=1)))
    u[row, 0] = np.nan
    previous = _compiled.use_compiled(True)
    try:
        with pytest.raises(ValueError,
                           match=rf"displacement: expected finite values, got .* at displacement\[{row}\]"):
            bound.enrich(p, u)
    finally:
        _compiled.use_compiled(previous)
