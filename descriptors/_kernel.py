"""Window sums of Gaussian-weighted Hermite products over (query, point) pairs.

Both descriptors need, per contact point p_k, sums over its window of the form

    S_k[a, b, c] = sum_m w_m f_m He_a(r_m1) He_b(r_m2) He_c(r_m3),   r_m = (x_m - p_k) / h,

for all exponent triples with a + b + c <= N (and several per-pair factors f_m). The
sum is separable in the last factor: with rows A[(a, b), m] = w_m He_a(r_m1) He_b(r_m2)
(a + b <= N) and columns C[c, m] = f_m He_c(r_m3), S_k = A_k C_k^T is one small matrix
product per contact point over its contiguous run of pairs. The per-pair work is then
~ (N + 1)(N + 2)/2 multiplications instead of one product chain per tensor component.

The one-dimensional polynomials are the plain He_k (recurrence He_{k+1} = x He_k - k He_{k-1});
the 1 / sqrt(n!) of the Hermite tensors is applied to the sums, and r is clipped to
|r_j| <= 40 where omega(r) = 0 in float64 anyway, so no power can overflow.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ._hermite import exponent_triples

GAUSS_NORM = (2.0 * math.pi) ** -1.5
_CLIP = 40.0


def gaussian_window(r):
    """omega(r) = (2 pi)^(-3/2) exp(-|r|^2 / 2) for r of shape (3, P) -> (P,)."""
    squared = r[0] * r[0]
    squared += r[1] * r[1]
    squared += r[2] * r[2]
    squared *= -0.5
    np.exp(squared, out=squared)
    squared *= GAUSS_NORM
    return squared


def window_coordinates(points_t, queries_t, pair_point, pair_query, h):
    """r = (x_m - p_k) / h per pair, from transposed coordinates; shape (3, P).

    ``points_t`` (3, M) and ``queries_t`` (3, K) are the transposed, C-contiguous
    coordinate arrays, so that each component of r is a contiguous row.
    """
    r = points_t.take(pair_point, axis=1)
    r -= queries_t.take(pair_query, axis=1)
    r *= 1.0 / h
    return r


def axis_hermite(r, order, clip=True):
    """He_k(r_j), k = 0..order, as three contiguous (order + 1, P) arrays (j = 0, 1, 2).

    ``r`` has shape (3, P). With ``clip`` the coordinates are first limited to
    |r_j| <= 40 (where the window is 0 in float64) so that no power overflows; callers
    whose pairs all have |r| <= 40 pass ``clip=False``.
    """
    result = []
    for axis in range(3):
        x = r[axis]
        if clip:
            x = np.minimum(np.maximum(x, -_CLIP), _CLIP)
        he = np.empty((order + 1, x.size))
        he[0] = 1.0
        if order >= 1:
            he[1] = x
        for k in range(1, order):
            np.multiply(x, he[k], out=he[k + 1])
            he[k + 1] -= k * he[k - 1]
        result.append(he)
    return result


@functools.cache
def pair_rows(order):
    """The (a, b) pairs with a + b <= order, in row order, and their lookup table."""
    rows = [(a, b) for a in range(order + 1) for b in range(order + 1 - a)]
    return rows, {ab: i for i, ab in enumerate(rows)}


def xy_rows(he, weight, order):
    """A[(a, b)] = weight He_a(r_1) He_b(r_2) for a + b <= order; shape (n_rows, P)."""
    rows, _ = pair_rows(order)
    weighted = he[0] * weight
    out = np.empty((len(rows), weight.size))
    for i, (a, b) in enumerate(rows):
        np.multiply(weighted[a], he[1][b], out=out[i])
    return out


def segment_products(A, C, starts):
    """Per-run matrix products A[:, run] @ C[:, run].T.

    Parameters
    ----------
    A : ndarray of shape (p, P)
    C : ndarray of shape (q, P)
    starts : ndarray of shape (Q,)
        Run starts (increasing, starts[0] == 0).

    Returns
    -------
    ndarray of shape (Q, p, q)
    """
    if starts.size == 1:  # one run: one product
        return (A @ C.T)[None]
    ends = np.append(starts[1:], A.shape[1])
    out = np.empty((starts.size, A.shape[0], C.shape[0]))
    Ct = C.T
    for k, (s, e) in enumerate(zip(starts.tolist(), ends.tolist())):
        np.matmul(A[:, s:e], Ct[s:e], out=out[k])
    return out


@functools.cache
def distinct_gather(order, first):
    """Index into the flattened (n_rows, order + 1) sums and 1/sqrt(n!) per distinct component.

    Components are concatenated over n = first..order in ``exponent_triples`` order.
    """
    _, lookup = pair_rows(order)
    index, scale = [], []
    for n in range(first, order + 1):
        for a, b, c in exponent_triples(n):
            index.append(lookup[(a, b)] * (order + 1) + c)
            scale.append(1.0 / math.sqrt(math.factorial(n)))
    return np.array(index, dtype=np.intp), np.array(scale)


def distinct_from_sums(sums, order, first):
    """Distinct Hermite-moment components from per-query sums S[..., (a, b), c].

    Parameters
    ----------
    sums : ndarray of shape lead + (n_rows, order + 1)
    Returns
    -------
    ndarray of shape lead + (n_distinct_total,)
    """
    index, scale = distinct_gather(order, first)
    flat = sums.reshape(sums.shape[:-2] + (sums.shape[-2] * sums.shape[-1],))
    return flat[..., index] * scale
