"""Experiment ``cut``: the uncut pillow's examples enriching a pillow with a cut (paper 7).

The paper's claim (§7): every quantity is meshfree, so an object that is cut (elements
removed, a topology change) is enriched from the same examples, "as long as locally
similar regions exist". Here the cut is a slot through the top face of the pillow
(``object.cut`` of the pillow shape: an OCC boolean difference of a thin box, so the
coarse mesh, its quadrature and its surface are those of the cut object).

1. The *uncut* pillow (``source`` with the coarsened ``overrides``) is acquired and fitted
   (shared with the ``transfer`` experiment's pillow when the settings agree).
2. The *cut* pillow (the same scene plus ``object.cut`` and ``sites.points`` = the
   contact ``points``, snapped to its coarse surface vertices) is solved directly at each
   contact: fine contact solve + coarse counterpart + detail stamp, on the cut meshes.
   These are the true examples; their descriptors are computed on the cut coarse mesh.
3. Each true example is predicted by the uncut model from the cut object's descriptors
   (``Enricher.stamp``), and the relative RMS stamp error is reported (no enrichment = 1),
   split into contacts *near* the cut (the stamp square of half-width R around the
   contact reaches the slot: distance from the contact to the slot's rim < R) and *far*
   from it (the distance is measured in the top plane to the slot's rectangle).
4. ``compare_uncut``: the uncut pillow is solved directly at exactly the same points
   (:func:`._acquire.solve_points`, ``pipeline.run_task`` with the given point and the uncut
   surface's normal), which gives (a) how much the cut changes the true detail (the uncut
   truth, resampled into the cut example's frame, against the cut truth) and (b) the
   model's error on the uncut pillow at the same point (what the cut costs the
   enrichment).
5. ``runtime_path``: the uncut model bound to the cut object's coarse mesh
   (``Enricher.bind``) enriches each press with the stand-in simulator's coarse state; the
   offsets must be finite everywhere (the slot walls included), their size is compared
   with the true detail's, and their world-space error reported as in ``transfer``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..scene._schema import ConfigError, in_range, non_empty, option, positive
from ..scene.config import load_scene
from ._acquire import acquire_scene, describe_load, load_examples, site_index, site_of, solve_points
from ._evaluate import evaluate, source_model, stamp_figure
from ._figures import figure, placeholder, save
from ._options import model_key, model_specs, runtime_model_errors, scene_overrides
from ._runner import EXPERIMENTS, Context, Result, Table
from ._scenes import scene_variant
from ._stats import median_or_none, relative_error, restamp

__all__ = ["CutExperimentParams", "slot_distance", "run"]

Point = tuple[float, float, float]


@dataclass(frozen=True, kw_only=True)
class CutExperimentParams:
    source: str = option("configs/pillow.toml", doc="the pillow scene whose (uncut) examples are used")
    overrides: tuple[str, ...] = option((), doc="'section.key=value' overrides (TOML values) of the scene, "
                                                "for the uncut and the cut object alike (coarsened "
                                                "settings)", check=scene_overrides)
    target_overrides: tuple[str, ...] = option((), doc="overrides of the direct solves on the cut object "
                                                       "(and of the uncut reference at the same points), "
                                                       "e.g. fewer patterns", check=scene_overrides)
    centre: tuple[float, float] = option((0.05, 0.0), doc="(x, y) of the slot's centre on the top face "
                                                          "(object.cut.centre)", unit="length")
    length: float = option(0.12, doc="slot length along x (object.cut.length)", unit="length", check=positive)
    width: float = option(0.006, doc="slot width along y (object.cut.width)", unit="length", check=positive)
    depth: float = option(0.04, doc="slot depth from the top face (object.cut.depth)", unit="length",
                          check=positive)
    points: tuple[Point, ...] = option(doc="contact points on the cut object (snapped to its nearest coarse "
                                           "surface vertices): near and far from the slot", check=non_empty)
    near: float | None = option(None, doc="a contact closer than this to the slot (in the top plane) counts "
                                          "as near (default: stamp.radius, i.e. the stamp reaches the "
                                          "slot)", unit="length", check=positive)
    compare_uncut: bool = option(True, doc="also solve the uncut pillow at exactly the same points (the "
                                           "detail the cut changes, the model's error there without the cut)")
    models: tuple[str, ...] = option(("rbf", "shepard", "shepard/ncc+magnitude"),
                                     doc="blending models compared, 'blend' or 'blend/metric' as in the "
                                         "transfer experiment (each fitted by leave-one-out on the uncut "
                                         "examples); the first drives the runtime path and the "
                                         "figures", check=lambda v: non_empty(v) or model_specs(v))
    runtime_path: bool = option(True, doc="bind the uncut model to the cut coarse mesh and enrich the press "
                                          "contacts with the stand-in simulator's coarse state")
    runtime_model: str | None = option(None, doc="the model (one of models) the runtime path binds (default: "
                                                 "the first)", check=lambda v: model_specs([v]))
    figure_examples: int = option(4, doc="true vs predicted stamps shown", check=in_range(1, 12))
    dpi: int = option(100, doc="resolution of the figures", check=in_range(30, 300))

    def _validate(self):
        yield from runtime_model_errors(self.models, self.runtime_model)


# -- geometry -------------------------------------------------------------------------------


def slot_distance(points, centre, length: float, width: float) -> np.ndarray:
    """Distance in the x-y plane from points (K, 3) to the slot's rectangle (0 inside; round-off
    below 1e-12 of the slot's length is 0)."""
    P = np.atleast_2d(np.asarray(points, dtype=np.float64))
    dx = np.maximum(np.abs(P[:, 0] - centre[0]) - 0.5 * length, 0.0)
    dy = np.maximum(np.abs(P[:, 1] - centre[1]) - 0.5 * width, 0.0)
    d = np.hypot(dx, dy)
    return np.where(d < 1e-12 * length, 0.0, d)


