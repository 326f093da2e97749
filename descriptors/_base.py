"""Shared machinery of the descriptor dataclasses: flat vectors, frames, batches."""

from __future__ import annotations

import numpy as np

from ._tensor import rotate_indices
from ._validation import as_frames

IDENTITY = np.eye(3)
IDENTITY.setflags(write=False)


def moment_ranks(order: int, first: int, extra: int) -> list[int]:
    """Tensor ranks of the stored moments: n + extra for n = first..order."""
    return [n + extra for n in range(first, order + 1)]


def vector_length(order: int, first: int, extra: int) -> int:
    """Length of the flat vector: sum of 3**rank over the moments."""
    return sum(3**rank for rank in moment_ranks(order, first, extra))


def batch_shape_of(moments: tuple[np.ndarray, ...], ranks: list[int]) -> tuple[int, ...]:
    """The common leading shape of the moments, checking each has its rank's index axes."""
    batch = None
    for n, (m, rank) in enumerate(zip(moments, ranks)):
        if m.ndim < rank or m.shape[m.ndim - rank :] != (3,) * rank:
            raise ValueError(
                f"moments[{n}] must have shape batch + {(3,) * rank}; got shape {m.shape}"
            )
        b = m.shape[: m.ndim - rank]
        if batch is None:
            batch = b
        elif b != batch:
            raise ValueError(f"moments must share one batch shape; got {batch} and {b}")
    return batch if batch is not None else ()


def flatten(moments: tuple[np.ndarray, ...], ranks: list[int], batch: tuple[int, ...]) -> np.ndarray:
    """Concatenate the moments' full C-order components: batch + (D,)."""
    if not moments:
        return np.zeros(batch + (0,))
    return np.concatenate([m.reshape(batch + (3**r,)) for m, r in zip(moments, ranks)], axis=-1)


def unflatten(name: str, vector, ranks: list[int]) -> tuple[tuple[np.ndarray, ...], tuple[int, ...]]:
    """Split a flat vector batch + (D,) back into moments of the given ranks."""
    vector = np.asarray(vector, dtype=np.float64)
    length = sum(3**r for r in ranks)
    if vector.ndim == 0 or vector.shape[-1] != length:
        raise ValueError(
            f"{name} must have shape batch + ({length},) for this order; got shape {vector.shape}"
        )
    if not np.all(np.isfinite(vector)):
        raise ValueError(f"{name} must be finite")
    batch = vector.shape[:-1]
    moments, start = [], 0
    for r in ranks:
        moments.append(vector[..., start : start + 3**r].reshape(batch + (3,) * r).copy())
        start += 3**r
    return tuple(moments), batch


def checked_frame(frame, batch: tuple[int, ...]) -> np.ndarray:
    """An orthonormal frame (3, 3) or batch + (3, 3); identity when None."""
    if frame is None or frame is IDENTITY:
        return IDENTITY
    return np.array(as_frames(frame, "frame", batch))


def change_frame(moments, ranks, batch, frame, B):
    """Moments written in basis ``frame`` -> the same tensors written in basis ``B``.

    With F = frame and B both (3, 3) column bases, the transformation of every index is
    T = B^T F (world components are rotate(G, F); components in B are rotate(W, B^T)).
    """
    B = as_frames(B, "B", batch)
    T = np.swapaxes(B, -1, -2) @ frame
    rotated = tuple(rotate_indices(m, T, r) for m, r in zip(moments, ranks))
    return rotated, np.array(B)


def index_batch(value, key, batch, tail_ndim):
    """Index the batch axes of ``value`` (which has ``tail_ndim`` trailing axes) by key."""
    value = np.asarray(value)
    if value.ndim == tail_ndim:
        return value  # shared by the whole batch
    return value[key]


def require_batch(batch, cls_name):
    if batch == ():
        raise TypeError(f"a single {cls_name} (no batch axis) has no len() and cannot be indexed")
