"""Surface geometry for binding: neighbour lists (CSR) and closest points on triangles."""

from __future__ import annotations

import numpy as np

from ddenrich.descriptors import first_nearest

__all__ = ["CellLists", "match_rows", "radius_neighbours", "vertex_triangles", "two_ring_triangles",
           "closest_on_triangles", "Csr", "TriangleGeometry", "project_on_triangles", "coordinate_scale"]


class Csr:
    """Compressed rows of integer lists: ``row(i) = indices[indptr[i]:indptr[i + 1]]``."""

    __slots__ = ("indptr", "indices")

    def __init__(self, indptr: np.ndarray, indices: np.ndarray):
        self.indptr = indptr
        self.indices = indices

    def row(self, i: int) -> np.ndarray:
        return self.indices[self.indptr[i]:self.indptr[i + 1]]

    @property
    def sizes(self) -> np.ndarray:
        return np.diff(self.indptr)

    @classmethod
    def from_pairs(cls, rows: np.ndarray, cols: np.ndarray, n_rows: int) -> "Csr":
        order = np.lexsort((cols, rows))
        rows, cols = rows[order], cols[order]
        indptr = np.zeros(n_rows + 1, dtype=np.int64)
        np.add.at(indptr, rows + 1, 1)
        return cls(np.cumsum(indptr), np.ascontiguousarray(cols, dtype=np.int64))


