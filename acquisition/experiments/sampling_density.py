"""Experiment ``sampling_density``: leave-one-out error against the number of examples
(paper 6.4, Fig. 7).

The paper takes "an increasing amount of examples at uniformly sampled contact points" on
the pillow and plots the leave-one-out RMS error: an elbow curve of diminishing returns.

**Examples.** Contact points on a jittered grid over the top face (``grid`` cells in x and
y over ``area``, default the flat part of the top face inside the fillet; each point is its
cell's centre shifted by a uniform random fraction of at most ``jitter / 2`` of the cell in
x and y, seeded), each pressed to several ``depths`` so that examples at one point differ
only in depth. The experiment writes the scene, ``configs/pillow.toml`` with the overrides
below, as ``<output>/scene.toml`` and acquires it once with the pipeline
(:func:`ddenrich.acquisition.pipeline.acquire`, resumable: a rerun with the same settings
solves nothing; changed settings restart the database) into ``<output>/scene/``.
Overrides: ``mesh.coarse_size``, ``mesh.fine_size``, ``mesh.degree``, ``stamp.resolution``,
the descriptor orders, ``sites.points`` (the grid; snapped to the nearest coarse surface
vertex by the pipeline), one ``press`` pattern with ``depths``, no ParaView output.

**Curve.** For each N in ``sizes`` (default: about 16 values from 2 to all, log-spaced)
``draws`` random subsets of N examples (``subsets = "examples"``) or of all examples at
randomly chosen contact points (``"sites"``; N is then the number of examples in them) are
drawn, the same subsets for every variant (a paired comparison). For each subset and each
deformation metric in ``metrics`` ("ncc", eq. 14, amplitude blind; "ncc+magnitude",
amplitude aware, docs/METHOD.md §6.1) and each blend in ``blends``,
:class:`ddenrich.runtime.KernelWidths` (``score = "loo"``, ``top_k`` None: the full blend)
finds the widths with the smallest leave-one-out RMS stamp error on a ``fit_grid`` x
``fit_grid`` log grid; that minimum is the point of the curve (docs/METHOD.md §10.1: masked RMS
length of the error vector over every covered node of every held-out stamp, in the
scene's length unit). Reported per N: mean, standard deviation, min and max over the draws;
the chosen widths; the fit's wall time. The **elbow** of each mean curve is the N farthest
below the chord from its first to its last point in normalised coordinates (kneedle).

**Which metric wins.** With several depths at each point, the "ncc" keys of a depth series
nearly coincide (same site, same deformation shape): the blend can only average the series,
whereas "ncc+magnitude" tells the depths apart. Reported: the ratio of the mean errors
(amplitude-aware / ncc) per N and blend, the share of the paired draws the amplitude-aware
metric wins, and, for all examples, the leave-one-out error by press depth
(:func:`ddenrich.runtime.loo_residuals` at the chosen widths).
"""

from __future__ import annotations

import json
import os
import re
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from .._schema import ConfigError, in_range, non_empty, option, positive
from ._runner import EXPERIMENTS, Context, Result, Table

__all__ = [
    "SamplingDensityParams",
    "AcquiredSet",
    "scene_toml",
    "grid_points",
    "top_face",
    "write_scene",
    "acquire_examples",
    "draw_subsets",
    "loo_curve",
    "elbow",
    "detail_rms",
    "run",
]

METRIC_NAMES = ("ncc", "ncc+magnitude")
BLEND_NAMES = ("rbf", "shepard")


def _choices(allowed):
    def check(v):
        bad = [x for x in v if x not in allowed]
        if bad:
            return f"values among {', '.join(map(repr, allowed))} (got {bad[0]!r})"
        if len(set(v)) != len(v):
            return "distinct values"
        return None if v else "at least one entry"

    return check


