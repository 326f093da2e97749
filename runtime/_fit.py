"""Kernel widths by leave-one-out cross-validation (docs/METHOD.md §10).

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

Two additions to plain leave-one-out (docs/METHOD.md §7.3, §10.3): the **stability guard**
(``max_amplification``) raises lambda per grid point until the folded coefficient stamps are
at most that many times the largest example stamp (both methods then use that lambda), and
the widths are chosen by the leave-one-out error **plus** the top-k truncation error at the
examples' own keys (``score="runtime"``), i.e. by what the run-time blend computes.
"""

from __future__ import annotations

import contextlib
import warnings

import numpy as np

from ddenrich.database import ExampleDatabase

from ._errors import EmptyExampleSetError, NotFittedError, SingularKernelError, StaleModelError, as_positive_float
from ._examples import ExampleSet
from ._kernel import DEFAULT_KERNEL, KERNELS, METRICS, ExampleKeys, log_weights, normalized, width_coefficient
from ._model import (
    BLENDS,
    TIE_TOLERANCE,
    DEFAULT_MAX_AMPLIFICATION,
    BlendModel,
    KernelSpectrum,
    _check_choice,
    _check_top_k,
    check_amplification,
    compress_rows,
    stable_regularization,
    stamp_scale,
)

__all__ = ["KernelWidths", "loo_errors", "loo_surface", "loo_residuals", "MaskedResiduals", "SCORES"]

#: What KernelWidths chooses the widths by (KernelWidths ``score``).
SCORES = ("runtime", "loo")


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


class _Guard:
    """What the stability guard needs of the stamps: the row-compressed Psi and its scale."""

    def __init__(self, stamps: np.ndarray, bound: float | None):
        self.bound = bound
        n = stamps.shape[0]
        self.compressed = compress_rows(stamps.reshape(n, -1))
        self.scale = stamp_scale(stamps)


def truncation_matrix(phi: np.ndarray, top_k: int | None) -> np.ndarray | None:
    """M with ``M_ij = Phi_ij`` for the weights a top-k blend at example i's own key drops
    (the run-time selection: below the k-th largest of row i, ties within 1e-6 kept), else 0;
    None when nothing is dropped (top_k None or >= N)."""
    n = phi.shape[0]
    if top_k is None or top_k >= n:
        return None
    kth = np.partition(phi, n - top_k, axis=1)[:, n - top_k]
    return np.where(phi < (kth * (1.0 - TIE_TOLERANCE))[:, None], phi, 0.0)


def _residual_matrix(drho2, du2, a_rho, a_u, blend, lam, guard: _Guard | None = None, top_k: int | None = None):
    """B with ``LOO residuals = B Psi`` (rbf: Rippa; shepard: I - W), or None if singular.

    Returns
    -------
    B : ndarray of shape (N, N) or None
    lam_used : float
        lambda after the stability guard (:func:`stable_regularization`; rbf only).
    amplification : float
        Of the fold at lam_used (1 for shepard).
    requested : float
        Of the fold at the requested lambda.
    T : ndarray of shape (N, N) or None
        ``Psi_top-k(key_i) - Psi_full(key_i) = -(T Psi)_i``: what the run-time top-k blend
        drops at the examples' own keys (None: nothing dropped).
    """
    n = drho2.shape[0]
    logphi = log_weights(drho2, du2, a_rho, a_u)
    if blend == "shepard":
        phi = np.exp(logphi)
        M = truncation_matrix(phi, top_k)
        # the run-time shepard weights are normalised over all N, then truncated
        T = None if M is None else M / phi.sum(axis=1, keepdims=True)
        np.fill_diagonal(logphi, -np.inf)  # N >= 2: every row keeps a finite entry
        W = -normalized(logphi)
        W[np.diag_indices(n)] += 1.0
        return W, lam, 1.0, 1.0, T  # I - W
    phi = np.exp(logphi)
    spectrum = KernelSpectrum(phi)
    amp = requested = float("nan")
    if guard is not None:
        lam, amp, requested = stable_regularization(spectrum, spectrum.V.T @ guard.compressed, guard.scale, lam,
                                                    guard.bound)
    if spectrum.singular(lam):
        return None, lam, float("inf"), float("inf"), None
    Ainv = spectrum.inverse(lam)
    d = np.diag(Ainv).copy()
    if np.any(np.abs(d) <= np.finfo(float).tiny) or not np.isfinite(Ainv).all():
        return None, lam, float("inf"), float("inf"), None
    M = truncation_matrix(phi, top_k)
    return Ainv / d[:, None], lam, amp, requested, (None if M is None else M @ Ainv)


