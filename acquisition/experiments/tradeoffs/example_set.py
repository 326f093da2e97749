"""Tradeoffs studies on one example set: Hermite ``orders``, stamp ``resolution``, number of ``examples``."""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np

from ddenrich.descriptors import DescriptorWarning, site_descriptor
from ddenrich.runtime import BlendModel, Enricher, ExampleSet, KernelWidths, sample_stamp, stamp_coordinates

from ...scene.config import load_scene
from ...sites.segmentation import segment_sites
from .._acquire import acquire_points, press
from .._figures import figure, save
from .._geometry import cube_classes, grid_points, on_top_face, purity, top_face
from .._loo import default_sizes, draw_subsets, loo_curve
from .._runner import Context, Table
from .._scenes import coarse_scene, override_scene
from .._stats import pooled_rms
from ._studies import STUDIES, StudyResult, TradeoffsParams, load_average, median_time

__all__ = ["study_orders", "study_resolution", "study_examples"]


def _example_set(params, ctx, state):
    """The example set at the largest orders and G = resolution_max (acquired once)."""
    if "examples" in state:
        return state["examples"]
    base = state["base"]
    lo, hi, _ = top_face(base)
    rng = np.random.default_rng(params.seed)
    xy = grid_points(lo, hi, params.grid, params.jitter, rng)
    n_rho, n_u = max(params.site_orders), max(params.deformation_orders)
    ctx.log(f"  example set: {len(xy)} contacts x {len(params.example_depths)} depths, N_rho {n_rho}, N_u "
            f"{n_u}, G {params.resolution_max} (load {load_average()})")
    acq = acquire_points(
        base, ctx.out_dir / "examples", on_top_face(base, xy), [press(params.example_depths)],
        changes={"mesh.coarse_size": params.coarse_size, "mesh.fine_size": params.fine_size,
                 "mesh.degree": params.degree, "stamp.resolution": params.resolution_max,
                 "descriptors.site_order": n_rho, "descriptors.deformation_order": n_u},
        header=f"Written by the tradeoffs experiment (example set) from {params.scene} with overrides.",
        log=ctx.log, progress=ctx.verbose)
    if acq.examples.n < 3:
        raise RuntimeError(f"tradeoffs: only {acq.examples.n} usable examples in the example set; expected "
                           ">= 3")
    state["examples"] = acq
    return acq


def _truncated(ex, n_rho: int, n_u: int, G: int | None = None):
    """The example set with descriptors truncated to the orders and stamps subsampled to G."""
    site_length = sum(3 ** k for k in range(n_rho + 1))  # D_rho: rho_0..rho_N concatenated
    deformation_length = sum(3 ** (k + 1) for k in range(1, n_u + 1))  # D_u: mu_1..mu_N
    stamps, masks = ex.stamps, ex.masks
    if G is not None and G != ex.resolution:
        k = (ex.resolution - 1) // (G - 1)
        stamps, masks = stamps[:, ::k, ::k], masks[:, ::k, ::k]
    return ExampleSet.from_arrays(ex.site[:, :site_length], ex.deformation[:, :deformation_length],
                                  stamps, masks, stamp_radius=ex.stamp_radius, keys=ex.keys, h=ex.h,
                                  site_order=n_rho, deformation_order=n_u, descriptor=ex.descriptor)


def _fit(params, ex, *, top_k=8):
    return KernelWidths(metric=params.metric, blend=params.blend, grid=params.fit_grid, top_k=top_k,
                        score="loo").fit(ex)


def _frame_setup(acq, params):
    """A contact on the coarse object and a synthetic dent there: (p (3,), U (M, 3))."""
    rec = acq.record
    P, N = rec.surface_points, rec.surface_normals
    target = np.array([params.point[0], params.point[1], P[:, 2].max()])
    up = N[:, 2] > 0.9
    i = np.flatnonzero(up)[np.argmin(np.linalg.norm(P[up] - target, axis=1))]
    p = P[i]
    r = float(acq.cfg.tool.params.radius)
    depth = float(np.median(params.example_depths))
    w = np.exp(-((rec.points - p) ** 2).sum(axis=1) / (2 * r * r))
    U = -depth * w[:, None] * N[i][None, :]
    return p, U


