"""Detail stamps: the detail displacement around a contact, rasterised on a G x G grid.

docs/METHOD.md §8. For an example with contact point ``p``, stamping frame
``B = [b_x b_y b_z]`` and detail displacement ``d(x) = u_fine(x) - u_coarse(x)`` at the fine
surface vertices ``x`` (rest configuration), the stamp holds the local-frame components
``B^T d`` at the grid nodes ``(phi_i, phi_j)`` of ``[-R, R]^2``::

    phi_i = -R + i * 2R / (G - 1),   i = 0..G-1          (both borders included)
    stamp[i, j] = w(phi_i) w(phi_j) B^T d(x(phi_i, phi_j))

where ``x(phi, varphi)`` is the point of the *contacted side* of the surface whose
orthogonal projection onto the tangent plane at ``p`` has coordinates
``(b_x . (x - p), b_y . (x - p)) = (phi, varphi)``, ``d`` there is the barycentric (linear)
interpolation of the vertex values inside the projected triangle that covers the node,
and ``w`` is the border taper. Array index ``[i, j]`` = (b_x coordinate phi_i, b_y
coordinate phi_j); see docs/INTERFACES.md "Stamps".

Rules (documented in docs/METHOD.md §8.2):

- **Same side.** A triangle takes part only if all three of its vertex normals satisfy
  ``n . b_z > 0``: the far side of a thin object (the underside of a plate, which overlaps
  the top in projection) and the walls joining the two sides never leak in.
- **Within R.** Only triangles whose projected bounding box meets ``[-R, R]^2`` are
  rasterised, and a node is covered only where the interpolated height
  ``z = b_z . (x - p)`` satisfies ``|z| <= R`` (the local box ``[-R, R]^3``): distant
  same-facing parts of the object are not part of the contact's neighbourhood.
- **Folds.** Where several same-side triangles cover a node (an overhang of the rest
  surface), the one nearest the contact plane (smallest ``|z|``) wins; equal ``|z|``
  (a node on an edge shared by two triangles, where the values agree) is broken by the
  larger interpolated ``n . b_z``, then by the lower triangle index (deterministic).
- **Taper.** ``w(s) = 1`` for ``|s| <= (1 - taper) R`` and the raised cosine
  ``w(s) = (1 - cos(pi (R - |s|) / (taper R))) / 2`` over the outer ``taper R``: w is
  C^1, 0 at the border, 1 inside; the stamp is multiplied by the separable product
  ``w(phi) w(varphi)``, so it is exactly zero on the grid's border. ``taper = 0`` disables
  it.
- **Mask.** ``mask[i, j]`` is True where a same-side triangle covers the node (before
  the taper); the stamp is 0 where the mask is False.
"""

from __future__ import annotations

import numpy as np

from ddenrich.runtime import border_taper

from ._arrays import _array

__all__ = ["make_stamp", "stamp_nodes", "taper_weights"]

#: Relative tolerance of the point-in-triangle test (nodes on an edge belong to both sides).
_INSIDE_TOL = 1e-10


def stamp_nodes(radius: float, resolution: int) -> np.ndarray:
    """The grid node coordinates ``phi_i = -R + i 2R/(G-1)``, ``i = 0..G-1``.

    Parameters
    ----------
    radius : float
        R > 0 (length).
    resolution : int
        G >= 2.

    Returns
    -------
    ndarray of shape (G,)
    """
    radius, resolution = _check_grid(radius, resolution)
    i = np.arange(resolution, dtype=np.float64)
    return -radius + i * (2.0 * radius / (resolution - 1))


def taper_weights(radius: float, resolution: int, taper: float) -> np.ndarray:
    """The separable border taper ``w(phi_i) w(phi_j)`` of a stamp.

    ``w(s) = 1`` for ``|s| <= (1 - taper) R``, else
    ``w(s) = (1 - cos(pi (R - |s|) / (taper R))) / 2`` (raised cosine: 0 at ``|s| = R``,
    1 with zero slope at ``|s| = (1 - taper) R``).

    Parameters
    ----------
    radius : float
        R > 0 (length).
    resolution : int
        G >= 2.
    taper : float
        Width of the taper as a fraction of R, in [0, 1]; 0 gives all ones.

    Returns
    -------
    ndarray of shape (G, G)
        ``W[i, j] = w(phi_i) w(phi_j)``.
    """
    w = border_taper(stamp_nodes(radius, resolution), radius, _check_taper(taper))
    return np.outer(w, w)