# -- the experiment ---------------------------------------------------------------------------


def _cut_item(p: CutExperimentParams) -> str:
    return (f"object.cut={{centre = [{p.centre[0]!r}, {p.centre[1]!r}], length = {p.length!r}, "
            f"width = {p.width!r}, depth = {p.depth!r}}}")


@EXPERIMENTS.register("cut", CutExperimentParams,
                      doc="the uncut pillow's examples on a pillow with a slot cut into it, against direct "
                          "solves")
def run(params: CutExperimentParams, ctx: Context) -> Result:
    """Uncut examples on the cut object, near and far from the cut (module docstring)."""
    root = ctx.out_dir.parent
    blends = params.models
    base = load_scene(ctx.resolve(params.source))
    uncut_cfg = scene_variant(base, overrides=params.overrides, where="experiment.overrides")
    if uncut_cfg.object.shape != "pillow":
        raise ConfigError("experiment.source", "expected a pillow scene (the cut is a pillow option), got "
                                               f"shape {uncut_cfg.object.shape!r}")
    points = "[" + ", ".join(f"[{x!r}, {y!r}, {z!r}]" for x, y, z in params.points) + "]"
    name = uncut_cfg.scene.name
    cut_cfg = scene_variant(base, overrides=params.overrides + (_cut_item(params), f"sites.points={points}",
                                                                 f"scene.name='{name}-cut'")
                            + params.target_overrides, where="experiment.target_overrides")
    ctx.log(f"cut: a slot {params.length:g} x {params.width:g}, {params.depth:g} deep, centred at "
            f"{list(params.centre)} on the top of {name}")
    source = source_model(uncut_cfg, root, blends=blends, log=ctx.log)
    cut_cfg, cut_db, _ = acquire_scene(cut_cfg, root, log=ctx.log)
    record, examples = load_examples(cut_db, cut_cfg.scene.name)
    s = evaluate(source, cut_cfg, record, examples, blends=blends, runtime_path=params.runtime_path,
                 runtime_model=params.runtime_model)
    R = float(cut_cfg.stamp.radius)
    near_at = params.near if params.near is not None else R

    # the uncut pillow at exactly the same points
    sites = sorted({site_of(e.key) for e in examples})
    site_points = {site_of(e.key): np.asarray(e.contact_point) for e in examples}
    uncut = {}
    if params.compare_uncut and sites:
        ref_cfg = scene_variant(base, overrides=params.overrides + (f"scene.name='{name}-ref'",)
                                + params.target_overrides, where="experiment.target_overrides")
        _, ref = solve_points(ref_cfg, [site_points[k] for k in sites], root=root, log=ctx.log)
        index = dict(enumerate(sites))  # point i of the reference solve -> the cut example's contact
        for e in ref:
            uncut[(index[site_index(e)], e.key.split("/", 2)[2])] = e

    rows, nan = [], 0
    groups = {"near": {b: [] for b in blends}, "far": {b: [] for b in blends}}
    change = {"near": [], "far": []}
    uncut_err = {"near": [], "far": []}
    b0 = blends[0]
    for e, c, rt in s["rows"]:
        dist = float(slot_distance(e.contact_point, params.centre, params.length, params.width)[0])
        where = "near" if dist < near_at else "far"
        for b in blends:
            groups[where][b].append(c[b]["error"])
        ref = uncut.get((site_of(e.key), e.key.split("/", 2)[2]))
        ch = ue = None
        if ref is not None and ref.status == "ok":
            moved, moved_mask = restamp(ref.stamp, ref.mask, R, ref.frame, e.frame)
            ch = relative_error(moved, e.stamp, e.mask)
            pred_u, _ = source.enrichers[b0].stamp(ref.site, ref.deformation)
            ue = relative_error(pred_u, ref.stamp, ref.mask)
            change[where].append(ch)
            uncut_err[where].append(ue)
        if rt is not None:
            nan += int(np.isnan(rt["offsets"]).sum())
        nan += sum(int(np.isnan(c[b]["pred"]).sum()) for b in blends)
        rows.append([e.key, where, dist, e.pattern, describe_load(e), e.frame_rule,
                     float(np.asarray(e.site)[0]), *[c[b]["error"] for b in blends],
                     ch if ch is not None else "-", ue if ue is not None else "-",
                     rt["error"] if rt else "-",
                     rt["max_offset"] / max(rt["max_true"], 1e-300) if rt else "-",
                     (rt["finite"] if rt else "-")])
    for e in s["failed"]:
        d = e.diagnostics
        dist = float(slot_distance(e.contact_point, params.centre, params.length, params.width)[0])
        rows.append([e.key, "near" if dist < near_at else "far", dist, e.pattern, describe_load(e), "failed",
                     f"{d.get('reason')} at {d.get('quantity')} {d.get('attempted_load')}",
                     *["-"] * len(blends), "-", "-", "-", "-", "-"])

    # runtime offsets on the slot walls (vertices of the cut surface inside the slot's footprint)
    top = float(uncut_cfg.object.params.size[2])
    P = record.surface_points
    walls = (slot_distance(P, params.centre, params.length + 1e-9, params.width
                           + 1e-9) <= 1e-9) & (P[:, 2] < top - 1e-9)
    wall_max = [float(np.linalg.norm(rt["offsets"][walls], axis=1).max()) if walls.any() else 0.0
                for _, _, rt in s["rows"] if rt is not None]
    ratios = [rt["max_offset"] / max(rt["max_true"], 1e-300) for _, _, rt in s["rows"] if rt is not None]
    finite = all(rt["finite"] for _, _, rt in s["rows"] if rt is not None)

    metrics = {"nan_count": nan, "examples": len(s["rows"]), "failed": len(s["failed"]),
               "source_examples": int(source.examples.n), "slot_wall_vertices": int(walls.sum()),
               "runtime_offsets_finite": bool(finite),
               "runtime_max_offset_over_true_max": float(max(ratios)) if ratios else None,
               "runtime_max_offset_over_source_max": (float(max(rt["max_offset"] for _, _,
                                                                rt in s["rows"] if rt is not None)
                                                       / max(s["source_max"], 1e-300)) if ratios else None),
               "runtime_max_offset_on_slot_walls": float(max(wall_max)) if wall_max else None}
    for b in blends:
        for where in ("near", "far"):
            metrics[f"{model_key(b)}_{where}_median"] = median_or_none(groups[where][b])
            metrics[f"{model_key(b)}_{where}_max"] = (float(max(groups[where][b])) if groups[where][b]
                                                      else None)
        metrics[f"{model_key(b)}_loo_median"] = median_or_none(source.loo_relative[b])
        metrics[f"{model_key(b)}_site_out_median"] = median_or_none(source.site_out[b])
    for where in ("near", "far"):
        metrics[f"cut_changes_detail_{where}_median"] = median_or_none(change[where])
        metrics[f"uncut_same_point_{model_key(b0)}_{where}_median"] = median_or_none(uncut_err[where])
    metrics["runtime_median"] = median_or_none(s["runtime"])

    summary_rows = []
    for where in ("near", "far"):
        n = len(groups[where][b0])
        summary_rows.append([where, n, *[median_or_none(groups[where][b]) if n else "-" for b in blends],
                             median_or_none(change[where]) if change[where] else "-",
                             median_or_none(uncut_err[where]) if uncut_err[where] else "-"])
    tables = {
        "cut": Table(["contacts", "examples", *[f"error on the cut pillow ({b}, median)" for b in blends],
                      "cut vs uncut true detail (median)", f"same point, uncut pillow ({b0}, median)"],
                     summary_rows,
                     caption=("Relative RMS stamp error against the direct solve on the cut pillow (no "
                              f"enrichment = 1); near: the contact is closer than {near_at:g} to the slot. "
                              "The uncut examples' same-object LOO "
                              "median: " + ", ".join(f"{b} {np.median(source.loo_relative[b]):.3f}"
                                                                      for b in blends) + ".")),
        "contacts": Table(["true example (cut pillow)", "near/far", "distance to slot", "pattern", "load",
                           "frame rule", "rho_0", *[f"error ({b})" for b in blends],
                           "cut vs uncut true detail", f"uncut pillow, same point ({b0})",
                           "runtime path error", "runtime max offset / true max", "runtime offsets finite"],
                          rows, caption="Every contact on the cut pillow."),
    }
    figures = {}
    if s["rows"]:
        def label_of(e):
            d = float(slot_distance(e.contact_point, params.centre, params.length, params.width)[0])
            return (f"{site_of(e.key)} {'near' if d < near_at else 'far'} ({d:.3g})\n{e.pattern} "
                    f"{describe_load(e)}")

        figures["stamps"] = stamp_figure(ctx.path("stamps.png"), "uncut examples on the cut pillow",
                                         s["rows"], blends, params.figure_examples, params.dpi,
                                         label_of=label_of)
        figures["offsets"] = _offsets_figure(ctx.path("offsets.png"), record, s["rows"], params, near_at,
                                             params.dpi)
    text = _summary(params, s, groups, change, uncut_err, metrics, blends, near_at)
    return Result(metrics=metrics, tables=tables, figures=figures, summary=text)


