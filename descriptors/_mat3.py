"""3 x 3 linear algebra on Python floats, for one window at a time (the runtime's frame).

A LAPACK call on a single 3 x 3 matrix costs ~10-30 us of dispatch (``numpy.linalg.eigh``,
``svd``); the closed forms below cost a few microseconds in plain Python. They are used by
:class:`ddenrich.descriptors._mls.WindowSet` for a single window where they are certain to be
accurate (a well-conditioned covariance; a positive determinant), and LAPACK is used
otherwise, so the results are those of the batch path to rounding (tests: against
``numpy.linalg.inv``, ``pinv`` and the SVD of :func:`proper_polar_rotation`).

Matrices are row-major sequences of 9 floats ``(m00, m01, m02, m10, ..., m22)``.
"""

from __future__ import annotations

import math

__all__ = ["well_conditioned_inverse", "polar_rotation", "WELL_CONDITIONED"]

#: :func:`well_conditioned_inverse` accepts a symmetric positive semi-definite C when
#: ``det C > WELL_CONDITIONED tr(C)^3``, which implies ``lambda_min > 1e-3 lambda_max``
#: (``lambda_min >= 4 det / tr^2`` and ``lambda_max <= tr``).
WELL_CONDITIONED = 2.5e-4
#: Newton steps of :func:`polar_rotation` before it gives up (LAPACK takes over).
_MAX_STEPS = 30
#: :func:`polar_rotation` leaves F with ``det F <= 1e-6 (|F|_F^2 / 3)^(3/2)`` to the SVD (1 for
#: a rotation): the sign of a determinant near 0 is rounding, decided by LAPACK's LU like
#: the batch path, and the iteration would converge slowly there.
_NEAR_SINGULAR = 1e-6


def well_conditioned_inverse(c):
    """``C^-1`` of a symmetric positive semi-definite C by its adjugate, or None.

    Parameters
    ----------
    c : sequence of 9 floats
        Row-major C (symmetric).

    Returns
    -------
    tuple of 9 floats, or None
        None unless ``det C > 2.5e-4 tr(C)^3`` (so ``cond C < 1e3``: the adjugate's
        rounding is then ~1e-13 relative, that of a LAPACK inverse); the caller then uses
        the eigendecomposition (rank decisions, pseudo-inverses).
    """
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = c
    a00 = c11 * c22 - c12 * c21
    a01 = c02 * c21 - c01 * c22
    a02 = c01 * c12 - c02 * c11
    det = c00 * a00 + c10 * a01 + c20 * a02
    trace = c00 + c11 + c22
    if not (trace > 0.0 and det > WELL_CONDITIONED * trace * trace * trace):
        return None
    a10 = c12 * c20 - c10 * c22
    a11 = c00 * c22 - c02 * c20
    a12 = c02 * c10 - c00 * c12
    a20 = c10 * c21 - c11 * c20
    a21 = c01 * c20 - c00 * c21
    a22 = c00 * c11 - c01 * c10
    inv = 1.0 / det
    return (a00 * inv, a01 * inv, a02 * inv, a10 * inv, a11 * inv, a12 * inv, a20 * inv, a21 * inv, a22 * inv)


def polar_rotation(f):
    """The rotation R of the polar decomposition F = R S for det F > 0 (Newton), and det F.

    Newton's iteration ``X <- (g X + X^-T / g) / 2`` from X = F converges quadratically to R
    (the singular values sigma go to 1 by ``sigma <- (sigma + 1 / sigma) / 2``, the singular
    vectors stay): after a step of Frobenius size delta the error is ~ delta^2 / 2, so it
    stops after a step below 1e-8. ``g = (|X^-1|_F / |X|_F)^(1/2)`` (Higham's scaling) while
    a step exceeds 1e-2 when F is far from a rotation (det F outside (0.5, 2)), g = 1
    otherwise. F = I gives R = I exactly.

    Parameters
    ----------
    f : sequence of 9 floats
        Row-major F.

    Returns
    -------
    rotation : list of 9 floats, or None
        None when F is inverted or nearly singular (``det F <= 1e-6 (|F|_F^2 / 3)^(3/2)``) or
        the iteration did not converge; the caller uses the SVD.
    det : float
        det F.
    """
    x00, x01, x02, x10, x11, x12, x20, x21, x22 = f
    det_f = None
    scaled = False
    for _ in range(_MAX_STEPS):
        # cofactors: X^-T = cof(X) / det X
        k00 = x11 * x22 - x12 * x21
        k01 = x12 * x20 - x10 * x22
        k02 = x10 * x21 - x11 * x20
        k10 = x02 * x21 - x01 * x22
        k11 = x00 * x22 - x02 * x20
        k12 = x01 * x20 - x00 * x21
        k20 = x01 * x12 - x02 * x11
        k21 = x02 * x10 - x00 * x12
        k22 = x00 * x11 - x01 * x10
        det = x00 * k00 + x01 * k01 + x02 * k02
        if det_f is None:
            det_f = det
            norm_x = (x00 * x00 + x01 * x01 + x02 * x02 + x10 * x10 + x11 * x11 + x12 * x12 + x20 * x20
                      + x21 * x21 + x22 * x22)
            # near-singular (or inverted) F: the sign of its determinant is LAPACK's to decide
            if not det > _NEAR_SINGULAR * (norm_x * (1.0 / 3.0)) ** 1.5:
                return None, det_f
            scaled = not 0.5 < det < 2.0
        if scaled:
            norm_x = (x00 * x00 + x01 * x01 + x02 * x02 + x10 * x10 + x11 * x11 + x12 * x12 + x20 * x20
                      + x21 * x21 + x22 * x22)
            norm_k = (k00 * k00 + k01 * k01 + k02 * k02 + k10 * k10 + k11 * k11 + k12 * k12 + k20 * k20
                      + k21 * k21 + k22 * k22)
            g = math.sqrt(math.sqrt(norm_k) / (det * math.sqrt(norm_x)))  # |X^-1|_F = |cof X|_F / det
            a, b = 0.5 * g, 0.5 / (g * det)
        else:
            a, b = 0.5, 0.5 / det
        n00, n01, n02 = a * x00 + b * k00, a * x01 + b * k01, a * x02 + b * k02
        n10, n11, n12 = a * x10 + b * k10, a * x11 + b * k11, a * x12 + b * k12
        n20, n21, n22 = a * x20 + b * k20, a * x21 + b * k21, a * x22 + b * k22
        step = ((n00 - x00) ** 2 + (n01 - x01) ** 2 + (n02 - x02) ** 2 + (n10 - x10) ** 2 + (n11 - x11) ** 2
                + (n12 - x12) ** 2 + (n20 - x20) ** 2 + (n21 - x21) ** 2 + (n22 - x22) ** 2)
        x00, x01, x02, x10, x11, x12, x20, x21, x22 = n00, n01, n02, n10, n11, n12, n20, n21, n22
        if not step < 1e300:  # overflow or NaN: give up
            return None, det_f
        if step < 1e-4:  # |step|_F < 1e-2
            if not scaled and step < 1e-16:  # |step|_F < 1e-8: error ~1e-16 / 2
                return [x00, x01, x02, x10, x11, x12, x20, x21, x22], det_f
            scaled = False
    return None, det_f
