"""Leave-one-out cross-validation of the blend on a grid of kernel widths (docs/METHOD.md §10).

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
:func:`loo_surface` also measures the top-k **truncation** error at the examples' own keys
(what :class:`~ddenrich.runtime.KernelWidths` adds for ``score="runtime"``).
"""

from __future__ import annotations

import contextlib

import numpy as np

from ddenrich.descriptors import as_positive_float

from ._errors import EmptyExampleSetError, SingularKernelError
from ._examples import ExampleSet
from ._kernel import DEFAULT_KERNEL, KERNELS, METRICS, ExampleKeys, log_weights, normalized, width_coefficient
from ._load import DEFAULT_LOAD_SCALE_MAX, LOAD_SCALINGS, loo_load_scales, scale_limit
from ._model import BLENDS, TIE_TOLERANCE, BlendModel, _check_choice
from ._spectrum import KernelSpectrum, check_amplification, compress_rows, stable_regularization, stamp_scale

__all__ = ["loo_errors", "loo_surface", "loo_residuals", "MaskedResiduals", "CV_MODES", "Holdout",
           "holdout_for"]

#: What cross-validation holds out: one example ("example", leave-one-out) or every example
#: of its acquisition point ("point", leave-one-point-out: docs/METHOD.md §10.4).
CV_MODES = ("example", "point")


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


class Holdout:
    """What cross-validation leaves out with each example: itself (``groups`` None) or every
    example of its acquisition point. Built once per fit; every grid point reuses it.

    Attributes
    ----------
    groups : ndarray of int, shape (N,), or None
    mask : ndarray of bool, shape (N, N), or None
        ``mask[i, j]``: example j is left out when i is predicted (None: the diagonal).
    members : list of ndarray
        The example indices of every group (empty for leave-one-out).
    """

    def __init__(self, groups: np.ndarray | None):
        self.groups = groups
        if groups is None:
            self.mask, self.members = None, []
            return
        self.mask = groups[:, None] == groups[None, :]
        order = np.argsort(groups, kind="stable")
        self.members = np.split(order, np.flatnonzero(np.diff(groups[order])) + 1)

    def rest(self, i: int, n: int) -> np.ndarray:
        """The examples left to predict example i from (boolean, shape (N,))."""
        return np.arange(n) != i if self.mask is None else ~self.mask[i]


