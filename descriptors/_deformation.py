"""The deformation descriptor: Hermite moments of the displacement with the rigid motion
at the contact point removed (METHOD.md 4, paper eqs. 10-11)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from . import _base
from ._kernel import (
    axis_hermite,
    distinct_from_sums,
    gaussian_window,
    pair_rows,
    segment_products,
    window_coordinates,
    xy_rows,
)
from ._neighbours import segment_starts, window_pairs
from ._site import split_distinct, warn_if_under_resolved
from ._validation import (
    DegenerateWindowWarning,
    InvertedDeformationWarning,
    as_order,
    as_points,
    as_positive_scalar,
    as_window_scale,
    as_vectors,
    as_weights,
)

__all__ = ["DeformationDescriptor", "deformation_descriptor"]

_FIRST, _EXTRA = 1, 1  # mu_1..mu_N, mu_n has rank n + 1
#: Eigenvalues of the window's position covariance below this fraction of the largest
#: count as missing directions of the moving-least-squares fit.
MLS_RCOND = 1e-9


@dataclass(frozen=True, eq=False)
class DeformationDescriptor:
    """Hermite moments mu_1..mu_N of the displacement without its rigid part at p.

    Attributes
    ----------
    moments : tuple of ndarray
        ``mu_n`` of shape ``batch + (3,) * (n + 1)`` for n = 1..N, the first index being
        the displacement component; components in ``frame``.
    frame : ndarray of shape (3, 3) or batch + (3, 3)
        Columns = the orthonormal basis the moments are written in (identity = world).
    h : float
        Window scale (a length).
    F : ndarray of shape batch + (3, 3), or None
        Moving-least-squares deformation gradient at p, F = I + G (world components,
        whatever ``frame``). None when rebuilt from a vector.
    R : ndarray of shape batch + (3, 3), or None
        Proper rotation of the polar decomposition F = R S (det R = +1), world components.
    t : ndarray of shape batch + (3,), or None
        Moving-least-squares translation at p (length unit), world components.
    det_F : float or ndarray of shape batch, or None
    inverted : bool or ndarray of bool of shape batch
        det F <= 0.
    degenerate : bool or ndarray of bool of shape batch
        The fit was under-determined (fewer than 4 window points, or collinear / coplanar
        ones, or none); see ``deformation_descriptor``.

    Notes
    -----
    ``vector`` concatenates the full components of mu_1..mu_N (C order), length
    D_u = sum_{n=1..N} 3**(n+1); ``norm`` is ||mu|| = sqrt(sum_n mu_n . mu_n) of eq. (14).
    """

    moments: tuple
    frame: np.ndarray | None = None
    h: float = 1.0
    F: np.ndarray | None = None
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    det_F: object = None
    inverted: object = False
    degenerate: object = False

    def __post_init__(self):
        moments = tuple(np.asarray(m, dtype=np.float64) for m in self.moments)
        ranks = _base.moment_ranks(len(moments), _FIRST, _EXTRA)
        batch = _base.batch_shape_of(moments, ranks) if moments else ()
        object.__setattr__(self, "moments", moments)
        object.__setattr__(self, "frame", _base.checked_frame(self.frame, batch))
        object.__setattr__(self, "h", as_positive_scalar("h", self.h))

    @property
    def order(self) -> int:
        """Highest moment order N (the moments are mu_1..mu_N)."""
        return len(self.moments)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Leading shape: () for one descriptor, (K,) for K contact points."""
        if not self.moments:
            return ()
        return self.moments[0].shape[:-2]

    @property
    def _ranks(self) -> list[int]:
        return _base.moment_ranks(self.order, _FIRST, _EXTRA)

    @property
    def vector(self) -> np.ndarray:
        """Flat components, shape batch + (D_u,), D_u = sum_{n=1..N} 3**(n+1)."""
        return _base.flatten(self.moments, self._ranks, self.batch_shape)

    @property
    def norm(self):
        """||mu|| = sqrt(sum_n mu_n . mu_n), float or ndarray of shape batch."""
        value = np.sqrt(np.sum(np.square(self.vector), axis=-1))
        return float(value) if value.ndim == 0 else value

    def in_frame(self, B) -> "DeformationDescriptor":
        """The same descriptor written in basis ``B`` ((3, 3) or batch + (3, 3), columns).

        Every index of mu_n rotates, the displacement index included. F, R, t stay world
        components.
        """
        moments, B = _base.change_frame(self.moments, self._ranks, self.batch_shape, self.frame, B)
        return DeformationDescriptor(
            moments, B, self.h, self.F, self.R, self.t, self.det_F, self.inverted, self.degenerate
        )

    @classmethod
    def from_vector(cls, vector, order, h, frame=None) -> "DeformationDescriptor":
        """Rebuild a descriptor from its flat ``vector`` (batch + (D_u,)) written in ``frame``.

        F, R, t and det_F are unknown (None); inverted and degenerate are False.
        """
        order = as_order("order", order, minimum=1)
        moments, _ = _base.unflatten("vector", vector, _base.moment_ranks(order, _FIRST, _EXTRA))
        return cls(moments, frame, h)

    def __len__(self) -> int:
        _base.require_batch(self.batch_shape, type(self).__name__)
        return self.batch_shape[0]

    def __getitem__(self, key) -> "DeformationDescriptor":
        _base.require_batch(self.batch_shape, type(self).__name__)

        def pick(value, tail):
            if value is None:
                return None
            value = np.asarray(value)
            return value if value.ndim == tail else value[key]

        moments = tuple(m[key] for m in self.moments)
        inverted = pick(self.inverted, 0)
        degenerate = pick(self.degenerate, 0)
        det_F = pick(self.det_F, 0)
        return DeformationDescriptor(
            moments,
            pick(self.frame, 2),
            self.h,
            pick(self.F, 2),
            pick(self.R, 2),
            pick(self.t, 1),
            det_F if det_F is None or np.ndim(det_F) else float(det_F),
            inverted if np.ndim(inverted) else bool(inverted),
            degenerate if np.ndim(degenerate) else bool(degenerate),
        )

    def __repr__(self) -> str:
        return (
            f"DeformationDescriptor(order={self.order}, batch_shape={self.batch_shape}, "
            f"h={self.h:g})"
        )


