"""The held-out yardstick (acquisition/heldout.py) as an experiment: couplings and stamps compared.

For each *variant* (scene overrides: ``coarse.coupling``, ``coarse.kernel_width``,
``stamp.kind``, more acquisition points, ...) the scene's examples are acquired into a
database of the variant (the fine solves are cached and shared: a variant that changes
only the coarse coupling or the stamps re-derives its examples without solving), and the
kernel widths fitted as ``ddenrich fit`` does. Then held-out contacts, drawn at random
inside the acquisition regions with loads drawn from the patterns' ranges
(:func:`~ddenrich.acquisition.heldout.draw_contacts`, seeded), are solved directly with
the fine model and predicted through the simulator's path by every variant
(:class:`~ddenrich.acquisition.heldout.Yardstick`). Reported per variant, per region and
per pattern: the ratio rms|s + e - s_fine| / rms|s - s_fine| over the stamp area (median,
90th percentile, worst), the absolute error, the share of contacts improved, the oracle,
the in-database ratio, the penetration into the tool before and after ``enrich``; a
figure per variant of one unseen contact: a cut through it (coarse, enriched, fine) and
top views.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ddenrich.database import ExampleDatabase
from ddenrich.runtime import CoarseSurface, Enricher

from .._fenics import MPI
from .._schema import in_range, option
from ..coarse import CoarseModel
from ..config import load_scene, parse_scene
from ..heldout import Yardstick, draw_contacts, heldout_task, phase_sensitivity
from ..job import fit_stage
from ..meshing import build_coarse_mesh, mesh_arrays
from ..pipeline import acquire, prepare_object
from ..render import plot_heldout_cut, subdivide_surface, subdivision_levels
from ..simulate import CoarseSimulator
from ..task import Task, build_examples, coarse_counterparts, example_keys, solve_task_fine
from ._runner import EXPERIMENTS, Context, Result, Table

__all__ = ["HeldoutParams", "run"]


@dataclass(frozen=True, kw_only=True)
class VariantParams:
    name: str = option(doc="the variant's name (a column of the tables)")
    scene: str | None = option(None, doc="another scene config for this variant (e.g. a quality config), written into the experiment's scene folder so that fine solves with the same physics are shared; default the experiment's scene")
    set: Any = option(None, doc="scene overrides as dotted keys, e.g. { 'coarse.coupling' = 'tool', 'stamp.kind' = 'fine' }")


@dataclass(frozen=True, kw_only=True)
class HeldoutParams:
    scene: str = option("configs/pillow.toml", doc="the scene config (its acquisition points and patterns are the training set)")
    set: Any = option(None, doc="overrides of the scene for every variant (dotted keys)")
    variants: tuple[VariantParams, ...] = option(doc="what to compare (each its own database)")
    top: int = option(0, doc="held-out contacts on the up-facing flat face (any region), drawn first")
    counts: tuple[int, ...] = option((), doc="held-out contacts per acquisition region (region 0 first), on triangles inside the region")
    seed: int = option(0, doc="seed of the held-out draw")
    figure_contact: int = option(0, doc="index of the held-out contact shown in the figures")
    dpi: int = option(110, doc="resolution of the figures", check=in_range(20, 600))
    phase_point: tuple[float, float, float] | None = option(None, doc="a point of the up-facing face: the scene's first pattern is solved there and shifted by phase_shifts coarse spacings along x, and each variant's coarse state and detail are compared (none: skipped)")
    phase_shifts: tuple[float, ...] = option((0.0, 0.25, 0.5), doc="the shifts, in coarse spacings (mesh.coarse_size); the first is the reference")


def _override(cfg, changes: dict):
    """The scene with dotted keys replaced, validated like a file."""
    if changes is None:
        return cfg
    if not isinstance(changes, dict):
        raise ValueError(f"set: expected a table of dotted scene keys, got {changes!r}")
    d = cfg.to_dict()
    for dotted, value in changes.items():
        keys = dotted.split(".")
        node = d
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        node[keys[-1]] = value
    out = parse_scene(d, cfg.source)
    return out


def _percentile(values, q):
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=np.float64)
    return float(np.percentile(v, q)) if v.size else float("nan")


def _summary_row(name, scores) -> list:
    ratios = [s["ratio"] for s in scores]
    return [name, len(scores), _percentile(ratios, 50), _percentile(ratios, 90), float(np.nanmax(ratios)),
            1e3 * _percentile([s["error"] for s in scores], 50), 1e3 * _percentile([s["coarse_error"] for s in scores], 50),
            float(np.mean([s["improved"] for s in scores])), _percentile([s["oracle"] for s in scores], 50),
            _percentile([s["db_ratio"] for s in scores], 50),
            1e3 * float(np.nanmax([s["penetration_before"] for s in scores])),
            1e3 * float(np.nanmax([s["penetration_after"] for s in scores]))]


SUMMARY_COLUMNS = ["group", "contacts", "ratio median", "ratio p90", "ratio worst", "error median (mm)",
                   "coarse error median (mm)", "improved", "oracle median", "in-database median",
                   "penetration before (mm)", "penetration after (mm)"]


@EXPERIMENTS.register("heldout", params=HeldoutParams,
                      doc="enrichment at unseen contacts against direct fine solves, per coupling and stamp kind")
def run(params: HeldoutParams, ctx: Context) -> Result:
    t_start = time.perf_counter()
    base = load_scene(ctx.resolve(params.scene))
    base = _override(base, {**(params.set or {}), "scene.output": str(ctx.out_dir / "scene")})
    comm = MPI.COMM_WORLD
    info, _, coarse = prepare_object(base, None, comm, log=ctx.log)
    record = info.record
    _, tets = mesh_arrays(coarse.mesh)

    # the held-out truth: fine solves at random contacts (cached in the scene's fine/ folder)
    counts = {r: c for r, c in enumerate(params.counts)}
    contacts = draw_contacts(record, base, counts, top=params.top, seed=params.seed)
    ctx.log(f"heldout: {len(contacts)} contacts drawn (seed {params.seed}): {sum(c.top for c in contacts)} on the "
            f"up-facing face; " + ", ".join(f"region {r}: {sum(c.region == r and not c.top for c in contacts)}"
                                            for r in sorted(counts)))
    truths = []
    for c in contacts:
        t0 = time.perf_counter()
        fine = solve_task_fine(heldout_task(c, base.scene.name), base, comm)
        truths.append(fine)
        ctx.log(f"  truth {c.index:3d} region {c.region} {c.kind} {c.load}: {fine.status} "
                f"({time.perf_counter() - t0:.1f} s)")

    cell = 2 * base.stamp.radius / (base.stamp.resolution - 1)
    levels = subdivision_levels(record.surface_points, record.surface_triangles, 2 * cell)
    render = subdivide_surface(record.surface_points, record.surface_triangles, record.surface_normals, levels)

    tables, figures, metrics, per_contact = {}, {}, {}, []
    summary_rows, region_rows, pattern_rows = [], [], []
    for v in params.variants:
        cfg = _variant_scene(v, base, ctx)
        db_path = cfg.output_dir / f"{v.name}.h5"
        t0 = time.perf_counter()
        # always derived afresh by this code (the fine solves are cached): a database left by
        # an earlier version could hold frames or stamps of other rules
        s = acquire(cfg, database=db_path, progress=False, log=lambda *a: None, restart=True)
        with ExampleDatabase.open(db_path, "r") as db:
            n_ok = len(db.select("ok"))
        fit = fit_stage(dataclasses_replace_output(cfg, cfg.output_dir / v.name), db_path, log=ctx.log)
        enricher = Enricher.load(db_path)
        sim = CoarseSimulator(coarse, cfg, coupling=enricher.coupling)
        yard = Yardstick(enricher, record, tets, sim, render, rule=cfg.descriptors.quadrature)
        model = CoarseModel(coarse.data, cfg)
        detail_cfg = _override(cfg, {"stamp.kind": "detail"})
        ctx.log(f"variant {v.name}: {n_ok} examples ({s.done} tasks solved, {s.skipped} reused; "
                f"{time.perf_counter() - t0:.0f} s), sigma_rho {fit['sigma_rho']:.3g}, sigma_u {fit['sigma_u']:.3g}")
        scores = []
        for c, fine in zip(contacts, truths):
            if fine.status != "ok" or not fine.steps:
                continue
            sc = yard.score(fine)
            task = heldout_task(c, cfg.scene.name)
            states = coarse_counterparts(fine, cfg, model)
            (ex,) = build_examples(task, fine, states, cfg, info)
            (ex_d,) = build_examples(task, fine, states, detail_cfg, info) if cfg.stamp.kind != "detail" else (ex,)
            pred, _ = enricher.stamp(ex.site, ex.deformation)
            m = ex.mask
            den = np.sqrt((ex_d.stamp[m] ** 2).sum())
            sc["db_ratio"] = float(np.sqrt(((pred[m] - ex.stamp[m]) ** 2).sum()) / den) if den > 0 else float("nan")
            sc.update(variant=v.name, contact=c.index, region=c.region, pattern=c.kind, load=c.load, top=c.top)
            scores.append(sc)
        summary_rows.append(_summary_row(v.name, scores))
        on_top = [s for s in scores if s["top"]]
        if on_top:
            summary_rows.append(_summary_row(f"{v.name} / up-facing face", on_top))
            metrics[f"{v.name}: up-facing face ratio median"] = summary_rows[-1][2]
        regional = [s for s in scores if not s["top"]]
        if regional:
            summary_rows.append(_summary_row(f"{v.name} / regions", regional))
        for r in sorted({s["region"] for s in scores}):
            region_rows.append(_summary_row(f"{v.name} / region {r}", [s for s in scores if s["region"] == r]))
        for k in sorted({s["pattern"] for s in scores}):
            pattern_rows.append(_summary_row(f"{v.name} / {k}", [s for s in scores if s["pattern"] == k]))
        metrics[f"{v.name}: ratio median"] = _summary_row(v.name, scores)[2]
        metrics[f"{v.name}: examples"] = n_ok
        for sc in scores:
            per_contact.append([v.name, sc["contact"], "top" if sc["top"] else sc["region"], sc["pattern"],
                                ", ".join(f"{k} {val:.4g}" for k, val in sc["load"].items()), sc["ratio"],
                                1e3 * sc["error"], 1e3 * sc["coarse_error"], sc["oracle"], sc["db_ratio"],
                                1e3 * sc["penetration_before"], 1e3 * sc["penetration_after"], sc["frame_rule"]])
        shown = [sc for sc in scores if sc["contact"] == params.figure_contact]
        if shown:
            figures[f"{v.name}: unseen contact {params.figure_contact}"] = plot_heldout_cut(
                ctx.path(f"contact_{v.name}.png"), render, shown[0], base.stamp.radius, dpi=params.dpi,
                title=f"{v.name}: held-out contact {params.figure_contact} ({shown[0]['pattern']}, "
                      + ", ".join(f"{k} {val:.3g}" for k, val in shown[0]["load"].items()) + ")")
    if params.phase_point is not None:
        tables["phase"] = _phase_table(params, base, info, coarse, comm, ctx)
    tables["summary"] = Table(SUMMARY_COLUMNS, summary_rows, "Runtime path over all held-out contacts, per variant.")
    tables["per_region"] = Table(SUMMARY_COLUMNS, region_rows, "Per acquisition region.")
    tables["per_pattern"] = Table(SUMMARY_COLUMNS, pattern_rows, "Per pattern.")
    tables["contacts"] = Table(["variant", "contact", "where", "pattern", "load", "ratio", "error (mm)",
                                "coarse error (mm)", "oracle", "in-database", "penetration before (mm)",
                                "penetration after (mm)", "frame rule"], per_contact, "Every contact.")
    metrics["held-out contacts"] = len(contacts)
    metrics["seconds"] = time.perf_counter() - t_start
    return Result(metrics=metrics, tables=tables, figures=figures)


def _phase_table(params, base, info, coarse, comm, ctx) -> Table:
    """The phase sensitivity of every variant's coupling (acquisition/heldout.py)."""
    record = info.record
    surface = CoarseSurface(record.surface_points, record.surface_normals, record.surface_triangles)
    pattern = base.patterns[0]
    keys = example_keys(base.scene.name, 0, 0, pattern)
    points, fines = [], []
    for k, f in enumerate(params.phase_shifts):
        q, n, _, _ = surface.locate(np.asarray(params.phase_point) + np.array([f * base.mesh.coarse_size, 0.0, 0.0]))
        task = Task(index=k, site=-1, vertex=-1, point=tuple(map(float, q)), normal=tuple(map(float, n)), axis=None,
                    pattern_index=0, kind=pattern.kind, keys=tuple(key for key, _ in keys),
                    loads=tuple(load for _, load in keys))
        fines.append(solve_task_fine(task, base, comm))
        points.append(q)
        ctx.log(f"  phase: shift {f:g} spacing at {np.round(q, 4).tolist()}: {fines[-1].status}")
    variants = [(v.name, _variant_scene(v, base, ctx)) for v in params.variants]
    rows = phase_sensitivity(base, points, fines, variants, lambda c: CoarseModel(coarse.data, c),
                             radius=base.stamp.radius)
    shifts = list(params.phase_shifts)
    rows = [[r[0], r[1], shifts[r[2]], r[3], r[4]] for r in rows]
    return Table(["variant", "load", "shift (coarse spacings)", "u_coarse change", "detail change"], rows,
                 f"The same {pattern.kind} moved by a fraction of the coarse spacing along x: rms change of the coarse "
                 f"displacement and of the detail on a grid around the contact, relative to the unshifted one.")


def _variant_scene(v, base, ctx):
    """The variant's scene: its own config file or the experiment's, with its overrides, in
    the experiment's scene folder (shared fine solves)."""
    cfg = base
    if v.scene is not None:
        cfg = _override(load_scene(ctx.resolve(v.scene)), {"scene.output": str(base.output_dir)})
    return _override(cfg, v.set)


def dataclasses_replace_output(cfg, folder: Path):
    """The scene with its report folder elsewhere (fit_stage writes under output/report)."""
    return _override(cfg, {"scene.output": str(folder)})
