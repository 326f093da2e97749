"""Change of basis of Cartesian tensors (paper Appendix B, eq. 18; METHOD.md 5)."""

from __future__ import annotations

import numpy as np

__all__ = ["rotate"]


def rotate(tensor, T):
    """Transform every index of a Cartesian tensor by ``T`` (paper eq. 18).

    ``G'[i1..in] = sum_{j1..jn} G[j1..jn] T[i1 j1] ... T[in jn]``.

    To write world components in a frame B (columns = basis vectors) use ``T = B.T``;
    to go back use ``T = B``. Every index rotates, including the displacement index of
    the deformation moments mu_n.

    Parameters
    ----------
    tensor : array_like of shape batch + (3,) * n
        An order-n tensor (n >= 0), or a batch of them.
    T : array_like of shape (3, 3) or batch + (3, 3)
        One matrix for all, or one per batch element. When ``T`` has batch axes they are
        the leading axes of ``tensor``; the remaining axes of ``tensor`` are its indices.

    Returns
    -------
    ndarray of the shape of ``tensor``
    """
    T = np.asarray(T, dtype=np.float64)
    G = np.asarray(tensor, dtype=np.float64)
    if T.ndim < 2 or T.shape[-2:] != (3, 3):
        raise ValueError(f"T must have shape (3, 3) or batch + (3, 3); got shape {T.shape}")
    batch = T.shape[:-2]
    if G.shape[: len(batch)] != batch:
        raise ValueError(
            f"tensor must start with T's batch shape {batch}; got shape {G.shape}"
        )
    order = G.ndim - len(batch)
    if G.shape[len(batch) :] != (3,) * order:
        raise ValueError(
            f"tensor's index axes must all have length 3; got shape {G.shape} with batch {batch}"
        )
    return rotate_indices(G, T, order)


def rotate_indices(G: np.ndarray, T: np.ndarray, order: int) -> np.ndarray:
    """Rotate the last ``order`` axes of ``G`` by ``T`` ((3, 3) or G's batch + (3, 3))."""
    if order == 0:
        return G.copy()
    batch = G.shape[: G.ndim - order]
    flat = G.reshape(batch + (3**order,))
    if T.ndim == 2:
        Tb = T
    else:
        Tb = T.reshape(batch + (1, 3, 3))
    for axis in range(order):
        before, after = 3**axis, 3 ** (order - axis - 1)
        shaped = flat.reshape(batch + (before, 3, after))
        shaped = Tb @ shaped  # (.., 3, 3) @ (.., before, 3, after) -> (.., before, 3, after)
        flat = shaped.reshape(batch + (3**order,))
    return flat.reshape(G.shape)
