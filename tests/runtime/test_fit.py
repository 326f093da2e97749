"""Kernel widths by leave-one-out: Rippa's closed form against the brute-force loop."""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.runtime import (
    BlendModel,
    EmptyExampleSetError,
    ExampleSet,
    KernelWidths,
    NotFittedError,
    loo_errors,
    loo_residuals,
)
from ddenrich.runtime._kernel import ExampleKeys
from ddenrich.runtime._loo import MaskedResiduals


def _numpy_loo(ex: ExampleSet, sr, su, lam, metric, blend, groups=None):
    """Independent reference: for each i, solve the system of the examples left (all but i,
    or all outside i's group) with numpy.linalg.solve."""
    keys = ExampleKeys.build(ex.site, ex.deformation, metric)
    drho2, du2 = keys.pairwise_sq_distances()
    Phi = np.exp(-drho2 / (2 * sr**2) - du2 / (2 * su**2))
    Y = ex.stamps.reshape(ex.n, -1)
    E = np.empty_like(Y)
    for i in range(ex.n):
        o = np.flatnonzero(np.arange(ex.n) != i if groups is None else np.asarray(groups) != groups[i])
        if blend == "rbf":
            c = np.linalg.solve(Phi[np.ix_(o, o)] + lam * np.eye(o.size), Y[o])
            E[i] = Y[i] - Phi[i, o] @ c
        else:
            w = Phi[i, o] / Phi[i, o].sum()
            E[i] = Y[i] - w @ Y[o]
    E = E.reshape(ex.stamps.shape) * ex.masks[..., None]
    return E


@pytest.mark.parametrize("metric", ["ncc", "ncc+magnitude"])
@pytest.mark.parametrize("blend", ["rbf", "shepard"])
@pytest.mark.parametrize("lam", [0.0, 1e-6, 0.1])
def test_rippa_equals_brute_force_and_numpy_reference(rng, syn, metric, blend, lam):
    ex = syn.random_example_set(rng, n=11)
    sr, su = 0.3, 0.5
    rippa = loo_residuals(ex, sr, su, blend=blend, metric=metric, regularization=lam)
    brute = loo_residuals(ex, sr, su, blend=blend, metric=metric, regularization=lam, method="brute")
    ref = _numpy_loo(ex, sr, su, lam, metric, blend)
    scale = np.abs(ref).max()
    np.testing.assert_allclose(rippa, brute, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(rippa, ref, rtol=0, atol=1e-10 * scale)


def test_rippa_equals_brute_force_on_the_slab_examples(slab_examples):
    ex, _ = slab_examples
    for sr, su in ((0.01, 0.2), (0.05, 1.0)):
        a = loo_residuals(ex, sr, su, metric="ncc+magnitude", regularization=1e-10)
        b = loo_residuals(ex, sr, su, metric="ncc+magnitude", regularization=1e-10, method="brute")
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * np.abs(b).max())


@pytest.mark.parametrize("blend", ["rbf", "shepard"])
def test_error_grid_equals_brute_force(rng, syn, blend):
    ex = syn.random_example_set(rng, n=9)
    gr, gu = np.geomspace(0.05, 5, 4), np.geomspace(0.1, 3, 3)
    a = loo_errors(ex, gr, gu, blend=blend)
    b = loo_errors(ex, gr, gu, blend=blend, method="brute")
    assert a.shape == (4, 3)
    np.testing.assert_allclose(a, b, rtol=1e-10)


def test_masked_rms_definition(rng, syn):
    """RMS = sqrt(sum over covered nodes of |error vector|^2 / number of covered nodes)."""
    ex = syn.random_example_set(rng, n=8, mask_fraction=0.5)
    E = loo_residuals(ex, 0.4, 0.6)
    expect = np.sqrt((E**2).sum() / ex.masks.sum())
    assert loo_errors(ex, [0.4], [0.6])[0, 0] == pytest.approx(expect, rel=1e-12)


