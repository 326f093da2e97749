"""Kernel widths by leave-one-out cross-validation (METHOD.md 9).

For each (sigma_rho, sigma_u) on a log grid, every example's stamp is predicted from the
other N - 1 examples and the masked RMS stamp error is scored:

    RMS(sigma_rho, sigma_u) = sqrt( sum_i sum_{g in mask_i} |Psi^(-i)(g) - Psi_i(g)|^2
                                    / sum_i |mask_i| )

(the RMS length of the error vector over every covered node of every held-out stamp; the
prediction is the run-time blend of the others with every weight, i.e. without top_k).

**rbf** -- Rippa's closed form: with ``A = Phi + lambda I`` and ``C = A^-1 Psi`` the
leave-one-out residuals are ``e_i = C_i / (A^-1)_ii`` (one factorisation per grid point
instead of N). The identity holds for any lambda: the prediction from the others,
``sum_{j != i} Phi_ij c^(-i)_j`` with ``(A without row/column i) c^(-i) = Psi without i``,
leaves ``Psi_i - prediction = C_i / (A^-1)_ii``.
**shepard** -- the residual is ``(I - W) Psi`` with W the row-normalised Phi without its
diagonal.

Both are ``E = B Psi`` for an N x N matrix B; the masked sums ``sum_g m_ig |E_ig|^2`` are
evaluated on a compressed Psi: nodes are grouped by which examples cover them, and each
group's columns are reduced by a QR factorisation to at most N columns (an orthogonal
change of basis, so the sums are unchanged and no Gram matrix squares the conditioning).
``method="brute"`` refits the model N times per grid point instead (the check).
"""

from __future__ import annotations

import contextlib

import numpy as np

from ._errors import EmptyExampleSetError, NotFittedError, SingularKernelError, as_positive_float
from ._examples import ExampleSet
from ._kernel import METRICS, ExampleKeys, log_weights, normalized, width_coefficient
from ._model import BLENDS, BlendModel, _check_choice, _check_top_k

__all__ = ["KernelWidths", "loo_errors", "loo_residuals", "MaskedResiduals"]


class MaskedResiduals:
    """Masked sums of squares of residual stamps ``E = B Y`` for many matrices B.

    Parameters
    ----------
    stamps : ndarray of shape (N, G, G, 3)
        Zero where ``masks`` is False.
    masks : ndarray of bool, shape (N, G, G)

    Notes
    -----
    The sums are grouped exactly, either by the distinct example masks or by the distinct
    node coverage patterns (whichever gives fewer groups), and each group's columns are
    compressed by a QR factorisation to at most N (an orthogonal change of basis: the sums
    are unchanged, no Gram matrix squares the conditioning). Setup O(U N^2 P) (P = 3 G^2,
    U groups); each :meth:`sse` costs O(U N^3) at most, against O(N^2 P) for forming E.
    """

    def __init__(self, stamps: np.ndarray, masks: np.ndarray):
        n, G = stamps.shape[:2]
        Y = stamps.reshape(n, G * G, 3)
        m = masks.reshape(n, G * G)
        self.n = n
        self.counts = m.sum(axis=1)  # covered nodes per example
        # Two exact groupings; the one with fewer groups is used (fewer products per grid point):
        # by the distinct example masks (rows sharing a mask share its covered columns), or
        # by the distinct node patterns (columns sharing the set of examples covering them).
        ex_masks, ex_inverse = np.unique(m, axis=0, return_inverse=True)
        patterns, node_inverse = np.unique(m.T, axis=0, return_inverse=True)
        self.groups: list[tuple[np.ndarray, np.ndarray]] = []
        if ex_masks.shape[0] <= patterns.shape[0]:
            ex_inverse = ex_inverse.ravel()
            for u in range(ex_masks.shape[0]):
                rows = np.flatnonzero(ex_inverse == u)
                cols = np.flatnonzero(ex_masks[u])
                if cols.size == 0:
                    continue
                self.groups.append((rows, self._compress(Y[:, cols, :].reshape(n, -1))))
        else:
            node_inverse = node_inverse.ravel()
            for c in range(patterns.shape[0]):
                rows = np.flatnonzero(patterns[c])
                if rows.size == 0:
                    continue  # nodes no example covers
                self.groups.append((rows, self._compress(Y[:, node_inverse == c, :].reshape(n, -1))))

    @staticmethod
    def _compress(F: np.ndarray) -> np.ndarray:
        """F (N, P) -> an (N, min(N, P)) matrix with the same row products |b F|."""
        if F.shape[1] > F.shape[0]:
            F = np.linalg.qr(F.T, mode="r").T  # F = (Q R)^T: |b F| = |b R^T|
        return np.ascontiguousarray(F)

    def sse(self, B: np.ndarray) -> np.ndarray:
        """Per-example ``sum_{g in mask_i} |(B Y)_ig|^2``, shape (N,)."""
        out = np.zeros(self.n)
        for rows, F in self.groups:
            R = B[rows] @ F
            out[rows] += np.einsum("ij,ij->i", R, R)
        return out

    def rms(self, B: np.ndarray) -> float:
        total = self.counts.sum()
        return float(np.sqrt(self.sse(B).sum() / total)) if total else 0.0


