"""Pure-numpy fixed-radius neighbour search by binning points on a regular grid.

The descriptors need, for many query points p_k, the material points x_m with
|x_m - p_k| <= R (R = cutoff * h). Points are binned into cubic cells of edge R / 2, so
the neighbours of a query lie in the 5 x 5 x 5 block of cells around its own cell (minus
the block's corner cells, which are more than R away from every point of the centre
cell). Queries sharing a cell share that candidate set; their exact distances to the
candidates are computed in bounded chunks (one matrix product, in coordinates relative
to the cell so that nothing cancels) and the pairs within R kept.

Pairs come in batches in which every query's pairs are complete and contiguous, so
per-query sums are segment sums.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

__all__ = ["window_pairs", "segment_starts"]

_MAX_CELLS_PER_AXIS = 1 << 20  # keeps packed int64 cell keys exact
_SUBDIVISION = 2  # cells per search radius


def window_pairs(
    points: np.ndarray,
    queries: np.ndarray,
    radius: float,
    *,
    max_pairs: int = 1 << 14,
    max_dense: int = 1 << 16,
    direct_limit: int = 1 << 16,
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Yield batches of (query index, point index) pairs with |points - queries| <= radius.

    Parameters
    ----------
    points : ndarray of shape (M, 3)
    queries : ndarray of shape (K, 3)
    radius : float
        Search radius (``inf``: every pair).
    max_pairs : int
        A batch is yielded once it holds at least this many pairs (whole queries only);
        small batches keep the per-pair arithmetic in cache.
    max_dense : int
        Largest number of query-candidate distances evaluated at once.
    direct_limit : int
        With at most this many query-point combinations all points are candidates of
        every query (no grid is built).

    Yields
    ------
    pair_query : ndarray of shape (P,), intp
        Query indices; the pairs of one query are contiguous and all in one batch.
    pair_point : ndarray of shape (P,), intp
    """
    buffer_q: list[np.ndarray] = []
    buffer_m: list[np.ndarray] = []
    held = 0
    limit = radius * radius
    for query_ids, candidates, centre in _candidate_groups(points, queries, radius, direct_limit):
        chunk = max(1, max_dense // max(1, candidates.size))
        cand = points.take(candidates, axis=0) - centre
        cand_sq = np.einsum("ij,ij->i", cand, cand)
        for start in range(0, query_ids.size, chunk):
            ids = query_ids[start : start + chunk]
            if np.isfinite(radius):
                q = queries.take(ids, axis=0) - centre
                d2 = (-2.0 * q) @ cand.T
                d2 += cand_sq[None, :]
                d2 += np.einsum("ij,ij->i", q, q)[:, None]
                rows, cols = np.nonzero(d2 <= limit)
            else:
                rows = np.repeat(np.arange(ids.size), candidates.size)
                cols = np.tile(np.arange(candidates.size), ids.size)
            if rows.size == 0:
                continue
            buffer_q.append(ids[rows])
            buffer_m.append(candidates[cols])
            held += rows.size
            if held >= max_pairs:
                yield np.concatenate(buffer_q), np.concatenate(buffer_m)
                buffer_q, buffer_m, held = [], [], 0
    if held:
        yield np.concatenate(buffer_q), np.concatenate(buffer_m)


def segment_starts(pair_query: np.ndarray) -> np.ndarray:
    """Start positions of the runs of equal values in ``pair_query`` (shape (Q,))."""
    if pair_query.size == 0:
        return np.zeros(0, dtype=np.intp)
    return np.flatnonzero(np.concatenate(([True], pair_query[1:] != pair_query[:-1])))


def _candidate_groups(
    points: np.ndarray, queries: np.ndarray, radius: float, direct_limit: int
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Yield (query ids, candidate point ids, reference centre) per occupied query cell."""
    if points.shape[0] == 0 or queries.shape[0] == 0:
        return
    if not np.isfinite(radius) or queries.shape[0] * points.shape[0] <= direct_limit:
        # every point is a candidate of every query: no grid needed
        yield np.arange(queries.shape[0]), np.arange(points.shape[0]), points.mean(axis=0)
        return
    origin = points.min(axis=0)
    extent = points.max(axis=0) - origin
    cell = max(radius / _SUBDIVISION, float(extent.max()) / (_MAX_CELLS_PER_AXIS - 8), 1e-300)
    reach = int(np.ceil(radius / cell))  # cells on each side to search
    shape = np.floor(extent / cell).astype(np.int64) + 1

    point_cells = np.floor((points - origin) / cell).astype(np.int64)
    np.clip(point_cells, 0, shape - 1, out=point_cells)
    point_keys = _pack(point_cells)
    order = np.argsort(point_keys, kind="stable")
    cell_keys, cell_start, cell_count = np.unique(
        point_keys[order], return_index=True, return_counts=True
    )

    # Queries more than `reach` cells outside the grid have no neighbours at all.
    scaled = (queries - origin) / cell
    inside = np.all((scaled >= -reach) & (scaled < shape + reach), axis=1)
    query_ids = np.flatnonzero(inside)
    if query_ids.size == 0:
        return
    query_cells = np.floor(scaled[query_ids]).astype(np.int64)
    group_keys, group_of = np.unique(_pack(query_cells + reach), return_inverse=True)
    group_order = np.argsort(group_of, kind="stable")
    group_bounds = np.searchsorted(group_of[group_order], np.arange(group_keys.size + 1))
    offsets = _block_offsets(reach)

    for g in range(group_keys.size):
        members = query_ids[group_order[group_bounds[g] : group_bounds[g + 1]]]
        home = query_cells[group_order[group_bounds[g]]]
        block = home + offsets
        block = block[np.all((block >= 0) & (block < shape), axis=1)]
        if block.shape[0] == 0:
            continue
        keys = _pack(block)
        pos = np.minimum(np.searchsorted(cell_keys, keys), cell_keys.size - 1)
        pos = pos[cell_keys[pos] == keys]  # occupied cells of the block, each once
        if pos.size == 0:
            continue
        candidates = np.concatenate(
            [order[cell_start[i] : cell_start[i] + cell_count[i]] for i in pos]
        )
        yield members, candidates, origin + (home + 0.5) * cell


def _block_offsets(reach: int) -> np.ndarray:
    """Cell offsets whose cells can hold a point within reach cells of the home cell.

    Two cells offset by d (in cells) are at least sum_j max(|d_j| - 1, 0)^2 apart
    (squared, in cell units); keep those not farther than reach.
    """
    span = np.arange(-reach, reach + 1)
    offsets = np.array(np.meshgrid(span, span, span, indexing="ij")).reshape(3, -1).T
    gap = np.maximum(np.abs(offsets) - 1, 0)
    return offsets[np.sum(gap * gap, axis=1) <= reach * reach]


def _pack(cells: np.ndarray) -> np.ndarray:
    """Pack non-negative int cell coordinates (< 2**21 each) into one int64 key."""
    return (cells[:, 0] << 42) | (cells[:, 1] << 21) | cells[:, 2]
