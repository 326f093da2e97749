"""The deformation descriptor's arithmetic over prepared windows (docs/METHOD.md §4).

This is the one implementation of the moving-least-squares fit, the proper polar rotation,
the removal of the rigid motion and the Hermite moments mu_1..mu_N. It works on *windows in
segment layout*: (contact point, window point) pairs grouped by contact point, as
:func:`ddenrich.descriptors._neighbours.window_pairs` yields them. Everything that depends on
the rest configuration only (window coordinates, weights omega V / h^3, the fit's design and
its pseudo-inverse, the weighted Hermite tensors w H_1..w H_N and their sums) is computed once
by :class:`WindowSet`; :meth:`WindowSet.evaluate` then costs one small matrix product per
window, the 3 x 3 polar rotation (closed forms for a single window, :mod:`._mat3`; a batched
SVD otherwise) and a gather.

``deformation_descriptor`` builds one WindowSet per batch of pairs (many contact points,
one displacement); ``prepare_window`` builds one for a single contact point
(:func:`single_window`) and evaluates it for every displacement it is given (the runtime's
per-frame path).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from . import _ties
from ._hermite import exponent_triples, full_to_distinct
from ._kernel import GAUSS_NORM, axis_hermite, gaussian_window, segment_products
from ._mat3 import polar_rotation, well_conditioned_inverse

__all__ = ["WindowSet", "single_window", "proper_polar_rotation", "hermite_factors", "weighted_hermite",
           "weighted_rows", "MLS_RCOND"]

#: Eigenvalues of the window's position covariance below this fraction of the largest
#: count as missing directions of the moving-least-squares fit.
MLS_RCOND = 1e-9
_I3 = np.eye(3)
_I3.setflags(write=False)


@functools.cache
def hermite_factors(order: int):
    """Index tables of the moments' Hermite rows: one row per *distinct* component of H_n.

    H_n is symmetric: its component j_1..j_n depends only on the exponent triple (a, b, c) =
    the numbers of 0s, 1s and 2s among the indices, ``H_n[j] = He_a(r_1) He_b(r_2) He_c(r_3)
    / sqrt(n!)`` (eq. 3). The rows are the triples of n = 1..N in ``exponent_triples`` order
    (D_H = sum (n + 1)(n + 2) / 2 rows: 3 + 6 for N = 2).

    Returns
    -------
    ab : ndarray of int, shape (D_H,)
        ``a (N + 1) + b``: the row of He_a(r_1) He_b(r_2) among the (N + 1)^2 products.
    c : ndarray of int, shape (D_H,)
    scale : ndarray of shape (D_u,)
        1/sqrt(n!) for every component of the flat deformation vector.
    gather : ndarray of int, shape (D_u,)
        Index into the flattened (3, D_H) sums ``M[i, row] = sum w ubar_i He_a He_b He_c``
        that gives the flat deformation vector mu_1..mu_N (mu_n[i, j] at ``i 3^n + J``, C
        order; every full component from its triple's row) once multiplied by ``scale``.
    """
    ab, c, scale, gather = [], [], [], []
    total = sum((n + 1) * (n + 2) // 2 for n in range(1, order + 1))
    offset = 0
    for n in range(1, order + 1):
        factor = 1.0 / math.sqrt(math.factorial(n))
        for a, b, cc in exponent_triples(n):
            ab.append(a * (order + 1) + b)
            c.append(cc)
        distinct = full_to_distinct(n)  # full C-order index -> its triple's position
        for i in range(3):
            gather.extend(int(i * total + offset + k) for k in distinct)
            scale.extend([factor] * 3**n)
        offset += (n + 1) * (n + 2) // 2
    out = (np.array(ab, dtype=np.intp), np.array(c, dtype=np.intp), np.array(scale),
           np.array(gather, dtype=np.intp))
    for x in out:
        x.setflags(write=False)
    return out


def weighted_hermite(r, weight, order, clip):
    """``w He_a(r_1) He_b(r_2) He_c(r_3)`` for every distinct component of H_1..H_N (rows, in
    the order of :func:`hermite_factors`), shape (D_H, P).

    Order <= 2 (the default deformation order) directly: r_j for H_1; r_i r_j, and r_i^2 - 1 on
    the diagonal, for H_2. Higher orders from the 1-D He_k tables (:func:`axis_hermite`).
    """
    return weighted_rows(r, weight, order, clip)[1:]


def weighted_rows(r, weight, order, clip):
    """``[w, w H_J(r) for every distinct component J of H_1..H_N]``, shape (1 + D_H, P).

    The rows of both window sums: rows 0..3 are ``[w, w r_1, w r_2, w r_3]`` (the fit's design,
    H_1 = r), rows 1.. the weighted Hermite rows of the moments (:func:`weighted_hermite`).
    """
    P = r.shape[1]
    if order <= 2 and not clip:
        rows = np.empty((4 if order == 1 else 10, P))
        rows[0] = weight
        np.multiply(r, weight, out=rows[1:4])  # He_1(r_j) = r_j
        if order == 2:  # triples (2,0,0) (1,1,0) (1,0,1) (0,2,0) (0,1,1) (0,0,2): w r_i r_j, i <= j
            np.multiply(rows[1], r, out=rows[4:7])
            np.multiply(rows[2], r[1:], out=rows[7:9])
            np.multiply(rows[3], r[2], out=rows[9])
            rows[_SQUARES] -= weight  # w He_2(x) = w x^2 - w
        return rows
    he = axis_hermite(r, order, clip=clip)
    ab, c, _, _ = hermite_factors(order)
    xy = (he[0] * weight)[:, None, :] * he[1][None, :, :]  # w He_a(r_1) He_b(r_2) for every (a, b)
    rows = np.empty((1 + ab.size, P))
    rows[0] = weight
    np.take(xy.reshape(-1, P), ab, axis=0, out=rows[1:])
    rows[1:] *= he[2][c]
    return rows


_SQUARES = np.array([4, 7, 9])  # the rows of w He_2(r_j) among [w, w H_1, w H_2]


def proper_polar_rotation(F, *, return_det=False):
    """Rotation R of the polar decomposition F = R S with det R = +1 (batch of (3, 3)).

    F = U diag(s) W^T (SVD); R = U diag(1, 1, d) W^T with d = det(U W^T) = +-1, i.e.
    the proper rotation closest to F in the Frobenius norm (d = sign det F when det F != 0).
    R = I exactly when F = I. With ``return_det`` also det F, 0.0 where it is within
    ``SINGULAR_RTOL (|F|_F^2 / 3)^(3/2)`` of 0 (:func:`ddenrich.descriptors._ties.singular_det`).

    Where d = -1 the reflected direction is W's last column, unless the smallest singular
    values tie (:func:`_reflected_direction`: e.g. F = diag(1, 1, -1), whose three equal
    singular values leave the SVD's basis, hence R, to rounding).
    """
    F = np.asarray(F, dtype=np.float64)
    U, s, Wt = np.linalg.svd(F)
    R = U @ Wt
    det = np.linalg.det(F)
    for i in np.flatnonzero(np.linalg.det(R) < 0):  # det U W^T = sign det F: where det F < 0
        w = _reflected_direction(R[i], s[i], Wt[i])
        R[i] -= 2.0 * np.outer(R[i] @ w, w)  # Q (I - 2 w w^T), Q = U W^T
    det = _ties.singular_det(det, np.einsum("...ij,...ij->...", F, F))
    exact = (F == _I3).all(axis=(-2, -1))
    if exact.any():
        R[exact] = _I3
    return (R, det) if return_det else R


def _reflected_direction(Q, s, Wt):
    """The unit w with ``R = Q (I - 2 w w^T)`` the proper rotation nearest F = Q W diag(s) W^T
    (Q = U W^T, det Q = -1): the right singular vector of the smallest singular value.

    Tie rule (docs/METHOD.md §5.7): singular values within ``SINGULAR_RTOL s_max`` of the
    smallest are tied (:func:`ddenrich.descriptors._ties.singular_tie`); every unit w in
    their singular space then gives an R as near to F, and the one nearest the identity
    (largest trace R = tr Q - 2 w^T Q w) wins: w the eigenvector of the smallest eigenvalue
    of Q's symmetric part on that space; where those eigenvalues tie too (within
    SINGULAR_RTOL), the projection onto their eigenspace of the world axis with the largest
    projection, the lowest axis within TIE_RTOL (:func:`ddenrich.descriptors._ties.first_largest`).
    F = diag(1, 1, -1) gives R = I (w = e_z), F = -I gives diag(1, -1, -1) (w = e_x).
    """
    V = Wt[_ties.singular_tie(s)].T  # (3, m): the tied right singular vectors
    if V.shape[1] > 1:
        lam, Z = np.linalg.eigh(V.T @ (0.5 * (Q + Q.T)) @ V)
        V = V @ Z[:, lam - lam[0] <= _ties.SINGULAR_RTOL]
    if V.shape[1] == 1:
        return V[:, 0]
    axis = _ties.first_largest(np.einsum("km,km->k", V, V))  # |P e_k|^2, P = V V^T
    w = V @ V[axis]
    return w * (1.0 / math.sqrt(float(w @ w)))


class WindowSet:
    """Q windows (contact points) prepared from the rest configuration.

    Parameters
    ----------
    r : ndarray of shape (3, P)
        Window coordinates ``(x - p) / h`` of the pairs (C order: each coordinate
        contiguous), grouped by window (runs start at ``starts``); every pair has
        ``|r| <= cutoff``.
    volumes : ndarray of shape (P,)
        Quadrature volumes of the pairs' points.
    h : float
    starts : ndarray of int, shape (Q,)
        Run starts (``starts[0] == 0``, increasing).
    order : int
        Highest moment order N >= 1.
    clip : bool
        Clip the coordinates to |r_j| <= 40 for the Hermite factors (cutoff > 40; the
        window is 0 there in float64, so no power can overflow).
    r2 : ndarray of shape (P,), optional
        ``|r|^2`` when the caller has it (the window weights then cost one exp).
    mask : ndarray of bool, shape (P,), optional
        Pairs outside the window: their weight is set to 0 (they then add exact zeros to
        every sum; one window of a neighbour list without gathering it).

    Attributes
    ----------
    total : ndarray of shape (Q,)
        ``sum omega V / h^3``.
    spacing : ndarray of shape (Q,)
        ``sum omega V^2 / h^3`` (the resolution check).
    rank : ndarray of int, shape (Q,)
        Directions the window samples (3: a well-posed fit).

    Notes
    -----
    The rows ``L = [w, w H_J(r)]`` (:func:`weighted_rows`; rows 0..3 are ``[w, w r]``) give
    both sums of a displacement in one product per window: ``S = u L^T``, whose first four
    columns are the fit's ``[sum w u_i, sum w u_i r_j]`` and the rest ``B = sum w u H_J``.
    With ``A = sum w r H_J`` and ``s = sum w H_J`` (rest configuration, computed here) the
    moments of the rigid-motion-free displacement ``ubar = R^T (r + u - t) - r`` are

        mu = sum w ubar (x) H = R^T (A + B - t s^T) - A,

    so no per-pair work is left after the product. A single window (Q = 1) does its 3 x 3
    algebra (the design's inverse, the polar rotation) in closed form
    (:mod:`ddenrich.descriptors._mat3`) where that is certain to be accurate, and by LAPACK
    (``eigh``, ``svd``) otherwise and for batches.
    """

    def __init__(self, r: np.ndarray, volumes: np.ndarray, h: float, starts: np.ndarray, order: int,
                 clip: bool, r2: np.ndarray | None = None, mask: np.ndarray | None = None):
        P = r.shape[1]
        Q = starts.size
        self.r, self.starts, self.order, self.P, self.Q = r, starts, order, P, Q
        self.all_points = False
        self.run = None if Q == 1 else np.repeat(np.arange(Q), np.diff(np.append(starts, P)))
        if r2 is None:
            weight = gaussian_window(r)
            weight *= volumes
            weight *= h**-3
        else:  # |r|^2 known: omega(r) V / h^3 = (2 pi)^(-3/2) exp(-|r|^2 / 2) V / h^3
            weight = np.exp(r2 * -0.5)
            weight *= volumes
            weight *= GAUSS_NORM * h**-3
        if mask is not None:
            weight *= mask
        rows = weighted_rows(r, weight, order, clip)  # (1 + D_H, P): [w, w r, w H_2.., ...]
        self.rows = rows
        full = segment_products(r, rows, starts)  # (Q, 3, 1 + D_H): [sum w r_i, sum w r_i H_J]
        self._weight, self._volumes = weight, volumes
        if Q == 1:
            total = weight.sum(keepdims=True)
            self._spacing = None  # on first use (the resolution check)
            hermite_sums = rows[1:].sum(axis=1)[None]  # (1, D_H)
        else:
            total = np.add.reduceat(weight, starts)
            self._spacing = np.add.reduceat(weight * volumes, starts)
            hermite_sums = np.add.reduceat(rows[1:], starts, axis=1).T  # (Q, D_H)
        self._from_sums(full, hermite_sums, total)

    @classmethod
    def from_sums(cls, full: np.ndarray, hermite_sums: np.ndarray, total: float, order: int) -> "WindowSet":
        """One window (Q = 1) from its rest sums, computed elsewhere (the runtime's compiled
        loop): ``full`` (3, 1 + D_H) = ``[sum w r_i, sum w r_i H_J]``, ``hermite_sums`` (D_H,)
        = ``sum w H_J``, ``total`` = ``sum w`` (w = omega V / h^3). Its displacement sums go to
        :meth:`evaluate_sums`; it has no ``rows`` (:meth:`evaluate` needs them) and no
        ``spacing``."""
        self = cls.__new__(cls)
        self.r, self.starts, self.order, self.P, self.Q = None, _ONE_WINDOW, order, 0, 1
        self.all_points, self.run, self.rows = False, None, None
        self._weight = self._volumes = None
        self._spacing = None
        self._from_sums(np.asarray(full)[None], np.asarray(hermite_sums)[None], np.array([float(total)]))
        return self

    def _from_sums(self, full: np.ndarray, hermite_sums: np.ndarray, total: np.ndarray) -> None:
        """The fit's design and the rest moments from the rest sums (Q, 3, 1 + D_H), (Q, D_H), (Q,)."""
        Q, order = self.Q, self.order
        self.hermite_sums = hermite_sums
        self.any_empty = (not float(total[0]) > 0) if Q == 1 else bool((total <= 0).any())
        self.total = total
        self.rest_moments = full[:, :, 1:]  # A = sum w r (x) H_J, (Q, 3, D_H)
        _, _, self.scale, self.gather = hermite_factors(order)
        self.empty = total <= 0
        self.safe = (np.where(self.empty, 1.0, total) if self.any_empty else total)[:, None, None]
        self._single = None
        if Q == 1 and not self.any_empty:
            design = (full[0, :, :4] * (1.0 / float(total[0]))).tolist()  # [mean r_i, mean r_i r_j]
            mean_r = [design[0][0], design[1][0], design[2][0]]
            cov = [0.0] * 9
            for i in range(3):
                for j in range(3):
                    cov[3 * i + j] = 0.5 * ((design[i][1 + j] - mean_r[i] * mean_r[j])
                                            + (design[j][1 + i] - mean_r[j] * mean_r[i]))
            inverse = well_conditioned_inverse(cov)
            if inverse is not None:  # rank 3, cond < 1e3: C_rr^-1 in closed form
                self._single = (mean_r, inverse)
                self.rank = _FULL_RANK
                self.mean_r = self.pinv = None
                self._design = full[:, :, :4]
                return
        self._fit_by_eigh(full[:, :, :4] / self.safe)

    @property
    def spacing(self) -> np.ndarray:
        """``sum omega V^2 / h^3`` per window, shape (Q,) (the resolution check)."""
        if self._spacing is None:
            self._spacing = (self._weight @ self._volumes)[None]
        return self._spacing

    def _fit_by_eigh(self, design):
        """``C_rr^+`` and the rank from the eigendecomposition (batches, degenerate windows)."""
        mean_r = design[:, :, 0]
        cov_rr = design[:, :, 1:] - mean_r[:, :, None] * mean_r[:, None, :]
        cov_rr += np.swapaxes(cov_rr, 1, 2)
        cov_rr *= 0.5
        eigval, eigvec = np.linalg.eigh(cov_rr)
        kept = eigval > MLS_RCOND * eigval[:, -1:]
        kept &= eigval[:, -1:] > 0
        if kept.all():  # every window samples all three directions: C_rr^-1
            inverse = 1.0 / eigval
            self.rank = np.full(self.Q, 3)
        else:
            inverse = np.divide(1.0, eigval, out=np.zeros_like(eigval), where=kept)
            self.rank = kept.sum(axis=1)
        self.pinv = (eigvec * inverse[:, None, :]) @ np.swapaxes(eigvec, 1, 2)  # C_rr^+
        self.mean_r = mean_r[:, :, None]

    def evaluate(self, u: np.ndarray):
        """The descriptors of one displacement.

        Parameters
        ----------
        u : ndarray of shape (3, P)
            The pairs' displacements in window units (u / h).

        Returns
        -------
        vectors : ndarray of shape (Q, D_u)
            Flat world-frame mu_1..mu_N (C order, first index the displacement component).
        G : ndarray of shape (Q, 3, 3)
            Displacement gradient (F = I + G; minimum-norm where the window is degenerate).
        R : ndarray of shape (Q, 3, 3)
            Proper rotation of F = R S.
        t : ndarray of shape (Q, 3)
            Translation at p in window units.
        det_F : ndarray of shape (Q,)

        Notes
        -----
        1. Weighted means and covariances of r and u: ``G = C_ur C_rr^+``,
           ``t = mean(u) - G mean(r)`` (the first pair's displacement is subtracted first, so
           a large translation does not cancel).
        2. ``R`` of the polar decomposition of ``F = I + G``.
        3. ``ubar = R^T (r + u - t) - r`` (eq. 10 about p, window units).
        4. ``mu_n = sum w ubar (x) H_n(r)``, i.e. ``R^T (A + B - t s^T) - A`` (class notes).
        """
        starts = self.starts
        if self.run is None:
            u_ref = u[:, :1]
            u_shift = u - u_ref
        else:
            u_ref = u[:, starts]
            u_shift = u - u_ref.take(self.run, axis=1)
        sums = segment_products(u_shift, self.rows, starts)  # (Q, 3, 1 + D_H): [sum w u_i, sum w u_i H_J]
        return self.evaluate_sums(sums, u_ref.T)

    def evaluate_sums(self, sums: np.ndarray, u_ref: np.ndarray):
        """:meth:`evaluate` from the displacement sums (Q, 3, 1 + D_H) = ``[sum w (u_i - u_ref_i),
        sum w (u_i - u_ref_i) H_J]`` (window units) and the reference displacement u_ref (Q, 3)
        they were taken about (any value: it only keeps a large translation from cancelling).
        ``sums`` is overwritten."""
        fit = self._single_fit(sums) if self._single is not None else None
        if fit is None:
            if self.pinv is None:  # a single window whose F is nearly singular: LAPACK, as for batches
                self._fit_by_eigh(self._design / self.safe)
            first = sums[:, :, :4] / self.safe  # [mean u_i, mean u_i r_j]
            mean_u = first[:, :, :1]
            G = (first[:, :, 1:] - mean_u * np.swapaxes(self.mean_r, 1, 2)) @ self.pinv  # C_ur C_rr^+
            t_shift = (mean_u - G @ self.mean_r)[:, :, 0]
            if self.any_empty:
                G[self.empty] = 0.0
                t_shift[self.empty] = 0.0
            R, det = proper_polar_rotation(G + _I3, return_det=True)
        else:
            G, R, t_shift, det = fit
        moved = sums[:, :, 1:]  # B = sum w u (x) H_J
        moved += self.rest_moments
        moved -= t_shift[:, :, None] * self.hermite_sums[:, None, :]
        moments = np.matmul(np.swapaxes(R, 1, 2), moved)
        moments -= self.rest_moments
        vectors = moments.reshape(self.Q, -1)[:, self.gather]
        vectors *= self.scale
        return vectors, G, R, t_shift + u_ref, det

    def _single_fit(self, sums):
        """G, R, t, det F of one window from its sums with the closed-form 3 x 3 algebra, or
        None where F is nearly singular or inverted (the rounding of det F then decides
        "inverted": the caller uses the batch arithmetic, LAPACK's, for it)."""
        mean_r, inv = self._single
        m = (sums[0, :, :4] * (1.0 / float(self.total[0]))).tolist()  # [mean u_i, mean u_i r_j]
        g = [0.0] * 9
        t = [0.0] * 3
        for i in range(3):
            mu = m[i][0]
            c0 = m[i][1] - mu * mean_r[0]
            c1 = m[i][2] - mu * mean_r[1]
            c2 = m[i][3] - mu * mean_r[2]
            g0 = c0 * inv[0] + c1 * inv[3] + c2 * inv[6]
            g1 = c0 * inv[1] + c1 * inv[4] + c2 * inv[7]
            g2 = c0 * inv[2] + c1 * inv[5] + c2 * inv[8]
            g[3 * i], g[3 * i + 1], g[3 * i + 2] = g0, g1, g2
            t[i] = mu - (g0 * mean_r[0] + g1 * mean_r[1] + g2 * mean_r[2])
        rotation, det = polar_rotation([g[0] + 1.0, g[1], g[2], g[3], g[4] + 1.0, g[5], g[6], g[7],
                                        g[8] + 1.0])
        if rotation is None:
            return None
        return np.array(g).reshape(1, 3, 3), np.array(rotation).reshape(1, 3,
                                                                        3), np.array([t]), np.array([det])


_FULL_RANK = np.full(1, 3)
_FULL_RANK.setflags(write=False)
_ONE_WINDOW = np.zeros(1, dtype=np.intp)
_ONE_WINDOW.setflags(write=False)


def single_window(points, volumes, p, h, order, cutoff):
    """The WindowSet of one contact point p over candidate points (no checks).

    The window is the points with ``|x - p| <= cutoff h``. When most candidates are inside
    (a neighbour list) they are all kept with the weights of the others zeroed (exactly the
    same sums, without gathering every array); otherwise the window points are gathered.

    Parameters
    ----------
    points : ndarray of shape (M, 3)
    volumes : ndarray of shape (M,)
    p : ndarray of shape (3,)
    h, cutoff : float
    order : int

    Returns
    -------
    windows : WindowSet or None
        None for an empty window. ``windows.all_points``: the M candidates are its pairs (the
        displacement of all of them is evaluated), else those of ``index``.
    index : ndarray of int
        The window points among the candidates, increasing.
    """
    count = points.shape[0]
    d = points - p
    d2 = np.einsum("ij,ij->i", d, d)
    d2 *= 1.0 / (h * h)
    mask = None
    if cutoff < math.inf:  # |x - p| <= cutoff h, as deformation_descriptor's neighbour search
        inside = d2 <= cutoff * cutoff
        index = inside.nonzero()[0]
        if 2 * index.size >= count:
            mask = inside
        else:
            d, d2 = d[index], d2[index]
    else:
        index = np.arange(count)
    if not index.size:
        return None, index
    rows = count if mask is not None else index.size
    r = np.empty((3, rows))
    np.multiply(d.T, 1.0 / h, out=r)  # C order: each coordinate contiguous
    # clip r for the Hermite factors where a point may lie beyond |r| = 40 (zero weight
    # there, but He_N(r) must not overflow)
    clip = cutoff > 40 or (mask is not None and float(d2.max()) > 1600.0)
    windows = WindowSet(r, volumes if mask is not None else volumes[index], h, _ONE_WINDOW, order, clip=clip,
                        r2=d2, mask=mask)
    windows.all_points = mask is not None
    return windows, index