def deformation_descriptor(points, volumes, displacement, p, h, order=2, *, cutoff=5.0):
    """Deformation descriptor at contact point(s) p (METHOD.md 4, eqs. 10-11).

    1. Moving least squares with weights omega_m V_m, r_m = (X_m - p) / h::

           min_{t, G} sum_m omega(r_m) V_m |u_m - t - G (X_m - p)|^2,    F = I + G.

    2. Polar decomposition F = R S by SVD, F = U diag(s) W^T, R = U D W^T with
       D = diag(1, 1, det(U W^T)), so that det R = +1 even when det F <= 0 (then
       ``inverted`` is True and an ``InvertedDeformationWarning`` is issued).
    3. Rigid motion at p removed (eq. 10 about p)::

           ubar_m = R^T (X_m + u_m - p - t) - (X_m - p)

    4. Moments, n = 1..N (eq. 11 with the quadrature normalisation of METHOD.md 3)::

           mu_n = sum_m (V_m / h^3) omega(r_m) (ubar_m / h) (x) H_n(r_m)

       mu_n has rank n + 1; its first index is the displacement component. mu_0 = 0 is
       dropped. The moments are dimensionless (displacements in units of h).

    Parameters
    ----------
    points : array_like of shape (M, 3)
        Rest positions X_m (length unit).
    volumes : array_like of shape (M,)
        Quadrature volumes V_m >= 0.
    displacement : array_like of shape (M, 3)
        Coarse displacement u_m at X_m (length unit).
    p : array_like of shape (3,) or (K, 3)
        Contact point(s), rest configuration.
    h : float
        Window scale > 0.
    order : int, default 2
        Highest moment order N_u >= 1.
    cutoff : float, default 5.0
        Points with |r| > cutoff are skipped (``numpy.inf``: none).

    Returns
    -------
    DeformationDescriptor
        World-frame moments, mu_n of shape (3,)*(n+1) or (K,) + (3,)*(n+1); F, R (3, 3),
        t (3,), det_F, inverted, degenerate (with a leading K axis for p (K, 3)).

    Warns
    -----
    DegenerateWindowWarning
        Fewer than 4 window points, or collinear / coplanar ones (position covariance of
        the window with an eigenvalue below ``MLS_RCOND`` times the largest): G is the
        minimum-norm least-squares solution (zero along the missing directions). An
        empty window gives F = I, R = I, t = 0, mu = 0.
    InvertedDeformationWarning
        det F <= 0 somewhere.
    UnderResolvedWindowWarning
        h below the local point spacing.
    """
    points = as_points("points", points)
    count = points.shape[0]
    volumes = as_weights("volumes", volumes, count)
    displacement = as_vectors("displacement", displacement, count)
    single = np.asarray(p).shape == (3,)
    queries = as_points("p", p, allow_single=True).reshape(-1, 3)
    h = as_window_scale(h)
    order = as_order("order", order, minimum=1)
    cutoff = as_positive_scalar("cutoff", cutoff, allow_inf=True)

    K = queries.shape[0]
    n_rows = len(pair_rows(order)[0])
    sums = np.zeros((K, n_rows, 3, order + 1))
    fit = {
        "G": np.zeros((K, 3, 3)),
        "t": np.zeros((K, 3)),
        "rank": np.zeros(K, dtype=int),
        "volume": np.zeros(K),
        "spacing": np.zeros(K),
    }
    points_t, queries_t = np.ascontiguousarray(points.T), np.ascontiguousarray(queries.T)
    displacement_t = np.ascontiguousarray(displacement.T) / h
    for pair_query, pair_point in window_pairs(points, queries, cutoff * h):
        r = window_coordinates(points_t, queries_t, pair_point, pair_query, h)
        point_volume = volumes.take(pair_point)
        weight = gaussian_window(r)
        weight *= point_volume * h**-3
        u = displacement_t.take(pair_point, axis=1)
        starts = segment_starts(pair_query)
        ids = pair_query[starts]
        G, t_h, rank, volume, spacing = fit_affine(r, u, weight, point_volume, starts)
        fit["G"][ids], fit["t"][ids], fit["rank"][ids] = G, t_h * h, rank
        fit["volume"][ids], fit["spacing"][ids] = volume, spacing
        R = proper_polar_rotation(np.eye(3) + G)
        run = np.repeat(np.arange(ids.size), np.diff(np.append(starts, weight.size)))
        ubar = rigid_free_displacement(r, u, R, t_h, run)
        he = axis_hermite(r, order, clip=cutoff > 40)
        rows = xy_rows(he, weight, order)
        columns = (ubar[:, None, :] * he[2][None, :, :]).reshape(3 * (order + 1), -1)
        sums[ids] = segment_products(rows, columns, starts).reshape(ids.size, n_rows, 3, order + 1)
    # sums[k, (a, b), i, c] -> distinct[k, i, component]
    distinct = distinct_from_sums(np.moveaxis(sums, 2, 1), order, 1)

    F = np.eye(3) + fit["G"]
    R = proper_polar_rotation(F)
    det_F = np.linalg.det(F)
    inverted = det_F <= 0
    degenerate = fit["rank"] < 3
    warn_if_under_resolved(h, fit["volume"], fit["spacing"])
    _warn_fit_problems(degenerate, inverted, det_F, fit["rank"])

    moments = split_distinct(distinct, order, first=1, lead=(3,))
    t = fit["t"]
    if single:
        moments = tuple(m[0] for m in moments)
        return DeformationDescriptor(
            moments, _base.IDENTITY, h, F[0], R[0], t[0], float(det_F[0]),
            bool(inverted[0]), bool(degenerate[0]),
        )
    return DeformationDescriptor(moments, _base.IDENTITY, h, F, R, t, det_F, inverted, degenerate)


