"""Experiment ``sampling_density``: leave-one-out error against the number of examples
(paper 6.4, Fig. 7).

The paper takes "an increasing amount of examples at uniformly sampled contact points" on
the pillow and plots the leave-one-out RMS error: an elbow curve of diminishing returns.

**Examples.** Contact points on a jittered grid over the top face (``grid`` cells in x and
y over ``area``, default the flat part of the top face inside the fillet; each point is its
cell's centre shifted by a uniform random fraction of at most ``jitter / 2`` of the cell in
x and y, seeded), each pressed to several ``depths`` so that examples at one point differ
only in depth. The experiment writes the scene, ``configs/pillow.toml`` with the overrides
below, as ``<output>/scene.toml`` and acquires it once with the pipeline
(:func:`ddenrich.acquisition.pipeline.run.acquire`, resumable: a rerun with the same settings
solves nothing; changed settings restart the database) into ``<output>/scene/``.
Overrides: ``mesh.coarse_size``, ``mesh.fine_size``, ``mesh.degree``, ``stamp.resolution``,
the descriptor orders, ``sites.points`` (the grid; snapped to the nearest coarse surface
vertex by the pipeline), one ``press`` pattern with ``depths``, no ParaView output.

**Curve.** For each N in ``sizes`` (default: about 16 values from 2 to all, log-spaced)
``draws`` random subsets of N examples (``subsets = "examples"``) or of all examples at
randomly chosen contact points (``"sites"``; N is then the number of examples in them) are
drawn, the same subsets for every variant (a paired comparison). For each subset and each
deformation metric in ``metrics`` ("ncc", eq. 14, amplitude blind; "ncc+magnitude",
amplitude aware, docs/METHOD.md §6.1) and each blend in ``blends``,
:class:`ddenrich.runtime.KernelWidths` (``score = "loo"``, ``top_k`` None: the full blend)
finds the widths with the smallest leave-one-out RMS stamp error on a ``fit_grid`` x
``fit_grid`` log grid; that minimum is the point of the curve (docs/METHOD.md §10.1: masked RMS
length of the error vector over every covered node of every held-out stamp, in the
scene's length unit). Reported per N: mean, standard deviation, min and max over the draws;
the chosen widths; the fit's wall time. The **elbow** of each mean curve is the N farthest
below the chord from its first to its last point in normalised coordinates (kneedle).

**Which metric wins.** With several depths at each point, the "ncc" keys of a depth series
nearly coincide (same site, same deformation shape): the blend can only average the series,
whereas "ncc+magnitude" tells the depths apart. Reported: the ratio of the mean errors
(amplitude-aware / ncc) per N and blend, the share of the paired draws the amplitude-aware
metric wins, and, for all examples, the leave-one-out error by press depth
(:func:`ddenrich.runtime.loo_residuals` at the chosen widths).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from ddenrich.runtime import BLENDS, METRICS, KernelWidths, loo_residuals

from ..scene._schema import ConfigError, in_range, non_empty, option, positive
from ..scene.config import load_scene
from ._acquire import acquire_points, press
from ._figures import figure, save
from ._geometry import grid_points, on_top_face, top_face
from ._loo import default_sizes, draw_subsets, elbow, loo_curve
from ._options import choices
from ._runner import EXPERIMENTS, Context, Result, Table
from ._stats import finite_spread, pooled_rms

__all__ = ["SamplingDensityParams", "run"]


@dataclass(frozen=True, kw_only=True)
class SamplingDensityParams:
    scene: str = option("configs/pillow.toml", doc="the scene whose object, materials, tool, descriptors and "
                                                   "stamp are used (a box-shaped object: pillow or cube)")
    coarse_size: float | None = option(0.02, doc="override mesh.coarse_size (None: the scene's)",
                                       unit="length", check=positive)
    fine_size: float = option(0.012, doc="mesh.fine_size of the acquisition solves", unit="length",
                              check=positive)
    degree: Literal[1, 2] = option(1, doc="mesh.degree of the acquisition solves")
    resolution: int | None = option(None, doc="override stamp.resolution G (None: the scene's)",
                                    check=in_range(4, 1024))
    site_order: int | None = option(None, doc="override descriptors.site_order (None: the scene's)",
                                    check=in_range(0, 6))
    deformation_order: int | None = option(None, doc="override descriptors.deformation_order (None: the "
                                                     "scene's)", check=in_range(1, 6))
    depths: tuple[float, ...] = option((0.01, 0.02, 0.03),
                                       doc="press depths at every contact point (each converged depth is an "
                                           "example)", unit="length", check=lambda v: non_empty(v)
                                       or positive(v))
    grid: tuple[int, int] = option((5, 4), doc="contact points in x and y (one per grid cell)",
                                   check=in_range(1, 100))
    area: tuple[tuple[float, float], tuple[float, float]] | None = option(
        None, doc="[[x0, y0], [x1, y1]] of the top face covered by the grid (default: the top face inside "
                  "the fillet)", unit="length")
    jitter: float = option(0.5, doc="each point is its cell's centre moved by up to jitter/2 of the cell in "
                                    "x and y (uniform, seeded; 0: a regular grid)", check=in_range(0.0, 1.0))
    seed: int = option(0, doc="seed of the jitter and of the random subsets", check=in_range(0, 2**31 - 1))
    sizes: tuple[int, ...] = option((), doc="the numbers of examples N of the curve (default: about 16 "
                                            "log-spaced values from 2 to all)")
    draws: int = option(6, doc="random subsets per N (all examples: one)", check=in_range(1, 1000))
    subsets: Literal["examples", "sites"] = option("examples", doc="draw N examples, or all the examples of "
                                                                   "randomly chosen contact points")
    metrics: tuple[str, ...] = option(METRICS, doc="deformation metrics compared: ncc | ncc+magnitude",
                                      check=choices(METRICS))
    blends: tuple[str, ...] = option(BLENDS, doc="blends compared: rbf | shepard", check=choices(BLENDS))
    fit_grid: int = option(13, doc="grid points per kernel width of the leave-one-out search",
                           check=in_range(2, 100))
    sigma_rho: tuple[float, float] | None = option(None, doc="log-grid range of sigma_rho (default: the "
                                                             "scene's [fit])", check=positive)
    sigma_u: tuple[float, float] | None = option(None, doc="log-grid range of sigma_u (default: the scene's "
                                                           "[fit])", check=positive)
    dpi: int = option(100, doc="resolution of the figures", check=in_range(30, 300))

    def _validate(self):
        if any(n < 2 for n in self.sizes):
            yield "sizes", f"expected numbers of examples >= 2, got {list(self.sizes)}"
        if self.area is not None and not all(a < b for a, b in zip(*self.area)):
            yield "area", f"expected [[x0, y0], [x1, y1]] with x0 < x1 and y0 < y1, got {self.area}"
        for key in ("sigma_rho", "sigma_u"):
            r = getattr(self, key)
            if r is not None and not r[0] < r[1]:
                yield key, f"expected [min, max] with min < max, got {list(r)}"


def _label(metric: str, blend: str) -> str:
    return f"{metric} / {blend}"


@EXPERIMENTS.register("sampling_density", SamplingDensityParams,
                      doc="Fig. 7: leave-one-out RMS error against the number of examples on the pillow, "
                          "both deformation metrics")
def run(params: SamplingDensityParams, ctx: Context) -> Result:
    """Acquire the grid of contacts, draw the curves, compare the metrics (module docstring)."""
    from threadpoolctl import threadpool_limits

    base = load_scene(ctx.resolve(params.scene))
    lo, hi, _ = top_face(base)
    if params.area is not None:
        lo, hi = np.array(params.area[0], float), np.array(params.area[1], float)
    rng = np.random.default_rng(params.seed)
    xy = grid_points(lo, hi, params.grid, params.jitter, rng)
    changes = {"mesh.coarse_size": params.coarse_size, "mesh.fine_size": params.fine_size,
               "mesh.degree": params.degree, "stamp.resolution": params.resolution,
               "descriptors.site_order": params.site_order,
               "descriptors.deformation_order": params.deformation_order}
    if params.coarse_size is None and params.fine_size > base.mesh.coarse_size:
        raise ConfigError("experiment.fine_size", f"expected fine_size <= the scene's coarse_size "
                                                  f"({base.mesh.coarse_size}), got {params.fine_size}")
    ctx.log(f"sampling_density: {len(xy)} contact points ({params.grid[0]} x {params.grid[1]} jittered grid) "
            f"x {len(params.depths)} depths on {params.scene}; fine {params.fine_size:g} P{params.degree}, "
            f"coarse {params.coarse_size or base.mesh.coarse_size:g} (load {os.getloadavg()[0]:.2f})")
    acq = acquire_points(base, ctx.out_dir, on_top_face(base, xy), [press(params.depths)], changes=changes,
                         log=ctx.log, progress=ctx.verbose, where="experiment",
                         header=f"Written by the sampling_density experiment from {params.scene} "
                                "with overrides (acquisition/experiments/sampling_density.py).")
    ex = acq.examples
    n = ex.n
    ctx.log(f"  {n} usable examples ({len(acq.failed)} failed), {acq.solved} tasks solved now "
            f"({acq.seconds:.0f} s), fine solves {acq.solve_seconds:.0f} s in total")
    if n < 2:
        raise RuntimeError(f"sampling_density: only {n} usable examples were acquired; expected at least 2")
    cfg = acq.cfg
    f = cfg.fit
    fit = {"regularization": f.regularization, "sigma_rho": params.sigma_rho or f.sigma_rho,
           "sigma_u": params.sigma_u or f.sigma_u, "grid": params.fit_grid}
    groups = acq.sites if params.subsets == "sites" else None
    n_units = len(np.unique(acq.sites)) if groups is not None else n
    sizes = list(params.sizes) or default_sizes(n_units, 16 if groups is None else n_units)
    if groups is not None and not params.sizes:
        sizes = list(range(1, n_units + 1))
    subsets = draw_subsets(n, sizes, params.draws, rng, groups=groups)
    ref = pooled_rms(ex.stamps, ex.masks)

    curves = {}
    t0 = time.perf_counter()
    with threadpool_limits(limits=1, user_api="blas"):
        for metric in params.metrics:
            for blend in params.blends:
                t1 = time.perf_counter()
                curves[(metric, blend)] = loo_curve(ex, subsets, metric=metric, blend=blend, fit=fit)
                ctx.log(f"  {_label(metric, blend)}: {sum(len(v) for v in subsets.values())} fits in "
                        f"{time.perf_counter() - t1:.1f} s; all {n} examples: LOO RMS "
                        f"{curves[(metric, blend)]['errors'][-1][0]:.4g}")
        by_depth = _by_depth(ex, acq.depths, params, fit)
    fit_seconds = time.perf_counter() - t0
    return _result(params, ctx, acq, curves, subsets, by_depth, ref, fit_seconds)


def _by_depth(ex, depths, params, fit) -> dict:
    """LOO residuals of all examples at the LOO-optimal widths, RMS per press depth."""
    out = {}
    for metric in params.metrics:
        for blend in params.blends:
            kw = KernelWidths(metric=metric, blend=blend, top_k=None, score="loo", **fit).fit(ex)
            E = loo_residuals(ex, kw.sigma_rho_, kw.sigma_u_, blend=blend, metric=metric,
                              regularization=kw.regularization_, kernel=kw.kernel)
            rows = {}
            for d in np.unique(depths):
                sel = depths == d
                rows[float(d)] = float(np.sqrt((E[sel] ** 2).sum() / max(int(ex.masks[sel].sum()), 1)))
            out[(metric, blend)] = {"depth": rows, "loo": float(kw.loo_error_), "sigma_rho": kw.sigma_rho_,
                                    "sigma_u": kw.sigma_u_, "edge": bool(kw.at_grid_edge_)}
    return out


def _result(params, ctx, acq, curves, subsets, by_depth, ref, fit_seconds) -> Result:
    ex = acq.examples
    n = ex.n
    units = acq.cfg.scene.units
    variants = list(curves)
    sizes = list(subsets)
    metrics: dict = {
        "examples": n, "contact_points": int(len(np.unique(acq.sites))), "depths": len(params.depths),
        "failed_examples": len(acq.failed), "detail_rms": ref, "acquisition_solve_seconds": acq.solve_seconds,
        "fit_seconds": fit_seconds,
    }
    means = {}
    for v in variants:
        c = curves[v]
        m = np.array([finite_spread(e)[0] for e in c["errors"]])
        means[v] = m
        key = f"{v[0]}_{v[1]}"
        metrics[f"loo_all_{key}"] = float(m[-1])
        metrics[f"loo_all_relative_{key}"] = float(m[-1] / ref) if ref > 0 else None
        metrics[f"loo_n2_{key}"] = float(m[0])
        metrics[f"elbow_{key}"] = elbow(sizes, m)
    # the amplitude-aware metric against ncc, paired by subset
    wins = {}
    if "ncc" in params.metrics and "ncc+magnitude" in params.metrics:
        for blend in params.blends:
            a = curves[("ncc+magnitude", blend)]["errors"]
            b = curves[("ncc", blend)]["errors"]
            pa = np.concatenate([np.asarray(x, float) for x in a])
            pb = np.concatenate([np.asarray(x, float) for x in b])
            ok = np.isfinite(pa) & np.isfinite(pb)
            share = float(np.mean(pa[ok] < pb[ok])) if ok.any() else None
            ratio = means[("ncc+magnitude", blend)] / means[("ncc", blend)]
            wins[blend] = {"share": share, "ratio": ratio}
            metrics[f"magnitude_wins_share_{blend}"] = share
            metrics[f"magnitude_over_ncc_all_{blend}"] = float(ratio[-1])
            metrics[f"magnitude_over_ncc_median_{blend}"] = float(np.median(ratio[np.isfinite(ratio)]))

    scale, unit = (1e3, "mm") if units == "m" else (1.0, units)
    rows = []
    for i, N in enumerate(sizes):
        row = [N, len(subsets[N])]
        for v in variants:
            mean, std, mn, mx = finite_spread(curves[v]["errors"][i])
            row += [scale * mean, scale * std]
        for v in variants:
            row.append(float(np.nanmedian(curves[v]["sigma_u"][i])))
        rows.append(row)
    cols = ["N", "draws"]
    for v in variants:
        cols += [f"{_label(*v)} mean [{unit}]", "std"]
    cols += [f"sigma_u {_label(*v)} (median)" for v in variants]
    tables = {
        "curve": Table(cols, rows, caption=(
            f"Leave-one-out RMS stamp error [{unit}] at the LOO-optimal widths, mean and standard deviation "
            f"over random subsets of N examples ({params.subsets}; the same subsets for every column), and "
            f"the median chosen sigma_u. Predicting no detail gives {scale * ref:.4g} {unit} (the examples' "
            "RMS detail).")),
    }
    depth_values = sorted({d for v in by_depth for d in by_depth[v]["depth"]})
    tables["by_depth"] = Table(
        ["metric / blend", "sigma_rho", "sigma_u", "at grid edge"]
        + [f"depth {d:g} [{unit}]" for d in depth_values]
        + [f"all [{unit}]"],
        [[_label(*v), by_depth[v]["sigma_rho"], by_depth[v]["sigma_u"], by_depth[v]["edge"]]
         + [scale * by_depth[v]["depth"].get(d, float("nan")) for d in depth_values]
         + [scale * by_depth[v]["loo"]]
         for v in by_depth],
        caption=f"All {n} examples: leave-one-out RMS error by press depth at the LOO-optimal widths.")
    if wins:
        tables["metrics_compared"] = Table(
            ["N"] + [f"ncc+magnitude / ncc ({b})" for b in wins],
            [[N] + [float(wins[b]["ratio"][i]) for b in wins] for i, N in enumerate(sizes)],
            caption="Ratio of the mean LOO errors, amplitude-aware over amplitude-blind (< 1: the "
                    "amplitude-aware metric predicts held-out examples better). Share of the paired draws it "
                    "wins: "
                    + ", ".join(f"{b} {wins[b]['share']:.0%}" for b in wins if wins[b]["share"] is not None)
            + ".")
    snap = np.linalg.norm(acq.snapped - acq.points, axis=1)
    tables["contacts"] = Table(
        ["point", "requested x", "requested y", "snapped to (x, y, z)", "snap distance", "examples"],
        [[i, float(acq.points[i, 0]), float(acq.points[i, 1]),
          ", ".join(f"{v:.4g}" for v in acq.snapped[i]), float(snap[i]), int((acq.sites == i).sum())]
         for i in range(len(acq.points))],
        caption=f"Contact points (jittered {params.grid[0]} x {params.grid[1]} grid, jitter "
                f"{params.jitter:g}, seed {params.seed}), snapped to the nearest coarse surface vertex by "
                "the pipeline. Frame rules: "
                + ", ".join(f"{k} {v}" for k, v in sorted(acq.frame_rules.items())) + ".")
    metrics["warnings"] = ", ".join(f"{k} x{v}" for k, v in acq.warnings.items()) or "none"
    figures = {"loo_vs_examples": _figure(ctx.path("loo_vs_examples.png"), params, acq, curves, sizes, means,
                                          wins, by_depth, ref, scale, unit)}
    return Result(metrics=metrics, tables=tables, figures=figures,
                  summary=_summary(params, acq, metrics, wins, sizes, means, ref, scale, unit))


_COLORS = {"ncc": "tab:blue", "ncc+magnitude": "tab:red"}
_STYLES = {"rbf": "-", "shepard": "--"}


def _figure(path, params, acq, curves, sizes, means, wins, by_depth, ref, scale, unit) -> Path:
    fig = figure(13.5, 4.0, params.dpi)
    ax1, ax2, ax3 = (fig.add_subplot(1, 3, k) for k in (1, 2, 3))
    x = np.asarray(sizes, float)
    for v, c in curves.items():
        color, ls = _COLORS.get(v[0], "k"), _STYLES.get(v[1], ":")
        lo = np.array([finite_spread(e)[2] for e in c["errors"]])
        hi = np.array([finite_spread(e)[3] for e in c["errors"]])
        ax1.plot(x, scale * means[v], ls, color=color, marker="o", ms=3, lw=1.4, label=_label(*v))
        ax1.fill_between(x, scale * lo, scale * hi, color=color, alpha=0.10 if v[1] == "rbf" else 0.06, lw=0)
        e = elbow(sizes, means[v])
        if e is not None:
            ax1.plot([e], [scale * means[v][sizes.index(e)]], "s", ms=8, mfc="none", mec=color)
    ax1.axhline(scale * ref, color="k", ls=":", lw=0.8, label="no detail (RMS of the stamps)")
    ax1.set_xlabel(f"number of examples N ({params.subsets})")
    ax1.set_ylabel(f"leave-one-out RMS error [{unit}]")
    ax1.set_title("Fig. 7: LOO error at the LOO-optimal widths\n(mean; band: min-max over draws; square: "
                  "elbow)",
                  fontsize=9)
    ax1.set_ylim(0, None)
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=7)
    for b, w in wins.items():
        ax2.plot(x, w["ratio"], _STYLES.get(b, ":"), color="k", marker="o", ms=3,
                 label=f"{b} (wins {w['share']:.0%} of draws)")
    ax2.axhline(1.0, color="gray", lw=0.8)
    ax2.set_xlabel("number of examples N")
    ax2.set_ylabel("mean LOO error: ncc+magnitude / ncc")
    ax2.set_title("amplitude-aware over amplitude-blind (< 1: aware wins)", fontsize=9)
    ax2.grid(alpha=0.3)
    if wins:
        ax2.legend(fontsize=7)
    depths = sorted({d for v in by_depth for d in by_depth[v]["depth"]})
    width = 0.8 / max(len(by_depth), 1)
    for k, (v, r) in enumerate(by_depth.items()):
        pos = np.arange(len(depths)) + (k - (len(by_depth) - 1) / 2) * width
        ax3.bar(pos, [scale * r["depth"][d] for d in depths], width, color=_COLORS.get(v[0], "k"),
                alpha=1.0 if v[1] == "rbf" else 0.5, label=_label(*v))
    ax3.set_xticks(range(len(depths)), [f"{d:g}" for d in depths])
    ax3.set_xlabel(f"press depth [{acq.cfg.scene.units}]")
    ax3.set_ylabel(f"LOO RMS error [{unit}]")
    ax3.set_title(f"all {acq.examples.n} examples: LOO error by depth", fontsize=9)
    ax3.legend(fontsize=7)
    ax3.grid(alpha=0.3, axis="y")
    fig.suptitle(f"Sampling density on the pillow: {len(acq.points)} contact points x {len(params.depths)} "
                 f"press depths (fine {params.fine_size:g} P{params.degree})", fontsize=10)
    return save(fig, path)


def _summary(params, acq, metrics, wins, sizes, means, ref, scale, unit) -> str:
    n = acq.examples.n
    parts = [f"{n} examples at {metrics['contact_points']} contact points (a jittered {params.grid[0]} x "
             f"{params.grid[1]} grid on the top face) x {len(params.depths)} press depths "
             f"({', '.join(f'{d:g}' for d in params.depths)} {acq.cfg.scene.units}), acquired by the "
             f"pipeline (fine {params.fine_size:g} P{params.degree}, coarse {acq.cfg.mesh.coarse_size:g}; "
             f"fine solves {acq.solve_seconds:.0f} s in total). RMS detail of the stamps: {scale * ref:.3g} "
             f"{unit}."]
    for v in means:
        key = f"{v[0]}_{v[1]}"
        e = metrics[f"elbow_{key}"]
        parts.append(f"**{_label(*v)}**: LOO RMS {scale * means[v][0]:.3g} {unit} at N = {sizes[0]}, "
                     f"{scale * means[v][-1]:.3g} {unit} with all {n} ({means[v][-1] / ref:.0%} of the "
                     "detail); "
                     + (f"elbow at N = {e}." if e is not None else "no elbow (the curve does not decrease)."))
    for b, w in wins.items():
        parts.append(f"ncc+magnitude / ncc ({b}): {w['ratio'][-1]:.2f} with all examples, median over N "
                     f"{np.median(w['ratio'][np.isfinite(w['ratio'])]):.2f}; the amplitude-aware metric wins "
                     f"{w['share']:.0%} of the paired draws.")
    return " ".join(parts[:1]) + "\n\n" + "\n".join(f"- {p}" for p in parts[1:])

