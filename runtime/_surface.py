"""Surface geometry for binding: neighbour lists (CSR) and closest points on triangles."""

from __future__ import annotations

import numpy as np

__all__ = ["CellLists", "radius_neighbours", "vertex_triangles", "two_ring_triangles", "closest_on_triangles", "Csr"]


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
    return Csr.from_pairs(triangles.ravel().astype(np.int64), np.repeat(np.arange(T, dtype=np.int64), 3), n_vertices)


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


def closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
    best_d2 = np.full(T, np.inf)
    best = np.zeros((T, 3))
    for bary, valid in zip(cand_bary, cand_ok):
        q = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
        d2 = np.einsum("ij,ij->i", q - p, q - p)
        d2 = np.where(valid, d2, np.inf)
        better = d2 < best_d2
        best_d2 = np.where(better, d2, best_d2)
        best[better] = bary[better]
    return best_d2, best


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
