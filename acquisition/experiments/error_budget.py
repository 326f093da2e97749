"""The error budget of the enrichment at held-out contacts: where the error comes from.

For every held-out load (the yardstick v2's draw, acquisition/pipeline/heldout.py) the enriched
surface's error through the runtime path is compared with nested substitutes, each scored
the same way (rms |s + e - s_fine| over the stamp area, :meth:`Yardstick.stamp_error`):

- **own stamp**: the contact itself turned into an example by the acquisition's path, its
  stamp looked up in the runtime's frame: what a perfect prediction of the stamp leaves
  (the stamp grid, the render surface, the rasterisation) -- the *discretisation* term;
- **own stamp, own frame**: the same in the frame the acquisition gives the example; the
  difference to the line above is the *frame* the runtime chose;
- **local examples**: the blend (the model's widths and settings) of examples acquired at
  the contact's own point with the scene's patterns (extra fine solves there), i.e. the
  right site and phase but only the acquired loads -- the *load interpolation* term is its
  excess over the own stamp;
- **blend**: the model's blended stamp (no projection out of the tool): its excess over the
  local examples is the *transfer* term (other sites, other phases);
- **best turn of the blend**: the blend turned about the normal by the best of
  ``rotations`` angles: the part of the error a better frame could remove;
- **oracle**: the best single stored stamp;
- **runtime**: the enriched surface as a simulator gets it (with the projection out of the
  tool), and the simulator's own contact without ddenrich (the better baseline rule).

Errors are RMS lengths, so the terms are reported as the nested medians and their
increments, not as a sum.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from ddenrich.database import ExampleDatabase
from ddenrich.runtime import BlendModel, Enricher, ExampleSet

from .._fenics import MPI
from ..coarse.model import CoarseModel
from ..coarse.simulate import CoarseSimulator
from ..mesh.views import mesh_arrays
from ..pipeline.heldout import Yardstick, draw_contacts, heldout_task
from ..pipeline.job import fit_stage
from ..pipeline.object_stage import prepare_object
from ..pipeline.run import acquire, plan_tasks
from ..pipeline.task import Task, build_examples, coarse_counterparts, example_keys, solve_task_fine
from ..scene._schema import in_range, option
from ..scene.config import load_scene
from ..sites.render import subdivide_surface, subdivision_levels
from ._runner import EXPERIMENTS, Context, Result, Table
from .heldout import _override, _percentile, dataclasses_replace_output, native_rule

__all__ = ["BudgetParams", "run"]

#: The nested substitutes, in the order of the table (module docstring).
TERMS = ("own stamp", "own stamp, own frame", "local examples", "blend", "best turn of the blend", "oracle",
         "runtime", "native contact", "kernel coarse")


@dataclass(frozen=True, kw_only=True)
class BudgetParams:
    scene: str = option("configs/pillow.toml", doc="the scene config (its examples are the model under test)")
    set: Any = option(None, doc="overrides of the scene (dotted keys)")
    cache_from: str | None = option(None, doc="the name of another experiment (a sibling output folder) "
                                              "whose scene folder holds the fine solves to reuse, e.g. "
                                              "'heldout'")
    top: int = option(0, doc="held-out contacts on the up-facing flat face, drawn first")
    counts: tuple[int, ...] = option((), doc="held-out contacts per acquisition region")
    seed: int = option(0, doc="seed of the draw (the yardstick's test seed gives its test set)")
    loads: Literal["range", "zero"] = option("zero",
                                             doc="how the loads are drawn (acquisition/pipeline/heldout.py)")
    exclude: float = option(1.0, doc="no contact within this many coarse spacings of an acquisition point",
                            check=in_range(0.0, 100.0))
    baselines: tuple[str, ...] = option(("tool", "contact"), doc="the simulator's own contacts")
    local: int = option(0, doc="how many of the contacts (the first) also get the local examples: the "
                               "scene's patterns solved at the contact's own point (two fine solves "
                               "each)", check=in_range(0, 100000))
    rotations: int = option(24, doc="angles tried for the best turn of the blend", check=in_range(1, 720))


@EXPERIMENTS.register("error_budget", params=BudgetParams,
                      doc="the enriched error at held-out contacts split into discretisation, frame, load "
                          "interpolation and transfer")
def run(params: BudgetParams, ctx: Context) -> Result:
    t_start = time.perf_counter()
    folder = ctx.out_dir if params.cache_from is None else ctx.out_dir.parent / params.cache_from
    base = load_scene(ctx.resolve(params.scene))
    cfg = _override(base, {**(params.set or {}), "scene.output": str(folder / "scene")})
    comm = MPI.COMM_WORLD
    info, _, coarse = prepare_object(cfg, None, comm, log=ctx.log)
    record = info.record
    _, tets = mesh_arrays(coarse.mesh)
    if cfg.stamp.kind != "detail":
        raise ValueError(f"stamp.kind: the error budget substitutes detail stamps, got {cfg.stamp.kind!r}")

    db_path = ctx.out_dir / "model.h5"
    acquire(cfg, database=db_path, progress=False, log=lambda *a: None, restart=True)
    fit_stage(dataclasses_replace_output(cfg, ctx.out_dir / "model"), db_path, log=ctx.log)
    enricher = Enricher.load(db_path)
    model = enricher.model
    cell = 2 * cfg.stamp.radius / (cfg.stamp.resolution - 1)
    levels = subdivision_levels(record.surface_points, record.surface_triangles, 2 * cell)
    render = subdivide_surface(record.surface_points, record.surface_triangles, record.surface_normals,
                               levels)
    sim = CoarseSimulator(coarse, cfg, coupling=enricher.coupling)
    yard = Yardstick(enricher, record, tets, sim, render, rule=cfg.descriptors.quadrature,
                     baselines=params.baselines)
    coarse_model = CoarseModel(coarse.data, cfg)

    acquired = np.array([t.point for t in plan_tasks(cfg, record)])
    counts = {r: c for r, c in enumerate(params.counts)}
    contacts = draw_contacts(record, cfg, counts, top=params.top, seed=params.seed, loads=params.loads,
                             exclude=acquired, exclude_radius=params.exclude * cfg.mesh.coarse_size)
    ctx.log(f"error budget: {len(contacts)} contacts (seed {params.seed}), local examples at the first "
            f"{params.local}")
    angles = np.linspace(0.0, 2.0 * np.pi, params.rotations, endpoint=False)
    rows, per_load = [], []
    with ExampleDatabase.open(db_path, "r") as db:
        n_examples = len(db.select("ok"))
    for c in contacts:
        t0 = time.perf_counter()
        fine = solve_task_fine(heldout_task(c, cfg.scene.name), cfg, comm)
        if fine.status != "ok" or not fine.steps:
            continue
        task = heldout_task(c, cfg.scene.name)
        own = build_examples(task, fine, coarse_counterparts(fine, cfg, coarse_model), cfg, info)
        local = _local_model(c, cfg, info, coarse_model, model, comm) if c.index < params.local else None
        for k in range(len(fine.steps)):
            sc = yard.score(fine, k)
            ex = own[k]
            blend_stamp = _blend(model, sc["site"], sc["deformation"])
            terms = {
                "own stamp": yard.stamp_error(sc, ex.stamp, ex.mask),
                "own stamp, own frame": yard.stamp_error(sc, ex.stamp, ex.mask, frame=ex.frame),
                "local examples": (np.nan if local is None else
                                   yard.stamp_error(sc, _blend(local, sc["site"], sc["deformation"]))),
                "blend": yard.stamp_error(sc, blend_stamp),
                "best turn of the blend": min(yard.stamp_error(sc, blend_stamp, angle=a) for a in angles),
                "oracle": sc["oracle"] * sc["coarse_error"],
                "runtime": sc["error"],
                "kernel coarse": sc["coarse_error"],
            }
            for b in params.baselines:
                terms[f"native {b}"] = sc[f"native_error_{b}"]
            depth = float(fine.steps[k]["params"].get("depth", np.nan))
            per_load.append({"contact": c.index, "top": c.top, "pattern": c.kind, "depth": depth,
                             "load": {key: v for key, v in fine.steps[k]["params"].items()
                                      if isinstance(v, float)},
                             **terms})
        ctx.log(f"  contact {c.index:3d} {c.kind} {'top' if c.top else c.region}: "
                f"{time.perf_counter() - t0:.1f} s")
    rule = native_rule([{f"native_error_{b}": r[f"native {b}"] for b in params.baselines} for r in per_load],
                       params.baselines)
    for r in per_load:
        r["native contact"] = r[f"native {rule}"]
    tables = {"budget": _budget_table(per_load, "all loads"),
              "budget_top": _budget_table([r for r in per_load if r["top"]], "the up-facing face"),
              "budget_local": _budget_table([r for r in per_load if np.isfinite(r["local examples"])],
                                            "the loads with local examples")}
    columns = ["contact", "where", "pattern", "load"] + list(TERMS)
    tables["loads"] = Table(columns, [[r["contact"], "top" if r["top"] else "region", r["pattern"],
                                       ", ".join(f"{k} {v:.4g}" for k, v in r["load"].items())]
                                      + [1e3 * r[t] for t in TERMS] for r in per_load],
                            "Every load: the error of each substitute (mm).")
    metrics = {"contacts": len(contacts), "loads": len(per_load), "examples": n_examples, "native rule": rule,
               "seconds": time.perf_counter() - t_start}
    for t in TERMS:
        metrics[f"{t}: median (mm)"] = 1e3 * _percentile([r[t] for r in per_load], 50)
    return Result(metrics=metrics, tables=tables)


def _blend(model: BlendModel, site, deformation) -> np.ndarray:
    """The model's blended stamp of a query (times its load scale)."""
    beta, scale = model.scaled_weights(np.asarray(site), np.asarray(deformation))
    return scale * model.blend_stamp(beta)[0]


