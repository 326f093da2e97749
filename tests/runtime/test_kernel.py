"""Kernel weights (eq. 15): the vectorised distances against ddenrich.descriptors, limits."""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.descriptors import deformation_distance, site_distance
from ddenrich.runtime import METRICS
from ddenrich.runtime._kernel import ExampleKeys, log_weights, normalized, width_coefficient


def _keys(rng, n=30, d_rho=40, d_u=36, metric="ncc"):
    site = rng.normal(size=(n, d_rho))
    de = rng.normal(size=(n, d_u)) * rng.uniform(0.01, 3.0, size=(n, 1))
    de[3] = 0.0  # rest states: the limits of METHOD.md 6
    de[7] = 1e-14
    return site, de, ExampleKeys.build(site, de, metric)


@pytest.mark.parametrize("metric", METRICS)
def test_query_distances_equal_the_descriptor_functions(rng, metric):
    site, de, keys = _keys(rng, metric=metric)
    queries = [(rng.normal(size=40), rng.normal(size=36)), (site[5], de[5]), (site[0], np.zeros(36)),
               (rng.normal(size=40), de[3]), (site[2], 1e3 * de[2])]
    for s, d in queries:
        drho2, du2 = keys.sq_distances(s, d)
        np.testing.assert_allclose(np.sqrt(drho2), site_distance(s, site), rtol=1e-10, atol=1e-7)
        np.testing.assert_allclose(np.sqrt(du2), deformation_distance(d, de, metric=metric), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("metric", METRICS)
def test_batched_queries_equal_single_ones(rng, metric):
    site, de, keys = _keys(rng, metric=metric)
    S, D = rng.normal(size=(5, 40)), rng.normal(size=(5, 36))
    D[1] = 0.0
    drho2, du2 = keys.sq_distances(S, D)
    for k in range(5):
        a, b = keys.sq_distances(S[k], D[k])
        np.testing.assert_allclose(drho2[k], a, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(du2[k], b, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("metric", METRICS)
def test_pairwise_distances_symmetric_zero_diagonal_and_equal_to_reference(rng, metric):
    site, de, keys = _keys(rng, metric=metric)
    drho2, du2 = keys.pairwise_sq_distances()
    np.testing.assert_array_equal(drho2, drho2.T)
    np.testing.assert_array_equal(du2, du2.T)
    assert np.all(np.diag(drho2) == 0) and np.all(np.diag(du2) == 0)
    ref_u = deformation_distance(de[:, None, :], de[None, :, :], metric=metric)
    np.fill_diagonal(ref_u, 0.0)
    np.testing.assert_allclose(np.sqrt(du2), ref_u, rtol=1e-12, atol=1e-7)
    ref_rho = site_distance(site[:, None, :], site[None, :, :])
    np.testing.assert_allclose(np.sqrt(drho2), ref_rho, rtol=1e-10, atol=1e-7)


def test_log_weights_are_eq15(rng):
    drho2, du2 = rng.uniform(0, 2, 20), rng.uniform(0, 4, 20)
    sr, su = 0.7, 0.3
    w = np.exp(log_weights(drho2, du2, width_coefficient(sr), width_coefficient(su)))
    np.testing.assert_allclose(w, np.exp(-drho2 / (2 * sr**2) - du2 / (2 * su**2)), rtol=1e-14)


@pytest.mark.parametrize("sigma", [1e-300, 1e-160, 1e-8, 1.0, 1e8, 1e300])
def test_log_weights_finite_for_any_width(rng, sigma):
    drho2 = np.concatenate([[0.0], rng.uniform(0, 10, 9)])
    du2 = np.concatenate([[0.0], rng.uniform(0, 4, 9)])
    lw = log_weights(drho2, du2, width_coefficient(sigma), width_coefficient(sigma))
    assert np.isfinite(lw).all() and (lw <= 0).all() and lw[0] == 0.0
    w = normalized(lw)
    assert np.isfinite(w).all() and w.sum() == pytest.approx(1.0)


def test_shepard_limits():
    drho2 = np.array([0.5, 0.1, 0.3, 2.0])
    du2 = np.zeros(4)
    # sigma -> 0: the nearest example wins outright, no 0/0.
    w = normalized(log_weights(drho2, du2, width_coefficient(1e-200), 0.0))
    np.testing.assert_array_equal(w, [0, 1, 0, 0])
    # sigma -> infinity: uniform.
    w = normalized(log_weights(drho2, du2, width_coefficient(1e200), 0.0))
    np.testing.assert_allclose(w, 0.25, rtol=1e-15)


def test_unknown_metric_lists_the_choices(rng):
    with pytest.raises(ValueError, match=r"metric: expected one of \['ncc', 'ncc\+magnitude'\]"):
        ExampleKeys.build(np.zeros((2, 4)), np.ones((2, 9)), "cosine")
