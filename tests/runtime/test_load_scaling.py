"""The load scaling (docs/METHOD.md §7.7): the blended detail vanishes with the load.

Checked against independent computations: the factor against its definition written out
with numpy, the scaled blend against the plain blend times that factor, the closed-form
cross-validation with scaling against the brute-force refits through the run-time path,
and the run-time offsets of a dent ramped from rest on the slab.
"""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.runtime import BlendModel, Enricher, KernelWidths
from ddenrich.runtime._load import LOAD_SCALINGS, load_scale, loo_load_scales, scale_limit
from ddenrich.runtime._loo import loo_residuals


def test_the_factor_is_the_amplitude_ratio_clipped_and_zero_at_rest():
    norms = np.array([1.0, 2.0, 4.0])
    b = np.array([0.2, 0.3, 0.5])
    m = (0.2 * 1 + 0.3 * 2 + 0.5 * 4) / 1.0  # the weighted mean amplitude, 2.8
    assert load_scale(1.4, b, norms, scale_limit("below", 1.5)) == pytest.approx(0.5, rel=1e-15)
    assert load_scale(5.6, b, norms, scale_limit("below", 1.5)) == 1.0
    assert load_scale(3.5, b, norms, scale_limit("linear", 1.5)) == pytest.approx(3.5 / m, rel=1e-15)
    assert load_scale(28.0, b, norms, scale_limit("linear", 1.5)) == 1.5
    assert load_scale(1e-3, b, norms, None) == 1.0  # "none"
    assert load_scale(0.0, b, norms, 1.0) == 0.0
    assert load_scale(1e-13, b, norms, 1.0) == 0.0  # below EPS: at rest
    assert load_scale(1.0, np.zeros(3), norms, 1.0) == 0.0  # no weight at all: no detail, no NaN
    assert load_scale(1.0, b, np.zeros(3), 1.0) == 0.0  # only rest examples (zero stamps)
    # negative coefficients (rbf folds) enter by their magnitude
    assert load_scale(1.4, -b, norms, 1.0) == pytest.approx(0.5, rel=1e-15)


