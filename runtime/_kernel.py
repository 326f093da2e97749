"""Gaussian kernel weights between descriptor vectors, computed in log space.

    d_rho(rho, rho')^2 = |rho - rho'|^2                                   (eq. 9)
    log w_i = -d_rho^2 / (2 sigma_rho^2) - d_k^2 / (2 sigma_u^2)

with the deformation term d_k^2 of the chosen *kernel*:

- ``kernel="chordal"`` (default): ``d_k = |z(mu) - z(mu')|``, the Euclidean distance of
  :func:`ddenrich.descriptors.deformation_features` (unit descriptor, one extra unit direction
  for the rest state, and for "ncc+magnitude" the log amplitude ``ln(|mu| + eps)``). For
  "ncc" ``d_k^2 = 2 d_u`` exactly (eq. 14 with the limits of docs/METHOD.md §6.1). The weight is a
  product of Gaussians of Euclidean distances in a feature space, so Phi is positive
  (semi-)definite (Schur product theorem).
- ``kernel="paper"``: eq. (15) as printed, ``d_k = d_u`` of eq. (14) ("ncc") or
  ``sqrt(d_u^2 + d_m^2)`` ("ncc+magnitude"), exactly
  :func:`ddenrich.descriptors.deformation_distance`. Not positive definite (a Gaussian of
  ``d_u^2 ~ theta^4 / 4``); kept for the experiments.

Per query against all N examples the terms come from pre-normalised keys in matrix-vector
products, O(N (D_rho + D_u)); offline (Phi, leave-one-out) from exact differences, so that
duplicates give exactly 0. ``tests/runtime/test_kernel.py`` proves the forms equal and
equal to the ddenrich.descriptors functions.

Weights never become NaN: log weights are clamped to a finite floor, the width
coefficients 1/(2 sigma^2) are capped (sigma -> 0), and normalised weights use log-sum-exp.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np

from . import _compiled

__all__ = ["MAX_ABS", "METRICS", "KERNELS", "DEFAULT_KERNEL", "DeformationKeys", "ExampleKeys",
           "width_coefficient", "log_weights", "normalized", "symmetric_orbits", "FusedChordalKernel"]

#: The deformation metrics (docs/METHOD.md §6.1).
METRICS = ("ncc", "ncc+magnitude")
#: The kernels (module docstring): the positive definite default and eq. (15) as printed.
KERNELS = ("chordal", "paper")
DEFAULT_KERNEL = "chordal"

#: Largest 1/(2 sigma^2) used (sigma below ~7e-51 acts as 7e-51): with keys and queries
#: below MAX_ABS in magnitude every term of the log weight stays finite (no inf - inf).
_MAX_COEFF = 1e100
#: Largest accepted magnitude of a descriptor component (real ones are O(1)).
MAX_ABS = 1e100
#: Finite floor of the log weights (exp of it is 0; log-sum-exp stays finite).
LOG_FLOOR = -1e300


#: Below this squared feature distance a query is "at" a key: the chordal term (and the site
#: term) are recomputed from exact differences (the Gram expansion leaves ~1e-16, which
#: matters for sigma -> 0: exp(-1e-16 / (2 sigma^2)) at sigma = 1e-12).
NEAR = 1e-10

#: |mu| below this counts as the rest state (the limits of docs/METHOD.md §6.1): the default ``eps``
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
        ``|mu_i| < eps`` (the "no deformation" limit of docs/METHOD.md §6.1).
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

    def features(self, metric: str) -> np.ndarray:
        """:func:`ddenrich.descriptors.deformation_features` (weight 1, eps = EPS) of these keys.

        ``[unit, rest]`` (rest = 1.0 where ``small``), and ``ln(|mu| + eps)`` for
        "ncc+magnitude"; shape (..., D_u + 1) or (..., D_u + 2).
        """
        parts = [self.unit, np.asarray(self.small, dtype=np.float64)[..., None]]
        if metric == "ncc+magnitude":
            parts.append(np.log(np.asarray(self.norm) + EPS)[..., None])
        return np.concatenate(parts, axis=-1)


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
    kernel : str
        "chordal" (positive definite, the default) or "paper" (eq. 15 as printed).
    """

    site: np.ndarray
    site_sq: np.ndarray
    deformation: np.ndarray
    dkeys: DeformationKeys
    metric: str
    kernel: str = DEFAULT_KERNEL

    @classmethod
    def build(cls, site: np.ndarray, deformation: np.ndarray, metric: str,
              kernel: str = DEFAULT_KERNEL) -> "ExampleKeys":
        if metric not in METRICS:
            raise ValueError(f"metric: expected one of {list(METRICS)}, got {metric!r}")
        if kernel not in KERNELS:
            raise ValueError(f"kernel: expected one of {list(KERNELS)}, got {kernel!r}")
        site = np.ascontiguousarray(site, dtype=np.float64)
        deformation = np.ascontiguousarray(deformation, dtype=np.float64)
        eps = deformation_eps()
        return cls(site, np.einsum("ij,ij->i", site, site), deformation,
                   DeformationKeys.from_vectors(deformation, eps), metric, kernel)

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
        drho2, dk2 : ndarrays of shape (N,) or (K, N)
            ``d_rho^2`` and the kernel's deformation term ``d_k^2`` (module docstring):
            chordal ``|z - z_j|^2`` (= 2 d_u for "ncc"), paper ``d_u^2`` (or
            ``d_u^2 + d_m^2``).
        """
        drho2 = self.site @ site_q.T  # (N,) or (N, K)
        drho2 *= -2.0
        drho2 += (site_q * site_q).sum(-1)
        drho2 = drho2.T + self.site_sq
        np.maximum(drho2, 0.0, out=drho2)
        q = DeformationKeys.from_vectors(def_q, deformation_eps())
        if self.kernel == "chordal":
            dk2 = _chordal(self.dkeys, q, self.metric)
            close = np.nonzero(dk2 < NEAR)
            if close[-1].size:  # near a key: exact differences instead of the Gram expansion
                qi = close[0] if dk2.ndim == 2 else ()
                j = close[-1]
                zs = q.features(self.metric)
                zs = zs[qi] if dk2.ndim == 2 else zs[None, :]
                sq = site_q[qi] if dk2.ndim == 2 else site_q[None, :]
                dz = self.dkeys.features(self.metric)[j] - zs
                ds = self.site[j] - sq
                dk2[close] = np.einsum("ij,ij->i", dz, dz)
                drho2[close] = np.einsum("ij,ij->i", ds, ds)
            return drho2, dk2
        du = _ncc(self.dkeys, q, (self.dkeys.unit @ q.unit.T).T)
        if self.metric == "ncc+magnitude":
            du = _with_magnitude(du, self.dkeys, q)
        return drho2, du * du

    def exact_sq_distances(self, site_q: np.ndarray, def_q: np.ndarray,
                           idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(d_rho^2, d_k^2)`` of one query to the examples ``idx`` from exact differences
        (chordal kernel; what :meth:`sq_distances` uses next to a key)."""
        q = DeformationKeys.from_vectors(def_q, deformation_eps())
        dz = self.dkeys.features(self.metric)[idx] - q.features(self.metric)
        ds = self.site[idx] - site_q
        return np.einsum("ij,ij->i", ds, ds), np.einsum("ij,ij->i", dz, dz)

    def pairwise_sq_distances(self) -> tuple[np.ndarray, np.ndarray]:
        """The (N, N) squared distances between the examples (offline; exact differences).

        Computed from differences, not from the Gram expansion used per query, so that
        identical keys give exactly 0 (duplicates are recognised) and near-identical ones
        keep their relative precision: ``d_rho^2 = |rho_i - rho_j|^2``; chordal
        ``d_k^2 = |z_i - z_j|^2`` of the feature vectors; paper: ``d_u = |mu_i/|mu_i| -
        mu_j/|mu_j||^2 / 2`` (= 1 - cos, eq. 14) with the limits, squared. Symmetric, 0 on
        the diagonal.
        """
        drho2 = _pairwise_sq(self.site)
        k = self.dkeys
        if self.kernel == "chordal":
            du2 = _pairwise_sq(k.features(self.metric))
        else:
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


