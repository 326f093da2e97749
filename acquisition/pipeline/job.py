"""The default job, ``ddenrich run SCENE``: the whole pipeline and a report.

    mesh -> segment -> acquire      (pipeline.acquire; resumable)
    fit                             (runtime.KernelWidths; skipped when the stored model is
                                     current and was fitted with the same [fit] settings)
    runtime demo                    (a contact sliding over the surface, enriched every frame
                                     by ddenrich.runtime on a render surface finer than the
                                     coarse mesh; the coarse state comes from the coarse model
                                     under the examples' coupling, as a simulator's)
    unseen contacts                 (demo.heldout contacts no example saw, solved directly and
                                     predicted through the runtime: the report's yardstick)
    report                          (<output>/report/: README.md, results.json, figures,
                                     ParaView files)
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ddenrich.database import ExampleDatabase
from ddenrich.runtime import Enricher, KernelWidths

from .._fenics import MPI
from .._rows import index_of_rows
from ..coarse.native_contact import NATIVE_RULES
from ..coarse.simulate import CoarseSimulator
from ..mesh.meshing import build_coarse_mesh
from ..mesh.views import mesh_arrays
from ..scene.config import FIT_KEYS, SceneConfig, scene_hash
from ..sites.render import (
    plot_enriched_frame,
    plot_error_surface,
    plot_heldout_cut,
    subdivide_surface,
    subdivision_levels,
    write_surface_series,
)
from ..sites.segmentation import apply_transfer_floor
from .heldout import Yardstick, draw_contacts, heldout_task
from .progress import format_seconds
from .run import acquire
from .task import solve_task_fine, vertex_to_quadrature

__all__ = ["JobResult", "run_job", "fit_stage", "demo_stage", "heldout_stage"]


@dataclass
class JobResult:
    """Everything the report shows."""

    output: Path
    stages: dict = field(default_factory=dict)  # name -> seconds
    acquisition: dict = field(default_factory=dict)
    fit: dict = field(default_factory=dict)
    demo: dict = field(default_factory=dict)
    heldout: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)  # label -> path


def fit_stage(cfg: SceneConfig, db_path: Path, *, log=print) -> dict:
    """Fit the kernel widths unless the stored model is current for these [fit] settings."""
    settings = scene_hash(cfg, "fit")
    sidecar = cfg.output_dir / "report" / "fit_stage.json"
    with ExampleDatabase.open(db_path, "r") as db:
        info = db.model_info()
    if info is not None and not info["stale"] and sidecar.is_file():
        saved = json.loads(sidecar.read_text())
        if saved.get("settings") == settings and saved.get("written") == info["written"]:
            log(f"fit: reusing the stored model (sigma_rho {saved['sigma_rho']:.4g}, "
                f"sigma_u {saved['sigma_u']:.4g}, LOO RMS {saved['loo_error']:.4g})")
            return {**saved, "reused": True}

    f = cfg.fit
    settings_kw = {k: getattr(f, k) for k in FIT_KEYS + ("transfer_floor",)}
    t0 = time.perf_counter()
    with ExampleDatabase.open(db_path, "a") as db:
        record = db.object(cfg.scene.name) if cfg.scene.name in db.object_names() else None
        settings_kw, floor = apply_transfer_floor(settings_kw, record)
        kw = KernelWidths(**settings_kw).fit(db).save(db)
        written = db.model_info()["written"]
    out = {
        "reused": False, "settings": settings, "written": written, "examples": int(kw.n_examples_),
        "sigma_rho": float(kw.sigma_rho_), "sigma_u": float(kw.sigma_u_), "loo_error": float(kw.loo_error_),
        "at_grid_edge": bool(kw.at_grid_edge_), "seconds": time.perf_counter() - t0,
        "blend": f.blend, "metric": f.metric, "sigma_rho_floor": floor, "cv": f.cv,
    }
    if cfg.output.figures:
        out["figure"] = str(plot_error_surface(kw, cfg.output_dir / "report" / "fit_error_surface.png"))
    sidecar.parent.mkdir(parents=True, exist_ok=True)
    sidecar.write_text(json.dumps(out, indent=2))
    log(f"fit: {out['examples']} examples, sigma_rho {out['sigma_rho']:.4g}"
        + (f" (floor {floor:.3g}: the regions' site spread)" if floor else "")
        + f", sigma_u {out['sigma_u']:.4g}, LOO RMS {out['loo_error']:.4g}"
        + (" (leave-one-point-out)" if f.cv == "point" else "") + f" ({format_seconds(out['seconds'])})")
    return out


def _path_on_surface(record, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Contact points (frames, 3) and normals sliding across the up-facing surface.

    A straight line along the longer horizontal extent of the up-facing surface vertices
    (n_z > 0.9) through the acquisition point of the largest up-facing region (so the path
    crosses an example's own site and the rest of its region), half that extent long and
    kept inside it; each point is the nearest up-facing surface vertex (the runtime
    projects it onto the surface).
    """
    P, N = record.surface_points, record.surface_normals
    up = N[:, 2] > 0.9
    if not up.any():
        up = N[:, 2] >= N[:, 2].max() - 1e-9
    top = P[up]
    lo, hi = top.min(axis=0), top.max(axis=0)
    axis = 0 if hi[0] - lo[0] >= hi[1] - lo[1] else 1
    length = 0.5 * (hi[axis] - lo[axis])
    centre = 0.5 * (lo + hi)
    if record.acquisition_vertices is not None and record.labels is not None:
        candidates = [int(a) for a in record.acquisition_vertices if up[int(a)]]
        if candidates:
            sizes = np.bincount(record.labels)
            centre = P[max(candidates, key=lambda a: sizes[record.labels[a]])].copy()
    start = np.clip(centre[axis] - 0.5 * length, lo[axis], hi[axis] - length)
    targets = np.repeat(centre[None, :], frames, axis=0)
    targets[:, axis] = start + np.linspace(0.0, length, frames)
    d = ((top[None, :, :2] - targets[:, None, :2]) ** 2).sum(-1)
    idx = np.flatnonzero(up)[d.argmin(axis=1)]
    return P[idx], N[idx]


