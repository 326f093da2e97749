"""A source model fitted on one scene, evaluated against true examples solved directly.

The transfer and cut experiments (and any experiment that asks "how well do these
examples predict that detail") share these steps:

1. :func:`source_model` -- acquire (resuming) and fit a source scene, with its same-object
   leave-one-out and leave-one-*site*-out errors per model (:class:`SourceModel`);
2. :func:`compare_example` -- the model's prediction ``Enricher.stamp(site, deformation)``
   of a true example, its relative error (:func:`._stats.relative_error`, no enrichment
   = 1) and the best single source stamp (the oracle);
3. :class:`RuntimeCheck` -- the model bound to the target's coarse mesh and driven by the
   stand-in simulator (the run-time path, world-space offsets);
4. :func:`evaluate` -- all of it for every true example, :func:`width_scan` the error with
   the site width scaled.

Model specs are ``"blend"`` or ``"blend/metric"`` (:func:`._options.parse_model`). Tables
and figures of the comparison: :func:`example_table_rows`, :func:`examples_table`,
:func:`stamp_figure`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ddenrich.database import ExampleDatabase
from ddenrich.runtime import BlendModel, Enricher, ExampleSet, KernelWidths, loo_residuals, sample_stamp

from .._fenics import MPI
from ..coarse.simulate import CoarseSimulator
from ..mesh.meshing import build_coarse_mesh
from ..mesh.views import mesh_arrays
from ..pipeline.job import fit_stage
from ..pipeline.task import vertex_to_quadrature
from ..sites.segmentation import apply_transfer_floor
from ._acquire import acquire_scene, describe_load, site_of
from ._figures import figure, save
from ._options import parse_model
from ._runner import Table
from ._stats import masked_rms, relative_error

__all__ = [
    "SourceModel",
    "source_model",
    "leave_site_out",
    "compare_example",
    "width_scan",
    "RuntimeCheck",
    "evaluate",
    "example_table_rows",
    "examples_table",
    "pick_examples",
    "stamp_figure",
]


@dataclass
class SourceModel:
    """A fitted source scene.

    Attributes
    ----------
    cfg : SceneConfig
    database : Path
    enrichers : dict of str to ddenrich.runtime.Enricher
        One model per spec: the scene's [fit] model is the one stored in the database
        (``ddenrich fit``); another is fitted by KernelWidths with the same settings.
    examples : ddenrich.runtime.ExampleSet
        The 'ok' examples the models were fitted to.
    failed : int
        Examples stored as failed.
    loo_relative : dict of str to ndarray of shape (N,)
        Leave-one-out relative RMS error of each example (same-object), per model, at its
        fitted widths and lambda.
    site_out : dict of str to ndarray
        Leave-one-*site*-out relative errors (every example of one acquisition point
        predicted from the other points' examples: the same-object error at a new contact).
    seconds : float
    """

    cfg: object
    database: Path
    enrichers: dict
    examples: object
    failed: int
    loo_relative: dict
    site_out: dict
    seconds: float


def leave_site_out(examples, model) -> np.ndarray:
    """Relative error of every example predicted from the examples of the *other* sites.

    The widths, lambda, top_k and kernel of ``model`` (a BlendModel) are kept; sites are
    the ``siteNN`` part of the keys. Returns the errors of the examples whose site is not
    the only one (an empty array for a single-site set).
    """
    sites = np.array([site_of(k) for k in examples.keys])
    out = []
    for s_ in np.unique(sites):
        hold = sites == s_
        if hold.all() or (~hold).sum() < 2:
            continue
        m = BlendModel.fit(examples.subset(~hold), model.sigma_rho, model.sigma_u, blend=model.blend,
                           metric=model.metric, regularization=model.regularization, top_k=model.top_k,
                           kernel=model.kernel)
        enr = Enricher(m)
        for i in np.flatnonzero(hold):
            pred, _ = enr.stamp(examples.site[i], examples.deformation[i])
            out.append(relative_error(pred, examples.stamps[i], examples.masks[i]))
    return np.array(out, dtype=float)


def source_model(cfg, root: Path, *, blends=("rbf",), log=print) -> SourceModel:
    """Acquire (resuming) and fit a source scene; its same-object leave-one-out errors per model.

    ``blends`` are model specs ('blend' or 'blend/metric'). The scene's own model
    (``fit.blend``, ``fit.metric``) is fitted and stored as ``ddenrich run`` does
    (:func:`~ddenrich.acquisition.pipeline.job.fit_stage`) and loaded with ``Enricher.load``; the
    others are fitted in memory by ``KernelWidths`` with the scene's other ``[fit]`` settings.
    """
    t0 = time.perf_counter()
    cfg, db_path, _ = acquire_scene(cfg, root, log=log)
    fit_stage(cfg, db_path, log=lambda *a, **k: None)
    with ExampleDatabase.open(db_path, "r") as db:
        examples = ExampleSet.from_database(db)
        failed = len(db.failed())
        record = db.object(cfg.scene.name) if cfg.scene.name in db.object_names() else None
    f = cfg.fit
    # the other models get the scene's sigma_rho range with the same transfer floor as fit_stage
    widths, _ = apply_transfer_floor({"sigma_rho": f.sigma_rho, "transfer_floor": f.transfer_floor}, record)
    enrichers, loo, site_out = {}, {}, {}
    stamp_rms = np.maximum(masked_rms(examples.stamps, examples.masks), 1e-300)
    for blend in blends:
        kind, metric = parse_model(blend)
        metric = metric or f.metric
        if (kind, metric) == (f.blend, f.metric):
            enr = Enricher.load(db_path)  # the model `ddenrich fit` stored
        else:
            kw = KernelWidths(metric=metric, blend=kind, regularization=f.regularization,
                              sigma_rho=widths["sigma_rho"], sigma_u=f.sigma_u, grid=f.grid,
                              top_k=f.top_k).fit(examples)
            enr = Enricher(kw.model_)
        m = enr.model
        res = loo_residuals(examples, m.sigma_rho, m.sigma_u, blend=m.blend, metric=m.metric,
                            regularization=m.regularization, kernel=m.kernel)
        enrichers[blend] = enr
        loo[blend] = masked_rms(res, examples.masks) / stamp_rms
        site_out[blend] = leave_site_out(examples, m)
        log(f"  source {cfg.scene.name}, {blend}: {examples.n} examples ({failed} failed), sigma_rho "
            f"{m.sigma_rho:.3g}, sigma_u {m.sigma_u:.3g}, LOO relative error median "
            f"{np.median(loo[blend]):.3f}, leave-one-site-out "
            f"{np.median(site_out[blend]) if site_out[blend].size else float('nan'):.3f}")
    return SourceModel(cfg, db_path, enrichers, examples, failed, loo, site_out, time.perf_counter() - t0)


def compare_example(source: SourceModel, example, blend: str) -> dict:
    """A source model's prediction for a true example, and what it is measured against.

    Returns
    -------
    dict
        ``pred`` (G, G, 3) and ``coverage`` (G, G) (``Enricher.stamp``), ``error`` (relative
        RMS, :func:`._stats.relative_error`), ``best_single`` (smallest error of one source
        stamp), ``best_key``, ``largest_weight``, ``top_key`` (the example of the largest
        weight), ``d_rho`` (site distance to the nearest source example, over sigma_rho),
        ``true_rms`` (length).
    """
    enr = source.enrichers[blend]
    pred, coverage = enr.stamp(example.site, example.deformation)
    w = np.asarray(enr.weights(example.site, example.deformation))
    err = relative_error(pred, example.stamp, example.mask)
    singles = [relative_error(s, example.stamp, example.mask) for s in source.examples.stamps]
    j = int(np.argmin(singles))
    d_rho = np.linalg.norm(source.examples.site - example.site[None, :], axis=1)
    top = int(np.argmax(w)) if w.size else -1
    return {
        "pred": pred, "coverage": coverage, "error": err, "best_single": float(singles[j]),
        "best_key": source.examples.keys[j] if source.examples.keys is not None else str(j),
        "largest_weight": float(w.max()) if w.size else 0.0,
        "top_key": source.examples.keys[top] if (top >= 0 and source.examples.keys is not None) else "",
        "d_rho": float(d_rho.min() / enr.sigma_rho),
        "true_rms": float(masked_rms(example.stamp, example.mask)),
    }


def width_scan(source: SourceModel, examples, blend: str, factors) -> list[dict]:
    """The transferred error and the same-object LOO error with sigma_rho scaled.

    For each factor f the source model is refolded at (f sigma_rho, sigma_u) with the
    fitted lambda request, top_k, kernel and (rbf) KernelWidths' amplification guard.

    Returns
    -------
    list of dict
        ``factor``, ``sigma_rho``, ``errors`` (ndarray: each true example's relative
        error), ``loo`` (ndarray: each source example's LOO relative error).
    """
    m = source.enrichers[blend].model
    guard = KernelWidths().get_params()["max_amplification"] if m.blend == "rbf" else None
    lam = float(m.info.get("regularization_requested", m.regularization))
    ex = source.examples
    stamp_rms = np.maximum(masked_rms(ex.stamps, ex.masks), 1e-300)
    out = []
    for f in factors:
        sr = float(f) * m.sigma_rho
        model = BlendModel.fit(ex, sr, m.sigma_u, blend=m.blend, metric=m.metric, regularization=lam,
                               top_k=m.top_k, kernel=m.kernel, max_amplification=guard)
        enr = Enricher(model)
        errs = np.array([relative_error(enr.stamp(e.site, e.deformation)[0], e.stamp, e.mask)
                         for e in examples])
        res = loo_residuals(ex, sr, m.sigma_u, blend=m.blend, metric=m.metric,
                            regularization=model.regularization, kernel=m.kernel)
        out.append({"factor": float(f), "sigma_rho": sr, "errors": errs,
                    "loo": masked_rms(res, ex.masks) / stamp_rms})
    return out


class RuntimeCheck:
    """The source model bound to a target's coarse mesh, driven by the stand-in simulator.

    Parameters
    ----------
    enricher : ddenrich.runtime.Enricher
        The source model.
    cfg : SceneConfig
        The target scene (its coarse mesh is built or reused; its coarse model and tool).
    record : ObjectRecord
        The target's object record (coarse quadrature and surface) from its database.
    """

    def __init__(self, enricher, cfg, record):
        t0 = time.perf_counter()
        self.enricher = enricher
        self.cfg = cfg
        self.record = record
        coarse = build_coarse_mesh(cfg, comm=MPI.COMM_SELF)
        self.sim = CoarseSimulator(coarse, cfg)
        _, self.tets = mesh_arrays(coarse.mesh)
        self.bound = self.enricher.bind(record.points, record.volumes, record.surface_points,
                                        record.surface_normals, record.surface_triangles,
                                        density=record.density)
        self.seconds = time.perf_counter() - t0

    def press(self, example) -> dict:
        """Enrich the example's press (its contact point, normal, depth) on the bound mesh.

        Returns
        -------
        dict
            ``offsets`` (S, 3) at the coarse surface vertices, ``true_offsets`` (S, 3) (the
            true stamp looked up in the true frame, ``B Psi_true(B^T (x - p))``), ``error``
            (relative RMS over the vertices where either is non-zero; 0/0 -> 0),
            ``max_offset``, ``max_true``, ``finite``, ``weights``, ``frame_angle`` (degrees
            between the runtime's b_x and the true example's), ``result`` (the EnrichResult).
        """
        rec = self.record
        p = np.asarray(example.contact_point, dtype=np.float64)
        n = np.asarray(example.normal, dtype=np.float64)
        u_nodes = self.sim.press(p, n, float(example.params["depth"]))
        res = self.bound.enrich(p, vertex_to_quadrature(u_nodes, self.tets, self.cfg.descriptors.quadrature))
        B = np.asarray(example.frame)
        R = float(example.stamp_radius)
        local = (rec.surface_points - p) @ B
        keep = (np.all(np.abs(local) <= R, axis=1) & (rec.surface_normals @ B[:, 2] > 1e-6))
        true = np.zeros_like(rec.surface_points)
        if keep.any():
            true[keep] = sample_stamp(example.stamp, R, local[keep, :2], mask=example.mask) @ B.T
        on = keep | np.any(res.offsets != 0.0, axis=1)
        num = float(np.sqrt(((res.offsets[on] - true[on]) ** 2).sum()))
        den = float(np.sqrt((true[on] ** 2).sum()))
        err = (0.0 if num == 0.0 else math.inf) if den == 0.0 else num / den
        angle = float(np.degrees(np.arccos(np.clip(np.asarray(res.frame)[:, 0] @ B[:, 0], -1.0, 1.0))))
        return {"offsets": res.offsets, "true_offsets": true, "error": err,
                "max_offset": float(np.linalg.norm(res.offsets, axis=1).max()),
                "max_true": float(np.linalg.norm(true, axis=1).max()),
                "finite": bool(np.isfinite(res.offsets).all()), "weights": np.asarray(res.weights),
                "frame_angle": angle, "result": res}


def evaluate(source: SourceModel, cfg, record, examples, *, blends, runtime_path: bool, width_factors=(),
             runtime_model: str | None = None) -> dict:
    """Compare every true (target) example with the source models' predictions.

    Returns
    -------
    dict
        ``rows`` [(example, {blend: compare_example(...)}, runtime dict or None)],
        ``errors`` / ``loo`` {blend: ndarray}, ``best`` (best single source example),
        ``runtime`` (ndarray), ``failed`` (list of failed examples), ``contacts``,
        ``nonfinite`` (predictions or offsets with a non-finite value), ``source``,
        ``source_max`` (largest |source stamp|), ``scan`` (:func:`width_scan` of the first
        blend, empty without factors).
    """
    ok = [e for e in examples if e.status == "ok"]
    check = None
    if runtime_path and any(e.pattern == "press" for e in ok):
        check = RuntimeCheck(source.enrichers[runtime_model or blends[0]], cfg, record)
    rows = []
    nonfinite = 0
    for e in ok:
        c = {b: compare_example(source, e, b) for b in blends}
        rt = check.press(e) if (check is not None and e.pattern == "press") else None
        nonfinite += sum(not np.isfinite(v["pred"]).all() for v in c.values()) + (rt is not None
                                                                                  and not rt["finite"])
        rows.append((e, c, rt))
    return {
        "source": source, "rows": rows, "failed": [e for e in examples if e.status != "ok"],
        "nonfinite": int(nonfinite), "source_max": float(np.linalg.norm(source.examples.stamps,
                                                                        axis=-1).max()),
        "errors": {b: np.array([c[b]["error"] for _, c, _ in rows]) for b in blends},
        "best": np.array([c[blends[0]]["best_single"] for _, c, _ in rows]),
        "runtime": np.array([rt["error"] for _, _, rt in rows if rt is not None]),
        "loo": source.loo_relative, "site_out": source.site_out,
        "contacts": len({site_of(e.key) for e in examples}), "runtime_model": runtime_model or blends[0],
        "scan": (width_scan(source, [e for e, _, _ in rows], blends[0], width_factors)
                 if (rows and width_factors) else []),
    }


def example_table_rows(s: dict, blends) -> list:
    """One row per true example of an :func:`evaluate` result (failed ones with their reason)."""
    rows = []
    b0 = blends[0]
    for e, c, rt in s["rows"]:
        rows.append([e.key, e.pattern, describe_load(e), e.frame_rule, float(np.abs(e.stamp).max()),
                     *[c[b]["error"] for b in blends], c[b0]["best_single"], c[b0]["largest_weight"],
                     c[b0]["d_rho"], rt["error"] if rt else "-",
                     rt["max_offset"] / max(rt["max_true"], 1e-300) if rt else "-"])
    for e in s["failed"]:
        d = e.diagnostics
        rows.append([e.key, e.pattern, describe_load(e), "failed",
                     f"{d.get('reason')} at {d.get('quantity')} {d.get('attempted_load')}",
                     *["-"] * len(blends), "-", "-", "-", "-", "-"])
    return rows


def examples_table(rows, blends, *, first: str) -> Table:
    """The table of :func:`example_table_rows` (``first``: the name of a leading column)."""
    return Table(
        [first, "true example", "pattern", "load", "frame rule", "max |true stamp|",
         *[f"transferred error ({b})" for b in blends], "best single source", f"largest weight ({blends[0]})",
         "nearest d_rho / sigma_rho", "runtime path error", "runtime max offset / true max"],
        rows, caption="Every true example (direct solve): its stamp against the predictions.")


# -- figures ----------------------------------------------------------------------------------


def pick_examples(rows: list, count: int) -> list:
    """Up to ``count`` rows spread over the contacts: the deepest press, then a shear, per site."""
    by_site: dict[str, list] = {}
    for r in rows:
        by_site.setdefault(site_of(r[0].key), []).append(r)
    ordered = []
    for group in by_site.values():
        press = sorted((r for r in group if r[0].pattern == "press"), key=lambda r: -r[0].params["depth"])
        shear = sorted((r for r in group if r[0].pattern != "press"),
                       key=lambda r: -r[0].params.get("drag", 0.0))
        ordered.append(press + shear)
    picked = []
    k = 0
    while len(picked) < count and any(k < len(g) for g in ordered):
        for g in ordered:
            if k < len(g) and len(picked) < count:
                picked.append(g[k])
        k += 1
    return picked


def _stamp_panels(fig, rows, blends, *, label_of=None):
    """Rows of images: the true b_z component, each blend's prediction, |prediction - true| (first blend)."""
    n = len(rows)
    cols = 2 + len(blends)
    for r, (e, c, _) in enumerate(rows):
        R = float(e.stamp_radius)
        ext = [-R, R, -R, R]
        true = np.where(e.mask, e.stamp[..., 2], np.nan)
        preds = [np.where(e.mask, c[b]["pred"][..., 2], np.nan) for b in blends]
        diff = np.where(e.mask, np.linalg.norm(c[blends[0]]["pred"] - e.stamp, axis=-1), np.nan)
        vals = np.concatenate([true.ravel()] + [p.ravel() for p in preds])
        lim = float(np.nanmax(np.abs(vals))) if np.isfinite(vals).any() else 1.0
        lim = lim if lim > 0 else 1.0
        panels = [(true, "true (direct solve)", "RdBu_r", -lim)]
        panels += [(p, f"{b}: error {c[b]['error']:.2f}", "RdBu_r", -lim) for p, b in zip(preds, blends)]
        panels.append((diff, f"|{blends[0]} - true|", "magma", 0.0))
        for k, (img, name, cmap, vmin) in enumerate(panels):
            ax = fig.add_subplot(n, cols, r * cols + k + 1)
            im = ax.imshow(np.ma.masked_invalid(img).T, origin="lower", extent=ext, cmap=cmap, vmin=vmin,
                           vmax=lim)
            ax.set_xticks([])
            ax.set_yticks([])
            if k == 0:
                ax.set_ylabel(label_of(e) if label_of
                              else f"{site_of(e.key)} {e.pattern}\n{describe_load(e)}", fontsize=7)
            ax.set_title(name, fontsize=7)
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02).ax.tick_params(labelsize=6)


def stamp_figure(path, label, rows, blends, count, dpi, *, label_of=None) -> Path:
    """True against predicted stamps (b_z) of up to ``count`` examples (:func:`pick_examples`)."""
    picked = pick_examples(rows, count)
    fig = figure(2.3 * (2 + len(blends)), 2.2 * len(picked) + 0.5, dpi)
    _stamp_panels(fig, picked, blends, label_of=label_of)
    fig.suptitle(f"{label}: normal component b_z of the detail stamp (masked, [-R, R]^2), true vs predicted",
                 fontsize=9)
    return save(fig, path)