#: Rounding margin of FusedChordalKernel's "near a key" bound, relative to the magnitudes summed.
FUSED_MARGIN = 1e-12
#: From this many examples FusedChordalKernel works on the keys' index orbits.
ORBIT_MIN_N = 256


class FusedChordalKernel:
    """The chordal kernel's log weights of one query in one matrix-vector product.

    For a query (rho, mu) away from the rest state, with z = mu / |mu|,

        log w_j = [2 a_rho rho_j, 2 a_u z_j, b_j, -a_rho] . [rho, z, 1, |rho|^2],
        b_j = -a_rho |rho_j|^2 - 2 a_u,

    the site term and the unit-feature term of ``BlendModel._log_kernel_one`` summed (minus
    ``a_u (ln(|mu_j| + eps) - ln(|mu| + eps))^2``, exact, for "ncc+magnitude"). That method
    caps each term at 0 and recomputes from exact differences where both exceed ``-NEAR a``
    (next to a key); their sum then exceeds ``-NEAR (a_rho + a_u)``. So where the largest
    fused log weight stays below that bound, widened by ``FUSED_MARGIN`` of the summed
    magnitudes ``a_rho (|rho_j|^2 + |rho|^2) + 4 a_u`` for the fused product's rounding, the
    caps and the recomputation do nothing and the two agree to rounding; elsewhere
    :meth:`log_weights` returns None and the caller uses the term-by-term path.

    Keys with the descriptors' index symmetry (:func:`symmetric_orbits`; checked to 1e-14 of
    the largest component) and N >= ``ORBIT_MIN_N``: the product runs on the orbits,
    ``K q = K_c (C q)`` with K_c the keys' orbit representatives and ``C q`` the query's orbit
    sums (any query): 49 instead of 78 columns per key for the default orders (below that N
    the extra small product costs more than it saves).

    Built by :meth:`build` from a model's precomputed terms.
    """

    def __init__(self, matrix, orbit_sums, a_rho, a_u, near, near_per_site_sq, log_norm_scaled, eps):
        # column-major: numpy's gemv reads an (N, m) Fortran array ~25 % faster at N = 1000
        self.matrix, self.orbit_sums = np.asfortranarray(matrix), orbit_sums
        self.a_rho, self.sqrt_au = a_rho, math.sqrt(a_u)
        self.near, self.near_per_site_sq = near, near_per_site_sq
        self.log_norm_scaled, self.eps = log_norm_scaled, eps
        self.eps_sq = eps * eps
        width = matrix.shape[1] if orbit_sums is None else orbit_sums.shape[1]
        self.members = _compiled.orbit_members(orbit_sums, width)
        self.log_norm_or_empty = (np.empty(0) if log_norm_scaled is None
                                  else np.ascontiguousarray(log_norm_scaled))
        self.params = {shepard: _compiled.kernel_parameters(self.eps_sq, near, near_per_site_sq, self.sqrt_au,
                                                            EPS, LOG_FLOOR, shepard)
                       for shepard in (False, True)}

    @classmethod
    def build(cls, model) -> "FusedChordalKernel":
        """From a BlendModel's chordal terms (``_site2a``, ``_unit2a``, ``_site_term``, ...)."""
        k = model.keys
        a_rho, a_u = model._a_rho, model._a_u
        ds, du = k.site.shape[1], k.deformation.shape[1]
        fused = np.empty((k.n, ds + du + 2))
        fused[:, :ds] = model._site2a
        fused[:, ds:ds + du] = model._unit2a
        fused[:, ds + du] = -model._site_term - 2.0 * a_u
        fused[:, ds + du + 1] = -a_rho
        orbit_sums = None
        if k.n >= ORBIT_MIN_N:
            compressed = _orbit_compression(fused, ds, du, model.site_order, model.deformation_order)
            if compressed is not None:
                fused, orbit_sums = compressed
        near = NEAR * (a_rho + a_u) + FUSED_MARGIN * (a_rho * float(k.site_sq.max()) + 4.0 * a_u)
        log_norm = math.sqrt(a_u) * model._log_norm if k.metric == "ncc+magnitude" else None
        return cls(fused, orbit_sums, a_rho, a_u, near, FUSED_MARGIN * a_rho, log_norm, deformation_eps())

    def log_weights(self, s: np.ndarray, d: np.ndarray):
        """``log w`` (N,) of one checked query (D_rho,), (D_u,), or None (see the class)."""
        found = self._log_weights_top(s, d)
        return None if found is None else found[0]

    def weights(self, s: np.ndarray, d: np.ndarray, shepard: bool):
        """The blend weights of one query, or None where :meth:`log_weights` is None or the
        query is not finite and below ``MAX_ABS`` (the caller then checks it and takes the
        term-by-term path).

        ``s``, ``d``: float64 vectors of the keys' lengths (the caller checks type and shape).
        shepard: ``w / sum w`` by log-sum-exp (as :func:`normalized`, the maximum known from
        the near-key test), else ``w = exp(log w)`` (rbf).
        """
        compiled = _compiled.kernel()
        if compiled is not None and self.matrix.shape[0] <= _compiled.MAX_N:  # one compiled loop
            w = compiled(s, d, self.matrix, self.members, self.log_norm_or_empty, self.params[shepard])
            return w if w.shape[0] else None
        found = self._log_weights_top(s, d)
        if found is None:
            return None
        logw, top = found
        if not shepard:
            np.maximum(logw, LOG_FLOOR, out=logw)
            return np.exp(logw, out=logw)
        logw -= top
        w = np.exp(logw, out=logw)
        w *= 1.0 / float(w.sum())
        return w

    def _log_weights_top(self, s: np.ndarray, d: np.ndarray):
        """``(log w, max log w)``, or None: the query at rest, not finite, at or above
        ``MAX_ABS`` (sum of squares >= 1e200), or next to a key (the class docstring)."""
        ss = float(s.dot(s))
        dd = float(d.dot(d))
        if not (ss + dd < 1e200 and dd >= self.eps_sq):
            return None
        norm = math.sqrt(dd)
        ds, du = s.shape[0], d.shape[0]
        q = np.empty(ds + du + 2)
        q[:ds] = s
        np.multiply(d, 1.0 / norm, out=q[ds:ds + du])
        q[-2] = 1.0
        q[-1] = ss
        if self.orbit_sums is not None:
            q = self.orbit_sums.dot(q)
        logw = self.matrix.dot(q)
        top = float(logw.max())
        if not top <= -(self.near + self.near_per_site_sq * ss):
            return None
        if self.log_norm_scaled is not None:  # - a_u (ln(|mu_j| + eps) - ln(|mu| + eps))^2
            dm = self.log_norm_scaled - self.sqrt_au * math.log(norm + EPS)
            dm *= dm
            logw -= dm
            top = float(logw.max())
        return logw, top


