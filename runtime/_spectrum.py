"""The kernel matrix's spectrum and the stability guard of the fold (docs/METHOD.md §7.3).

``Phi = V diag(L) V^T`` is decomposed once (:class:`KernelSpectrum`); from it
``(Phi + lambda I)^-1`` and the fold ``C = (Phi + lambda I)^-1 Psi`` cost a product for any
lambda. The guard raises lambda on a log ladder until the largest coefficient stamp is at
most ``max_amplification`` times the largest example stamp (:func:`stable_regularization`,
evaluated on the row-compressed stamps of :func:`compress_rows`). :func:`solve_symmetric`
is the one-off solve with a singularity check. Used by :class:`~ddenrich.runtime.BlendModel`
(the fold) and the leave-one-out of :mod:`ddenrich.runtime._loo`.
"""

from __future__ import annotations

import math

import numpy as np

from ._errors import SingularKernelError

__all__ = ["solve_symmetric", "KernelSpectrum", "compress_rows", "stamp_scale", "stable_regularization",
           "check_amplification", "DEFAULT_MAX_AMPLIFICATION"]

#: Default bound of the coefficient amplification (KernelWidths.max_amplification).
DEFAULT_MAX_AMPLIFICATION = 100.0
#: Steps per decade of the regularisation ladder of :func:`stable_regularization`.
_LADDER_STEPS = 2

def solve_symmetric(A: np.ndarray, Y: np.ndarray, *,
                    what: str = "Phi + lambda I") -> tuple[np.ndarray, float]:
    """``A^-1 Y`` for a symmetric A by its eigendecomposition, with a singularity check.

    Parameters
    ----------
    A : ndarray of shape (N, N), symmetric
    Y : ndarray of shape (N, P)

    Returns
    -------
    X : ndarray of shape (N, P)
    cond : float
        ``max |eig| / min |eig|``.

    Raises
    ------
    SingularKernelError
        ``min |eig| <= N eps max |eig|``.
    """
    lam, V = np.linalg.eigh(A)
    mag = np.abs(lam)
    top = float(mag.max()) if mag.size else 1.0
    low = float(mag.min()) if mag.size else 1.0
    if low <= A.shape[0] * np.finfo(float).eps * top:
        raise SingularKernelError(f"{what}: singular (smallest |eigenvalue| {low:.3g}, largest {top:.3g})")
    return V @ ((V.T @ Y) / lam[:, None]), top / low


class KernelSpectrum:
    """``Phi = V diag(L) V^T`` once, and from it ``(Phi + lambda I)^-1`` for any lambda.

    Parameters
    ----------
    phi : ndarray of shape (N, N), symmetric
    """

    def __init__(self, phi: np.ndarray):
        self.L, self.V = np.linalg.eigh(phi)
        self.n = phi.shape[0]

    def shifted(self, lam: float) -> np.ndarray:
        """The eigenvalues of ``Phi + lambda I``."""
        return self.L + lam

    def singular(self, lam: float) -> bool:
        """``min |L + lambda| <= N eps max |L + lambda|`` (the singularity test of the fold)."""
        mag = np.abs(self.L + lam)
        return not mag.size or bool(mag.min() <= self.n * np.finfo(float).eps * mag.max())

    def condition(self, lam: float) -> float:
        mag = np.abs(self.L + lam)
        return float(mag.max() / mag.min()) if mag.size and mag.min() > 0 else float("inf")

    def inverse(self, lam: float) -> np.ndarray:
        """``(Phi + lambda I)^-1`` (symmetric)."""
        return (self.V / (self.L + lam)) @ self.V.T

    def solve(self, lam: float, Y: np.ndarray) -> np.ndarray:
        """``(Phi + lambda I)^-1 Y`` for Y (N, P)."""
        return self.V @ ((self.V.T @ Y) / (self.L + lam)[:, None])

    def amplification(self, lam: float, projected: np.ndarray, scale: float) -> float:
        """``max_j |C_j| / scale`` with ``C = (Phi + lambda I)^-1 Psi``.

        ``projected`` is ``V^T Psi_c`` for a row-compressed Psi (:func:`compress_rows`: the
        same row norms of any product), so the coefficient stamps' norms cost O(N^2 r).
        inf when singular.
        """
        if self.singular(lam) or not scale > 0:
            return float("inf") if self.singular(lam) else 0.0
        rows = (self.V / (self.L + lam)) @ projected
        value = float(np.sqrt(np.einsum("ij,ij->i", rows, rows).max())) / scale
        return value if np.isfinite(value) else float("inf")


