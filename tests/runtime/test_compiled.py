"""The optional compiled weights (runtime/_compiled.py, numba) against the numpy reference.

The compiled loop must return what the numpy fused kernel returns, decline the same queries
(next to a key, at rest, NaN, huge), and leave the public results unchanged, for every width
the hot-path tests use and for keys on the index orbits (N >= 256). The per-call validation
with the compiled path on is tested in test_hot_path.py. numba is in the test
extra, so these run in CI; the import error without it is checked by hiding the module.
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
    model = BlendModel.fit(ExampleSet.from_arrays(site, de, rng.normal(size=(300, 3, 3, 3))), 0.3, 0.5, metric=metric,
                           blend="shepard", regularization=1e-3)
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