def _orbit_compression(fused, ds, du, site_order, deformation_order):
    """(the fused matrix on the orbits, the query's orbit-sum matrix), or None when the keys'
    lengths or values do not have the descriptors' symmetry."""
    if (ds != (3 ** (site_order + 1) - 1) // 2 or du != sum(3 ** (n + 1) for n in range(1, deformation_order
                                                                                        + 1))):
        return None
    rep, member = symmetric_orbits(site_order, deformation_order)
    for cols in (slice(0, ds), slice(ds, ds + du)):
        part = fused[:, cols]
        if np.abs(part - fused[:, rep[member[cols]]]).max() > 1e-14 * max(float(np.abs(part).max()), 1e-300):
            return None
    m = rep.size
    C = np.zeros((m + 2, ds + du + 2))
    C[member, np.arange(ds + du)] = 1.0
    C[m, ds + du] = C[m + 1, ds + du + 1] = 1.0
    return np.ascontiguousarray(np.concatenate([fused[:, rep], fused[:, ds + du:]], axis=1)), C


def _chordal(ex: DeformationKeys, q: DeformationKeys, metric: str) -> np.ndarray:
    """``|z_q - z_j|^2`` of the feature vectors, (..., N): ``2 - 2 <z_q, z_j>`` for the unit
    parts (both unit vectors; capped at [0, 4]) plus the squared log-amplitude difference."""
    qs = np.asarray(q.small, dtype=np.float64)
    cross = (ex.unit @ q.unit.T).T  # (..., N)
    cross += qs[..., None] * ex.small if np.ndim(qs) else qs * ex.small
    out = 2.0 - 2.0 * cross
    np.clip(out, 0.0, 4.0, out=out)
    if metric == "ncc+magnitude":
        qm = np.log(np.asarray(q.norm) + EPS)
        dm = (qm[..., None] if np.ndim(qm) else qm) - np.log(ex.norm + EPS)
        out += dm * dm
    return out