def demo_stage(cfg: SceneConfig, db_path: Path, *, frames: int | None = None, log=print) -> tuple[dict, dict]:
    """The runtime demo: enrich a sliding contact; returns (figures, files)."""
    frames = frames or cfg.demo.frames
    with ExampleDatabase.open(db_path, "r") as db:
        rec = db.object(cfg.scene.name)
        depths = [e.params.get("depth") for e in db.examples() if e.pattern == "press"]
    depth = float(np.median(depths)) if depths else 0.5 * cfg.tool.params.radius
    enricher = Enricher.load(db_path)
    render, levels = _render_surface(cfg, rec)
    t0 = time.perf_counter()
    bound = enricher.bind(rec.points, rec.volumes, render.points, render.normals, render.triangles)
    bind_s = time.perf_counter() - t0

    coarse = build_coarse_mesh(cfg, comm=MPI.COMM_SELF)
    sim = CoarseSimulator(coarse, cfg, coupling=enricher.coupling)
    _, tets = mesh_arrays(coarse.mesh)
    surface_nodes = index_of_rows(sim.vertex_points, rec.surface_points, "coarse surface vertices")
    contacts, normals = _path_on_surface(rec, frames)
    R = float(cfg.tool.params.radius)
    series, enrich_s, sim_s, weights_top, mu_norms, inside = [], [], [], [], [], []
    for i, (p, n) in enumerate(zip(contacts, normals)):
        t1 = time.perf_counter()
        u_nodes = sim.press(p, n, depth)  # (P, 3) at the coarse mesh vertices, under the examples' coupling
        sim_s.append(time.perf_counter() - t1)
        u = vertex_to_quadrature(u_nodes, tets, cfg.descriptors.quadrature)
        u_render = render.interpolate(u_nodes[surface_nodes])
        t2 = time.perf_counter()
        res = bound.enrich(p, u, surface_displacement=u_render, tool=(p + (R - depth) * n, R))
        enrich_s.append(time.perf_counter() - t2)
        inside.append((res.penetration_before, res.penetration_after))
        coarse_pos = render.points + u_render
        series.append({"positions": coarse_pos + res.offsets, "offset": res.offsets,
                       "coarse": coarse_pos, "u": u_render})
        weights_top.append(float(np.max(res.weights)) if np.size(res.weights) else float("nan"))
        mu_norms.append(float(np.linalg.norm(res.deformation)))
    offsets_max = [float(np.linalg.norm(f["offset"], axis=1).max()) for f in series]
    shown = int(np.argmax(offsets_max))  # the picture shows the most enriched frame
    out_dir = cfg.output_dir / "report"
    files, figs = {}, {}
    if cfg.output.paraview:
        files["enriched frames (ParaView)"] = str(write_surface_series(
            out_dir / "enriched_frames.pvd", render.points, render.triangles,
            [{"positions": f["positions"], "offset": f["offset"]} for f in series]))
        files["coarse frames (ParaView)"] = str(write_surface_series(
            out_dir / "coarse_frames.pvd", render.points, render.triangles,
            [{"positions": f["coarse"], "u": f["u"]} for f in series]))
    if cfg.output.figures:
        figs["enriched frame"] = str(plot_enriched_frame(
            out_dir / "enriched_frame.png", render.points, series[shown]["coarse"],
            series[shown]["positions"], render.triangles, contacts[shown], normals[shown], cfg.stamp.radius,
            title=f"{cfg.scene.name}: frame {shown} of {frames} (the largest enrichment), press depth "
                  f"{depth:.3g} {cfg.scene.units}"))
    enrich_ms = 1e3 * np.asarray(enrich_s)
    demo = {
        "frames": frames, "render_vertices": int(len(render.points)), "render_levels": levels,
        "quadrature_points": int(len(rec.points)), "bind_seconds": bind_s, "press_depth": depth,
        "enrich_ms_median": float(np.median(enrich_ms)), "enrich_ms_max": float(enrich_ms.max()),
        "coarse_solve_ms_median": float(1e3 * np.median(sim_s)),
        "max_offset": float(max(offsets_max)), "offsets_finite": bool(all(np.isfinite(f["offset"]).all()
                                                                          for f in series)),
        "largest_weight_median": float(np.nanmedian(weights_top)),
        "frame_max_offset": offsets_max, "frame_largest_weight": weights_top, "frame_shown": shown,
        "frame_deformation_norm": mu_norms,
        "frames_enriched": (int(sum(o > 0.1 * max(offsets_max) for o in offsets_max))
                            if max(offsets_max) > 0 else 0),
        "tool_penetration_before_max": float(max(b for b, _ in inside)),
        "tool_penetration_after_max": float(max(a for _, a in inside)),
        "coupling": repr(enricher.coupling), "stamp_kind": enricher.stamp_kind,
        "examples": enricher.n_examples, "stamp": f"{cfg.stamp.resolution}x{cfg.stamp.resolution}",
    }
    log(f"demo: {frames} frames on a {len(render.points)}-vertex render surface: enrich "
        f"{demo['enrich_ms_median']:.2f} ms/frame (median), coarse solve "
        f"{demo['coarse_solve_ms_median']:.0f} ms/frame, largest offset {demo['max_offset']:.3g} "
        f"{cfg.scene.units}")
    return demo, {**files, **figs}


