"""Matching rows of point arrays (exact and nearest), shared by the acquisition modules."""

from __future__ import annotations

import numpy as np

from ddenrich.runtime import match_rows

__all__ = ["index_of_rows", "nearest_rows"]


def index_of_rows(haystack: np.ndarray, needles: np.ndarray, what: str) -> np.ndarray:
    """Index into ``haystack`` of each row of ``needles`` (exactly equal points).

    Both come from the same mesh geometry, so the coordinates match bit for bit.
    Raises RuntimeError naming ``what`` when a point is missing.
    """
    idx = match_rows(haystack, needles)
    if idx is None:
        raise RuntimeError(f"{what}: {len(needles)} points, not all of them among the {len(haystack)} "
                           "expected")
    return idx


def nearest_rows(points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Index of the nearest row of ``points`` for each target (brute force in chunks)."""
    out = np.empty(len(targets), dtype=np.int64)
    for s in range(0, len(targets), 512):
        d = ((targets[s:s + 512, None, :] - points[None, :, :]) ** 2).sum(-1)
        out[s:s + 512] = d.argmin(axis=1)
    return out