def compress_rows(Y: np.ndarray) -> np.ndarray:
    """Y (N, P) -> an (N, min(N, P)) matrix Y_c with ``|b Y| = |b Y_c|`` for every b (QR)."""
    if Y.shape[1] > Y.shape[0]:
        Y = np.linalg.qr(Y.T, mode="r").T  # Y = (Q R)^T: |b Y| = |b R^T|
    return np.ascontiguousarray(Y)


def stamp_scale(stamps: np.ndarray) -> float:
    """``max_i |Psi_i|``: the largest Frobenius norm of an example stamp (N, ...)."""
    flat = stamps.reshape(stamps.shape[0], -1)
    return float(np.sqrt(np.einsum("ij,ij->i", flat, flat).max())) if flat.size else 0.0


def stable_regularization(spectrum: KernelSpectrum, projected: np.ndarray, scale: float, lam: float,
                          bound: float | None) -> tuple[float, float, float]:
    """The smallest lambda' >= lambda (on a log ladder) whose fold has amplification <= bound.

    The amplification of the fold is ``a(lambda) = max_j |C_j| / max_i |Psi_i|`` with
    ``C = (Phi + lambda I)^-1 Psi`` (stamp norms over all nodes): the largest coefficient
    stamp against the largest example stamp (1 for Phi = I). Near-duplicate keys with
    different stamps make it huge (their coefficients are ~ dPsi / (1 - Phi_ij) with
    opposite signs): they cancel at the keys, but not at queries between them, nor when
    top-k keeps only one of them.

    The ladder is lambda, then ``max(lambda, 1e-12) 10^(k/2)``, k = 1, 2, ... up to
    ``lambda_hi = max(0, -min L) + sqrt(N) / bound``, where the bound holds for certain
    (``|C_j| <= |A^-1|_2 |Psi|_F <= sqrt(N) max |Psi_i| / min(L + lambda)``); the ladder is
    bisected (the amplification decreases with lambda for a positive definite Phi).

    Returns
    -------
    lam_used : float
    amplification_used : float
        a(lam_used).
    amplification_requested : float
        a(lambda) (inf where Phi + lambda I is singular).
    """
    first = spectrum.amplification(lam, projected, scale)
    if bound is None or first <= bound:
        return lam, first, first
    n = spectrum.n
    top = max(0.0, -float(spectrum.L.min())) + math.sqrt(n) / bound
    start = max(lam, 1e-12)
    count = max(0, int(math.ceil(_LADDER_STEPS * math.log10(max(top / start, 1.0)))))
    ladder = [start * 10.0 ** (k / _LADDER_STEPS) for k in range(1, count)] + [max(top, start)]
    lo, hi = -1, len(ladder) - 1  # ladder[hi] satisfies the bound (up to rounding)
    values = {}
    while hi - lo > 1:
        mid = (lo + hi) // 2
        values[mid] = spectrum.amplification(ladder[mid], projected, scale)
        if values[mid] <= bound:
            hi = mid
        else:
            lo = mid
    used = ladder[hi]
    amp = values[hi] if hi in values else spectrum.amplification(used, projected, scale)
    return used, amp, first


def check_amplification(value):
    """None, or a finite number >= 1 (the stability guard's bound)."""
    if value is None:
        return None
    try:
        bound = float(value)
    except (TypeError, ValueError):
        bound = float("nan")
    if isinstance(value, (bool, np.bool_)) or not (np.isfinite(bound) and bound >= 1.0):
        raise ValueError(f"max_amplification: expected a number >= 1 or None, got {value!r}")
    return bound
