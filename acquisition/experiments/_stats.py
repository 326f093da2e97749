"""Masked statistics of detail stamps and of error samples, shared by the experiments.

Stamps are ``(..., G, G, 3)`` vector fields on the stamp grid with boolean masks
``(..., G, G)`` (a stamp is 0 where its mask is False, :mod:`ddenrich.acquisition.sites.stamps`).
Lengths are in the scene's length unit.

Stamp norms and errors
    :func:`masked_rms` RMS length of each stamp over its mask; :func:`pooled_rms` one RMS
    over every covered node of a set of stamps (the error of predicting no detail);
    :func:`relative_error` ``|pred - true| / |true|`` over the true stamp's mask (no
    enrichment scores exactly 1); :func:`stamp_difference` the RMS difference of two
    stamps over the nodes both cover; :func:`restamp` a stamp resampled from one stamping
    frame into another at the same contact (to compare two solves whose frames differ).
Error samples
    :func:`ratio_summary` median, 90th percentile, best, worst and the share below a
    baseline of a sample of error ratios (e.g. relative errors, baseline 1 = no
    enrichment); :func:`finite_spread` mean, standard deviation, min and max of the finite
    values; :func:`median_or_none`; :func:`nan_count` the NaN values among arrays.

Every function returns a defined value for empty or degenerate input (documented per
function), never a NaN.
"""

from __future__ import annotations

import math

import numpy as np

from ddenrich.runtime import sample_stamp, stamp_coordinates

__all__ = [
    "masked_rms",
    "pooled_rms",
    "relative_error",
    "stamp_difference",
    "restamp",
    "ratio_summary",
    "finite_spread",
    "median_or_none",
    "nan_count",
]


def masked_rms(stamps, masks) -> np.ndarray:
    """RMS length of each stamp over its mask: ``sqrt(sum_mask |s|^2 / |mask|)``.

    Parameters
    ----------
    stamps : array_like of shape (..., G, G, 3)
    masks : array_like of bool, shape (..., G, G)

    Returns
    -------
    ndarray of shape (...)
        0 for an empty mask.
    """
    m = np.asarray(masks, dtype=bool)
    sq = np.where(m[..., None], np.asarray(stamps) ** 2, 0.0).sum(axis=(-3, -2, -1))
    count = m.sum(axis=(-2, -1))
    return np.sqrt(sq / np.maximum(count, 1))


def pooled_rms(stamps, masks) -> float:
    """One RMS length over every covered node of every stamp (the error of predicting 0).

    ``sqrt(sum_i sum_mask_i |s_i|^2 / sum_i |mask_i|)``; 0 when no node is covered.
    """
    m = np.asarray(masks, dtype=bool)
    total = float(np.where(m[..., None], np.asarray(stamps) ** 2, 0.0).sum())
    return float(np.sqrt(total / max(int(m.sum()), 1)))


def relative_error(pred, true, mask) -> float:
    """``|pred - true|`` over ``|true|`` on ``mask`` (1 = no enrichment; 0 exact).

    ``sqrt(sum_mask |pred - true|^2) / sqrt(sum_mask |true|^2)``. A true stamp that is zero
    on its mask gives 0 when pred is zero there too, else inf (defined, never NaN).
    """
    mask = np.asarray(mask, dtype=bool)
    pred, true = np.asarray(pred), np.asarray(true)
    num = float(np.sqrt(np.where(mask[..., None], (pred - true) ** 2, 0.0).sum()))
    den = float(np.sqrt(np.where(mask[..., None], true**2, 0.0).sum()))
    if den == 0.0:
        return 0.0 if num == 0.0 else math.inf
    return num / den


