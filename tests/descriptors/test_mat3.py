"""The single-window 3 x 3 closed forms (descriptors/_mat3.py) against numpy/scipy, and the
single window (closed forms) against the batch arithmetic (LAPACK) of WindowSet."""

import warnings

import numpy as np
import pytest
import scipy.linalg

from ddenrich.descriptors import (
    DegenerateWindowWarning,
    InvertedDeformationWarning,
    deformation_descriptor,
    mesh_quadrature,
)
from ddenrich.descriptors._mat3 import polar_rotation, well_conditioned_inverse
from ddenrich.descriptors._mls import WindowSet, single_window
from ddenrich.descriptors.synthetic import box_tet_mesh


def _random_spd(rng, cond):
    Q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    lam = np.geomspace(1.0, 1.0 / cond, 3) * rng.uniform(0.1, 10.0)
    return (Q * lam) @ Q.T


def test_well_conditioned_inverse_equals_numpy_and_refuses_ill_conditioned(rng):
    for cond in (1.0, 3.0, 30.0, 200.0):
        for _ in range(50):
            C = _random_spd(rng, cond)
            C = 0.5 * (C + C.T)
            inv = well_conditioned_inverse(C.ravel().tolist())
            if inv is None:  # allowed only where the bound det > 2.5e-4 tr^3 fails
                assert np.linalg.det(C) <= 2.5e-4 * np.trace(C) ** 3 * (1 + 1e-12)
                continue
            np.testing.assert_allclose(np.array(inv).reshape(3, 3), np.linalg.inv(C), rtol=1e-12 * cond,
                                       atol=1e-14 * np.abs(np.linalg.inv(C)).max() * cond)
    accepted = 0
    for _ in range(300):  # acceptance implies cond < 1e3
        C = _random_spd(rng, 10.0 ** rng.uniform(0, 5))
        if well_conditioned_inverse(C.ravel().tolist()) is not None:
            accepted += 1
            assert np.linalg.cond(C) < 1e3
    assert accepted > 30
    for C in (np.zeros((3, 3)), np.diag([1.0, 1.0, 0.0]), np.diag([1.0, 1.0, 1e-5]), -np.eye(3)):
        assert well_conditioned_inverse(C.ravel().tolist()) is None


@pytest.mark.parametrize("strain", [1e-6, 1e-2, 0.1, 0.5, 3.0])
def test_polar_rotation_equals_scipy_polar(rng, strain):
    """R of F = R S (Newton) against scipy.linalg.polar, for rotated, stretched and sheared F."""
    for _ in range(100):
        Q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        Q *= np.sign(np.linalg.det(Q))
        F = Q @ (np.eye(3) + strain * rng.normal(size=(3, 3)))
        R, det = polar_rotation(F.ravel().tolist())
        assert det == pytest.approx(np.linalg.det(F), rel=1e-12, abs=1e-15)
        if R is None:  # only for an inverted or nearly singular F
            assert det <= 1e-6 * (np.sum(F * F) / 3) ** 1.5
            continue
        R = np.array(R).reshape(3, 3)
        expect, _ = scipy.linalg.polar(F)
        np.testing.assert_allclose(R, expect, rtol=0, atol=1e-14 * np.linalg.cond(F))
        np.testing.assert_allclose(R @ R.T, np.eye(3), rtol=0, atol=1e-14)


def test_polar_rotation_limits():
    R, det = polar_rotation([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
    assert R == [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0] and det == 1.0  # exactly I
    assert polar_rotation(np.diag([-1.0, 1.0, 1.0]).ravel().tolist())[0] is None  # inverted
    assert polar_rotation(np.diag([1.0, 1.0, 1e-9]).ravel().tolist())[0] is None  # nearly singular
    assert polar_rotation(np.zeros(9).tolist()) == (None, 0.0)
    assert polar_rotation([np.nan] * 9)[0] is None


@pytest.fixture(scope="module")
def slab():
    nodes, tets = box_tet_mesh([0, 0, -0.4], [1, 1, 0], (12, 12, 5), jitter=0.15,
                               rng=np.random.default_rng(5))
    points, volumes, _ = mesh_quadrature(nodes, tets)
    return points, volumes


def _fields(rng, X):
    """Smooth dents with drags, a large rigid motion, a flattening (det F ~ 0) and an inversion."""
    out = []
    for amplitude in (1e-3, 0.03, 0.3):
        A = rng.normal(size=(3, 3)) * amplitude
        out.append(X @ A.T + amplitude * np.sin(3.0 * X @ rng.normal(size=(3, 3)).T))
    Q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    Q *= np.sign(np.linalg.det(Q))
    out.append(X @ Q.T - X + rng.normal(size=3))
    flat = np.zeros_like(X)
    flat[:, 2] = -X[:, 2]
    inverted = X * np.array([0.2, -0.1, -1.5])  # F = diag(1.2, 0.9, -0.5): distinct singular values
    return out + [flat, inverted]


def test_single_window_equals_the_batch_arithmetic(slab, rng):
    """One window (closed-form inverse and polar rotation) against the same window evaluated
    in a batch of two (LAPACK eigh and SVD) to 1e-12: vectors, G, R, t, det F; a flattened
    and an inverted state go through LAPACK for the single window too."""
    X, V = slab
    h, order = 0.12, 2
    for p in ([0.5, 0.5, 0.0], [0.3, 0.62, -0.1], [0.02, 0.5, 0.0]):
        p = np.asarray(p)
        one, index = single_window(X, V, p, h, order, 5.0)
        for u in _fields(rng, X):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", (InvertedDeformationWarning, DegenerateWindowWarning))
                batch = deformation_descriptor(X, V, u, np.stack([p, [0.5, 0.5, -0.2]]), h, order=order)
            window_u = np.ascontiguousarray((u if one.all_points else u[index]).T / h)
            vectors, G, R, t, det = one.evaluate(window_u)
            assert det[0] == pytest.approx(batch.det_F[0], rel=1e-12, abs=1e-13)
            np.testing.assert_allclose(G[0] + np.eye(3), batch.F[0], rtol=0, atol=1e-13)
            np.testing.assert_allclose(t[0] * h, batch.t[0], rtol=0, atol=1e-13)
            if abs(det[0]) < 1e-12:  # the flattening: the sign of det F ~ 0 (rounding) picks R
                assert np.isfinite(vectors).all() and np.linalg.det(R[0]) == pytest.approx(1.0)
                continue
            assert (det[0] <= 0) == bool(batch.inverted[0])
            scale = max(np.abs(batch.vector[0]).max(), 1e-300)
            # rigid: ~1e-15
            np.testing.assert_allclose(vectors[0], batch.vector[0], rtol=0, atol=1e-12 * scale + 1e-14)
            np.testing.assert_allclose(R[0], batch.R[0], rtol=0, atol=1e-13)
    assert isinstance(one, WindowSet) and one._single is not None  # the closed forms were used
