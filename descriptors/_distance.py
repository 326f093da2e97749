"""Dissimilarities of descriptors (paper eqs. 9 and 14, docs/METHOD.md §6), and the feature map of
the positive definite blending kernel (docs/METHOD.md §6.2)."""

from __future__ import annotations

import numpy as np

from ._deformation import DeformationDescriptor
from ._site import SiteDescriptor
from ._validation import as_choice, as_positive_float

__all__ = ["site_distance", "deformation_distance", "deformation_features", "deformation_kernel_distance",
           "DEFORMATION_METRICS"]

#: Metrics accepted by ``deformation_distance``.
DEFORMATION_METRICS = ("ncc", "ncc+magnitude")
#: Default ||mu|| below which a deformation descriptor counts as the rest state
#: (mu is dimensionless: displacements in units of h).
REST_NORM = 1e-12


def site_distance(a, b):
    """d_rho(rho, rho') = sqrt(sum_n ||rho_n - rho'_n||^2) (eq. 9).

    Parameters
    ----------
    a, b : SiteDescriptor or array_like of shape (..., D_rho)
        Descriptors (their ``vector`` is used) or flat vectors, written in the frames
        they are to be compared in. Batch axes broadcast (one query against N examples:
        shapes (D,) and (N, D) give (N,)).

    Returns
    -------
    float or ndarray of the broadcast batch shape
    """
    va, vb = _vectors("a", a, SiteDescriptor), _vectors("b", b, SiteDescriptor)
    _check_lengths(va, vb)
    value = _scaled_norm(va - vb)[0]
    return float(value) if value.ndim == 0 else value


def deformation_distance(a, b, *, metric="ncc", eps=REST_NORM, magnitude_weight=1.0):
    """Dissimilarity of deformation descriptors: eq. (14) with defined limits, or the
    amplitude-aware variant.

    ``metric="ncc"`` (eq. 14): the normalised cross-correlation distance

        d_u = 1 - <mu, mu'> / (||mu|| ||mu'||),   <mu, mu'> = sum_n mu_n . mu'_n,

    in [0, 2] (0: same shape, 2: opposite fields), with the limits docs/METHOD.md §6.1 fixes:
    both norms below ``eps`` -> 0, exactly one below ``eps`` -> 1.

    ``metric="ncc+magnitude"``: d_u is blind to amplitude (a shallow and a deep dent of
    the same shape have d_u = 0). This metric adds the relative amplitude difference

        d_m = | ||mu|| - ||mu'|| | / (||mu|| + ||mu'||) = tanh(|log(||mu|| / ||mu'||)| / 2)

    in [0, 1] (0: equal amplitudes, 1: one of them at rest; about |log ratio| / 2 for
    close amplitudes), combined as d = sqrt(d_u^2 + (magnitude_weight d_m)^2). Limits:
    both norms below ``eps`` -> 0; exactly one -> sqrt(1 + magnitude_weight^2). It is
    scale-free like d_u (the same for any common amplitude factor) and bounded, so the
    kernel of eq. (15) never sees an infinite distance.

    This is the *dissimilarity* of eq. (14) (and Table 1). The runtime's default blending
    kernel uses the Euclidean distance of :func:`deformation_features` instead
    (:func:`deformation_kernel_distance`; for "ncc" its square is exactly 2 d_u), because
    eq. (15) applied to d_u is not a positive definite kernel.

    Parameters
    ----------
    a, b : DeformationDescriptor or array_like of shape (..., D_u)
        Descriptors or flat vectors, written in the frames they are compared in; batch
        axes broadcast.
    metric : {"ncc", "ncc+magnitude"}, default "ncc"
    eps : float, default 1e-12
        Rest-state norm (mu is dimensionless).
    magnitude_weight : float, default 1.0
        Weight of d_m in "ncc+magnitude".

    Returns
    -------
    float or ndarray of the broadcast batch shape
    """
    metric = as_choice(metric, "metric", DEFORMATION_METRICS)
    eps = as_positive_float(eps, "eps")
    magnitude_weight = _as_weight(magnitude_weight)
    va, vb = _vectors("a", a, DeformationDescriptor), _vectors("b", b, DeformationDescriptor)
    _check_lengths(va, vb)
    # norms and the correlation from unit vectors, so that no square over- or underflows
    norm_a, unit_a = _scaled_norm(va)
    norm_b, unit_b = _scaled_norm(vb)
    correlation = np.clip(np.sum(unit_a * unit_b, axis=-1), -1.0, 1.0)
    norm_a, norm_b, correlation = np.broadcast_arrays(norm_a, norm_b, correlation)
    rest_a, rest_b = norm_a < eps, norm_b < eps
    both_moving = ~rest_a & ~rest_b

    d_u = np.where(rest_a & rest_b, 0.0, 1.0)
    d_u = np.where(both_moving, 1.0 - correlation, d_u)
    if metric == "ncc":
        value = d_u
    else:
        # |a - b| / (a + b) = (1 - q) / (1 + q) with q = min / max in [0, 1]
        larger = np.maximum(norm_a, norm_b)
        ratio = np.divide(np.minimum(norm_a, norm_b), larger, out=np.ones_like(larger), where=larger > 0)
        d_m = np.where(rest_a & rest_b, 0.0, 1.0)
        d_m = np.where(both_moving, (1.0 - ratio) / (1.0 + ratio), d_m)
        value = np.sqrt(d_u * d_u + (magnitude_weight * d_m) ** 2)
    return float(value) if value.ndim == 0 else value