@pytest.mark.parametrize("masks", ["random", "shared", "none"])
def test_compressed_residual_sums_equal_the_direct_ones(rng, masks):
    n, G = 10, 7
    st = rng.normal(size=(n, G, G, 3))
    if masks == "random":
        mk = rng.random((n, G, G)) > 0.4
    elif masks == "shared":
        mk = np.broadcast_to(rng.random((G, G)) > 0.3, (n, G, G)).copy()
    else:
        mk = np.ones((n, G, G), bool)
    st = st * mk[..., None]
    res = MaskedResiduals(st, mk)
    B = rng.normal(size=(n, n)) * 10.0 ** rng.uniform(-3, 3, size=(n, 1))
    E = (B @ st.reshape(n, -1)).reshape(st.shape) * mk[..., None]
    np.testing.assert_allclose(res.sse(B), (E**2).sum(axis=(1, 2, 3)), rtol=1e-12)
    if masks == "shared":
        assert len(res.groups) == 1  # one group of nodes: columns compressed to N


def test_kernel_widths_estimator_contract(rng, syn):
    ex = syn.random_example_set(rng, n=10)
    kw = KernelWidths(grid=6, sigma_rho=(0.01, 10), sigma_u=(0.05, 5), top_k=4)
    assert kw.get_params()["grid"] == 6 and not hasattr(kw, "sigma_rho_")
    with pytest.raises(NotFittedError):
        kw._check_fitted()
    assert kw.fit(ex) is kw
    assert kw.loo_errors_.shape == (6, 6)
    np.testing.assert_allclose(kw.grid_rho_, np.geomspace(0.01, 10, 6))
    a, b = np.unravel_index(np.argmin(kw.scores_), (6, 6))
    assert (kw.sigma_rho_, kw.sigma_u_) == (kw.grid_rho_[a], kw.grid_u_[b])
    assert kw.loo_error_ == kw.loo_errors_[a, b]
    assert kw.model_.sigma_rho == kw.sigma_rho_ and kw.model_.top_k == 4
    assert np.isfinite(kw.top_k_error_) and kw.n_examples_ == 10
    np.testing.assert_array_equal(kw.model_.extra["loo_errors"], kw.loo_errors_)
    brute = KernelWidths(grid=6, sigma_rho=(0.01, 10), sigma_u=(0.05, 5), method="brute").fit(ex)
    np.testing.assert_allclose(brute.loo_errors_, kw.loo_errors_, rtol=1e-10)


def test_widths_recovered_on_a_smooth_problem(rng):
    """Stamps that are a smooth function of the site key: the LOO minimum is interior and
    far below the sigma -> 0 end (where nothing is predicted)."""
    t = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    site = np.stack([np.ones_like(t), np.cos(t), np.sin(t), 0.5 * np.cos(2 * t)], axis=1) * 0.1
    de = np.tile(np.arange(9.0) + 1, (t.size, 1))
    phi = np.linspace(-1, 1, 5)
    stamps = np.sin(t)[:, None, None, None] * phi[None, :, None, None] * np.ones((1, 5, 5, 3))
    stamps += np.cos(2 * t)[:, None, None, None] * phi[None, None, :, None]
    ex = ExampleSet.from_arrays(site, de, stamps)
    # top_k=None: the full blend, so the score is the leave-one-out error itself
    kw = KernelWidths(grid=21, sigma_rho=(1e-4, 10), sigma_u=(0.1, 1), top_k=None).fit(ex)
    np.testing.assert_array_equal(kw.scores_, kw.loo_errors_)
    errors = kw.loo_errors_.min(axis=1)
    assert 0 < np.argmin(errors) < 20
    assert kw.loo_error_ < 1e-3 * errors[0]
    assert kw.loo_error_ < errors[-1]