def _render_surface(cfg: SceneConfig, rec):
    """(render surface, levels): the coarse surface subdivided to edges of about two stamp cells."""
    cell = 2 * cfg.stamp.radius / (cfg.stamp.resolution - 1)
    levels = subdivision_levels(rec.surface_points, rec.surface_triangles, 2 * cell)
    return subdivide_surface(rec.surface_points, rec.surface_triangles, rec.surface_normals, levels), levels


def heldout_stage(cfg: SceneConfig, db_path: Path, *, log=print) -> tuple[dict, dict]:
    """Unseen contacts for the report: solved directly with the fine model, predicted by the runtime.

    ``demo.heldout`` contacts drawn at random (seed ``demo.heldout_seed``) on the up-facing
    face (else inside the demo's region, the largest up-facing one), with the first pattern and a load drawn
    from its range (:mod:`ddenrich.acquisition.pipeline.heldout`); each fine solve is cached like the
    acquisition's. Returns (figures, files): per contact the ratio
    rms|s + e - s_fine| / rms|s - s_fine|, the errors, the penetration into the tool before and
    after ``enrich``, and the figure of the first.
    """
    if cfg.demo.heldout == 0:
        return {}, {}
    with ExampleDatabase.open(db_path, "r") as db:
        rec = db.object(cfg.scene.name)
    region = _demo_region(rec)
    try:  # on the up-facing face, where the demo slides
        contacts = draw_contacts(rec, cfg, {}, top=cfg.demo.heldout, seed=cfg.demo.heldout_seed, patterns=[0])
    except ValueError:  # an object without one: the demo's region
        contacts = draw_contacts(rec, cfg, {region: cfg.demo.heldout}, seed=cfg.demo.heldout_seed,
                                 patterns=[0])
    enricher = Enricher.load(db_path)
    coarse = build_coarse_mesh(cfg, comm=MPI.COMM_SELF)
    _, tets = mesh_arrays(coarse.mesh)
    render, _ = _render_surface(cfg, rec)
    yard = Yardstick(enricher, rec, tets, CoarseSimulator(coarse, cfg, coupling=enricher.coupling), render,
                     rule=cfg.descriptors.quadrature, baselines=NATIVE_RULES)
    rows, files = [], {}
    for c in contacts:
        t0 = time.perf_counter()
        fine = solve_task_fine(heldout_task(c, cfg.scene.name), cfg, MPI.COMM_SELF)
        if fine.status != "ok" or not fine.steps:
            log(f"held-out contact {c.index}: the fine solve failed ({fine.summary})")
            continue
        sc = yard.score(fine)
        # the better of the simulator's own contacts
        native = min(sc[f"native_error_{b}"] for b in NATIVE_RULES)
        rows.append({"contact": c.index, "point": list(c.point), "load": c.load, "ratio": sc["ratio"],
                     "error": sc["error"], "coarse_error": sc["coarse_error"], "oracle": sc["oracle"],
                     "native_error": native,
                     "native_ratio": sc["error"] / native if native > 0 else float("nan"),
                     "penetration_before": sc["penetration_before"],
                     "penetration_after": sc["penetration_after"], "seconds": time.perf_counter() - t0})
        log(f"held-out contact {c.index} at {np.round(c.point, 4).tolist()} ({c.kind}, "
            + ", ".join(f"{k} {v:.3g}" for k, v in c.load.items()) + f"): error {sc['error']:.3g} "
            f"{cfg.scene.units} against {native:.3g} for the simulator's own contact (ratio "
            f"{rows[-1]['native_ratio']:.2f}) and {sc['coarse_error']:.3g} for the kernel-coupled coarse "
            "surface")
        if cfg.output.figures and not files:
            files["unseen contact"] = str(plot_heldout_cut(
                cfg.output_dir / "report" / "unseen_contact.png", render, sc, cfg.stamp.radius,
                title=f"{cfg.scene.name}: unseen contact {c.index} ({c.kind}, "
                      + ", ".join(f"{k} {v:.3g}" for k, v in c.load.items()) + ")"))
    return {"contacts": rows, "region": int(region)}, files


