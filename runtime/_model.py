"""The blending model: kernel weights, folded RBF coefficient stamps, top-k blending.

For a query with descriptor vectors (rho, mu) in its frame B and N examples (rho_i, mu_i,
stamp Psi_i, each in its own frame):

    w_j     = exp(-d_rho(rho, rho_j)^2 / (2 sigma_rho^2) - d_k(mu, mu_j)^2 / (2 sigma_u^2))

with d_k the kernel's deformation distance (:mod:`ddenrich.runtime._kernel`): by default the
chordal distance of the unit descriptors (``d_k^2 = 2 d_u``; positive definite), or
``kernel="paper"``: d_u itself, eq. (15) as printed.

**rbf** (docs/METHOD.md §7.1, after SSH14): ``Phi[i, j] = w_j(rho_i, mu_i)``, interpolating weights
``w~ = (Phi + lambda I)^-1 w`` and the blend ``Psi = sum_i w~_i Psi_i`` (eq. 16). Because Phi
is symmetric, ``Psi = sum_j w_j C_j`` with the coefficient stamps ``C = (Phi + lambda I)^-1 Psi``
folded offline: a query costs O(N D) for w and O(k G^2) for the blend.

**shepard**: ``Psi = sum_j (w_j / sum w) Psi_j`` (normalised weights, log-sum-exp); its
"coefficient stamps" are the example stamps themselves.

Either way the model stores N *coefficient stamps* ``C_j`` and the blend is
``Psi = sum_j beta_j C_j`` over the k largest ``beta_j`` (``top_k``; ties at the k-th value
are all kept), where ``beta`` is what :meth:`BlendModel.weights` returns: the raw kernel
weights w for rbf, the normalised weights for shepard.

Masks: every example stamp is 0 where its mask is False (docs/INTERFACES.md), so blending
is linear in the stamps and the fold is exact (a node an example does not cover contributes
zero detail from that example). The blend carries a coverage ``f = sum |beta_j| mask_j /
sum |beta_j|`` in [0, 1]; the run-time lookup renormalises the bilinear interpolation by the
covered share of its four corners, ``sum_q w_q Psi_q / max(sum_q w_q f_q, 1/2)``, so a vertex
next to the edge of the coverage gets the covered value instead of one pulled towards 0, and
the value fades to 0 continuously where less than half of the lookup is covered. With full
masks f = 1 and the lookup is plain bilinear.

The fold is :mod:`ddenrich.runtime._fold`; its linear algebra (the spectrum of Phi) and the
stability guard that raises lambda are :mod:`ddenrich.runtime._spectrum`; the stored form is
:mod:`ddenrich.runtime._model_store`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from ddenrich.descriptors import as_positive_float, as_real_array

from ._errors import NotFittedError
from ._examples import DESCRIPTOR_DEFAULTS, ExampleSet
from ._fold import fold
from ._kernel import (
    DEFAULT_KERNEL,
    EPS,
    KERNELS,
    MAX_ABS,
    METRICS,
    NEAR,
    ExampleKeys,
    FusedChordalKernel,
    deformation_eps,
    log_weights,
    normalized,
    width_coefficient,
)
from ._load import DEFAULT_LOAD_SCALE_MAX, LOAD_SCALINGS, load_scale, scale_limit
from ._model_store import model_arrays, model_attrs, read_model
from ._spectrum import check_amplification, solve_symmetric

__all__ = ["BlendModel", "BLENDS"]

#: The blends (docs/METHOD.md §7.1).
BLENDS = ("rbf", "shepard")
#: Relative tolerance of a tie with the k-th largest weight in the top-k selection.
TIE_TOLERANCE = 1e-6
_F64 = np.dtype(np.float64)


@dataclass(frozen=True, eq=False)
class BlendModel:
    """A fitted blending model (built by :meth:`fit`, stored by :meth:`to_arrays`).

    Attributes
    ----------
    keys : ExampleKeys
        The examples' site and deformation vectors (each in its own frame), the metric and
        the kernel ("chordal" or "paper").
    coefficients : ndarray of shape (N, G, G, 3)
        ``C = (Phi + lambda I)^-1 Psi`` for rbf, the stamps ``Psi`` for shepard.
    masks : ndarray of bool, shape (N, G, G)
        The examples' coverage masks.
    stamp_radius : float
    sigma_rho, sigma_u : float
        Kernel widths.
    blend : {"rbf", "shepard"}
    regularization : float
        lambda of ``Phi + lambda I`` (rbf) the coefficients were folded with (raised above
        the requested value by the stability guard when ``max_amplification`` was given;
        ``info["regularization_requested"]`` keeps the request).
    top_k : int or None
        Blend only the k largest weights (None: all N).
    example_keys : tuple of str
    h : float or None
    site_order, deformation_order : int
    descriptor : dict
        normalization, cutoff, frame_threshold.
    info : dict
        Fit diagnostics (condition number, LOO error, ...); stored as attrs.
    extra : dict of str to ndarray
        Extra arrays stored with the model (the LOO error surface and its grids).
    load_scaling : {"none", "below", "linear"}
        How the blended stamp follows the query's load (:meth:`load_scale`,
        :mod:`ddenrich.runtime._load`); "none" is the plain blend.
    load_scale_max : float
        The largest factor of "linear" (>= 1).
    load_floor : float or None
        The smallest |mu_j| of the examples not at rest (None: computed from the keys). Below
        it a query's weights are those of its deformation rescaled to this amplitude
        (:meth:`scaled_weights`).
    """

    keys: ExampleKeys
    coefficients: np.ndarray
    masks: np.ndarray
    stamp_radius: float
    sigma_rho: float
    sigma_u: float
    blend: str
    regularization: float
    top_k: int | None
    example_keys: tuple
    h: float | None
    site_order: int
    deformation_order: int
    descriptor: dict = field(default_factory=lambda: dict(DESCRIPTOR_DEFAULTS))
    info: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    load_scaling: str = "none"
    load_scale_max: float = DEFAULT_LOAD_SCALE_MAX
    load_floor: float | None = None

    def __post_init__(self):
        _check_choice(self.blend, BLENDS, "blend")
        _check_choice(self.load_scaling, LOAD_SCALINGS, "load_scaling")
        object.__setattr__(self, "load_scale_max", _check_scale_max(self.load_scale_max))
        object.__setattr__(self, "_load_limit", scale_limit(self.load_scaling, self.load_scale_max))
        if self.load_floor is None:
            moving = self.keys.dkeys.norm[~self.keys.dkeys.small]
            object.__setattr__(self, "load_floor", float(moving.min()) if moving.size else 0.0)
        elif not (math.isfinite(self.load_floor) and self.load_floor >= 0):
            raise ValueError(f"load_floor: expected a finite amplitude >= 0, got {self.load_floor!r}")
        # Derived, for the hot path: 1/(2 sigma^2) and the flat coefficient views.
        object.__setattr__(self, "_a_rho", width_coefficient(self.sigma_rho))
        object.__setattr__(self, "_a_u", width_coefficient(self.sigma_u))
        n, G = self.coefficients.shape[:2]
        object.__setattr__(self, "_flat", self.coefficients.reshape(n, G * G * 3))
        object.__setattr__(self, "_nodes", self.coefficients.reshape(n, G * G, 3))
        object.__setattr__(self, "_node_rows", self.coefficients.reshape(n * G * G, 3))
        object.__setattr__(self, "_maskf", self.masks.reshape(n, G * G).astype(np.float64))
        object.__setattr__(self, "_mask_rows", self._maskf.reshape(-1))
        object.__setattr__(self, "_partial", not bool(self.masks.all()))
        object.__setattr__(self, "_interp", None)
        dk = self.keys.dkeys
        object.__setattr__(self, "_site_term", self._a_rho * self.keys.site_sq)
        object.__setattr__(self, "_site2a", np.ascontiguousarray((2.0 * self._a_rho) * self.keys.site))
        object.__setattr__(self, "_sqrt_au", math.sqrt(self._a_u))
        object.__setattr__(self, "_eps", deformation_eps())
        object.__setattr__(self, "_any_small", bool(dk.small.any()))
        object.__setattr__(self, "_query_shapes", ((self.keys.site.shape[1],),
                                                   (self.keys.deformation.shape[1],)))
        object.__setattr__(self, "_fused", None)
        if self.keys.kernel == "chordal":
            # log w_u = -a_u |z - z_j|^2 = 2 a_u <z, z_j> - 2 a_u for the unit features
            # [unit, rest] (both of length 1), minus a_u (m - m_j)^2 for the log amplitude.
            object.__setattr__(self, "_unit2a", np.ascontiguousarray((2.0 * self._a_u) * dk.unit))
            object.__setattr__(self, "_rest2a", (2.0 * self._a_u) * dk.small.astype(np.float64))
            object.__setattr__(self, "_log_norm", np.log(dk.norm + EPS))
            object.__setattr__(self, "_near", -NEAR * self._a_u)
            object.__setattr__(self, "_near_rho", -NEAR * self._a_rho)
            if n:
                object.__setattr__(self, "_fused", FusedChordalKernel.build(self))
        else:
            object.__setattr__(self, "_unit_scaled", np.ascontiguousarray(math.sqrt(self._a_u) * dk.unit))
            rest = np.where(dk.small, 0.0, 1.0)
            rest2 = rest * rest * (2.0 if self.keys.metric == "ncc+magnitude" else 1.0)
            object.__setattr__(self, "_rest_term", self._a_u * rest2)

    # ------------------------------------------------------------------ construction

    @classmethod
    def fit(cls, examples: ExampleSet, sigma_rho: float, sigma_u: float, *, blend: str = "rbf",
            metric: str = "ncc", regularization: float = 1e-8, top_k: int | None = 8,
            kernel: str = DEFAULT_KERNEL, max_amplification: float | None = None, load_scaling: str = "none",
            load_scale_max: float = DEFAULT_LOAD_SCALE_MAX, load_floor: float | None = None) -> "BlendModel":
        """Fold the coefficient stamps for fixed kernel widths.

        Parameters
        ----------
        examples : ExampleSet
        sigma_rho, sigma_u : float
            Kernel widths (> 0).
        blend : {"rbf", "shepard"}
        metric : {"ncc", "ncc+magnitude"}
        regularization : float, default 1e-8
            lambda >= 0 of ``Phi + lambda I``.
        top_k : int or None, default 8
            Run-time blend over the k largest weights; None for all.
        kernel : {"chordal", "paper"}, default "chordal"
            The positive definite kernel (Gaussian of the chordal distance of the unit
            descriptors) or eq. (15) as printed (a Gaussian of d_u^2; not positive definite).
        max_amplification : float or None, default None
            rbf: raise lambda (:func:`stable_regularization`) until the largest coefficient
            stamp is at most this many times the largest example stamp. None: use lambda as
            given. ``KernelWidths`` passes its bound (default 100).
        load_scaling : {"none", "below", "linear"}, default "none"
            How the blend follows the query's load (:meth:`load_scale`).
        load_scale_max : float, default 1.5
            s_max of "linear" (>= 1).
        load_floor : float, optional
            The amplitude below which query weights are frozen (:meth:`scaled_weights`);
            default the smallest |mu_j| of these examples not at rest (a cross-validation
            refit passes the whole set's).

        Raises
        ------
        SingularKernelError
            rbf with ``Phi + lambda I`` singular: with lambda = 0 this happens for duplicate
            examples (the message lists them); use lambda > 0.

        Notes
        -----
        ``info`` records ``condition`` (of Phi + lambda I), ``amplification``
        (``max_j |C_j| / max_i |Psi_i|``, stamp norms), ``coefficient_ratio``
        (``max |C| / max |Psi|``, components), ``min_eigenvalue`` of Phi,
        ``regularization_requested`` and ``max_amplification``.
        """
        sigma_rho = as_positive_float(sigma_rho, "sigma_rho")
        sigma_u = as_positive_float(sigma_u, "sigma_u")
        _check_choice(blend, BLENDS, "blend")
        _check_choice(metric, METRICS, "metric")
        _check_choice(kernel, KERNELS, "kernel")
        _check_choice(load_scaling, LOAD_SCALINGS, "load_scaling")
        load_scale_max = _check_scale_max(load_scale_max)
        lam = as_positive_float(regularization, "regularization", allow_zero=True)
        bound = check_amplification(max_amplification)
        top_k = _check_top_k(top_k)
        keys = ExampleKeys.build(examples.site, examples.deformation, metric, kernel)
        n = examples.n
        info: dict = {"n_examples": n, "kernel": kernel, "regularization_requested": lam,
                      "max_amplification": bound}
        coefficients, extra, lam = fold(keys, examples, blend, sigma_rho, sigma_u, lam, bound, info)
        info["regularization"] = lam
        return cls(keys, np.ascontiguousarray(coefficients), examples.masks.copy(), examples.stamp_radius,
                   sigma_rho, sigma_u, blend, lam, top_k, tuple(examples.keys), examples.h,
                   examples.site_order, examples.deformation_order, dict(examples.descriptor), info, extra,
                   load_scaling, load_scale_max, load_floor)

    def with_settings(self, **changes) -> "BlendModel":
        """A copy with some fields replaced (``dataclasses.replace``), e.g. ``top_k=None``."""
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ sizes

    @property
    def n(self) -> int:
        return self.keys.n

    @property
    def resolution(self) -> int:
        return int(self.coefficients.shape[1])

    @property
    def metric(self) -> str:
        return self.keys.metric

    @property
    def kernel(self) -> str:
        return self.keys.kernel

    @property
    def site_dim(self) -> int:
        return int(self.keys.site.shape[1])

    @property
    def deformation_dim(self) -> int:
        return int(self.keys.deformation.shape[1])

    # ------------------------------------------------------------------ queries

    def check_query(self, site, deformation) -> tuple[np.ndarray, np.ndarray]:
        """Validate query vectors (or descriptors): (D_rho,) and (D_u,), or (K, .) batches.

        Raises TypeError (not real numbers) or ValueError (shape, NaN, magnitude >= 1e100),
        naming the argument.
        """
        site = getattr(site, "vector", site)
        deformation = getattr(deformation, "vector", deformation)
        if self._plain_query(site, deformation):
            # finite and of moderate size (every component below 1e100): the common case, O(D)
            if float(site.dot(site)) + float(deformation.dot(deformation)) < 1e200:
                return site, deformation
        s = as_real_array(site, "site", (..., self.site_dim))
        d = as_real_array(deformation, "deformation", (..., self.deformation_dim))
        if s.ndim > 2 or d.ndim > 2 or s.shape[:-1] != d.shape[:-1]:
            raise ValueError(f"site, deformation: expected shapes ({self.site_dim},) and "
                             f"({self.deformation_dim},) or (K, {self.site_dim}) and (K, "
                             f"{self.deformation_dim}), got {s.shape} and {d.shape}")
        for name, a in (("site", s), ("deformation", d)):
            if a.size and np.abs(a).max() >= MAX_ABS:
                raise ValueError(f"{name}: expected descriptor components of magnitude below {MAX_ABS:g}, "
                                 f"got {np.abs(a).max():.3g}")
        return s, d

    def _log_kernel_one(self, s: np.ndarray, d: np.ndarray) -> np.ndarray:
        """:meth:`log_kernel` for one query (D_rho,), (D_u,), term by term: the paper kernel's
        path, and the chordal kernel's where :class:`FusedChordalKernel` does not apply (a
        query next to a key or at rest).

        ``log w = <2 a_rho rho_j, rho> - a_rho |rho_j|^2 - a_rho |rho|^2 - a_u d_k^2`` with the
        site part capped at 0 (d_rho^2 >= 0, against rounding). chordal:
        ``-a_u |z - z_j|^2 = <2 a_u z_j, z> - 2 a_u`` from pre-scaled unit features (capped
        at 0), minus ``a_u (ln(|mu| + eps) - ln(|mu_j| + eps))^2`` for "ncc+magnitude".
        paper: ``sqrt(a_u) d_u = sqrt(a_u) - <sqrt(a_u) mu_j/|mu_j|, mu/|mu|>``; no clipping
        of d_u is needed there (rounding leaves it within 1e-16 of [0, 2]; only its square
        enters).
        """
        k = self.keys
        dk = k.dkeys
        logw = self._site2a @ s
        logw -= self._site_term
        logw -= self._a_rho * float(s @ s)
        np.minimum(logw, 0.0, out=logw)
        norm = math.sqrt(float(d @ d))
        if k.kernel == "chordal":
            near_site = logw > self._near_rho  # d_rho^2 below NEAR (up to the expansion's rounding)
            if norm < self._eps:
                du = self._rest2a.copy()  # the query's feature is the rest direction
            else:
                du = self._unit2a @ (d * (1.0 / norm))
            du -= 2.0 * self._a_u
            np.minimum(du, 0.0, out=du)
            logw += du
            if k.metric == "ncc+magnitude":
                dm = self._log_norm - math.log(norm + EPS)
                dm *= dm
                dm *= self._a_u
                logw -= dm
            # at (or next to) a key in both parts (site and deformation): exact differences, not
            # the Gram expansion; keys that share only the deformation (a press series at other
            # sites) are not "at" the query, and the expansion's rounding is negligible there
            close = np.flatnonzero((du > self._near) & near_site)
            if close.size:
                drho2, dk2 = self.keys.exact_sq_distances(s, d, close)
                logw[close] = log_weights(drho2, dk2, self._a_rho, self._a_u)
            return logw
        if norm < self._eps:
            logw -= self._rest_term  # the rest-state limits against every example
            return logw
        du = self._unit_scaled @ (d * (1.0 / norm))  # sqrt(a_u) cos
        np.subtract(self._sqrt_au, du, out=du)  # sqrt(a_u) d_u
        if self._any_small:
            du[dk.small] = self._sqrt_au
        if k.metric == "ncc+magnitude":
            dm = np.abs(dk.norm - norm)
            dm /= dk.norm + norm
            if self._any_small:
                dm[dk.small] = 1.0
            dm *= self._sqrt_au
            dm *= dm
            logw -= dm
        du *= du
        logw -= du
        return logw

    def log_kernel(self, site: np.ndarray, deformation: np.ndarray) -> np.ndarray:
        """``log w`` (the kernel of :mod:`._kernel`) for checked query vectors: (N,) or (K, N), finite."""
        drho2, du2 = self.keys.sq_distances(site, deformation)
        return log_weights(drho2, du2, self._a_rho, self._a_u)

    def query_weights(self, site, deformation) -> np.ndarray:
        """:meth:`weights` of an unchecked query (what ``Enricher.weights`` calls).

        One float64 query of the keys' lengths takes the fused product, which checks it on
        the way (finite, below MAX_ABS: the sum of squares it needs anyway); anything else,
        and a query the fused product declines, goes through :meth:`check_query`.
        """
        if self._fused is not None and self._plain_query(site, deformation):
            w = self._fused.weights(site, deformation, self.blend == "shepard")
            if w is not None:
                return w
            return self._weights_by_terms(*self.check_query(site, deformation))  # declined: no second try
        return self.weights(*self.check_query(site, deformation))

    def _plain_query(self, site, deformation) -> bool:
        """One float64 query vector of each of the keys' lengths (the per-frame case)."""
        return (type(site) is np.ndarray and type(deformation) is np.ndarray and site.dtype is _F64
                and deformation.dtype is _F64 and site.shape == self._query_shapes[0]
                and deformation.shape == self._query_shapes[1])

    def weights(self, site: np.ndarray, deformation: np.ndarray) -> np.ndarray:
        """The blend weights beta of checked query vectors (see the module docstring).

        rbf: the kernel weights w_j (in [0, 1]) that multiply the folded coefficient stamps
        C_j. shepard: ``w_j / sum w`` (log-sum-exp), multiplying the example stamps.
        """
        if site.ndim == 1 and self._fused is not None:
            w = self._fused.weights(site, deformation, self.blend == "shepard")
            if w is not None:
                return w
        return self._weights_by_terms(site, deformation)

    def _weights_by_terms(self, site: np.ndarray, deformation: np.ndarray) -> np.ndarray:
        """:meth:`weights` without the fused product: term by term for one query, the batch
        kernel for K."""
        if site.ndim == 1:
            logw = self._log_kernel_one(site, deformation)  # finite (keys and query below MAX_ABS)
        else:
            logw = self.log_kernel(site, deformation)
        if self.blend == "shepard":
            return normalized(logw)
        return np.exp(logw, out=logw)

    def interpolating_weights(self, site: np.ndarray, deformation: np.ndarray) -> np.ndarray:
        """The weights on the *example* stamps, ``Psi = sum_i w~_i Psi_i``.

        rbf: ``w~ = (Phi + lambda I)^-1 w`` (O(N^2) per query; ``(Phi + lambda I)^-1`` is
        computed once, on the first call). shepard: the normalised weights (= :meth:`weights`).
        """
        beta = self.weights(site, deformation)
        if self.blend == "shepard":
            return beta
        if self._interp is None:
            drho2, du2 = self.keys.pairwise_sq_distances()
            A = np.exp(log_weights(drho2, du2, self._a_rho, self._a_u))
            A[np.diag_indices(self.n)] += self.regularization
            inv, _ = solve_symmetric(A, np.eye(self.n))
            object.__setattr__(self, "_interp", 0.5 * (inv + inv.T))
        return beta @ self._interp  # symmetric inverse: (A^-1 w)^T = w^T A^-1

    def select(self, beta: np.ndarray) -> np.ndarray:
        """Indices of the k largest weights, increasing (None, meaning all N, when top_k is None or >= N).

        Ties (docs/METHOD.md §5.7): weights within a relative 1e-6 of the k-th largest are kept
        too (duplicate examples, whose rbf coefficients cancel in pairs, are never split); a k-th
        weight of 0 takes the positive weights and the lowest-index zeros up to k.
        """
        k = self.top_k
        n = beta.shape[0]
        if k is None or k >= n:
            return None  # every example
        threshold = float(np.partition(beta, n - k)[n - k])  # the k-th largest weight
        if threshold > 0.0:
            # Keep (near-)ties with the k-th weight: duplicate examples have folded
            # coefficients that cancel in pairs and must be blended together.
            return (beta >= threshold * (1.0 - TIE_TOLERANCE)).nonzero()[0]
        positive = beta > 0.0  # fewer than k
        zeros = np.flatnonzero(~positive)[:k - int(positive.sum())]
        return np.union1d(np.flatnonzero(positive), zeros)

    def scaled_weights(self, site: np.ndarray, deformation: np.ndarray) -> tuple[np.ndarray, float]:
        """``(beta, s)`` of one query: its blend weights and :meth:`load_scale`.

        With load scaling, a query whose amplitude ``a = |mu_q|`` is below ``load_floor`` (the
        smallest amplitude of the examples) is weighed as its deformation rescaled to that
        amplitude (the same shape; only the magnitude term of the kernel sees the change),
        so below the examples the blend keeps its stamps and ``s`` shrinks linearly with
        ``a`` to 0 at rest. Without the freeze the magnitude term would hand a shallow
        query to whichever example is smallest anywhere, whatever its site, and the detail
        would grow faster than the load at first touch. Without load scaling this is
        :meth:`query_weights` and 1.
        """
        if self._load_limit is None:
            return self.query_weights(site, deformation), 1.0
        d = np.asarray(getattr(deformation, "vector", deformation), dtype=np.float64)
        if d.ndim != 1:
            raise ValueError(f"deformation: expected one query of shape ({self.deformation_dim},), got shape "
                             f"{d.shape}")
        a = float(np.sqrt(d @ d))
        if 0.0 < a < self.load_floor:
            beta = self.query_weights(site, d * (self.load_floor / a))
        else:
            beta = self.query_weights(site, deformation)
        return beta, self.load_scale(beta, d)

    def load_scale(self, beta: np.ndarray, deformation: np.ndarray) -> float:
        """The factor s(q) the blended stamp of a query is multiplied by (``load_scaling``).

        ``s = clip(|mu_q| / m, 0, s_max)`` with ``m`` the mean ``|mu_j|`` of the examples
        :meth:`select` keeps, weighted by ``|beta_j|`` (:func:`ddenrich.runtime._load.load_scale`):
        1 for "none", 0 for a query at rest, continuous in the query.

        Parameters
        ----------
        beta : ndarray of shape (N,)
            :meth:`weights` of the query.
        deformation : ndarray of shape (D_u,)
            The query's deformation vector (any frame: only its norm enters).
        """
        if self._load_limit is None:
            return 1.0
        idx = self.select(beta)
        norms = self.keys.dkeys.norm
        b, n = (beta, norms) if idx is None else (beta[idx], norms[idx])
        return load_scale(float(np.sqrt(deformation @ deformation)), b, n, self._load_limit)

    def blend_stamp(self, beta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The blended stamp ``sum_j beta_j C_j`` over :meth:`select` and its coverage.

        Parameters
        ----------
        beta : ndarray of shape (N,)

        Returns
        -------
        stamp : ndarray of shape (G, G, 3)
            Node values (0 where no contributing example covers the node).
        coverage : ndarray of shape (G, G), values in [0, 1]
            ``f = sum_j |beta_j| mask_j / sum_j |beta_j|`` over the selected examples: the
            weighted share of the contributing examples that cover each node (0 everywhere
            when every weight is 0). It is what :func:`sample_stamp` renormalises with.
        """
        idx = self.select(beta)
        G = self.resolution
        if idx is None:
            stamp = (beta @ self._flat).reshape(G, G, 3)
            b, masks = np.abs(beta), self._maskf
        else:
            b = beta[idx]
            stamp = (b @ self._flat[idx]).reshape(G, G, 3)
            b, masks = np.abs(b), self._maskf[idx]
        total = float(b.sum())
        coverage = (b @ masks).reshape(G, G) / total if total > 0 else np.zeros((G, G))
        return stamp, np.clip(coverage, 0.0, 1.0)

    def sample(self, beta: np.ndarray, index: np.ndarray, weight: np.ndarray, *, coverage: bool = False):
        """The blended stamp at lookup points (mask-aware bilinear), without forming it all.

        Parameters
        ----------
        beta : ndarray of shape (N,)
        index, weight : ndarrays of shape (K, 4)
            From :func:`ddenrich.runtime._stamps.bilinear_corners`.

        Returns
        -------
        ndarray of shape (K, 3)
            ``sum_q w_q Psi(q) / max(sum_q w_q f(q), 1/2)`` with Psi, f from
            :meth:`blend_stamp` at the four corner nodes q (see ``sample_stamp``): O(k K)
            when 4K < G^2, else the whole stamp is blended first, O(k G^2).
        (ndarray of shape (K, 3), ndarray of shape (K,)) with ``coverage=True``
            "fine" stamps only: plain bilinear lookups of the blended field and of the
            blended masks ``P = sum_i w~_i mask_i`` (the folded ``extra["unity"]``), the
            share of the coarse displacement the enrichment replaces (docs/METHOD.md §8).
        """
        idx = self.select(beta)
        b = beta if idx is None else beta[idx]
        K = index.shape[0]
        if coverage:  # "fine" stamps: plain bilinear lookups of the field and of the interpolated mask share
            unity = self.extra.get("unity")
            if unity is None:
                raise ValueError("coverage: only a model of 'fine' stamps (folded with its masks) has the "
                                 "mask share")
            rows = slice(None) if idx is None else idx
            flat = index.reshape(-1)
            node = np.einsum("k,kqd->qd", b, self._nodes[rows][:, flat]).reshape(K, 4, 3)
            share = (b @ unity.reshape(len(beta), -1)[rows][:, flat]).reshape(K, 4)
            return np.einsum("kq,kqd->kd", weight, node), np.einsum("kq,kq->k", weight, share)
        GG = self._nodes.shape[1]
        nodes = index.ravel()
        if 4 * K < GG:  # gather the 4K corner nodes of the k contributing stamps
            if idx is None:
                rows = None
                vals = self._nodes.take(nodes, axis=1)  # (N, 4K, 3)
            else:  # rows idx, nodes index of the (N G^2, 3) node values
                rows = (idx[:, None] * GG + nodes).ravel()
                vals = self._node_rows.take(rows, axis=0)
            node = (b @ vals.reshape(b.shape[0], -1)).reshape(K, 4, 3)
        else:  # blend the whole stamp first
            node = (b @ (self._flat if idx is None else self._flat[idx])).reshape(GG, 3)[index]
        value = np.einsum("kq,kqd->kd", weight, node)
        if self._partial:
            absb = np.abs(b)
            total = float(absb.sum())
            if total > 0:
                if 4 * K >= GG:
                    cover = (absb @ (self._maskf if idx is None else self._maskf[idx]))[index]
                elif rows is None:
                    cover = (absb @ self._maskf.take(nodes, axis=1)).reshape(K, 4)
                else:
                    cover = (absb @ self._mask_rows.take(rows).reshape(b.shape[0], -1)).reshape(K, 4)
                den = np.einsum("kq,kq->k", weight, cover) / total
                value /= np.maximum(den, 0.5)[:, None]
        return value

    # ------------------------------------------------------------------ storage

    def attrs(self) -> dict:
        """JSON-able settings of the model (``ExampleDatabase.write_model`` attrs;
        :func:`ddenrich.runtime._model_store.model_attrs`)."""
        return model_attrs(self)

    def to_arrays(self) -> dict:
        """Named arrays of the model (``ExampleDatabase.write_model`` arrays)."""
        return model_arrays(self)

    @classmethod
    def from_arrays(cls, arrays: dict, attrs: dict, *, where: str = "model") -> "BlendModel":
        """Rebuild a model written by :meth:`to_arrays` / :meth:`attrs`
        (:func:`ddenrich.runtime._model_store.read_model`).

        Raises
        ------
        ValueError
            A missing or inconsistent entry (``where`` names the source).
        """
        return read_model(cls, arrays, attrs, where=where)


def _check_choice(value, choices, name):
    if value not in choices:
        raise ValueError(f"{name}: expected one of {list(choices)}, got {value!r}")
    return value

def _check_scale_max(value) -> float:
    v = as_positive_float(value, "load_scale_max")
    if not 1.0 <= v < 1e6:
        raise ValueError(f"load_scale_max: expected a factor in [1, 1e6), got {value!r}")
    return v


def _check_top_k(top_k):
    if top_k is None:
        return None
    if isinstance(top_k, (bool, np.bool_)) or not isinstance(top_k, (int, np.integer)) or top_k < 1:
        raise ValueError(f"top_k: expected an integer >= 1 or None, got {top_k!r}")
    return int(top_k)


def require_model(model, what: str = "the blending model"):
    if model is None:
        raise NotFittedError(f"{what}: no fitted model; run KernelWidths().fit(database) or `ddenrich fit`")
    return model