def radius_neighbours(queries: np.ndarray, points: np.ndarray, radius: float, *, chunk: int = 1 << 22) -> Csr:
    """For every query, the indices of the points within ``radius`` (sorted).

    Parameters
    ----------
    queries : ndarray of shape (S, 3)
    points : ndarray of shape (M, 3)
    radius : float

    Returns
    -------
    Csr with S rows.

    Notes
    -----
    Dense distances in chunks of ``chunk`` pairs (a bind-time cost of O(S M)).
    """
    S, M = queries.shape[0], points.shape[0]
    psq = np.einsum("ij,ij->i", points, points)
    rows_all, cols_all = [], []
    step = max(1, chunk // max(1, M))
    r2 = radius * radius
    for s0 in range(0, S, step):
        q = queries[s0:s0 + step]
        d2 = np.einsum("ij,ij->i", q, q)[:, None] + psq[None, :] - 2.0 * (q @ points.T)
        r, c = np.nonzero(d2 <= r2 * (1 + 1e-12) + 1e-300)
        rows_all.append(r + s0)
        cols_all.append(c)
    rows = np.concatenate(rows_all) if rows_all else np.zeros(0, np.int64)
    cols = np.concatenate(cols_all) if cols_all else np.zeros(0, np.int64)
    return Csr.from_pairs(rows.astype(np.int64), cols.astype(np.int64), S)


def vertex_triangles(triangles: np.ndarray, n_vertices: int) -> Csr:
    """The triangles incident to every vertex."""
    T = triangles.shape[0]
    return Csr.from_pairs(triangles.ravel().astype(np.int64), np.repeat(np.arange(T, dtype=np.int64), 3),
                          n_vertices)


def two_ring_triangles(triangles: np.ndarray, n_vertices: int) -> Csr:
    """Per vertex, the triangles incident to it or to one of its edge neighbours."""
    inc = vertex_triangles(triangles, n_vertices)
    # (v, u) for every pair of vertices sharing a triangle, v = u included
    v = np.repeat(triangles, 3, axis=1).ravel().astype(np.int64)
    u = np.tile(triangles, (1, 3)).ravel().astype(np.int64)
    pair = np.unique(v * n_vertices + u)
    v, u = pair // n_vertices, pair % n_vertices
    # expand each u into its incident triangles
    lengths = inc.sizes[u]
    starts = inc.indptr[u]
    total = int(lengths.sum())
    offset = np.arange(total) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    cols = inc.indices[np.repeat(starts, lengths) + offset]
    rows = np.repeat(v, lengths)
    T = max(1, triangles.shape[0])
    key = np.unique(rows * T + cols)
    return Csr.from_pairs(key // T, key % T, n_vertices)


def closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray,
                         c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest points of triangles ``(a, b, c)`` to ``p`` as barycentric coordinates.

    Parameters
    ----------
    p : ndarray of shape (3,)
    a, b, c : ndarrays of shape (T, 3)

    Returns
    -------
    d2 : ndarray of shape (T,)
        Squared distances.
    bary : ndarray of shape (T, 3)
        ``closest = bary[:, 0] a + bary[:, 1] b + bary[:, 2] c`` (non-negative, sum 1).

    Notes
    -----
    Per triangle the candidates are the plane projection (when inside) and the closest
    points of the edges (a, b), (b, c), (a, c); the first of those whose distance ties with
    the smallest wins (:func:`ddenrich.descriptors._ties.first_nearest`, the coordinates'
    largest magnitude as the scale; docs/METHOD.md §5.7). The nearest triangle is then
    ``first_nearest(d2, coordinate_scale(p, a, b, c))``.
    """
    T = a.shape[0]
    ab, ac = b - a, c - a
    ap = p - a
    # Projection onto the plane, solved in the (ab, ac) basis.
    d00 = np.einsum("ij,ij->i", ab, ab)
    d01 = np.einsum("ij,ij->i", ab, ac)
    d11 = np.einsum("ij,ij->i", ac, ac)
    d20 = np.einsum("ij,ij->i", ap, ab)
    d21 = np.einsum("ij,ij->i", ap, ac)
    den = d00 * d11 - d01 * d01
    ok = den > 1e-30 * np.maximum(d00 * d11, 1e-300)
    safe = np.where(ok, den, 1.0)
    v = (d11 * d20 - d01 * d21) / safe
    w = (d00 * d21 - d01 * d20) / safe
    u = 1.0 - v - w
    inside = ok & (u >= 0) & (v >= 0) & (w >= 0)
    cand_bary = [np.stack([u, v, w], axis=1)]
    cand_ok = [inside]
    # Closest points on the three edges.
    for (i, j, e0, e1) in ((0, 1, a, b), (1, 2, b, c), (0, 2, a, c)):
        e = e1 - e0
        ee = np.einsum("ij,ij->i", e, e)
        t = np.clip(np.einsum("ij,ij->i", p - e0, e) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
        bary = np.zeros((T, 3))
        bary[:, i] = 1.0 - t
        bary[:, j] += t
        cand_bary.append(bary)
        cand_ok.append(np.ones(T, dtype=bool))
    d2 = np.empty((T, len(cand_bary)))
    for at, (bary, valid) in enumerate(zip(cand_bary, cand_ok)):
        q = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
        d2[:, at] = np.where(valid, np.einsum("ij,ij->i", q - p, q - p), np.inf)
    which = first_nearest(d2, coordinate_scale(p, a, b, c))
    rows = np.arange(T)
    return d2[rows, which], np.stack(cand_bary)[which, rows]


def coordinate_scale(*arrays) -> float:
    """The largest coordinate magnitude of the arrays (the scale of their rounding, for the
    distance ties of :func:`ddenrich.descriptors._ties.first_nearest`); 0 for empty arrays."""
    return max((float(np.abs(x).max()) for x in arrays if np.size(x)), default=0.0)


class CellLists:
    """Neighbour lists per grid cell instead of per vertex (memory independent of S).

    The sources (surface vertices) are binned into cubic cells of edge ``cell``; for every
    occupied cell the targets within ``radius + sqrt(3)/2 cell`` of its centre are listed,
    a superset of the targets within ``radius`` of any point of the cell.

    Parameters
    ----------
    sources : ndarray of shape (S, 3)
    targets : ndarray of shape (T, 3)
    radius : float
    cell : float
        > 0.

    Attributes
    ----------
    cell_of : ndarray of int, shape (S,)
        The cell of each source.
    lists : Csr
        One row per occupied cell.
    """

    def __init__(self, sources: np.ndarray, targets: np.ndarray, radius: float, cell: float):
        origin = sources.min(axis=0)
        keys = np.floor((sources - origin) / cell).astype(np.int64)
        cells, self.cell_of = np.unique(keys, axis=0, return_inverse=True)
        self.cell_of = self.cell_of.ravel()
        centres = origin + (cells + 0.5) * cell
        self.radius = float(radius + 0.5 * np.sqrt(3.0) * cell)
        self.lists = radius_neighbours(centres, targets, self.radius)

    def row(self, source: int) -> np.ndarray:
        """The listed targets of the cell of ``source``."""
        return self.lists.row(int(self.cell_of[source]))

    @property
    def sizes(self) -> np.ndarray:
        """List length per occupied cell."""
        return self.lists.sizes


def project_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray, tol: float = 1e-12):
    """Orthogonal projection of p onto the planes of triangles, when it falls inside one.

    Parameters
    ----------
    p : ndarray of shape (3,)
    a, b, c : ndarrays of shape (T, 3)
    tol : float
        Barycentric tolerance of "inside" (points on shared edges belong to both).

    Returns
    -------
    k : int or None
        The triangle (among those containing the projection) nearest to p; None when the
        projection lies outside every triangle (use ``closest_on_triangles`` then).
    bary : ndarray of shape (3,) or None
    d2 : float
        Squared distance of p to that triangle.
    """
    e1 = b - a
    e2 = c - a
    ap = p - a
    d00 = np.einsum("ij,ij->i", e1, e1)
    d01 = np.einsum("ij,ij->i", e1, e2)
    d11 = np.einsum("ij,ij->i", e2, e2)
    d20 = np.einsum("ij,ij->i", ap, e1)
    d21 = np.einsum("ij,ij->i", ap, e2)
    den = d00 * d11 - d01 * d01
    good = den > 1e-30 * d00 * d11
    den = np.where(good, den, 1.0)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    u = 1.0 - v - w
    inside = good & (u >= -tol) & (v >= -tol) & (w >= -tol)
    if not inside.any():
        return None, None, np.inf
    nrm = np.cross(e1, e2)
    nn = np.einsum("ij,ij->i", nrm, nrm)  # 0 only for degenerate triangles (never inside)
    h2 = np.einsum("ij,ij->i", ap, nrm) ** 2 / np.where(nn > 0, nn, 1.0)
    h2 = np.where(inside, h2, np.inf)
    k = first_nearest(h2, coordinate_scale(p, a, b, c))  # ties: the first (docs/METHOD.md §5.7)
    bary = np.clip(np.array([u[k], v[k], w[k]]), 0.0, None)
    return k, bary / bary.sum(), float(h2[k])


class TriangleGeometry:
    """Per-triangle constants for projecting points (bind time), so that a frame's
    projection onto a few triangles is one batched 3 x 3 product.

    With ``e1 = b - a``, ``e2 = c - a`` and ``n`` the unit normal, the rows
    ``m_v = (d11 e1 - d01 e2) / den``, ``m_w = (d00 e2 - d01 e1) / den`` and ``n`` give
    ``(v, w, height) = M (p - a)`` for the barycentric coordinates ``(1 - v - w, v, w)`` of
    the projection of p onto the triangle's plane (d_ij the Gram entries of e1, e2).

    Parameters
    ----------
    points : ndarray of shape (S, 3)
    triangles : ndarray of int, shape (T, 3)
    """

    def __init__(self, points: np.ndarray, triangles: np.ndarray):
        a = points[triangles[:, 0]]
        e1 = points[triangles[:, 1]] - a
        e2 = points[triangles[:, 2]] - a
        d00 = np.einsum("ij,ij->i", e1, e1)
        d01 = np.einsum("ij,ij->i", e1, e2)
        d11 = np.einsum("ij,ij->i", e2, e2)
        den = d00 * d11 - d01 * d01
        self.good = den > 1e-30 * d00 * d11
        inv = np.where(self.good, 1.0 / np.where(self.good, den, 1.0), 0.0)
        nrm = np.cross(e1, e2)
        length = np.linalg.norm(nrm, axis=1)
        nrm /= np.where(length > 0, length, 1.0)[:, None]
        M = np.empty((triangles.shape[0], 3, 3))
        M[:, 0] = (d11[:, None] * e1 - d01[:, None] * e2) * inv[:, None]
        M[:, 1] = (d00[:, None] * e2 - d01[:, None] * e1) * inv[:, None]
        M[:, 2] = nrm
        self.a = a
        self.M = M
        self.scale = coordinate_scale(points)  # of the distance ties (first_nearest)
        # the edges (a, b), (b, c), (a, c) in the order of closest_on_triangles: start points,
        # directions and 1 / |e|^2 (1 for a zero-length edge)
        self.edge_start = np.ascontiguousarray(points[triangles[:, [0, 1, 0]]])  # (T, 3, 3)
        self.edge = np.ascontiguousarray(points[triangles[:, [1, 2, 2]]] - self.edge_start)
        ee = np.einsum("tej,tej->te", self.edge, self.edge)
        self.edge_inv = 1.0 / np.where(ee > 0, ee, 1.0)

    def project(self, p: np.ndarray, tris: np.ndarray, tol: float = 1e-12):
        """The triangle of ``tris`` whose plane projection of p falls inside it, nearest to p.

        Returns
        -------
        k : int or None
            Position in ``tris`` (None: the projection is outside all of them).
        bary : ndarray of shape (3,) or None
        height2 : float
            Squared distance of p to that triangle's plane.
        """
        return self._inside_nearest(self.plane_coordinates(p, tris), self.good[tris], tol, self.scale)

    def plane_coordinates(self, p: np.ndarray, tris: np.ndarray) -> np.ndarray:
        """``(v, w, height) = M (p - a)`` per triangle of ``tris``, shape (T, 3)."""
        return (self.M[tris] * (p - self.a[tris])[:, None, :]).sum(axis=2)

    @staticmethod
    def _inside_nearest(vwh, good, tol, scale):
        v, w, hgt = vwh[:, 0], vwh[:, 1], vwh[:, 2]
        u = 1.0 - v - w
        inside = (u >= -tol) & (v >= -tol) & (w >= -tol) & good
        if not inside.any():
            return None, None, np.inf
        h2 = np.where(inside, hgt * hgt, np.inf)
        k = first_nearest(h2, scale)  # ties (coplanar triangles at a shared edge): the first
        bary = np.array([max(u[k], 0.0), max(v[k], 0.0), max(w[k], 0.0)])
        return k, bary / bary.sum(), float(h2[k])

    def nearest(self, p: np.ndarray, tris: np.ndarray, incident: np.ndarray, height2: float):
        """The contact's point on the surface: the plane projection onto the triangles
        ``tris[incident]`` (:meth:`project`) when it is within ``height2`` (squared) of their
        plane, else the closest point on ``tris`` (:meth:`closest`); one plane product for both.

        Returns
        -------
        k : int
            Position in ``tris``.
        bary : ndarray of shape (3,)
        d2 : float
            Squared distance of p to that point (the plane height for a projection).
        projected : bool
        """
        vwh = self.plane_coordinates(p, tris)
        good = self.good[tris]
        if incident.size:
            k, bary, h2 = self._inside_nearest(vwh[incident], good[incident], 1e-12, self.scale)
            if k is not None and h2 <= height2:
                return int(incident[k]), bary, h2, True
        k, bary, d2 = self._closest(p, tris, vwh, good)
        return k, bary, d2, False

    def closest(self, p: np.ndarray, tris: np.ndarray):
        """The closest point to p on the triangles ``tris``: :func:`closest_on_triangles` and
        its argmin, from the bind-time constants.

        Per triangle the candidates are the plane projection (when it falls inside, by
        ``u, v, w >= 0``) and the closest points of the edges (a, b), (b, c), (a, c); per
        triangle the first candidate whose distance ties with its smallest, then the first
        triangle whose distance ties with the smallest (:func:`ddenrich.descriptors._ties.first_nearest`,
        the points' largest coordinate magnitude as the scale): the same rule as
        ``closest_on_triangles`` followed by ``first_nearest``.

        Returns
        -------
        k : int
            Position in ``tris``.
        bary : ndarray of shape (3,)
            Barycentric coordinates of the closest point (non-negative, sum 1).
        d2 : float
            Its squared distance to p.
        """
        return self._closest(p, tris, self.plane_coordinates(p, tris), self.good[tris])

    def _closest(self, p, tris, vwh, good):
        T = tris.size
        edge = self.edge[tris]
        diff = np.empty((T, 4, 3))  # p minus the candidate points: projection, 3 edges
        np.subtract(p, self.edge_start[tris], out=diff[:, 1:])  # p - a, p - b, p - a
        t = (diff[:, 1:] * edge).sum(axis=2)
        t *= self.edge_inv[tris]
        np.clip(t, 0.0, 1.0, out=t)
        v, w = vwh[:, 0:1], vwh[:, 1:2]
        # the projection a + v (b - a) + w (c - a), its distance from the point itself (not the
        # plane height: for a nearly degenerate triangle the normal is rounding)
        np.subtract(diff[:, 1], v * edge[:, 0], out=diff[:, 0])
        diff[:, 0] -= w * edge[:, 2]
        diff[:, 1:] -= t[:, :, None] * edge
        diff *= diff
        d2 = diff.sum(axis=2)  # (T, 4)
        v, w = vwh[:, 0], vwh[:, 1]
        inside = (v >= 0.0) & (w >= 0.0) & (1.0 - v - w >= 0.0) & good
        d2[~inside, 0] = np.inf
        candidate = first_nearest(d2, self.scale)  # (T,)
        k = first_nearest(d2[np.arange(T), candidate], self.scale)
        which = int(candidate[k])
        if which == 0:
            vk, wk = float(v[k]), float(w[k])
            bary = np.array([1.0 - vk - wk, vk, wk])
        else:
            tk = float(t[k, which - 1])
            bary = np.zeros(3)
            i, j = _EDGE_CORNERS[which - 1]
            bary[i], bary[j] = 1.0 - tk, tk
        return k, bary, float(d2[k, which])


_EDGE_CORNERS = ((0, 1), (1, 2), (0, 2))


def match_rows(haystack: np.ndarray, needles: np.ndarray) -> np.ndarray | None:
    """Index into ``haystack`` of each row of ``needles`` when every row is there exactly, else None.

    Rows are compared bit for bit (points of one mesh geometry), by sorting a structured
    view: O((M + S) log M).
    """
    h = np.ascontiguousarray(haystack, dtype=np.float64)
    n = np.ascontiguousarray(needles, dtype=np.float64)
    if len(h) == 0 or h.shape[1:] != (3,) or n.shape[1:] != (3,):
        return None
    row = np.dtype([("x", "f8"), ("y", "f8"), ("z", "f8")])
    hv, nv = h.view(row).reshape(-1), n.view(row).reshape(-1)
    order = np.argsort(hv, kind="stable")
    pos = np.minimum(np.searchsorted(hv[order], nv), len(order) - 1)
    idx = order[pos]
    return idx if np.array_equal(h[idx], n) else None