def stamp_difference(stamp, mask, ref, ref_mask) -> tuple[float, float, float]:
    """(RMS of stamp - ref, RMS of ref, covered share) over the nodes both masks cover.

    The covered share is the common nodes over ``ref_mask``'s. No common node gives
    ``(inf, 0, 0)``.
    """
    both = np.asarray(mask, bool) & np.asarray(ref_mask, bool)
    n = int(both.sum())
    if n == 0:
        return float("inf"), 0.0, 0.0
    d = (np.asarray(stamp) - np.asarray(ref))[both]
    return (float(np.sqrt((d ** 2).sum() / n)), float(np.sqrt((np.asarray(ref)[both] ** 2).sum() / n)),
            n / max(int(np.asarray(ref_mask, bool).sum()), 1))


def restamp(stamp, mask, radius: float, frame_from, frame_to):
    """A stamp written in frame ``frame_from`` resampled on the grid of ``frame_to``.

    Both frames belong to the same contact point. The grid node (phi, varphi) of
    ``frame_to`` is the world offset ``phi b_x' + varphi b_y'``; it is looked up (bilinear,
    mask-aware) in the stamp at ``frame_from^T`` of that offset, and the value's components
    are rewritten from ``frame_from`` into ``frame_to`` (``B'^T B psi``). Exact when the two
    frames share b_z (a rotation about the normal) up to the bilinear lookup.

    Returns
    -------
    stamp : ndarray of shape (G, G, 3)
    mask : ndarray of bool, shape (G, G)
        Nodes whose lookup is covered by more than half.
    """
    st = np.asarray(stamp, dtype=np.float64)
    m = np.asarray(mask, dtype=bool)
    G = st.shape[0]
    B0, B1 = np.asarray(frame_from, dtype=np.float64), np.asarray(frame_to, dtype=np.float64)
    phi = stamp_coordinates(radius, G)
    X, Y = np.meshgrid(phi, phi, indexing="ij")
    world = X.reshape(-1, 1) * B1[:, 0] + Y.reshape(-1, 1) * B1[:, 1]
    coords = (world @ B0)[:, :2]
    vals = sample_stamp(st, radius, coords, mask=m) @ B0.T @ B1
    cover = sample_stamp(np.repeat(m[..., None].astype(np.float64), 3, axis=-1), radius, coords)[:, 0] > 0.5
    vals[~cover] = 0.0
    return vals.reshape(G, G, 3), cover.reshape(G, G)


def ratio_summary(values, baseline: float = 1.0) -> dict:
    """Summary of a sample of error ratios (finite values only; inf counts as worse).

    Returns
    -------
    dict
        ``n`` (values), ``median``, ``p90`` (90th percentile, linear interpolation),
        ``best``, ``worst``, ``below`` (how many are < ``baseline``) and ``improved``
        (that share). An empty sample gives ``n = 0, below = 0`` and None elsewhere.
    """
    v = np.asarray(values, dtype=float).ravel()
    v = v[~np.isnan(v)]
    if not v.size:
        return {"n": 0, "median": None, "p90": None, "best": None, "worst": None, "below": 0,
                "improved": None}
    below = int((v < baseline).sum())
    return {"n": int(v.size), "median": float(np.median(v)), "p90": float(np.percentile(v, 90)),
            "best": float(v.min()), "worst": float(v.max()), "below": below, "improved": below / v.size}


def finite_spread(values) -> tuple[float, float, float, float]:
    """(mean, standard deviation, min, max) of the finite values; all inf when there are none
    (e.g. every fit of a curve point was singular)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if not len(v):
        return (float("inf"),) * 4
    return float(v.mean()), float(v.std()), float(v.min()), float(v.max())


def median_or_none(values) -> float | None:
    """The median of the values, None for an empty sample."""
    v = np.asarray(values, dtype=float)
    return float(np.median(v)) if v.size else None


def nan_count(*arrays) -> tuple[int, int]:
    """(number of NaN values, number of values) over arrays and scalars."""
    nan = total = 0
    for a in arrays:
        a = np.asarray(a, dtype=np.float64)
        nan += int(np.isnan(a).sum())
        total += a.size
    return nan, total