def _summary(params, s, groups, change, uncut_err, metrics, blends, near_at) -> str:
    b0 = blends[0]
    lines = [f"A slot {params.length:g} long, {params.width:g} wide and {params.depth:g} deep, centred at "
             f"{list(params.centre)}; {metrics['examples']} converged examples on the cut pillow "
             f"({metrics['failed']} failed), {metrics['source_examples']} uncut examples; **NaN count "
             f"{metrics['nan_count']}**."]
    for where in ("near", "far"):
        g = groups[where]
        if not g[b0]:
            lines.append(f"- {where} (distance < {near_at:g}): no example." if where == "near" else
                         f"- {where}: no example.")
            continue
        part = ", ".join(f"{b} median {np.median(g[b]):.3f} (max {max(g[b]):.3f})" for b in blends)
        extra = ""
        if change[where]:
            extra = (f"; the cut changes the true detail by {np.median(change[where]):.3f} (median, relative "
                     f"to the cut detail); the {b0} model's error at the same points of the uncut pillow is "
                     f"{np.median(uncut_err[where]):.3f}")
        lines.append(f"- **{where}** the cut ({len(g[b0])} examples): error {part}{extra}.")
    if params.runtime_path and metrics.get("runtime_max_offset_over_true_max") is not None:
        lines.append(f"- Runtime path ({s['runtime_model']}, bound to the cut coarse mesh): offsets finite "
                     f"everywhere: {metrics['runtime_offsets_finite']}; largest offset / largest true detail "
                     f"of the same contact {metrics['runtime_max_offset_over_true_max']:.3g}, / largest "
                     f"detail of any uncut example {metrics['runtime_max_offset_over_source_max']:.3g}; "
                     f"largest offset on the {metrics['slot_wall_vertices']} slot-wall vertices "
                     f"{metrics['runtime_max_offset_on_slot_walls']:.3g}; world-space error median "
                     f"{metrics['runtime_median']:.3f}.")
    return "\n".join(lines)