@dataclass(frozen=True, kw_only=True)
class SamplingDensityParams:
    scene: str = option("configs/pillow.toml", doc="the scene whose object, materials, tool, descriptors and stamp are used (a box-shaped object: pillow or cube)")
    coarse_size: float | None = option(0.02, doc="override mesh.coarse_size (None: the scene's)", unit="length", check=positive)
    fine_size: float = option(0.012, doc="mesh.fine_size of the acquisition solves", unit="length", check=positive)
    degree: Literal[1, 2] = option(1, doc="mesh.degree of the acquisition solves")
    resolution: int | None = option(None, doc="override stamp.resolution G (None: the scene's)", check=in_range(4, 1024))
    site_order: int | None = option(None, doc="override descriptors.site_order (None: the scene's)", check=in_range(0, 6))
    deformation_order: int | None = option(None, doc="override descriptors.deformation_order (None: the scene's)", check=in_range(1, 6))
    depths: tuple[float, ...] = option((0.01, 0.02, 0.03), doc="press depths at every contact point (each converged depth is an example)", unit="length", check=lambda v: non_empty(v) or positive(v))
    grid: tuple[int, int] = option((5, 4), doc="contact points in x and y (one per grid cell)", check=in_range(1, 100))
    area: tuple[tuple[float, float], tuple[float, float]] | None = option(None, doc="[[x0, y0], [x1, y1]] of the top face covered by the grid (default: the top face inside the fillet)", unit="length")
    jitter: float = option(0.5, doc="each point is its cell's centre moved by up to jitter/2 of the cell in x and y (uniform, seeded; 0: a regular grid)", check=in_range(0.0, 1.0))
    seed: int = option(0, doc="seed of the jitter and of the random subsets", check=in_range(0, 2**31 - 1))
    sizes: tuple[int, ...] = option((), doc="the numbers of examples N of the curve (default: about 16 log-spaced values from 2 to all)")
    draws: int = option(6, doc="random subsets per N (all examples: one)", check=in_range(1, 1000))
    subsets: Literal["examples", "sites"] = option("examples", doc="draw N examples, or all the examples of randomly chosen contact points")
    metrics: tuple[str, ...] = option(METRIC_NAMES, doc="deformation metrics compared: ncc | ncc+magnitude", check=_choices(METRIC_NAMES))
    blends: tuple[str, ...] = option(BLEND_NAMES, doc="blends compared: rbf | shepard", check=_choices(BLEND_NAMES))
    fit_grid: int = option(13, doc="grid points per kernel width of the leave-one-out search", check=in_range(2, 100))
    sigma_rho: tuple[float, float] | None = option(None, doc="log-grid range of sigma_rho (default: the scene's [fit])", check=positive)
    sigma_u: tuple[float, float] | None = option(None, doc="log-grid range of sigma_u (default: the scene's [fit])", check=positive)
    dpi: int = option(100, doc="resolution of the figures", check=in_range(30, 300))

    def _validate(self):
        if any(n < 2 for n in self.sizes):
            yield "sizes", f"expected numbers of examples >= 2, got {list(self.sizes)}"
        if self.area is not None and not all(a < b for a, b in zip(*self.area)):
            yield "area", f"expected [[x0, y0], [x1, y1]] with x0 < x1 and y0 < y1, got {self.area}"
        for key in ("sigma_rho", "sigma_u"):
            r = getattr(self, key)
            if r is not None and not r[0] < r[1]:
                yield key, f"expected [min, max] with min < max, got {list(r)}"


# -- the scene ----------------------------------------------------------------------------


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items() if x is not None) + " }"
    raise TypeError(f"scene_toml: cannot write {type(v).__name__} {v!r}")


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def _is_table_array(v) -> bool:
    return isinstance(v, (list, tuple)) and len(v) > 0 and all(isinstance(x, dict) for x in v)


def _toml_table(name: str, table: dict, lines: list) -> None:
    lines.append(f"[{name}]")
    arrays = []
    for k, v in table.items():
        if v is None:
            continue
        if _is_table_array(v):
            arrays.append((k, v))
        else:
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
    lines.append("")
    for k, items in arrays:
        for item in items:
            lines.append(f"[[{name}.{_toml_key(k)}]]")
            lines += [f"{_toml_key(a)} = {_toml_value(b)}" for a, b in item.items() if b is not None]
            lines.append("")


def scene_toml(scene: dict, header: str = "") -> str:
    """A scene dict (``SceneConfig.to_dict()``) as TOML text that ``load_scene`` reads back.

    Top-level keys are tables; lists of tables (``patterns``, ``object.layers``) become
    ``[[...]]`` arrays; other dicts are inline tables; None values are left out.
    """
    lines = [f"# {line}" for line in header.splitlines()] + ([""] if header else [])
    for section, table in scene.items():
        if _is_table_array(table):
            for item in table:
                lines.append(f"[[{section}]]")
                lines += [f"{_toml_key(a)} = {_toml_value(b)}" for a, b in item.items() if b is not None]
                lines.append("")
        elif isinstance(table, dict):
            _toml_table(section, table, lines)
        else:
            raise TypeError(f"scene_toml: top-level key {section!r} is not a table")
    return "\n".join(lines)


def set_keys(scene: dict, changes: dict) -> dict:
    """A copy of a scene dict with ``"section.key"`` values replaced (None: left as it is)."""
    out = json.loads(json.dumps(scene))
    for dotted, value in changes.items():
        if value is None:
            continue
        section, key = dotted.split(".", 1)
        out.setdefault(section, {})[key] = value
    return out


def top_face(cfg) -> tuple[np.ndarray, np.ndarray, float]:
    """(lower (2,), upper (2,), z) of the flat part of a box-shaped object's top face.

    The pillow and the cube span ``[-a/2, a/2] x [-b/2, b/2] x [0, c]``; the flat part of
    the top lies inside the fillet.
    """
    extent = cfg.object.params.extent()
    if extent is None or cfg.object.shape not in ("pillow", "cube"):
        raise ConfigError("experiment.scene", f"expected a pillow or cube scene (a box with a flat top), "
                                              f"got object.shape = {cfg.object.shape!r}")
    a, b, c = (float(v) for v in extent)
    f = float(getattr(cfg.object.params, "fillet", 0.0))
    return np.array([-a / 2 + f, -b / 2 + f]), np.array([a / 2 - f, b / 2 - f]), c