def fit_affine(r, u, weight, volumes, starts):
    """Weighted least-squares affine fit u ~ t + G r per window (all in units of h).

    Parameters
    ----------
    r : ndarray of shape (3, P)
        Window coordinates of the pairs, grouped by query (runs start at ``starts``).
    u : ndarray of shape (3, P)
        Displacements / h.
    weight : ndarray of shape (P,)
        omega(r) V / h^3.
    volumes : ndarray of shape (P,)
    starts : ndarray of shape (Q,)

    Returns
    -------
    G : ndarray of shape (Q, 3, 3)
        Displacement gradient (minimum-norm solution when under-determined).
    t : ndarray of shape (Q, 3)
        Translation at p, in units of h.
    rank : ndarray of shape (Q,)
        Number of sampled directions (3 = well-posed).
    volume, spacing : ndarray of shape (Q,)
        sum omega V / h^3 and sum omega V^2 / h^3 (for the resolution check).

    Notes
    -----
    With weighted means rbar, ubar and covariances C_rr, C_ur of the window, the
    minimiser is G = C_ur C_rr^+ and t = ubar - G rbar; C_rr^+ keeps eigenvalues above
    ``MLS_RCOND`` times the largest.
    """
    P = r.shape[1]
    run = np.repeat(np.arange(starts.size), np.diff(np.append(starts, P)))
    u_ref = u[:, starts]  # subtracted first so that large translations do not cancel
    u = u - u_ref.take(run, axis=1)
    left = np.empty((5, P))
    left[0] = weight
    left[1:4] = weight * r
    left[4] = weight * volumes
    right = np.empty((7, P))
    right[0] = 1.0
    right[1:4] = r
    right[4:7] = u
    sums = segment_products(left, right, starts)  # (Q, 5, 7)

    total = sums[:, 0, 0]
    safe = np.where(total > 0, total, 1.0)
    mean_r = sums[:, 0, 1:4] / safe[:, None]
    mean_u = sums[:, 0, 4:7] / safe[:, None]
    second_rr = sums[:, 1:4, 1:4] / safe[:, None, None]
    second_ru = sums[:, 1:4, 4:7] / safe[:, None, None]  # [j, i] = mean r_j u_i
    cov_rr = second_rr - mean_r[:, :, None] * mean_r[:, None, :]
    cov_ur = np.swapaxes(second_ru, 1, 2) - mean_u[:, :, None] * mean_r[:, None, :]
    cov_rr = 0.5 * (cov_rr + np.swapaxes(cov_rr, 1, 2))

    eigval, eigvec = np.linalg.eigh(cov_rr)
    largest = eigval[:, -1:]
    kept = (eigval > MLS_RCOND * largest) & (largest > 0)
    inverse_eig = np.divide(1.0, eigval, out=np.zeros_like(eigval), where=kept)
    pinv = (eigvec * inverse_eig[:, None, :]) @ np.swapaxes(eigvec, 1, 2)
    G = cov_ur @ pinv
    G[total <= 0] = 0.0
    t = mean_u - np.einsum("kij,kj->ki", G, mean_r) + u_ref.T
    t[total <= 0] = 0.0
    return G, t, kept.sum(axis=1), total, sums[:, 4, 0]


