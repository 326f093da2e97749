"""The site descriptor: Hermite moments of the material density (docs/METHOD.md §3, eqs. 7-8)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from . import _base
from ._hermite import expand_symmetric, exponent_triples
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
from ._validation import (
    UnderResolvedWindowWarning,
    as_choice,
    as_integer,
    as_points,
    as_positive_float,
    as_weights,
    as_window_scale,
)

__all__ = ["SiteDescriptor", "site_descriptor", "site_length"]

NORMALIZATIONS = ("quadrature", "paper")
_FIRST, _EXTRA = 0, 0  # site moments rho_0..rho_N have rank n


def site_length(order: int) -> int:
    """``D_rho = sum_{n=0..order} 3**n``: the length of a flat site descriptor vector (1, 4, 13, 40, ...)."""
    return _base.vector_length(as_integer(order, "order"), _FIRST, _EXTRA)


@dataclass(frozen=True, eq=False)
class SiteDescriptor:
    """Hermite moments rho_0..rho_N of the material density around contact points.

    Attributes
    ----------
    moments : tuple of ndarray
        ``rho_n`` of shape ``batch + (3,) * n`` for n = 0..N, components in ``frame``.
    frame : ndarray of shape (3, 3) or batch + (3, 3)
        Columns = the orthonormal basis the moments are written in (identity = world).
    h : float
        Window scale (a length) the moments were taken with.
    normalization : {"quadrature", "paper"}
        How the moments were normalised (see ``site_descriptor``).

    Notes
    -----
    ``vector`` concatenates the full components of rho_0..rho_N (C order), so the
    Euclidean distance of two vectors is d_rho of eq. (9). A batch descriptor
    (``batch`` non-empty) supports ``len`` and indexing on its first batch axis.
    """

    moments: tuple
    frame: np.ndarray | None = None
    h: float = 1.0
    normalization: str = "quadrature"

    def __post_init__(self):
        moments = tuple(np.asarray(m, dtype=np.float64) for m in self.moments)
        if not moments:
            raise ValueError("moments must hold at least rho_0")
        ranks = _base.moment_ranks(len(moments) - 1, _FIRST, _EXTRA)
        batch = _base.batch_shape_of(moments, ranks)
        object.__setattr__(self, "moments", moments)
        object.__setattr__(self, "frame", _base.checked_frame(self.frame, batch))
        object.__setattr__(self, "h", as_positive_float(self.h, "h"))
        as_choice(self.normalization, "normalization", NORMALIZATIONS)

    @property
    def order(self) -> int:
        """Highest moment order N."""
        return len(self.moments) - 1

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Leading shape: () for one descriptor, (K,) for K contact points."""
        return self.moments[0].shape

    @property
    def vector(self) -> np.ndarray:
        """Flat components, shape batch + (D_rho,), D_rho = sum_{n=0..N} 3**n."""
        return _base.flatten(self.moments, self._ranks, self.batch_shape)

    @property
    def _ranks(self) -> list[int]:
        return _base.moment_ranks(self.order, _FIRST, _EXTRA)

    def in_frame(self, B) -> "SiteDescriptor":
        """The same descriptor written in basis ``B`` ((3, 3) or batch + (3, 3), columns)."""
        moments, B = _base.change_frame(self.moments, self._ranks, self.batch_shape, self.frame, B)
        return SiteDescriptor(moments, B, self.h, self.normalization)

    @classmethod
    def from_vector(cls, vector, order, h, frame=None, normalization="quadrature") -> "SiteDescriptor":
        """Rebuild a descriptor from its flat ``vector`` (batch + (D_rho,)) written in ``frame``."""
        order = as_integer(order, "order")
        moments, _ = _base.unflatten("vector", vector, _base.moment_ranks(order, _FIRST, _EXTRA))
        return cls(moments, frame, h, normalization)

    def __len__(self) -> int:
        _base.require_batch(self.batch_shape, type(self).__name__)
        return self.batch_shape[0]

    def __getitem__(self, key) -> "SiteDescriptor":
        _base.require_batch(self.batch_shape, type(self).__name__)
        moments = tuple(m[key] for m in self.moments)
        frame = _base.index_batch(self.frame, key, self.batch_shape, 2)
        return SiteDescriptor(moments, frame, self.h, self.normalization)

    def __repr__(self) -> str:
        return (
            f"SiteDescriptor(order={self.order}, batch_shape={self.batch_shape}, h={self.h:g}, "
            f"normalization={self.normalization!r})"
        )