def deformation_features(deformation, *, metric="ncc", eps=REST_NORM, magnitude_weight=1.0):
    """Feature map z(mu) whose Euclidean distances are the blending kernel's deformation distance.

    The runtime's default kernel (``kernel="chordal"``) is a Gaussian of Euclidean distances
    of features, hence positive definite; eq. (15)'s Gaussian of d_u^2 is not (d_u itself is
    not a squared distance). The features are

    * ``"ncc"``: z = (mu / ||mu||, 0) for ||mu|| >= ``eps``, and z = (0, ..., 0, 1) (one extra
      unit direction, orthogonal to every deformation) at rest; shape (..., D_u + 1). For any
      two descriptors ``|z - z'|^2 = 2 d_u`` exactly, d_u of eq. (14) *with its limits*: two
      rest states give 0, exactly one gives 2 = 2 * 1. |z - z'| is the chordal distance of the
      unit descriptors (~ the angle between them for small angles).
    * ``"ncc+magnitude"``: additionally the log amplitude
      ``m = magnitude_weight * ln(||mu|| + eps)``; shape (..., D_u + 2), so that
      ``|z - z'|^2 = 2 d_u + magnitude_weight^2 ln((||mu|| + eps) / (||mu'|| + eps))^2``. With
      weight 1 this is the log-polar metric of mu: a small change dmu of a deformation of
      amplitude a has ``|dz| ~ |dmu| / a`` in every direction (angle and log amplitude alike).
      Unlike the bounded d_m of :func:`deformation_distance` it grows without bound with the
      amplitude ratio (a rest state is ~|ln eps| from any real deformation); it is finite
      for every finite mu.

    Parameters
    ----------
    deformation : DeformationDescriptor or array_like of shape (..., D_u)
        Descriptors or flat vectors (written in the frames they are compared in).
    metric : {"ncc", "ncc+magnitude"}, default "ncc"
    eps : float, default 1e-12
        Rest-state norm (as in :func:`deformation_distance`) and the amplitude floor of m.
    magnitude_weight : float, default 1.0

    Returns
    -------
    ndarray of shape (..., D_u + 1) or (..., D_u + 2)
    """
    metric = as_choice(metric, "metric", DEFORMATION_METRICS)
    eps = as_positive_float(eps, "eps")
    magnitude_weight = _as_weight(magnitude_weight)
    v = _vectors("deformation", deformation, DeformationDescriptor)
    norm, unit = _scaled_norm(v)
    rest = norm < eps
    extra = 2 if metric == "ncc+magnitude" else 1
    out = np.zeros(v.shape[:-1] + (v.shape[-1] + extra,))
    out[..., : v.shape[-1]] = np.where(rest[..., None], 0.0, unit)
    out[..., v.shape[-1]] = np.where(rest, 1.0, 0.0)
    if extra == 2:
        out[..., -1] = magnitude_weight * np.log(norm + eps)
    return out


def deformation_kernel_distance(a, b, *, metric="ncc", eps=REST_NORM, magnitude_weight=1.0):
    """Euclidean distance of :func:`deformation_features`: the kernel's deformation distance.

    ``"ncc"``: ``sqrt(2 d_u)`` with d_u = ``deformation_distance(a, b)`` (eq. 14 and its
    limits). ``"ncc+magnitude"``: ``sqrt(2 d_u + (magnitude_weight ln((|mu| + eps) /
    (|mu'| + eps)))^2)``. Batch axes broadcast.

    Returns
    -------
    float or ndarray of the broadcast batch shape
    """
    za = deformation_features(a, metric=metric, eps=eps, magnitude_weight=magnitude_weight)
    zb = deformation_features(b, metric=metric, eps=eps, magnitude_weight=magnitude_weight)
    _check_lengths(za, zb)
    diff = za - zb
    value = np.sqrt(np.sum(diff * diff, axis=-1))
    return float(value) if value.ndim == 0 else value


def _as_weight(magnitude_weight):
    magnitude_weight = float(magnitude_weight)
    if not np.isfinite(magnitude_weight) or magnitude_weight < 0:
        raise ValueError(f"magnitude_weight must be a finite number >= 0; got {magnitude_weight!r}")
    return magnitude_weight


def _scaled_norm(v):
    """Euclidean norm over the last axis and the unit vectors (0 where v = 0), computed
    after scaling by max |v| so that neither 1e-200 nor 1e200 components under/overflow."""
    scale = np.max(np.abs(v), axis=-1, keepdims=True) if v.shape[-1] else np.zeros(v.shape[:-1] + (1,))
    safe = np.where(scale > 0, scale, 1.0)
    scaled = v / safe
    length = np.sqrt(np.sum(scaled * scaled, axis=-1, keepdims=True))
    unit = np.divide(scaled, length, out=np.zeros_like(scaled), where=length > 0)
    return (scale * length)[..., 0], unit


def _vectors(name, value, cls):
    if isinstance(value, (SiteDescriptor, DeformationDescriptor)):
        if not isinstance(value, cls):
            raise TypeError(f"{name} must be a {cls.__name__} or a flat vector; got {type(value).__name__}")
        return value.vector
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        raise ValueError(f"{name} must be a descriptor or an array of shape (..., D); got a scalar")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def _check_lengths(va, vb):
    if va.shape[-1] != vb.shape[-1]:
        raise ValueError(
            f"a and b must have the same vector length (same order); got {va.shape[-1]} and {vb.shape[-1]}"
        )
    try:
        np.broadcast_shapes(va.shape[:-1], vb.shape[:-1])
    except ValueError as exc:
        raise ValueError(
            f"the batch shapes of a {va.shape[:-1]} and b {vb.shape[:-1]} do not broadcast"
        ) from exc