def grid_points(lower, upper, grid, jitter: float, rng) -> np.ndarray:
    """Jittered grid: one point per cell of a ``grid[0] x grid[1]`` grid over the rectangle.

    Each point is its cell's centre moved by ``U(-jitter/2, jitter/2)`` cell widths in x
    and in y.

    Returns
    -------
    ndarray of shape (grid[0] * grid[1], 2)
        Row-major in (x, y): x varies fastest.
    """
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    nx, ny = int(grid[0]), int(grid[1])
    cell = (upper - lower) / np.array([nx, ny])
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    centres = lower + (np.stack([ix.ravel(), iy.ravel()], axis=1) + 0.5) * cell
    shift = rng.uniform(-0.5 * jitter, 0.5 * jitter, size=centres.shape) * cell
    return centres + shift


@dataclass
class AcquiredSet:
    """Examples acquired by :func:`acquire_examples`.

    Attributes
    ----------
    cfg : SceneConfig
        The scene written to ``scene_path``.
    scene_path, database : Path
    examples : ExampleSet
        The usable examples (status ok with a stamp), sorted by key.
    sites : ndarray of int, shape (N,)
        Contact-point index of each example (from its key).
    depths : ndarray of shape (N,)
        Press depth of each example.
    points : ndarray of shape (P, 3)
        The requested contact points; ``snapped`` the surface vertices they were snapped to.
    failed : list of str
        Keys of the examples stored as failed.
    solved : int
        Tasks solved by this call (0 when everything was in the database).
    seconds : float
        Wall time of this call's acquisition; ``solve_seconds`` the fine solves' stored wall
        times (summed over tasks, whenever they were solved).
    frame_rules : dict of str to int
    warnings : dict of str to int
        Descriptor warnings during the acquisition (category -> count).
    """

    cfg: object
    scene_path: Path
    database: Path
    examples: object
    sites: np.ndarray
    depths: np.ndarray
    points: np.ndarray
    snapped: np.ndarray
    failed: list
    solved: int
    seconds: float
    solve_seconds: float
    frame_rules: dict
    warnings: dict = field(default_factory=dict)


def write_scene(scene, out_dir: Path, points_xy, depths, *, changes=None, header: str = ""):
    """Write ``<out_dir>/scene.toml``: a scene with contact points and one press pattern.

    Parameters
    ----------
    scene : SceneConfig
        The base scene (its object, materials, tool, descriptors, stamp, solver).
    out_dir : Path
        Receives ``scene.toml``; the scene's output folder is ``<out_dir>/scene``.
    points_xy : array_like of shape (P, 2)
        Contact points on the top face (z from :func:`top_face`), ``sites.points``.
    depths : sequence of float
        Press depths of the single ``press`` pattern.
    changes : dict, optional
        ``{"section.key": value}`` overrides (None values ignored).
    header : str
        Comment lines at the top of the file.

    Returns
    -------
    cfg : SceneConfig
        The scene as read back by ``load_scene`` (validated).
    points : ndarray of shape (P, 3)
    digest : str
        The scene's settings (all but the description), to detect a changed scene.
    """
    from ..config import load_scene

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    _, _, z = top_face(scene)
    xy = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    pts = np.column_stack([xy, np.full(len(xy), z)])
    d = scene.to_dict()
    d = set_keys(d, dict(changes or {}))
    d["scene"]["output"] = str(out_dir / "scene")
    d.setdefault("sites", {})["points"] = [[float(v) for v in p] for p in pts]
    d["patterns"] = [{"kind": "press", "depths": [float(v) for v in depths]}]
    d["output"] = {"paraview": False, "figures": False}
    d.pop("demo", None)
    path = out_dir / "scene.toml"
    path.write_text(scene_toml(d, header))
    cfg = load_scene(path)
    inputs = cfg.to_dict()
    inputs["scene"].pop("description", None)
    return cfg, pts, json.dumps(inputs, sort_keys=True)


