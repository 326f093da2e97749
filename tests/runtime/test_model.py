"""The blending model: RBF interpolation and folding, Shepard, top-k, limits, storage."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import RBFInterpolator

from ddenrich.runtime import BlendModel, Enricher, ExampleSet, SingularKernelError
from ddenrich.runtime._kernel import ExampleKeys


def _explicit_rbf(ex: ExampleSet, sr, su, lam, metric, s, d):
    """Reference: w~ = solve(Phi + lam I, w) with Phi and w from the kernel definition."""
    keys = ExampleKeys.build(ex.site, ex.deformation, metric)
    drho2, du2 = keys.pairwise_sq_distances()
    Phi = np.exp(-drho2 / (2 * sr**2) - du2 / (2 * su**2))
    a, b = keys.sq_distances(s, d)
    w = np.exp(-a / (2 * sr**2) - b / (2 * su**2))
    wt = np.linalg.solve(Phi + lam * np.eye(ex.n), w)
    return wt, np.tensordot(wt, ex.stamps, axes=1)


@pytest.mark.parametrize("metric", ["ncc", "ncc+magnitude"])
def test_interpolation_property_lambda_zero(slab_examples, metric):
    """Querying an example's own descriptors reproduces its stamp to 1e-8 (lambda = 0)."""
    ex, _ = slab_examples
    model = BlendModel.fit(ex, 0.02, 0.3, metric=metric, regularization=0.0, top_k=None)
    scale = np.abs(ex.stamps).max()
    for i in range(ex.n):
        stamp, coverage = model.blend_stamp(model.weights(ex.site[i], ex.deformation[i]))
        np.testing.assert_allclose(stamp, ex.stamps[i], rtol=0, atol=1e-8 * scale)
        assert (coverage[ex.masks[i]] > 0).all() and coverage.min() >= 0 and coverage.max() <= 1


def test_interpolation_property_random_keys(rng, syn):
    ex = syn.random_example_set(rng, n=25)
    model = BlendModel.fit(ex, 0.3, 0.5, regularization=0.0, top_k=None)
    assert model.info["condition"] < 1e6
    for i in range(ex.n):
        stamp, _ = model.blend_stamp(model.weights(ex.site[i], ex.deformation[i]))
        np.testing.assert_allclose(stamp, ex.stamps[i], rtol=0, atol=1e-8)


