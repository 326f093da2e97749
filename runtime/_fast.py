"""The per-frame hot path of :class:`BoundEnricher`: one contact point, flat vectors.

:mod:`ddenrich.descriptors` is the reference for every quantity here; its functions are
general (batches of contact points, a neighbour search per call, validation, warnings)
and cost milliseconds per call. A frame needs them for a single point whose window is
known from bind time, so this module evaluates the same formulas for that case directly:

- :func:`deformation_vector` -- METHOD.md 4 (MLS fit with weights omega V / h^3 in window
  units, proper polar rotation, rigid motion removed about p, moments
  ``mu_n = sum w (ubar / h) (x) H_n(r)``), returning the world-frame flat vector and R;
- :func:`frame` -- METHOD.md 5 / ``stamping_frame`` (site rule, deformation structure
  tensor with its odd-signature sign, reference rule);
- :func:`rotation_matrix` -- the change of basis of a flat descriptor vector (eq. 18)
  as one block-diagonal matrix of Kronecker powers of ``T = B^T``.

``tests/runtime/test_fast.py`` proves each equal to the ddenrich.descriptors function to
~1e-12 on random states; the enricher falls back to those functions whenever this path
meets a case it does not treat (a degenerate or inverted window), so warnings and edge
rules stay the reference's.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["deformation_vector", "frame", "rotation_matrix", "rotate_flat", "kron_powers", "TriangleGeometry", "odd_masks", "project_on_triangles", "FRAME_RULES"]

FRAME_RULES = ("site", "deformation", "reference")
_GAUSS = (2.0 * math.pi) ** -1.5
_INV_SQRT2 = 1.0 / math.sqrt(2.0)
_I3 = np.eye(3)
_I3.setflags(write=False)
_I9 = np.eye(3).ravel()
_I9.setflags(write=False)
#: Eigenvalues of the window covariance below this fraction of the largest are missing
#: directions (ddenrich.descriptors' MLS_RCOND); such windows go to the reference path.
MLS_RCOND = 1e-9
#: ||mu||^2 at or below this counts as the rest state in the frame rule.
REST_NORM_SQUARED = 1e-24


def _hermite_flat(r: np.ndarray, order: int) -> list[np.ndarray]:
    """H_1..H_order at window coordinates r (M, 3), each flattened to (M, 3**n)."""
    M = r.shape[0]
    out = [r]
    if order >= 2:
        H2 = (r[:, :, None] * r[:, None, :]).reshape(M, 9)
        H2 -= _I9
        H2 *= _INV_SQRT2
        out.append(H2)
    if order >= 3:
        from ddenrich.descriptors import hermite_tensors

        full = hermite_tensors(r, order)
        out.extend(full[n].reshape(M, 3**n) for n in range(3, order + 1))
    return out


def deformation_vector(X: np.ndarray, V: np.ndarray, U: np.ndarray, p: np.ndarray, h: float,
                       order: int, cutoff: float):
    """World-frame deformation descriptor vector at one point from its window.

    Parameters
    ----------
    X : ndarray of shape (M, 3)
        Window points (rest); points beyond ``cutoff h`` of p are ignored.
    V : ndarray of shape (M,)
    U : ndarray of shape (M, 3)
        Coarse displacement at X.
    p : ndarray of shape (3,)
    h, order, cutoff
        As in ``ddenrich.descriptors.deformation_descriptor``.

    Returns
    -------
    vector : ndarray of shape (D_u,) or None
        ``mu_1..mu_N`` flattened (world frame); None when the window is empty,
        degenerate (fewer than 3 sampled directions) or inverted (det F <= 0): the caller
        then uses the reference function.
    R : ndarray of shape (3, 3) or None
        The proper rotation of F = R S.
    """
    inv_h = 1.0 / h
    r = X - p
    r *= inv_h
    r2 = np.einsum("ij,ij->i", r, r)
    inside = r2 <= cutoff * cutoff
    if np.count_nonzero(inside) < 4:
        return None, None
    # omega(r) V / h^3, zero beyond the cutoff (the same sums as leaving those points out)
    w = np.exp(r2 * -0.5)
    w *= V
    w *= inside
    w *= _GAUSS * inv_h**3
    u_ref = U[0] * inv_h
    # Weighted first and second moments of [1, r, u - u_ref] in one product (large
    # translations do not cancel).
    A = np.empty((r.shape[0], 7))
    A[:, 0] = 1.0
    A[:, 1:4] = r
    np.multiply(U, inv_h, out=A[:, 4:7])
    A[:, 4:7] -= u_ref
    sums = (A[:, :4] * w[:, None]).T @ A  # (4, 7)
    total = sums[0, 0]
    if not total > 0.0:
        return None, None
    sums /= total
    mean_r = sums[0, 1:4]
    mean_u = sums[0, 4:7]
    cov_rr = sums[1:4, 1:4] - np.outer(mean_r, mean_r)
    cov_ur = sums[1:4, 4:7].T - np.outer(mean_u, mean_r)
    cov_rr = 0.5 * (cov_rr + cov_rr.T)
    ev, evec = np.linalg.eigh(cov_rr)
    if not (ev[2] > 0.0 and ev[0] > MLS_RCOND * ev[2]):
        return None, None
    G = cov_ur @ ((evec / ev) @ evec.T)
    t = mean_u - G @ mean_r + u_ref
    F = G + _I3
    if not np.linalg.det(F) > 0.0:
        return None, None  # inverted: the reference reports it (and warns)
    Us, _, Wt = np.linalg.svd(F)  # det F > 0, so det(Us Wt) = +1: R = Us Wt is proper
    R = _I3.copy() if (F == _I3).all() else Us @ Wt
    # ubar = R^T (r + u - t) - r  (rows: ubar^T = (r + u - t) R - r); A[:, 4:7] = u - u_ref
    moved = A[:, 4:7]
    moved += r
    moved += u_ref - t
    ubar = moved @ R
    ubar -= r
    ubar *= w[:, None]
    ubar_t = ubar.T
    parts = [ubar_t @ H for H in _hermite_flat(r, order)]
    return np.concatenate([P.ravel() for P in parts]), R


def kron_powers(T: np.ndarray, top: int) -> list[np.ndarray]:
    """``[1 (1x1), T, T (x) T, ...]`` up to rank ``top``: the matrices that rotate every
    index of a flat (C-order) rank-k tensor by T (Kronecker powers, eq. 18)."""
    out = [np.ones((1, 1)), T]
    for k in range(2, top + 1):
        prev = out[-1]
        n = prev.shape[0]
        out.append((prev[:, None, :, None] * T[None, :, None, :]).reshape(3 * n, 3 * n))
    return out[: top + 1]


def rotate_flat(vector: np.ndarray, ranks, powers: list) -> np.ndarray:
    """A flat descriptor vector with every index of every moment rotated: ``powers[k] @ block``."""
    parts, start = [], 0
    for k in ranks:
        size = 3**k
        block = vector[start:start + size]
        parts.append(block if k == 0 else powers[k] @ block)
        start += size
    return np.concatenate(parts)


def rotation_matrix(T: np.ndarray, ranks, powers: list | None = None) -> np.ndarray:
    """Block-diagonal ``K`` with ``K @ vector`` = every index of every moment rotated by T.

    Parameters
    ----------
    T : ndarray of shape (3, 3)
        ``T = B^T`` writes world components in the frame B (eq. 18).
    ranks : sequence of int
        Tensor rank of each moment in the flat vector, in order.
    powers : list of ndarray, optional
        ``kron_powers(T, max(ranks))``, when already computed.

    Returns
    -------
    ndarray of shape (D, D), D = sum 3**rank
    """
    ranks = list(ranks)
    if powers is None:
        powers = kron_powers(T, max(ranks) if ranks else 0)
    D = sum(3**k for k in ranks)
    K = np.zeros((D, D))
    start = 0
    for k in ranks:
        size = 3**k
        K[start:start + size, start:start + size] = powers[k]
        start += size
    return K


def odd_masks(ranks) -> np.ndarray:
    """1.0 where a flat index tuple has an odd number of tangential (0 or 1) indices."""
    out = []
    for rank in ranks:
        counts = np.zeros((3,) * rank, dtype=int)
        for axis in range(rank):
            shape = [1] * rank
            shape[axis] = 3
            counts = counts + (np.arange(3) < 2).astype(int).reshape(shape)
        out.append((counts.ravel() % 2 == 1).astype(float))
    return np.concatenate(out) if out else np.zeros(0)


_PERMS: dict = {}


def _slot_first(rank: int, slot: int) -> tuple:
    key = (rank, slot)
    if key not in _PERMS:
        _PERMS[key] = (slot,) + tuple(i for i in range(rank) if i != slot)
    return _PERMS[key]


def _reference_tangent(n: np.ndarray) -> np.ndarray:
    axis = np.array([0.0, 1.0, 0.0]) if abs(n[0]) > math.sqrt(0.5) else np.array([1.0, 0.0, 0.0])
    t = axis - (axis @ n) * n
    return t / math.sqrt(t @ t)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for two 3-vectors (numpy.cross costs ~10 numpy calls)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _frame_from_axis(b_x: np.ndarray, n: np.ndarray) -> np.ndarray:
    b_x = b_x - (b_x @ n) * n
    b_x = b_x / math.sqrt(b_x @ b_x)
    B = np.empty((3, 3))
    B[:, 0] = b_x
    B[:, 1] = _cross(n, b_x)
    B[:, 2] = n
    return B


def frame(normal: np.ndarray, site_world: np.ndarray, mu_world: np.ndarray, mu_ranks, odd: np.ndarray,
          threshold: float):
    """The stamping frame of one contact (``ddenrich.descriptors.stamping_frame``).

    Parameters
    ----------
    normal : ndarray of shape (3,)
        Unit outward normal.
    site_world : ndarray of shape (D_rho,)
        World-frame site vector (rho_0 first, then rho_1, ...).
    mu_world : ndarray of shape (D_u,)
        World-frame deformation vector.
    mu_ranks : sequence of int
        Ranks of the deformation moments (n + 1 for n = 1..N).
    odd : ndarray of shape (D_u,)
        ``odd_masks(mu_ranks)``.
    threshold : float

    Returns
    -------
    B : ndarray of shape (3, 3)
    rule : str
    """
    n = normal
    # Rule 1: the tangential first site moment.
    if site_world.shape[0] >= 4:
        rho0 = site_world[0]
        rho1 = site_world[1:4]
        tangential = rho1 - (rho1 @ n) * n
        length = math.sqrt(tangential @ tangential)
        if rho0 > 0 and length > threshold * rho0:
            return _frame_from_axis(tangential / length, n), "site"
    reference = _reference_tangent(n)
    sq = float(mu_world @ mu_world)
    if sq > REST_NORM_SQUARED and len(mu_ranks):
        a1 = reference
        a2 = _cross(n, a1)
        S = np.zeros((3, 3))
        start = 0
        for rank in mu_ranks:
            size = 3**rank
            m = mu_world[start:start + size].reshape((3,) * rank)
            for slot in range(rank):
                unf = m.transpose(_slot_first(rank, slot)).reshape(3, -1)
                S += unf @ unf.T
            start += size
        basis = np.stack([a1, a2], axis=1)  # (3, 2)
        St = basis.T @ S @ basis
        ev, evec = np.linalg.eigh(St)
        lam2, lam1 = ev[0], ev[1]
        total = lam1 + lam2
        if total > 0 and (lam1 - lam2) > threshold * total:
            e = basis @ evec[:, 1]
            e = e / math.sqrt(e @ e)
            Bc = _frame_from_axis(e, n)
            local = rotate_flat(mu_world, mu_ranks, kron_powers(Bc.T, max(mu_ranks)))
            signature = float(local @ odd)
            if abs(signature) <= threshold * math.sqrt(sq):
                flip = (e @ a1) < 0
            else:
                flip = signature < 0
            if flip:
                e = -e
            return _frame_from_axis(e, n), "deformation"
    return _frame_from_axis(reference, n), "reference"


def project_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray, tol: float = 1e-12):
    """Orthogonal projection of p onto the planes of triangles, when it falls inside one.

    Parameters
    ----------
    p : ndarray of shape (3,)
    a, b, c : ndarrays of shape (T, 3)
    tol : float
        Barycentric tolerance of "inside" (points on shared edges belong to both).

    Returns
    -------
    k : int or None
        The triangle (among those containing the projection) nearest to p; None when the
        projection lies outside every triangle (use ``closest_on_triangles`` then).
    bary : ndarray of shape (3,) or None
    d2 : float
        Squared distance of p to that triangle.
    """
    e1 = b - a
    e2 = c - a
    ap = p - a
    d00 = np.einsum("ij,ij->i", e1, e1)
    d01 = np.einsum("ij,ij->i", e1, e2)
    d11 = np.einsum("ij,ij->i", e2, e2)
    d20 = np.einsum("ij,ij->i", ap, e1)
    d21 = np.einsum("ij,ij->i", ap, e2)
    den = d00 * d11 - d01 * d01
    good = den > 1e-30 * d00 * d11
    den = np.where(good, den, 1.0)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    u = 1.0 - v - w
    inside = good & (u >= -tol) & (v >= -tol) & (w >= -tol)
    if not inside.any():
        return None, None, np.inf
    nrm = np.cross(e1, e2)
    h2 = np.einsum("ij,ij->i", ap, nrm) ** 2 / np.einsum("ij,ij->i", nrm, nrm)
    h2 = np.where(inside, h2, np.inf)
    k = int(np.argmin(h2))
    bary = np.clip(np.array([u[k], v[k], w[k]]), 0.0, None)
    return k, bary / bary.sum(), float(h2[k])


class TriangleGeometry:
    """Per-triangle constants for projecting points (bind time), so that a frame's
    projection onto a few triangles is one batched 3 x 3 product.

    With ``e1 = b - a``, ``e2 = c - a`` and ``n`` the unit normal, the rows
    ``m_v = (d11 e1 - d01 e2) / den``, ``m_w = (d00 e2 - d01 e1) / den`` and ``n`` give
    ``(v, w, height) = M (p - a)`` for the barycentric coordinates ``(1 - v - w, v, w)`` of
    the projection of p onto the triangle's plane (d_ij the Gram entries of e1, e2).

    Parameters
    ----------
    points : ndarray of shape (S, 3)
    triangles : ndarray of int, shape (T, 3)
    """

    def __init__(self, points: np.ndarray, triangles: np.ndarray):
        a = points[triangles[:, 0]]
        e1 = points[triangles[:, 1]] - a
        e2 = points[triangles[:, 2]] - a
        d00 = np.einsum("ij,ij->i", e1, e1)
        d01 = np.einsum("ij,ij->i", e1, e2)
        d11 = np.einsum("ij,ij->i", e2, e2)
        den = d00 * d11 - d01 * d01
        self.good = den > 1e-30 * d00 * d11
        inv = np.where(self.good, 1.0 / np.where(self.good, den, 1.0), 0.0)
        nrm = np.cross(e1, e2)
        length = np.linalg.norm(nrm, axis=1)
        nrm /= np.where(length > 0, length, 1.0)[:, None]
        M = np.empty((triangles.shape[0], 3, 3))
        M[:, 0] = (d11[:, None] * e1 - d01[:, None] * e2) * inv[:, None]
        M[:, 1] = (d00[:, None] * e2 - d01[:, None] * e1) * inv[:, None]
        M[:, 2] = nrm
        self.a = a
        self.M = M

    def project(self, p: np.ndarray, tris: np.ndarray, tol: float = 1e-12):
        """The triangle of ``tris`` whose plane projection of p falls inside it, nearest to p.

        Returns
        -------
        k : int or None
            Position in ``tris`` (None: the projection is outside all of them).
        bary : ndarray of shape (3,) or None
        height2 : float
            Squared distance of p to that triangle's plane.
        """
        ap = p - self.a[tris]
        vwh = np.einsum("tkj,tj->tk", self.M[tris], ap)
        v, w, hgt = vwh[:, 0], vwh[:, 1], vwh[:, 2]
        u = 1.0 - v - w
        inside = (u >= -tol) & (v >= -tol) & (w >= -tol) & self.good[tris]
        if not inside.any():
            return None, None, np.inf
        h2 = np.where(inside, hgt * hgt, np.inf)
        k = int(np.argmin(h2))
        bary = np.array([max(u[k], 0.0), max(v[k], 0.0), max(w[k], 0.0)])
        return k, bary / bary.sum(), float(h2[k])