def acquire_examples(scene, out_dir: Path, points_xy, depths, *, changes=None, header: str = "", log=None,
                     progress: bool = False) -> AcquiredSet:
    """Write a scene with contact points and press depths (:func:`write_scene`) and acquire
    it with the pipeline (resumable).

    A database made with different settings (the scene differs from the one recorded in
    ``<out_dir>/scene/inputs.json``) is started again. Parameters as :func:`write_scene`;
    ``log`` and ``progress`` are passed to :func:`ddenrich.acquisition.pipeline.acquire`.

    Returns
    -------
    AcquiredSet
    """
    from ddenrich.database import ExampleDatabase
    from ddenrich.descriptors import DescriptorWarning
    from ddenrich.runtime import ExampleSet

    from .._fenics import MPI
    from ..pipeline import acquire
    from .transfer import site_index

    log = log or (lambda *a, **k: None)
    cfg, pts, digest = write_scene(scene, out_dir, points_xy, depths, changes=changes, header=header)
    path = Path(out_dir) / "scene.toml"
    sidecar = cfg.output_dir / "inputs.json"
    restart = not sidecar.is_file() or sidecar.read_text() != digest
    if restart and cfg.database_path.exists():
        log(f"  {cfg.database_path}: made with other settings; starting it again")
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DescriptorWarning)
        summary = acquire(cfg, comm=MPI.COMM_SELF, progress=progress, log=log, restart=restart)
    seconds = time.perf_counter() - t0
    sidecar.write_text(digest)
    counts: dict = {}
    for w in caught:
        if issubclass(w.category, DescriptorWarning):
            counts[w.category.__name__] = counts.get(w.category.__name__, 0) + 1
    with ExampleDatabase.open(cfg.database_path, "r") as db:
        examples = ExampleSet.from_database(db)
        rec = db.object(cfg.scene.name)
        snapped = rec.surface_points[rec.acquisition_vertices]
        failed = db.failed()
        stored = {e.key: e for e in db.examples()}
    sites = np.array([site_index(stored[k]) for k in examples.keys])
    depth = np.array([float(stored[k].params["depth"]) for k in examples.keys])
    rules: dict = {}
    tasks = {}
    for k in examples.keys:
        e = stored[k]
        rules[e.frame_rule] = rules.get(e.frame_rule, 0) + 1
        tasks[k.rsplit("/", 1)[0]] = float(e.solver.get("wall_time", 0.0))
    return AcquiredSet(cfg=cfg, scene_path=path, database=cfg.database_path, examples=examples, sites=sites,
                       depths=depth, points=pts, snapped=np.asarray(snapped), failed=list(failed),
                       solved=int(summary.done + summary.failed), seconds=seconds,
                       solve_seconds=float(sum(tasks.values())), frame_rules=rules, warnings=counts)


# -- the curve ----------------------------------------------------------------------------


def default_sizes(n: int, count: int = 16) -> list[int]:
    """About ``count`` log-spaced integers from 2 to n (both included)."""
    if n < 2:
        return []
    return sorted({int(v) for v in np.round(np.geomspace(2, n, count))} | {2, n})


def draw_subsets(n: int, sizes, draws: int, rng, *, groups=None) -> dict:
    """Random subsets of ``range(n)`` per size, the same for every variant.

    Parameters
    ----------
    n : int
    sizes : sequence of int
        Sizes N (with ``groups``: numbers of groups).
    draws : int
        Subsets per size; a size equal to n (or all groups) gets one.
    groups : ndarray of int, shape (n,), optional
        Draw whole groups (e.g. all examples of a contact point) instead of single examples.

    Returns
    -------
    dict of int to list of ndarray
        Subset size (number of examples) -> index arrays (sorted). With groups several
        group counts may give the same size; their draws are pooled.
    """
    out: dict = {}
    if groups is None:
        for N in sizes:
            N = int(min(N, n))
            k = 1 if N == n else draws
            out.setdefault(N, []).extend(np.sort(rng.choice(n, N, replace=False)) for _ in range(k))
        return out
    labels = np.unique(groups)
    for g in sizes:
        g = int(min(g, len(labels)))
        k = 1 if g == len(labels) else draws
        for _ in range(k):
            chosen = rng.choice(labels, g, replace=False)
            idx = np.flatnonzero(np.isin(groups, chosen))
            if len(idx) >= 2:
                out.setdefault(len(idx), []).append(idx)
    return dict(sorted(out.items()))


def detail_rms(examples) -> float:
    """Masked RMS length of the example stamps (the error of predicting no detail)."""
    m = examples.masks
    total = float((examples.stamps ** 2).sum())
    return float(np.sqrt(total / max(int(m.sum()), 1)))


def loo_curve(examples, subsets: dict, *, metric: str, blend: str, fit: dict) -> dict:
    """Leave-one-out error at the LOO-optimal widths for every subset.

    Parameters
    ----------
    examples : ExampleSet
    subsets : dict of int to list of ndarray
        From :func:`draw_subsets`.
    metric, blend : str
    fit : dict
        ``KernelWidths`` keywords (regularization, sigma_rho, sigma_u, grid, kernel, ...).

    Returns
    -------
    dict
        ``sizes`` (S,); ``errors``, ``sigma_rho``, ``sigma_u``, ``seconds``, ``edge``: lists
        (per size) of per-draw values; inf where every grid point was singular.
    """
    from ddenrich.runtime import KernelWidths, SingularKernelError

    out = {"sizes": [], "errors": [], "sigma_rho": [], "sigma_u": [], "seconds": [], "edge": []}
    for N, draws in subsets.items():
        errs, sr, su, secs, edge = [], [], [], [], []
        for idx in draws:
            kw = KernelWidths(metric=metric, blend=blend, top_k=None, score="loo", **fit)
            t0 = time.perf_counter()
            try:
                kw.fit(examples.subset(idx))
            except SingularKernelError:
                errs.append(float("inf"))
                sr.append(float("nan"))
                su.append(float("nan"))
                edge.append(False)
            else:
                errs.append(float(kw.loo_error_))
                sr.append(float(kw.sigma_rho_))
                su.append(float(kw.sigma_u_))
                edge.append(bool(kw.at_grid_edge_))
            secs.append(time.perf_counter() - t0)
        out["sizes"].append(int(N))
        out["errors"].append(errs)
        out["sigma_rho"].append(sr)
        out["sigma_u"].append(su)
        out["seconds"].append(secs)
        out["edge"].append(edge)
    return out


