"""The stamp grid convention (docs/INTERFACES.md "Stamps") and bilinear lookup."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from ddenrich.runtime import sample_stamp, stamp_coordinates


def test_coordinates_follow_the_convention():
    R, G = 0.06, 48
    phi = stamp_coordinates(R, G)
    assert phi.shape == (G,)
    np.testing.assert_allclose(phi, [-R + i * 2 * R / (G - 1) for i in range(G)], rtol=0, atol=1e-15)
    assert phi[0] == -R and phi[-1] == pytest.approx(R, abs=1e-15)


def test_coordinates_equal_the_acquisition_side():
    """The acquisition rasterises on the same nodes (one convention, two writers)."""
    import ddenrich.acquisition.sites.stamps as stamps
    for R, G in ((0.06, 48), (1.0, 2), (0.3, 17)):
        np.testing.assert_array_equal(stamp_coordinates(R, G), stamps.stamp_nodes(R, G))


def test_lookup_at_the_nodes_is_the_node_value(rng):
    R, G = 0.5, 9
    st = rng.normal(size=(G, G, 3))
    phi = stamp_coordinates(R, G)
    I, J = np.meshgrid(np.arange(G), np.arange(G), indexing="ij")
    coords = np.stack([phi[I.ravel()], phi[J.ravel()]], axis=1)
    np.testing.assert_allclose(sample_stamp(st, R, coords), st.reshape(-1, 3), rtol=0, atol=1e-15)


def test_lookup_equals_scipy_linear_interpolation(rng):
    R, G = 0.3, 12
    st = rng.normal(size=(G, G, 3))
    phi = stamp_coordinates(R, G)
    ref = RegularGridInterpolator((phi, phi), st, method="linear")
    coords = rng.uniform(-R, R, size=(500, 2))
    np.testing.assert_allclose(sample_stamp(st, R, coords), ref(coords), rtol=0, atol=1e-13)


def test_lookup_reproduces_bilinear_functions_exactly(rng):
    R, G = 1.0, 7
    phi = stamp_coordinates(R, G)
    X, Y = np.meshgrid(phi, phi, indexing="ij")
    a = rng.normal(size=(4, 3))
    f = lambda x, y: a[0] + np.multiply.outer(x, a[1]) + np.multiply.outer(y, a[2]) + np.multiply.outer(x * y,
                                                                                                        a[3])
    st = f(X, Y)
    c = rng.uniform(-R, R, size=(200, 2))
    np.testing.assert_allclose(sample_stamp(st, R, c), f(c[:, 0], c[:, 1]), rtol=0, atol=1e-13)


def test_outside_the_square_is_zero(rng):
    R, G = 0.2, 5
    st = rng.normal(size=(G, G, 3)) + 10.0
    coords = np.array([[R * 1.0001, 0.0], [0.0, -R * 1.01], [3 * R, 3 * R], [-R, R]])
    out = sample_stamp(st, R, coords)
    np.testing.assert_array_equal(out[:3], 0.0)
    np.testing.assert_allclose(out[3], st[0, -1], rtol=1e-14)  # the corner itself is inside


@pytest.mark.parametrize(
    "args, name",
    [
        ((np.zeros((4, 4)), 1.0, np.zeros((1, 2))), "stamp"),
        ((np.zeros((4, 5, 3)), 1.0, np.zeros((1, 2))), "stamp"),
        ((np.zeros((4, 4, 3)), -1.0, np.zeros((1, 2))), "radius"),
        ((np.zeros((4, 4, 3)), float("nan"), np.zeros((1, 2))), "radius"),
        ((np.zeros((4, 4, 3)), 1.0, np.zeros((1, 3))), "coords"),
        ((np.zeros((4, 4, 3)), 1.0, np.array([[np.nan, 0.0]])), "coords"),
        ((np.zeros((4, 4, 3), dtype=complex), 1.0, np.zeros((1, 2))), "stamp"),
    ],
)
def test_bad_lookup_input_names_the_argument(args, name):
    with pytest.raises((ValueError, TypeError), match=name):
        sample_stamp(*args)


@pytest.mark.parametrize("G", [1, 0, 2.5, True])
def test_bad_resolution(G):
    with pytest.raises((ValueError, TypeError), match="resolution"):
        stamp_coordinates(1.0, G)
