"""Experiment ``transfer``: examples of one object used on another (paper 6.5, 6.6, Fig. 8, 9).

For every case (``[[experiment.cases]]``) a *source* scene is acquired and fitted
(:func:`ddenrich.acquisition.pipeline.acquire`, then the scene's ``[fit]``, with the
coarsened settings of ``overrides`` so that it runs in minutes), and the *target* object
is solved directly at a few contact points: the same pipeline (``acquire`` =
:func:`~ddenrich.acquisition.pipeline.run_task` per point and pattern: the fine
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
stand-in simulator (:class:`~ddenrich.acquisition.simulate.CoarseSimulator`: the tool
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

import math
import re
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._schema import ConfigError, in_range, non_empty, option, positive
from ._runner import EXPERIMENTS, Context, Result, Table

__all__ = [
    "TransferCase",
    "TransferParams",
    "SourceModel",
    "parse_override",
    "scene_variant",
    "scene_folder",
    "acquire_scene",
    "source_model",
    "relative_error",
    "compare_example",
    "RuntimeCheck",
    "evaluate",
    "width_scan",
    "run",
]

#: Scene sections that decide what an acquisition computes (the cache key of a scene).
SETTINGS = ("object", "mesh", "descriptors", "tool", "patterns", "stamp", "sites", "solver", "coarse", "fit")


# -- config -------------------------------------------------------------------------------


def parse_override(item: str) -> tuple[str, object]:
    """``"section.key=value"`` -> (``"section.key"``, value parsed as a TOML value).

    Raises ValueError naming the item when it has no ``=`` or the value is not TOML.
    """
    if not isinstance(item, str) or "=" not in item:
        raise ValueError(f"expected 'section.key=value', got {item!r}")
    key, text = item.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ValueError(f"expected a dotted key before '=', got {item!r}")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"the value of {item!r} is not a TOML value ({err})") from None
    return key, value


def _overrides_check(items) -> str | None:
    for item in items:
        try:
            parse_override(item)
        except ValueError as err:
            return f"'section.key=value' strings with a TOML value ({err})"
    return None


MODEL_BLENDS = ("rbf", "shepard")
MODEL_METRICS = ("ncc", "ncc+magnitude")


def parse_model(spec: str) -> tuple[str, str | None]:
    """``"rbf"`` -> ("rbf", None); ``"shepard/ncc+magnitude"`` -> ("shepard", "ncc+magnitude")."""
    blend, _, metric = spec.partition("/")
    if blend not in MODEL_BLENDS or (metric and metric not in MODEL_METRICS):
        raise ValueError(f"expected 'blend' or 'blend/metric' with blend in {MODEL_BLENDS} and metric in "
                         f"{MODEL_METRICS}, got {spec!r}")
    return blend, (metric or None)


def runtime_model_errors(models, runtime_model):
    """(key, message) when ``runtime_model`` is set and not one of ``models`` (config validation)."""
    if runtime_model is not None and runtime_model not in models:
        yield "runtime_model", f"expected one of models {list(models)}, got {runtime_model!r}"


def _models_check(v) -> str | None:
    try:
        for spec in v:
            parse_model(spec)
    except ValueError as err:
        return str(err).removeprefix("expected ")
    return None if len(set(v)) == len(v) else "distinct models"


def _name_check(v: str) -> str | None:
    return None if re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_-]*", v) else "a name of letters, digits, '_', '-'"


@dataclass(frozen=True, kw_only=True)
class TransferCase:
    name: str = option(doc="identifier of the case (metric prefix, figure name)", check=_name_check)
    label: str | None = option(None, doc="name in tables and figures (default: 'source -> target')")
    source: str = option(doc="scene config whose examples are acquired and fitted (relative to the working directory if it exists there, else to this file)")
    target: str = option(doc="scene config of the object the examples are used on")
    share: tuple[str, ...] = option(("descriptors", "tool", "stamp", "patterns"), doc="sections or dotted keys (e.g. 'object.material') copied from the source scene into the target before the overrides")
    overrides: tuple[str, ...] = option((), doc="'section.key=value' overrides (TOML values) applied to both scenes, e.g. coarsened mesh settings", check=_overrides_check)
    source_overrides: tuple[str, ...] = option((), doc="overrides of the source scene only (after overrides)", check=_overrides_check)
    target_overrides: tuple[str, ...] = option((), doc="overrides of the target scene only (after overrides), e.g. 'sites.regions=3' or 'sites.points=[[x, y, z], ...]' for the contact points", check=_overrides_check)


@dataclass(frozen=True, kw_only=True)
class TransferParams:
    cases: tuple[TransferCase, ...] = option(doc="the source -> target pairs ([[experiment.cases]] tables)", check=non_empty)
    models: tuple[str, ...] = option(("rbf", "shepard", "shepard/ncc+magnitude"), doc="blending models compared, 'blend' or 'blend/metric' (blend rbf | shepard, metric ncc | ncc+magnitude; default metric: the scene's fit.metric), each fitted by leave-one-out on the source examples with the scene's other [fit] settings; the first drives the runtime path, the width scan and the figures", check=lambda v: non_empty(v) or _models_check(v))
    width_factors: tuple[float, ...] = option((1.0, 2.0, 4.0, 8.0, 16.0, 64.0), doc="site-width scan: sigma_rho multiplied by these factors (sigma_u, lambda request and top_k as fitted; first blend): the transferred error and the source's leave-one-out error at each", check=lambda v: non_empty(v) or positive(v))
    runtime_path: bool = option(True, doc="also bind the source model to the target's coarse mesh and enrich the press contacts with the stand-in simulator's coarse state (world-space error)")
    runtime_model: str | None = option(None, doc="the model (one of models) the runtime path binds (default: the first)", check=lambda v: _models_check([v]))
    figure_examples: int = option(4, doc="true vs transferred stamps shown per case", check=in_range(1, 12))
    dpi: int = option(100, doc="resolution of the figures", check=in_range(30, 300))

    def _validate(self):
        yield from runtime_model_errors(self.models, self.runtime_model)
        names = [c.name for c in self.cases]
        if len(set(names)) != len(names):
            yield "cases", f"expected distinct case names, got {names}"


# -- scenes -------------------------------------------------------------------------------


def _get(d: dict, key: str):
    cur = d
    for part in key.split("."):
        if not isinstance(cur, dict) or part not in cur:
            raise KeyError(key)
        cur = cur[part]
    return cur


def _set(d: dict, key: str, value) -> None:
    parts = key.split(".")
    cur = d
    for part in parts[:-1]:
        nxt = cur.get(part)
        if not isinstance(nxt, dict):
            nxt = cur[part] = {}
        cur = nxt
    cur[parts[-1]] = value


def _delete(d: dict, key: str) -> None:
    parts = key.split(".")
    cur = d
    for part in parts[:-1]:
        cur = cur.get(part)
        if not isinstance(cur, dict):
            return
    cur.pop(parts[-1], None)


def scene_variant(base, *, overrides=(), share_from=None, share=(), where: str = "overrides"):
    """A scene config with shared keys copied from another scene and overrides applied.

    Parameters
    ----------
    base : SceneConfig
    overrides : sequence of str
        ``"section.key=value"`` items (:func:`parse_override`), applied in order.
    share_from : SceneConfig, optional
        Copy the sections / dotted keys ``share`` of this scene into ``base`` first (a key
        the other scene does not set is removed, so the default applies).
    where : str
        The experiment key path reported in a ConfigError.

    Returns
    -------
    SceneConfig
        Validated again like a file (same ``source``), with ``output.paraview`` and
        ``output.figures`` off (the experiment draws its own figures).

    Raises
    ------
    ConfigError
        At ``where`` when the combination is not a valid scene.
    """
    from ..config import parse_scene

    d = base.to_dict()
    if share_from is not None:
        other = share_from.to_dict()
        for key in share:
            try:
                _set(d, key, _get(other, key))
            except KeyError:
                _delete(d, key)
    for item in overrides:
        key, value = parse_override(item)
        _set(d, key, value)
    d["output"] = {"paraview": False, "figures": False}
    try:
        return parse_scene(d, base.source)
    except ConfigError as err:
        raise ConfigError(where, f"the scene {base.scene.name!r} with these settings is not valid: {err}") from None


def scene_folder(cfg, root: Path):
    """``root/_scenes/<name>-<hash of the settings>``, and the config written to output there."""
    import dataclasses

    from ..config import scene_hash

    folder = Path(root) / "_scenes" / f"{cfg.scene.name}-{scene_hash(cfg, *SETTINGS)}"
    return folder, dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, output=str(folder)))


def acquire_scene(cfg, root: Path, *, log=print):
    """Acquire a scene (resuming) in its settings folder; returns (config, database path, summary)."""
    from .._fenics import MPI
    from ..pipeline import acquire

    _, cfg = scene_folder(cfg, root)
    summary = acquire(cfg, comm=MPI.COMM_SELF, progress=False, log=lambda *a, **k: None)
    if summary.interrupted:
        raise KeyboardInterrupt
    log(f"  {cfg.scene.name}: {summary.examples_ok + summary.examples_failed} examples solved now, "
        f"{summary.skipped} tasks reused ({summary.seconds:.0f} s)")
    return cfg, summary.database, summary


# -- the source model -----------------------------------------------------------------------


@dataclass
class SourceModel:
    """A fitted source scene.

    Attributes
    ----------
    cfg : SceneConfig
    database : Path
    enrichers : dict of str to ddenrich.runtime.Enricher
        One model per blend: the scene's [fit] blend is the one stored in the database
        (``ddenrich fit``); another blend is fitted by KernelWidths with the same settings.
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