def _residual_matrix(drho2, du2, a_rho, a_u, blend, lam) -> np.ndarray | None:
    """B with ``LOO residuals = B Psi`` (rbf: Rippa; shepard: I - W), or None if singular."""
    n = drho2.shape[0]
    logphi = log_weights(drho2, du2, a_rho, a_u)
    if blend == "shepard":
        np.fill_diagonal(logphi, -np.inf)  # N >= 2: every row keeps a finite entry
        W = -normalized(logphi)
        W[np.diag_indices(n)] += 1.0
        return W  # I - W
    A = np.exp(logphi)
    A[np.diag_indices(n)] += lam
    ev, V = np.linalg.eigh(A)
    mag = np.abs(ev)
    if mag.min() <= n * np.finfo(float).eps * mag.max():
        return None
    Ainv = (V / ev) @ V.T
    d = np.diag(Ainv).copy()
    if np.any(np.abs(d) <= np.finfo(float).tiny) or not np.isfinite(Ainv).all():
        return None
    return Ainv / d[:, None]


def loo_residuals(examples: ExampleSet, sigma_rho: float, sigma_u: float, *, blend: str = "rbf",
                  metric: str = "ncc", regularization: float = 1e-8, method: str = "rippa") -> np.ndarray:
    """Leave-one-out residual stamps ``Psi_i - Psi^(-i)(key_i)`` (masked).

    Parameters
    ----------
    examples : ExampleSet
        N >= 2 examples.
    sigma_rho, sigma_u : float
    blend, metric, regularization
        As in :class:`KernelWidths`.
    method : {"rippa", "brute"}
        "rippa": the closed form (rbf) / the I - W form (shepard); "brute": refit the
        model without each example and query it at that example's keys.

    Returns
    -------
    ndarray of shape (N, G, G, 3)
        Zero where the held-out example's mask is False.

    Raises
    ------
    SingularKernelError
        ``Phi + lambda I`` (or a leave-one-out subsystem) is singular.
    """
    _check_choice(method, ("rippa", "brute"), "method")
    n = _at_least_two(examples)
    Y = examples.stamps.reshape(n, -1)
    if method == "rippa":
        keys = ExampleKeys.build(examples.site, examples.deformation, metric)
        drho2, du2 = keys.pairwise_sq_distances()
        B = _residual_matrix(drho2, du2, width_coefficient(sigma_rho), width_coefficient(sigma_u), blend,
                             as_positive_float(regularization, "regularization", allow_zero=True))
        if B is None:
            raise SingularKernelError(f"regularization: Phi + lambda I is singular at sigma_rho={sigma_rho:g}, "
                                      f"sigma_u={sigma_u:g}")
        E = (B @ Y).reshape(examples.stamps.shape)
    else:
        E = np.empty_like(examples.stamps)
        for i in range(n):
            rest = np.arange(n) != i
            model = BlendModel.fit(examples.subset(rest), sigma_rho, sigma_u, blend=blend, metric=metric,
                                   regularization=regularization, top_k=None)
            beta = model.weights(examples.site[i], examples.deformation[i])
            E[i] = examples.stamps[i] - model.blend_stamp(beta)[0]
    return np.where(examples.masks[..., None], E, 0.0)