def _demo_region(rec) -> int:
    """The region of the demo path's centre: the largest region with up-facing vertices."""
    up = rec.surface_normals[:, 2] > 0.9
    labels = np.asarray(rec.labels)
    sizes = np.bincount(labels)
    candidates = np.unique(labels[up]) if up.any() else np.unique(labels)
    return int(max(candidates, key=lambda r: sizes[r]))


def _task_of(key: str, pattern: str) -> str:
    """The task part of an example key (drop the load: one level, two for a shear)."""
    return key.rsplit("/", 2 if pattern == "shear" else 1)[0]


def _acquisition_table(db_path: Path) -> tuple[dict, list[list]]:
    """Per-task solver statistics and totals, from the database."""
    with ExampleDatabase.open(db_path, "r") as db:
        examples = db.examples(status=None)
        names = db.object_names()
        n_regions = int(db.object(names[0]).attrs.get("regions", 0)) if names else 0
    tasks: dict[str, list] = {}
    for e in examples:
        tasks.setdefault(_task_of(e.key, e.pattern), []).append(e)
    rows = []
    for task, group in tasks.items():
        s = group[0].solver
        rel_pen = [e.solver.get("penetration", float("nan")) / e.params["depth"]
                   for e in group if e.status == "ok" and e.params.get("depth")]
        rows.append([task, s.get("status", group[0].status), s.get("dofs", ""), s.get("accepted_steps", ""),
                     s.get("steps", ""), s.get("newton_iterations", ""),
                     float(s.get("wall_time", float("nan"))),
                     100 * max(rel_pen) if rel_pen else float("nan")])
    ok = sum(e.status == "ok" for e in examples)
    totals = {"examples": len(examples), "ok": ok, "failed": len(examples) - ok, "tasks": len(rows),
              "regions": n_regions, "solve_seconds": float(np.nansum([r[6] for r in rows]))}
    return totals, rows


