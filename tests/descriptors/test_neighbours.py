"""The grid neighbour search finds exactly the pairs within the radius (vs brute force)."""

import numpy as np
import pytest

from ddenrich.descriptors._neighbours import segment_starts, window_pairs


@pytest.mark.parametrize("direct_limit", [0, 1 << 30])
@pytest.mark.parametrize("radius", [0.03, 0.1, 0.37, 2.0, np.inf])
def test_pairs_equal_the_brute_force_set(radius, direct_limit, rng):
    points = rng.uniform(-1, 1, (300, 3)) * [1.0, 0.5, 0.2]
    queries = np.vstack([rng.uniform(-1.3, 1.3, (30, 3)), points[:10], [[10, 10, 10]]])
    got = set()
    for pq, pm in window_pairs(points, queries, radius, max_pairs=64, max_dense=256,
                               direct_limit=direct_limit):
        # every query's pairs are contiguous and complete within a batch
        starts = segment_starts(pq)
        assert len(np.unique(pq)) == len(starts)
        pairs = set(zip(pq.tolist(), pm.tolist()))
        assert len(pairs) == len(pq), "duplicate pairs"
        assert not (pairs & got)
        assert not ({q for q, _ in pairs} & {q for q, _ in got})
        got |= pairs
    d = np.linalg.norm(queries[:, None] - points[None], axis=2)
    expected = set(zip(*np.nonzero(d <= radius)))
    assert got == {(int(a), int(b)) for a, b in expected}


def test_no_points_or_no_queries_yield_nothing():
    assert list(window_pairs(np.zeros((0, 3)), np.zeros((2, 3)), 1.0)) == []
    assert list(window_pairs(np.zeros((3, 3)), np.zeros((0, 3)), 1.0)) == []