def loo_errors(examples: ExampleSet, grid_rho, grid_u, *, blend: str = "rbf", metric: str = "ncc",
               regularization: float = 1e-8, method: str = "rippa") -> np.ndarray:
    """The masked leave-one-out RMS stamp error on a grid of kernel widths.

    Parameters
    ----------
    examples : ExampleSet
        N >= 2 examples.
    grid_rho : array_like of shape (A,)
    grid_u : array_like of shape (B,)
    blend, metric, regularization, method
        As in :func:`loo_residuals`.

    Returns
    -------
    ndarray of shape (A, B)
        ``errors[a, b]`` at ``(grid_rho[a], grid_u[b])``; ``inf`` where the system is
        singular (never NaN).
    """
    _check_choice(blend, BLENDS, "blend")
    _check_choice(metric, METRICS, "metric")
    _check_choice(method, ("rippa", "brute"), "method")
    lam = as_positive_float(regularization, "regularization", allow_zero=True)
    _at_least_two(examples)
    grid_rho = np.asarray(grid_rho, dtype=np.float64)
    grid_u = np.asarray(grid_u, dtype=np.float64)
    out = np.full((grid_rho.size, grid_u.size), np.inf)
    if method == "brute":
        counts = examples.masks.sum()
        for a, sr in enumerate(grid_rho):
            for b, su in enumerate(grid_u):
                try:
                    E = loo_residuals(examples, sr, su, blend=blend, metric=metric, regularization=lam, method="brute")
                except SingularKernelError:
                    continue
                out[a, b] = np.sqrt((E * E).sum() / counts) if counts else 0.0
        return out
    keys = ExampleKeys.build(examples.site, examples.deformation, metric)
    drho2, du2 = keys.pairwise_sq_distances()
    with _small_matrix_blas(examples.n):
        res = MaskedResiduals(examples.stamps, examples.masks)
        for a, sr in enumerate(grid_rho):
            for b, su in enumerate(grid_u):
                B = _residual_matrix(drho2, du2, width_coefficient(sr), width_coefficient(su), blend, lam)
                if B is not None:
                    v = res.rms(B)
                    out[a, b] = v if np.isfinite(v) else np.inf
    return out


def _small_matrix_blas(n: int):
    """One BLAS thread while the grid loop runs on matrices of N <= 512 (if threadpoolctl
    is installed; it is optional and imported only here).

    Each grid point is an eigendecomposition of an N x N matrix; for small N a
    multi-threaded OpenBLAS is slower than one thread, dramatically so on a shared machine
    (measured: eigh of 100 x 100 took 116 ms with 2 threads and 3 ms with 1 while other jobs
    ran). Large N keeps the library's setting.
    """
    if n > 512:
        return contextlib.nullcontext()
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _at_least_two(examples) -> int:
    if not isinstance(examples, ExampleSet):
        raise TypeError(f"examples: expected an ExampleSet, got {type(examples).__name__}")
    if examples.n < 2:
        raise EmptyExampleSetError(f"examples: leave-one-out needs at least 2 examples, got {examples.n}")
    return examples.n


def _grid(value, name) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a range [min, max] of two positive numbers, got {value!r}") from None
    as_positive_float(lo, f"{name}[0]")
    as_positive_float(hi, f"{name}[1]")
    if not lo <= hi:
        raise ValueError(f"{name}: expected [min, max] with min <= max, got {[lo, hi]}")
    return lo, hi