def _local_model(contact, cfg, info, coarse_model, model: BlendModel, comm) -> BlendModel:
    """The model's settings on examples acquired at the contact's own point: the scene's
    patterns solved there (vertex label 90000 + the contact's index)."""
    examples = []
    for pi, pattern in enumerate(cfg.patterns):
        keys = example_keys(cfg.scene.name, 90000 + contact.index, pi, pattern)
        task = Task(index=contact.index, site=-1, vertex=-1, point=contact.point, normal=contact.normal,
                    axis=contact.axis, pattern_index=pi, kind=pattern.kind, keys=tuple(k for k, _ in keys),
                    loads=tuple(load for _, load in keys))
        fine = solve_task_fine(task, cfg, comm)
        if fine.status != "ok":
            continue
        examples += [e for e in build_examples(task, fine, coarse_counterparts(fine, cfg, coarse_model), cfg,
                                               info)
                     if e.status == "ok"]
    ex = ExampleSet.from_arrays(np.array([e.site for e in examples]), np.array([e.deformation
                                                                                for e in examples]),
                                np.array([e.stamp for e in examples]), np.array([e.mask for e in examples]),
                                stamp_radius=model.stamp_radius, h=model.h, site_order=model.site_order,
                                deformation_order=model.deformation_order, descriptor=model.descriptor)
    return BlendModel.fit(ex, model.sigma_rho, model.sigma_u, blend=model.blend, metric=model.metric,
                          regularization=model.regularization, top_k=model.top_k, kernel=model.kernel,
                          load_scaling=model.load_scaling, load_scale_max=model.load_scale_max)


def _budget_table(per_load, what) -> Table:
    rows = []
    total = _percentile([r["runtime"] for r in per_load], 50)
    for t in TERMS:
        med = _percentile([r[t] for r in per_load], 50)
        rows.append([t, sum(np.isfinite(r[t]) for r in per_load), 1e3 * med,
                     med / total if total > 0 else np.nan])
    inc = []
    for name, hi, lo in (("discretisation", "own stamp", None), ("frame (own stamp)", "own stamp",
                                                                 "own stamp, own frame"),
                         ("load interpolation", "local examples", "own stamp"),
                         ("transfer (site, phase)", "blend", "local examples"),
                         ("frame (best turn)", "blend", "best turn of the blend")):
        d = [r[hi] - (0.0 if lo is None else r[lo]) for r in per_load
             if np.isfinite(r[hi]) and (lo is None or np.isfinite(r[lo]))]
        inc.append([f"{name}: {hi}" + ("" if lo is None else f" - {lo}"), len(d), 1e3 * _percentile(d, 50),
                    np.nan])
    return Table(["term", "loads", "median (mm)", "of the runtime median"], rows + inc,
                 f"The error of each substitute over {what} (median), and the increments between them "
                 f"(median of the per-load differences).")
