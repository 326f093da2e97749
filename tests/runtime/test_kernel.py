"""Kernel weights: the vectorised distances against ddenrich.descriptors, definiteness, limits.

Two kernels: "chordal" (the default; d_k = |z(mu) - z(mu')| of the descriptors' feature map,
d_k^2 = 2 d_u for "ncc") and "paper" (eq. 15 as printed, d_k = d_u)."""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.descriptors import (
    deformation_distance,
    deformation_features,
    deformation_kernel_distance,
    site_distance,
)
from ddenrich.runtime import KERNELS, METRICS
from ddenrich.runtime._kernel import ExampleKeys, log_weights, normalized, width_coefficient


def _keys(rng, n=30, d_rho=40, d_u=36, metric="ncc", kernel="chordal"):
    site = rng.normal(size=(n, d_rho))
    de = rng.normal(size=(n, d_u)) * rng.uniform(0.01, 3.0, size=(n, 1))
    de[3] = 0.0  # rest states: the limits of docs/METHOD.md §6.1
    de[7] = 1e-14
    return site, de, ExampleKeys.build(site, de, metric, kernel)


def _log_amplitude(a, b):
    """Independent: ln((|a| + eps) / (|b| + eps)) with numpy.linalg.norm."""
    return np.log((np.linalg.norm(a, axis=-1) + 1e-12) / (np.linalg.norm(b, axis=-1) + 1e-12))


def _reference_dk2(d, de, metric, kernel):
    """The kernel's deformation term from ddenrich.descriptors.deformation_distance."""
    du = deformation_distance(d, de, metric="ncc")
    if kernel == "paper":
        return deformation_distance(d, de, metric=metric) ** 2
    return 2.0 * du + (_log_amplitude(d, de) ** 2 if metric == "ncc+magnitude" else 0.0)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("metric", METRICS)
def test_query_distances_equal_the_descriptor_functions(rng, metric, kernel):
    site, de, keys = _keys(rng, metric=metric, kernel=kernel)
    queries = [(rng.normal(size=40), rng.normal(size=36)), (site[5], de[5]), (site[0], np.zeros(36)),
               (rng.normal(size=40), de[3]), (site[2], 1e3 * de[2]), (site[4], de[4] * (1 + 1e-9))]
    for s, d in queries:
        drho2, dk2 = keys.sq_distances(s, d)
        # the Gram expansion |s|^2 + |s_j|^2 - 2 s . s_j: its rounding, ~1e-16 of those squares,
        # is the tolerance (its square root at a key, ~1e-7, is the BLAS kernel's last bits)
        gram = 1e-14 * float((s @ s + (site**2).sum(1)).max())
        np.testing.assert_allclose(drho2, site_distance(s, site) ** 2, rtol=1e-10, atol=gram)
        np.testing.assert_allclose(dk2, _reference_dk2(d, de, metric, kernel), rtol=1e-12, atol=1e-12)
        if kernel == "chordal":
            np.testing.assert_allclose(dk2, deformation_kernel_distance(d, de, metric=metric) ** 2,
                                       rtol=1e-12, atol=1e-13)


def test_chordal_feature_distance_is_twice_ncc(rng):
    """|z - z'|^2 = 2 d_u exactly (eq. 14 with its limits), rest states included."""
    a = rng.normal(size=(50, 36)) * rng.uniform(1e-6, 1e3, size=(50, 1))
    b = rng.normal(size=(50, 36))
    a[:5], b[3:8] = 0.0, 0.0  # both at rest (3, 4), exactly one (0-2, 5-7)
    b[10] = -a[10]  # opposite fields: d_u = 2
    b[11] = 7.0 * a[11]  # same shape: d_u = 0
    du = deformation_distance(a, b)
    np.testing.assert_allclose(deformation_kernel_distance(a, b) ** 2, 2.0 * du, rtol=1e-14, atol=1e-15)
    np.testing.assert_array_equal(du[[3, 4]], 0.0)
    np.testing.assert_array_equal(du[[0, 1, 2, 5, 6, 7]], 1.0)
    assert du[10] == pytest.approx(2.0) and du[11] == pytest.approx(0.0, abs=1e-15)
    z = deformation_features(a, metric="ncc+magnitude")
    assert z.shape == (50, 38)
    # unit or the rest direction
    np.testing.assert_allclose(np.linalg.norm(z[:, :37], axis=1), 1.0, rtol=1e-14)
    np.testing.assert_allclose(z[:, 37], np.log(np.linalg.norm(a, axis=1) + 1e-12), rtol=1e-14)


@pytest.mark.parametrize("metric", METRICS)
def test_chordal_kernel_matrix_is_positive_definite_and_the_paper_kernel_is_not(rng, metric):
    """Phi of the chordal kernel is a Gaussian of Euclidean feature distances: positive
    (semi-)definite on random sets, rest states and near-duplicates included. Eq. (15) as
    printed (a Gaussian of d_u^2) is indefinite on such sets."""
    worst = {"chordal": np.inf, "paper": np.inf}
    for _ in range(40):
        n, d = int(rng.integers(5, 40)), int(rng.choice([9, 36]))
        site = rng.normal(size=(n, 4)) * 0.01
        de = rng.normal(size=(n, d)) * rng.uniform(0.1, 2.0, size=(n, 1))
        de[rng.integers(0, n)] = 0.0
        de[-1] = de[0] * (1 + 1e-7)  # a near-duplicate
        for kernel in worst:
            drho2, dk2 = ExampleKeys.build(site, de, metric, kernel).pairwise_sq_distances()
            for su in (0.1, 0.3, 1.0, 3.0):
                phi = np.exp(log_weights(drho2, dk2, width_coefficient(1.0), width_coefficient(su)))
                worst[kernel] = min(worst[kernel], np.linalg.eigvalsh(phi)[0])
    assert worst["chordal"] >= -1e-12
    assert worst["paper"] < -0.05


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("metric", METRICS)
def test_batched_queries_equal_single_ones(rng, metric, kernel):
    site, de, keys = _keys(rng, metric=metric, kernel=kernel)
    S, D = rng.normal(size=(5, 40)), rng.normal(size=(5, 36))
    D[1] = 0.0
    drho2, du2 = keys.sq_distances(S, D)
    for k in range(5):
        a, b = keys.sq_distances(S[k], D[k])
        np.testing.assert_allclose(drho2[k], a, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(du2[k], b, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("metric", METRICS)
def test_pairwise_distances_symmetric_zero_diagonal_and_equal_to_reference(rng, metric, kernel):
    site, de, keys = _keys(rng, metric=metric, kernel=kernel)
    drho2, du2 = keys.pairwise_sq_distances()
    np.testing.assert_array_equal(drho2, drho2.T)
    np.testing.assert_array_equal(du2, du2.T)
    assert np.all(np.diag(drho2) == 0) and np.all(np.diag(du2) == 0)
    ref = _reference_dk2(de[:, None, :], de[None, :, :], metric, kernel)
    np.fill_diagonal(ref, 0.0)
    np.testing.assert_allclose(np.sqrt(du2), np.sqrt(ref), rtol=1e-12, atol=1e-7)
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
    with pytest.raises(ValueError, match=r"kernel: expected one of \['chordal', 'paper'\]"):
        ExampleKeys.build(np.zeros((2, 4)), np.ones((2, 9)), "ncc", "gaussian")
