"""Independent references for the descriptor tests, handed to tests as the ``ref`` fixture.

Everything here is written the slow, obvious way (loops over index tuples, scipy's
Hermite polynomials, numpy's least squares, scipy's polar decomposition, closed-form
Gaussian integrals over boxes) and shares no code with ``ddenrich.descriptors``.
"""

from __future__ import annotations

import itertools
import math
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.linalg
from scipy.special import eval_hermitenorm, ndtr


def hermite_component(r, indices):
    """H_n[i1..in](r) = prod_j He_{k_j}(r_j) / sqrt(n!) with scipy's He (r (M, 3))."""
    k = [indices.count(j) for j in range(3)]
    value = np.ones(r.shape[0])
    for j in range(3):
        value = value * eval_hermitenorm(k[j], r[:, j])
    return value / math.sqrt(math.factorial(len(indices)))


def window(r):
    return (2 * np.pi) ** -1.5 * np.exp(-0.5 * np.sum(r * r, axis=1))


def brute_site(points, volumes, p, h, order, density=None, cutoff=5.0, normalization="quadrature"):
    """Flat site vector at one p by direct summation over all points."""
    density = np.ones(len(points)) if density is None else density
    r = (points - p) / h
    inside = np.linalg.norm(r, axis=1) <= cutoff
    w = window(r) * volumes * inside / h**3
    out = []
    for n in range(order + 1):
        for idx in itertools.product(range(3), repeat=n):
            out.append(np.sum(w * density * hermite_component(r, idx)))
    out = np.array(out)
    if normalization == "paper":
        total = np.sum(w)
        out = out / total if total > 0 else 0 * out
    return out


def brute_deformation(points, volumes, u, p, h, order, cutoff=5.0):
    """(mu vector, F, R, t) at one p: weighted lstsq, scipy polar (det F > 0 only)."""
    d = points - p
    r = d / h
    inside = np.linalg.norm(r, axis=1) <= cutoff
    w = window(r) * volumes * inside / h**3
    design = np.hstack([np.ones((len(points), 1)), d]) * np.sqrt(w)[:, None]
    coef, *_ = np.linalg.lstsq(design, u * np.sqrt(w)[:, None], rcond=None)
    t, G = coef[0], coef[1:].T
    F = np.eye(3) + G
    R, _ = scipy.linalg.polar(F)
    assert np.linalg.det(R) > 0, "reference only valid for det F > 0"
    ubar = (points + u - p - t) @ R - d  # rows: R^T (.)
    out = []
    for n in range(1, order + 1):
        for c in range(3):
            for idx in itertools.product(range(3), repeat=n):
                out.append(np.sum(w * ubar[:, c] / h * hermite_component(r, idx)))
    # reorder to C order of (component, i1..in) per n
    vec, start = [], 0
    for n in range(1, order + 1):
        size = 3 * 3**n
        vec.append(np.array(out[start : start + size]))
        start += size
    return np.concatenate(vec), F, R, t


def box_site_exact(lower, upper, p, h, order):
    """Exact site vector of the box [lower, upper] (unit density, no cutoff).

    The window and the tensors factorise over the axes; per axis
    int_a^b phi He_0 = Phi(b) - Phi(a) and int_a^b phi He_k = phi(a) He_{k-1}(a) -
    phi(b) He_{k-1}(b) for k >= 1 (since (phi He_{k-1})' = -phi He_k).
    """
    a = (np.asarray(lower, float) - p) / h
    b = (np.asarray(upper, float) - p) / h
    phi = lambda s: np.exp(-s * s / 2) / np.sqrt(2 * np.pi)

    def integral(k, j):
        if k == 0:
            return ndtr(b[j]) - ndtr(a[j])
        return phi(a[j]) * eval_hermitenorm(k - 1, a[j]) - phi(b[j]) * eval_hermitenorm(k - 1, b[j])

    out = []
    for n in range(order + 1):
        for idx in itertools.product(range(3), repeat=n):
            k = [idx.count(j) for j in range(3)]
            out.append(np.prod([integral(k[j], j) for j in range(3)]) / math.sqrt(math.factorial(n)))
    return np.array(out)


def rotate_brute(G, T):
    """Eq. (18) by explicit loops over all index tuples."""
    n = G.ndim
    out = np.zeros_like(G)
    for i in itertools.product(range(3), repeat=n):
        total = 0.0
        for j in itertools.product(range(3), repeat=n):
            term = G[j]
            for a in range(n):
                term = term * T[i[a], j[a]]
            total += term
        out[i] = total
    return out


def random_rotation(rng):
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    if np.linalg.det(Q) < 0:
        Q[:, 0] *= -1
    return Q


def rotation_about(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


@pytest.fixture
def ref():
    """The independent reference implementations above."""
    return SimpleNamespace(
        hermite_component=hermite_component,
        brute_site=brute_site,
        brute_deformation=brute_deformation,
        box_site_exact=box_site_exact,
        rotate_brute=rotate_brute,
        random_rotation=random_rotation,
        rotation_about=rotation_about,
    )
