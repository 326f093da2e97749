"""Multivariate Hermite tensors H_n (docs/METHOD.md §1, paper eq. 3).

``H_n`` is the symmetric order-n tensor whose component with index tuple (i1..in) is

    H_n[i1..in](r) = He_k1(r1) He_k2(r2) He_k3(r3) / sqrt(n!)

with k_j the number of times axis j occurs in (i1..in) and He_k the probabilists'
Hermite polynomials. We evaluate the *normalised* one-dimensional polynomials
``he_k = He_k / sqrt(k!)`` by their three-term recurrence

    he_0 = 1,  he_1 = x,  he_{k+1} = (x he_k - sqrt(k) he_{k-1}) / sqrt(k + 1),

which never forms a factorial, and use

    H_n[i1..in] = he_k1(r1) he_k2(r2) he_k3(r3) / sqrt(multinomial(n; k1, k2, k3)),

because sqrt(k1! k2! k3! / n!) = 1 / sqrt(n! / (k1! k2! k3!)). The multinomial is an
exact Python integer.

Symmetric tensors are handled through their *distinct* components, the exponent
triples (k1, k2, k3) with k1 + k2 + k3 = n (``(n + 1)(n + 2) / 2`` of them), and expanded to
the full 3**n components at the end (``expand_symmetric``).
"""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np

from ._validation import as_integer, as_real_array

__all__ = ["hermite_tensors"]


def hermite_tensors(r, order):
    """Multivariate Hermite tensors H_0..H_order at points ``r`` (docs/METHOD.md §1, eq. 3).

    Parameters
    ----------
    r : array_like of shape (..., 3)
        Evaluation points in window units, r = (x - p) / h. Typically (M, 3).
    order : int
        Highest tensor order N >= 0.

    Returns
    -------
    list of ndarray
        ``[H_0, H_1, ..., H_N]``; ``H_n`` has shape ``r.shape[:-1] + (3,) * n``, float64.
        ``H_0`` is all ones; ``H_1 = r``; ``H_2 = (r r^T - I) / sqrt(2)``.

    Notes
    -----
    Component (i1..in) is ``He_k1(r1) He_k2(r2) He_k3(r3) / sqrt(n!)`` (k_j = how often
    axis j occurs among the indices), evaluated with the normalised three-term
    recurrence of the probabilists' Hermite polynomials (no factorials, no Rodrigues
    derivatives). The tensors are orthonormal under the Gaussian window
    ``omega(r) = (2 pi)^(-3/2) exp(-|r|^2 / 2)``: for symmetric tensors tau_n, upsilon_m,
    ``integral omega (tau_n . H_n)(upsilon_m . H_m) dV = delta_nm tau_n . upsilon_n``.

    Examples
    --------
    >>> import numpy as np
    >>> from ddenrich.descriptors import hermite_tensors
    >>> H = hermite_tensors(np.array([[1.0, 2.0, 0.0]]), 2)
    >>> H[2][0] * np.sqrt(2)
    array([[ 0.,  2.,  0.],
           [ 2.,  3.,  0.],
           [ 0.,  0., -1.]])
    """
    order = as_integer(order, "order")
    r = as_real_array(r, "r", (..., 3))
    he = normalized_hermite_1d(r, order)
    batch = r.shape[:-1]
    tensors = []
    for n in range(order + 1):
        distinct = distinct_components(he, n)
        tensors.append(expand_symmetric(distinct, n).reshape(batch + (3,) * n))
    return tensors


def normalized_hermite_1d(x, order):
    """``he_k(x) = He_k(x) / sqrt(k!)`` for k = 0..order by the three-term recurrence.

    Parameters
    ----------
    x : ndarray of shape S
    order : int

    Returns
    -------
    ndarray of shape S + (order + 1,)
    """
    x = np.asarray(x, dtype=np.float64)
    out = np.empty(x.shape + (order + 1,))
    out[..., 0] = 1.0
    if order >= 1:
        out[..., 1] = x
    for k in range(1, order):
        out[..., k + 1] = (x * out[..., k] - math.sqrt(k) * out[..., k - 1]) / math.sqrt(k + 1)
    return out


@functools.cache
def exponent_triples(n: int) -> tuple[tuple[int, int, int], ...]:
    """Distinct components of a symmetric order-n tensor as exponent triples (k1, k2, k3).

    Ordered lexicographically by descending k1 then k2, e.g. n = 2:
    (2,0,0), (1,1,0), (1,0,1), (0,2,0), (0,1,1), (0,0,2).
    """
    return tuple(
        (k1, k2, n - k1 - k2) for k1 in range(n, -1, -1) for k2 in range(n - k1, -1, -1)
    )


@functools.cache
def inverse_sqrt_multinomials(n: int) -> np.ndarray:
    """``1 / sqrt(n! / (k1! k2! k3!))`` for each exponent triple of order n, shape (n_distinct,)."""
    values = [
        math.factorial(n) // (math.factorial(a) * math.factorial(b) * math.factorial(c))
        for a, b, c in exponent_triples(n)
    ]
    return 1.0 / np.sqrt(np.array(values, dtype=np.float64))


@functools.cache
def full_to_distinct(n: int) -> np.ndarray:
    """For each of the 3**n full index tuples (C order), the position of its exponent triple."""
    lookup = {triple: pos for pos, triple in enumerate(exponent_triples(n))}
    index = np.empty(3**n, dtype=np.intp)
    for flat, indices in enumerate(itertools.product(range(3), repeat=n)):
        index[flat] = lookup[(indices.count(0), indices.count(1), indices.count(2))]
    index.setflags(write=False)
    return index


def distinct_components(he, n):
    """Distinct components of H_n from the normalised 1-D values.

    Parameters
    ----------
    he : ndarray of shape S + (3, N + 1)
        ``normalized_hermite_1d(r, N)`` with N >= n.
    n : int

    Returns
    -------
    ndarray of shape S + (n_distinct,)
        ``he_k1(r1) he_k2(r2) he_k3(r3) / sqrt(multinomial)`` per exponent triple.
    """
    triples = exponent_triples(n)
    out = np.empty(he.shape[:-2] + (len(triples),))
    for pos, (a, b, c) in enumerate(triples):
        out[..., pos] = he[..., 0, a] * he[..., 1, b] * he[..., 2, c]
    out *= inverse_sqrt_multinomials(n)
    return out


def expand_symmetric(distinct, n):
    """Full 3**n components (C order, last axis) from the distinct ones (last axis)."""
    return np.take(distinct, full_to_distinct(n), axis=-1)