@pytest.mark.parametrize("metric", ["ncc", "ncc+magnitude"])
def test_folded_blend_equals_explicit_interpolating_weights(rng, syn, metric):
    ex = syn.random_example_set(rng, n=15)
    sr, su, lam = 0.4, 0.6, 1e-3
    model = BlendModel.fit(ex, sr, su, metric=metric, regularization=lam, top_k=None)
    for _ in range(5):
        s, d = rng.normal(size=40) * 0.1, rng.normal(size=36)
        wt, ref = _explicit_rbf(ex, sr, su, lam, metric, s, d)
        stamp, _ = model.blend_stamp(model.weights(s, d))
        np.testing.assert_allclose(stamp, ref, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(model.interpolating_weights(s, d), wt, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.tensordot(model.interpolating_weights(s, d), ex.stamps, axes=1), ref,
                                   rtol=1e-9, atol=1e-12)


def test_rbf_blend_equals_scipy_rbfinterpolator(rng):
    """With one deformation for all examples (d_u = 0) the kernel is a Gaussian RBF of the
    site vectors: the blend must equal scipy's RBFInterpolator (epsilon = 1/(sqrt 2 sigma))."""
    n, G = 30, 5
    site = rng.normal(size=(n, 13))
    de = np.tile(rng.normal(size=9), (n, 1))
    stamps = rng.normal(size=(n, G, G, 3))
    ex = ExampleSet.from_arrays(site, de, stamps)
    sr, lam = 1.3, 1e-6
    model = BlendModel.fit(ex, sr, 1.0, regularization=lam, top_k=None)
    ref = RBFInterpolator(site, stamps.reshape(n, -1), kernel="gaussian", epsilon=1 / (np.sqrt(2) * sr),
                          smoothing=lam, degree=-1)
    q = rng.normal(size=(8, 13))
    expect = ref(q)
    for k in range(8):
        got, _ = model.blend_stamp(model.weights(q[k], de[0]))
        np.testing.assert_allclose(got.ravel(), expect[k], rtol=1e-8, atol=1e-10)


def test_rbf_blend_equals_sklearn_kernel_ridge(rng):
    import sklearn.kernel_ridge as kr  # a test dependency: missing, the test fails (never skips)
    n = 20
    site = rng.normal(size=(n, 4))
    de = np.tile(np.eye(3).ravel(), (n, 1))
    stamps = rng.normal(size=(n, 3, 3, 3))
    sr, lam = 0.8, 1e-4
    model = BlendModel.fit(ExampleSet.from_arrays(site, de, stamps), sr, 1.0, regularization=lam, top_k=None)
    ref = kr.KernelRidge(alpha=lam, kernel="rbf", gamma=1 / (2 * sr**2)).fit(site, stamps.reshape(n, -1))
    q = rng.normal(size=(6, 4))
    expect = ref.predict(q)
    for k in range(6):
        np.testing.assert_allclose(model.blend_stamp(model.weights(q[k], de[0]))[0].ravel(), expect[k],
                                   rtol=1e-8, atol=1e-10)


def test_shepard_blend_is_the_normalised_average(rng, syn):
    ex = syn.random_example_set(rng, n=10)
    sr, su = 0.5, 0.4
    model = BlendModel.fit(ex, sr, su, blend="shepard", top_k=None)
    s, d = rng.normal(size=40) * 0.1, rng.normal(size=36)
    a, b = model.keys.sq_distances(s, d)
    w = np.exp(-a / (2 * sr**2) - b / (2 * su**2))
    w /= w.sum()
    beta = model.weights(s, d)
    np.testing.assert_allclose(beta, w, rtol=1e-12)
    assert beta.sum() == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(model.blend_stamp(beta)[0], np.tensordot(w, ex.stamps, axes=1), rtol=1e-12,
                               atol=1e-14)
    np.testing.assert_array_equal(model.interpolating_weights(s, d), beta)


@pytest.mark.parametrize("kernel", ["chordal", "paper"])
@pytest.mark.parametrize("metric", ["ncc", "ncc+magnitude"])
@pytest.mark.parametrize("blend", ["rbf", "shepard"])
def test_single_query_hot_path_equals_the_batch_path(rng, syn, metric, blend, kernel):
    ex = syn.random_example_set(rng, n=12)
    de = ex.deformation.copy()
    de[4] = 0.0  # an example at rest
    ex = ExampleSet.from_arrays(ex.site, de, ex.stamps, ex.masks)
    model = BlendModel.fit(ex, 0.3, 0.4, metric=metric, blend=blend, kernel=kernel)
    S = rng.normal(size=(7, 40)) * 0.1
    D = rng.normal(size=(7, 36))
    D[2] = 0.0  # a query at rest
    D[3] = ex.deformation[7]
    S[5], D[5] = ex.site[9], ex.deformation[9]  # at a key (the exact-difference branch)
    S[6], D[6] = ex.site[4], 0.0  # at the rest example's key
    batch = model.weights(S, D)
    for k in range(7):
        np.testing.assert_allclose(model.weights(S[k], D[k]), batch[k], rtol=1e-12, atol=1e-300)
    # the kernel of eq. (15) / the chordal one, from the descriptors' distances
    from ddenrich.descriptors import deformation_distance, deformation_kernel_distance

    for k in range(7):
        dk = (deformation_kernel_distance(D[k], ex.deformation, metric=metric) if kernel == "chordal"
              else deformation_distance(D[k], ex.deformation, metric=metric))
        w = np.exp(-((ex.site - S[k]) ** 2).sum(1) / (2 * 0.3**2) - dk**2 / (2 * 0.4**2))
        expect = w if blend == "rbf" else w / w.sum()
        np.testing.assert_allclose(model.weights(S[k], D[k]), expect, rtol=1e-10, atol=1e-300)


def test_top_k_blends_the_k_largest_weights(rng, syn):
    ex = syn.random_example_set(rng, n=20)
    model = BlendModel.fit(ex, 0.5, 0.7, top_k=5)
    full = BlendModel.fit(ex, 0.5, 0.7, top_k=None)
    s, d = rng.normal(size=40) * 0.1, rng.normal(size=36)
    beta = model.weights(s, d)
    top = np.argsort(beta)[-5:]
    expect = np.tensordot(beta[top], model.coefficients[top], axes=1)
    np.testing.assert_allclose(model.blend_stamp(beta)[0], expect, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(np.sort(model.select(beta)), np.sort(top))
    big = BlendModel.fit(ex, 0.5, 0.7, top_k=100)
    np.testing.assert_allclose(big.blend_stamp(beta)[0], full.blend_stamp(beta)[0], rtol=0, atol=0)


def test_top_k_keeps_ties_together():
    beta = np.array([0.9, 0.5, 0.5 * (1 - 1e-9), 0.5, 0.1, 0.05])
    model = BlendModel.fit(ExampleSet.from_arrays(np.eye(6, 4), np.eye(6, 9), np.zeros((6, 2, 2, 3))), 1.0,
                           1.0, top_k=2)
    assert sorted(model.select(beta)) == [0, 1, 2, 3]


@pytest.mark.parametrize("blend", ["rbf", "shepard"])
def test_sampled_lookup_equals_the_blended_stamp(rng, syn, blend):
    """The enricher's gather-at-corners path equals blending the whole stamp (and its
    coverage) then the mask-aware lookup."""
    from ddenrich.runtime import sample_stamp
    from ddenrich.runtime._stamps import bilinear_corners

    ex = syn.random_example_set(rng, n=9, G=8)
    model = BlendModel.fit(ex, 0.5, 0.7, top_k=4, blend=blend)
    beta = model.weights(rng.normal(size=40) * 0.1, rng.normal(size=36))
    stamp, coverage = model.blend_stamp(beta)
    for K in (3, 40):  # 4K < G^2 gathers corners; else blends the whole stamp first
        coords = rng.uniform(-0.6, 0.6, size=(K, 2))
        idx, wgt = bilinear_corners(ex.stamp_radius, 8, coords)
        np.testing.assert_allclose(model.sample(beta, idx, wgt),
                                   sample_stamp(stamp, ex.stamp_radius, coords, mask=coverage), rtol=1e-12,
                                   atol=1e-14)


def test_masked_lookup_renormalises_over_covered_corners():
    """A constant field covered on part of the grid: the mask-aware lookup returns the
    constant wherever at least half of the bilinear weight is covered, and fades to 0
    linearly (continuously) beyond; the plain lookup is pulled towards 0 at the edge."""
    from ddenrich.runtime import sample_stamp

    R, G = 1.0, 5
    mask = np.zeros((G, G), bool)
    mask[:3] = True  # covered for phi <= 0
    st = np.where(mask[..., None], np.array([1.0, 2.0, 3.0]), 0.0)
    x = np.linspace(-1, 1, 201)
    coords = np.stack([x, np.full_like(x, 0.1)], axis=1)
    got = sample_stamp(st, R, coords, mask=mask)
    plain = sample_stamp(st, R, coords)
    share = np.clip(1 - (x - 0.0) / 0.5, 0, 1) * (x > 0) + (x <= 0)  # covered bilinear share
    expect = np.outer(share / np.maximum(share, 0.5), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(got, expect, atol=1e-12)
    assert np.abs(np.diff(got, axis=0)).max() < 0.05 * 3  # no jump
    np.testing.assert_allclose(plain, np.outer(share, [1.0, 2.0, 3.0]), atol=1e-12)


def test_coverage_is_the_weighted_share_of_masks(rng, syn):
    ex = syn.random_example_set(rng, n=6, mask_fraction=0.5)
    model = BlendModel.fit(ex, 0.5, 0.7, top_k=None, blend="shepard")
    beta = model.weights(rng.normal(size=40) * 0.1, rng.normal(size=36))
    _, coverage = model.blend_stamp(beta)
    np.testing.assert_allclose(coverage, np.tensordot(beta, ex.masks.astype(float), axes=1), atol=1e-14)


def test_duplicates_regularised_and_lambda_zero_error(rng, syn):
    ex = syn.random_example_set(rng, n=8)
    site = np.concatenate([ex.site, ex.site[[2]]])
    de = np.concatenate([ex.deformation, ex.deformation[[2]]])
    stamps = np.concatenate([ex.stamps, rng.normal(size=(1, 6, 6, 3))])
    masks = np.concatenate([ex.masks, ex.masks[[2]]])
    dup = ExampleSet.from_arrays(site, de, stamps, masks)
    with pytest.raises(SingularKernelError, match=r"regularization.*duplicate examples.*'ex0002', 'ex0008'"):
        BlendModel.fit(dup, 0.3, 0.5, regularization=0.0)
    model = BlendModel.fit(dup, 0.3, 0.5, regularization=1e-8, top_k=None)
    assert np.isfinite(model.coefficients).all()
    # At the duplicated key the blend is the mean of the two stamps (least squares).
    got, _ = model.blend_stamp(model.weights(site[2], de[2]))
    np.testing.assert_allclose(got, 0.5 * (dup.stamps[2] + dup.stamps[8]), rtol=0, atol=1e-6)
    # Other examples are still reproduced.
    for i in (0, 5):
        np.testing.assert_allclose(model.blend_stamp(model.weights(site[i], de[i]))[0], dup.stamps[i],
                                   atol=1e-6)


def test_weights_sigma_to_zero_and_infinity(rng, syn):
    ex = syn.random_example_set(rng, n=10)
    s = ex.site[3] + 1e-3 * rng.normal(size=40)
    d = ex.deformation[3] + 1e-3 * rng.normal(size=36)
    # sigma -> 0, Shepard: the nearest example wins.
    sh = BlendModel.fit(ex, 1e-12, 1e-12, blend="shepard")
    np.testing.assert_array_equal(sh.weights(s, d), np.eye(10)[3])
    # sigma -> 0, rbf: kernel weights underflow to 0 away from the keys (no NaN) ...
    rb = BlendModel.fit(ex, 1e-12, 1e-12, regularization=0.0)
    w = rb.weights(s, d)
    assert np.isfinite(w).all() and (w == 0).all()
    # ... and at a key only that example counts.
    # (the per-query Gram expansion of d_rho^2 leaves ~1e-32, i.e. w = 1 - 1e-8 at sigma 1e-12)
    np.testing.assert_allclose(rb.weights(ex.site[3], ex.deformation[3]), np.eye(10)[3], rtol=0, atol=1e-6)
    np.testing.assert_allclose(rb.blend_stamp(rb.weights(ex.site[3], ex.deformation[3]))[0], ex.stamps[3],
                               atol=1e-6 * np.abs(ex.stamps[3]).max())
    # sigma -> infinity: uniform.
    sh = BlendModel.fit(ex, 1e12, 1e12, blend="shepard")
    np.testing.assert_allclose(sh.weights(s, d), 0.1, rtol=1e-12)
    rb = BlendModel.fit(ex, 1e12, 1e12, regularization=1e-8)
    np.testing.assert_array_equal(rb.weights(s, d), 1.0)
    np.testing.assert_allclose(rb.interpolating_weights(s, d), 1 / (10 + 1e-8), rtol=1e-6)


@pytest.mark.parametrize("blend", ["rbf", "shepard"])
def test_ten_decades_of_widths_give_finite_results(rng, syn, blend):
    ex = syn.random_example_set(rng, n=10)
    s, d = rng.normal(size=40) * 0.1, rng.normal(size=36)
    for sr in 10.0 ** np.arange(-5, 6):
        for su in (1e-5, 1.0, 1e5):
            try:
                model = BlendModel.fit(ex, sr, su, blend=blend, regularization=1e-8, top_k=4)
            except SingularKernelError:
                continue  # a clear error is allowed; NaN is not
            beta = model.weights(s, d)
            stamp, _ = model.blend_stamp(beta)
            assert np.isfinite(beta).all() and np.isfinite(stamp).all()


def test_float32_inputs_match_float64(rng, syn):
    """float32 keys/stamps/queries give the float64 result to 1e-5 relative (stated tolerance:
    float32 rounding, 6e-8, amplified by the conditioning of Phi, here ~1e2)."""
    ex = syn.random_example_set(rng, n=12)
    ex32 = ExampleSet.from_arrays(ex.site.astype(np.float32), ex.deformation.astype(np.float32),
                                  ex.stamps.astype(np.float32), ex.masks)
    m64 = BlendModel.fit(ex, 0.4, 0.6, top_k=None)
    m32 = BlendModel.fit(ex32, 0.4, 0.6, top_k=None)
    en32, en64 = Enricher(m32), Enricher(m64)
    s, d = rng.normal(size=40) * 0.1, rng.normal(size=36)
    w64 = en64.weights(s, d)
    w32 = en32.weights(s.astype(np.float32), d.astype(np.float32))
    np.testing.assert_allclose(w32, w64, rtol=1e-5, atol=1e-7)
    st64 = en64.stamp(s, d)[0]
    st32 = en32.stamp(s.astype(np.float32), d.astype(np.float32))[0]
    np.testing.assert_allclose(st32, st64, rtol=0, atol=1e-5 * np.abs(st64).max())


def test_storage_round_trip(rng, syn):
    ex = syn.random_example_set(rng, n=7)
    model = BlendModel.fit(ex, 0.4, 0.6, metric="ncc+magnitude", top_k=3)
    import json

    attrs = json.loads(json.dumps(model.attrs()))
    back = BlendModel.from_arrays(model.to_arrays(), attrs)
    s, d = rng.normal(size=40) * 0.1, rng.normal(size=36)
    np.testing.assert_array_equal(back.weights(s, d), model.weights(s, d))
    np.testing.assert_array_equal(back.blend_stamp(back.weights(s, d))[0],
                                  model.blend_stamp(model.weights(s, d))[0])
    assert back.example_keys == model.example_keys and back.top_k == 3 and back.metric == "ncc+magnitude"


@pytest.mark.parametrize("kernel", ["chordal", "paper"])
def test_storage_keeps_the_kernel_and_reads_format_1_as_the_paper_kernel(rng, syn, kernel):
    import json

    from ddenrich.runtime import LegacyModelWarning

    ex = syn.random_example_set(rng, n=7)
    model = BlendModel.fit(ex, 0.4, 0.6, kernel=kernel)
    attrs = json.loads(json.dumps(model.attrs()))
    assert attrs["format"] == 2 and attrs["kernel"] == kernel
    back = BlendModel.from_arrays(model.to_arrays(), attrs)
    assert back.kernel == kernel
    s, d = rng.normal(size=40) * 0.1, rng.normal(size=36)
    np.testing.assert_array_equal(back.weights(s, d), model.weights(s, d))
    if kernel == "paper":  # a model written before the kernel attribute existed
        old = {k: v for k, v in attrs.items() if k != "kernel"}
        old["format"] = 1
        with pytest.warns(LegacyModelWarning, match="format-1 model.*refit"):
            legacy = BlendModel.from_arrays(model.to_arrays(), old)
        assert legacy.kernel == "paper"
        np.testing.assert_array_equal(legacy.weights(s, d), model.weights(s, d))
    bad = dict(attrs)
    del bad["kernel"]
    with pytest.raises(ValueError, match="missing entry 'kernel'"):
        BlendModel.from_arrays(model.to_arrays(), bad)


def test_fit_records_the_fold_diagnostics(rng, syn):
    """info: amplification = max_j |C_j| / max_i |Psi_i| (stamp norms), min eigenvalue of Phi,
    condition, against numpy.linalg; max_amplification raises lambda to meet the bound."""
    ex = syn.random_example_set(rng, n=10)
    site = np.concatenate([ex.site, ex.site[:2] + 1e-6])  # near-duplicates with other stamps
    de = np.concatenate([ex.deformation, ex.deformation[:2] * (1 + 1e-6)])
    st = np.concatenate([ex.stamps, rng.normal(size=(2,) + ex.stamps.shape[1:])])
    near = ExampleSet.from_arrays(site, de, st)
    plain = BlendModel.fit(near, 0.5, 0.5, top_k=None)
    keys = plain.keys
    drho2, dk2 = keys.pairwise_sq_distances()
    phi = np.exp(-drho2 / (2 * 0.25) - dk2 / (2 * 0.25))
    C = np.linalg.solve(phi + 1e-8 * np.eye(12), st.reshape(12, -1))
    amp = np.linalg.norm(C, axis=1).max() / np.linalg.norm(st.reshape(12, -1), axis=1).max()
    assert plain.info["amplification"] == pytest.approx(amp, rel=1e-6) and amp > 1e3
    assert plain.info["min_eigenvalue"] == pytest.approx(np.linalg.eigvalsh(phi)[0], rel=1e-6, abs=1e-12)
    assert plain.info["regularization"] == 1e-8 and plain.regularization == 1e-8
    guarded = BlendModel.fit(near, 0.5, 0.5, top_k=None, max_amplification=50.0)
    assert guarded.info["amplification"] <= 50.0 and guarded.regularization > 1e-8
    assert guarded.info["regularization_requested"] == 1e-8
    assert guarded.info["amplification_requested"] == pytest.approx(amp, rel=1e-6)
    C = np.linalg.solve(phi + guarded.regularization * np.eye(12), st.reshape(12, -1))
    np.testing.assert_allclose(guarded.coefficients.reshape(12, -1), C, rtol=1e-8, atol=1e-10)


def test_storage_rejects_a_damaged_model(rng, syn):
    ex = syn.random_example_set(rng, n=4)
    model = BlendModel.fit(ex, 0.4, 0.6)
    arrays = model.to_arrays()
    arrays["coefficients"] = arrays["coefficients"][:3]
    with pytest.raises(ValueError, match="disagree in shape.*refit"):
        BlendModel.from_arrays(arrays, model.attrs())
    arrays = model.to_arrays()
    del arrays["site"]
    with pytest.raises(ValueError, match="missing entry 'site'"):
        BlendModel.from_arrays(arrays, model.attrs())
    with pytest.raises(ValueError, match="format"):
        BlendModel.from_arrays(model.to_arrays(), {**model.attrs(), "format": 99})