@pytest.mark.parametrize("blend", ["rbf", "shepard"])
def test_runtime_score_adds_the_top_k_truncation_at_the_keys(rng, syn, blend):
    """score="runtime" = LOO + the masked RMS of (top-k blend - full blend) at the keys, the
    latter equal to querying the folded models through the run-time path."""
    ex = syn.random_example_set(rng, n=14, mask_fraction=0.3)
    kw = KernelWidths(grid=4, sigma_rho=(0.05, 5), sigma_u=(0.1, 3), top_k=5, blend=blend).fit(ex)
    np.testing.assert_allclose(kw.scores_, kw.loo_errors_ + kw.truncation_errors_, rtol=1e-15)
    a, b = np.unravel_index(np.argmin(kw.scores_), kw.scores_.shape)
    assert (kw.sigma_rho_, kw.sigma_u_) == (kw.grid_rho_[a], kw.grid_u_[b])
    for i, j in ((0, 0), (3, 2), (a, b)):
        model = BlendModel.fit(ex, kw.grid_rho_[i], kw.grid_u_[j], blend=blend,
                               regularization=kw.regularization_grid_[i, j], top_k=5)
        sq = 0.0
        for e in range(ex.n):
            beta = model.weights(ex.site[e], ex.deformation[e])
            diff = model.blend_stamp(beta)[0] - (beta @ model._flat).reshape(ex.stamps.shape[1:])
            sq += float((diff[ex.masks[e]] ** 2).sum())
        assert kw.truncation_errors_[i, j] == pytest.approx(np.sqrt(sq / ex.masks.sum()), rel=1e-8, abs=1e-14)
    loo = KernelWidths(grid=4, sigma_rho=(0.05, 5), sigma_u=(0.1, 3), top_k=5, blend=blend,
                       score="loo").fit(ex)
    np.testing.assert_array_equal(loo.scores_, loo.loo_errors_)
    assert loo.loo_error_ == loo.loo_errors_.min()


@pytest.mark.parametrize("blend", ["rbf", "shepard"])
def test_ten_decades_of_widths_give_finite_errors(rng, syn, blend):
    ex = syn.random_example_set(rng, n=8)
    kw = KernelWidths(grid=11, sigma_rho=(1e-5, 1e5), sigma_u=(1e-5, 1e5), blend=blend).fit(ex)
    assert not np.isnan(kw.loo_errors_).any()
    assert np.isfinite(kw.loo_errors_).sum() > 0 and np.isfinite(kw.loo_error_)
    # sigma -> 0: every prediction is 0 (rbf) or the nearest other example (shepard)
    E0 = loo_residuals(ex, 1e-5, 1e-5, blend=blend)
    if blend == "rbf":
        np.testing.assert_allclose(E0, ex.stamps / 1.0, atol=1e-7)


def test_empty_and_single_example_sets_are_clear_errors(rng, syn):
    with pytest.raises(EmptyExampleSetError, match="site_vectors: expected at least one example"):
        ExampleSet.from_arrays(np.zeros((0, 4)), np.zeros((0, 9)), np.zeros((0, 2, 2, 3)))
    one = syn.random_example_set(rng, n=1)
    with pytest.raises(EmptyExampleSetError, match="at least 2 examples, got 1"):
        KernelWidths().fit(one)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"metric": "l2"}, "metric: expected one of"),
        ({"blend": "nearest"}, "blend: expected one of"),
        ({"regularization": -1.0}, "regularization"),
        ({"regularization": float("nan")}, "regularization"),
        ({"sigma_rho": (1.0, 0.1)}, "sigma_rho: expected \\[min, max\\]"),
        ({"sigma_u": (0.0, 1.0)}, "sigma_u"),
        ({"sigma_u": 3.0}, "sigma_u: expected a range"),
        ({"grid": 0}, "grid"),
        ({"grid": 2.5}, "grid"),
        ({"top_k": 0}, "top_k"),
        ({"method": "fast"}, "method"),
        ({"kernel": "gauss"}, "kernel: expected one of"),
        ({"score": "aic"}, "score: expected one of"),
        ({"max_amplification": 0.5}, "max_amplification: expected a number >= 1"),
        ({"max_amplification": "big"}, "max_amplification"),
    ],
)
def test_bad_estimator_parameters_fail_at_fit(rng, syn, kwargs, match):
    ex = syn.random_example_set(rng, n=4)
    kw = KernelWidths(**kwargs)  # __init__ only stores
    with pytest.raises((ValueError, TypeError), match=match):
        kw.fit(ex)


def test_fit_arrays(rng, syn):
    ex = syn.random_example_set(rng, n=6)
    a = KernelWidths(grid=3).fit_arrays(ex.site, ex.deformation, ex.stamps, ex.masks, stamp_radius=0.5)
    b = KernelWidths(grid=3).fit(ex)
    np.testing.assert_array_equal(a.loo_errors_, b.loo_errors_)
