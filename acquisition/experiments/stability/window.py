"""Stability probe ``window``: the site descriptor's window h over four decades on a real mesh."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np

from ddenrich.descriptors import DescriptorWarning, deformation_descriptor, site_descriptor, stamping_frame

from ...scene.config import load_scene
from .._figures import figure, save
from .._runner import Context, Table
from .._scenes import coarse_scene, override_scene
from .._stats import nan_count
from ._probes import ProbeResult, StabilityParams, register_probe

__all__ = ["exact_box_rho0", "probe_window"]


def exact_box_rho0(p, lower, upper, h) -> float:
    """rho_0 of the box [lower, upper] (unit density) at p: the Gaussian window's share inside.

    ``prod_k (erf((upper_k - p_k) / (sqrt 2 h)) - erf((lower_k - p_k) / (sqrt 2 h))) / 2``
    (docs/METHOD.md §3 with the integral taken exactly).
    """
    s = math.sqrt(2.0) * h
    out = 1.0
    for k in range(3):
        out *= 0.5 * (math.erf((upper[k] - p[k]) / s) - math.erf((lower[k] - p[k]) / s))
    return out


@register_probe("window", "descriptor/runtime",
                "window h from below the mesh spacing to beyond the object size on a real coarse mesh")
def probe_window(params: StabilityParams, ctx: Context) -> ProbeResult:
    """rho_0, the deformation descriptor and the frame at a face centre, edge and corner."""
    cfg = load_scene(ctx.resolve(params.scene))
    if params.coarse_size is not None:
        cfg = override_scene(cfg, coarse_size=params.coarse_size, where="experiment.coarse_size")
    scene = coarse_scene(cfg, ctx.out_dir / "meshes" / cfg.scene.name, log=ctx.log)
    X, V = scene.points, scene.volumes
    lo, hi = scene.nodes.min(axis=0), scene.nodes.max(axis=0)
    c = 0.5 * (lo + hi)
    size = float((hi - lo).max())
    spacing = float(np.cbrt(V.mean()))
    sites = {"face centre": np.array([c[0], c[1], hi[2]]),
             "edge midpoint": np.array([hi[0], c[1], hi[2]]),
             "corner": np.array([hi[0], hi[1], hi[2]])}
    limits = {"face centre": 0.5, "edge midpoint": 0.25, "corner": 0.125}
    normals = {"face centre": np.array([0.0, 0.0, 1.0]),
               "edge midpoint": np.array([1.0, 0.0, 1.0]) / math.sqrt(2.0),
               "corner": np.ones(3) / math.sqrt(3.0)}
    P = np.array(list(sites.values()))
    # A smooth dent of the top face, width a tenth of the object: the deformation descriptor's input.
    width = 0.1 * size
    u = np.zeros_like(X)
    u[:, 2] = (-0.01 * size * np.exp(-((X[:, :2] - c[:2]) ** 2).sum(1) / (2 * width**2))
               * np.exp((X[:, 2] - hi[2]) / width))

    hs = np.geomspace(params.window_min, params.window_max, params.window_count)
    res = ProbeResult()
    rows, curves = [], {k: [] for k in sites}
    warned_at: list[float] = []
    for h in hs:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", DescriptorWarning)
            site = site_descriptor(X, V, P, h, order=3, density=scene.density,
                                   normalization=cfg.descriptors.normalization, cutoff=cfg.descriptors.cutoff)
            mu = deformation_descriptor(X, V, u, P, h, order=2, cutoff=cfg.descriptors.cutoff)
            frames, rules = [], []
            for i, name in enumerate(sites):
                B, rule = stamping_frame(normals[name], site[i], mu[i],
                                         threshold=cfg.descriptors.frame_threshold, return_rule=True)
                frames.append(B)
                rules.append(str(rule))
        kinds = sorted({w.category.__name__ for w in caught if issubclass(w.category, DescriptorWarning)})
        if kinds:
            warned_at.append(float(h))
        n, t = nan_count(site.vector, mu.vector, np.array(frames), mu.F, mu.det_F)
        res.nan_count += n
        res.checked += t
        rho0 = np.asarray(site.moments[0], dtype=np.float64)
        row = [float(h), float(h / spacing), float(h / size)]
        for i, name in enumerate(sites):
            exact = exact_box_rho0(P[i], lo, hi, h)
            err = abs(rho0[i] - exact) / exact if exact > 0 else float(abs(rho0[i]))
            curves[name].append((float(h), float(rho0[i]), exact, err))
            row += [float(rho0[i]), exact, err]
        row += [bool(np.isfinite(mu.vector).all()), "/".join(r[0] for r in rules), ", ".join(kinds) or "none"]
        rows.append(row)

    # Invalid windows: each must be a clear error naming h.
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        try:
            site_descriptor(X, V, P, bad)
        except (ValueError, TypeError) as err:
            msg = f"h = {bad}: {type(err).__name__}: {err}"
            res.errors.append(msg)
            if "h" not in str(err):
                res.failures.append(f"the error for h = {bad} does not name h: {err}")
        else:
            res.failures.append(f"site_descriptor accepted h = {bad}")

    # Where accuracy degrades: the h range where every point is within tolerance of the exact value.
    errs = np.array([[e for (_, _, _, e) in curves[name]] for name in sites])  # (3, H)
    good = np.all(errs <= params.tolerance, axis=0)
    lim = np.array([[abs(r - limits[name]) / limits[name] for (_, r, _, _) in curves[name]]
                    for name in sites])
    near_limit = np.all(lim <= params.tolerance, axis=0)
    if good.any():
        g_lo, g_hi = float(hs[good].min()), float(hs[good].max())
        accuracy = (f"rho_0 is within {params.tolerance:.0%} of the exact box value at all three points for "
                    f"h in [{g_lo:.3g}, {g_hi:.3g}] ({g_lo / spacing:.2g} to {g_hi / spacing:.2g} times the "
                    f"quadrature spacing {spacing:.3g}); below that the quadrature of a window that holds a "
                    "few points dominates (the corner degrades first)")
    else:
        g_lo = g_hi = float("nan")
        accuracy = (f"rho_0 is nowhere within {params.tolerance:.0%} of the exact box value at all three "
                    "points")
    if near_limit.any():
        l_hi = float(hs[near_limit].max())
        accuracy += (f"; the small-window limits 1/2, 1/4, 1/8 hold (within {params.tolerance:.0%}) up to h "
                     f"= {l_hi:.3g} = {l_hi / size:.2g} times the object size, beyond which the window sees "
                     "the far faces and rho_0 falls towards 0 as (object volume)/(2 pi)^(3/2) h^3 (defined, "
                     "finite).")
    else:
        l_hi = float("nan")
        accuracy += "; the small-window limits 1/2, 1/4, 1/8 are not reached at any h tried."
    if warned_at:
        accuracy += (" ddenrich.descriptors warns (UnderResolvedWindowWarning) for h <= "
                     f"{max(warned_at):.3g}.")
    res.degrades = accuracy
    res.metrics.update({
        "mesh_spacing": spacing, "object_size": size, "h_min": float(hs[0]), "h_max": float(hs[-1]),
        "accurate_h_min": g_lo if good.any() else None, "accurate_h_max": g_hi if good.any() else None,
        "limits_hold_up_to_h": l_hi if near_limit.any() else None,
        "warned_up_to_h": max(warned_at) if warned_at else None,
        "clear_errors": len(res.errors),
    })
    names = list(sites)
    columns = ["h", "h / spacing", "h / size"]
    for name in names:
        columns += [f"rho_0 {name}", "exact", "rel. error"]
    columns += ["mu finite", "frame rules (face/edge/corner)", "warnings"]
    res.tables["window"] = Table(columns, rows, caption=(
        f"Window probe on the coarse mesh of {params.scene} ({len(scene.nodes)} nodes, quadrature spacing "
        f"{spacing:.3g}, object size {size:g}): rho_0 at three points against the exact box value; frame "
        "rules s = site, d = deformation, r = reference."))
    res.tables["window_errors"] = Table(["input", "result"], [[e.split(":")[0], e.split(": ", 1)[1]]
                                                              for e in res.errors],
                                        caption="Invalid windows: each is a clear error.")
    res.figures["window"] = _window_figure(ctx.path("window.png"), curves, limits, spacing, size, warned_at,
                                           params.dpi)
    return res


def _window_figure(path, curves, limits, spacing, size, warned_at, dpi) -> Path:
    fig = figure(10.0, 3.8, dpi)
    ax, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    colors = {"face centre": "tab:blue", "edge midpoint": "tab:orange", "corner": "tab:green"}
    for name, pts in curves.items():
        h = np.array([p[0] for p in pts])
        ax.loglog(h, np.maximum([p[1] for p in pts], 1e-3), "o", ms=4, color=colors[name],
                  label=f"{name} (mesh)")
        ax.loglog(h, [p[2] for p in pts], "-", color=colors[name], lw=1, label=f"{name} (exact)")
        ax.axhline(limits[name], color=colors[name], ls=":", lw=0.8)
        ax2.loglog(h, np.maximum([p[3] for p in pts], 1e-16), "o-", ms=3, color=colors[name], label=name)
    for a in (ax, ax2):
        a.axvline(spacing, color="k", ls="--", lw=0.8)
        a.axvline(size, color="k", ls="-.", lw=0.8)
        if warned_at:
            a.axvspan(min(warned_at) / 1.2, max(warned_at) * 1.1, color="red", alpha=0.08, lw=0)
        a.set_xlabel("window h (dashed: quadrature spacing, dash-dot: object size)")
        a.grid(alpha=0.3, which="both")
    ax.set_ylabel("rho_0 (0 drawn at 1e-3)")
    ax.set_ylim(5e-4, None)
    ax.set_title("rho_0 against h (dotted: 1/2, 1/4, 1/8; red: warned)", fontsize=9)
    ax.legend(fontsize=6, ncol=2)
    ax2.set_ylabel("|rho_0 - exact| / exact")
    ax2.set_title("relative error against the exact box value", fontsize=9)
    ax2.legend(fontsize=7)
    return save(fig, path)