def loo_residuals(examples: ExampleSet, sigma_rho: float, sigma_u: float, *, blend: str = "rbf",
                  metric: str = "ncc", regularization: float = 1e-8, method: str = "rippa",
                  kernel: str = DEFAULT_KERNEL, max_amplification: float | None = None) -> np.ndarray:
    """Leave-one-out residual stamps ``Psi_i - Psi^(-i)(key_i)`` (masked).

    Parameters
    ----------
    examples : ExampleSet
        N >= 2 examples.
    sigma_rho, sigma_u : float
    blend, metric, regularization, kernel
        As in :class:`KernelWidths`.
    method : {"rippa", "brute"}
        "rippa": the closed form (rbf) / the I - W form (shepard); "brute": refit the
        model without each example and query it at that example's keys.
    max_amplification : float or None, default None
        The stability guard (rbf): lambda is first raised on the whole set until the
        fold's amplification is at most this (:func:`stable_regularization`); both methods
        then use that lambda. None: lambda as given.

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
    _check_choice(kernel, KERNELS, "kernel")
    n = _at_least_two(examples)
    lam = as_positive_float(regularization, "regularization", allow_zero=True)
    guard = _Guard(examples.stamps, check_amplification(max_amplification)) if blend == "rbf" else None
    Y = examples.stamps.reshape(n, -1)
    keys = ExampleKeys.build(examples.site, examples.deformation, metric, kernel)
    drho2, du2 = keys.pairwise_sq_distances()
    B, lam, _, _, _ = _residual_matrix(drho2, du2, width_coefficient(sigma_rho), width_coefficient(sigma_u), blend,
                                    lam, guard)
    if method == "rippa":
        if B is None:
            raise SingularKernelError(f"regularization: Phi + lambda I is singular at sigma_rho={sigma_rho:g}, "
                                      f"sigma_u={sigma_u:g}")
        E = (B @ Y).reshape(examples.stamps.shape)
    else:
        E = np.empty_like(examples.stamps)
        for i in range(n):
            rest = np.arange(n) != i
            model = BlendModel.fit(examples.subset(rest), sigma_rho, sigma_u, blend=blend, metric=metric,
                                   regularization=lam, top_k=None, kernel=kernel)
            beta = model.weights(examples.site[i], examples.deformation[i])
            E[i] = examples.stamps[i] - model.blend_stamp(beta)[0]
    return np.where(examples.masks[..., None], E, 0.0)


def loo_errors(examples: ExampleSet, grid_rho, grid_u, *, blend: str = "rbf", metric: str = "ncc",
               regularization: float = 1e-8, method: str = "rippa", kernel: str = DEFAULT_KERNEL,
               max_amplification: float | None = None) -> np.ndarray:
    """The masked leave-one-out RMS stamp error on a grid of kernel widths.

    Parameters
    ----------
    examples : ExampleSet
        N >= 2 examples.
    grid_rho : array_like of shape (A,)
    grid_u : array_like of shape (B,)
    blend, metric, regularization, method, kernel, max_amplification
        As in :func:`loo_residuals` (the guard acts per grid point).

    Returns
    -------
    ndarray of shape (A, B)
        ``errors[a, b]`` at ``(grid_rho[a], grid_u[b])``; ``inf`` where the system is
        singular (never NaN).
    """
    return loo_surface(examples, grid_rho, grid_u, blend=blend, metric=metric, regularization=regularization,
                       method=method, kernel=kernel, max_amplification=max_amplification)["errors"]


def loo_surface(examples: ExampleSet, grid_rho, grid_u, *, blend: str = "rbf", metric: str = "ncc",
                regularization: float = 1e-8, method: str = "rippa", kernel: str = DEFAULT_KERNEL,
                max_amplification: float | None = None, top_k: int | None = None) -> dict:
    """:func:`loo_errors` with the stability guard's record per grid point.

    top_k : int or None
        Also measure ``truncation``: the masked RMS of (top-k blend - full blend) at the
        examples' own keys, what the run-time truncation to the k largest weights costs
        (0 when top_k is None or >= N).

    Returns
    -------
    dict of ndarray of shape (A, B)
        ``errors``; ``truncation``; ``regularization`` (the lambda used, raised by the
        guard where needed); ``amplification`` (of the fold at that lambda) and
        ``amplification_requested`` (at the requested lambda; inf where singular).
    """
    _check_choice(blend, BLENDS, "blend")
    _check_choice(metric, METRICS, "metric")
    _check_choice(method, ("rippa", "brute"), "method")
    _check_choice(kernel, KERNELS, "kernel")
    lam = as_positive_float(regularization, "regularization", allow_zero=True)
    bound = check_amplification(max_amplification) if blend == "rbf" else None
    _at_least_two(examples)
    grid_rho = np.asarray(grid_rho, dtype=np.float64)
    grid_u = np.asarray(grid_u, dtype=np.float64)
    shape = (grid_rho.size, grid_u.size)
    out = {"errors": np.full(shape, np.inf), "regularization": np.full(shape, lam),
           "amplification": np.full(shape, np.inf), "amplification_requested": np.full(shape, np.inf),
           "truncation": np.zeros(shape)}
    keys = ExampleKeys.build(examples.site, examples.deformation, metric, kernel)
    drho2, du2 = keys.pairwise_sq_distances()
    guard = _Guard(examples.stamps, bound) if blend == "rbf" else None
    counts = examples.masks.sum()
    with _small_matrix_blas(examples.n):
        res = MaskedResiduals(examples.stamps, examples.masks) if method == "rippa" else None
        res_t = res if res is not None else MaskedResiduals(examples.stamps, examples.masks)
        for a, sr in enumerate(grid_rho):
            for b, su in enumerate(grid_u):
                B, used, amp, requested, T = _residual_matrix(drho2, du2, width_coefficient(sr),
                                                              width_coefficient(su), blend, lam, guard, top_k)
                out["regularization"][a, b] = used
                out["amplification"][a, b] = amp
                out["amplification_requested"][a, b] = requested
                if B is None:
                    continue
                if T is not None:
                    t = res_t.rms(T)
                    out["truncation"][a, b] = t if np.isfinite(t) else np.inf
                if method == "rippa":
                    v = res.rms(B)
                else:
                    try:
                        E = loo_residuals(examples, sr, su, blend=blend, metric=metric, regularization=used,
                                          method="brute", kernel=kernel)
                    except SingularKernelError:
                        continue
                    v = np.sqrt((E * E).sum() / counts) if counts else 0.0
                out["errors"][a, b] = v if np.isfinite(v) else np.inf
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
    """Choose the kernel widths (sigma_rho, sigma_u) of the blending kernel by leave-one-out.

    scikit-learn contract: ``__init__`` only stores its keyword arguments (the keys and
    defaults of the scene config's ``[fit]`` table, plus ``kernel``, ``max_amplification``
    and ``score``, which have no [fit] key); :meth:`fit` validates them, scores the
    leave-one-out error on a log grid, folds the model at the chosen point and returns
    ``self``, writing nothing; :meth:`save` stores the fitted model in a database::

        KernelWidths(grid=25).fit(db).save(db)

    Parameters
    ----------
    metric : {"ncc", "ncc+magnitude"}, default "ncc"
        Deformation distance (docs/METHOD.md §6.1).
    blend : {"rbf", "shepard"}, default "rbf"
    regularization : float, default 1e-8
        lambda >= 0 of ``Phi + lambda I`` (the smallest used; see ``max_amplification``).
    sigma_rho, sigma_u : (float, float), default (1e-3, 10)
        Ranges of the log grid.
    grid : int, default 25
        Grid points per width (``numpy.geomspace``).
    top_k : int or None, default 8
        Run-time blend over the k largest weights (not used by the cross-validation).
    method : {"rippa", "brute"}, default "rippa"
        Closed-form or brute-force leave-one-out (the latter is O(N) times slower; a check).
    kernel : {"chordal", "paper"}, default "chordal"
        The positive definite kernel (Gaussian of the chordal distance of the unit
        deformation descriptors, d_k^2 = 2 d_u) or eq. (15) as printed (not positive
        definite; for the experiments). docs/METHOD.md §6.2.
    score : {"runtime", "loo"}, default "runtime"
        What the grid point is chosen by. "loo": the masked leave-one-out RMS error of the
        full blend (docs/METHOD.md §10.1). "runtime": that plus the masked RMS truncation error of
        the run-time top-k blend at the examples' own keys (``truncation_errors_``), so that
        the widths suit the blend the runtime computes: wide kernels couple every example,
        and dropping all but k of them is then far from the full blend (with top_k None or
        >= N both scores are the same).
    max_amplification : float or None, default 100
        Stability guard (rbf): at every grid point lambda is raised (on a log ladder) until
        the largest folded coefficient stamp is at most this many times the largest example
        stamp (:func:`~ddenrich.runtime._model.stable_regularization`), and the
        leave-one-out error is scored with that lambda; so the chosen model's coefficients
        are bounded, and queries between near-duplicate keys (where huge opposite
        coefficients would not cancel) or a top-k blend that keeps only some of them cannot
        explode. None: no guard.

    Attributes
    ----------
    sigma_rho_, sigma_u_ : float
        The widths with the smallest score (the first minimum in grid order; ``score``).
    loo_errors_ : ndarray of shape (grid, grid)
        The error surface, ``loo_errors_[a, b]`` at ``(grid_rho_[a], grid_u_[b])``; inf where
        ``Phi + lambda I`` is singular.
    loo_error_ : float
        The leave-one-out error at the chosen widths.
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
    truncation_errors_ : ndarray of shape (grid, grid)
        The masked RMS of (top-k blend - full blend) at the examples' keys per grid point.
    scores_ : ndarray of shape (grid, grid)
        What the choice minimised (``loo_errors_`` or ``loo_errors_ + truncation_errors_``).
    regularization_ : float
        The lambda the model was folded with (>= ``regularization``; raised by the guard).
    regularization_grid_ : ndarray of shape (grid, grid)
        The lambda used at every grid point.
    amplification_ : float
        ``max_j |C_j| / max_i |Psi_i|`` of the chosen model (1 for shepard).
    amplification_grid_, amplification_requested_grid_ : ndarray of shape (grid, grid)
        The amplification at every grid point with the lambda used / with the requested
        lambda (inf where singular).
    """

    def __init__(self, *, metric="ncc", blend="rbf", regularization=1e-8, sigma_rho=(1e-3, 1e1),
                 sigma_u=(1e-3, 1e1), grid=25, top_k=8, method="rippa", kernel=DEFAULT_KERNEL,
                 max_amplification=DEFAULT_MAX_AMPLIFICATION, score="runtime"):
        self.metric = metric
        self.blend = blend
        self.regularization = regularization
        self.sigma_rho = sigma_rho
        self.sigma_u = sigma_u
        self.grid = grid
        self.top_k = top_k
        self.method = method
        self.kernel = kernel
        self.max_amplification = max_amplification
        self.score = score

    def get_params(self) -> dict:
        """The constructor's keyword arguments (scikit-learn style)."""
        return {k: getattr(self, k) for k in ("metric", "blend", "regularization", "sigma_rho", "sigma_u",
                                              "grid", "top_k", "method", "kernel", "max_amplification",
                                              "score")}

    def __repr__(self) -> str:
        return f"KernelWidths({', '.join(f'{k}={v!r}' for k, v in self.get_params().items())})"

    def _validated(self) -> dict:
        _check_choice(self.metric, METRICS, "metric")
        _check_choice(self.blend, BLENDS, "blend")
        _check_choice(self.method, ("rippa", "brute"), "method")
        _check_choice(self.kernel, KERNELS, "kernel")
        _check_choice(self.score, SCORES, "score")
        lam = as_positive_float(self.regularization, "regularization", allow_zero=True)
        if isinstance(self.grid, (bool, np.bool_)) or not isinstance(self.grid, (int, np.integer)) or self.grid < 1:
            raise ValueError(f"grid: expected an integer >= 1, got {self.grid!r}")
        return {"lam": lam, "rho": _grid(self.sigma_rho, "sigma_rho"), "u": _grid(self.sigma_u, "sigma_u"),
                "top_k": _check_top_k(self.top_k), "bound": check_amplification(self.max_amplification)}

    def fit(self, database, *, write: bool | None = None) -> "KernelWidths":
        """Learn the kernel widths from a database (or an :class:`ExampleSet`); stores nothing.

        Parameters
        ----------
        database : ExampleDatabase, str, os.PathLike or ExampleSet
            A database open in any mode, the path of one (opened read-only), or arrays.
        write : bool, optional
            Deprecated (a DeprecationWarning): ``True`` also stores the model, as
            ``fit(database).save(database)`` (ignored for an ExampleSet); ``False`` is what
            ``fit`` does anyway.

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
        if write is not None:
            warnings.warn("KernelWidths.fit(write=...) is deprecated: fit only learns; store the model with "
                          "KernelWidths.save(database), e.g. KernelWidths().fit(db).save(db)",
                          DeprecationWarning, stacklevel=2)
        params = self._validated()
        if isinstance(database, ExampleSet):
            return self._fit(database, params)

        if isinstance(database, ExampleDatabase):
            self._fit(ExampleSet.from_database(database), params)
        else:
            with ExampleDatabase.open(database, "r") as db:
                self._fit(ExampleSet.from_database(db), params)
        if write:
            self.save(database)
        return self

    def save(self, database) -> "KernelWidths":
        """Store the fitted model, the chosen widths and the error surface in a database.

        Parameters
        ----------
        database : ExampleDatabase or str or os.PathLike
            A database open for appending, or the path of one (opened for appending). Its
            usable ("ok") examples must be the ones fitted (``example_keys_``, plus the "ok"
            examples fit skipped for want of a stamp).

        Returns
        -------
        self

        Raises
        ------
        NotFittedError
            Before :meth:`fit`.
        StaleModelError
            The database's "ok" examples are not the ones the model was fitted to (examples
            were added or removed since, or the model was fitted to other examples); fit again.
        """
        self._check_fitted()

        if isinstance(database, ExampleDatabase):
            self._write_model(database)
        else:
            with ExampleDatabase.open(database, "a") as db:
                self._write_model(db)
        return self

    def _write_model(self, db) -> None:
        fitted = set(self.example_keys_) | set(self.model_.info.get("skipped", ()))
        ok = set(db.select("ok"))
        if ok != fitted:
            raise StaleModelError(f"database {str(db.path)!r}: expected the {len(fitted)} 'ok' examples the model was "
                                  f"fitted to, got {len(ok)} ({len(ok - fitted)} not fitted, {len(fitted - ok)} gone); "
                                  "fit it again")
        db.write_model(self.model_.to_arrays(), self.model_.attrs())

    def fit_arrays(self, site_vectors, deformation_vectors, stamps, masks=None, **kwargs) -> "KernelWidths":
        """Fit to arrays: ``ExampleSet.from_arrays(site_vectors, ..., **kwargs)``; returns self."""
        return self.fit(ExampleSet.from_arrays(site_vectors, deformation_vectors, stamps, masks, **kwargs))

    def _fit(self, examples: ExampleSet, params: dict) -> "KernelWidths":
        _at_least_two(examples)
        grid_rho = np.geomspace(*params["rho"], self.grid)
        grid_u = np.geomspace(*params["u"], self.grid)
        bound = params["bound"] if self.blend == "rbf" else None
        surface = loo_surface(examples, grid_rho, grid_u, blend=self.blend, metric=self.metric,
                              regularization=params["lam"], method=self.method, kernel=self.kernel,
                              max_amplification=bound, top_k=params["top_k"])
        errors = surface["errors"]
        scores = errors + surface["truncation"] if self.score == "runtime" else errors
        finite = np.isfinite(scores)
        if not finite.any():
            raise SingularKernelError(f"regularization: Phi + lambda I is singular on the whole grid "
                                      f"(lambda = {params['lam']:g}); expected regularization > 0 or distinct examples")
        a, b = np.unravel_index(np.argmin(np.where(finite, scores, np.inf)), scores.shape)
        self.grid_rho_, self.grid_u_, self.loo_errors_ = grid_rho, grid_u, errors
        self.truncation_errors_, self.scores_ = surface["truncation"], scores
        self.sigma_rho_, self.sigma_u_ = float(grid_rho[a]), float(grid_u[b])
        self.loo_error_ = float(errors[a, b])
        self.at_grid_edge_ = bool(self.grid > 1 and (a in (0, self.grid - 1) or b in (0, self.grid - 1)))
        self.regularization_grid_ = surface["regularization"]
        self.amplification_grid_ = surface["amplification"]
        self.amplification_requested_grid_ = surface["amplification_requested"]
        self.regularization_ = float(self.regularization_grid_[a, b])
        # Fold with the lambda the cross-validation used at the chosen point (the guard's).
        model = BlendModel.fit(examples, self.sigma_rho_, self.sigma_u_, blend=self.blend, metric=self.metric,
                               regularization=self.regularization_, top_k=params["top_k"], kernel=self.kernel)
        self.amplification_ = float(model.info.get("amplification", 1.0))
        self.top_k_error_ = _truncation_error(model, examples)
        self.n_examples_ = examples.n
        self.example_keys_ = tuple(examples.keys)
        info = dict(model.info)
        raised = self.regularization_grid_ > params["lam"]
        info.update({"loo_error": self.loo_error_, "at_grid_edge": self.at_grid_edge_,
                     "top_k_error": self.top_k_error_, "method": self.method,
                     "skipped": list(examples.skipped), "sigma_rho_range": list(params["rho"]),
                     "sigma_u_range": list(params["u"]), "regularization_requested": params["lam"],
                     "max_amplification": bound,
                     "amplification_requested": float(self.amplification_requested_grid_[a, b]),
                     "regularization_raised_points": int(raised.sum()), "score": self.score,
                     "truncation_error": float(self.truncation_errors_[a, b])})
        extra = {**model.extra, "loo_errors": errors, "grid_rho": grid_rho, "grid_u": grid_u,
                 "truncation_errors": np.where(np.isfinite(self.truncation_errors_), self.truncation_errors_, -1.0),
                 "regularization_grid": self.regularization_grid_,
                 "amplification_grid": np.where(np.isfinite(self.amplification_grid_), self.amplification_grid_, -1.0),
                 "amplification_requested_grid": np.where(np.isfinite(self.amplification_requested_grid_),
                                                          self.amplification_requested_grid_, -1.0)}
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
