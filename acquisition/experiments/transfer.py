"""Experiment ``transfer``: examples of one object used on another (paper 6.5, 6.6, Fig. 8, 9).

For every case (``[[experiment.cases]]``) a *source* scene is acquired and fitted
(:func:`ddenrich.acquisition.pipeline.run.acquire`, then the scene's ``[fit]``, with the
coarsened settings of ``overrides`` so that it runs in minutes), and the *target* object
is solved directly at a few contact points: the same pipeline (``acquire`` =
:func:`~ddenrich.acquisition.pipeline.run.run_task` per point and pattern: the fine
hyperelastic contact solve, its coarse counterpart, the detail and its stamp) on the
target's scene, whose acquisition points are the contact points (its segmentation's, or
``sites.points``). Each converged target step is a *true example*: its site and
deformation descriptors are the target's own (computed on the target's coarse mesh, in
the target's stamping frame), its stamp the detail of the direct high-resolution solve.

The transferred prediction is the source model queried with the target's descriptors,
``Enricher.stamp(site, deformation)`` (the blended stamp, in the query's frame). Errors
are relative RMS stamp errors over the true stamp's mask,

    e = sqrt(sum_mask |Psi_pred - Psi_true|^2) / sqrt(sum_mask |Psi_true|^2),

so that "no enrichment" (Psi_pred = 0) is exactly 1. Beside it: the *same-object*
leave-one-out error of the source (each source example predicted from the others,
Rippa's closed form at the fitted widths, the same relative measure), and the *best
single source example* (the smallest e over the source stamps taken one at a time: what
the example set could offer at best without blending).

The runtime path (``runtime_path = true``): the source model is also bound to the
target's coarse mesh (``Enricher.bind``: site descriptors computed on the target, paper
§7) and each press contact is enriched with the coarse displacement of the run-time
stand-in simulator (:class:`~ddenrich.acquisition.coarse.simulate.CoarseSimulator`: the tool
sphere as a hard constraint, as a simulator would). Its offsets at the coarse surface
vertices are compared with the true stamp looked up at the same vertices in the true
example's frame, ``B Psi_true(B^T (x - p))`` (rotation R_p ~ I, which holds for presses):
the same relative RMS error, now in world space and with the simulator's coarse state.

Sources and targets are acquired under ``<output>/_scenes/<scene>-<hash of its
settings>/`` (shared with the ``cut`` experiment; a rerun resumes).

Scene overrides are strings ``"section.key=value"`` with the value in TOML syntax
(``"mesh.fine_size=0.01"``, ``'patterns=[{kind = "press", depths = [0.02]}]'``);
``share`` copies sections or dotted keys of the source scene into the target first (what
must agree for the examples to apply: window, tool, stamp, patterns).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..scene._schema import ConfigError, in_range, non_empty, option, positive
from ..scene.config import load_scene
from ._acquire import acquire_scene, load_examples
from ._evaluate import evaluate, example_table_rows, examples_table, source_model, stamp_figure
from ._figures import figure, save
from ._options import identifier, model_key, model_specs, runtime_model_errors, scene_overrides
from ._runner import EXPERIMENTS, Context, Result, Table
from ._scenes import scene_variant
from ._stats import median_or_none

__all__ = ["TransferCase", "TransferParams", "case_metrics", "case_rows", "run"]


@dataclass(frozen=True, kw_only=True)
class TransferCase:
    name: str = option(doc="identifier of the case (metric prefix, figure name)", check=identifier)
    label: str | None = option(None, doc="name in tables and figures (default: 'source -> target')")
    source: str = option(doc="scene config whose examples are acquired and fitted (relative to the working "
                             "directory if it exists there, else to this file)")
    target: str = option(doc="scene config of the object the examples are used on")
    share: tuple[str, ...] = option(("descriptors", "tool", "stamp", "patterns"),
                                    doc="sections or dotted keys (e.g. 'object.material') copied from the "
                                        "source scene into the target before the overrides")
    overrides: tuple[str, ...] = option((), doc="'section.key=value' overrides (TOML values) applied to both "
                                                "scenes, e.g. coarsened mesh settings", check=scene_overrides)
    source_overrides: tuple[str, ...] = option((), doc="overrides of the source scene only (after overrides)",
                                               check=scene_overrides)
    target_overrides: tuple[str, ...] = option((), doc="overrides of the target scene only (after "
                                                       "overrides), e.g. 'sites.regions=3' or "
                                                       "'sites.points=[[x, y, z], ...]' for the contact "
                                                       "points", check=scene_overrides)


@dataclass(frozen=True, kw_only=True)
class TransferParams:
    cases: tuple[TransferCase, ...] = option(doc="the source -> target pairs ([[experiment.cases]] tables)",
                                             check=non_empty)
    models: tuple[str, ...] = option(("rbf", "shepard", "shepard/ncc+magnitude"),
                                     doc="blending models compared, 'blend' or 'blend/metric' (blend rbf | "
                                         "shepard, metric ncc | ncc+magnitude; default metric: the scene's "
                                         "fit.metric), each fitted by leave-one-out on the source examples "
                                         "with the scene's other [fit] settings; the first drives the "
                                         "runtime path, the width scan and the "
                                         "figures", check=lambda v: non_empty(v) or model_specs(v))
    width_factors: tuple[float, ...] = option((1.0, 2.0, 4.0, 8.0, 16.0, 64.0),
                                              doc="site-width scan: sigma_rho multiplied by these factors "
                                                  "(sigma_u, lambda request and top_k as fitted; first "
                                                  "blend): the transferred error and the source's "
                                                  "leave-one-out error at "
                                                  "each", check=lambda v: non_empty(v) or positive(v))
    runtime_path: bool = option(True, doc="also bind the source model to the target's coarse mesh and enrich "
                                          "the press contacts with the stand-in simulator's coarse state "
                                          "(world-space error)")
    runtime_model: str | None = option(None, doc="the model (one of models) the runtime path binds (default: "
                                                 "the first)", check=lambda v: model_specs([v]))
    figure_examples: int = option(4, doc="true vs transferred stamps shown per case", check=in_range(1, 12))
    dpi: int = option(100, doc="resolution of the figures", check=in_range(30, 300))

    def _validate(self):
        yield from runtime_model_errors(self.models, self.runtime_model)
        names = [c.name for c in self.cases]
        if len(set(names)) != len(names):
            yield "cases", f"expected distinct case names, got {names}"


@EXPERIMENTS.register("transfer", TransferParams,
                      doc="examples of one object used on another, against direct solves on the target")
def run(params: TransferParams, ctx: Context) -> Result:
    """Acquire + fit each source, solve each target directly, compare (module docstring)."""
    root = ctx.out_dir.parent
    blends = params.models
    cases_rows, example_rows, metrics, figures, errors = [], [], {}, {}, []
    per_case: dict[str, dict] = {}
    for i, case in enumerate(params.cases):
        where = f"experiment.cases[{i}]"
        label = case.label or f"{Path(case.source).stem} -> {Path(case.target).stem}"
        ctx.log(f"case {case.name}: {label}")
        src_cfg = scene_variant(load_scene(ctx.resolve(case.source)), overrides=case.overrides
                                + case.source_overrides, where=f"{where}.source_overrides")
        tgt_cfg = scene_variant(load_scene(ctx.resolve(case.target)), overrides=case.overrides
                                + case.target_overrides, share_from=src_cfg, share=case.share,
                                where=f"{where}.target_overrides")
        try:
            source = source_model(src_cfg, root, blends=blends, log=ctx.log)
            tgt_cfg, tgt_db, _ = acquire_scene(tgt_cfg, root, log=ctx.log)
            record, examples = load_examples(tgt_db, tgt_cfg.scene.name)
            summary = evaluate(source, tgt_cfg, record, examples, blends=blends,
                               runtime_path=params.runtime_path, width_factors=params.width_factors,
                               runtime_model=params.runtime_model)
        except (ConfigError, KeyboardInterrupt):
            raise
        # a case that cannot run (e.g. a mesh gmsh cannot make) is reported, not fatal
        except Exception as err:
            ctx.log(f"  case {case.name} FAILED: {type(err).__name__}: {err}")
            errors.append([case.name, label, f"{type(err).__name__}: {err}"])
            metrics[f"{case.name}_error"] = f"{type(err).__name__}: {err}"
            continue
        summary["label"] = label
        per_case[case.name] = summary
        metrics.update(case_metrics(case.name, summary, blends))
        cases_rows += case_rows(label, summary, blends)
        example_rows += [[case.name, *r] for r in example_table_rows(summary, blends)]
        if summary["rows"]:
            figures[f"stamps_{case.name}"] = stamp_figure(ctx.path(f"stamps_{case.name}.png"), label,
                                                          summary["rows"], blends, params.figure_examples,
                                                          params.dpi)
        e = summary["errors"][blends[0]]
        ctx.log(f"  {label}: transferred ({blends[0]}) relative error median "
                f"{np.median(e) if e.size else float('nan'):.3f} over {e.size} examples (same-object LOO "
                f"{np.median(summary['loo'][blends[0]]):.3f}, no enrichment 1)")
    all_errs = np.concatenate([s["errors"][blends[0]] for s in per_case.values()] + [np.zeros(0)])
    metrics["transfer_median_all"] = float(np.median(all_errs)) if all_errs.size else None
    metrics["nonfinite_predictions"] = int(sum(s["nonfinite"] for s in per_case.values()))
    figures["summary"] = summary_figure(ctx.path("summary.png"), per_case, blends, params.dpi)
    tables = {"transfer": cases_table(cases_rows, blends),
              "examples": examples_table(example_rows, blends, first="case")}
    if any(s["scan"] for s in per_case.values()):
        tables["width_scan"] = scan_table(per_case, blends[0])
        figures["width_scan"] = scan_figure(ctx.path("width_scan.png"), per_case, blends[0], params.dpi)
        for name, s in per_case.items():
            if s["scan"]:
                best = min(s["scan"], key=lambda r: float(np.median(r["errors"])))
                metrics[f"{name}_scan_best_factor"] = best["factor"]
                metrics[f"{name}_scan_best_transfer_median"] = float(np.median(best["errors"]))
                metrics[f"{name}_scan_best_loo_median"] = float(np.median(best["loo"]))
    text = summary_text(per_case, blends)
    if errors:
        tables["failed_cases"] = Table(["case", "label", "error"], errors,
                                       caption="Cases that could not run.")
        text += "\n" + "\n".join(f"- **{label}**: could not run: {err}" for _, label, err in errors)
    metrics["failed_cases"] = len(errors)
    return Result(metrics=metrics, tables=tables, figures=figures, summary=text)


def case_metrics(name: str, s: dict, blends) -> dict:
    """The headline metrics of one case of an :func:`._evaluate.evaluate` result."""
    out = {f"{name}_examples": int(len(s["rows"])), f"{name}_failed": len(s["failed"]),
           f"{name}_source_examples": int(s["source"].examples.n)}
    for b in blends:
        e = s["errors"][b]
        k = model_key(b)
        out.update({f"{name}_{k}_transfer_median": median_or_none(e),
                    f"{name}_{k}_transfer_max": float(e.max()) if e.size else None,
                    f"{name}_{k}_below_baseline": int((e < 1.0).sum()),
                    f"{name}_{k}_loo_median": median_or_none(s["loo"][b]),
                    f"{name}_{k}_site_out_median": median_or_none(s["source"].site_out[b])})
    out[f"{name}_best_single_median"] = median_or_none(s["best"])
    out[f"{name}_runtime_median"] = median_or_none(s["runtime"])
    return out


def case_rows(label: str, s: dict, blends) -> list:
    """One row of the cases table per model."""
    src = s["source"]
    rows = []
    for b in blends:
        e = s["errors"][b]
        enr = src.enrichers[b]
        pat = {k: np.array([c[b]["error"] for ex, c, _ in s["rows"]
                            if (ex.pattern == "press") == (k == "press")])
               for k in ("press", "shear")}
        rows.append([
            label, b, f"{src.examples.n} ({src.failed} failed)", f"{enr.sigma_rho:.3g} / {enr.sigma_u:.3g}",
            median_or_none(s["loo"][b]), median_or_none(src.site_out[b]) if src.site_out[b].size else "-",
            s["contacts"], f"{len(s['rows'])} ({len(s['failed'])} failed)",
            median_or_none(pat["press"]) if pat["press"].size else "-",
            median_or_none(pat["shear"]) if pat["shear"].size else "-", median_or_none(e) if e.size else "-",
            f"{float(e.min()):.3g} .. {float(e.max()):.3g}" if e.size else "-",
            f"{int((e < 1).sum())}/{e.size}", median_or_none(s["best"]) if s["best"].size else "-",
            (median_or_none(s["runtime"]) if s["runtime"].size else "-") if b == s["runtime_model"] else "-",
        ])
    return rows


def cases_table(rows, blends) -> Table:
    return Table(
        ["case", "model", "source examples", "sigma_rho / sigma_u", "same-object LOO (median)",
         "same-object leave-one-site-out (median)", "target contacts",
         "target examples", "transferred: press (median)", "transferred: shear (median)",
         "transferred (median)", "transferred (range)", "below no-enrichment",
         "best single source example (median)", "runtime path, press (median)"],
        rows,
        caption=("Relative RMS stamp error over the true stamp's mask (no enrichment = 1). Same-object LOO: "
                 "each source example predicted from the other source examples (each model at its own "
                 "LOO-fitted widths); leave-one-site-out: from the examples of the other acquisition points "
                 "only (a new contact). Best single: the one source stamp closest to the truth. Runtime "
                 "path: the source model bound to the target's coarse mesh, coarse state from the stand-in "
                 "simulator, world-space offsets (on the row of the model it binds)."))


def scan_table(per_case: dict, blend: str) -> Table:
    rows = []
    for s in per_case.values():
        for r in s["scan"]:
            e = r["errors"]
            rows.append([s["label"], r["factor"], r["sigma_rho"], float(np.median(e)), float(e.min()),
                         float(e.max()), f"{int((e < 1).sum())}/{e.size}", float(np.median(r["loo"]))])
    return Table(["case", "sigma_rho factor", "sigma_rho", "transferred (median)", "transferred (min)",
                  "transferred (max)", "below no-enrichment", "same-object LOO (median)"], rows,
                 caption=(f"The {blend} model refolded with sigma_rho times a factor (sigma_u, lambda "
                          "request, top_k as fitted): factor 1 is what leave-one-out on the source chose."))


def scan_figure(path, per_case: dict, blend: str, dpi) -> Path:
    fig = figure(6.5, 3.8, dpi)
    ax = fig.add_subplot(1, 1, 1)
    for k, s in enumerate(per_case.values()):
        if not s["scan"]:
            continue
        f = [r["factor"] for r in s["scan"]]
        line, = ax.semilogx(f, [float(np.median(r["errors"])) for r in s["scan"]], "o-", ms=4,
                            label=f"{s['label']}: transferred")
        ax.semilogx(f, [float(np.median(r["loo"])) for r in s["scan"]], "s--", ms=3, color=line.get_color(),
                    alpha=0.7, label=f"{s['label']}: same-object LOO")
    ax.axhline(1.0, color="k", ls=":", lw=1, label="no enrichment")
    ax.set_xlabel("sigma_rho / sigma_rho chosen by leave-one-out on the source")
    ax.set_ylabel("relative RMS stamp error (median)")
    ax.set_title(f"site width scan ({blend})", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=6)
    return save(fig, path)


def summary_text(per_case: dict, blends) -> str:
    lines = []
    for name, s in per_case.items():
        if not s["rows"]:
            lines.append(f"- **{s['label']}**: no converged target example ({len(s['failed'])} failed).")
            continue
        parts = []
        for b in blends:
            e = s["errors"][b]
            parts.append(f"{b}: transferred median {np.median(e):.3f} (range {e.min():.3f} .. {e.max():.3f}, "
                         f"{int((e < 1).sum())}/{e.size} below no-enrichment = 1), same-object LOO median "
                         f"{np.median(s['loo'][b]):.3f}, leave-one-site-out median "
                         f"{median_or_none(s['site_out'][b]) if s['site_out'][b].size else float('nan'):.3f}")
        rt = s["runtime"]
        lines.append(
            f"- **{s['label']}** ({s['source'].examples.n} source examples, {len(s['rows'])} target examples "
            f"at {s['contacts']} contacts, {len(s['failed'])} failed): " + "; ".join(parts)
            + f"; best single source example median {np.median(s['best']):.3f}"
            + (f"; runtime path ({s['runtime_model']}, bound to the target, the simulator's coarse state) "
               f"median {np.median(rt):.3f}" if rt.size else "") + ".")
    return "\n".join(lines)


def summary_figure(path, per_case: dict, blends, dpi) -> Path:
    fig = figure(max(5.0, 2.6 * len(per_case) + 1.5) + 2.5, 3.8, dpi)
    ax = fig.add_subplot(1, 1, 1)
    palette = ("tab:blue", "tab:purple", "tab:red", "tab:cyan")
    colors = {b: palette[i % len(palette)] for i, b in enumerate(blends)}
    series = [(f"same-object LOO ({b})", ("loo", b), "tab:green" if b == blends[0] else "tab:olive")
              for b in blends[:2]]
    series += [(f"same-object leave-one-site-out ({blends[0]})", ("site_out", blends[0]), "tab:brown")]
    series += [(f"transferred ({b})", ("errors", b), colors.get(b, "tab:blue")) for b in blends]
    series += [("best single source example", ("best", None), "tab:gray"),
               ("runtime path", ("runtime", None), "tab:orange")]
    width = 0.8 / len(series)
    labels = []
    for i, s in enumerate(per_case.values()):
        labels.append(s["label"])
        for k, (lab, (key, b), col) in enumerate(series):
            v = s[key][b] if b is not None else s[key]
            v = np.asarray(v, dtype=float)
            v = v[np.isfinite(v)]
            if not v.size:
                continue
            x = i + (k - (len(series) - 1) / 2) * width
            ax.bar(x, float(np.median(v)), width, color=col, alpha=0.6, label=lab if i == 0 else None)
            ax.plot(np.full(v.size, x), v, "k.", ms=2)
    ax.axhline(1.0, color="k", ls="--", lw=1, label="no enrichment")
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, fontsize=7)
    ax.set_ylabel("relative RMS stamp error")
    top = 2.5
    ax.set_ylim(0.0, top)
    ax.set_title(f"bars: median; dots: every example (clipped at {top:g})", fontsize=9)
    ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.3, axis="y")
    return save(fig, path)
