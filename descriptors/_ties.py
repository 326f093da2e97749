"""Tie rules: how a comparison that rounding would otherwise decide is decided (docs/METHOD.md §5.7).

The numpy, batch and compiled paths compute the same quantities with different last bits
(SIMD dispatch, BLAS kernels, closed forms against LAPACK), so every comparison that a
degenerate input brings to a tie -- a value at a threshold, two equal distances, two equal
singular values -- goes through one of the rules below, with an explicit tolerance and a
documented winner:

* :func:`exceeds`: ``value > bound (1 + THRESHOLD_RTOL)``; a value within a relative 1e-9
  of the bound counts as not above it (the degenerate side wins);
* :func:`first_nearest`: among squared distances, the lowest index whose distance is within
  ``TIE_RTOL (d_min + scale)`` of the smallest d_min (scale: the coordinates' magnitude, so
  that points at rounding distance tie too);
* :func:`first_largest`: among non-negative values, the lowest index within a relative
  ``TIE_RTOL`` of the largest;
* :data:`ANGLE_TOL`: angles (rad) and cosines within 1e-9 of a tie (a turn of pi, an axis
  perpendicular to a reference) count as the tie, whose winner each rule documents;
* :data:`SINGULAR_RTOL`: singular values within 1e-9 of the largest of one another are equal,
  and det F within 1e-9 (|F|_F^2 / 3)^(3/2) of 0 is 0 (a singular F counts as inverted).
"""

from __future__ import annotations

import numpy as np

__all__ = ["THRESHOLD_RTOL", "TIE_RTOL", "ANGLE_TOL", "SINGULAR_RTOL", "exceeds", "first_nearest",
           "nearest_limit", "first_largest", "singular_tie", "singular_det", "angle_tie"]

#: A value within this relative distance of a threshold is not above it (:func:`exceeds`).
THRESHOLD_RTOL = 1e-9
#: Distances (relative, plus this times the coordinates' scale) or values (relative) within
#: this of the best tie; the lowest index wins (:func:`first_nearest`, :func:`first_largest`).
TIE_RTOL = 1e-12
#: Angles (rad) and cosines within this of a tie are the tie.
ANGLE_TOL = 1e-9
#: Singular values within this times the largest of each other are tied; |det F| within
#: this times (|F|_F^2 / 3)^(3/2) is 0.
SINGULAR_RTOL = 1e-9


def exceeds(value: float, bound: float) -> bool:
    """``value > bound (1 + THRESHOLD_RTOL)``: above a non-negative threshold beyond rounding.

    A value at the threshold to within a relative 1e-9 is a tie and counts as not above it,
    whichever side its last bits fall on.
    """
    return value > bound * (1.0 + THRESHOLD_RTOL)


def nearest_limit(d2_min, scale: float = 0.0):
    """The largest squared distance that ties with the smallest ``d2_min`` (float or array):
    ``(d + TIE_RTOL (d + scale))^2`` with ``d = sqrt(d2_min)``, ``scale`` (length) the
    magnitude of the coordinates the distances were computed from (their rounding is
    ~1e-16 scale)."""
    d = np.sqrt(d2_min)
    limit = d + TIE_RTOL * (d + scale)
    return limit * limit


def first_nearest(d2: np.ndarray, scale: float = 0.0):
    """The lowest index (along the last axis) among the squared distances ``d2`` that tie with
    the smallest (:func:`nearest_limit`); an int for a 1-D ``d2``, else an array of ints.

    ``inf`` entries never win unless all are ``inf`` (then index 0).
    """
    d2 = np.asarray(d2)
    limit = nearest_limit(d2.min(axis=-1, keepdims=True), scale)
    at = np.argmax(d2 <= limit, axis=-1)  # the first True
    return int(at) if d2.ndim == 1 else at


def first_largest(values) -> int:
    """The lowest index among non-negative ``values`` within a relative ``TIE_RTOL`` of the largest."""
    values = np.asarray(values, dtype=np.float64)
    top = float(values.max())
    return int(np.argmax(values >= top - TIE_RTOL * abs(top)))


def singular_tie(s: np.ndarray) -> np.ndarray:
    """Which of the singular values ``s`` (descending, shape (3,)) tie with the smallest:
    ``s_j - s_min <= SINGULAR_RTOL s_max`` (a suffix of ``s``)."""
    return s - s[-1] <= SINGULAR_RTOL * s[0]


def singular_det(det, frobenius_sq):
    """det F with the values within ``SINGULAR_RTOL (|F|_F^2 / 3)^(3/2)`` of 0 set to 0.0
    (a singular F, whose determinant's sign is rounding; arrays or floats)."""
    scale = SINGULAR_RTOL * (np.asarray(frobenius_sq) * (1.0 / 3.0)) ** 1.5
    return np.where(np.abs(det) <= scale, 0.0, det)


def angle_tie(angle: float, at: float) -> bool:
    """``|angle - at| <= ANGLE_TOL`` (radians, or cosines)."""
    return abs(angle - at) <= ANGLE_TOL