def test_the_cross_validation_factors_follow_the_rows():
    W = np.array([[0.0, 1.0, 3.0], [1.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    norms = np.array([2.0, 1.0, 3.0])
    s = loo_load_scales(W, norms, 1.0)
    np.testing.assert_allclose(s, [min(1.0, 2.0 / ((1 + 9) / 4)), min(1.0, 1.0 / 2.5), 0.0], rtol=1e-15)
    assert loo_load_scales(W, norms, None) is None


@pytest.mark.parametrize("blend", ["shepard", "rbf"])
@pytest.mark.parametrize("mode", ["below", "linear"])
def test_the_scaled_stamp_is_the_plain_blend_times_the_factor(slab_examples, blend, mode):
    ex, _ = slab_examples
    plain = BlendModel.fit(ex, 0.05, 0.5, blend=blend, metric="ncc+magnitude", regularization=1e-6)
    scaled = plain.with_settings(load_scaling=mode)
    norms = np.linalg.norm(ex.deformation, axis=1)
    floor = norms.min()
    assert scaled.load_floor == pytest.approx(floor, rel=1e-15)
    for i in (0, 4, 7):
        site, de = ex.site[i], ex.deformation[i]
        for f in (0.0, 1e-14, 0.3, 1.0, 2.5):
            q = np.linalg.norm(f * de)
            # below the smallest example amplitude the query is weighed at that amplitude
            weighed = de * (floor / norms[i]) if 0 < q < floor else f * de
            beta = plain.weights(site, weighed)
            stamp, cover = Enricher(scaled).stamp(site, f * de)
            ref, ref_cover = plain.blend_stamp(beta)
            idx = plain.select(beta)
            idx = np.arange(plain.n) if idx is None else idx
            b = np.abs(beta[idx])
            if q < 1e-12 or b.sum() == 0:
                s = 0.0
            else:
                m = (b @ np.linalg.norm(ex.deformation[idx], axis=1)) / b.sum()
                s = min(q / m, 1.0 if mode == "below" else 1.5)
            np.testing.assert_allclose(stamp, s * ref, rtol=1e-10, atol=1e-12 * max(np.abs(ref).max(),
                                                                                    1e-300))
            np.testing.assert_allclose(cover, ref_cover, rtol=0, atol=1e-12)
            assert np.isfinite(stamp).all()


@pytest.mark.parametrize("blend", ["shepard", "rbf"])
@pytest.mark.parametrize("cv", ["example", "point"])
@pytest.mark.parametrize("mode", LOAD_SCALINGS)
def test_closed_form_cross_validation_with_scaling_equals_brute_force(slab_examples, blend, cv, mode):
    """Rippa / I - W with the load factors equals refitting without the held-out example(s)
    and querying the run-time blend (times its factor) at its key."""
    ex, _ = slab_examples
    kw = dict(blend=blend, metric="ncc+magnitude", regularization=1e-6, cv=cv, load_scaling=mode)
    closed = loo_residuals(ex, 0.08, 0.6, **kw)
    brute = loo_residuals(ex, 0.08, 0.6, method="brute", **kw)
    scale = np.abs(brute).max()
    assert scale > 0
    np.testing.assert_allclose(closed, brute, rtol=0, atol=1e-10 * scale)


def test_scaling_changes_the_cross_validation_where_loads_differ(slab_examples):
    """Not a no-op: the examples' loads differ, so the factors are not all 1."""
    ex, _ = slab_examples
    a = loo_residuals(ex, 0.08, 0.6, blend="shepard", metric="ncc+magnitude")
    b = loo_residuals(ex, 0.08, 0.6, blend="shepard", metric="ncc+magnitude", load_scaling="below")
    assert np.abs(a - b).max() > 1e-3 * np.abs(a).max()


def test_kernel_widths_store_the_scaling_and_it_survives_a_database(tmp_path, syn, slab, slab_examples):
    ex, extra = slab_examples
    path = syn.make_database(tmp_path / "slab.h5", slab, ex, extra)
    KernelWidths(blend="shepard", metric="ncc+magnitude", grid=5, load_scaling="linear",
                 load_scale_max=2.0).fit(path).save(path)
    model = Enricher.load(path).model
    assert (model.load_scaling, model.load_scale_max) == ("linear", 2.0)


def test_bad_scaling_settings_are_refused(slab_examples):
    ex, _ = slab_examples
    with pytest.raises(ValueError, match="load_scaling: expected one of"):
        BlendModel.fit(ex, 0.1, 0.5, load_scaling="quadratic")
    for bad in (0.5, float("inf"), float("nan"), -1.0):
        with pytest.raises(ValueError, match="load_scale_max"):
            BlendModel.fit(ex, 0.1, 0.5, load_scaling="linear", load_scale_max=bad)
    with pytest.raises(ValueError, match="load_scaling"):
        KernelWidths(load_scaling="up").fit(ex)


@pytest.mark.parametrize("mode", ["none", "below"])
def test_a_dent_ramped_from_rest_on_the_slab(syn, slab, slab_examples, mode):
    """The run-time path: a dent at an example's point ramped from 0 to 2x its depth. With
    the scaling the offsets are exactly 0 at rest and grow continuously; without it (the
    plain blend) the shallowest stamp is already there at rest -- the pop the scaling removes."""
    ex, extra = slab_examples
    model = BlendModel.fit(ex, 0.05, 0.5, blend="shepard", metric="ncc+magnitude", load_scaling=mode)
    bound = Enricher(model).bind(slab.points, slab.volumes, slab.surface_points, slab.surface_normals,
                                 slab.surface_triangles)
    p = np.asarray(extra[0][0])
    largest, sizes = 0.0, []
    for depth in np.linspace(0.0, 0.04, 41):
        r = bound.enrich(p, syn.dent(slab.points, p, depth, 0.08))
        size = float(np.linalg.norm(r.offsets, axis=1).max())
        sizes.append(size)
        largest = max(largest, size)
    sizes = np.array(sizes)
    assert largest > 0
    if mode == "below":
        assert sizes[0] == 0.0
        assert np.abs(np.diff(sizes)).max() <= 0.1 * largest
        assert sizes[1] < 0.2 * sizes[20]  # grows from zero: at 1 mm well below the stamp at 20 mm
    else:
        assert sizes[0] > 0.3 * largest
