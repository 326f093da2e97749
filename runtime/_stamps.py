"""The stamp grid convention and bilinear lookup (docs/INTERFACES.md "Stamps").

A stamp of radius R and resolution G holds values at the nodes

    phi_i = -R + i * 2R / (G - 1),   i = 0..G-1        (both borders included)

array index ``[i, j]`` = (b_x coordinate phi_i, b_y coordinate phi_j), components in the
example's frame. Outside ``[-R, R]^2`` a stamp is 0. The acquisition side
(:func:`ddenrich.acquisition.stamps.make_stamp`) rasterises with the same convention.
"""

from __future__ import annotations

import numpy as np

from ._errors import as_positive_float, as_real_array

__all__ = ["stamp_coordinates", "sample_stamp", "bilinear_corners"]


def _check_resolution(resolution) -> int:
    if isinstance(resolution, (bool, np.bool_)) or not isinstance(resolution, (int, np.integer)):
        raise TypeError(f"resolution: expected an integer >= 2, got {resolution!r} ({type(resolution).__name__})")
    if resolution < 2:
        raise ValueError(f"resolution: expected an integer >= 2, got {resolution}")
    return int(resolution)


def stamp_coordinates(radius: float, resolution: int) -> np.ndarray:
    """The node coordinates of a stamp grid, ``phi_i = -R + i 2R/(G-1)``.

    Parameters
    ----------
    radius : float
        R > 0, the half-width of the stamp square (length).
    resolution : int
        G >= 2, nodes per side.

    Returns
    -------
    ndarray of shape (G,)
        ``phi_0 = -R`` .. ``phi_{G-1} = R``; the same along b_x (first array index) and
        b_y (second array index).
    """
    R = as_positive_float(radius, "radius")
    G = _check_resolution(resolution)
    return -R + np.arange(G, dtype=np.float64) * (2.0 * R / (G - 1))


def bilinear_corners(radius: float, resolution: int, coords: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flat node indices and bilinear weights of points in a stamp grid (no checks).

    Parameters
    ----------
    radius : float
        R > 0.
    resolution : int
        G >= 2.
    coords : ndarray of shape (K, 2)
        Stamp coordinates ``(phi, varphi)``.

    Returns
    -------
    index : ndarray of int64, shape (K, 4)
        Flat indices ``i * G + j`` of the four surrounding nodes
        ``(i0, j0), (i0, j0+1), (i0+1, j0), (i0+1, j0+1)``.
    weight : ndarray of shape (K, 4)
        Their bilinear weights ``(1-s)(1-t), (1-s)t, s(1-t), st``; all four are 0 for a
        point outside ``[-R, R]^2``, so a lookup there gives 0.
    """
    G = resolution
    u = (coords + radius) * ((G - 1) / (2.0 * radius))  # (K, 2) in grid units, 0..G-1
    inside = (u >= 0.0).all(axis=1) & (u <= G - 1).all(axis=1)
    i0 = np.clip(np.floor(u), 0, G - 2).astype(np.int64)
    f = np.clip(u - i0, 0.0, 1.0)
    s, t = f[:, 0], f[:, 1]
    base = i0[:, 0] * G + i0[:, 1]
    index = base[:, None] + np.array([0, 1, G, G + 1], dtype=np.int64)
    weight = np.stack([(1 - s) * (1 - t), (1 - s) * t, s * (1 - t), s * t], axis=1)
    weight *= inside[:, None]
    return index, weight


def sample_stamp(stamp, radius: float, coords) -> np.ndarray:
    """Bilinear lookup of a stamp at arbitrary stamp coordinates.

    ``Psi(phi, varphi) = sum over the 4 surrounding nodes of the bilinear weights times the
    node values``; exactly the node value at a node, linear along grid lines, and 0
    outside ``[-R, R]^2``.

    Parameters
    ----------
    stamp : array_like of shape (G, G, 3)
        Node values (0 where the stamp's mask is False), local-frame components.
    radius : float
        R > 0, the stamp's half-width (length).
    coords : array_like of shape (K, 2)
        Stamp coordinates ``(phi, varphi) = (b_x . (x - p), b_y . (x - p))``.

    Returns
    -------
    ndarray of shape (K, 3)
    """
    st = as_real_array(stamp, "stamp", (None, None, 3))
    G = st.shape[0]
    if st.shape[1] != G:
        raise ValueError(f"stamp: expected a square grid of shape (G, G, 3), got shape {st.shape}")
    _check_resolution(G)
    R = as_positive_float(radius, "radius")
    xy = as_real_array(coords, "coords", (None, 2))
    index, weight = bilinear_corners(R, G, xy)
    flat = st.reshape(G * G, 3)
    return np.einsum("kc,kcd->kd", weight, flat[index])