def site_descriptor(
    points,
    volumes,
    p,
    h,
    order=3,
    density=None,
    *,
    normalization="quadrature",
    cutoff=5.0,
):
    """Site descriptor: Hermite moments rho_0..rho_N of the density around p (eqs. 7-8).

    With r_m = (x_m - p) / h and omega(r) = (2 pi)^(-3/2) exp(-|r|^2 / 2):

    ``normalization="quadrature"`` (default, docs/METHOD.md §3.1), the quadrature of eq. (7)::

        rho_n = sum_m (V_m / h^3) rho_m omega(r_m) H_n(r_m)

    rho_0 is then the share of the Gaussian window inside the object (1/2 on a flat face,
    1/4 on a 90 degree edge, 1/8 at a cube corner for unit density) and the moments
    converge as the quadrature is refined.

    ``normalization="paper"``, eq. (8): since (-1)^n grad^n omega / sqrt(n!) = omega H_n
    (gradient in window units r), eq. (8) reads::

        rho_n = sum_m V_m rho_m omega(r_m) H_n(r_m) / sum_m V_m omega(r_m)

    where the volumes V_m act as Monte-Carlo weights; with equal volumes (the paper's
    uniform meshes, or ``volumes=1``) this is eq. (8) literally. rho_0 = 1 for unit
    density. An empty window gives rho = 0.

    Parameters
    ----------
    points : array_like of shape (M, 3)
        Quadrature points X_m of the rest domain (a length unit, e.g. m).
    volumes : array_like of shape (M,)
        Quadrature volumes V_m >= 0 (length^3).
    p : array_like of shape (3,) or (K, 3)
        Contact point(s).
    h : float
        Window scale > 0 (the Gaussian's standard deviation, same length unit).
    order : int, default 3
        Highest moment order N_rho.
    density : array_like of shape (M,), optional
        Material density rho_m >= 0 (default 1: the indicator of the object).
    normalization : {"quadrature", "paper"}, default "quadrature"
    cutoff : float, default 5.0
        Points with |r| > cutoff are skipped (``numpy.inf``: none). At 5 the skipped
        Gaussian mass is 1.5e-5 of the window; a point beyond the cutoff of every
        material point gives rho = 0 exactly.

    Returns
    -------
    SiteDescriptor
        World-frame moments; ``rho_n`` of shape (3,)*n for p (3,), (K,) + (3,)*n for p (K, 3).

    Warns
    -----
    UnderResolvedWindowWarning
        When h is below the local point spacing, (sum omega V^2 / sum omega V)^(1/3).

    Notes
    -----
    Neighbours within cutoff * h are found by binning the points on a regular grid (pure
    numpy); the cost is proportional to the number of (contact point, window point) pairs.
    """
    points = as_points(points, "points")
    count = points.shape[0]
    volumes = as_weights(volumes, "volumes", count)
    density = as_weights(density, "density", count, default=1.0)
    single = np.asarray(p).shape == (3,)
    queries = as_points(p, "p", allow_single=True).reshape(-1, 3)
    h = as_window_scale(h)
    order = as_integer(order, "order")
    normalization = as_choice(normalization, "normalization", NORMALIZATIONS)
    cutoff = as_positive_float(cutoff, "cutoff", allow_inf=True)

    sums = window_sums(points, density, volumes, queries, h, order, cutoff)
    distinct, volume_weight, spacing_weight = sums["moments"], sums["volume"], sums["spacing"]
    warn_if_under_resolved(h, volume_weight, spacing_weight)
    if normalization == "paper":
        scale = np.divide(1.0, volume_weight, out=np.zeros_like(volume_weight), where=volume_weight > 0)
        distinct = distinct * scale[:, None]

    moments = split_distinct(distinct, order, first=0)
    if single:
        moments = tuple(m[0] for m in moments)
    return SiteDescriptor(moments, _base.IDENTITY, h, normalization)


def window_sums(points, density, volumes, queries, h, order, cutoff):
    """Per-query sums over the window of the distinct moment components.

    Returns a dict with
    ``moments`` (K, n_distinct_total): sum_m (V_m rho_m / h^3) omega H_n (distinct
    components, n = 0..N),
    ``volume`` (K,): sum_m (V_m / h^3) omega,
    ``spacing`` (K,): sum_m (V_m^2 / h^3) omega.
    """
    n_rows = len(pair_rows(order)[0])
    K = queries.shape[0]
    sums = np.zeros((K, n_rows, order + 1))
    volume = np.zeros(K)
    spacing = np.zeros(K)
    points_t, queries_t = np.ascontiguousarray(points.T), np.ascontiguousarray(queries.T)
    for pair_query, pair_point in window_pairs(points, queries, cutoff * h):
        r = window_coordinates(points_t, queries_t, pair_point, pair_query, h)
        point_volume = volumes.take(pair_point)
        weight = gaussian_window(r)
        weight *= point_volume * h**-3
        he = axis_hermite(r, order, clip=cutoff > 40)
        rows = np.empty((n_rows + 2, weight.size))
        rows[:n_rows] = xy_rows(he, weight * density.take(pair_point), order)
        rows[n_rows] = weight
        rows[n_rows + 1] = weight * point_volume
        starts = segment_starts(pair_query)
        ids = pair_query[starts]
        products = segment_products(rows, he[2], starts)
        sums[ids] = products[:, :n_rows]
        volume[ids] = products[:, n_rows, 0]
        spacing[ids] = products[:, n_rows + 1, 0]
    return {"moments": distinct_from_sums(sums, order, 0), "volume": volume, "spacing": spacing}


def split_distinct(distinct, order, first=0, lead=()):
    """Full symmetric tensors from concatenated distinct components.

    ``distinct`` has shape (K,) + lead + (n_distinct_total,); returns tensors of shape
    (K,) + lead + (3,)*n for n = first..order.
    """
    moments, start = [], 0
    K = distinct.shape[0]
    for n in range(first, order + 1):
        size = len(exponent_triples(n))
        block = distinct[..., start : start + size]
        moments.append(expand_symmetric(block, n).reshape((K,) + tuple(lead) + (3,) * n))
        start += size
    return tuple(moments)


def warn_if_under_resolved(h, volume_weight, spacing_weight, stacklevel=3):
    """Warn when h is below the window's volume-weighted point spacing (mean V)^(1/3)."""
    seen = volume_weight > 0
    if not np.any(seen):
        return
    mean_volume = spacing_weight[seen] / volume_weight[seen]
    spacing = np.cbrt(mean_volume.max())
    if h < spacing:
        worst = int(np.flatnonzero(seen)[np.argmax(mean_volume)])
        warnings.warn(
            f"h = {h:g} is smaller than the local point spacing {spacing:.3g} "
            f"(cube root of the window's mean quadrature volume, at p[{worst}]); "
            "the moments are dominated by the discretisation. Refine the quadrature or "
            "increase h.",
            UnderResolvedWindowWarning,
            stacklevel=stacklevel,
        )
