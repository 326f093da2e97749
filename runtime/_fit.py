"""Kernel widths by leave-one-out cross-validation (docs/METHOD.md §10): :class:`KernelWidths`.

``KernelWidths.fit`` scores every (sigma_rho, sigma_u) of a log grid with the leave-one-out
error of :func:`~ddenrich.runtime._loo.loo_surface` (Rippa's closed form or brute force, the
stability guard per grid point), chooses the widths by that error **plus** the top-k
truncation error at the examples' own keys (``score="runtime"``, docs/METHOD.md §10.3), i.e.
by what the run-time blend computes, and folds the model there; ``save`` stores it.
"""

from __future__ import annotations

import warnings

import numpy as np

from ddenrich.database import ExampleDatabase
from ddenrich.descriptors import as_positive_float

from ._errors import NotFittedError, SingularKernelError, StaleModelError
from ._examples import ExampleSet
from ._kernel import DEFAULT_KERNEL, KERNELS, METRICS
from ._load import DEFAULT_LOAD_SCALE_MAX, LOAD_SCALINGS
from ._loo import CV_MODES, _at_least_two, loo_surface
from ._model import BLENDS, BlendModel, _check_choice, _check_top_k
from ._spectrum import DEFAULT_MAX_AMPLIFICATION, check_amplification

__all__ = ["KernelWidths", "SCORES"]

#: What KernelWidths chooses the widths by (KernelWidths ``score``).
SCORES = ("runtime", "loo")


def _grid(value, name) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a range [min, max] of two positive numbers, got "
                         f"{value!r}") from None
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
    cv : {"example", "point"}, default "example"
        What the cross-validation holds out: one example (leave-one-out), or every example
        of its acquisition point (leave-one-point-out; the examples' ``groups``, read from
        the database). "point" scores the widths the way the runtime meets contacts, at
        points no example was acquired at: leave-one-out keeps the held-out example's
        neighbours in load at the same point, and with a dense load series it rewards
        widths too narrow to transfer (docs/METHOD.md §10.4).
    max_amplification : float or None, default 100
        Stability guard (rbf): at every grid point lambda is raised (on a log ladder) until
        the largest folded coefficient stamp is at most this many times the largest example
        stamp (:func:`~ddenrich.runtime._spectrum.stable_regularization`), and the
        leave-one-out error is scored with that lambda; so the chosen model's coefficients
        are bounded, and queries between near-duplicate keys (where huge opposite
        coefficients would not cancel) or a top-k blend that keeps only some of them cannot
        explode. None: no guard.
    load_scaling : {"none", "below", "linear"}, default "none"
        How the blended detail follows the query's load (:meth:`BlendModel.load_scale`,
        docs/METHOD.md §7.7); the cross-validation predicts with it.
    load_scale_max : float, default 1.5
        The largest factor of "linear".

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
                 max_amplification=DEFAULT_MAX_AMPLIFICATION, score="runtime", cv="example",
                 load_scaling="none", load_scale_max=DEFAULT_LOAD_SCALE_MAX):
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
        self.cv = cv
        self.load_scaling = load_scaling
        self.load_scale_max = load_scale_max

    def get_params(self) -> dict:
        """The constructor's keyword arguments (scikit-learn style)."""
        return {k: getattr(self, k) for k in ("metric", "blend", "regularization", "sigma_rho", "sigma_u",
                                              "grid", "top_k", "method", "kernel", "max_amplification",
                                              "score", "cv", "load_scaling", "load_scale_max")}

    def __repr__(self) -> str:
        return f"KernelWidths({', '.join(f'{k}={v!r}' for k, v in self.get_params().items())})"

    def _validated(self) -> dict:
        _check_choice(self.metric, METRICS, "metric")
        _check_choice(self.blend, BLENDS, "blend")
        _check_choice(self.method, ("rippa", "brute"), "method")
        _check_choice(self.kernel, KERNELS, "kernel")
        _check_choice(self.score, SCORES, "score")
        _check_choice(self.cv, CV_MODES, "cv")
        _check_choice(self.load_scaling, LOAD_SCALINGS, "load_scaling")
        lam = as_positive_float(self.regularization, "regularization", allow_zero=True)
        if (isinstance(self.grid, (bool, np.bool_)) or not isinstance(self.grid, (int, np.integer))
            or self.grid < 1):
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
            raise StaleModelError(f"database {str(db.path)!r}: expected the {len(fitted)} 'ok' examples the "
                                  f"model was fitted to, got {len(ok)} ({len(ok - fitted)} not fitted, "
                                  f"{len(fitted - ok)} gone); fit it again")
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
                              max_amplification=bound, top_k=params["top_k"], cv=self.cv,
                              load_scaling=self.load_scaling, load_scale_max=self.load_scale_max)
        errors = surface["errors"]
        scores = errors + surface["truncation"] if self.score == "runtime" else errors
        finite = np.isfinite(scores)
        if not finite.any():
            raise SingularKernelError("regularization: Phi + lambda I is singular on the whole grid (lambda "
                                      f"= {params['lam']:g}); expected regularization > 0 or distinct "
                                      "examples")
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
                               regularization=self.regularization_, top_k=params["top_k"], kernel=self.kernel,
                               load_scaling=self.load_scaling, load_scale_max=self.load_scale_max)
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
                     "regularization_raised_points": int(raised.sum()), "score": self.score, "cv": self.cv,
                     "cv_points": int(examples.n_groups),
                     "truncation_error": float(self.truncation_errors_[a, b])})
        extra = {**model.extra, "loo_errors": errors, "grid_rho": grid_rho, "grid_u": grid_u,
                 "truncation_errors": np.where(np.isfinite(self.truncation_errors_), self.truncation_errors_,
                                               -1.0),
                 "regularization_grid": self.regularization_grid_,
                 "amplification_grid": np.where(np.isfinite(self.amplification_grid_),
                                                self.amplification_grid_, -1.0),
                 "amplification_requested_grid": np.where(np.isfinite(self.amplification_requested_grid_),
                                                          self.amplification_requested_grid_, -1.0)}
        self.model_ = model.with_settings(info=info, extra=extra)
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