def _query(ex):
    """A query between two examples (the mean of the first and the last key): not next to a
    key, where the run-time weights recompute the distances exactly (a slower path)."""
    return 0.5 * (ex.site[0] + ex.site[-1]), 0.5 * (ex.deformation[0] + ex.deformation[-1])


def _runtime_costs(params, acq, ex, *, frame: bool = True) -> dict:
    """Median run-time costs of a model fitted to ``ex``: weights, stamp blend, frame, bind."""
    from threadpoolctl import threadpool_limits

    kw = _fit(params, ex)
    enr = Enricher(kw.model_)
    s, d = _query(ex)
    out = {"loo": float(kw.loo_error_)}
    with threadpool_limits(limits=1, user_api="blas"):
        out["weights_us"] = 1e6 * median_time(lambda: enr.weights(s, d), params.repeats)
        out["stamp_us"] = 1e6 * median_time(lambda: enr.stamp(s, d), params.repeats)
        if frame:
            rec = acq.record
            t0 = time.process_time()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                bound = enr.bind(rec.points, rec.volumes, rec.surface_points, rec.surface_normals,
                                 rec.surface_triangles, density=rec.density)
            out["bind_s"] = time.process_time() - t0
            out["surface_vertices"] = int(len(rec.surface_points))
            p, U = _frame_setup(acq, params)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                out["frame_us"] = 1e6 * median_time(lambda: bound.enrich(p, U), max(params.repeats // 4, 3))
    return out


@STUDIES.register("orders", TradeoffsParams,
                  "Hermite orders N_rho and N_u: cube segmentation purity, LOO error, run-time cost")
def study_orders(params: TradeoffsParams, ctx: Context, state: dict) -> StudyResult:
    import sklearn.cluster  # noqa: F401  (load its OpenMP runtime first, so threadpoolctl limits it)
    from threadpoolctl import threadpool_limits

    res = StudyResult()
    # segmentation quality on the cube
    from sklearn.metrics import normalized_mutual_info_score

    cube = load_scene(ctx.resolve(params.cube_scene))
    seg_rows = []
    seg = {}
    for n_rho in params.site_orders:
        cfg = override_scene(cube, regions=params.cube_regions, coarse_size=params.cube_coarse_size,
                             site_order=n_rho, where="experiment.cube_scene")
        scene = coarse_scene(cfg, ctx.out_dir / "meshes" / "cube")
        surf = scene.surface
        h = cfg.descriptors.window
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DescriptorWarning)
            with threadpool_limits(limits=1):
                t_site = median_time(lambda: site_descriptor(
                    scene.points, scene.volumes, surf.points, h, n_rho, density=scene.density,
                    normalization=cfg.descriptors.normalization, cutoff=cfg.descriptors.cutoff), 3, warmup=0)
                t0 = time.perf_counter()
                sg = segment_sites(scene.points, scene.volumes, surf.points, surf.normals, cfg.descriptors,
                                   cfg.sites, scene.density)
                t_seg = time.perf_counter() - t0
        lo, hi = scene.nodes.min(axis=0), scene.nodes.max(axis=0)
        classes = cube_classes(surf.points, lo, hi, params.class_radius * h)
        pur = purity(sg.labels, classes)
        nmi = float(normalized_mutual_info_score(classes, sg.labels))
        seg[n_rho] = (pur, nmi, t_site / len(surf.points))
        seg_rows.append([n_rho, sg.vectors.shape[1], len(surf.points), pur, nmi,
                         1e6 * t_site / len(surf.points), t_seg])
        res.metrics[f"cube_purity_Nrho{n_rho}"] = pur
        ctx.log(f"    cube N_rho {n_rho}: purity {pur:.3f}, NMI {nmi:.3f}, site descriptor "
                f"{1e6 * t_site / len(surf.points):.0f} us/vertex")
    res.tables["orders_segmentation"] = Table(
        ["N_rho", "D_rho", "surface vertices", "cube purity", "NMI", "site descriptor us/vertex",
         "segment_sites s"],
        seg_rows,
        caption=(f"k-means (k = {params.cube_regions}) on the cube ({params.cube_scene}, coarse size "
                 f"{params.cube_coarse_size:g}) scored against corner/edge/face classes (within "
                 f"{params.class_radius:g} h), as in the segmentation experiment; the site descriptor's "
                 f"batch cost per surface vertex (reference implementation, load {load_average()})."))

    # LOO error of the truncated descriptors
    acq = _example_set(params, ctx, state)
    G = params.loo_resolution
    loo = np.full((len(params.site_orders), len(params.deformation_orders)), np.nan)
    with threadpool_limits(limits=1, user_api="blas"):
        for a, n_rho in enumerate(params.site_orders):
            for b, n_u in enumerate(params.deformation_orders):
                loo[a, b] = _fit(params, _truncated(acq.examples, n_rho, n_u, G), top_k=None).loo_error_
    sub = _truncated(acq.examples, 0, 1, G)
    ref = pooled_rms(sub.stamps, sub.masks)
    res.tables["orders_loo"] = Table(
        ["N_rho \\ N_u"] + [f"N_u {n}" for n in params.deformation_orders],
        [[n_rho] + [float(v / ref) for v in loo[a]] for a, n_rho in enumerate(params.site_orders)],
        caption=(f"LOO RMS error at the LOO-optimal widths ({params.metric}, {params.blend}) relative to the "
                 f"examples' RMS detail ({ref:.3g}), {acq.examples.n} examples, G = {G}; descriptors "
                 f"truncated from the acquisition's N_rho = {max(params.site_orders)}, N_u = "
                 f"{max(params.deformation_orders)}."))
    # run-time costs along the two 1-D sweeps
    n_rho0 = 3 if 3 in params.site_orders else params.site_orders[-1]
    n_u0 = 2 if 2 in params.deformation_orders else params.deformation_orders[0]
    sweep = [(n, n_u0) for n in params.site_orders] + [(n_rho0, n) for n in params.deformation_orders
                                                       if n != n_u0]
    cost_rows, series = [], {"N_rho (N_u = %d)" % n_u0: [], "N_u (N_rho = %d)" % n_rho0: []}
    for n_rho, n_u in sweep:
        c = _runtime_costs(params, acq, _truncated(acq.examples, n_rho, n_u, G))
        a, b = params.site_orders.index(n_rho), params.deformation_orders.index(n_u)
        rel = float(loo[a, b] / ref)
        cost_rows.append([n_rho, n_u, rel, c["weights_us"], c["stamp_us"], c["frame_us"], c["bind_s"],
                          1e6 * c["bind_s"] / c["surface_vertices"]])
        name = "N_rho (N_u = %d)" % n_u0 if n_u == n_u0 else "N_u (N_rho = %d)" % n_rho0
        series[name].append((1e-6 * c["frame_us"], rel, f"{n_rho}/{n_u}"))
        if n_rho == n_rho0 and n_u == n_u0:
            series["N_u (N_rho = %d)" % n_rho0].append((1e-6 * c["frame_us"], rel, f"{n_rho}/{n_u}"))
        res.metrics[f"frame_us_{n_rho}_{n_u}"] = c["frame_us"]
        res.metrics[f"loo_relative_{n_rho}_{n_u}"] = rel
    for k in series:
        series[k].sort(key=lambda t: t[2])
    res.tables["orders_runtime"] = Table(
        ["N_rho", "N_u", "LOO error (rel.)", "weights us", "stamp blend us", "frame us", "bind s",
         "bind us/vertex"], cost_rows,
        caption=(f"Run-time cost of a model at each pair (top_k 8, {acq.examples.n} examples, G = {G}): "
                 f"Enricher.weights and Enricher.stamp (best of {params.repeats} samples, CPU time), a whole "
                 f"BoundEnricher.enrich frame on the coarse pillow ({len(acq.record.surface_points)} surface "
                 "vertices; a synthetic dent), and bind (site descriptors of every surface vertex). One BLAS "
                 f"thread; load {load_average()}."))
    res.speed = {"x": "frame time [s]", "y": "LOO error (rel.)", "series": series, "logx": True,
                 "logy": False, "title": "orders N_rho / N_u"}
    res.figures["orders"] = _orders_figure(ctx.path("orders.png"), params, seg, loo / ref, cost_rows)
    pur = {n: seg[n][0] for n in seg}
    best = min(((a, b) for a in range(loo.shape[0]) for b in range(loo.shape[1])), key=lambda ab: loo[ab])
    res.metrics["best_orders"] = f"{params.site_orders[best[0]]}/{params.deformation_orders[best[1]]}"
    res.text = ("Cube purity by N_rho: " + ", ".join(f"{n}: {p:.2f}" for n, p in pur.items()) +
                f". LOO error (relative) is smallest at N_rho/N_u = {res.metrics['best_orders']} "
                f"({loo[best] / ref:.3f}); at the defaults 3/2 it is "
                f"{res.metrics.get('loo_relative_3_2', float('nan')):.3f}.")
    return res


def _orders_figure(path, params, seg, loo_rel, cost_rows) -> Path:
    fig = figure(14.0, 3.9, params.dpi)
    ax1, ax2, ax3 = (fig.add_subplot(1, 3, k) for k in (1, 2, 3))
    ns = list(seg)
    ax1.plot([1e6 * seg[n][2] for n in ns], [seg[n][0] for n in ns], "o-", color="tab:blue", label="purity")
    ax1.plot([1e6 * seg[n][2] for n in ns], [seg[n][1] for n in ns], "s--", color="tab:orange", label="NMI")
    for n in ns:
        ax1.annotate(f"N_rho {n}", (1e6 * seg[n][2], seg[n][0]), fontsize=7, xytext=(3, -10),
                     textcoords="offset points")
    ax1.set_xlabel("site descriptor cost [us per vertex]")
    ax1.set_ylabel("cube segmentation score")
    ax1.set_title("segmentation quality vs site descriptor cost", fontsize=9)
    ax1.set_ylim(0, 1.05)
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=8)
    im = ax2.imshow(loo_rel, cmap="viridis", aspect="auto", origin="lower")
    for a in range(loo_rel.shape[0]):
        for b in range(loo_rel.shape[1]):
            ax2.text(b, a, f"{loo_rel[a, b]:.3f}", ha="center", va="center", fontsize=7, color="w")
    ax2.set_xticks(range(len(params.deformation_orders)), [str(n) for n in params.deformation_orders])
    ax2.set_yticks(range(len(params.site_orders)), [str(n) for n in params.site_orders])
    ax2.set_xlabel("N_u")
    ax2.set_ylabel("N_rho")
    ax2.set_title("LOO error / RMS detail", fontsize=9)
    fig.colorbar(im, ax=ax2, fraction=0.046)
    for sel, color, label in ((lambda r: r[1] == cost_rows[0][1], "tab:green", "vary N_rho"),
                              (lambda r: r[0] == 3, "tab:red", "vary N_u (N_rho 3)")):
        rows = [r for r in cost_rows if sel(r)]
        ax3.plot([r[5] for r in rows], [r[2] for r in rows], "o-", color=color, label=label)
        for r in rows:
            ax3.annotate(f"{r[0]}/{r[1]}", (r[5], r[2]), fontsize=7, xytext=(3, 3),
                         textcoords="offset points")
    ax3.set_xlabel("enriched frame [us] (one contact)")
    ax3.set_ylabel("LOO error / RMS detail")
    ax3.set_title("speed vs accuracy: orders N_rho/N_u", fontsize=9)
    ax3.grid(alpha=0.3)
    ax3.legend(fontsize=8)
    return save(fig, path)