def _markdown_table(columns, rows) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in r) + " |"
              for r in rows]
    return "\n".join(lines)


def write_report(cfg: SceneConfig, result: JobResult) -> Path:
    """``<output>/report/README.md`` and ``results.json``: what ran, what it found, where the files are."""
    out = cfg.output_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    def rel(p) -> str:  # links relative to the report folder, so the folder can be moved
        return os.path.relpath(Path(p).resolve(), out.resolve())

    a, f, d = result.acquisition, result.fit, result.demo
    lines = [
        f"# ddenrich run: scene `{cfg.scene.name}`", "",
        cfg.scene.description, "",
        f"Config: `{cfg.source}`. Database: `{cfg.database_path}`. "
        f"Stages: " + ", ".join(f"{k} {format_seconds(v)}" for k, v in result.stages.items()) + ".", "",
        "## Segmentation", "",
        f"{a.get('regions', '?')} regions of the coarse surface (k-means on in-frame site descriptors, h = "
        f"{cfg.descriptors.window:g} {cfg.scene.units}); {_points_per_region(cfg)}.", "",
    ]
    seg_png = cfg.output_dir / "segmentation" / "regions.png"
    if seg_png.exists():
        lines += [f"![segmentation]({rel(seg_png)})", ""]
    lines += ["## Acquisition", "",
              f"{a.get('ok', 0)} examples ok, {a.get('failed', 0)} failed, from {a.get('tasks', 0)} fine "
              f"solves (P{cfg.mesh.degree}, fine size {cfg.mesh.fine_size:g}, solver {cfg.solver.linear}) "
              f"taking {format_seconds(a.get('solve_seconds', 0.0))} in all.", "",
              _markdown_table(["task", "status", "DOFs", "steps", "attempts", "Newton its", "time s",
                               "max penetration % of depth"], a.get("rows", [])), ""]
    lines += ["## Kernel widths (leave-one-out)", ""]
    if f:
        lines += [f"{f.get('examples', '?')} examples, blend `{f.get('blend')}`, metric `{f.get('metric')}`: "
                  f"sigma_rho = {f.get('sigma_rho', float('nan')):.4g}, sigma_u = "
                  f"{f.get('sigma_u', float('nan')):.4g}, "
                  f"LOO RMS stamp error {f.get('loo_error', float('nan')):.4g} {cfg.scene.units}"
                  + (f" (sigma_rho at the transfer floor {f['sigma_rho_floor']:.3g}, the median site "
                     "distance from a region's vertices to its acquisition "
                     "point)" if f.get("sigma_rho_floor") and f.get("at_grid_edge")
                     else " (minimum on the grid's border)" if f.get("at_grid_edge") else "") + ".", ""]
        if f.get("figure"):
            lines += [f"![LOO error surface]({rel(f['figure'])})", ""]
    lines += ["## Runtime demo", ""]
    if d:
        lines += [f"A contact slides across the top in {d['frames']} frames, pressed {d['press_depth']:.3g} "
                  f"{cfg.scene.units} deep; each frame the coarse model under the examples' coupling "
                  f"({d.get('coupling', '?')}) gives u, and "
                  f"`ddenrich.runtime` enriches a {d['render_vertices']}-vertex render surface "
                  f"({d['render_levels']} subdivisions of the coarse surface) from {d['examples']} examples.",
                  "", "| figure | value |", "|---|---|",
                  f"| enrich, median per frame | {d['enrich_ms_median']:.3f} ms |",
                  f"| enrich, slowest frame | {d['enrich_ms_max']:.3f} ms |",
                  f"| bind (once) | {1e3 * d['bind_seconds']:.1f} ms |",
                  f"| coarse solve per frame (not part of the runtime) | {d['coarse_solve_ms_median']:.0f} "
                  "ms |",
                  "| largest offset | "
                  f"{d['max_offset']:.3g} {cfg.scene.units} (frame {d.get('frame_shown', '?')}, pictured) |",
                  "| frames with an offset above 10 % of that | "
                  f"{d.get('frames_enriched', '?')} of {d['frames']} |",
                  f"| offsets finite in every frame | {d['offsets_finite']} |",
                  f"| deepest enriched vertex inside the tool, before / after `enrich(tool=...)` | "
                  f"{d.get('tool_penetration_before_max', float('nan')):.3g} / "
                  f"{d.get('tool_penetration_after_max', float('nan')):.2g} {cfg.scene.units} |", ""]
        if d.get("frames_enriched", d["frames"]) < d["frames"]:
            mu = d.get("frame_deformation_norm") or [float("nan")]
            lines += [f"In {d['frames'] - d['frames_enriched']} frames the enrichment is below 10 % of the "
                      "largest: the blend finds no example close in (site, deformation) there. Along the "
                      f"path the deformation descriptor's norm ranges from {min(mu):.3g} to {max(mu):.3g}. "
                      "Per-frame figures are in `results.json` (demo).", ""]
    if result.files.get("enriched frame"):
        lines += [f"![enriched frame]({rel(result.files['enriched frame'])})", ""]
    h = result.heldout
    if h.get("contacts"):
        u = cfg.scene.units
        lines += ["## Unseen contacts", "",
                  "Contacts no example saw, drawn at random on the up-facing face (not at vertices, seed "
                  f"{cfg.demo.heldout_seed}), solved directly with the fine model and predicted through the "
                  "runtime (the coarse state from the examples' coupling, `bind`, `enrich` with the tool). "
                  "Errors are rms|s - s_fine| over the stamp area. The baseline is what a simulator shows "
                  "without ddenrich, its own contact on the same coarse mesh (the better of the swept-node "
                  "rule and frictionless contact); the ratio to it is 0 for the fine surface and 1 for no "
                  "gain. The yardstick over many contacts and regions is "
                  "`configs/experiments/heldout.toml`.", "",
                  "| contact | load | error | simulator's own contact | ratio to it | kernel coarse error "
                  "| best single example | in the tool before / after enrich |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in h["contacts"]:
            load = ", ".join(f"{k} {v:.3g}" for k, v in r["load"].items())
            lines.append(f"| {r['contact']} | {load} | {r['error']:.3g} {u} | {r['native_error']:.3g} {u} | "
                         f"{r['native_ratio']:.2f} | {r['coarse_error']:.3g} {u} | {r['oracle']:.2f} | "
                         f"{r['penetration_before']:.3g} / {r['penetration_after']:.2g} {u} |")
        lines.append("")
        if result.files.get("unseen contact"):
            lines += [f"![unseen contact]({rel(result.files['unseen contact'])})", ""]
    lines += ["## Files", ""]
    for label, path in result.files.items():
        lines.append(f"- {label}: `{rel(path)}`")
    lines.append("")
    (out / "README.md").write_text("\n".join(lines))
    payload = {"scene": cfg.scene.name, "config": str(cfg.source), "database": str(cfg.database_path),
               "stages_seconds": result.stages, "acquisition": {k: v for k, v in a.items() if k != "rows"},
               "tasks": a.get("rows", []), "fit": f, "demo": d, "heldout": result.heldout,
               "files": result.files}
    tmp = out / "results.json.tmp"
    tmp.write_text(json.dumps(payload, indent=2, default=str))
    tmp.replace(out / "results.json")
    return out / "README.md"


def run_job(cfg: SceneConfig, *, frames: int | None = None, restart: bool = False, progress: bool = True,
            log=print) -> JobResult:
    """``ddenrich run``: acquire, fit, demo, report (serial; use ``ddenrich acquire`` under MPI)."""
    result = JobResult(output=cfg.output_dir)
    t0 = time.perf_counter()
    summary = acquire(cfg, restart=restart, progress=progress, log=log)
    result.stages["acquire"] = time.perf_counter() - t0
    log(summary.text())
    if summary.interrupted:
        raise KeyboardInterrupt
    db_path = summary.database
    totals, rows = _acquisition_table(db_path)
    result.acquisition = {**totals, "rows": rows, "summary": summary.text()}
    if totals["ok"] < 2:
        raise RuntimeError(f"{db_path}: only {totals['ok']} usable examples; the fit needs at least 2 "
                           "(see `ddenrich inspect --failed`)")
    t1 = time.perf_counter()
    result.fit = fit_stage(cfg, db_path, log=log)
    result.stages["fit"] = time.perf_counter() - t1
    if result.fit.get("figure"):
        result.files["LOO error surface"] = result.fit["figure"]
    t2 = time.perf_counter()
    result.demo, files = demo_stage(cfg, db_path, frames=frames, log=log)
    result.files.update(files)
    result.stages["demo"] = time.perf_counter() - t2
    t3 = time.perf_counter()
    result.heldout, files = heldout_stage(cfg, db_path, log=log)
    result.files.update(files)
    if result.heldout:
        result.stages["unseen contacts"] = time.perf_counter() - t3
    seg = cfg.output_dir / "segmentation"
    for name, label in (("regions.vtu", "segmentation (ParaView)"), ("regions.png", "segmentation picture")):
        if (seg / name).exists():
            result.files[label] = str(seg / name)
    result.files["database"] = str(db_path)
    report = write_report(cfg, result)
    result.files["report"] = str(report)
    log(f"report: {report}")
    return result


def _points_per_region(cfg: SceneConfig) -> str:
    """How the report names the acquisition points: per region, or listed in the config."""
    if cfg.sites.points:
        return f"{len(cfg.sites.points)} acquisition points listed in the config"
    k = cfg.sites.per_region
    return f"{k} acquisition point{'s' if k != 1 else ''} per region"