def proper_polar_rotation(F):
    """Rotation R of the polar decomposition F = R S with det R = +1 (batch of (3, 3)).

    F = U diag(s) W^T (SVD); R = U diag(1, 1, d) W^T with d = det(U W^T) = +-1, i.e.
    the proper rotation closest to F in the Frobenius norm. R = I exactly when F = I.
    """
    F = np.asarray(F, dtype=np.float64)
    U, _, Wt = np.linalg.svd(F)
    d = np.sign(np.linalg.det(U @ Wt))
    d[d == 0] = 1.0
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    R = U @ Wt
    exact = np.all(F == np.eye(3), axis=(-2, -1))
    R[exact] = np.eye(3)
    return R


def rigid_free_displacement(r, u, R, t, run):
    """ubar = R^T (r + u - t) - r per pair, in window units (eq. 10 about p).

    Parameters
    ----------
    r, u : ndarray of shape (3, P)
    R : ndarray of shape (Q, 3, 3)
    t : ndarray of shape (Q, 3)
    run : ndarray of shape (P,)
        The query (0..Q-1) of each pair.

    Returns
    -------
    ndarray of shape (3, P)
    """
    moved = r + u
    moved -= t.T.take(run, axis=1)
    Rt = np.swapaxes(R, 1, 2).reshape(-1, 9).T  # rows (i, j) of R^T, (9, Q)
    ubar = -r
    for i in range(3):
        for j in range(3):
            ubar[i] += Rt[3 * i + j].take(run) * moved[j]
    return ubar


def _warn_fit_problems(degenerate, inverted, det_F, rank):
    if np.any(degenerate):
        where = np.flatnonzero(degenerate)
        warnings.warn(
            f"the moving-least-squares window is degenerate at {where.size} contact point(s) "
            f"(first p[{where[0]}]: {int(rank[where[0]])} of 3 directions sampled; fewer than "
            "4 points, or collinear / coplanar points, or none): the gradient is the "
            "minimum-norm solution (F = I, mu = 0 for an empty window).",
            DegenerateWindowWarning,
            stacklevel=3,
        )
    if np.any(inverted):
        where = np.flatnonzero(inverted)
        warnings.warn(
            f"inverted deformation (det F <= 0) at {where.size} contact point(s) "
            f"(first p[{where[0]}]: det F = {det_F[where[0]]:.3g}); R is still a proper rotation.",
            InvertedDeformationWarning,
            stacklevel=3,
        )