def masked_rms(stamps: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """RMS of the vector values over each mask: stamps (..., G, G, 3), masks (..., G, G)."""
    m = np.asarray(masks, dtype=bool)
    sq = np.where(m[..., None], np.asarray(stamps) ** 2, 0.0).sum(axis=(-3, -2, -1))
    count = m.sum(axis=(-2, -1))
    return np.sqrt(sq / np.maximum(count, 1))


def relative_error(pred: np.ndarray, true: np.ndarray, mask: np.ndarray) -> float:
    """``|pred - true|`` over ``true``'s RMS on ``mask`` (1 = no enrichment; 0 exact).

    A true stamp that is zero on its mask gives 0 when pred is zero there too, else inf
    (defined, never NaN).
    """
    mask = np.asarray(mask, dtype=bool)
    num = float(np.sqrt(np.where(mask[..., None], (pred - true) ** 2, 0.0).sum()))
    den = float(np.sqrt(np.where(mask[..., None], true**2, 0.0).sum()))
    if den == 0.0:
        return 0.0 if num == 0.0 else math.inf
    return num / den


def leave_site_out(examples, model) -> np.ndarray:
    """Relative error of every example predicted from the examples of the *other* sites.

    The widths, lambda, top_k and kernel of ``model`` (a BlendModel) are kept; sites are
    the ``siteNN`` part of the keys. Returns the errors of the examples whose site is not
    the only one (an empty array for a single-site set).
    """
    from ddenrich.runtime import BlendModel, Enricher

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

    ``blends`` are model specs ('blend' or 'blend/metric', :func:`parse_model`). The scene's
    own model (``fit.blend``, ``fit.metric``) is fitted and stored as ``ddenrich run`` does
    (:func:`~ddenrich.acquisition.job.fit_stage`) and loaded with ``Enricher.load``; the
    others are fitted in memory by ``KernelWidths`` with the scene's other ``[fit]`` settings.
    """
    from ddenrich.database import ExampleDatabase
    from ddenrich.runtime import Enricher, ExampleSet, KernelWidths, loo_residuals

    from ..job import fit_stage
    from ..sites import apply_transfer_floor

    t0 = time.perf_counter()
    cfg, db_path, _ = acquire_scene(cfg, root, log=log)
    fit_stage(cfg, db_path, log=lambda *a, **k: None)
    with ExampleDatabase.open(db_path, "r") as db:
        examples = ExampleSet.from_database(db)
        failed = len(db.failed())
        record = db.object(cfg.scene.name) if cfg.scene.name in db.object_names() else None
    f = cfg.fit
    # the other blends get the scene's sigma_rho range with the same transfer floor as fit_stage
    widths, _ = apply_transfer_floor({"sigma_rho": f.sigma_rho, "transfer_floor": f.transfer_floor}, record)
    enrichers, loo, site_out = {}, {}, {}
    stamp_rms = np.maximum(masked_rms(examples.stamps, examples.masks), 1e-300)
    for blend in blends:
        kind, metric = parse_model(blend)
        metric = metric or f.metric
        if (kind, metric) == (f.blend, f.metric):
            enr = Enricher.load(db_path)  # the model `ddenrich fit` stored
        else:
            kw = KernelWidths(metric=metric, blend=kind, regularization=f.regularization, sigma_rho=widths["sigma_rho"],
                              sigma_u=f.sigma_u, grid=f.grid, top_k=f.top_k).fit(examples)
            enr = Enricher(kw.model_)
        m = enr.model
        res = loo_residuals(examples, m.sigma_rho, m.sigma_u, blend=m.blend, metric=m.metric,
                            regularization=m.regularization, kernel=m.kernel)
        enrichers[blend] = enr
        loo[blend] = masked_rms(res, examples.masks) / stamp_rms
        site_out[blend] = leave_site_out(examples, m)
        log(f"  source {cfg.scene.name}, {blend}: {examples.n} examples ({failed} failed), sigma_rho "
            f"{m.sigma_rho:.3g}, sigma_u {m.sigma_u:.3g}, LOO relative error median {np.median(loo[blend]):.3f}, "
            f"leave-one-site-out {_median(site_out[blend]) if site_out[blend].size else float('nan'):.3f}")
    return SourceModel(cfg, db_path, enrichers, examples, failed, loo, site_out, time.perf_counter() - t0)


# -- comparisons ----------------------------------------------------------------------------


def compare_example(source: SourceModel, example, blend: str) -> dict:
    """A source model's prediction for a true example, and what it is measured against.

    Returns
    -------
    dict
        ``pred`` (G, G, 3) and ``coverage`` (G, G) (``Enricher.stamp``), ``error`` (relative
        RMS, :func:`relative_error`), ``best_single`` (smallest error of one source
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
    from ddenrich.runtime import BlendModel, Enricher, KernelWidths, loo_residuals

    m = source.enrichers[blend].model
    guard = KernelWidths().get_params()["max_amplification"] if m.blend == "rbf" else None
    lam = float(m.info.get("regularization_requested", m.regularization))
    ex = source.examples
    stamp_rms = np.maximum(masked_rms(ex.stamps, ex.masks), 1e-300)
    out = []
    for f in factors:
        sr = float(f) * m.sigma_rho
        model = BlendModel.fit(ex, sr, m.sigma_u, blend=m.blend, metric=m.metric, regularization=lam, top_k=m.top_k,
                               kernel=m.kernel, max_amplification=guard)
        enr = Enricher(model)
        errs = np.array([relative_error(enr.stamp(e.site, e.deformation)[0], e.stamp, e.mask) for e in examples])
        res = loo_residuals(ex, sr, m.sigma_u, blend=m.blend, metric=m.metric, regularization=model.regularization,
                            kernel=m.kernel)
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
        from .._fenics import MPI
        from ..meshing import build_coarse_mesh, mesh_arrays
        from ..simulate import CoarseSimulator

        t0 = time.perf_counter()
        self.enricher = enricher
        self.cfg = cfg
        self.record = record
        coarse = build_coarse_mesh(cfg, comm=MPI.COMM_SELF)
        self.sim = CoarseSimulator(coarse, cfg)
        _, self.tets = mesh_arrays(coarse.mesh)
        self.bound = self.enricher.bind(record.points, record.volumes, record.surface_points, record.surface_normals,
                                        record.surface_triangles, density=record.density)
        self.seconds = time.perf_counter() - t0

    def press(self, example) -> dict:
        """Enrich the example's press (its contact point, normal, depth) on the bound mesh.

        Returns
        -------
        dict
            ``offsets`` (S, 3) at the coarse surface vertices, ``true_offsets`` (S, 3) (the
            true stamp looked up in the true frame), ``error`` (relative RMS over the
            vertices where either is non-zero; 0/0 -> 0), ``max_offset``, ``max_true``,
            ``finite``, ``weights``, ``frame_angle`` (degrees between the runtime's b_x and
            the true example's), ``result`` (the EnrichResult).
        """
        from ddenrich.runtime import sample_stamp

        from ..pipeline import vertex_to_quadrature

        rec = self.record
        p = np.asarray(example.contact_point, dtype=np.float64)
        n = np.asarray(example.normal, dtype=np.float64)
        depth = float(example.params["depth"])
        u_nodes = self.sim.press(p, n, depth)
        u = vertex_to_quadrature(u_nodes, self.tets, self.cfg.descriptors.quadrature)
        res = self.bound.enrich(p, u)
        # the truth at the same vertices: B Psi_true(B^T (x - p)) with the example's own frame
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
        bx_rt, bx_true = np.asarray(res.frame)[:, 0], B[:, 0]
        angle = float(np.degrees(np.arccos(np.clip(bx_rt @ bx_true, -1.0, 1.0))))
        return {"offsets": res.offsets, "true_offsets": true, "error": err,
                "max_offset": float(np.linalg.norm(res.offsets, axis=1).max()),
                "max_true": float(np.linalg.norm(true, axis=1).max()),
                "finite": bool(np.isfinite(res.offsets).all()), "weights": np.asarray(res.weights),
                "frame_angle": angle, "result": res}


def load_examples(db_path: Path, object_name: str):
    """(ObjectRecord, every example of the object in key order) from a database."""
    from ddenrich.database import ExampleDatabase

    with ExampleDatabase.open(db_path, "r") as db:
        return db.object(object_name), db.examples(status=None, object=object_name)


def describe_load(example) -> str:
    p = example.params
    if example.pattern == "shear":
        return f"depth {p['depth']:.3g}, drag {p['drag']:.3g} (k{p['direction_index']})"
    return f"depth {p['depth']:.3g}"


def site_of(key: str) -> str:
    """The contact part of an example key (``<object>/v<vertex>/...``): one name per contact."""
    return key.split("/")[1] if "/" in key else key


def site_index(example) -> int:
    """The index of an example's acquisition point in its scene's list (``attrs["site"]``;
    for examples stored without it, the number in the key's contact part)."""
    attrs = getattr(example, "attrs", None) or {}
    if "site" in attrs:
        return int(attrs["site"])
    found = re.search(r"/(?:site|v)(\d+)/", example.key)
    if found is None:
        raise ValueError(f"example {example.key!r}: no site index in its attrs or key")
    return int(found.group(1))


# -- the experiment ---------------------------------------------------------------------------


@EXPERIMENTS.register("transfer", TransferParams,
                      doc="examples of one object used on another, against direct solves on the target")
def run(params: TransferParams, ctx: Context) -> Result:
    """Acquire + fit each source, solve each target directly, compare (module docstring)."""
    from ..config import load_scene

    root = ctx.out_dir.parent
    blends = params.models
    cases_rows, example_rows, metrics, figures, errors = [], [], {}, {}, []
    per_case: dict[str, dict] = {}
    for i, case in enumerate(params.cases):
        where = f"experiment.cases[{i}]"
        label = case.label or f"{Path(case.source).stem} -> {Path(case.target).stem}"
        ctx.log(f"case {case.name}: {label}")
        src_cfg = scene_variant(load_scene(ctx.resolve(case.source)), overrides=case.overrides + case.source_overrides,
                                where=f"{where}.source_overrides")
        tgt_cfg = scene_variant(load_scene(ctx.resolve(case.target)), overrides=case.overrides + case.target_overrides,
                                share_from=src_cfg, share=case.share, where=f"{where}.target_overrides")
        try:
            source = source_model(src_cfg, root, blends=blends, log=ctx.log)
            tgt_cfg, tgt_db, _ = acquire_scene(tgt_cfg, root, log=ctx.log)
            record, examples = load_examples(tgt_db, tgt_cfg.scene.name)
            summary = evaluate(source, tgt_cfg, record, examples, blends=blends, runtime_path=params.runtime_path,
                               width_factors=params.width_factors, runtime_model=params.runtime_model)
        except (ConfigError, KeyboardInterrupt):
            raise
        except Exception as err:  # a case that cannot run (e.g. a mesh gmsh cannot make) is reported, not fatal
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
            figures[f"stamps_{case.name}"] = stamp_figure(ctx.path(f"stamps_{case.name}.png"), label, summary["rows"],
                                                          blends, params.figure_examples, params.dpi)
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
        tables["failed_cases"] = Table(["case", "label", "error"], errors, caption="Cases that could not run.")
        text += "\n" + "\n".join(f"- **{label}**: could not run: {err}" for _, label, err in errors)
    metrics["failed_cases"] = len(errors)
    return Result(metrics=metrics, tables=tables, figures=figures, summary=text + "\n\n" + INTERPRETATION)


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
        ``scan`` (:func:`width_scan` of the first blend, empty without factors).
    """
    ok = [e for e in examples if e.status == "ok"]
    failed = [e for e in examples if e.status != "ok"]
    check = None
    if runtime_path and any(e.pattern == "press" for e in ok):
        check = RuntimeCheck(source.enrichers[runtime_model or blends[0]], cfg, record)
    rows = []
    nonfinite = 0
    for e in ok:
        c = {b: compare_example(source, e, b) for b in blends}
        rt = check.press(e) if (check is not None and e.pattern == "press") else None
        nonfinite += sum(not np.isfinite(v["pred"]).all() for v in c.values()) + (rt is not None and not rt["finite"])
        rows.append((e, c, rt))
    return {
        "source": source, "rows": rows, "failed": failed, "nonfinite": int(nonfinite),
        "source_max": float(np.linalg.norm(source.examples.stamps, axis=-1).max()),
        "errors": {b: np.array([c[b]["error"] for _, c, _ in rows]) for b in blends},
        "best": np.array([c[blends[0]]["best_single"] for _, c, _ in rows]),
        "runtime": np.array([rt["error"] for _, _, rt in rows if rt is not None]),
        "loo": source.loo_relative, "site_out": source.site_out, "contacts": len({site_of(e.key) for e in examples}),
        "runtime_model": runtime_model or blends[0],
        "scan": width_scan(source, [e for e, _, _ in rows], blends[0], width_factors) if (rows and width_factors) else [],
    }


def _median(v) -> float | None:
    v = np.asarray(v, dtype=float)
    return float(np.median(v)) if v.size else None


def mkey(spec: str) -> str:
    """A model spec as a metric-name part: 'shepard/ncc+magnitude' -> 'shepard_magnitude'."""
    return spec.replace("/ncc+magnitude", "_magnitude").replace("/ncc", "_ncc")


def case_metrics(name: str, s: dict, blends) -> dict:
    out = {f"{name}_examples": int(len(s["rows"])), f"{name}_failed": len(s["failed"]),
           f"{name}_source_examples": int(s["source"].examples.n)}
    for b in blends:
        e = s["errors"][b]
        k = mkey(b)
        out.update({f"{name}_{k}_transfer_median": _median(e),
                    f"{name}_{k}_transfer_max": float(e.max()) if e.size else None,
                    f"{name}_{k}_below_baseline": int((e < 1.0).sum()),
                    f"{name}_{k}_loo_median": _median(s["loo"][b]),
                    f"{name}_{k}_site_out_median": _median(s["source"].site_out[b])})
    out[f"{name}_best_single_median"] = _median(s["best"])
    out[f"{name}_runtime_median"] = _median(s["runtime"])
    return out


def case_rows(label: str, s: dict, blends) -> list:
    src = s["source"]
    rows = []
    for b in blends:
        e = s["errors"][b]
        enr = src.enrichers[b]
        pat = {k: np.array([c[b]["error"] for ex, c, _ in s["rows"] if (ex.pattern == "press") == (k == "press")])
               for k in ("press", "shear")}
        rows.append([
            label, b, f"{src.examples.n} ({src.failed} failed)", f"{enr.sigma_rho:.3g} / {enr.sigma_u:.3g}",
            _median(s["loo"][b]), _median(src.site_out[b]) if src.site_out[b].size else "-", s["contacts"],
            f"{len(s['rows'])} ({len(s['failed'])} failed)",
            _median(pat["press"]) if pat["press"].size else "-", _median(pat["shear"]) if pat["shear"].size else "-",
            _median(e) if e.size else "-", f"{float(e.min()):.3g} .. {float(e.max()):.3g}" if e.size else "-",
            f"{int((e < 1).sum())}/{e.size}", _median(s["best"]) if s["best"].size else "-",
            (_median(s["runtime"]) if s["runtime"].size else "-") if b == s["runtime_model"] else "-",
        ])
    return rows


def cases_table(rows, blends) -> Table:
    return Table(
        ["case", "model", "source examples", "sigma_rho / sigma_u", "same-object LOO (median)",
         "same-object leave-one-site-out (median)", "target contacts",
         "target examples", "transferred: press (median)", "transferred: shear (median)", "transferred (median)",
         "transferred (range)", "below no-enrichment", "best single source example (median)",
         "runtime path, press (median)"],
        rows,
        caption=("Relative RMS stamp error over the true stamp's mask (no enrichment = 1). Same-object LOO: each "
                 "source example predicted from the other source examples (each model at its own LOO-fitted widths); "
                 "leave-one-site-out: from the examples of the other acquisition points only (a new contact). "
                 "Best single: the one source stamp closest to the truth. Runtime path: the source model bound to "
                 "the target's coarse mesh, coarse state from the stand-in simulator, world-space offsets (on the "
                 "row of the model it binds)."))


def example_table_rows(s: dict, blends) -> list:
    rows = []
    b0 = blends[0]
    for e, c, rt in s["rows"]:
        rows.append([e.key, e.pattern, describe_load(e), e.frame_rule, float(np.abs(e.stamp).max()),
                     *[c[b]["error"] for b in blends], c[b0]["best_single"], c[b0]["largest_weight"], c[b0]["d_rho"],
                     rt["error"] if rt else "-",
                     rt["max_offset"] / max(rt["max_true"], 1e-300) if rt else "-"])
    for e in s["failed"]:
        d = e.diagnostics
        rows.append([e.key, e.pattern, describe_load(e), "failed",
                     f"{d.get('reason')} at {d.get('quantity')} {d.get('attempted_load')}",
                     *["-"] * len(blends), "-", "-", "-", "-", "-"])
    return rows


def examples_table(rows, blends, *, first: str) -> Table:
    return Table(
        [first, "true example", "pattern", "load", "frame rule", "max |true stamp|",
         *[f"transferred error ({b})" for b in blends], "best single source", f"largest weight ({blends[0]})",
         "nearest d_rho / sigma_rho", "runtime path error", "runtime max offset / true max"],
        rows, caption="Every true example (direct solve): its stamp against the predictions.")


def scan_table(per_case: dict, blend: str) -> Table:
    rows = []
    for s in per_case.values():
        for r in s["scan"]:
            e = r["errors"]
            rows.append([s["label"], r["factor"], r["sigma_rho"], float(np.median(e)), float(e.min()), float(e.max()),
                         f"{int((e < 1).sum())}/{e.size}", float(np.median(r["loo"]))])
    return Table(["case", "sigma_rho factor", "sigma_rho", "transferred (median)", "transferred (min)",
                  "transferred (max)", "below no-enrichment", "same-object LOO (median)"], rows,
                 caption=(f"The {blend} model refolded with sigma_rho times a factor (sigma_u, lambda request, top_k as "
                          f"fitted): factor 1 is what leave-one-out on the source chose."))


def scan_figure(path, per_case: dict, blend: str, dpi) -> Path:
    fig = _figure(6.5, 3.8, dpi)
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
    fig.tight_layout()
    fig.savefig(path)
    from .segmentation import shrink_png

    return shrink_png(path)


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
                         f"{_median(s['site_out'][b]) if s['site_out'][b].size else float('nan'):.3f}")
        rt = s["runtime"]
        lines.append(
            f"- **{s['label']}** ({s['source'].examples.n} source examples, {len(s['rows'])} target examples at "
            f"{s['contacts']} contacts, {len(s['failed'])} failed): " + "; ".join(parts)
            + f"; best single source example median {np.median(s['best']):.3f}"
            + (f"; runtime path ({s['runtime_model']}, bound to the target, the simulator's coarse state) median "
               f"{np.median(rt):.3f}" if rt.size else "") + ".")
    return "\n".join(lines)


#: The hand-written reading of the results (of the committed run, docs/results/transfer/).
INTERPRETATION = """\
**Reading.** *Examples transfer to another object about as well as they transfer to a new
contact on their own object. With 4 acquisition points per source that is only a little
better than no enrichment, and the oracle shows the example sets allow more.* This run uses
the tool constraint for the coarse counterparts (the default since this run).

Medial -> lateral meniscus (mirrored C-wedges): rbf/ncc+magnitude brings the error to 0.84
of the true detail (median; 15 of 19 steps improved, worst 1.12), shepard/ncc+magnitude to
0.88 (worst 1.73). Pillow -> smaller pillow: 0.96 (rbf, 22/26) and 0.79 (shepard/magnitude,
17/26, but worst 3.98). Pillow -> cube, the limit case with edges and corners the pillow
never showed: 1.00 (rbf) and 0.95 (shepard). The oracle, the one source stamp closest to
the truth, reaches 0.62-0.69 everywhere. The source's own leave-one-*site*-out error
(0.85-0.98) is about the transferred one: what limits the error is the 4 sites, not the
change of object (docs/results/sampling_density: 44 % with 20 contacts x 3 depths).

The amplitude-aware metric is what makes RBF usable: with ncc, the RBF fits of the pillow
and the meniscus pick widths that predict nothing (1.000: the depth series have the same
ncc key and different stamps, and the amplification guard leaves "no detail" as the best
leave-one-out choice). RBF's worst cases stay at 1.1-1.65; Shepard's reach 1.7-4.3,
because it always returns a convex blend of whole stamps. The width scan confirms the
transfer floor's sigma_rho (factor 1) as the best or near it: widening it loses on the
meniscus (0.84 at the fitted width, 1.55 at 64x) and changes little elsewhere (0.96-1.00).

The runtime path (the source model bound to the target, the coarse state from the stand-in
simulator, world-space offsets) scores 0.93-1.12 (with the patch rule it was 1.0-1.14). Its
coarse state is now built the way the examples' is, so what limits it is the example
coverage above, not the coarse model. Meniscus solves fail on deep presses at the thin rim
(11 of 42 source steps, 2 of 21 target steps); they are stored as failed with diagnostics
and left out.
"""


# -- figures ----------------------------------------------------------------------------------


def _figure(width, height, dpi):
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def pick_examples(rows: list, count: int) -> list:
    """Up to ``count`` rows spread over the contacts: the deepest press, then a shear, per site."""
    by_site: dict[str, list] = {}
    for r in rows:
        by_site.setdefault(site_of(r[0].key), []).append(r)
    ordered = []
    for group in by_site.values():
        press = sorted((r for r in group if r[0].pattern == "press"), key=lambda r: -r[0].params["depth"])
        shear = sorted((r for r in group if r[0].pattern != "press"), key=lambda r: -r[0].params.get("drag", 0.0))
        ordered.append(press + shear)
    picked = []
    k = 0
    while len(picked) < count and any(k < len(g) for g in ordered):
        for g in ordered:
            if k < len(g) and len(picked) < count:
                picked.append(g[k])
        k += 1
    return picked


def stamp_panels(fig, rows, blends, *, label_of=None):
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
            im = ax.imshow(np.ma.masked_invalid(img).T, origin="lower", extent=ext, cmap=cmap, vmin=vmin, vmax=lim)
            ax.set_xticks([])
            ax.set_yticks([])
            if k == 0:
                ax.set_ylabel(label_of(e) if label_of else f"{site_of(e.key)} {e.pattern}\n{describe_load(e)}",
                              fontsize=7)
            ax.set_title(name, fontsize=7)
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02).ax.tick_params(labelsize=6)


def stamp_figure(path, label, rows, blends, count, dpi, *, label_of=None) -> Path:
    picked = pick_examples(rows, count)
    fig = _figure(2.3 * (2 + len(blends)), 2.2 * len(picked) + 0.5, dpi)
    stamp_panels(fig, picked, blends, label_of=label_of)
    fig.suptitle(f"{label}: normal component b_z of the detail stamp (masked, [-R, R]^2), true vs predicted",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    from .segmentation import shrink_png

    return shrink_png(path)


def summary_figure(path, per_case: dict, blends, dpi) -> Path:
    fig = _figure(max(5.0, 2.6 * len(per_case) + 1.5) + 2.5, 3.8, dpi)
    ax = fig.add_subplot(1, 1, 1)
    palette = ("tab:blue", "tab:purple", "tab:red", "tab:cyan")
    colors = {b: palette[i % len(palette)] for i, b in enumerate(blends)}
    series = [(f"same-object LOO ({b})", ("loo", b), "tab:green" if b == blends[0] else "tab:olive") for b in blends[:2]]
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
    fig.tight_layout()
    fig.savefig(path)
    from .segmentation import shrink_png

    return shrink_png(path)