def _residual_matrix(drho2, du2, a_rho, a_u, blend, lam, guard: _Guard | None = None,
                     top_k: int | None = None, holdout: Holdout | None = None, scaling: tuple | None = None):
    """B with ``LOO residuals = B Psi`` (rbf: Rippa; shepard: I - W), or None if singular.

    scaling : (norms (N,), s_max) or None
        The load scaling (:mod:`ddenrich.runtime._load`): each held-out prediction P_i is
        multiplied by ``s_i = clip(|mu_i| / m_i, 0, s_max)``, m_i the mean |mu_j| of the
        examples it is predicted from, weighted by the row of the kernel that predicts it
        (shepard: W; rbf: Phi without the held-out entries), so ``B = I - diag(s) (I - B0)``;
        the truncation term is scaled by the s of the examples' own full rows.

    holdout with groups: hold out every example of the held-out one's group
    (leave-one-point-out): shepard drops the group's weights from W's row; rbf uses the block
    form of Rippa's identity, ``E_G = ((A^-1)_GG)^-1 (A^-1 Psi)_G`` (the Schur complement of
    the others), which for one-example groups is ``C_i / (A^-1)_ii``.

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
        if holdout is None or holdout.mask is None:
            np.fill_diagonal(logphi, -np.inf)  # N >= 2: every row keeps a finite entry
        else:  # >= 2 groups: every row keeps a finite entry
            logphi[holdout.mask] = -np.inf
        W = normalized(logphi)
        if scaling is not None:
            s = loo_load_scales(W, *scaling)
            W *= s[:, None]
            T = None if T is None else T * loo_load_scales(phi, *scaling)[:, None]
        B = -W
        B[np.diag_indices(n)] += 1.0
        return B, lam, 1.0, 1.0, T  # I - W
    phi = np.exp(logphi)
    spectrum = KernelSpectrum(phi)
    amp = requested = float("nan")
    if guard is not None:
        lam, amp, requested = stable_regularization(spectrum, spectrum.V.T @ guard.compressed, guard.scale,
                                                    lam, guard.bound)
    if spectrum.singular(lam):
        return None, lam, float("inf"), float("inf"), None
    Ainv = spectrum.inverse(lam)
    d = np.diag(Ainv).copy()
    if np.any(np.abs(d) <= np.finfo(float).tiny) or not np.isfinite(Ainv).all():
        return None, lam, float("inf"), float("inf"), None
    M = truncation_matrix(phi, top_k)
    T = None if M is None else M @ Ainv
    if holdout is None or holdout.mask is None:
        B = Ainv / d[:, None]
    else:
        B = np.empty_like(Ainv)
        for members in holdout.members:
            block = Ainv[np.ix_(members, members)]
            try:
                B[members] = np.linalg.solve(block, Ainv[members])
            except np.linalg.LinAlgError:
                return None, lam, float("inf"), float("inf"), None
        if not np.isfinite(B).all():
            return None, lam, float("inf"), float("inf"), None
    if scaling is not None:
        rows = phi.copy()
        rows[np.eye(n, dtype=bool) if holdout is None or holdout.mask is None else holdout.mask] = 0.0
        s = loo_load_scales(rows, *scaling)
        B = np.eye(n) - s[:, None] * (np.eye(n) - B)
        T = None if T is None else T * loo_load_scales(phi, *scaling)[:, None]
    return B, lam, amp, requested, T


def holdout_for(examples: ExampleSet, cv: str) -> Holdout:
    """What the cross-validation holds out together: each example alone for "example"
    (leave-one-out), every example of its acquisition point for "point" (the same as
    leave-one-out where every example is its own point).

    Raises
    ------
    ValueError
        cv "point" with every example at one acquisition point (nothing would be left to
        predict from).
    """
    _check_choice(cv, CV_MODES, "cv")
    if cv == "example" or examples.groups is None or examples.n_groups == examples.n:
        return Holdout(None)
    if examples.n_groups < 2:
        raise ValueError("cv: 'point' holds out every example of an acquisition point and needs examples at "
                         f"2 or more points, got {examples.n} examples at 1; use cv='example'")
    return Holdout(np.asarray(examples.groups))


def loo_residuals(examples: ExampleSet, sigma_rho: float, sigma_u: float, *, blend: str = "rbf",
                  metric: str = "ncc", regularization: float = 1e-8, method: str = "rippa",
                  kernel: str = DEFAULT_KERNEL, max_amplification: float | None = None,
                  cv: str = "example", load_scaling: str = "none",
                  load_scale_max: float = DEFAULT_LOAD_SCALE_MAX) -> np.ndarray:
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
    cv : {"example", "point"}, default "example"
        Hold out one example, or every example of its acquisition point
        (``examples.groups``; :func:`holdout_for`).
    load_scaling, load_scale_max
        The run-time load scaling of the prediction (:meth:`BlendModel.load_scale`).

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
    holdout = holdout_for(examples, cv)
    lam = as_positive_float(regularization, "regularization", allow_zero=True)
    guard = _Guard(examples.stamps, check_amplification(max_amplification)) if blend == "rbf" else None
    Y = examples.stamps.reshape(n, -1)
    keys = ExampleKeys.build(examples.site, examples.deformation, metric, kernel)
    drho2, du2 = keys.pairwise_sq_distances()
    scaling = _scaling(keys, load_scaling, load_scale_max)
    B, lam, _, _, _ = _residual_matrix(drho2, du2, width_coefficient(sigma_rho), width_coefficient(sigma_u),
                                       blend, lam, guard, holdout=holdout, scaling=scaling)
    if method == "rippa":
        if B is None:
            raise SingularKernelError("regularization: Phi + lambda I is singular at "
                                      f"sigma_rho={sigma_rho:g}, sigma_u={sigma_u:g}")
        E = (B @ Y).reshape(examples.stamps.shape)
    else:
        E = np.empty_like(examples.stamps)
        moving = keys.dkeys.norm[~keys.dkeys.small]  # the whole set's load floor, as the closed form's
        floor = float(moving.min()) if moving.size else 0.0
        for i in range(n):
            rest = holdout.rest(i, n)
            model = BlendModel.fit(examples.subset(rest), sigma_rho, sigma_u, blend=blend, metric=metric,
                                   regularization=lam, top_k=None, kernel=kernel, load_scaling=load_scaling,
                                   load_scale_max=load_scale_max, load_floor=floor)
            beta, scale = model.scaled_weights(examples.site[i], examples.deformation[i])
            E[i] = examples.stamps[i] - scale * model.blend_stamp(beta)[0]
    return np.where(examples.masks[..., None], E, 0.0)


def loo_errors(examples: ExampleSet, grid_rho, grid_u, *, blend: str = "rbf", metric: str = "ncc",
               regularization: float = 1e-8, method: str = "rippa", kernel: str = DEFAULT_KERNEL,
               max_amplification: float | None = None, cv: str = "example", load_scaling: str = "none",
               load_scale_max: float = DEFAULT_LOAD_SCALE_MAX) -> np.ndarray:
    """The masked leave-one-out RMS stamp error on a grid of kernel widths.

    Parameters
    ----------
    examples : ExampleSet
        N >= 2 examples.
    grid_rho : array_like of shape (A,)
    grid_u : array_like of shape (B,)
    blend, metric, regularization, method, kernel, max_amplification, cv, load_scaling, load_scale_max
        As in :func:`loo_residuals` (the guard acts per grid point).

    Returns
    -------
    ndarray of shape (A, B)
        ``errors[a, b]`` at ``(grid_rho[a], grid_u[b])``; ``inf`` where the system is
        singular (never NaN).
    """
    return loo_surface(examples, grid_rho, grid_u, blend=blend, metric=metric, regularization=regularization,
                       method=method, kernel=kernel, max_amplification=max_amplification, cv=cv,
                       load_scaling=load_scaling, load_scale_max=load_scale_max)["errors"]


def loo_surface(examples: ExampleSet, grid_rho, grid_u, *, blend: str = "rbf", metric: str = "ncc",
                regularization: float = 1e-8, method: str = "rippa", kernel: str = DEFAULT_KERNEL,
                max_amplification: float | None = None, top_k: int | None = None, cv: str = "example",
                load_scaling: str = "none", load_scale_max: float = DEFAULT_LOAD_SCALE_MAX) -> dict:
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
    holdout = holdout_for(examples, cv)
    grid_rho = np.asarray(grid_rho, dtype=np.float64)
    grid_u = np.asarray(grid_u, dtype=np.float64)
    shape = (grid_rho.size, grid_u.size)
    out = {"errors": np.full(shape, np.inf), "regularization": np.full(shape, lam),
           "amplification": np.full(shape, np.inf), "amplification_requested": np.full(shape, np.inf),
           "truncation": np.zeros(shape)}
    keys = ExampleKeys.build(examples.site, examples.deformation, metric, kernel)
    drho2, du2 = keys.pairwise_sq_distances()
    scaling = _scaling(keys, load_scaling, load_scale_max)
    guard = _Guard(examples.stamps, bound) if blend == "rbf" else None
    counts = examples.masks.sum()
    with _small_matrix_blas(examples.n):
        res = MaskedResiduals(examples.stamps, examples.masks) if method == "rippa" else None
        res_t = res if res is not None else MaskedResiduals(examples.stamps, examples.masks)
        for a, sr in enumerate(grid_rho):
            for b, su in enumerate(grid_u):
                B, used, amp, requested, T = _residual_matrix(drho2, du2, width_coefficient(sr),
                                                              width_coefficient(su), blend, lam, guard, top_k,
                                                              holdout, scaling)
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
                                          method="brute", kernel=kernel, cv=cv, load_scaling=load_scaling,
                                          load_scale_max=load_scale_max)
                    except SingularKernelError:
                        continue
                    v = np.sqrt((E * E).sum() / counts) if counts else 0.0
                out["errors"][a, b] = v if np.isfinite(v) else np.inf
    return out


def _scaling(keys: ExampleKeys, mode: str, scale_max: float) -> tuple | None:
    """(norms, s_max) of the load scaling for :func:`_residual_matrix`, None for "none"."""
    _check_choice(mode, LOAD_SCALINGS, "load_scaling")
    limit = scale_limit(mode, scale_max)
    return None if limit is None else (keys.dkeys.norm, limit)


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
