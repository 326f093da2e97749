"""Stability probe ``kernel_widths``: sigma_rho and sigma_u over ten decades, both blends and metrics."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ddenrich.descriptors import deformation_descriptor, mesh_quadrature, site_descriptor, stamping_frame
from ddenrich.descriptors.synthetic import box_tet_mesh
from ddenrich.runtime import (  # the kernel matrix Phi itself
    BLENDS,
    METRICS,
    BlendModel,
    ExampleKeys,
    ExampleSet,
    SingularKernelError,
    log_weights,
    loo_errors,
    stamp_coordinates,
    width_coefficient,
)

from .._figures import figure, save
from .._runner import Context, Table
from .._stats import nan_count, pooled_rms
from ._probes import ProbeResult, StabilityParams, register_probe

__all__ = ["synthetic_examples", "probe_kernel_widths"]


def synthetic_examples(n: int = 12, *, resolution: int = 8, zero_deformation: bool = False,
                       duplicates: int = 0, seed: int = 0):
    """A small example set with real descriptors: Gaussian dents on the top face of a slab.

    The slab [0, 1] x [0, 1] x [-0.4, 0] (``box_tet_mesh``, 10 x 10 x 4 cells, h = 0.12).
    Example i presses at a random top-face vertex with a dent of depth 0.02, a random width
    in [0.06, 0.15] and a drag of random direction and size in [0, 0.02]; its site and
    deformation descriptors are written in its own stamping frame and its stamp is a
    smooth function of the width and the drag's size (ripples in the local frame), so
    that leave-one-out predictions are meaningful.

    Parameters
    ----------
    n : int
        Distinct examples (>= 3).
    resolution : int
        G of the stamps.
    zero_deformation : bool
        Every displacement is 0 (mu = 0: the rest-state limits of the distance).
    duplicates : int
        Append exact copies of the first ``duplicates`` examples.
    seed : int

    Returns
    -------
    examples : ExampleSet
        N = n + duplicates.
    queries : dict of str to (site (D_rho,), deformation (D_u,))
        "own" (example 0's keys), "between" (a new dent between examples 0 and 1) and
        "far" (the site vector shifted by 100, the deformation reversed).
    """
    rng = np.random.default_rng(seed)
    nodes, tets = box_tet_mesh([0.0, 0.0, -0.4], [1.0, 1.0, 0.0], (10, 10, 4))
    X, V, _ = mesh_quadrature(nodes, tets)
    h, R = 0.12, 0.3
    top = np.flatnonzero(np.isclose(nodes[:, 2], 0.0) & (nodes[:, 0] > 0.05) & (nodes[:, 0] < 0.95)
                         & (nodes[:, 1] > 0.05) & (nodes[:, 1] < 0.95))
    normal = np.array([0.0, 0.0, 1.0])
    phi = stamp_coordinates(R, resolution)
    PX, PY = np.meshgrid(phi, phi, indexing="ij")
    rr = np.sqrt(PX**2 + PY**2) / R
    env = np.clip(1.0 - rr, 0.0, None) ** 2

    def one(p, depth, width, drag):
        r = X - p
        g = np.exp(-(r[:, 0] ** 2 + r[:, 1] ** 2) / (2 * width**2)) * np.exp(r[:, 2] / (2 * width))
        u = np.zeros_like(X) if zero_deformation else g[:, None] * np.array([drag[0], drag[1], -depth])
        s = site_descriptor(X, V, p, h, order=3)
        m = deformation_descriptor(X, V, u, p, h, order=2)
        B = stamping_frame(normal, s, m)
        # The detail depends on what the descriptors can see in the example's own frame: the
        # dent's width and the size of the drag (its direction is absorbed by the frame).
        st = np.zeros((resolution, resolution, 3))
        st[..., 2] = depth * np.cos(4.0 * rr * width / 0.1) * env
        st[..., 0] = (float(np.hypot(*drag)) + 0.2 * depth) * np.sin(3.0 * PX / R) * env
        return s.in_frame(B).vector, m.in_frame(B).vector, st

    loads = []
    for _ in range(n):
        angle, mag = rng.uniform(0.0, 2.0 * np.pi), rng.uniform(0.0, 0.02)
        loads.append((X[rng.choice(top)], 0.02, rng.uniform(0.06, 0.15),
                      mag * np.array([np.cos(angle), np.sin(angle)])))
    rows = [one(*load) for load in loads]
    rows += [rows[i] for i in range(duplicates)]
    site = np.array([r[0] for r in rows])
    de = np.array([r[1] for r in rows])
    stamps = np.array([r[2] for r in rows])
    ex = ExampleSet.from_arrays(site, de, stamps, stamp_radius=R, h=h, site_order=3, deformation_order=2)
    mid = 0.5 * (loads[0][0] + loads[1][0])
    p_mid = X[top[np.argmin(((X[top] - mid) ** 2).sum(1))]]
    s_b, d_b, _ = one(p_mid, 0.5 * (loads[0][1] + loads[1][1]), 0.5 * (loads[0][2] + loads[1][2]),
                      0.5 * (loads[0][3] + loads[1][3]))
    queries = {"own": (site[0].copy(), de[0].copy()), "between": (s_b, d_b),
               "far": (site[0] + 100.0, -de[0] if not zero_deformation else de[0].copy())}
    return ex, queries


@register_probe("kernel_widths", "descriptor/runtime",
                "sigma_rho and sigma_u over 10 decades: weights, blends and leave-one-out errors")
def probe_kernel_widths(params: StabilityParams, ctx: Context) -> ProbeResult:
    """Weights, blends and LOO errors over the (sigma_rho, sigma_u) grid (module docstring)."""
    grid = np.geomspace(params.sigma_min, params.sigma_max, params.sigma_count)
    lam = params.regularization
    n = params.examples
    cases = {
        "distinct": synthetic_examples(n, resolution=params.resolution),
        "zero deformation": synthetic_examples(n, resolution=params.resolution, zero_deformation=True),
        "duplicates": synthetic_examples(n, resolution=params.resolution, duplicates=2),
    }
    res = ProbeResult()
    summary_rows, scan_rows = [], []
    loo_maps: dict = {}
    conds: dict = {}
    phi_min: dict = {}
    t0 = time.perf_counter()
    for case, (ex, queries) in cases.items():
        N = ex.n
        # The nearest example to the "between" query, by the combined squared distance at equal widths.
        for blend in BLENDS:
            for metric in METRICS:
                stats = dict(points=0, nonfinite=0, sum_err=0.0, wmin=np.inf, wmax=-np.inf, fit_errors=0,
                             blend_nonfinite=0, nearest_ok=None, uniform_ok=None, reproduce=None, cond=0.0,
                             phi_min=np.inf, phi_min_paper=np.inf)
                # the default kernel
                pair = ExampleKeys.build(ex.site, ex.deformation, metric).pairwise_sq_distances()
                pair_paper = ExampleKeys.build(ex.site, ex.deformation, metric,
                                               "paper").pairwise_sq_distances()
                for sr in grid:
                    for su in grid:
                        stats["points"] += 1
                        try:
                            model = BlendModel.fit(ex, sr, su, blend=blend, metric=metric,
                                                   regularization=lam if blend == "rbf" else 0.0, top_k=None)
                        except SingularKernelError as err:
                            stats["fit_errors"] += 1
                            res.errors.append(f"{case}/{blend}/{metric} at ({sr:g}, {su:g}): {err}")
                            continue
                        stats["cond"] = max(stats["cond"], float(model.info.get("condition", 0.0)))
                        if blend == "rbf":
                            phi = np.exp(log_weights(pair[0], pair[1], width_coefficient(sr),
                                                     width_coefficient(su)))
                            stats["phi_min"] = min(stats["phi_min"], float(np.linalg.eigvalsh(phi)[0]))
                            phi = np.exp(log_weights(pair_paper[0], pair_paper[1], width_coefficient(sr),
                                                     width_coefficient(su)))
                            stats["phi_min_paper"] = min(stats["phi_min_paper"],
                                                         float(np.linalg.eigvalsh(phi)[0]))
                        for qname, (qs, qd) in queries.items():
                            w = model.weights(qs, qd)
                            k, t = nan_count(w)
                            res.nan_count += k
                            res.checked += t
                            if not np.isfinite(w).all():
                                stats["nonfinite"] += 1
                            stats["wmin"] = min(stats["wmin"], float(w.min()))
                            stats["wmax"] = max(stats["wmax"], float(w.max()))
                            if blend == "shepard":
                                stats["sum_err"] = max(stats["sum_err"], abs(float(w.sum()) - 1.0))
                            stamp, _ = model.blend_stamp(w)
                            k, t = nan_count(stamp)
                            res.nan_count += k
                            res.checked += t
                            if not np.isfinite(stamp).all():
                                stats["blend_nonfinite"] += 1
                            if blend == "rbf":
                                wt = model.interpolating_weights(qs, qd)
                                k, t = nan_count(wt)
                                res.nan_count += k
                                res.checked += t
                        if sr == grid[0] and su == grid[0]:
                            # sigma -> 0: nearest wins (shepard) / the example itself (rbf at its own key)
                            if blend == "shepard":
                                w = model.weights(*queries["between"])
                                drho2, du2 = model.keys.sq_distances(*queries["between"])
                                d = drho2 / sr**2 + du2 / su**2
                                nearest = np.flatnonzero(d <= d.min() * (1 + 1e-9) + 1e-300)
                                stats["nearest_ok"] = bool(abs(w[nearest].sum() - 1.0) < 1e-9)
                            else:
                                stamp, _ = model.blend_stamp(model.weights(*queries["own"]))
                                stats["reproduce"] = float(np.abs(stamp - ex.stamps[0]).max())
                        if sr == grid[-1] and su == grid[-1] and blend == "shepard":
                            w = model.weights(*queries["between"])
                            stats["uniform_ok"] = bool(np.abs(w - 1.0 / N).max() < 1e-6)
                # Leave-one-out errors over the whole grid (Rippa / I - W).
                loo = loo_errors(ex, grid, grid, blend=blend, metric=metric,
                                 regularization=lam if blend == "rbf" else 0.0)
                k, t = nan_count(loo)
                res.nan_count += k
                res.checked += t
                finite = np.isfinite(loo)
                loo_maps[(case, blend, metric)] = loo
                conds[(case, blend, metric)] = stats["cond"]
                if blend == "rbf":
                    phi_min[(case, metric)] = stats["phi_min"]
                    phi_min[(case, metric, "paper")] = stats["phi_min_paper"]
                if stats["nonfinite"] or stats["blend_nonfinite"]:
                    res.failures.append(f"{case}/{blend}/{metric}: non-finite weights or blends")
                if blend == "shepard" and stats["sum_err"] > 1e-12:
                    res.failures.append(f"{case}/{blend}/{metric}: shepard weights sum to 1 +- "
                                        f"{stats['sum_err']:.1e}")
                if blend == "rbf" and (stats["wmin"] < 0 or stats["wmax"] > 1):
                    res.failures.append(f"{case}/{blend}/{metric}: rbf kernel weights outside [0, 1]")
                if stats["nearest_ok"] is False:
                    res.failures.append(f"{case}/{blend}/{metric}: sigma -> 0 does not give the nearest "
                                        "example")
                if stats["uniform_ok"] is False:
                    res.failures.append(f"{case}/{blend}/{metric}: sigma -> inf does not give uniform "
                                        "weights")
                if not finite.all():
                    res.failures.append(f"{case}/{blend}/{metric}: LOO error not finite at "
                                        f"{int((~finite).sum())} grid points")
                summary_rows.append([
                    case, blend, metric, N, stats["points"], stats["fit_errors"],
                    stats["nonfinite"] + stats["blend_nonfinite"],
                    f"{stats['wmin']:.3g} .. {stats['wmax']:.3g}",
                    f"{stats['sum_err']:.1e}" if blend == "shepard" else "-",
                    ({True: "yes", False: "NO", None: "-"}[stats["nearest_ok"]] if blend == "shepard"
                     else (f"{stats['reproduce']:.1e}" if stats["reproduce"] is not None else "-")),
                    {True: "yes", False: "NO", None: "-"}[stats["uniform_ok"]],
                    f"{int(finite.sum())}/{loo.size}",
                    (f"{float(loo[finite].min()):.3g} .. {float(loo[finite].max()):.3g}" if finite.any()
                     else "-"),
                ])
        # Duplicates with lambda = 0: a clear error (the rbf system is singular).
        if case == "duplicates":
            try:
                BlendModel.fit(ex, 1.0, 1.0, blend="rbf", regularization=0.0)
            except SingularKernelError as err:
                res.errors.append(f"duplicates, rbf, lambda = 0: SingularKernelError: {err}")
            else:
                res.failures.append("duplicates with lambda = 0: expected SingularKernelError, the fit "
                                    "succeeded")
    seconds = time.perf_counter() - t0

    # The joint scan sigma_rho = sigma_u = sigma for the distinct examples, and where accuracy degrades.
    ex, queries = cases["distinct"]
    stamps_rms = pooled_rms(ex.stamps, ex.masks)
    best, text = {}, []
    for blend in BLENDS:
        loo = loo_maps[("distinct", blend, "ncc")]
        a, b = np.unravel_index(np.argmin(loo), loo.shape)
        z, w = np.unravel_index(np.argmax(loo), loo.shape)
        best[blend] = float(loo[a, b])
        worse = loo > stamps_rms * (1 + 1e-9)
        part = (f"{blend}: LOO RMS error {loo[a, b]:.3g} at best (sigma_rho = {grid[a]:.0e}, sigma_u = "
                f"{grid[b]:.0e}), {loo[z, w]:.3g} = {loo[z, w] / stamps_rms:.3g} times the stamps' RMS at "
                f"worst (sigma_rho = {grid[z]:.0e}, sigma_u = {grid[w]:.0e}); worse than predicting no "
                f"detail at {int(worse.sum())} of {loo.size} grid points")
        if blend == "rbf" and worse.any():
            part += (f", all with sigma_rho >= {grid[np.flatnonzero(worse.any(axis=1))[0]]:.0e}, where Phi + "
                     "lambda I is nearly singular (largest condition number on the grid "
                     f"{conds[('distinct', 'rbf', 'ncc')]:.1e}) and the interpolation amplifies differences "
                     "between similar examples. Phi of the runtime's default (chordal) kernel is positive "
                     f"definite: its smallest eigenvalue on the grid is {phi_min[('distinct', 'ncc')]:.3g} "
                     f"(ncc), {phi_min[('distinct', 'ncc+magnitude')]:.3g} (ncc+magnitude), rounding only. "
                     "With eq. (15) as printed (kernel \"paper\") it is "
                     f"{phi_min[('distinct', 'ncc', 'paper')]:.3g} (ncc), "
                     f"{phi_min[('distinct', 'ncc+magnitude', 'paper')]:.3g} (ncc+magnitude): not positive "
                     "definite, because exp(-d_u^2 / (2 sigma_u^2)) with d_u = 1 - cos = |u - u'|^2 / 2 "
                     "(unit vectors) is a Gaussian of the squared chordal distance, not a positive definite "
                     "kernel, so lambda > 0 alone does not keep Phi + lambda I away from singular there")
        text.append(part)
    for i, s_ in enumerate(grid):
        m = BlendModel.fit(ex, s_, s_, blend="shepard", metric="ncc", top_k=None)
        w = m.weights(*queries["between"])
        scan_rows.append([float(s_), float(loo_maps[("distinct", "rbf", "ncc")][i, i]),
                          float(loo_maps[("distinct", "shepard", "ncc")][i, i]), float(1.0 / np.sum(w * w)),
                          float(w.max())])
    res.degrades = (
        f"On the distinct examples (the stamps' RMS is {stamps_rms:.3g}): " + "; ".join(text)
        + ". As sigma -> 0 each example only sees itself: rbf predicts 0 for a held-out example (LOO error = "
          "the stamps' RMS), shepard the nearest example; as sigma -> infinity shepard gives the mean stamp. "
          "Every value stays finite.")
    res.metrics.update({"grid_points": int(params.sigma_count**2), "cases": len(cases), "seconds": seconds,
                        "best_loo_rbf": best["rbf"], "best_loo_shepard": best["shepard"],
                        "stamp_rms": stamps_rms, "worst_loo_rbf": float(loo_maps[("distinct", "rbf",
                                                                                  "ncc")].max()),
                        "max_condition_rbf": conds[("distinct", "rbf", "ncc")],
                        "phi_min_eigenvalue_ncc": phi_min[("distinct", "ncc")],
                        "phi_min_eigenvalue_magnitude": phi_min[("distinct", "ncc+magnitude")],
                        "phi_min_eigenvalue_paper_ncc": phi_min[("distinct", "ncc", "paper")],
                        "phi_min_eigenvalue_paper_magnitude": phi_min[("distinct", "ncc+magnitude", "paper")],
                        "clear_errors": len(res.errors)})
    res.tables["kernel_widths"] = Table(
        ["case", "blend", "metric", "N", "grid points", "fit errors", "non-finite", "weights range",
         "max |sum w - 1|", "sigma -> 0: nearest wins / own stamp error", "sigma -> inf: uniform",
         "LOO finite", "LOO range"],
        summary_rows,
        caption=(f"Kernel widths sigma_rho, sigma_u each over {params.sigma_min:g} .. {params.sigma_max:g} "
                 f"({params.sigma_count} log-spaced values, {params.sigma_count ** 2} pairs), queries: an "
                 "example's own key, a new dent between two examples, a far query; rbf with lambda = "
                 f"{lam:g}."))
    res.tables["kernel_scan"] = Table(
        ["sigma", "LOO RMS rbf", "LOO RMS shepard", "effective N (shepard, 1/sum w^2)",
         "largest shepard weight"],
        scan_rows,
        caption="Distinct examples, metric ncc, sigma_rho = sigma_u = sigma: accuracy against sigma.")
    res.figures["kernel_widths"] = _kernel_figure(ctx.path("kernel_widths.png"), grid, loo_maps, scan_rows,
                                                  stamps_rms, params.dpi)
    return res


def _kernel_figure(path, grid, loo_maps, scan_rows, stamps_rms, dpi) -> Path:
    from matplotlib.colors import LogNorm

    fig = figure(13.0, 3.8, dpi)
    ext = [math.log10(grid[0]), math.log10(grid[-1]), math.log10(grid[0]), math.log10(grid[-1])]
    vals = np.concatenate([loo_maps[("distinct", b, "ncc")].ravel() for b in BLENDS])
    vals = vals[np.isfinite(vals) & (vals > 0)]
    norm = LogNorm(vmin=float(vals.min()), vmax=float(vals.max())) if vals.size else None
    for k, blend in enumerate(BLENDS):
        ax = fig.add_subplot(1, 3, k + 1)
        im = ax.imshow(loo_maps[("distinct", blend, "ncc")], origin="lower", extent=ext, cmap="viridis",
                       norm=norm, aspect="auto")
        ax.set_xlabel("log10 sigma_u")
        ax.set_ylabel("log10 sigma_rho")
        ax.set_title(f"LOO RMS error, {blend} (distinct examples, ncc)", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03)
    ax = fig.add_subplot(1, 3, 3)
    s = [r[0] for r in scan_rows]
    ax.loglog(s, [r[1] for r in scan_rows], "o-", ms=3, label="LOO RMS, rbf")
    ax.loglog(s, [r[2] for r in scan_rows], "s-", ms=3, label="LOO RMS, shepard")
    ax.axhline(stamps_rms, color="k", ls=":", lw=0.8, label="RMS of the stamps")
    ax.set_xlabel("sigma_rho = sigma_u = sigma")
    ax.set_ylabel("LOO RMS error")
    ax2 = ax.twinx()
    ax2.semilogx(s, [r[3] for r in scan_rows], "g--", lw=1, label="effective N (shepard)")
    ax2.set_ylabel("effective N", color="g")
    ax.set_title("accuracy along the diagonal", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="lower right")
    return save(fig, path)
