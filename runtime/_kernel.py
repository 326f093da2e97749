"""Gaussian kernel weights of eq. (15) between descriptor vectors, computed in log space.

    d_rho(rho, rho')^2 = |rho - rho'|^2                                   (eq. 9)
    d_u(mu, mu')       = 1 - <mu, mu'> / (|mu| |mu'|)                      (eq. 14, "ncc")
    log w_i            = -d_rho^2 / (2 sigma_rho^2) - d_u^2 / (2 sigma_u^2)    (eq. 15)

The deformation metrics are those of :func:`ddenrich.descriptors.deformation_distance`
(METHOD.md 6; "ncc" and "ncc+magnitude"), evaluated here in a vectorised form against
all N examples at once: example keys are pre-normalised so that a query costs two
matrix-vector products, O(N (D_rho + D_u)). ``tests/runtime/test_kernel.py`` proves the
two forms equal.

Weights never become NaN: log weights are clamped to a finite floor, the width
coefficients 1/(2 sigma^2) are capped (sigma -> 0), and normalised weights use log-sum-exp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["MAX_ABS", "METRICS", "DeformationKeys", "ExampleKeys", "width_coefficient", "log_weights", "normalized"]

#: The deformation metrics (METHOD.md 6).
METRICS = ("ncc", "ncc+magnitude")

#: Largest 1/(2 sigma^2) used (sigma below ~7e-51 acts as 7e-51): with keys and queries
#: below MAX_ABS in magnitude every term of the log weight stays finite (no inf - inf).
_MAX_COEFF = 1e100
#: Largest accepted magnitude of a descriptor component (real ones are O(1)).
MAX_ABS = 1e100
#: Finite floor of the log weights (exp of it is 0; log-sum-exp stays finite).
LOG_FLOOR = -1e300


#: |mu| below this counts as the rest state (the limits of METHOD.md 6): the default ``eps``
#: of ddenrich.descriptors.deformation_distance (a test checks the limits agree).
EPS = 1e-12


def width_coefficient(sigma: float) -> float:
    """``1 / (2 sigma^2)``, capped at 1e100 so that sigma -> 0 stays finite."""
    if not sigma > 1e-60:
        return _MAX_COEFF
    return float(min(0.5 / (sigma * sigma), _MAX_COEFF))


@dataclass(frozen=True)
class DeformationKeys:
    """Deformation vectors of N examples, pre-normalised for the vectorised metric.

    Attributes
    ----------
    unit : ndarray of shape (N, D_u)
        ``mu_i / |mu_i|`` (0 where ``small``).
    norm : ndarray of shape (N,)
        ``|mu_i|``.
    small : ndarray of bool, shape (N,)
        ``|mu_i| < eps`` (the "no deformation" limit of METHOD.md 6).
    """

    unit: np.ndarray
    norm: np.ndarray
    small: np.ndarray

    @classmethod
    def from_vectors(cls, mu: np.ndarray, eps: float) -> "DeformationKeys":
        norm = np.sqrt(np.einsum("...i,...i->...", mu, mu))
        small = norm < eps
        safe = np.where(small, 1.0, norm)
        unit = mu / safe[..., None]
        unit[small] = 0.0
        return cls(unit, norm, small)


@dataclass(frozen=True)
class ExampleKeys:
    """The N examples' keys (site and deformation vectors, each in its own frame).

    Attributes
    ----------
    site : ndarray of shape (N, D_rho)
    site_sq : ndarray of shape (N,)
        ``|rho_i|^2``.
    deformation : ndarray of shape (N, D_u)
    dkeys : DeformationKeys
    metric : str
        "ncc" or "ncc+magnitude".
    """

    site: np.ndarray
    site_sq: np.ndarray
    deformation: np.ndarray
    dkeys: DeformationKeys
    metric: str

    @classmethod
    def build(cls, site: np.ndarray, deformation: np.ndarray, metric: str) -> "ExampleKeys":
        if metric not in METRICS:
            raise ValueError(f"metric: expected one of {list(METRICS)}, got {metric!r}")
        site = np.ascontiguousarray(site, dtype=np.float64)
        deformation = np.ascontiguousarray(deformation, dtype=np.float64)
        eps = deformation_eps()
        return cls(site, np.einsum("ij,ij->i", site, site), deformation,
                   DeformationKeys.from_vectors(deformation, eps), metric)

    @property
    def n(self) -> int:
        return self.site.shape[0]

    # -- query against all examples ------------------------------------------------------

    def sq_distances(self, site_q: np.ndarray, def_q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Squared distances of queries to every example.

        Parameters
        ----------
        site_q : ndarray of shape (D_rho,) or (K, D_rho)
        def_q : ndarray of shape (D_u,) or (K, D_u)

        Returns
        -------
        drho2, du2 : ndarrays of shape (N,) or (K, N)
        """
        drho2 = self.site @ site_q.T  # (N,) or (N, K)
        drho2 *= -2.0
        drho2 += (site_q * site_q).sum(-1)
        drho2 = drho2.T + self.site_sq
        np.maximum(drho2, 0.0, out=drho2)
        q = DeformationKeys.from_vectors(def_q, deformation_eps())
        du = _ncc(self.dkeys, q, (self.dkeys.unit @ q.unit.T).T)
        if self.metric == "ncc+magnitude":
            du = _with_magnitude(du, self.dkeys, q)
        return drho2, du * du

    def pairwise_sq_distances(self) -> tuple[np.ndarray, np.ndarray]:
        """The (N, N) squared distances between the examples (offline; exact differences).

        Computed from differences, not from the Gram expansion used per query, so that
        identical keys give exactly 0 (duplicates are recognised) and near-identical ones
        keep their relative precision: ``d_rho^2 = |rho_i - rho_j|^2`` and, for "ncc",
        ``d_u = |mu_i/|mu_i| - mu_j/|mu_j||^2 / 2`` (= 1 - cos, eq. 14) with the limits.
        Symmetric, 0 on the diagonal.
        """
        drho2 = _pairwise_sq(self.site)
        k = self.dkeys
        du = 0.5 * _pairwise_sq(k.unit)
        np.clip(du, 0.0, 2.0, out=du)
        both = np.logical_and(k.small[:, None], k.small[None, :])
        one = np.logical_xor(k.small[:, None], k.small[None, :])
        if both.any() or one.any():
            du = np.where(both, 0.0, np.where(one, 1.0, du))
        if self.metric == "ncc+magnitude":
            du = _with_magnitude(du, k, k)
        du2 = du * du
        du2 = 0.5 * (du2 + du2.T)
        np.fill_diagonal(drho2, 0.0)
        np.fill_diagonal(du2, 0.0)
        return drho2, du2


