"""Distances (eqs. 9, 14; docs/METHOD.md §6.1) against explicit formulas and their defined limits."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from ddenrich.descriptors import (
    DeformationDescriptor,
    SiteDescriptor,
    deformation_distance,
    site_distance,
)


def test_site_distance_is_eq9(rng):
    a = [rng.normal(), rng.normal(size=3), rng.normal(size=(3, 3))]
    b = [rng.normal(), rng.normal(size=3), rng.normal(size=(3, 3))]
    expected = np.sqrt(sum(np.sum((np.asarray(x) - np.asarray(y)) ** 2) for x, y in zip(a, b)))
    da, db = SiteDescriptor(tuple(a)), SiteDescriptor(tuple(b))
    assert site_distance(da, db) == pytest.approx(expected, rel=1e-14)
    assert site_distance(da.vector, db.vector) == pytest.approx(expected, rel=1e-14)
    assert site_distance(da, da) == 0.0


def test_site_distance_broadcasts_one_query_against_many(rng):
    query = rng.normal(size=13)
    examples = rng.normal(size=(7, 13))
    d = site_distance(query, examples)
    assert d.shape == (7,)
    np.testing.assert_allclose(d, [np.linalg.norm(query - e) for e in examples], rtol=1e-14)
    batch = SiteDescriptor.from_vector(examples, 2, 0.1)
    np.testing.assert_allclose(site_distance(SiteDescriptor.from_vector(query, 2, 0.1), batch), d)


def test_ncc_distance_values_and_scale_invariance(rng):
    mu = rng.normal(size=36)
    other = rng.normal(size=36)
    assert deformation_distance(mu, mu) == pytest.approx(0.0, abs=1e-15)
    assert deformation_distance(mu, -mu) == pytest.approx(2.0)
    assert deformation_distance(mu, 3.7 * mu) == pytest.approx(0.0, abs=1e-15)
    e1, e2 = np.eye(36)[0], np.eye(36)[1]
    assert deformation_distance(e1, e2) == pytest.approx(1.0)
    expected = 1 - mu @ other / (np.linalg.norm(mu) * np.linalg.norm(other))
    assert deformation_distance(mu, other) == pytest.approx(expected, rel=1e-14)
    assert deformation_distance(other, mu) == pytest.approx(expected, rel=1e-14)


def test_ncc_limits_at_rest_are_defined():
    rest = np.zeros(36)
    tiny = np.full(36, 1e-15)
    moving = np.ones(36)
    assert deformation_distance(rest, rest) == 0.0
    assert deformation_distance(rest, tiny) == 0.0  # both below eps
    assert deformation_distance(rest, moving) == 1.0
    assert deformation_distance(moving, rest) == 1.0
    assert deformation_distance(tiny, moving, eps=1e-20) == pytest.approx(0.0, abs=1e-15)
    assert not np.isnan(deformation_distance(rest, rest))


def test_magnitude_metric_sees_amplitude_where_ncc_is_blind(rng):
    shallow = rng.normal(size=36)
    deep = 2.0 * shallow
    assert deformation_distance(shallow, deep) == pytest.approx(0.0, abs=1e-15)
    # d_m = |1 - 2| / (1 + 2) = 1/3 = tanh(log(2) / 2)
    d = deformation_distance(shallow, deep, metric="ncc+magnitude")
    assert d == pytest.approx(1 / 3, rel=1e-12)
    assert d == pytest.approx(np.tanh(np.log(2) / 2), rel=1e-12)
    # scale-free: the same for any common factor
    assert deformation_distance(1e-6 * shallow, 1e-6 * deep, metric="ncc+magnitude") == pytest.approx(d)
    # combination sqrt(du^2 + (w dm)^2)
    other = 2.0 * rng.normal(size=36)
    du = deformation_distance(shallow, other)
    dm = abs(np.linalg.norm(shallow) - np.linalg.norm(other)) / (np.linalg.norm(shallow)
                                                                 + np.linalg.norm(other))
    got = deformation_distance(shallow, other, metric="ncc+magnitude", magnitude_weight=0.5)
    assert got == pytest.approx(np.hypot(du, 0.5 * dm), rel=1e-13)


def test_magnitude_metric_limits():
    rest, moving = np.zeros(9), np.ones(9)
    assert deformation_distance(rest, rest, metric="ncc+magnitude") == 0.0
    assert deformation_distance(rest, moving, metric="ncc+magnitude") == pytest.approx(np.sqrt(2))
    assert deformation_distance(rest, moving, metric="ncc+magnitude", magnitude_weight=0) == 1.0


def test_deformation_distance_broadcasts_and_accepts_descriptors(rng):
    query = rng.normal(size=36)
    examples = rng.normal(size=(5, 36))
    examples[2] = 0.0
    d = deformation_distance(query, examples)
    assert d.shape == (5,) and d[2] == 1.0
    dq = DeformationDescriptor.from_vector(query, 2, 0.1)
    de = DeformationDescriptor.from_vector(examples, 2, 0.1)
    np.testing.assert_array_equal(deformation_distance(dq, de), d)
    all_pairs = deformation_distance(examples[:, None], examples[None, :], metric="ncc+magnitude")
    assert all_pairs.shape == (5, 5)
    np.testing.assert_allclose(all_pairs, all_pairs.T, atol=1e-15)
    np.testing.assert_allclose(np.diag(all_pairs), 0.0, atol=1e-7)


def test_distance_errors_name_the_problem(rng):
    with pytest.raises(ValueError, match="same vector length"):
        deformation_distance(np.ones(36), np.ones(9))
    with pytest.raises(ValueError, match="metric: expected one of"):
        deformation_distance(np.ones(9), np.ones(9), metric="l2")
    with pytest.raises(ValueError, match="do not broadcast"):
        site_distance(np.ones((3, 4)), np.ones((2, 4)))
    with pytest.raises(TypeError, match="DeformationDescriptor"):
        deformation_distance(SiteDescriptor((np.array(1.0),)), np.ones(1))
    with pytest.raises(ValueError, match="finite"):
        site_distance(np.array([np.nan]), np.array([1.0]))


@settings(max_examples=80, deadline=None)
@given(
    a=arrays(np.float64, 12, elements=st.floats(-1e300, 1e300, allow_subnormal=True)),
    b=arrays(np.float64, 12, elements=st.floats(-1e300, 1e300, allow_subnormal=True)),
    metric=st.sampled_from(["ncc", "ncc+magnitude"]),
)
def test_distances_are_finite_symmetric_and_bounded_for_any_magnitudes(a, b, metric):
    d = deformation_distance(a, b, metric=metric)
    assert np.isfinite(d) and d == pytest.approx(deformation_distance(b, a, metric=metric), abs=1e-12)
    assert 0.0 <= d <= (2.0 if metric == "ncc" else np.sqrt(5.0)) + 1e-12
    assert deformation_distance(a, a, metric=metric) == pytest.approx(0.0, abs=1e-7)
    s = site_distance(a, b)
    assert np.isfinite(s) or np.max(np.abs(a - b)) > 1e307
    assert site_distance(a, a) == 0.0
