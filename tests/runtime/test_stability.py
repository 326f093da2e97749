"""The stability guard and the positive definite kernel on near-duplicate keys.

A depth series at one site is a set of near-duplicate keys under the amplitude-blind "ncc"
metric (the deformation descriptors of a shallow and a deeper press differ only through the
growing footprint: d_u ~ 1e-4), with different stamps. Eq. (15) as printed cannot separate
them (d_u^2 ~ 1e-8), the fold gives huge opposite coefficient stamps that cancel at the keys
(so leave-one-out does not see them) but not at queries between the keys, and a top-k blend
that keeps only part of such a group explodes (measured: offsets 1e5 times the largest
stamp). The guard (``KernelWidths(max_amplification=100)``, the default) bounds the folded
coefficients, the chordal kernel separates the series (d_k^2 = 2 d_u ~ 2e-4), and the
"runtime" score keeps the widths where top-k is close to the full blend.
"""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.runtime import Enricher, KernelWidths
from ddenrich.runtime._kernel import ExampleKeys, log_weights, width_coefficient
from ddenrich.runtime._spectrum import KernelSpectrum, compress_rows, stable_regularization, stamp_scale

SERIES_SITE = (9 / 14, 9 / 14, 0.0)


def _width(depth):
    return 0.06 + 1.5 * depth  # the footprint grows with the depth (Hertz-like)


@pytest.fixture(scope="module")
def series(syn, slab):
    """The 12 default slab examples plus a press at depths 0.01, 0.02, 0.03 at one site."""
    contacts, loads = syn.default_grid()
    contacts = contacts + [SERIES_SITE] * 3
    loads = loads + [(d, _width(d), (0.0, 0.0)) for d in (0.01, 0.02, 0.03)]
    return syn.example_set(slab, contacts, loads)


def _worst_between(model, slab, syn):
    """Largest |offset| over queries at the series' site, depths between (and at) the keys."""
    bound = Enricher(model).bind(slab.points, slab.volumes, slab.surface_points, slab.surface_normals,
                                 slab.surface_triangles)
    p = np.asarray(SERIES_SITE)
    worst = 0.0
    for d in np.linspace(0.01, 0.03, 21):
        res = bound.enrich(p, syn.dent(slab.points, p, d, _width(d)))
        assert np.isfinite(res.offsets).all()
        worst = max(worst, float(np.abs(res.offsets).max()))
    return worst


def test_the_series_is_a_set_of_near_duplicates_under_ncc(series):
    ex, _ = series
    drho2, dk2 = ExampleKeys.build(ex.site, ex.deformation, "ncc", "paper").pairwise_sq_distances()
    assert drho2[12, 13] < 1e-20 and 1e-10 < dk2[12, 13] < 1e-6  # d_u ~ 1e-4: d_u^2 ~ 1e-8
    _, chordal = ExampleKeys.build(ex.site, ex.deformation, "ncc").pairwise_sq_distances()
    np.testing.assert_allclose(chordal[12:, 12:], 2.0 * np.sqrt(dk2[12:, 12:]), rtol=1e-9)  # 2 d_u


@pytest.mark.parametrize("top_k", [8, 4, None])
def test_default_fit_gives_bounded_offsets_between_the_keys(series, slab, syn, top_k):
    """The defaults (chordal kernel, max_amplification 100, score "runtime"): offsets at
    queries between the depths stay below twice the largest stamp (measured 0.6-0.9)."""
    ex, _ = series
    largest = float(np.abs(ex.stamps).max())
    kw = KernelWidths(metric="ncc", top_k=top_k, grid=13).fit(ex)
    assert kw.amplification_ <= 100.0 * (1 + 1e-12)
    assert kw.model_.info["amplification"] == pytest.approx(kw.amplification_)
    assert kw.model_.info["min_eigenvalue"] >= -1e-12
    assert _worst_between(kw.model_, slab, syn) <= 2.0 * largest


def test_the_paper_settings_explode_and_the_guard_alone_bounds_the_coefficients(series, slab, syn):
    """eq. (15) as printed, no guard, widths by leave-one-out only (the settings before the
    guard): coefficient stamps ~1e4 times the stamps and top-k offsets ~1e5 times the
    largest stamp at queries between the keys. The guard alone bounds the coefficients."""
    ex, _ = series
    largest = float(np.abs(ex.stamps).max())
    old = KernelWidths(metric="ncc", top_k=4, grid=13, kernel="paper", max_amplification=None,
                       score="loo").fit(ex)
    assert old.amplification_ > 1e3
    assert _worst_between(old.model_, slab, syn) > 1e3 * largest
    guarded = KernelWidths(metric="ncc", top_k=4, grid=13, kernel="paper", score="loo").fit(ex)
    assert guarded.amplification_ <= 100.0 * (1 + 1e-12)
    assert guarded.regularization_ > 1e-8  # the guard raised lambda
    assert np.abs(guarded.model_.coefficients).max() <= 100.0 * np.sqrt(ex.resolution**2 * 3) * largest


def test_stable_regularization_against_numpy_solve(series):
    """The chosen lambda meets the bound and the ladder step below it does not (numpy.linalg.solve
    as the reference); without a bound lambda is unchanged."""
    ex, _ = series
    n = ex.n
    drho2, dk2 = ExampleKeys.build(ex.site, ex.deformation, "ncc", "paper").pairwise_sq_distances()
    phi = np.exp(log_weights(drho2, dk2, width_coefficient(1.0), width_coefficient(1.0)))
    Y = ex.stamps.reshape(n, -1)
    scale = np.linalg.norm(Y, axis=1).max()
    spectrum = KernelSpectrum(phi)
    projected = spectrum.V.T @ compress_rows(Y)
    assert stamp_scale(ex.stamps) == pytest.approx(scale, rel=1e-14)

    def amplification(lam):
        return np.linalg.norm(np.linalg.solve(phi + lam * np.eye(n), Y), axis=1).max() / scale

    for bound in (3.0, 30.0, 300.0):
        used, amp, requested = stable_regularization(spectrum, projected, scale, 1e-8, bound)
        assert requested == pytest.approx(amplification(1e-8), rel=1e-6) and requested > 300.0
        assert amp == pytest.approx(amplification(used), rel=1e-8) and amp <= bound
        assert amplification(used / np.sqrt(10.0)) > bound  # the ladder step below fails
    assert stable_regularization(spectrum, projected, scale, 1e-8, None)[0] == 1e-8


def test_rippa_equals_brute_force_with_the_guard(series):
    """The guard picks lambda on the whole set; both leave-one-out methods then use it."""
    from ddenrich.runtime import loo_residuals

    ex, _ = series
    for sr, su in ((1.0, 1.0), (0.1, 0.05)):
        a = loo_residuals(ex, sr, su, metric="ncc", max_amplification=10.0)
        b = loo_residuals(ex, sr, su, metric="ncc", max_amplification=10.0, method="brute")
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * np.abs(b).max())
