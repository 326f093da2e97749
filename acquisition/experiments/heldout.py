"""The held-out yardstick (acquisition/pipeline/heldout.py) as an experiment: couplings and stamps compared.

For each *variant* (scene overrides: ``coarse.coupling``, ``coarse.kernel_width``,
``stamp.kind``, more acquisition points, ...) the scene's examples are acquired into a
database of the variant (the fine solves are cached and shared: a variant that changes
only the coarse coupling or the stamps re-derives its examples without solving), and the
kernel widths fitted as ``ddenrich fit`` does. Then held-out contacts, drawn at random
inside the acquisition regions with loads drawn from the patterns' ranges
(:func:`~ddenrich.acquisition.pipeline.heldout.draw_contacts`, seeded), are solved directly with
the fine model and predicted through the simulator's path by every variant
(:class:`~ddenrich.acquisition.pipeline.heldout.Yardstick`). Reported per variant, per region and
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
from typing import Any, Literal

import numpy as np

from ddenrich.database import ExampleDatabase
from ddenrich.runtime import CoarseSurface, Enricher

from .._fenics import MPI
from ..coarse.model import CoarseModel
from ..coarse.simulate import CoarseSimulator
from ..mesh.views import mesh_arrays
from ..pipeline.heldout import Yardstick, draw_contacts, heldout_task, phase_sensitivity
from ..pipeline.job import fit_stage
from ..pipeline.object_stage import prepare_object
from ..pipeline.run import acquire, plan_tasks
from ..pipeline.task import Task, build_examples, coarse_counterparts, example_keys, solve_task_fine
from ..scene._schema import in_range, option
from ..scene.config import load_scene, parse_scene
from ..sites.render import plot_heldout_cut, subdivide_surface, subdivision_levels
from ._runner import EXPERIMENTS, Context, Result, Table

__all__ = ["HeldoutParams", "run"]


@dataclass(frozen=True, kw_only=True)
class VariantParams:
    name: str = option(doc="the variant's name (a column of the tables)")
    scene: str | None = option(None, doc="another scene config for this variant (e.g. a quality config), "
                                         "written into the experiment's scene folder so that fine solves "
                                         "with the same physics are shared; default the experiment's scene")
    set: Any = option(None, doc="scene overrides as dotted keys, e.g. { 'coarse.coupling' = 'tool', "
                                "'stamp.kind' = 'fine' }")


@dataclass(frozen=True, kw_only=True)
class HeldoutParams:
    scene: str = option("configs/pillow.toml",
                        doc="the scene config (its acquisition points and patterns are the training set)")
    set: Any = option(None, doc="overrides of the scene for every variant (dotted keys)")
    variants: tuple[VariantParams, ...] = option(doc="what to compare (each its own database)")
    top: int = option(0, doc="held-out contacts on the up-facing flat face (any region), drawn first")
    counts: tuple[int, ...] = option((), doc="held-out contacts per acquisition region (region 0 first), on "
                                             "triangles inside the region")
    seed: int = option(0, doc="seed of the held-out draw (the validation set when test_seed is given)")
    test_seed: int | None = option(None, doc="seed of a second, disjoint draw: the test set, scored by "
                                             "test_variants only and reported as the headline (none: one "
                                             "draw)")
    test_variants: tuple[str, ...] = option((),
                                            doc="the variants scored on the test set (default: the first)")
    loads: Literal["range", "zero"] = option(
        "range", doc="how loads are drawn: 'range' from the patterns' acquired ranges (yardstick v1); 'zero' "
                     "from first touch, a press recording a shallow and a full-range depth, shears at spread "
                     "depths and drags (acquisition/pipeline/heldout.py)")
    exclude: float = option(0.0, doc="no contact within this many coarse spacings of an acquisition point "
                                     "(or its phases)", check=in_range(0.0, 100.0))
    baselines: tuple[str, ...] = option((), doc="the simulator's own contacts the enriched surface is also "
                                                "compared with: 'tool' (the swept-node rule) and/or "
                                                "'contact' (frictionless node-on-sphere contact); the "
                                                "headline ratio is against the better of them")
    release: bool = option(False, doc="also score every press withdrawn: its recorded depths in reverse "
                                      "order after the deepest, the runtime's frame history carried on")
    figure_contact: int = option(0, doc="index of the held-out contact shown in the figures")
    dpi: int = option(110, doc="resolution of the figures", check=in_range(20, 600))
    phase_point: tuple[float, float, float] | None = option(
        None, doc="a point of the up-facing face: the scene's first pattern is solved there and shifted by "
                  "phase_shifts coarse spacings along x, and each variant's coarse state and detail are "
                  "compared (none: skipped)")
    phase_shifts: tuple[float, ...] = option(
        (0.0, 0.25, 0.5), doc="the shifts, in coarse spacings (mesh.coarse_size); the first is the reference")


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
            1e3 * _percentile([s["error"] for s in scores], 50),
            1e3 * _percentile([s["coarse_error"] for s in scores], 50),
            float(np.mean([s["improved"] for s in scores])), _percentile([s["oracle"] for s in scores], 50),
            _percentile([s.get("db_ratio", np.nan) for s in scores], 50),
            1e3 * float(np.nanmax([s["penetration_before"] for s in scores])),
            1e3 * float(np.nanmax([s["penetration_after"] for s in scores]))]


SUMMARY_COLUMNS = ["group", "contacts", "ratio median", "ratio p90", "ratio worst", "error median (mm)",
                   "coarse error median (mm)", "improved", "oracle median", "in-database median",
                   "penetration before (mm)", "penetration after (mm)"]

NATIVE_COLUMNS = ["group", "loads", "native rule", "ratio to native median", "p90", "worst",
                  "worse than native", "strict ratio median", "enriched error median (mm)",
                  "native error median (mm)", "kernel coarse error median (mm)",
                  "ratio to kernel coarse median"]


def native_rule(scores, baselines) -> str | None:
    """The simulator's own contact a user would pick: the baseline rule with the lower median
    coarse error over these scores (None without baselines)."""
    if not baselines:
        return None
    return min(baselines, key=lambda b: _percentile([s[f"native_error_{b}"] for s in scores], 50))


def _native_row(name, scores, baselines) -> list:
    """Against the simulator's own contact: ratio = enriched error / native error (the rule of
    :func:`native_rule` for this group), and the strict ratio against the per-load better rule."""
    rule = native_rule(scores, baselines)
    native = np.array([s[f"native_error_{rule}"] for s in scores])
    best = np.array([min(s[f"native_error_{b}"] for b in baselines) for s in scores])
    err = np.array([s["error"] for s in scores])
    ratio = err / native
    return [name, len(scores), rule, _percentile(ratio, 50), _percentile(ratio, 90), float(np.nanmax(ratio)),
            float(np.mean(ratio > 1.0)), _percentile(err / best, 50), 1e3 * _percentile(err, 50),
            1e3 * _percentile(native, 50), 1e3 * _percentile([s["coarse_error"] for s in scores], 50),
            _percentile([s["ratio"] for s in scores], 50)]


def _groups(name, scores, shallow_depth):
    """(label, scores) of every reported group: all, up-facing face, regions, each region,
    each pattern, and for loads from zero the shallow loads, the loads beyond the acquired
    range and the releases."""
    out = [(name, scores)]
    for label, keep in ((" / up-facing face", lambda s: s["top"]), (" / regions", lambda s: not s["top"])):
        part = [s for s in scores if keep(s)]
        if part:
            out.append((name + label, part))
    for label, keep in ((" / shallow", lambda s: s["shallow"]), (" / beyond", lambda s: s["beyond"]),
                        (" / release", lambda s: s["release"])):
        part = [s for s in scores if keep(s)]
        if part:
            out.append((name + label, part))
    return out


@EXPERIMENTS.register("heldout", params=HeldoutParams,
                      doc="enrichment at unseen contacts against direct fine solves, per coupling and stamp "
                          "kind")
def run(params: HeldoutParams, ctx: Context) -> Result:
    t_start = time.perf_counter()
    base = load_scene(ctx.resolve(params.scene))
    base = _override(base, {**(params.set or {}), "scene.output": str(ctx.out_dir / "scene")})
    comm = MPI.COMM_WORLD
    info, _, coarse = prepare_object(base, None, comm, log=ctx.log)
    record = info.record
    _, tets = mesh_arrays(coarse.mesh)

    # the held-out truth: fine solves at random contacts (cached in the scene's fine/ folder)
    acquired = np.array([t.point for t in plan_tasks(base, record)])
    sets = {"validation": _draw(params, params.seed, base, record, acquired, comm, ctx)}
    if params.test_seed is not None:
        sets["test"] = _draw(params, params.test_seed, base, record, acquired, comm, ctx)
    tested = set(params.test_variants or [params.variants[0].name])
    unknown = tested - {v.name for v in params.variants}
    if unknown:
        raise ValueError(f"test_variants: expected names of variants, got {sorted(unknown)}")

    cell = 2 * base.stamp.radius / (base.stamp.resolution - 1)
    levels = subdivision_levels(record.surface_points, record.surface_triangles, 2 * cell)
    render = subdivide_surface(record.surface_points, record.surface_triangles, record.surface_normals,
                               levels)
    press_depths = [d for pt in base.patterns if pt.kind != "shear" for d in pt.params.depths]
    limits = (0.5 * min(press_depths), max(press_depths)) if press_depths else (0.0, np.inf)

    tables, figures, metrics, per_contact = {}, {}, {}, []
    rows = {k: {"summary": [], "region": [], "pattern": [], "native": []} for k in sets}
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
        yard = Yardstick(enricher, record, tets, sim, render, rule=cfg.descriptors.quadrature,
                         baselines=params.baselines)
        model = CoarseModel(coarse.data, cfg)
        ctx.log(f"variant {v.name}: {n_ok} examples ({s.done} tasks solved, {s.skipped} reused; "
                f"{time.perf_counter() - t0:.0f} s), sigma_rho {fit['sigma_rho']:.3g}, sigma_u "
                f"{fit['sigma_u']:.3g}")
        for set_name, (contacts, truths) in sets.items():
            if set_name == "test" and v.name not in tested:
                continue
            scores = _score_set(params, cfg, info, model, enricher, yard, contacts, truths, limits)
            label = v.name if set_name == "validation" else f"{v.name} [test]"
            for sc in scores:
                sc.update(variant=label)
            _add_rows(rows[set_name], label, scores, params.baselines, limits, metrics)
            per_contact += [_contact_row(sc) for sc in scores]
            metrics[f"{label}: examples"] = n_ok
            shown = [sc for sc in scores if sc["contact"] == params.figure_contact and not sc["release"]]
            if shown and set_name == "validation":
                figures[f"{v.name}: unseen contact {params.figure_contact}"] = plot_heldout_cut(
                    ctx.path(f"contact_{v.name}.png"), render, shown[-1], base.stamp.radius, dpi=params.dpi,
                    title=f"{v.name}: held-out contact {params.figure_contact} ({shown[-1]['pattern']}, "
                          + ", ".join(f"{k} {val:.3g}" for k, val in shown[-1]["load"].items()) + ")")
    if params.phase_point is not None:
        tables["phase"] = _phase_table(params, base, info, coarse, comm, ctx)
    for set_name, r in rows.items():
        suffix = "" if set_name == "validation" else "_test"
        what = "the validation draw" if "test" in sets and set_name == "validation" else (
            "the test draw (the headline)" if set_name == "test" else "all held-out contacts")
        tables["summary" + suffix] = Table(SUMMARY_COLUMNS, r["summary"],
                                           f"Runtime path over {what}, per variant: the ratio to the kernel "
                                           f"coupling's coarse surface.")
        if params.baselines:
            tables["native" + suffix] = Table(NATIVE_COLUMNS, r["native"],
                                              f"Against the simulator's own contact over {what}: the "
                                              "enriched error over the native coarse surface's (the better "
                                              f"rule of {', '.join(params.baselines)} per group; strict: the "
                                              "better per load).")
        tables["per_region" + suffix] = Table(SUMMARY_COLUMNS, r["region"], "Per acquisition region.")
        tables["per_pattern" + suffix] = Table(SUMMARY_COLUMNS, r["pattern"], "Per pattern.")
    native_cols = [f"native {b} (mm)" for b in params.baselines]
    tables["contacts"] = Table(["variant", "contact", "where", "pattern", "load", "ratio", "error (mm)",
                                "coarse error (mm)"] + native_cols + ["oracle", "in-database", "load scale",
                                                                       "penetration before (mm)",
                                                                       "penetration after (mm)",
                                                                      "frame rule"],
                               per_contact, "Every scored load.")
    for set_name, (contacts, _) in sets.items():
        metrics[f"held-out contacts ({set_name})" if len(sets) > 1 else "held-out contacts"] = len(contacts)
    metrics["seconds"] = time.perf_counter() - t_start
    return Result(metrics=metrics, tables=tables, figures=figures)


def _draw(params, seed, base, record, acquired, comm, ctx):
    """(contacts, their fine solves) of one seeded draw."""
    counts = {r: c for r, c in enumerate(params.counts)}
    contacts = draw_contacts(record, base, counts, top=params.top, seed=seed, loads=params.loads,
                             exclude=acquired, exclude_radius=params.exclude * base.mesh.coarse_size)
    ctx.log(f"heldout: {len(contacts)} contacts drawn (seed {seed}, loads {params.loads!r}): "
            f"{sum(c.top for c in contacts)} on the up-facing face; "
            + ", ".join(f"region {r}: {sum(c.region == r and not c.top for c in contacts)}"
                        for r in sorted(counts)))
    truths = []
    for c in contacts:
        t0 = time.perf_counter()
        fine = solve_task_fine(heldout_task(c, base.scene.name), base, comm)
        truths.append(fine)
        ctx.log(f"  truth {c.index:3d} region {c.region} {c.kind} {c.load}: {fine.status} "
                f"({time.perf_counter() - t0:.1f} s)")
    return contacts, truths


def _score_set(params, cfg, info, model, enricher, yard, contacts, truths, limits) -> list[dict]:
    """Every recorded load of every contact through the runtime path (and the releases)."""
    detail_cfg = _override(cfg, {"stamp.kind": "detail"})
    scores = []
    for c, fine in zip(contacts, truths):
        if fine.status != "ok" or not fine.steps:
            continue
        task = heldout_task(c, cfg.scene.name)
        states = coarse_counterparts(fine, cfg, model)
        examples = build_examples(task, fine, states, cfg, info)
        details = (build_examples(task, fine, states, detail_cfg, info) if cfg.stamp.kind != "detail"
                   else examples)
        order = [(k, False) for k in range(len(fine.steps))]
        if params.release and c.kind != "shear" and len(fine.steps) > 1:
            order += [(k, True) for k in range(len(fine.steps) - 2, -1, -1)]
        for k, released in order:
            sc = yard.score(fine, k, fresh=(k == 0 and not released))
            ex, ex_d = examples[k], details[k]
            pred, _ = enricher.stamp(ex.site, ex.deformation)
            m = ex.mask
            den = np.sqrt((ex_d.stamp[m] ** 2).sum())
            sc["db_ratio"] = (float(np.sqrt(((pred[m] - ex.stamp[m]) ** 2).sum()) / den) if den > 0
                              else float("nan"))
            depth = float(fine.steps[k]["params"].get("depth", np.nan))
            load = {key: val for key, val in fine.steps[k]["params"].items() if isinstance(val, float)}
            sc.update(contact=c.index, region=c.region, pattern=c.kind, load=load, top=c.top,
                      release=released, shallow=c.kind != "shear" and depth < limits[0],
                      beyond=c.kind != "shear" and depth > limits[1] * (1 + 1e-9))
            for key in ("offsets", "coarse", "truth", "area"):
                if released:
                    sc.pop(key)
            scores.append(sc)
    return scores


def _add_rows(rows, label, scores, baselines, limits, metrics) -> None:
    loading = [s for s in scores if not s["release"]]
    for name, part in _groups(label, scores, limits[0]):
        rows["summary"].append(_summary_row(name, part if name.endswith("release") else
                                            [s for s in part if not s["release"]]))
        if baselines:
            rows["native"].append(_native_row(name, part if name.endswith("release") else
                                              [s for s in part if not s["release"]], baselines))
    metrics[f"{label}: ratio median"] = _summary_row(label, loading)[2]
    on_top = [s for s in loading if s["top"]]
    if on_top:
        metrics[f"{label}: up-facing face ratio median"] = _summary_row(label, on_top)[2]
    if baselines:
        metrics[f"{label}: ratio to native median"] = _native_row(label, loading, baselines)[3]
        if on_top:
            metrics[f"{label}: up-facing face ratio to native median"] = _native_row(label, on_top,
                                                                                     baselines)[3]
    for r in sorted({s["region"] for s in loading}):
        rows["region"].append(_summary_row(f"{label} / region {r}", [s for s in loading if s["region"] == r]))
    for k in sorted({s["pattern"] for s in loading}):
        rows["pattern"].append(_summary_row(f"{label} / {k}", [s for s in loading if s["pattern"] == k]))


def _contact_row(sc) -> list:
    native = [1e3 * sc[k] for k in sorted(sc) if k.startswith("native_error_")]
    where = ("top" if sc["top"] else sc["region"])
    pattern = sc["pattern"] + (" (release)" if sc["release"] else "")
    return ([sc["variant"], sc["contact"], where, pattern, ", ".join(f"{k} {val:.4g}" for k,
                                                                     val in sc["load"].items()),
             sc["ratio"], 1e3 * sc["error"], 1e3 * sc["coarse_error"]] + native
            + [sc["oracle"], sc["db_ratio"], sc["load_scale"], 1e3 * sc["penetration_before"],
               1e3 * sc["penetration_after"], sc["frame_rule"]])


def _phase_table(params, base, info, coarse, comm, ctx) -> Table:
    """The phase sensitivity of every variant's coupling (acquisition/pipeline/heldout.py)."""
    record = info.record
    surface = CoarseSurface(record.surface_points, record.surface_normals, record.surface_triangles)
    pattern = base.patterns[0]
    keys = example_keys(base.scene.name, 0, 0, pattern)
    points, fines = [], []
    for k, f in enumerate(params.phase_shifts):
        q, n, _, _ = surface.locate(np.asarray(params.phase_point) + np.array([f * base.mesh.coarse_size, 0.0,
                                                                               0.0]))
        task = Task(index=k, site=-1, vertex=-1, point=tuple(map(float, q)), normal=tuple(map(float, n)),
                    axis=None, pattern_index=0, kind=pattern.kind, keys=tuple(key for key, _ in keys),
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
                 f"The same {pattern.kind} moved by a fraction of the coarse spacing along x: rms change of "
                 "the coarse displacement and of the detail on a grid around the contact, relative to the "
                 "unshifted one.")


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
