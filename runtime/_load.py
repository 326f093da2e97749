"""Load scaling: the blended detail vanishes with the load (docs/METHOD.md §7.7).

A Shepard blend is a convex combination of the stored stamps, so it cannot go below the
shallowest example: a contact that has just touched (or a coarse state at rest) would get
that example's whole detail, which pops onto the surface at first contact and stays there
at rest. The load scaling multiplies the blended stamp by one factor

    s(q) = clip(|mu_q| / m(q), 0, s_max),    m(q) = sum_j |b_j| |mu_j| / sum_j |b_j|

where ``|mu_q|`` is the amplitude (Frobenius norm) of the query's deformation descriptor,
``b_j`` the blend coefficients of the examples the blend uses (the top-k selection) and
``m(q)`` their weighted mean amplitude. The coarse model is linear in the tool's motion, so
``|mu|`` is proportional to the load at a fixed contact, and s is the ratio of the query's
load to the blend's:

- ``"none"``: s = 1 (the plain blend; the paper's).
- ``"below"`` (s_max = 1): below the blend's amplitude the detail shrinks linearly with the
  load to exactly 0 at rest; at and above it the plain blend (bounded by the stamps).
- ``"linear"`` (s_max = ``load_scale_max``): the detail also grows linearly beyond the
  blend's amplitude, up to ``s_max`` times the blend (bounded).

s is continuous in the query (the weights are), 0 for a query at rest (``|mu_q| < EPS``)
and never NaN (m = 0 only when every used example is at rest, whose stamps are zero: s = 0).
"""

from __future__ import annotations

import numpy as np

from ._kernel import EPS

__all__ = ["LOAD_SCALINGS", "DEFAULT_LOAD_SCALE_MAX", "load_scale", "scale_limit", "loo_load_scales"]

#: The load scalings (module docstring).
LOAD_SCALINGS = ("none", "below", "linear")
#: s_max of "linear": the largest factor the detail grows by beyond the blend's amplitude.
DEFAULT_LOAD_SCALE_MAX = 1.5


def scale_limit(mode: str, scale_max: float) -> float | None:
    """s_max of a mode: None for "none" (no scaling), 1 for "below", ``scale_max`` for "linear"."""
    if mode == "none":
        return None
    return 1.0 if mode == "below" else float(scale_max)


def load_scale(query_norm: float, coefficients: np.ndarray, norms: np.ndarray, limit: float | None) -> float:
    """s(q) of one query (module docstring).

    Parameters
    ----------
    query_norm : float
        ``|mu_q|`` (dimensionless).
    coefficients : ndarray of shape (k,)
        The blend coefficients of the examples used.
    norms : ndarray of shape (k,)
        Their ``|mu_j|``.
    limit : float or None
        :func:`scale_limit`; None returns 1.
    """
    if limit is None:
        return 1.0
    if not query_norm >= EPS:
        return 0.0
    a = np.abs(coefficients)
    total = float(a.sum())
    m = float(a @ norms) / total if total > 0 else 0.0
    if not m > 0:
        return 0.0
    return min(query_norm / m, limit)


def loo_load_scales(weights: np.ndarray, norms: np.ndarray, limit: float | None) -> np.ndarray | None:
    """s_i of every held-out example predicted with the row weights ``weights[i]`` (N, N).

    ``m_i = sum_j |W_ij| |mu_j| / sum_j |W_ij|`` (the held-out entries of the row are 0);
    None when ``limit`` is None (no scaling).
    """
    if limit is None:
        return None
    a = np.abs(weights)
    total = a.sum(axis=1)
    m = np.divide(a @ norms, total, out=np.zeros_like(total), where=total > 0)
    s = np.divide(norms, m, out=np.zeros_like(norms), where=m > 0)
    s[norms < EPS] = 0.0
    return np.minimum(s, limit)
