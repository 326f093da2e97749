"""Leave-one-point-out cross-validation (``KernelWidths(cv="point")``, docs/METHOD.md §10.4).

The block form of Rippa's identity and the Shepard row without the held-out point's
examples, against refitting without them (brute force) and against an independent numpy
solve; the groups read from a database; the limits (one example per point is leave-one-out,
one point only is an error); and the reason for it: duplicates at a point fool
leave-one-out, not leave-one-point-out.
"""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.runtime import ExampleSet, KernelWidths, loo_errors, loo_residuals

from .test_fit import _numpy_loo

GROUPS = [0, 0, 0, 1, 1, 1, 2, 2, 3, 3, 3, 3]


def _grouped(rng, syn, groups=GROUPS):
    ex = syn.random_example_set(rng, n=len(groups))
    return ExampleSet.from_arrays(ex.site, ex.deformation, ex.stamps, ex.masks, stamp_radius=0.5,
                                  groups=groups)


@pytest.mark.parametrize("metric", ["ncc", "ncc+magnitude"])
@pytest.mark.parametrize("blend", ["rbf", "shepard"])
@pytest.mark.parametrize("lam", [0.0, 1e-6, 0.1])
def test_point_holdout_equals_brute_force_and_numpy_reference(rng, syn, metric, blend, lam):
    """Residuals with every example of the held-out one's point left out: closed form =
    refits without the point = numpy's solve of the remaining system."""
    ex = _grouped(rng, syn)
    sr, su = 0.3, 0.5
    closed = loo_residuals(ex, sr, su, blend=blend, metric=metric, regularization=lam, cv="point")
    brute = loo_residuals(ex, sr, su, blend=blend, metric=metric, regularization=lam, method="brute",
                          cv="point")
    ref = _numpy_loo(ex, sr, su, lam, metric, blend, groups=GROUPS)
    scale = np.abs(ref).max()
    np.testing.assert_allclose(closed, brute, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(closed, ref, rtol=0, atol=1e-10 * scale)
    plain = loo_residuals(ex, sr, su, blend=blend, metric=metric, regularization=lam)
    # holding out the point is not leave-one-out (1e5 x the tolerance)
    assert np.abs(plain - closed).max() > 1e-5 * scale


@pytest.mark.parametrize("blend", ["rbf", "shepard"])
def test_point_error_grid_equals_brute_force(rng, syn, blend):
    ex = _grouped(rng, syn)
    gr, gu = np.geomspace(0.05, 5, 4), np.geomspace(0.1, 3, 3)
    a = loo_errors(ex, gr, gu, blend=blend, cv="point")
    b = loo_errors(ex, gr, gu, blend=blend, method="brute", cv="point")
    np.testing.assert_allclose(a, b, rtol=1e-10)


def test_one_example_per_point_is_leave_one_out(rng, syn):
    ex = _grouped(rng, syn, groups=list(range(12)))
    for blend in ("rbf", "shepard"):
        np.testing.assert_array_equal(loo_residuals(ex, 0.3, 0.5, blend=blend, cv="point"),
                                      loo_residuals(ex, 0.3, 0.5, blend=blend))


def test_duplicates_at_a_point_fool_leave_one_out_not_leave_one_point_out(rng, syn):
    """Every example stored twice at its point: leave-one-out predicts each from its twin
    (error ~0 at narrow widths, the widths it picks), leave-one-point-out must predict from
    the other points and reports the real error."""
    base = syn.random_example_set(rng, n=6)
    twice = np.repeat(np.arange(6), 2)
    ex = ExampleSet.from_arrays(base.site[twice], base.deformation[twice], base.stamps[twice],
                                base.masks[twice], stamp_radius=0.5, groups=twice)
    scale = float(np.sqrt((ex.stamps**2).sum() / ex.masks.sum()))
    loo = KernelWidths(blend="shepard", grid=9).fit(ex)
    lopo = KernelWidths(blend="shepard", grid=9, cv="point").fit(ex)
    assert loo.loo_error_ < 1e-8 * scale
    assert lopo.loo_error_ > 0.3 * scale
    assert lopo.model_.info["cv"] == "point" and lopo.model_.info["cv_points"] == 6


def test_groups_from_a_database_and_in_subsets(tmp_path, syn, slab_examples, slab):
    """A database's examples are grouped by (object, contact point); subset renumbers."""
    ex, extra = slab_examples
    path = syn.make_database(tmp_path / "slab.h5", slab, ex, extra)
    got = ExampleSet.from_database(path)
    points = np.array([p for p, _, _ in extra])
    expected = np.unique(points, axis=0, return_inverse=True)[1].ravel()
    assert got.n_groups == 4
    # same point <=> same group (the labels are in order of first appearance)
    np.testing.assert_array_equal(got.groups[:, None] == got.groups[None, :],
                                  expected[:, None] == expected[None, :])
    sub = got.subset(got.groups >= 2)
    np.testing.assert_array_equal(sub.groups, got.groups[got.groups >= 2] - 2)
    assert ExampleSet.from_arrays(ex.site, ex.deformation, ex.stamps).groups is None


def test_one_point_or_a_bad_cv_is_a_clear_error(rng, syn):
    ex = _grouped(rng, syn, groups=[0] * 12)
    with pytest.raises(ValueError, match="cv: 'point'.*2 or more points"):
        KernelWidths(cv="point").fit(ex)
    with pytest.raises(ValueError, match="cv"):
        KernelWidths(cv="site").fit(ex)
    with pytest.raises(ValueError, match="groups: expected 12 labels"):
        ExampleSet.from_arrays(ex.site, ex.deformation, ex.stamps, groups=[0, 1])
