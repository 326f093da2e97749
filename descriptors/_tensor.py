"""Change of basis of Cartesian tensors (paper Appendix B, eq. 18; docs/METHOD.md §5.6)."""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["rotate", "rotate_flat"]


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


def rotate_flat(vector, ranks, T):
    """Every index of every moment of a flat descriptor vector transformed by ``T`` (eq. 18).

    A flat descriptor vector (``SiteDescriptor.vector``, ``DeformationDescriptor.vector``)
    concatenates its moments' full C-order components; ``ranks`` are the moments' tensor
    ranks in that order (site: 0, 1, ..., N; deformation: 2, 3, ..., N + 1). To write
    world components in a frame B use ``T = B.T`` (what ``in_frame(B)`` does to the moments).

    Parameters
    ----------
    vector : array_like of shape (D,) or (K, D)
    ranks : sequence of int
        ``D = sum 3**rank``.
    T : array_like of shape (3, 3), or (K, 3, 3) with a (K, D) vector

    Returns
    -------
    ndarray of the shape of ``vector``
    """
    v = np.asarray(vector, dtype=np.float64)
    T = np.asarray(T, dtype=np.float64)
    ranks = tuple(ranks)
    groups, size, top = _rank_groups(ranks)
    if v.ndim not in (1, 2) or v.shape[-1] != size:
        raise ValueError(f"vector must have shape ({size},) or (K, {size}) for ranks {list(ranks)}; got "
                         f"shape {v.shape}")
    if T.shape != (3, 3) and T.shape != v.shape[:-1] + (3, 3):
        raise ValueError(f"T must have shape (3, 3) or {v.shape[:-1] + (3, 3)}; got shape {T.shape}")
    if v.ndim == 1 and T.ndim == 2 and top <= _KRON_MAX:
        return _rotate_grouped(v, groups, T)
    lead = v.shape[:-1]
    parts, start = [], 0
    powers = [None, T] if T.ndim == 2 else None
    for k in ranks:
        block = v[..., start:start + 3**k]
        start += 3**k
        if k == 0:
            parts.append(block)
        elif powers is not None and k <= _KRON_MAX:
            while len(powers) <= k:
                powers.append(_kron(powers[-1], T))
            parts.append(block @ powers[k].T)
        else:
            parts.append(rotate_indices(block.reshape(lead + (3,) * k), T, k).reshape(lead + (3**k,)))
    return np.concatenate(parts, axis=-1) if parts else v.copy()


#: Up to this order a single T acts through its Kronecker power T (x) ... (x) T (3^k x 3^k,
#: one matrix product); beyond, axis by axis (fewer operations for large tensors).
_KRON_MAX = 4


def _rotate_grouped(v, groups, T):
    """:func:`rotate_flat` of one vector by one T: the moments of equal rank gathered into
    one (n_k, 3^k) block, each block times its Kronecker power (one product per rank)."""
    out = np.empty(v.shape[0])
    power = T
    for k, idx in groups:
        if k == 0:
            out[idx] = v[idx]
            continue
        while power.shape[0] < 3**k:
            power = _kron(power, T)
        out[idx] = v[idx] @ power.T
    return out


@functools.cache
def _rank_groups(ranks):
    """Where the moments of each rank sit in a flat vector of moments of ``ranks``.

    Returns
    -------
    groups : tuple of (k, index of shape (n_k, 3^k)), ascending k
    size : int
        ``sum 3^k``.
    top : int
        The largest rank (0 for none).
    """
    starts, start = {}, 0
    for k in ranks:
        starts.setdefault(k, []).append(start)
        start += 3**k
    groups = []
    for k in sorted(starts):
        idx = np.array([np.arange(s0, s0 + 3**k) for s0 in starts[k]], dtype=np.intp)
        idx.setflags(write=False)
        groups.append((k, idx))
    return tuple(groups), start, max(ranks, default=0)


def _kron(P, T):
    """The Kronecker product P (x) T of a (3^k, 3^k) power of T and T: the matrix that
    transforms every index of a flat C-order rank-(k + 1) tensor."""
    n = P.shape[0]
    return (P[:, None, :, None] * T[None, :, None, :]).reshape(3 * n, 3 * n)


def rotate_indices(G: np.ndarray, T: np.ndarray, order: int) -> np.ndarray:
    """Rotate the last ``order`` axes of ``G`` by ``T`` ((3, 3) or G's batch + (3, 3)).

    A single T and order <= 4: one product with its Kronecker power; otherwise axis by axis
    (``G'[.., i, ..] = T[i, j] G[.., j, ..]`` for each index in turn). Both are eq. (18).
    """
    if order == 0:
        return G.copy()
    batch = G.shape[: G.ndim - order]
    flat = G.reshape(batch + (3**order,))
    if T.ndim == 2 and order <= _KRON_MAX:
        P = T
        for _ in range(order - 1):
            P = _kron(P, T)
        return (flat @ P.T).reshape(G.shape)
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