@STUDIES.register("resolution", TradeoffsParams,
                  "stamp resolution G: stamp accuracy against the finest G, run-time blend cost")
def study_resolution(params: TradeoffsParams, ctx: Context, state: dict) -> StudyResult:
    from threadpoolctl import threadpool_limits

    acq = _example_set(params, ctx, state)
    ex = acq.examples
    Gm, R = ex.resolution, ex.stamp_radius
    phi = stamp_coordinates(R, Gm)
    a, b = np.meshgrid(phi, phi, indexing="ij")
    coords = np.column_stack([a.ravel(), b.ravel()])
    res = StudyResult()
    rows, series = [], {"G": []}
    n_rho, n_u = (3 if 3 in params.site_orders else max(params.site_orders)), \
                 (2 if 2 in params.deformation_orders else max(params.deformation_orders))
    for G in list(params.resolutions) + [Gm]:
        k = (Gm - 1) // (G - 1)
        num = den = 0.0
        for i in range(ex.n):
            st, mk = ex.stamps[i, ::k, ::k], ex.masks[i, ::k, ::k]
            v = sample_stamp(st, R, coords, mask=mk).reshape(Gm, Gm, 3)
            m = ex.masks[i]
            num += float(((v - ex.stamps[i])[m] ** 2).sum())
            den += float((ex.stamps[i][m] ** 2).sum())
        err = float(np.sqrt(num / den)) if den > 0 else float("inf")
        sub = _truncated(ex, n_rho, n_u, G)
        with threadpool_limits(limits=1, user_api="blas"):
            c = _runtime_costs(params, acq, sub)
        rows.append([G, 2 * R / (G - 1), err, c["loo"], c["stamp_us"], c["frame_us"],
                     G * G * 3 * 8 * ex.n / 2**20])
        if G < Gm:  # G_max against itself is exact by construction
            series["G"].append((1e-6 * c["frame_us"], err, f"{G}"))
        res.metrics[f"error_G{G}"] = err
        res.metrics[f"frame_us_G{G}"] = c["frame_us"]
        ctx.log(f"    G {G}: lookup error {err:.3g}, stamp blend {c['stamp_us']:.0f} us, frame "
                f"{c['frame_us']:.0f} us")
    res.tables["resolution"] = Table(
        ["G", "node spacing", "lookup error vs G_max (rel.)", "LOO error", "stamp blend us", "frame us",
         "model stamps MiB"], rows,
        caption=(f"Stamps of the {ex.n} examples at G (every k-th node of the G_max = {Gm} stamps: exact), "
                 "looked up bilinearly (mask-aware) at the G_max nodes against the G_max stamps: RMS over "
                 "the covered nodes relative to their RMS. LOO error at G (absolute, "
                 f"{acq.cfg.scene.units}); Enricher.stamp and a whole frame (N_rho {n_rho}, N_u {n_u}, top_k "
                 f"8), best of repeated samples in CPU time, one BLAS thread, load {load_average()}."))
    res.speed = {"x": "frame time [s]", "y": "stamp lookup error vs G_max (rel.)", "series": series,
                 "logx": True, "logy": True, "title": "stamp resolution G"}
    res.figures["resolution"] = _resolution_figure(ctx.path("resolution.png"), params, rows, Gm)
    fin = [r for r in rows if r[0] < Gm]
    if len(fin) >= 2:
        g = np.log([r[0] - 1 for r in fin])
        e = np.log([max(r[2], 1e-16) for r in fin])
        res.metrics["lookup_error_order"] = float(-np.polyfit(g, e, 1)[0])
    res.text = ("Lookup error against G_max: " + ", ".join(f"G {r[0]}: {r[2]:.2g}" for r in rows if r[0] < Gm)
                + (f" (order {res.metrics['lookup_error_order']:.2f} in the node spacing)"
                   if "lookup_error_order" in res.metrics else "") +
                "; frame cost " + ", ".join(f"G {r[0]}: {r[5]:.0f} us" for r in rows) + ".")
    return res