def elbow(sizes, errors) -> int | None:
    """The elbow (kneedle) of a decreasing curve: the N farthest below the chord.

    Both axes are normalised to [0, 1] (N from first to last, the error from its minimum to
    the first value); the elbow maximises ``(1 - x) - y``. None when the curve does not
    decrease (last value >= first), has fewer than 3 points, or no point lies below the
    chord.
    """
    x = np.asarray(sizes, dtype=float)
    y = np.asarray(errors, dtype=float)
    ok = np.isfinite(y)
    x, y = x[ok], y[ok]
    if len(x) < 3 or not y[-1] < y[0]:
        return None
    xn = (x - x[0]) / (x[-1] - x[0])
    yn = (y - y.min()) / (y[0] - y.min())
    below = (1.0 - xn) - yn
    k = int(np.argmax(below))
    return int(x[k]) if 0 < k < len(x) - 1 and below[k] > 1e-9 else None


def _stats(values) -> tuple[float, float, float, float]:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if not len(v):
        return (float("inf"),) * 4
    return float(v.mean()), float(v.std()), float(v.min()), float(v.max())


# -- the experiment -----------------------------------------------------------------------


def _label(metric: str, blend: str) -> str:
    return f"{metric} / {blend}"


@EXPERIMENTS.register("sampling_density", SamplingDensityParams,
                      doc="Fig. 7: leave-one-out RMS error against the number of examples on the pillow, both deformation metrics")
def run(params: SamplingDensityParams, ctx: Context) -> Result:
    """Acquire the grid of contacts, draw the curves, compare the metrics (module docstring)."""
    from threadpoolctl import threadpool_limits

    from ..config import load_scene

    base = load_scene(ctx.resolve(params.scene))
    lo, hi, z = top_face(base)
    if params.area is not None:
        lo, hi = np.array(params.area[0], float), np.array(params.area[1], float)
    rng = np.random.default_rng(params.seed)
    xy = grid_points(lo, hi, params.grid, params.jitter, rng)
    changes = {"mesh.coarse_size": params.coarse_size, "mesh.fine_size": params.fine_size,
               "mesh.degree": params.degree, "stamp.resolution": params.resolution,
               "descriptors.site_order": params.site_order,
               "descriptors.deformation_order": params.deformation_order}
    if params.coarse_size is None and params.fine_size > base.mesh.coarse_size:
        raise ConfigError("experiment.fine_size", f"expected fine_size <= the scene's coarse_size "
                                                  f"({base.mesh.coarse_size}), got {params.fine_size}")
    ctx.log(f"sampling_density: {len(xy)} contact points ({params.grid[0]} x {params.grid[1]} jittered grid) x "
            f"{len(params.depths)} depths on {params.scene}; fine {params.fine_size:g} P{params.degree}, "
            f"coarse {params.coarse_size or base.mesh.coarse_size:g} (load {os.getloadavg()[0]:.2f})")
    try:
        acq = acquire_examples(base, ctx.out_dir, xy, params.depths, changes=changes, log=ctx.log,
                               progress=ctx.verbose,
                               header=f"Written by the sampling_density experiment from {params.scene} "
                                      "with overrides (acquisition/experiments/sampling_density.py).")
    except ConfigError as err:
        raise ConfigError("experiment", f"the overrides make {params.scene} invalid: {err}") from None
    ex = acq.examples
    n = ex.n
    ctx.log(f"  {n} usable examples ({len(acq.failed)} failed), {acq.solved} tasks solved now "
            f"({acq.seconds:.0f} s), fine solves {acq.solve_seconds:.0f} s in total")
    if n < 2:
        raise RuntimeError(f"sampling_density: only {n} usable examples were acquired; expected at least 2")
    cfg = acq.cfg
    f = cfg.fit
    fit = {"regularization": f.regularization, "sigma_rho": params.sigma_rho or f.sigma_rho,
           "sigma_u": params.sigma_u or f.sigma_u, "grid": params.fit_grid}
    groups = acq.sites if params.subsets == "sites" else None
    n_units = len(np.unique(acq.sites)) if groups is not None else n
    sizes = list(params.sizes) or default_sizes(n_units, 16 if groups is None else n_units)
    if groups is not None and not params.sizes:
        sizes = list(range(1, n_units + 1))
    subsets = draw_subsets(n, sizes, params.draws, rng, groups=groups)
    ref = detail_rms(ex)

    curves = {}
    t0 = time.perf_counter()
    with threadpool_limits(limits=1, user_api="blas"):
        for metric in params.metrics:
            for blend in params.blends:
                t1 = time.perf_counter()
                curves[(metric, blend)] = loo_curve(ex, subsets, metric=metric, blend=blend, fit=fit)
                ctx.log(f"  {_label(metric, blend)}: {sum(len(v) for v in subsets.values())} fits in "
                        f"{time.perf_counter() - t1:.1f} s; all {n} examples: LOO RMS "
                        f"{curves[(metric, blend)]['errors'][-1][0]:.4g}")
        by_depth = _by_depth(ex, acq.depths, params, fit)
    fit_seconds = time.perf_counter() - t0
    return _result(params, ctx, acq, curves, subsets, by_depth, ref, fit_seconds)


