"""Argument checks of the segmentation's array inputs (float arrays of a given shape, triangle
index arrays), shared by :mod:`ddenrich.acquisition.sites.segmentation`,
:mod:`ddenrich.acquisition.sites.segmentation_output` and :mod:`ddenrich.acquisition.sites.stamps`."""

from __future__ import annotations

import numpy as np


def _array(value, name: str, shape: tuple) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape`` (None: any length), else TypeError /
    ValueError naming ``name``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected a float array of shape {shape_text(shape)}, got "
                        f"{type(value).__name__}") from None
    if arr.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, arr.shape)):
        raise ValueError(f"{name}: expected an array of shape {shape_text(shape)}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got NaN or inf")
    return arr


def shape_text(shape: tuple) -> str:
    """``(n, 3)`` for ``(None, 3)``."""
    return "(" + ", ".join("n" if s is None else str(s) for s in shape) + (",)" if len(shape) == 1 else ")")


def _triangles(triangles, n: int) -> np.ndarray:
    tri = np.asarray(triangles)
    if tri.ndim != 2 or tri.shape[1] != 3 or (tri.size and not np.issubdtype(tri.dtype, np.integer)):
        raise ValueError(f"triangles: expected an integer array of shape (T, 3), got {tri.dtype} {tri.shape}")
    if tri.size and (tri.min() < 0 or tri.max() >= n):
        raise ValueError(f"triangles: expected indices in [0, {n - 1}], got [{tri.min()}, {tri.max()}]")
    return tri.astype(np.int64)