def _offsets_figure(path, record, rows, params, near_at, dpi) -> Path:
    """Top view of the cut pillow near the slot: |runtime offset| and |true detail| for the press nearest the
    cut."""
    from matplotlib.patches import Rectangle

    press = [(e, rt) for e, _, rt in rows if rt is not None]
    if not press:
        return placeholder(path, "no press contact", dpi)
    dist = [float(slot_distance(e.contact_point, params.centre, params.length, params.width)[0]) for e,
            _ in press]
    # the deepest press of the contact nearest the slot, and of the farthest
    order = np.argsort(dist)
    chosen = []
    for idx in (order[0], order[-1]):
        site = site_of(press[idx][0].key)
        same = [k for k in range(len(press)) if site_of(press[k][0].key) == site]
        chosen.append(max(same, key=lambda k: press[k][0].params["depth"]))
    chosen = list(dict.fromkeys(chosen))
    P, T, N = record.surface_points, record.surface_triangles, record.surface_normals
    up = N[T].mean(axis=1)[:, 2] > 0.5
    fig = figure(9.0, 3.3 * len(chosen) + 0.3, dpi)
    for r, k in enumerate(chosen):
        e, rt = press[k]
        R = float(e.stamp_radius)
        p = np.asarray(e.contact_point)
        vmax = max(float(np.linalg.norm(rt["true_offsets"], axis=1).max()),
                   float(np.linalg.norm(rt["offsets"], axis=1).max()), 1e-30)
        for c, (vals, name) in enumerate(((rt["true_offsets"], "true detail (direct solve, cut pillow)"),
                                          (rt["offsets"],
                                           f"runtime offsets (uncut examples), error {rt['error']:.2f}"))):
            ax = fig.add_subplot(len(chosen), 2, 2 * r + c + 1)
            mag = np.linalg.norm(vals, axis=1)
            im = ax.tripcolor(P[:, 0], P[:, 1], T[up], mag, shading="gouraud", cmap="viridis", vmin=0.0,
                              vmax=vmax)
            ax.add_patch(Rectangle((params.centre[0] - params.length / 2,
                                    params.centre[1] - params.width / 2),
                                   params.length, params.width, fill=False, ec="r", lw=1))
            ax.plot(p[0], p[1], "w+", ms=8)
            ax.set_xlim(p[0] - 1.6 * R, p[0] + 1.6 * R)
            ax.set_ylim(p[1] - 1.6 * R, p[1] + 1.6 * R)
            ax.set_aspect("equal")
            d = dist[k]
            ax.set_title(f"{name}\n{site_of(e.key)} ({'near' if d < near_at else 'far'}, {d:.3g} from the "
                         f"slot), {describe_load(e)}", fontsize=7)
            ax.tick_params(labelsize=6)
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02, label="|offset|").ax.tick_params(labelsize=6)
    return save(fig, path)