def _by_depth(ex, depths, params, fit) -> dict:
    """LOO residuals of all examples at the LOO-optimal widths, RMS per press depth."""
    from ddenrich.runtime import KernelWidths, loo_residuals

    out = {}
    for metric in params.metrics:
        for blend in params.blends:
            kw = KernelWidths(metric=metric, blend=blend, top_k=None, score="loo", **fit).fit(ex)
            E = loo_residuals(ex, kw.sigma_rho_, kw.sigma_u_, blend=blend, metric=metric,
                              regularization=kw.regularization_, kernel=kw.kernel)
            rows = {}
            for d in np.unique(depths):
                sel = depths == d
                rows[float(d)] = float(np.sqrt((E[sel] ** 2).sum() / max(int(ex.masks[sel].sum()), 1)))
            out[(metric, blend)] = {"depth": rows, "loo": float(kw.loo_error_), "sigma_rho": kw.sigma_rho_,
                                    "sigma_u": kw.sigma_u_, "edge": bool(kw.at_grid_edge_)}
    return out


def _result(params, ctx, acq, curves, subsets, by_depth, ref, fit_seconds) -> Result:
    ex = acq.examples
    n = ex.n
    units = acq.cfg.scene.units
    variants = list(curves)
    sizes = list(subsets)
    metrics: dict = {
        "examples": n, "contact_points": int(len(np.unique(acq.sites))), "depths": len(params.depths),
        "failed_examples": len(acq.failed), "detail_rms": ref, "acquisition_solve_seconds": acq.solve_seconds,
        "fit_seconds": fit_seconds,
    }
    means = {}
    for v in variants:
        c = curves[v]
        m = np.array([_stats(e)[0] for e in c["errors"]])
        means[v] = m
        key = f"{v[0]}_{v[1]}"
        metrics[f"loo_all_{key}"] = float(m[-1])
        metrics[f"loo_all_relative_{key}"] = float(m[-1] / ref) if ref > 0 else None
        metrics[f"loo_n2_{key}"] = float(m[0])
        metrics[f"elbow_{key}"] = elbow(sizes, m)
    # the amplitude-aware metric against ncc, paired by subset
    wins = {}
    if "ncc" in params.metrics and "ncc+magnitude" in params.metrics:
        for blend in params.blends:
            a = curves[("ncc+magnitude", blend)]["errors"]
            b = curves[("ncc", blend)]["errors"]
            pa = np.concatenate([np.asarray(x, float) for x in a])
            pb = np.concatenate([np.asarray(x, float) for x in b])
            ok = np.isfinite(pa) & np.isfinite(pb)
            share = float(np.mean(pa[ok] < pb[ok])) if ok.any() else None
            ratio = means[("ncc+magnitude", blend)] / means[("ncc", blend)]
            wins[blend] = {"share": share, "ratio": ratio}
            metrics[f"magnitude_wins_share_{blend}"] = share
            metrics[f"magnitude_over_ncc_all_{blend}"] = float(ratio[-1])
            metrics[f"magnitude_over_ncc_median_{blend}"] = float(np.median(ratio[np.isfinite(ratio)]))

    scale, unit = (1e3, "mm") if units == "m" else (1.0, units)
    rows = []
    for i, N in enumerate(sizes):
        row = [N, len(subsets[N])]
        for v in variants:
            mean, std, mn, mx = _stats(curves[v]["errors"][i])
            row += [scale * mean, scale * std]
        for v in variants:
            row.append(float(np.nanmedian(curves[v]["sigma_u"][i])))
        rows.append(row)
    cols = ["N", "draws"]
    for v in variants:
        cols += [f"{_label(*v)} mean [{unit}]", "std"]
    cols += [f"sigma_u {_label(*v)} (median)" for v in variants]
    tables = {
        "curve": Table(cols, rows, caption=(
            f"Leave-one-out RMS stamp error [{unit}] at the LOO-optimal widths, mean and standard deviation over "
            f"random subsets of N examples ({params.subsets}; the same subsets for every column), and the median "
            f"chosen sigma_u. Predicting no detail gives {scale * ref:.4g} {unit} (the examples' RMS detail).")),
    }
    depth_values = sorted({d for v in by_depth for d in by_depth[v]["depth"]})
    tables["by_depth"] = Table(
        ["metric / blend", "sigma_rho", "sigma_u", "at grid edge"] + [f"depth {d:g} [{unit}]" for d in depth_values]
        + [f"all [{unit}]"],
        [[_label(*v), by_depth[v]["sigma_rho"], by_depth[v]["sigma_u"], by_depth[v]["edge"]]
         + [scale * by_depth[v]["depth"].get(d, float("nan")) for d in depth_values] + [scale * by_depth[v]["loo"]]
         for v in by_depth],
        caption=f"All {n} examples: leave-one-out RMS error by press depth at the LOO-optimal widths.")
    if wins:
        tables["metrics_compared"] = Table(
            ["N"] + [f"ncc+magnitude / ncc ({b})" for b in wins],
            [[N] + [float(wins[b]["ratio"][i]) for b in wins] for i, N in enumerate(sizes)],
            caption="Ratio of the mean LOO errors, amplitude-aware over amplitude-blind (< 1: the amplitude-aware "
                    "metric predicts held-out examples better). Share of the paired draws it wins: "
                    + ", ".join(f"{b} {wins[b]['share']:.0%}" for b in wins if wins[b]["share"] is not None) + ".")
    snap = np.linalg.norm(acq.snapped - acq.points, axis=1)
    tables["contacts"] = Table(
        ["point", "requested x", "requested y", "snapped to (x, y, z)", "snap distance", "examples"],
        [[i, float(acq.points[i, 0]), float(acq.points[i, 1]),
          ", ".join(f"{v:.4g}" for v in acq.snapped[i]), float(snap[i]), int((acq.sites == i).sum())]
         for i in range(len(acq.points))],
        caption=f"Contact points (jittered {params.grid[0]} x {params.grid[1]} grid, jitter {params.jitter:g}, seed "
                f"{params.seed}), snapped to the nearest coarse surface vertex by the pipeline. Frame rules: "
                + ", ".join(f"{k} {v}" for k, v in sorted(acq.frame_rules.items())) + ".")
    metrics["warnings"] = ", ".join(f"{k} x{v}" for k, v in acq.warnings.items()) or "none"
    figures = {"loo_vs_examples": _figure(ctx.path("loo_vs_examples.png"), params, acq, curves, sizes, means, wins,
                                          by_depth, ref, scale, unit)}
    return Result(metrics=metrics, tables=tables, figures=figures,
                  summary=_summary(params, acq, metrics, wins, sizes, means, ref, scale, unit))