def _pairwise_sq(X: np.ndarray, chunk: int = 1 << 22) -> np.ndarray:
    """``|x_i - x_j|^2`` for all pairs of rows, by differences in chunks (symmetric)."""
    n, d = X.shape
    out = np.empty((n, n))
    step = max(1, chunk // max(1, n * d))
    for i0 in range(0, n, step):
        diff = X[i0:i0 + step, None, :] - X[None, :, :]
        out[i0:i0 + step] = np.einsum("ijk,ijk->ij", diff, diff)
    return 0.5 * (out + out.T)


def deformation_eps() -> float:
    """The norm below which a deformation descriptor counts as "no deformation"."""
    return EPS


def _ncc(ex: DeformationKeys, q: DeformationKeys, cross: np.ndarray) -> np.ndarray:
    """eq. (14) with the limits of METHOD.md 6; ``cross`` = <unit_q, unit_i>, shape (..., N)."""
    du = 1.0 - cross
    np.clip(du, 0.0, 2.0, out=du)
    qs = np.asarray(q.small)[..., None] if np.ndim(q.small) else q.small
    both = np.logical_and(qs, ex.small)
    one = np.logical_xor(qs, ex.small)
    if np.any(both) or np.any(one):
        du = np.where(both, 0.0, np.where(one, 1.0, du))
    return du


def _with_magnitude(du: np.ndarray, ex: DeformationKeys, q: DeformationKeys) -> np.ndarray:
    """"ncc+magnitude": ``sqrt(d_u^2 + d_m^2)``, ``d_m = | |mu| - |mu'| | / (|mu| + |mu'|)``.

    Limits (as in ddenrich.descriptors.deformation_distance with magnitude_weight 1): both
    at rest -> d_m = 0, exactly one at rest -> d_m = 1.
    """
    qn = np.asarray(q.norm)[..., None] if np.ndim(q.norm) else q.norm
    qs = np.asarray(q.small)[..., None] if np.ndim(q.small) else q.small
    total = qn + ex.norm
    dm = np.abs(qn - ex.norm) / np.where(total > 0.0, total, 1.0)
    both = np.logical_and(qs, ex.small)
    one = np.logical_xor(qs, ex.small)
    if np.any(both) or np.any(one):
        dm = np.where(both, 0.0, np.where(one, 1.0, dm))
    return np.sqrt(du * du + dm * dm)


def log_weights(drho2: np.ndarray, du2: np.ndarray, a_rho: float, a_u: float) -> np.ndarray:
    """``log w = -a_rho d_rho^2 - a_u d_u^2`` (eq. 15), clamped to a finite floor.

    Parameters
    ----------
    drho2, du2 : ndarray of shape (..., N)
        Squared distances.
    a_rho, a_u : float
        ``1/(2 sigma_rho^2)`` and ``1/(2 sigma_u^2)`` (see :func:`width_coefficient`).

    Returns
    -------
    ndarray of shape (..., N), every entry finite and <= 0.
    """
    out = drho2 * (-a_rho)
    out -= du2 * a_u
    np.maximum(out, LOG_FLOOR, out=out)
    return out


def normalized(logw: np.ndarray, axis: int = -1) -> np.ndarray:
    """Shepard weights ``w / sum w`` from log weights by log-sum-exp (never NaN, sum 1).

    With every log weight far below the largest, the largest example gets weight 1 (the
    nearest example wins as sigma -> 0); with equal log weights all get 1/N.
    """
    top = logw.max(axis=axis, keepdims=True)
    w = np.exp(logw - top)
    w /= w.sum(axis=axis, keepdims=True)
    return w
