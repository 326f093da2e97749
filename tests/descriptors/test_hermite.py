"""Hermite tensors (docs/METHOD.md §1) against Gauss-Hermite quadrature and scipy."""

import itertools
import math

import numpy as np
import pytest
from numpy.polynomial.hermite_e import hermegauss
from scipy.special import eval_hermitenorm

from ddenrich.descriptors import hermite_tensors

MAX_ORDER = 6


def gauss_hermite_grid(degree):
    """Tensor-product Gauss-Hermite rule for the window omega: nodes (Q, 3), weights (Q,).

    hermegauss integrates against exp(-x^2/2) exactly up to polynomial degree
    2 * degree - 1 per axis; dividing by sqrt(2 pi) per axis gives the window omega.
    """
    x, w = hermegauss(degree)
    w = w / np.sqrt(2 * np.pi)
    nodes = np.array(list(itertools.product(x, x, x)))
    weights = np.array([a * b * c for a, b, c in itertools.product(w, w, w)])
    return nodes, weights


def random_symmetric(rng, n):
    """A random symmetric order-n tensor (symmetrised over all index permutations)."""
    T = rng.normal(size=(3,) * n)
    perms = list(itertools.permutations(range(n)))
    return sum(np.transpose(T, p) for p in perms) / len(perms)


def test_gram_matrix_of_all_components_is_exact_up_to_order_6():
    # integrand degree <= 12 per axis: 7 nodes are exact, use 8
    nodes, weights = gauss_hermite_grid(8)
    H = hermite_tensors(nodes, MAX_ORDER)
    for n in range(MAX_ORDER + 1):
        for m in range(MAX_ORDER + 1):
            A = H[n].reshape(len(nodes), -1)
            B = H[m].reshape(len(nodes), -1)
            gram = (A * weights[:, None]).T @ B
            expected = np.zeros_like(gram)
            if n == m:
                # <H_n[I], H_n[J]> = [k(I) == k(J)] k1! k2! k3! / n!, k(I) = axis counts of I
                counts = [tuple(I.count(j) for j in range(3)) for I in itertools.product(range(3), repeat=n)]
                for a, kI in enumerate(counts):
                    same = np.array([kJ == kI for kJ in counts])
                    expected[a, same] = math.prod(map(math.factorial, kI)) / math.factorial(n)
            np.testing.assert_allclose(gram, expected, atol=1e-12, err_msg=f"n={n}, m={m}")


def test_orthonormality_for_symmetric_coefficient_tensors(rng):
    nodes, weights = gauss_hermite_grid(8)
    H = hermite_tensors(nodes, MAX_ORDER)
    tau = [random_symmetric(rng, n) for n in range(MAX_ORDER + 1)]
    ups = [random_symmetric(rng, n) for n in range(MAX_ORDER + 1)]
    f = sum(np.tensordot(H[n], tau[n], axes=n) for n in range(MAX_ORDER + 1))
    g = sum(np.tensordot(H[n], ups[n], axes=n) for n in range(MAX_ORDER + 1))
    integral = np.sum(weights * f * g)
    expected = sum(np.sum(tau[n] * ups[n]) for n in range(MAX_ORDER + 1))
    assert integral == pytest.approx(expected, rel=1e-13, abs=1e-13)


def test_every_component_matches_scipy_eval_hermitenorm(rng):
    r = rng.normal(scale=2.5, size=(40, 3))
    H = hermite_tensors(r, MAX_ORDER)
    for n in range(MAX_ORDER + 1):
        assert H[n].shape == (40,) + (3,) * n
        for idx in itertools.product(range(3), repeat=n):
            k = [idx.count(j) for j in range(3)]
            expected = np.prod([eval_hermitenorm(k[j], r[:, j]) for j in range(3)], axis=0)
            expected /= math.sqrt(math.factorial(n))
            np.testing.assert_allclose(H[n][(slice(None),) + idx], expected, rtol=1e-12, atol=1e-12)


def test_second_order_tensor_is_the_papers_closed_form():
    r = np.array([[0.3, -1.2, 2.0]])
    H2 = hermite_tensors(r, 2)[2][0]
    x, y, z = r[0]
    expected = np.array(
        [[x * x - 1, x * y, x * z], [x * y, y * y - 1, y * z], [x * z, y * z, z * z - 1]]
    ) / np.sqrt(2)
    np.testing.assert_allclose(H2, expected, rtol=1e-14)


def test_tensors_are_symmetric_under_index_permutations(rng):
    H = hermite_tensors(rng.normal(size=(5, 3)), 4)
    for n in range(2, 5):
        for perm in itertools.permutations(range(1, n + 1)):
            np.testing.assert_array_equal(H[n], np.transpose(H[n], (0,) + perm))


def test_high_orders_and_large_arguments_do_not_overflow():
    # Order 6 at |r| = 1000: finite (He_6 ~ 1e18) and equal to scipy's values.
    r = np.array([[1000.0, -700.0, 3.0], [10.0, -10.0, 0.5]])
    H6 = hermite_tensors(r, 6)[6]
    assert np.all(np.isfinite(H6))
    expected = eval_hermitenorm(6, r[:, 0]) / math.sqrt(math.factorial(6))
    np.testing.assert_allclose(H6[:, 0, 0, 0, 0, 0, 0], expected, rtol=1e-12)


def test_order_25_in_one_axis_matches_scipy():
    # The recurrence is normalised, so no 25! (1.6e25) or He_25 overflow appears even
    # where the normalised value is moderate.
    from ddenrich.descriptors._hermite import normalized_hermite_1d

    x = np.array([-10.0, -1.0, 0.3, 7.0])
    he = normalized_hermite_1d(x, 25)
    for k in range(26):
        np.testing.assert_allclose(he[:, k], eval_hermitenorm(k, x) / math.sqrt(math.factorial(k)),
                                   rtol=1e-10)


def test_shapes_for_one_point_and_for_batches():
    assert [h.shape for h in hermite_tensors(np.zeros(3), 2)] == [(), (3,), (3, 3)]
    assert hermite_tensors(np.zeros((2, 4, 3)), 3)[3].shape == (2, 4, 3, 3, 3)


@pytest.mark.parametrize(
    ("r", "order", "error", "match"),
    [
        (np.zeros((4, 2)), 2, ValueError, "r: expected an array of shape"),
        (np.array([[np.nan, 0, 0]]), 2, ValueError, "r: expected finite values"),
        (np.zeros((4, 3)), -1, ValueError, "order"),
        (np.zeros((4, 3)), 2.5, TypeError, "order"),
    ],
)
def test_invalid_input_names_the_argument(r, order, error, match):
    with pytest.raises(error, match=match):
        hermite_tensors(r, order)