_COLORS = {"ncc": "tab:blue", "ncc+magnitude": "tab:red"}
_STYLES = {"rbf": "-", "shepard": "--"}


def _figure(path, params, acq, curves, sizes, means, wins, by_depth, ref, scale, unit) -> Path:
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13.5, 4.0), dpi=params.dpi)
    FigureCanvasAgg(fig)
    ax1, ax2, ax3 = (fig.add_subplot(1, 3, k) for k in (1, 2, 3))
    x = np.asarray(sizes, float)
    for v, c in curves.items():
        color, ls = _COLORS.get(v[0], "k"), _STYLES.get(v[1], ":")
        lo = np.array([_stats(e)[2] for e in c["errors"]])
        hi = np.array([_stats(e)[3] for e in c["errors"]])
        ax1.plot(x, scale * means[v], ls, color=color, marker="o", ms=3, lw=1.4, label=_label(*v))
        ax1.fill_between(x, scale * lo, scale * hi, color=color, alpha=0.10 if v[1] == "rbf" else 0.06, lw=0)
        e = elbow(sizes, means[v])
        if e is not None:
            ax1.plot([e], [scale * means[v][sizes.index(e)]], "s", ms=8, mfc="none", mec=color)
    ax1.axhline(scale * ref, color="k", ls=":", lw=0.8, label="no detail (RMS of the stamps)")
    ax1.set_xlabel(f"number of examples N ({params.subsets})")
    ax1.set_ylabel(f"leave-one-out RMS error [{unit}]")
    ax1.set_title("Fig. 7: LOO error at the LOO-optimal widths\n(mean; band: min-max over draws; square: elbow)",
                  fontsize=9)
    ax1.set_ylim(0, None)
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=7)
    for b, w in wins.items():
        ax2.plot(x, w["ratio"], _STYLES.get(b, ":"), color="k", marker="o", ms=3, label=f"{b} (wins {w['share']:.0%} of draws)")
    ax2.axhline(1.0, color="gray", lw=0.8)
    ax2.set_xlabel("number of examples N")
    ax2.set_ylabel("mean LOO error: ncc+magnitude / ncc")
    ax2.set_title("amplitude-aware over amplitude-blind (< 1: aware wins)", fontsize=9)
    ax2.grid(alpha=0.3)
    if wins:
        ax2.legend(fontsize=7)
    depths = sorted({d for v in by_depth for d in by_depth[v]["depth"]})
    width = 0.8 / max(len(by_depth), 1)
    for k, (v, r) in enumerate(by_depth.items()):
        pos = np.arange(len(depths)) + (k - (len(by_depth) - 1) / 2) * width
        ax3.bar(pos, [scale * r["depth"][d] for d in depths], width, color=_COLORS.get(v[0], "k"),
                alpha=1.0 if v[1] == "rbf" else 0.5, label=_label(*v))
    ax3.set_xticks(range(len(depths)), [f"{d:g}" for d in depths])
    ax3.set_xlabel(f"press depth [{acq.cfg.scene.units}]")
    ax3.set_ylabel(f"LOO RMS error [{unit}]")
    ax3.set_title(f"all {acq.examples.n} examples: LOO error by depth", fontsize=9)
    ax3.legend(fontsize=7)
    ax3.grid(alpha=0.3, axis="y")
    fig.suptitle(f"Sampling density on the pillow: {len(acq.points)} contact points x {len(params.depths)} press depths "
                 f"(fine {params.fine_size:g} P{params.degree})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    from .segmentation import shrink_png

    return shrink_png(path)


def _summary(params, acq, metrics, wins, sizes, means, ref, scale, unit) -> str:
    n = acq.examples.n
    parts = [f"{n} examples at {metrics['contact_points']} contact points (a jittered {params.grid[0]} x "
             f"{params.grid[1]} grid on the top face) x {len(params.depths)} press depths "
             f"({', '.join(f'{d:g}' for d in params.depths)} {acq.cfg.scene.units}), acquired by the pipeline "
             f"(fine {params.fine_size:g} P{params.degree}, coarse {acq.cfg.mesh.coarse_size:g}; fine solves "
             f"{acq.solve_seconds:.0f} s in total). RMS detail of the stamps: {scale * ref:.3g} {unit}."]
    for v in means:
        key = f"{v[0]}_{v[1]}"
        e = metrics[f"elbow_{key}"]
        parts.append(f"**{_label(*v)}**: LOO RMS {scale * means[v][0]:.3g} {unit} at N = {sizes[0]}, "
                     f"{scale * means[v][-1]:.3g} {unit} with all {n} ({means[v][-1] / ref:.0%} of the detail); "
                     + (f"elbow at N = {e}." if e is not None else "no elbow (the curve does not decrease)."))
    for b, w in wins.items():
        parts.append(f"ncc+magnitude / ncc ({b}): {w['ratio'][-1]:.2f} with all examples, median over N "
                     f"{np.median(w['ratio'][np.isfinite(w['ratio'])]):.2f}; the amplitude-aware metric wins "
                     f"{w['share']:.0%} of the paired draws.")
    return " ".join(parts[:1]) + "\n\n" + "\n".join(f"- {p}" for p in parts[1:]) + "\n\n" + INTERPRETATION


#: The hand-written reading of the results (of the committed run: 20 contacts x 3 depths,
#: fine 0.012 P1, coarse 0.02, h = 0.035, coarse.constraint 'tool'; docs/results/sampling_density/).
INTERPRETATION = """\
**Reading.** *Since this run the coarse counterpart is built with the tool constraint (the
default `coarse.constraint = "tool"`), and the detail is larger than before: 3.19 mm RMS,
against 1.14 mm with the patch rule.* The coarse model no longer receives the fine
displacement on the patch nodes. It sees only the sphere on the nodes it swept, so the
detail now holds the whole shape of the dent that the 2 cm coarse mesh cannot represent.

*The amplitude-aware metric still wins with RBF, but by less.* With all 60 examples the
errors are 1.41 mm against 1.73 mm (44 % against 54 % of the detail). The ratio is
0.81-0.90 from N = 19 on, and ncc+magnitude wins 67 % of the paired draws. With Shepard the
metric hardly matters: 2.04 against 2.11 mm, 47 % of the draws. By depth (RBF, all
examples), ncc+magnitude is much better at 1 and 3 cm (1.08 and 1.20 mm, against 1.83 and
1.61 mm) and no better at 2 cm (1.83 against 1.76 mm).

*The curve is not monotone at small N.* From 2.19 mm at N = 2 it rises to 2.6-2.7 mm at
N = 5 (a few examples at different sites and depths mislead more than one or two do). It
then falls steadily to 1.41 mm at N = 60 (ncc+magnitude / rbf; kneedle elbow at 19) and
has not flattened: 20 contacts do not sample this detail densely. RBF beats Shepard at
every N from 8 on (1.41 against 2.04 mm with all examples). Shepard's leave-one-out drives
sigma_rho to the top of the grid (10: the site term off) and sigma_u to 0.1.

For comparison, the previous committed run used the patch rule: 0.40 mm (35 %) with
ncc+magnitude, 0.58 mm (51 %) with ncc, and the amplitude-aware metric won 94 % of the
draws (docs/results/sampling_density at commit 7c6f038). Because the patch rule gave the
coarse model the fine displacement at the patch nodes, the coarse state absorbed much of
the dent and left a smaller detail that was easier to predict. But that detail depended
on the fine mesh: it did not converge under refinement (docs/results/tradeoffs). Cost:
the 20 fine solves took 208 s, the 344 leave-one-out fits 17 s.
"""
