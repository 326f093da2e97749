"""The deformation descriptor: Hermite moments of the displacement with the rigid motion
at the contact point removed (docs/METHOD.md §4, paper eqs. 10-11)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from . import _base
from ._kernel import window_coordinates
from ._mls import WindowSet, single_window
from ._neighbours import segment_starts, window_pairs
from ._site import warn_if_under_resolved
from ._validation import (
    DegenerateWindowWarning,
    InvertedDeformationWarning,
    as_integer,
    as_points,
    as_positive_float,
    as_vectors,
    as_weights,
    as_window_scale,
)

__all__ = ["DeformationDescriptor", "deformation_descriptor", "DeformationWindow", "prepare_window",
           "deformation_length"]

_FIRST, _EXTRA = 1, 1  # mu_1..mu_N, mu_n has rank n + 1


def deformation_length(order: int) -> int:
    """``D_u = sum_{n=1..order} 3**(n+1)``: the length of a flat deformation descriptor vector
    (0, 9, 36, 117, ...)."""
    return _base.vector_length(as_integer(order, "order"), _FIRST, _EXTRA)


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
        object.__setattr__(self, "h", as_positive_float(self.h, "h"))

    @classmethod
    def _trusted(cls, moments, frame, h, F, R, t, det_F, inverted, degenerate) -> "DeformationDescriptor":
        """Construct without the checks of __post_init__ (float64 moments of the right
        shapes, a checked frame and h: what the descriptor functions produce)."""
        self = object.__new__(cls)
        for name, value in (("moments", moments), ("frame", frame), ("h", h), ("F", F), ("R", R), ("t", t),
                            ("det_F", det_F), ("inverted", inverted), ("degenerate", degenerate)):
            object.__setattr__(self, name, value)
        return self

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
        order = as_integer(order, "order", minimum=1)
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
    """Deformation descriptor at contact point(s) p (docs/METHOD.md §4, eqs. 10-11).

    1. Moving least squares with weights omega_m V_m, r_m = (X_m - p) / h::

           min_{t, G} sum_m omega(r_m) V_m |u_m - t - G (X_m - p)|^2,    F = I + G.

    2. Polar decomposition F = R S by SVD, F = U diag(s) W^T, R = U D W^T with
       D = diag(1, 1, det(U W^T)), so that det R = +1 even when det F <= 0 (then
       ``inverted`` is True and an ``InvertedDeformationWarning`` is issued).
    3. Rigid motion at p removed (eq. 10 about p)::

           ubar_m = R^T (X_m + u_m - p - t) - (X_m - p)

    4. Moments, n = 1..N (eq. 11 with the quadrature normalisation of docs/METHOD.md §3.1)::

           mu_n = sum_m (V_m / h^3) omega(r_m) (ubar_m / h) (x) H_n(r_m)

       mu_n has rank n + 1; its first index is the displacement component. mu_0 = 0 is
       dropped. The moments are dimensionless (displacements in units of h).

    The arithmetic is :class:`ddenrich.descriptors._mls.WindowSet`, the same that
    :func:`prepare_window` uses for one contact point and many displacements.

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
    points = as_points(points, "points")
    count = points.shape[0]
    volumes = as_weights(volumes, "volumes", count)
    displacement = as_vectors(displacement, "displacement", count)
    single = np.asarray(p).shape == (3,)
    queries = as_points(p, "p", allow_single=True).reshape(-1, 3)
    h = as_window_scale(h)
    order = as_integer(order, "order", minimum=1)
    cutoff = as_positive_float(cutoff, "cutoff", allow_inf=True)

    K = queries.shape[0]
    out = _Results(K, order)
    points_t, queries_t = np.ascontiguousarray(points.T), np.ascontiguousarray(queries.T)
    displacement_t = np.ascontiguousarray(displacement.T) / h
    # batches of whole windows, ~16k pairs (fewer for high orders: the weighted Hermite rows are
    # sum (n + 1)(n + 2) / 2 per pair)
    max_pairs = min(1 << 14, max(256, (1 << 21) // sum((n + 1) * (n + 2) // 2 for n in range(1, order + 1))))
    for pair_query, pair_point in window_pairs(points, queries, cutoff * h, max_pairs=max_pairs):
        r = window_coordinates(points_t, queries_t, pair_point, pair_query, h)
        starts = segment_starts(pair_query)
        windows = WindowSet(r, volumes.take(pair_point), h, starts, order, clip=cutoff > 40)
        out.store(pair_query[starts], windows, windows.evaluate(displacement_t.take(pair_point, axis=1)), h)
    return out.descriptor(h, order, single)


class _Results:
    """Per contact point outputs of :class:`WindowSet` evaluations, and the descriptor."""

    def __init__(self, K: int, order: int):
        self.vectors = np.zeros((K, _base.vector_length(order, _FIRST, _EXTRA)))
        self.G = np.zeros((K, 3, 3))
        self.R = np.broadcast_to(np.eye(3), (K, 3, 3)).copy()
        self.t = np.zeros((K, 3))
        self.det = np.ones(K)
        self.rank = np.zeros(K, dtype=int)
        self.volume = np.zeros(K)
        self.spacing = np.zeros(K)

    def store(self, ids, windows: WindowSet, evaluated, h: float) -> None:
        vectors, G, R, t, det = evaluated
        self.vectors[ids], self.G[ids], self.R[ids], self.t[ids], self.det[ids] = vectors, G, R, t * h, det
        self.rank[ids], self.volume[ids], self.spacing[ids] = windows.rank, windows.total, windows.spacing

    def descriptor(self, h: float, order: int, single: bool) -> "DeformationDescriptor":
        warn_if_under_resolved(h, self.volume, self.spacing, stacklevel=4)
        return _descriptor(self.vectors, self.G, self.R, self.t, self.det, self.rank, h, order, single)


def _descriptor(vectors, G, R, t, det_F, rank, h, order, single, stacklevel=5):
    """The DeformationDescriptor of evaluated windows (K of them), with the fit warnings."""
    ranks = _base.moment_ranks(order, _FIRST, _EXTRA)
    moments, start = [], 0
    if single:
        det, deg = float(det_F[0]), int(rank[0]) < 3
        if det <= 0 or deg:
            _warn_fit_problems(np.array([deg]), np.array([det <= 0]), det_F, rank, stacklevel=stacklevel)
        v = vectors[0]
        for r in ranks:
            moments.append(v[start:start + 3**r].reshape((3,) * r))
            start += 3**r
        return DeformationDescriptor._trusted(tuple(moments), _base.IDENTITY, h, G[0] + _base.IDENTITY, R[0],
                                              t[0], det, det <= 0, deg)
    inverted = det_F <= 0
    degenerate = rank < 3
    if inverted.any() or degenerate.any():
        _warn_fit_problems(degenerate, inverted, det_F, rank, stacklevel=stacklevel)
    for r in ranks:
        moments.append(vectors[:, start:start + 3**r].reshape((vectors.shape[0],) + (3,) * r))
        start += 3**r
    return DeformationDescriptor._trusted(tuple(moments), _base.IDENTITY, h, G + _base.IDENTITY, R, t, det_F,
                                          inverted, degenerate)


class DeformationWindow:
    """The deformation descriptor's window at one contact point, prepared once.

    Built by :func:`prepare_window`. Everything that depends on the rest configuration only
    (which points are within ``cutoff h`` of p, their weights omega V / h^3, the
    moving-least-squares design and its pseudo-inverse, the Hermite factors of the moments)
    is computed at preparation; :meth:`descriptor` then costs two small matrix products, a
    3 x 3 SVD and a gather per displacement (tens of microseconds for a few hundred window
    points). The arithmetic is the one :func:`deformation_descriptor` uses, so the results
    are the same (tests: 1e-13).

    Attributes
    ----------
    p : ndarray of shape (3,)
    h : float
    order : int
    cutoff : float
    index : ndarray of int, shape (m,)
        The window points: indices into the ``points`` given to :func:`prepare_window`
        (``|points[index] - p| <= cutoff h``), increasing.
    n_points : int
        M, the number of ``points`` (the displacement's length).
    rank : int
        Directions the window samples (3 unless degenerate).
    degenerate : bool
        rank < 3 (fewer than 4 points, collinear or coplanar points, or none).
    """

    def __init__(self, p, h, order, cutoff, index, n_points, windows: WindowSet | None):
        self.p, self.h, self.order, self.cutoff = p, h, order, cutoff
        self.index, self.n_points, self._windows = index, n_points, windows
        self.rank = int(windows.rank[0]) if windows is not None else 0
        self.degenerate = self.rank < 3

    @property
    def size(self) -> int:
        """m, the number of window points."""
        return int(self.index.size)

    def __repr__(self) -> str:
        return (f"DeformationWindow(p={np.array2string(self.p, precision=4)}, h={self.h:g}, "
                f"order={self.order}, {self.size} window points of {self.n_points}, rank {self.rank})")

    def descriptor(self, displacement) -> DeformationDescriptor:
        """The deformation descriptor at p for a displacement of the prepared points.

        Parameters
        ----------
        displacement : array_like of shape (M, 3)
            Displacement at the ``points`` given to :func:`prepare_window` (only the window
            points' rows are read; they must be finite).

        Returns
        -------
        DeformationDescriptor
            As ``deformation_descriptor(points, volumes, displacement, p, h, order,
            cutoff=cutoff)`` (world frame, F, R, t, det_F, inverted, degenerate); warns
            ``DegenerateWindowWarning`` / ``InvertedDeformationWarning`` alike.
        """
        u = displacement if type(displacement) is np.ndarray else np.asarray(displacement)
        if u.shape != (self.n_points, 3):
            raise ValueError(f"displacement must have shape ({self.n_points}, 3) to match the prepared "
                             f"points; got shape {u.shape}")
        if u.dtype.kind not in "fiu":
            raise TypeError(f"displacement must be a real numeric array; got dtype {u.dtype}")
        if self._windows is None:  # an empty window: the rest state (degenerate)
            return _descriptor(np.zeros((1, _base.vector_length(self.order, _FIRST, _EXTRA))),
                               np.zeros((1, 3, 3)), np.eye(3)[None], np.zeros((1, 3)), np.ones(1),
                               np.zeros(1, dtype=int), self.h, self.order, True, stacklevel=4)
        if self._windows.all_points:
            window_u = np.empty((3, self.n_points))
            np.multiply(u.T, 1.0 / self.h, out=window_u)  # window units, C order
        else:
            window_u = np.empty((3, self.index.size))
            np.multiply(u[self.index].T, 1.0 / self.h, out=window_u)
        if not np.isfinite(window_u).all():
            bad = ~np.isfinite(window_u)
            if not self._windows.all_points or bad[:, self.index].any():
                raise ValueError("displacement must be finite (at the window points)")
            window_u[bad] = 0.0  # rows outside the window (zero weight): not read
        vectors, G, R, t, det = self._windows.evaluate(window_u)
        t *= self.h
        return _descriptor(vectors, G, R, t, det, self._windows.rank, self.h, self.order, True, stacklevel=4)

    def evaluate(self, displacement: np.ndarray):
        """The descriptor of :meth:`descriptor` as plain arrays, without checks or warnings.

        For a caller that has validated the displacement (float64 of shape (M, 3), finite at
        the window points) and needs only the flat vector: the runtime's per-frame call.

        Returns
        -------
        vector : ndarray of shape (D_u,)
            World-frame flat mu_1..mu_N.
        R : ndarray of shape (3, 3)
        det_F : float
        degenerate : bool
            As in :meth:`descriptor`; where it is True, or ``det_F <= 0``, :meth:`descriptor`
            also warns (``DegenerateWindowWarning``, ``InvertedDeformationWarning``).
        t : ndarray of shape (3,)
            The MLS translation at p (length, world components).
        """
        if self._windows is None:
            return np.zeros(_base.vector_length(self.order, _FIRST,
                                                _EXTRA)), np.eye(3), 1.0, True, np.zeros(3)
        u = displacement if self._windows.all_points else displacement[self.index]
        window_u = np.empty((3, u.shape[0]))
        np.multiply(u.T, 1.0 / self.h, out=window_u)  # window units, C order
        vectors, _, R, t, det = self._windows.evaluate(window_u)
        return vectors[0], R[0], float(det[0]), self.degenerate, t[0] * self.h


def prepare_window(points, volumes, p, h, order=2, *, cutoff=5.0, check=True) -> DeformationWindow:
    """Prepare the deformation descriptor's window at one contact point (docs/METHOD.md §4.3).

    For a contact point whose descriptor is needed for many displacements (a simulator's
    frames with the contact at rest position p), or just once in a hot loop: the window's
    points, weights, fit design and Hermite factors are computed here, once;
    ``window.descriptor(displacement)`` is then ``deformation_descriptor(points, volumes,
    displacement, p, h, order, cutoff=cutoff)`` in microseconds.

    Parameters
    ----------
    points : array_like of shape (M, 3)
        Rest positions (any superset of the window: e.g. a precomputed neighbour list).
    volumes : array_like of shape (M,)
    p : array_like of shape (3,)
        The contact point (rest configuration).
    h, order, cutoff
        As in :func:`deformation_descriptor`.
    check : bool, default True
        Validate the arguments and check the resolution. False: the caller guarantees finite
        float64 arrays of shapes (M, 3), (M,) >= 0 and (3,), a float h > 0, an int order >= 1
        and a float cutoff > 0, and no UnderResolvedWindowWarning is issued (the runtime:
        its bound arrays are checked once at bind time, where the site descriptors warn about
        the resolution).

    Returns
    -------
    DeformationWindow

    Warns
    -----
    UnderResolvedWindowWarning
        h below the local point spacing (here, once, with ``check``; ``descriptor`` warns
        about degenerate windows and inverted states like ``deformation_descriptor``).
    """
    if check:
        points = as_points(points, "points")
        volumes = as_weights(volumes, "volumes", points.shape[0])
        p = as_points(p, "p", allow_single=True)
        if p.shape != (3,):
            raise ValueError(f"p must have shape (3,) (one contact point; use deformation_descriptor for "
                             f"batches); got shape {p.shape}")
        h = as_window_scale(h)
        order = as_integer(order, "order", minimum=1)
        cutoff = as_positive_float(cutoff, "cutoff", allow_inf=True)
    count = points.shape[0]
    windows, index = single_window(points, volumes, p, h, order, cutoff)
    if check and windows is not None:  # h below the window's point spacing (a property of the rest geometry)
        total, spacing = float(windows.total[0]), float(windows.spacing[0])
        if total > 0 and h**3 < spacing / total:
            warn_if_under_resolved(h, windows.total, windows.spacing)
    return DeformationWindow(p.copy(), h, order, cutoff, index, count, windows)


def _warn_fit_problems(degenerate, inverted, det_F, rank, stacklevel=3):
    if np.any(degenerate):
        where = np.flatnonzero(degenerate)
        warnings.warn(
            f"the moving-least-squares window is degenerate at {where.size} contact point(s) "
            f"(first p[{where[0]}]: {int(rank[where[0]])} of 3 directions sampled; fewer than "
            "4 points, or collinear / coplanar points, or none): the gradient is the "
            "minimum-norm solution (F = I, mu = 0 for an empty window).",
            DegenerateWindowWarning,
            stacklevel=stacklevel,
        )
    if np.any(inverted):
        where = np.flatnonzero(inverted)
        warnings.warn(
            f"inverted deformation (det F <= 0) at {where.size} contact point(s) "
            f"(first p[{where[0]}]: det F = {det_F[where[0]]:.3g}); R is still a proper rotation.",
            InvertedDeformationWarning,
            stacklevel=stacklevel,
        )