def _resolution_figure(path, params, rows, Gm) -> Path:
    fig = figure(10.0, 3.8, params.dpi)
    ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    fin = [r for r in rows if r[0] < Gm]
    ax1.loglog([r[0] for r in fin], [r[2] for r in fin], "o-", color="tab:blue",
               label="lookup error vs G_max")
    ax1.set_xlabel("stamp resolution G")
    ax1.set_ylabel("relative RMS error")
    ax1.set_title(f"stamp accuracy against G_max = {Gm}", fontsize=9)
    ax1.grid(alpha=0.3, which="both")
    ax1.legend(fontsize=8)
    ax2.loglog([r[5] for r in fin], [r[2] for r in fin], "o-", color="tab:red", label="whole frame")
    ax2.loglog([r[4] for r in fin], [r[2] for r in fin], "s--", color="tab:orange",
               label="Enricher.stamp (blend)")
    for r in fin:
        ax2.annotate(f"G {r[0]}", (r[5], r[2]), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax2.set_xlabel("run-time cost [us]")
    ax2.set_ylabel("lookup error vs G_max (rel.)")
    ax2.set_title("speed vs accuracy: stamp resolution", fontsize=9)
    ax2.grid(alpha=0.3, which="both")
    ax2.legend(fontsize=8)
    return save(fig, path)


@STUDIES.register("examples", TradeoffsParams,
                  "number of examples N: LOO error against acquisition and run-time cost")
def study_examples(params: TradeoffsParams, ctx: Context, state: dict) -> StudyResult:
    from threadpoolctl import threadpool_limits

    acq = _example_set(params, ctx, state)
    n_rho, n_u = (3 if 3 in params.site_orders else max(params.site_orders)), \
                 (2 if 2 in params.deformation_orders else max(params.deformation_orders))
    ex = _truncated(acq.examples, n_rho, n_u, params.loo_resolution)
    rng = np.random.default_rng(params.seed + 1)
    subsets = draw_subsets(ex.n, default_sizes(ex.n, 12), params.draws, rng)
    fit = {"grid": params.fit_grid}
    with threadpool_limits(limits=1, user_api="blas"):
        curve = loo_curve(ex, subsets, metric=params.metric, blend=params.blend, fit=fit)
    ref = pooled_rms(ex.stamps, ex.masks)
    per_example = acq.solve_seconds / max(acq.examples.n, 1)
    # run-time weights cost vs N (real keys; synthetic beyond the example set)
    sizes_t = sorted(set(params.timing_sizes))
    costs = {}
    with threadpool_limits(limits=1, user_api="blas"):
        for N in sizes_t:
            idx = rng.integers(0, ex.n, N) if N > ex.n else rng.choice(ex.n, N, replace=False)
            site, deform = ex.site[idx], ex.deformation[idx]
            if N > ex.n:  # repeated keys made distinct (the cost depends only on N and D)
                site = site + 1e-3 * np.abs(ex.site).mean() * rng.standard_normal(site.shape)
                deform = deform + 1e-3 * np.abs(ex.deformation).mean() * rng.standard_normal(deform.shape)
            sub = ExampleSet.from_arrays(site, deform, ex.stamps[idx], ex.masks[idx],
                                         stamp_radius=ex.stamp_radius, h=ex.h, site_order=n_rho,
                                         deformation_order=n_u, descriptor=ex.descriptor)
            model = BlendModel.fit(sub, 0.05, 0.3, blend=params.blend, metric=params.metric,
                                   regularization=1e-6, top_k=8)
            enr = Enricher(model)
            s, d = _query(ex)
            costs[N] = (1e6 * median_time(lambda: enr.weights(s, d), params.repeats),
                        1e6 * median_time(lambda: enr.stamp(s, d), params.repeats))
    res = StudyResult()
    rows = []
    for i, N in enumerate(curve["sizes"]):
        e = np.asarray(curve["errors"][i], float)
        e = e[np.isfinite(e)]
        rows.append([N, len(curve["errors"][i]), float(e.mean() / ref) if len(e) else None,
                     float(e.std() / ref) if len(e) else None, N * per_example,
                     float(np.median(curve["seconds"][i]))])
    res.tables["examples_loo"] = Table(
        ["N", "draws", "LOO error (rel., mean)", "std", "acquisition s (N x per-example solve)",
         "fit s (LOO search)"],
        rows,
        caption=(f"LOO RMS at the LOO-optimal widths ({params.metric}, {params.blend}, {params.fit_grid}^2 "
                 f"grid) on random subsets of the {ex.n}-example set, relative to its RMS detail "
                 f"({ref:.3g}); acquisition cost: N x the mean fine-solve time per example "
                 f"({per_example:.1f} s, as stored; each solve yields {len(params.example_depths)} "
                 f"examples). Load {load_average()}."))
    res.tables["examples_runtime"] = Table(
        ["N", "weights us", "weights + top-8 blend us", "keys"],
        [[N, costs[N][0], costs[N][1], "real" if N <= ex.n else "synthetic (real keys + noise)"]
         for N in sizes_t],
        caption=(f"Run-time cost against N (D_rho {ex.site.shape[1]}, D_u {ex.deformation.shape[1]}, G "
                 f"{ex.resolution}): best of {params.repeats} samples in CPU time, one BLAS thread, load "
                 f"{load_average()}."))
    series = {"acquisition": [(r[4], r[2], str(r[0])) for r in rows if r[2] is not None]}
    res.speed = {"x": "acquisition time [s] (N x solve per example)", "y": "LOO error (rel.)",
                 "series": series, "logx": True, "logy": False, "title": "number of examples N"}
    res.figures["examples"] = _examples_figure(ctx.path("examples.png"), params, rows, costs, ex.n)
    res.metrics.update({"loo_relative_all": rows[-1][2], "loo_relative_n2": rows[0][2],
                        "weights_us_N1000": costs.get(1000, (None,))[0], "per_example_solve_s": per_example})
    res.text = (f"LOO error (relative) {rows[0][2]:.2f} at N = {rows[0][0]} to {rows[-1][2]:.2f} at N = "
                f"{rows[-1][0]}; weights "
                "cost " + ", ".join(f"N {N}: {costs[N][0]:.0f} us" for N in sizes_t) + ".")
    return res


def _examples_figure(path, params, rows, costs, n_real) -> Path:
    fig = figure(10.0, 3.8, params.dpi)
    ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    pts = [r for r in rows if r[2] is not None]
    ax1.errorbar([r[4] for r in pts], [r[2] for r in pts], yerr=[r[3] for r in pts], fmt="o-", ms=3,
                 color="tab:blue", capsize=2)
    for r in pts[::max(len(pts) // 8, 1)]:
        ax1.annotate(f"N {r[0]}", (r[4], r[2]), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax1.set_xscale("log")
    ax1.set_xlabel("acquisition time [s] (N x mean solve time per example)")
    ax1.set_ylabel("LOO error / RMS detail")
    ax1.set_title("speed vs accuracy: number of examples", fontsize=9)
    ax1.grid(alpha=0.3, which="both")
    Ns = sorted(costs)
    ax2.loglog(Ns, [costs[N][0] for N in Ns], "o-", color="tab:red", label="Enricher.weights")
    ax2.loglog(Ns, [costs[N][1] for N in Ns], "s--", color="tab:orange", label="weights + top-8 blend")
    ax2.loglog([r[0] for r in pts], [1e6 * r[5] for r in pts], "^:", color="tab:gray",
               label="offline LOO fit")
    ax2.axvline(n_real, color="k", ls=":", lw=0.8)
    ax2.set_xlabel("N (right of the dotted line: synthetic keys)")
    ax2.set_ylabel("cost [us]")
    ax2.set_title("cost against N", fontsize=9)
    ax2.grid(alpha=0.3, which="both")
    ax2.legend(fontsize=8)
    return save(fig, path)
