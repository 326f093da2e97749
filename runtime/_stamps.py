"""The stamp grid convention and bilinear lookup (docs/INTERFACES.md "Stamps").

A stamp of radius R and resolution G holds values at the nodes

    phi_i = -R + i * 2R / (G - 1),   i = 0..G-1        (both borders included)

array index ``[i, j]`` = (b_x coordinate phi_i, b_y coordinate phi_j), components in the
example's frame. Outside ``[-R, R]^2`` a stamp is 0. The acquisition side
(:func:`ddenrich.acquisition.sites.stamps.make_stamp`) rasterises with the same convention.
"""

from __future__ import annotations

import numpy as np

from ddenrich.descriptors import as_positive_float, as_real_array

__all__ = ["stamp_coordinates", "sample_stamp", "bilinear_corners", "border_taper"]


def _check_resolution(resolution) -> int:
    if isinstance(resolution, (bool, np.bool_)) or not isinstance(resolution, (int, np.integer)):
        raise TypeError(f"resolution: expected an integer >= 2, got {resolution!r} "
                        f"({type(resolution).__name__})")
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
    u = coords + radius
    u *= (G - 1) / (2.0 * radius)  # (K, 2) in grid units, 0..G-1
    clipped = np.clip(u, 0.0, G - 1)
    inside = (clipped == u).all(axis=1)  # 0 <= u <= G - 1 in both coordinates
    i0 = np.minimum(np.floor(clipped), G - 2)
    f = clipped - i0  # in [0, 1] (equal to u - i0 where inside)
    i0 = i0.astype(np.int64)
    index = (i0 @ np.array([G, 1], dtype=np.int64))[:, None] + np.array([0, 1, G, G + 1], dtype=np.int64)
    st = np.empty((f.shape[0], 2, 2))  # per point and axis: (1 - f, f)
    np.subtract(1.0, f, out=st[:, :, 0])
    st[:, :, 1] = f
    weight = (st[:, 0, :, None] * st[:, 1, None, :]).reshape(-1, 4)  # (1-s)(1-t), (1-s)t, s(1-t), st
    if not inside.all():
        weight *= inside[:, None]
    return index, weight


def sample_stamp(stamp, radius: float, coords, mask=None) -> np.ndarray:
    """Bilinear lookup of a stamp at arbitrary stamp coordinates (mask-aware with a mask).

    Without a mask: ``Psi(phi, varphi) = sum_q w_q Psi_q`` over the 4 surrounding nodes q with
    the bilinear weights w_q; exactly the node value at a node, linear along grid lines, and
    0 outside ``[-R, R]^2``.

    With a mask (or a coverage f in [0, 1]): ``sum_q w_q Psi_q / max(sum_q w_q f_q, 1/2)``,
    i.e. the bilinear interpolation renormalised over the covered corners (the stamp is 0 at
    uncovered nodes), which fades to 0 continuously where less than half of the lookup's
    weight is covered. Equal to the plain lookup where all four corners are covered.

    Parameters
    ----------
    stamp : array_like of shape (G, G, 3)
        Node values (0 where the stamp's mask is False), local-frame components.
    radius : float
        R > 0, the stamp's half-width (length).
    coords : array_like of shape (K, 2)
        Stamp coordinates ``(phi, varphi) = (b_x . (x - p), b_y . (x - p))``.
    mask : array_like of bool or float, shape (G, G), optional
        Coverage mask (or blended coverage in [0, 1]).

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
    value = np.einsum("kc,kcd->kd", weight, flat[index])
    if mask is not None:
        m = np.asarray(mask)
        if m.dtype == bool:
            m = m.astype(np.float64)
        m = as_real_array(m, "mask", (G, G))
        den = np.einsum("kc,kc->k", weight, m.reshape(-1)[index])
        value /= np.maximum(den, 0.5)[:, None]
    return value


def border_taper(s: np.ndarray, radius: float, taper: float) -> np.ndarray:
    """The stamp's border taper ``w(s)`` of one coordinate (docs/METHOD.md §8).

    ``w(s) = 1`` for ``|s| <= (1 - taper) R``, ``(1 - cos(pi (R - |s|) / (taper R))) / 2``
    in the outer band (a raised cosine, C^1), 0 for ``|s| >= R``; all ones for
    ``taper = 0`` inside ``[-R, R]``. A stamp's taper is the product ``w(phi) w(varphi)``.
    """
    s = np.asarray(s, dtype=np.float64)
    if taper <= 0.0:
        return (np.abs(s) <= radius).astype(np.float64)
    u = np.clip((radius - np.abs(s)) / (taper * radius), 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(np.pi * u))
