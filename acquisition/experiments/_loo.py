"""Leave-one-out error against the number of examples (the curve of paper Fig. 7).

:func:`default_sizes` log-spaced subset sizes; :func:`draw_subsets` random subsets of
examples (or of whole groups, e.g. every example of a contact point), the same for every
model compared; :func:`loo_curve` the leave-one-out RMS error at the LOO-optimal widths
(``KernelWidths(score="loo")``) of every subset; :func:`elbow` the kneedle elbow of a
decreasing curve.
"""

from __future__ import annotations

import time

import numpy as np

from ddenrich.runtime import KernelWidths, SingularKernelError

__all__ = ["default_sizes", "draw_subsets", "loo_curve", "elbow"]


def default_sizes(n: int, count: int = 16) -> list[int]:
    """About ``count`` log-spaced integers from 2 to n (both included); none for n < 2."""
    if n < 2:
        return []
    return sorted({int(v) for v in np.round(np.geomspace(2, n, count))} | {2, n})


def draw_subsets(n: int, sizes, draws: int, rng, *, groups=None) -> dict:
    """Random subsets of ``range(n)`` per size, the same for every variant.

    Parameters
    ----------
    n : int
    sizes : sequence of int
        Sizes N (with ``groups``: numbers of groups).
    draws : int
        Subsets per size; a size equal to n (or all groups) gets one.
    groups : ndarray of int, shape (n,), optional
        Draw whole groups (e.g. all examples of a contact point) instead of single examples.

    Returns
    -------
    dict of int to list of ndarray
        Subset size (number of examples) -> index arrays (sorted). With groups several
        group counts may give the same size; their draws are pooled.
    """
    out: dict = {}
    if groups is None:
        for N in sizes:
            N = int(min(N, n))
            k = 1 if N == n else draws
            out.setdefault(N, []).extend(np.sort(rng.choice(n, N, replace=False)) for _ in range(k))
        return out
    labels = np.unique(groups)
    for g in sizes:
        g = int(min(g, len(labels)))
        k = 1 if g == len(labels) else draws
        for _ in range(k):
            chosen = rng.choice(labels, g, replace=False)
            idx = np.flatnonzero(np.isin(groups, chosen))
            if len(idx) >= 2:
                out.setdefault(len(idx), []).append(idx)
    return dict(sorted(out.items()))


def loo_curve(examples, subsets: dict, *, metric: str, blend: str, fit: dict) -> dict:
    """Leave-one-out error at the LOO-optimal widths for every subset.

    Parameters
    ----------
    examples : ExampleSet
    subsets : dict of int to list of ndarray
        From :func:`draw_subsets`.
    metric, blend : str
    fit : dict
        ``KernelWidths`` keywords (regularization, sigma_rho, sigma_u, grid, kernel, ...).

    Returns
    -------
    dict
        ``sizes`` (S,); ``errors``, ``sigma_rho``, ``sigma_u``, ``seconds``, ``edge``: lists
        (per size) of per-draw values; inf where every grid point was singular.
    """
    out = {"sizes": [], "errors": [], "sigma_rho": [], "sigma_u": [], "seconds": [], "edge": []}
    for N, draws in subsets.items():
        errs, sr, su, secs, edge = [], [], [], [], []
        for idx in draws:
            kw = KernelWidths(metric=metric, blend=blend, top_k=None, score="loo", **fit)
            t0 = time.perf_counter()
            try:
                kw.fit(examples.subset(idx))
            except SingularKernelError:
                errs.append(float("inf"))
                sr.append(float("nan"))
                su.append(float("nan"))
                edge.append(False)
            else:
                errs.append(float(kw.loo_error_))
                sr.append(float(kw.sigma_rho_))
                su.append(float(kw.sigma_u_))
                edge.append(bool(kw.at_grid_edge_))
            secs.append(time.perf_counter() - t0)
        out["sizes"].append(int(N))
        out["errors"].append(errs)
        out["sigma_rho"].append(sr)
        out["sigma_u"].append(su)
        out["seconds"].append(secs)
        out["edge"].append(edge)
    return out


def elbow(sizes, errors) -> int | None:
    """The elbow (kneedle) of a decreasing curve: the N farthest below the chord.

    Both axes are normalised to [0, 1] (N from first to last, the error from its minimum to
    the first value); the elbow maximises ``(1 - x) - y``. None when the curve does not
    decrease (last value >= first), has fewer than 3 points, or no point lies below the
    chord.
    """
    x = np.asarray(sizes, dtype=float)
    y = np.asarray(errors, dtype=float)
    ok = np.isfinite(y)
    x, y = x[ok], y[ok]
    if len(x) < 3 or not y[-1] < y[0]:
        return None
    xn = (x - x[0]) / (x[-1] - x[0])
    yn = (y - y.min()) / (y[0] - y.min())
    below = (1.0 - xn) - yn
    k = int(np.argmax(below))
    return int(x[k]) if 0 < k < len(x) - 1 and below[k] > 1e-9 else None