def make_stamp(
    surface_points,
    triangles,
    normals,
    detail,
    p,
    B,
    radius: float,
    resolution: int,
    taper: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Rasterise a detail displacement into a stamp in the example's frame (docs/METHOD.md §8.2).

    Parameters
    ----------
    surface_points : array_like of shape (S, 3)
        Rest positions of the (fine) surface vertices (length).
    triangles : array_like of int, shape (T, 3)
        Surface triangles, indices into ``surface_points`` (orientation not used).
    normals : array_like of shape (S, 3)
        Outward vertex normals (need not be unit; only the sign of ``n . b_z`` is used).
    detail : array_like of shape (S, 3)
        Detail displacement ``d = u_fine - u_coarse`` at the vertices, world components
        (length).
    p : array_like of shape (3,)
        Contact point (rest configuration).
    B : array_like of shape (3, 3)
        Stamping frame, columns ``[b_x b_y b_z]``, orthonormal and right-handed.
    radius : float
        R: the stamp covers ``[-R, R]^2`` in the frame's ``(b_x, b_y)`` coordinates.
    resolution : int
        G >= 2: nodes per side.
    taper : float, default 0
        Fraction of R over which the stamp is tapered to zero at its border (raised
        cosine, :func:`taper_weights`), in [0, 1].

    Returns
    -------
    stamp : ndarray of shape (G, G, 3)
        ``stamp[i, j] = w_ij B^T d(x_ij)``: local-frame components (length) at node
        ``(phi_i, phi_j)``; 0 where ``mask`` is False.
    mask : ndarray of bool, shape (G, G)
        True where a same-side surface triangle covers the node.

    Notes
    -----
    Cost: O(S) for the projection, then work only for the triangles near the stamp and
    the grid nodes inside their projected bounding boxes. Rules for same side, depth,
    folds and taper: see the module docstring.
    """
    X = _array(surface_points, "surface_points", (None, 3))
    S = X.shape[0]
    tri = _as_triangles(triangles, S)
    N = _array(normals, "normals", (S, 3))
    D = _array(detail, "detail", (S, 3))
    p = _array(p, "p", (3,))
    B = _as_frame(B)
    radius, G = _check_grid(radius, resolution)
    taper = _check_taper(taper)

    stamp = np.zeros((G, G, 3))
    mask = np.zeros((G, G), dtype=bool)
    if tri.shape[0] == 0:
        return stamp, mask

    q = (X - p) @ B  # (S, 3) local coordinates (phi, varphi, z)
    nz = N @ B[:, 2]  # (S,) n . b_z
    same = nz > 0.0

    # Candidate triangles: all vertices on the contacted side, projected bbox meets the square.
    qt = q[tri]  # (T, 3 vertices, 3 coords)
    lo = qt[:, :, :2].min(axis=1)
    hi = qt[:, :, :2].max(axis=1)
    cand = same[tri].all(axis=1)
    cand &= (hi[:, 0] >= -radius) & (lo[:, 0] <= radius) & (hi[:, 1] >= -radius) & (lo[:, 1] <= radius)
    cand &= qt[:, :, 2].min(axis=1) <= radius
    cand &= qt[:, :, 2].max(axis=1) >= -radius
    ids = np.flatnonzero(cand)
    if ids.size == 0:
        return stamp, mask
    qt, lo, hi = qt[ids], lo[ids], hi[ids]

    # Projected triangles: a, e1 = b - a, e2 = c - a; skip (near-)vertical ones.
    a = qt[:, 0, :2]
    e1 = qt[:, 1, :2] - a
    e2 = qt[:, 2, :2] - a
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    scale = np.maximum((e1**2).sum(1), (e2**2).sum(1))
    ok = np.abs(det) > 1e-12 * scale
    ids, qt, lo, hi, a, e1, e2, det = (v[ok] for v in (ids, qt, lo, hi, a, e1, e2, det))
    if ids.size == 0:
        return stamp, mask

    # Grid-index ranges of the projected bounding boxes (with a hair of slack for edges).
    step = 2.0 * radius / (G - 1)
    slack = 1e-9
    i0 = np.clip(np.ceil((lo[:, 0] + radius) / step - slack), 0, G - 1).astype(np.int64)
    i1 = np.clip(np.floor((hi[:, 0] + radius) / step + slack), 0, G - 1).astype(np.int64)
    j0 = np.clip(np.ceil((lo[:, 1] + radius) / step - slack), 0, G - 1).astype(np.int64)
    j1 = np.clip(np.floor((hi[:, 1] + radius) / step + slack), 0, G - 1).astype(np.int64)
    ni = np.maximum(i1 - i0 + 1, 0)
    nj = np.maximum(j1 - j0 + 1, 0)
    # A box left of/below the first node gives i1 < i0 after clipping: no nodes.
    ni[(hi[:, 0] + radius) / step + slack < 0] = 0
    nj[(hi[:, 1] + radius) / step + slack < 0] = 0
    ni[(lo[:, 0] + radius) / step - slack > G - 1] = 0
    nj[(lo[:, 1] + radius) / step - slack > G - 1] = 0
    count = ni * nj
    total = int(count.sum())
    if total == 0:
        return stamp, mask

    # One row per (triangle, node-in-its-box) pair.
    t = np.repeat(np.arange(ids.size), count)
    start = np.cumsum(count) - count
    k = np.arange(total) - start[t]
    ii = i0[t] + k // nj[t]
    jj = j0[t] + k % nj[t]
    phi = -radius + ii * step
    vphi = -radius + jj * step

    # Barycentric coordinates of the node in the projected triangle.
    rx = phi - a[t, 0]
    ry = vphi - a[t, 1]
    l1 = (rx * e2[t, 1] - ry * e2[t, 0]) / det[t]
    l2 = (e1[t, 0] * ry - e1[t, 1] * rx) / det[t]
    l0 = 1.0 - l1 - l2
    inside = (l0 >= -_INSIDE_TOL) & (l1 >= -_INSIDE_TOL) & (l2 >= -_INSIDE_TOL)
    lam = np.stack([l0, l1, l2], axis=1)[inside]
    t, ii, jj = t[inside], ii[inside], jj[inside]
    z = np.einsum("kv,kv->k", lam, qt[t, :, 2])
    near = np.abs(z) <= radius
    lam, t, ii, jj, z = lam[near], t[near], ii[near], jj[near], z[near]
    if t.size == 0:
        return stamp, mask

    # Fold rule: per node the smallest |z|, then the largest n.b_z, then the lowest triangle.
    tv = tri[ids[t]]  # (K, 3) vertex ids
    nzi = np.einsum("kv,kv->k", lam, nz[tv])
    node = ii * G + jj
    order = np.lexsort((ids[t], -nzi, np.abs(z), node))
    node_sorted = node[order]
    first = np.ones(order.size, dtype=bool)
    first[1:] = node_sorted[1:] != node_sorted[:-1]
    win = order[first]

    dloc = D @ B  # (S, 3): row s = B^T d_s
    values = np.einsum("kv,kvc->kc", lam[win], dloc[tv[win]])
    stamp[ii[win], jj[win]] = values
    mask[ii[win], jj[win]] = True
    if taper > 0.0:
        stamp *= taper_weights(radius, G, taper)[:, :, None]
    return stamp, mask


# -- validation -------------------------------------------------------------------------


def _as_triangles(triangles, n_points: int) -> np.ndarray:
    tri = np.asarray(triangles)
    if tri.ndim != 2 or tri.shape[1] != 3:
        raise ValueError(f"triangles: expected an integer array of shape (T, 3), got shape {tri.shape}")
    if tri.size and not np.issubdtype(tri.dtype, np.integer):
        raise TypeError(f"triangles: expected integer vertex indices, got dtype {tri.dtype}")
    tri = tri.astype(np.int64, copy=False)
    if tri.size and (tri.min() < 0 or tri.max() >= n_points):
        raise ValueError(
            f"triangles: expected indices in [0, {n_points - 1}] (surface_points has {n_points} rows), "
            f"got [{tri.min()}, {tri.max()}]"
        )
    return tri


def _as_frame(B) -> np.ndarray:
    B = _array(B, "B", (3, 3))
    err = np.abs(B.T @ B - np.eye(3)).max()
    if err > 1e-8:
        raise ValueError(f"B: expected orthonormal columns [b_x b_y b_z], got |B^T B - I| = {err:.2e}")
    det = np.linalg.det(B)
    if det < 0:
        raise ValueError(f"B: expected a right-handed frame (det B = +1), got det B = {det:.6f}")
    return B


def _check_grid(radius, resolution) -> tuple[float, int]:
    try:
        r = float(radius)
    except (TypeError, ValueError):
        raise TypeError(f"radius: expected a positive number, got {radius!r}") from None
    if not (np.isfinite(r) and r > 0):
        raise ValueError(f"radius: expected a positive finite number, got {radius!r}")
    if isinstance(resolution, bool) or not isinstance(resolution, (int, np.integer)):
        raise TypeError(f"resolution: expected an integer >= 2, got {resolution!r}")
    if resolution < 2:
        raise ValueError(f"resolution: expected an integer >= 2, got {resolution}")
    return r, int(resolution)


def _check_taper(taper) -> float:
    try:
        t = float(taper)
    except (TypeError, ValueError):
        raise TypeError(f"taper: expected a number in [0, 1], got {taper!r}") from None
    if not 0.0 <= t <= 1.0:
        raise ValueError(f"taper: expected a number in [0, 1], got {taper!r}")
    return t