class KernelWidths:
    """Choose the kernel widths (sigma_rho, sigma_u) of eq. (15) by leave-one-out.

    scikit-learn contract: ``__init__`` only stores its keyword arguments (the keys and
    defaults of the scene config's ``[fit]`` table); :meth:`fit` validates them, scores
    the leave-one-out error on a log grid, folds the model at the minimum and returns
    ``self``.

    Parameters
    ----------
    metric : {"ncc", "ncc+magnitude"}, default "ncc"
        Deformation distance (METHOD.md 6).
    blend : {"rbf", "shepard"}, default "rbf"
    regularization : float, default 1e-8
        lambda >= 0 of ``Phi + lambda I``.
    sigma_rho, sigma_u : (float, float), default (1e-3, 10)
        Ranges of the log grid.
    grid : int, default 25
        Grid points per width (``numpy.geomspace``).
    top_k : int or None, default 8
        Run-time blend over the k largest weights (not used by the cross-validation).
    method : {"rippa", "brute"}, default "rippa"
        Closed-form or brute-force leave-one-out (the latter is O(N) times slower; a check).

    Attributes
    ----------
    sigma_rho_, sigma_u_ : float
        The widths with the smallest leave-one-out error (the first minimum in grid order).
    loo_errors_ : ndarray of shape (grid, grid)
        The error surface, ``loo_errors_[a, b]`` at ``(grid_rho_[a], grid_u_[b])``; inf where
        ``Phi + lambda I`` is singular.
    loo_error_ : float
        Its minimum.
    grid_rho_, grid_u_ : ndarray of shape (grid,)
    model_ : BlendModel
        The model folded at the chosen widths.
    n_examples_ : int
    example_keys_ : tuple of str
    at_grid_edge_ : bool
        The minimum lies on the border of the grid (widen the ranges).
    top_k_error_ : float
        RMS over the examples of ``|blend with top_k - blend with all|`` at each example's
        own keys (what the run-time truncation costs; 0 when top_k >= N).
    """

    def __init__(self, *, metric="ncc", blend="rbf", regularization=1e-8, sigma_rho=(1e-3, 1e1),
                 sigma_u=(1e-3, 1e1), grid=25, top_k=8, method="rippa"):
        self.metric = metric
        self.blend = blend
        self.regularization = regularization
        self.sigma_rho = sigma_rho
        self.sigma_u = sigma_u
        self.grid = grid
        self.top_k = top_k
        self.method = method

    def get_params(self) -> dict:
        """The constructor's keyword arguments (scikit-learn style)."""
        return {k: getattr(self, k) for k in ("metric", "blend", "regularization", "sigma_rho", "sigma_u",
                                              "grid", "top_k", "method")}

    def __repr__(self) -> str:
        return f"KernelWidths({', '.join(f'{k}={v!r}' for k, v in self.get_params().items())})"

    def _validated(self) -> dict:
        _check_choice(self.metric, METRICS, "metric")
        _check_choice(self.blend, BLENDS, "blend")
        _check_choice(self.method, ("rippa", "brute"), "method")
        lam = as_positive_float(self.regularization, "regularization", allow_zero=True)
        if isinstance(self.grid, (bool, np.bool_)) or not isinstance(self.grid, (int, np.integer)) or self.grid < 1:
            raise ValueError(f"grid: expected an integer >= 1, got {self.grid!r}")
        return {"lam": lam, "rho": _grid(self.sigma_rho, "sigma_rho"), "u": _grid(self.sigma_u, "sigma_u"),
                "top_k": _check_top_k(self.top_k)}

    def fit(self, database, *, write: bool = True) -> "KernelWidths":
        """Fit to a database (or an :class:`ExampleSet`) and store the model in it.

        Parameters
        ----------
        database : ExampleDatabase, str, os.PathLike or ExampleSet
            A database open for appending, the path of one (opened for appending when
            ``write``), or arrays.
        write : bool, default True
            Write the folded model, the widths and the error surface with
            ``ExampleDatabase.write_model`` (ignored for an ExampleSet).

        Returns
        -------
        self

        Raises
        ------
        EmptyExampleSetError
            Fewer than 2 usable examples.
        SingularKernelError
            Every grid point singular.
        """
        params = self._validated()
        if isinstance(database, ExampleSet):
            return self._fit(database, params)
        from ddenrich.database import ExampleDatabase

        if isinstance(database, ExampleDatabase):
            self._fit(ExampleSet.from_database(database), params)
            if write:
                database.write_model(self.model_.to_arrays(), self.model_.attrs())
            return self
        with ExampleDatabase.open(database, "a" if write else "r") as db:
            self._fit(ExampleSet.from_database(db), params)
            if write:
                db.write_model(self.model_.to_arrays(), self.model_.attrs())
        return self

    def fit_arrays(self, site_vectors, deformation_vectors, stamps, masks=None, **kwargs) -> "KernelWidths":
        """Fit to arrays: ``ExampleSet.from_arrays(site_vectors, ..., **kwargs)``; returns self."""
        return self.fit(ExampleSet.from_arrays(site_vectors, deformation_vectors, stamps, masks, **kwargs))

    def _fit(self, examples: ExampleSet, params: dict) -> "KernelWidths":
        _at_least_two(examples)
        grid_rho = np.geomspace(*params["rho"], self.grid)
        grid_u = np.geomspace(*params["u"], self.grid)
        errors = loo_errors(examples, grid_rho, grid_u, blend=self.blend, metric=self.metric,
                            regularization=params["lam"], method=self.method)
        finite = np.isfinite(errors)
        if not finite.any():
            raise SingularKernelError(f"regularization: Phi + lambda I is singular on the whole grid "
                                      f"(lambda = {params['lam']:g}); expected regularization > 0 or distinct examples")
        a, b = np.unravel_index(np.argmin(np.where(finite, errors, np.inf)), errors.shape)
        self.grid_rho_, self.grid_u_, self.loo_errors_ = grid_rho, grid_u, errors
        self.sigma_rho_, self.sigma_u_ = float(grid_rho[a]), float(grid_u[b])
        self.loo_error_ = float(errors[a, b])
        self.at_grid_edge_ = bool(self.grid > 1 and (a in (0, self.grid - 1) or b in (0, self.grid - 1)))
        model = BlendModel.fit(examples, self.sigma_rho_, self.sigma_u_, blend=self.blend, metric=self.metric,
                               regularization=params["lam"], top_k=params["top_k"])
        self.top_k_error_ = _truncation_error(model, examples)
        self.n_examples_ = examples.n
        self.example_keys_ = tuple(examples.keys)
        info = dict(model.info)
        info.update({"loo_error": self.loo_error_, "at_grid_edge": self.at_grid_edge_,
                     "top_k_error": self.top_k_error_, "method": self.method,
                     "skipped": list(examples.skipped), "sigma_rho_range": list(params["rho"]),
                     "sigma_u_range": list(params["u"])})
        extra = {"loo_errors": errors, "grid_rho": grid_rho, "grid_u": grid_u}
        self.model_ = BlendModel(model.keys, model.coefficients, model.masks, model.stamp_radius, model.sigma_rho,
                                 model.sigma_u, model.blend, model.regularization, model.top_k, model.example_keys,
                                 model.h, model.site_order, model.deformation_order, model.descriptor, info, extra)
        return self

    def _check_fitted(self):
        if not hasattr(self, "model_"):
            raise NotFittedError("KernelWidths: not fitted yet; call fit(database) first")


def _truncation_error(model: BlendModel, examples: ExampleSet) -> float:
    """RMS of (top-k blend - full blend) at the examples' own keys."""
    if model.top_k is None or model.top_k >= model.n:
        return 0.0
    beta = model.weights(examples.site, examples.deformation)  # (N, N)
    full = beta @ model._flat
    total = 0.0
    for i in range(model.n):
        total += float(np.sum((model.blend_stamp(beta[i])[0].ravel() - full[i]) ** 2))
    return float(np.sqrt(total / max(1, examples.masks.sum())))