def _pairwise_sq(X: np.ndarray, chunk: int = 1 << 22) -> np.ndarray:
    """``|x_i - x_j|^2`` for all pairs of rows, by differences in chunks (symmetric)."""
    n, d = X.shape
    out = np.empty((n, n))
    step = max(1, chunk // max(1, n * d))
    for i0 in range(0, n, step):
        diff = X[i0:i0 + step, None, :] - X[None, :, :]
        out[i0:i0 + step] = np.einsum("ijk,ijk->ij", diff, diff)
    return 0.5 * (out + out.T)


@functools.cache
def symmetric_orbits(site_order: int, deformation_order: int) -> tuple[np.ndarray, np.ndarray]:
    """The index symmetry of a concatenated flat [site, deformation] vector.

    rho_n (rank n) is symmetric in all its indices (a Hermite moment); mu_n (rank n + 1) in
    all but the first (the displacement component). Components whose indices are permutations
    of each other within those symmetric slots form an orbit; for a vector a with that symmetry
    and any b, ``a . b = sum_J a[rep_J] (sum_{f in J} b_f)``.

    Returns
    -------
    rep : ndarray of int, shape (m,)
        One component of every orbit (the first), in order.
    member : ndarray of int, shape (D,)
        The orbit of every component (``0 .. m-1``).
    """
    blocks = [(n, 0) for n in range(site_order + 1)] + [(n + 1, 1) for n in range(1, deformation_order + 1)]
    rep, member, start = [], [], 0
    for rank, free in blocks:
        seen = {}
        for flat, idx in enumerate(itertools.product(range(3), repeat=rank)):
            key = idx[:free] + tuple(sorted(idx[free:]))
            if key not in seen:
                seen[key] = len(rep)
                rep.append(start + flat)
            member.append(seen[key])
        start += 3**rank
    out = np.array(rep, dtype=np.intp), np.array(member, dtype=np.intp)
    for a in out:
        a.setflags(write=False)
    return out


def deformation_eps() -> float:
    """The norm below which a deformation descriptor counts as "no deformation"."""
    return EPS


def _ncc(ex: DeformationKeys, q: DeformationKeys, cross: np.ndarray) -> np.ndarray:
    """eq. (14) with the limits of docs/METHOD.md §6.1; ``cross`` = <unit_q, unit_i>, shape (..., N)."""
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
    """``log w = -a_rho d_rho^2 - a_u d_k^2``, clamped to a finite floor.

    Parameters
    ----------
    drho2, du2 : ndarray of shape (..., N)
        Squared distances (``du2``: the kernel's deformation term d_k^2).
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
