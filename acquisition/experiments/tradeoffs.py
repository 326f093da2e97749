"""Experiment ``tradeoffs``: what each knob buys, as error against time (issue 6, deliverable 3).

Every study is a function registered in :data:`STUDIES`; the config's ``studies`` key lists
which to run. Each gives a table, a speed/accuracy figure (error against time) and its
headline numbers; ``overview.png`` puts the studies' speed/accuracy panels side by side.
Every scene is the pillow (``scene``, default ``configs/pillow.toml``) with ``mesh.coarse_size
= coarse_size``, written with its overrides into its own folder of the output; every solve
is cached there (a rerun with the same settings solves nothing and reports the stored
solver times).

``mesh``
    Fine-mesh size and element degree of the acquisition solve: every ``[size, degree]``
    of ``mesh_variants`` and the ``mesh_reference`` solve one press (``depths``) at
    ``point`` on the graded fine mesh, with the steps of the pipeline's ``run_task``
    (coarse mesh, contact snapped to a coarse surface vertex, fine mesh, ``solve_fine``,
    ``solve_coarse``, ``detail``). The fine displacement u_fine, the detail u_fine - u_coarse
    (what an example stores) and u_coarse at the fine surface vertices are rasterised with
    ``make_stamp`` in one common frame (b_z the normal, b_x world x), so variants compare
    node by node. Accuracy: the RMS difference of each variant's stamps from the
    reference's, over the nodes both cover, relative to the reference's RMS; and the contact
    force. Cost: the fine solve's wall time, DOFs, the fine mesh's gmsh time. Acquisition
    only: the mesh has no run-time cost. (Solves are cached in ``solves/<label>/solve.npz``.)
``graded``
    The graded fine mesh (``fine_size`` within the stamp radius of the contact, growing to
    the coarse size) against a uniform mesh of the same ``fine_size`` over the whole object
    (``mesh.uniform_fine``), for each ``[size, degree]`` of ``graded_variants``: DOFs, solve
    time, the graded-uniform stamp difference and both errors against the mesh study's
    reference.
``orders``
    Hermite orders N_rho (site) and N_u (deformation). Segmentation quality: the purity and
    NMI of k-means regions on the cube against its corner/edge/face classes, as the
    segmentation experiment measures them (its functions are imported), for each N_rho in
    ``site_orders``, with the time of the site descriptors of all surface vertices. LOO
    error: an example set (``grid`` of contacts x ``example_depths`` on the top face)
    acquired once with the largest orders, whose flat descriptor vectors are truncated to
    each (N_rho, N_u) (the vectors are the moments concatenated by order, so a prefix is
    exactly the lower-order descriptor; the stamping frames stay those chosen at the
    largest orders -- an approximation for frames chosen by the deformation rule); the LOO
    RMS at the LOO-optimal widths for every pair. Run-time cost: ``Enricher.weights`` and a
    whole ``BoundEnricher.enrich`` frame (one contact on the coarse pillow, a synthetic
    dent) for N_rho with N_u = 2 and for N_u with N_rho = 3, and the bind time (site
    descriptors of every surface vertex).
``resolution``
    Stamp resolution G. The example set is acquired at ``resolution_max`` (G_max); a stamp
    at G with (G_max - 1) divisible by (G - 1) is *exactly* every k-th node of it (the same
    node coordinates, rasterisation and taper), so no re-solve is needed. Accuracy: the
    run-time bilinear lookup of each example's G stamp (mask-aware) at the G_max nodes
    against its G_max stamp (relative RMS over the covered nodes), i.e. how much detail the
    grid loses. Cost: ``Enricher.stamp`` (the top-k blend) and a whole frame at each G; the
    LOO error at each G is listed too.
``examples``
    Number of examples N: the LOO error at the LOO-optimal widths on random subsets of the
    example set (``draws`` per N, mean), against the acquisition cost (N times the mean
    fine-solve time per example) and the run-time cost of ``Enricher.weights``, of the
    top-k blend and of the offline fit (LOO search), each against N (the weights also for
    larger synthetic sets, ``timing_sizes``: keys and stamps repeated with noise, since the
    cost depends only on N and the descriptor length). The full Fig. 7 curve is the
    ``sampling_density`` experiment.

Run-time timings are the minimum over repeated samples of the process's *CPU time* (one
BLAS thread), which a shared machine inflates much less than wall time; solve times are the
pipeline's stored wall times (``Example.solver["wall_time"]``) and do depend on the load,
which the report gives.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from .._schema import ConfigError, in_range, non_empty, option, positive
from ._runner import EXPERIMENTS, Context, Result, Table
from .sampling_density import (
    METRIC_NAMES,
    acquire_examples,
    default_sizes,
    detail_rms,
    draw_subsets,
    grid_points,
    loo_curve,
    top_face,
)

__all__ = [
    "Study",
    "StudyResult",
    "STUDIES",
    "register_study",
    "TradeoffsParams",
    "common_frame",
    "stamp_difference",
    "median_time",
    "run",
]


# -- the study registry -----------------------------------------------------------------


@dataclass
class StudyResult:
    """What one study returns.

    Attributes
    ----------
    tables, figures, metrics : dict
        Metrics are prefixed with the study's name by the experiment.
    speed : dict
        The speed/accuracy panel of the overview: ``{"x": label, "y": label, "series":
        {name: [(time, error, point label), ...]}, "logx": bool, "logy": bool}``.
    text : str
        One or two sentences for the report.
    """

    tables: dict = field(default_factory=dict)
    figures: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    speed: dict = field(default_factory=dict)
    text: str = ""


@dataclass(frozen=True)
class Study:
    name: str
    doc: str
    fn: Callable


#: name -> Study, in the order the report shows them.
STUDIES: dict[str, Study] = {}


def register_study(name: str, doc: str):
    """Decorator: register ``fn(params, ctx, state) -> StudyResult`` as the study ``name``."""

    def decorate(fn):
        if name in STUDIES:
            raise ValueError(f"tradeoffs study {name!r} is registered twice")
        STUDIES[name] = Study(name, doc, fn)
        return fn

    return decorate


def _check_studies(names) -> str | None:
    valid = ("mesh", "graded", "orders", "resolution", "examples")
    for n in names:
        if n not in valid:
            return f"study names among {', '.join(map(repr, valid))} (got {n!r})"
    if len(set(names)) != len(names):
        return "distinct study names"
    return None


def _variants(v) -> str | None:
    for s, d in v:
        if not s > 0 or d not in (1, 2):
            return f"[size > 0, degree 1 or 2] pairs (got {[s, d]})"
    return None


@dataclass(frozen=True, kw_only=True)
class TradeoffsParams:
    studies: tuple[str, ...] = option(("mesh", "graded", "orders", "resolution", "examples"), doc="studies to run: mesh | graded | orders | resolution | examples", check=lambda v: non_empty(v) or _check_studies(v))
    scene: str = option("configs/pillow.toml", doc="the scene (a pillow or cube: contacts lie on its flat top face)")
    coarse_size: float = option(0.02, doc="mesh.coarse_size of every solve (and of the run-time object)", unit="length", check=positive)
    # mesh / graded
    point: tuple[float, float] = option((0.05, 0.03), doc="mesh, graded: the contact (x, y) on the top face (snapped to the nearest coarse surface vertex)", unit="length")
    depths: tuple[float, ...] = option((0.01, 0.02), doc="mesh, graded: press depths (the stamps of all are compared)", unit="length", check=lambda v: non_empty(v) or positive(v))
    mesh_variants: tuple[tuple[float, int], ...] = option(((0.02, 1), (0.015, 1), (0.01, 1), (0.007, 1), (0.02, 2), (0.015, 2)), doc="mesh: [fine_size, degree] pairs solved", check=lambda v: non_empty(v) or _variants(v))
    mesh_reference: tuple[float, int] = option((0.012, 2), doc="mesh: the [fine_size, degree] of the reference solve (the most accurate one)", check=lambda v: _variants((v,)))
    graded_variants: tuple[tuple[float, int], ...] = option(((0.015, 1), (0.01, 1)), doc="graded: [fine_size, degree] pairs solved on the graded and on the uniform mesh", check=lambda v: non_empty(v) or _variants(v))
    # the example set (orders, resolution, examples)
    grid: tuple[int, int] = option((3, 3), doc="orders, resolution, examples: contact points of the example set (a jittered grid over the flat top face)", check=in_range(1, 100))
    jitter: float = option(0.5, doc="jitter of the example set's grid (fraction of a cell)", check=in_range(0.0, 1.0))
    example_depths: tuple[float, ...] = option((0.01, 0.02, 0.03), doc="press depths of the example set", unit="length", check=lambda v: non_empty(v) or positive(v))
    fine_size: float = option(0.012, doc="mesh.fine_size of the example set", unit="length", check=positive)
    degree: Literal[1, 2] = option(1, doc="mesh.degree of the example set")
    resolution_max: int = option(97, doc="resolution, orders, examples: G of the example set's stamps (the finest G of the resolution study)", check=in_range(5, 513))
    resolutions: tuple[int, ...] = option((5, 7, 9, 13, 17, 25, 33, 49), doc="resolution: the G compared with resolution_max; each G - 1 must divide resolution_max - 1", check=non_empty)
    loo_resolution: int = option(49, doc="orders, examples: the G of the stamps the LOO errors are measured on (a divisor grid of resolution_max)", check=in_range(3, 513))
    site_orders: tuple[int, ...] = option((0, 1, 2, 3, 4), doc="orders: N_rho values", check=lambda v: non_empty(v) or in_range(0, 6)(v))
    deformation_orders: tuple[int, ...] = option((1, 2, 3), doc="orders: N_u values", check=lambda v: non_empty(v) or in_range(1, 6)(v))
    cube_scene: str = option("configs/cube.toml", doc="orders: the cube whose segmentation purity is measured")
    cube_coarse_size: float = option(0.1, doc="orders: mesh.coarse_size of the cube (the segmentation experiment's)", unit="length", check=positive)
    cube_regions: int = option(6, doc="orders: k of the cube's k-means", check=in_range(2, 50))
    class_radius: float = option(1.0, doc="orders: cube corner/edge vertices lie within class_radius * h of a corner/edge", check=positive)
    metric: Literal["ncc", "ncc+magnitude"] = option("ncc+magnitude", doc="orders, resolution, examples: the deformation metric of the LOO fits")
    blend: Literal["rbf", "shepard"] = option("rbf", doc="orders, resolution, examples: the blend of the LOO fits")
    fit_grid: int = option(13, doc="grid points per kernel width of the LOO searches", check=in_range(2, 100))
    draws: int = option(4, doc="examples: random subsets per N", check=in_range(1, 1000))
    timing_sizes: tuple[int, ...] = option((2, 5, 10, 30, 100, 300, 1000), doc="examples: N of the run-time weights timing (synthetic beyond the example set)", check=non_empty)
    repeats: int = option(200, doc="samples per run-time timing (the minimum is reported; each sample averages calls over about 0.2 ms)", check=in_range(3, 100000))
    seed: int = option(0, doc="seed of the jitter, the subsets and the synthetic keys", check=in_range(0, 2**31 - 1))
    dpi: int = option(100, doc="resolution of the figures", check=in_range(30, 300))

    def _validate(self):
        for G in self.resolutions:
            if G < 3 or G >= self.resolution_max or (self.resolution_max - 1) % (G - 1):
                yield "resolutions", (f"expected G with 3 <= G < resolution_max ({self.resolution_max}) and G - 1 "
                                      f"dividing {self.resolution_max - 1}, got {G}")
        if (self.resolution_max - 1) % (self.loo_resolution - 1) or self.loo_resolution > self.resolution_max:
            yield "loo_resolution", (f"expected G - 1 dividing resolution_max - 1 = {self.resolution_max - 1}, "
                                     f"got {self.loo_resolution}")
        if any(n < 2 for n in self.timing_sizes):
            yield "timing_sizes", f"expected sizes >= 2, got {list(self.timing_sizes)}"


# -- helpers ----------------------------------------------------------------------------


def median_time(fn, repeats: int, *, warmup: int = 3, clock=time.process_time, stat=np.min) -> float:
    """Time of one ``fn()`` call (seconds): ``stat`` (default the minimum) over ``repeats``
    samples, after ``warmup`` calls.

    The default clock is the process's CPU time (``time.process_time``): on a machine whose
    cores other jobs share, a call's wall time includes the time the process waited for a
    core, its CPU time does not (the run-time timings run on one BLAS thread, so CPU time is
    the call's own cost). Even CPU time varies by 2-3x there (shared caches and sibling
    hyperthreads), so the minimum over the samples, the least disturbed one, is reported
    (as ``timeit`` advises). Each sample times as many calls as take about 0.2 ms, so that
    the clock's resolution does not matter.
    """
    for _ in range(warmup):
        fn()
    t0 = clock()
    fn()
    single = max(clock() - t0, 1e-7)
    number = max(1, int(2e-4 / single))
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = clock()
        for _ in range(number):
            fn()
        out[i] = (clock() - t0) / number
    return float(stat(out))


def _load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def stamp_difference(stamp, mask, ref, ref_mask) -> tuple[float, float, float]:
    """(RMS of stamp - ref, RMS of ref, covered share) over the nodes both masks cover."""
    both = np.asarray(mask, bool) & np.asarray(ref_mask, bool)
    n = int(both.sum())
    if n == 0:
        return float("inf"), 0.0, 0.0
    d = (np.asarray(stamp) - np.asarray(ref))[both]
    return (float(np.sqrt((d ** 2).sum() / n)), float(np.sqrt((np.asarray(ref)[both] ** 2).sum() / n)),
            n / max(int(np.asarray(ref_mask, bool).sum()), 1))


def _fig():
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    def make(figsize, dpi):
        fig = Figure(figsize=figsize, dpi=dpi)
        FigureCanvasAgg(fig)
        return fig

    return make


def _save(fig, path) -> Path:
    from .segmentation import shrink_png

    fig.tight_layout()
    fig.savefig(path)
    return shrink_png(path)


# -- solves at one contact (mesh, graded) -----------------------------------------------


@dataclass
class Solve:
    """One solve at the study's contact: its stamps (in one common frame) and its costs.

    ``stamps[kind][depth] = (stamp, mask)`` for kind "fine" (the fine surface displacement
    u_fine), "detail" (u_fine - u_coarse, what an example stores) and "coarse" (u_coarse at
    the fine surface vertices), all rasterised by ``make_stamp`` in the common frame
    ``frame`` (b_z the coarse normal at the contact, b_x world x projected on the tangent
    plane), so that variants compare node by node.
    """

    label: str
    size: float
    degree: int
    uniform: bool
    stamps: dict
    frame: np.ndarray
    radius: float
    dofs: int
    cells: int
    solve_seconds: float
    coarse_seconds: float
    mesh_seconds: float | None
    newton: int
    normal_force: dict  # depth -> N
    constrained: list  # coarse nodes the fine contact patch constrains, per recorded depth
    status: str
    reason: str
    solved_now: bool

    @property
    def failed(self) -> bool:
        return self.status != "ok" or not self.stamps.get("detail")


STAMP_KINDS = ("fine", "detail", "coarse")


def common_frame(normal) -> np.ndarray:
    """(3, 3) columns [b_x b_y b_z]: b_z the unit normal, b_x world x (or y) made tangent."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    bx = ref - (ref @ n) * n
    bx /= np.linalg.norm(bx)
    return np.column_stack([bx, np.cross(n, bx), n])


def _solve(params, ctx, state, size: float, degree: int, *, uniform: bool = False) -> Solve:
    """Solve (or reload) one press at ``params.point`` with the given fine mesh.

    The steps of :func:`ddenrich.acquisition.pipeline.run_task`: the scene's coarse mesh, the
    contact snapped to its nearest coarse surface vertex (as the pipeline snaps
    ``sites.points``), the graded (or uniform) fine mesh there, ``solve_fine``,
    ``solve_coarse`` and ``detail``; then the fine displacement, the detail and the coarse
    displacement at the fine surface vertices are rasterised in one common frame. The
    result is cached in ``<output>/solves/<label>/solve.npz`` with the scene's settings (a
    rerun with the same settings solves nothing and reports the stored times).
    """
    from ddenrich.descriptors import boundary_surface

    from .._fenics import MPI
    from ..coarse import detail, solve_coarse
    from ..meshing import build_coarse_mesh, build_fine_mesh, mesh_arrays
    from ..pipeline import index_of_rows
    from ..solve import solve_fine
    from ..stamps import make_stamp
    from .sampling_density import write_scene

    key = (round(size, 9), degree, uniform)
    cache = state.setdefault("solves", {})
    if key in cache:
        return cache[key]
    label = f"{'uniform' if uniform else 'graded'}-h{size:g}-P{degree}"
    folder = ctx.out_dir / "solves" / label
    cfg, pts, digest = write_scene(
        state["base"], folder, np.array([params.point], float), params.depths,
        changes={"mesh.coarse_size": params.coarse_size, "mesh.fine_size": size, "mesh.degree": degree,
                 "mesh.uniform_fine": uniform},
        header=f"Written by the tradeoffs experiment ({label}) from {params.scene} with overrides.")
    npz, side = folder / "solve.npz", folder / "solve.json"
    if npz.is_file() and side.is_file():
        info = json.loads(side.read_text())
        if info.get("inputs") == digest:
            with np.load(npz) as f:
                stamps = {k: {float(d): (f[f"{k}_{i}"], f[f"{k}_{i}_mask"]) for i, d in enumerate(info["depths"])}
                          for k in STAMP_KINDS}
                frame = f["frame"]
            stats = dict(info["stats"])
            stats["normal_force"] = {float(k): v for k, v in stats["normal_force"].items()}
            out = Solve(label=label, size=size, degree=degree, uniform=uniform, stamps=stamps, frame=frame,
                        solved_now=False, **stats)
            cache[key] = out
            ctx.log(f"  {label}: reused ({out.dofs} DOFs, solved in {out.solve_seconds:.0f} s)")
            return out
    ctx.log(f"  solve {label} (load {_load()})")
    comm = MPI.COMM_SELF
    coarse_mesh = build_coarse_mesh(cfg, comm=comm)
    nodes, tets = mesh_arrays(coarse_mesh.mesh)
    csurf = boundary_surface(nodes, tets)
    i = int(np.argmin(np.linalg.norm(csurf.points - pts[0], axis=1)))
    p, n = csurf.points[i], csurf.normals[i]
    fine_mesh = build_fine_mesh(cfg, p, comm=comm, force=True)
    fine = solve_fine(fine_mesh.data, cfg, cfg.patterns[0], p, n, None, comm=comm)
    coarse = solve_coarse(coarse_mesh.data, cfg, fine, comm=comm)
    details = detail(fine, coarse)
    f_nodes, f_tets = mesh_arrays(fine_mesh.mesh)
    fsurf = boundary_surface(f_nodes, f_tets)
    to_solver = index_of_rows(np.asarray(fine.surface_points), fsurf.points, "fine surface")
    B = common_frame(n)
    R, G, taper = cfg.stamp.radius, cfg.stamp.resolution, cfg.stamp.taper
    stamps = {k: {} for k in STAMP_KINDS}
    forces, depths = {}, []
    for j, rec in enumerate(fine.recorded):
        if not coarse.steps[j].converged:
            continue
        d = round(float(rec.params["depth"]), 9)
        u_f = np.asarray(rec.displacement)[to_solver]
        det = np.asarray(details[j])[to_solver]
        for k, field in (("fine", u_f), ("detail", det), ("coarse", u_f - det)):
            stamps[k][d] = make_stamp(fsurf.points, fsurf.triangles, fsurf.normals, field, p, B, R, G, taper)
        forces[d] = float(rec.normal_force)
        depths.append(d)
    stats = dict(radius=float(R), dofs=int(fine.dofs), cells=int(fine_mesh.stats.cells),
                 solve_seconds=float(fine.wall_time), coarse_seconds=float(coarse.wall_time),
                 mesh_seconds=fine_mesh.stats.seconds, newton=int(fine.newton_iterations),
                 normal_force={str(k): v for k, v in forces.items()},
                 constrained=[int(c.constrained) for c in coarse.steps], status=str(fine.status),
                 reason=str(fine.diagnostics.get("reason", "")) if fine.status != "ok" else "")
    arrays = {"frame": B}
    for k in STAMP_KINDS:
        for j, d in enumerate(depths):
            arrays[f"{k}_{j}"], arrays[f"{k}_{j}_mask"] = stamps[k][d]
    np.savez_compressed(npz, **arrays)
    side.write_text(json.dumps({"inputs": digest, "depths": depths, "stats": stats,
                                "load_average": os.getloadavg()[0]}, indent=1))
    stats["normal_force"] = forces
    out = Solve(label=label, size=size, degree=degree, uniform=uniform, stamps=stamps, frame=B, solved_now=True,
                **stats)
    cache[key] = out
    ctx.log(f"  {label}: {fine.summary()}")
    return out


def _errors_against(solve: Solve, ref: Solve, kind: str = "detail") -> dict:
    """Per depth and overall: RMS stamp difference relative to ref's RMS (same frame)."""
    per, num, den = {}, 0.0, 0.0
    for d, (st, mk) in solve.stamps[kind].items():
        if d not in ref.stamps[kind]:
            continue
        rs, rm = ref.stamps[kind][d]
        diff, rms, _ = stamp_difference(st, mk, rs, rm)
        per[d] = diff / rms if rms > 0 else float("inf")
        num += diff ** 2
        den += rms ** 2
    return {"per_depth": per, "relative": float(np.sqrt(num / den)) if den > 0 else float("inf")}


def _force_error(solve: Solve, ref: Solve) -> float:
    e = [abs(solve.normal_force[d] - ref.normal_force[d]) / abs(ref.normal_force[d])
         for d in solve.normal_force if d in ref.normal_force and ref.normal_force[d]]
    return float(max(e)) if e else float("nan")


def _reference(params, ctx, state) -> Solve:
    s, d = params.mesh_reference
    return _solve(params, ctx, state, float(s), int(d))


@register_study("mesh", "fine-mesh size and element degree of the acquisition solve against the finest solve")
def study_mesh(params: TradeoffsParams, ctx: Context, state: dict) -> StudyResult:
    ref = _reference(params, ctx, state)
    runs = [_solve(params, ctx, state, float(s), int(d)) for s, d in params.mesh_variants]
    if ref.failed:
        raise RuntimeError(f"tradeoffs: the reference solve {ref.label} failed ({ref.reason}); choose another "
                           f"mesh_reference")
    rows = []
    curves = {"fine": {}, "detail": {}, "force": {}}
    res = StudyResult()
    deepest = max(ref.normal_force)
    for r in runs + [ref]:
        is_ref = r is ref
        if r.failed:
            rows.append([r.label, r.size, r.degree, r.dofs, r.cells, r.solve_seconds, r.mesh_seconds, r.newton,
                         None, None, None, "/".join(map(str, r.constrained)), None, f"failed: {r.reason}"])
            continue
        ef = _errors_against(r, ref, "fine")
        ed = _errors_against(r, ref, "detail")
        ferr = _force_error(r, ref)
        rows.append([r.label + (" (reference)" if is_ref else ""), r.size, r.degree, r.dofs, r.cells,
                     r.solve_seconds, r.mesh_seconds, r.newton, ef["relative"], ed["relative"], ferr,
                     "/".join(map(str, r.constrained)), r.normal_force.get(deepest, float("nan")),
                     "reference" if is_ref else "; ".join(f"d {d:g}: {ef['per_depth'][d]:.2g} / {v:.2g}"
                                                        for d, v in ed["per_depth"].items())])
        if is_ref:
            continue
        for kind, e in (("fine", ef["relative"]), ("detail", ed["relative"]), ("force", ferr)):
            curves[kind].setdefault(f"P{r.degree}", []).append((r.solve_seconds, e, f"{r.size:g}", r.dofs))
        tag = f"h{r.size:g}_P{r.degree}"
        res.metrics[f"fine_error_{tag}"] = ef["relative"]
        res.metrics[f"detail_error_{tag}"] = ed["relative"]
        res.metrics[f"force_error_{tag}"] = ferr
        res.metrics[f"seconds_{tag}"] = r.solve_seconds
        res.metrics[f"dofs_{tag}"] = r.dofs
    for c in curves.values():
        for k in c:
            c[k].sort(key=lambda t: t[3])
    res.tables["mesh"] = Table(
        ["variant", "fine size", "degree", "DOFs", "cells", "solve s", "gmsh s", "Newton its",
         "u_fine error (rel.)", "detail error (rel.)", "force error (rel., max over depths)",
         "coarse nodes constrained (per depth)", f"F_n at {deepest:g} [N]", "u_fine / detail error per depth"],
        rows, caption=(f"One press at {list(params.point)} (depths {', '.join(f'{d:g}' for d in params.depths)}) on "
                       f"the graded fine mesh, coarse size {params.coarse_size:g}. Errors against the reference "
                       f"({ref.label}): RMS difference of the stamps of the fine surface displacement u_fine and of the "
                       f"detail u_fine - u_coarse (what an example stores), all in one frame, over the nodes both cover, "
                       f"relative to the reference's RMS, all depths together; force: |F_n - F_n,ref| / F_n,ref. Coarse "
                       f"nodes constrained: the coarse surface nodes inside the fine contact patch, on which the coarse "
                       f"counterpart takes the fine displacement (so u_coarse and the detail depend on them). Solve s: "
                       f"the fine solve's wall time when it was solved (shared machine; load now {_load()})."))
    res.metrics["reference"] = ref.label
    res.metrics["reference_seconds"] = ref.solve_seconds
    res.metrics["reference_dofs"] = ref.dofs
    res.metrics["pareto_fine"] = _best_per_second(curves["fine"])
    res.metrics["pareto_detail"] = _best_per_second(curves["detail"])
    res.metrics["pareto_force"] = _best_per_second(curves["force"])
    res.speed = {"x": "fine solve time [s]", "y": "u_fine stamp error vs reference (rel.)", "series": curves["fine"],
                 "logx": True, "logy": True, "title": "mesh: fine size x degree"}
    res.figures["mesh"] = _mesh_figure(ctx.path("mesh.png"), curves, ref, params)
    res.text = (f"Against the {ref.label} reference ({ref.dofs} DOFs, {ref.solve_seconds:.0f} s), errors of u_fine / "
                f"detail / force: " +
                "; ".join(f"P{r.degree} {r.size:g}: "
                          + " / ".join(f"{res.metrics.get(f'{k}_error_h{r.size:g}_P{r.degree}', float('nan')):.2g}"
                                       for k in ("fine", "detail", "force"))
                          + f" in {r.solve_seconds:.0f} s" for r in runs)
                + ". Cheapest-first Pareto front of u_fine error: " + res.metrics["pareto_fine"])
    return res


def _best_per_second(series) -> str:
    pts = [(t, e, lab, k) for k, v in series.items() for (t, e, lab, *_) in v if np.isfinite(e) and e > 0]
    if len(pts) < 2:
        return ""
    pts.sort()
    # the Pareto front: each point more accurate than every cheaper one
    front, best = [], float("inf")
    for t, e, lab, k in pts:
        if e < best:
            front.append((t, e, lab, k))
            best = e
    return ", ".join(f"{k} {lab} ({e:.2g} in {t:.0f} s)" for t, e, lab, k in front) + "."


def _mesh_figure(path, curves, ref, params) -> Path:
    fig = _fig()((14.0, 3.9), params.dpi)
    axes = [fig.add_subplot(1, 3, k) for k in (1, 2, 3)]
    colors = {"P1": "tab:blue", "P2": "tab:red"}
    titles = {"fine": "fine displacement u_fine", "detail": "detail u_fine - u_coarse (the stamp)",
              "force": "contact force F_n"}
    for ax, kind in zip(axes, ("fine", "detail", "force")):
        for k, pts in curves[kind].items():
            pts = [p for p in pts if np.isfinite(p[1]) and p[1] > 0]
            ax.loglog([p[0] for p in pts], [p[1] for p in pts], "o-", color=colors.get(k, "k"), label=k)
            for p in pts:
                ax.annotate(f"{p[2]}", (p[0], p[1]), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax.axvline(ref.solve_seconds, color="gray", ls=":", lw=0.8)
        ax.set_xlabel("fine solve wall time [s] (dotted: the reference)")
        ax.set_ylabel("error vs reference (relative)")
        ax.set_title(f"{titles[kind]}", fontsize=9)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8, title="labels: fine size", title_fontsize=7)
    fig.suptitle(f"Acquisition solve: speed vs accuracy of fine size x degree (reference {ref.label}, "
                 f"{ref.dofs} DOFs)", fontsize=10)
    return _save(fig, path)


@register_study("graded", "the graded fine mesh against a uniform fine mesh of the same size")
def study_graded(params: TradeoffsParams, ctx: Context, state: dict) -> StudyResult:
    ref = _reference(params, ctx, state)
    res = StudyResult()
    rows, series = [], {"graded": [], "uniform": []}
    for s, d in params.graded_variants:
        g = _solve(params, ctx, state, float(s), int(d))
        u = _solve(params, ctx, state, float(s), int(d), uniform=True)
        if g.failed or u.failed or ref.failed:
            rows.append([f"h {s:g} P{d}", g.dofs, u.dofs, g.solve_seconds, u.solve_seconds, None, None, None,
                         None, None, None, None, "", "", f"failed: {g.reason or u.reason or ref.reason}"])
            continue
        diff_f = _errors_against(g, u, "fine")["relative"]
        diff_d = _errors_against(g, u, "detail")["relative"]
        eg, eu = _errors_against(g, ref, "fine")["relative"], _errors_against(u, ref, "fine")["relative"]
        dg, du = _errors_against(g, ref, "detail")["relative"], _errors_against(u, ref, "detail")["relative"]
        dmax = max(g.normal_force)
        rows.append([f"h {s:g} P{d}", g.dofs, u.dofs, g.solve_seconds, u.solve_seconds, diff_f, eg, eu, diff_d, dg, du,
                     f"{g.normal_force[dmax]:.4g} / {u.normal_force.get(dmax, float('nan')):.4g}",
                     "/".join(map(str, g.constrained)) + " | " + "/".join(map(str, u.constrained)),
                     f"DOFs x{u.dofs / max(g.dofs, 1):.1f}, time x{u.solve_seconds / g.solve_seconds:.1f}"])
        series["graded"].append((g.solve_seconds, eg, f"{s:g} P{d}", g.dofs))
        series["uniform"].append((u.solve_seconds, eu, f"{s:g} P{d}", u.dofs))
        key = f"h{s:g}_P{d}"
        res.metrics.update({f"dofs_ratio_{key}": u.dofs / max(g.dofs, 1),
                            f"time_ratio_{key}": u.solve_seconds / g.solve_seconds,
                            f"graded_vs_uniform_fine_{key}": diff_f, f"graded_vs_uniform_detail_{key}": diff_d,
                            f"graded_fine_error_{key}": eg, f"uniform_fine_error_{key}": eu})
    res.tables["graded"] = Table(
        ["fine size / degree", "graded DOFs", "uniform DOFs", "graded solve s", "uniform solve s",
         "u_fine: graded vs uniform", "u_fine: graded vs ref.", "u_fine: uniform vs ref.",
         "detail: graded vs uniform", "detail: graded vs ref.", "detail: uniform vs ref.",
         "F_n graded / uniform [N]", "coarse nodes constrained graded | uniform", "uniform costs"],
        rows, caption=(f"Graded (fine within the stamp radius, growing to {params.coarse_size:g} over the grading "
                       f"distance) against uniform (the whole object at the fine size), same contact and depths as the "
                       f"mesh study; relative RMS stamp differences (of the second's RMS; reference {ref.label}); F_n "
                       f"at the deepest press (reference {ref.normal_force[max(ref.normal_force)]:.4g} N). Load now "
                       f"{_load()}."))
    res.speed = {"x": "fine solve time [s]", "y": "u_fine stamp error vs reference (rel.)", "series": series,
                 "logx": True, "logy": True, "title": "graded vs uniform"}
    res.figures["graded"] = _graded_figure(ctx.path("graded.png"), series, ref, params)
    res.text = " ".join(
        f"At h {r[0][2:]}: the uniform mesh has {r[2] / max(r[1], 1):.1f}x the DOFs and takes {r[4] / r[3]:.1f}x the "
        f"time; graded and uniform u_fine differ by {r[5]:.2g} (relative), their errors from the reference are "
        f"{r[6]:.2g} (graded) and {r[7]:.2g} (uniform); the details differ by {r[8]:.2g}."
        for r in rows if r[5] is not None)
    return res


def _graded_figure(path, series, ref, params) -> Path:
    fig = _fig()((6.0, 4.0), params.dpi)
    ax = fig.add_subplot(1, 1, 1)
    for k, c in (("graded", "tab:green"), ("uniform", "tab:purple")):
        pts = series[k]
        ax.loglog([p[0] for p in pts], [p[1] for p in pts], "o", color=c, ms=7, label=k)
        for p in pts:
            ax.annotate(f"{p[2]}, {p[3]} DOFs", (p[0], p[1]), fontsize=7, xytext=(4, 4), textcoords="offset points")
    for pg, pu in zip(series["graded"], series["uniform"]):
        ax.annotate("", (pu[0], pu[1]), (pg[0], pg[1]), arrowprops=dict(arrowstyle="->", color="gray", lw=0.8))
    ax.set_xlabel("fine solve wall time [s]")
    ax.set_ylabel(f"u_fine stamp error vs {ref.label} (rel.)")
    ax.set_title("graded vs uniform fine mesh (arrow: same fine size)", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return _save(fig, path)


# -- the example set (orders, resolution, examples) -------------------------------------


def _example_set(params, ctx, state):
    """The example set at the largest orders and G = resolution_max (acquired once)."""
    if "examples" in state:
        return state["examples"]
    base = state["base"]
    lo, hi, _ = top_face(base)
    rng = np.random.default_rng(params.seed)
    xy = grid_points(lo, hi, params.grid, params.jitter, rng)
    n_rho, n_u = max(params.site_orders), max(params.deformation_orders)
    ctx.log(f"  example set: {len(xy)} contacts x {len(params.example_depths)} depths, N_rho {n_rho}, N_u {n_u}, "
            f"G {params.resolution_max} (load {_load()})")
    acq = acquire_examples(
        base, ctx.out_dir / "examples", xy, params.example_depths,
        changes={"mesh.coarse_size": params.coarse_size, "mesh.fine_size": params.fine_size,
                 "mesh.degree": params.degree, "stamp.resolution": params.resolution_max,
                 "descriptors.site_order": n_rho, "descriptors.deformation_order": n_u},
        header=f"Written by the tradeoffs experiment (example set) from {params.scene} with overrides.", log=ctx.log,
        progress=ctx.verbose)
    if acq.examples.n < 3:
        raise RuntimeError(f"tradeoffs: only {acq.examples.n} usable examples in the example set; expected >= 3")
    from ddenrich.database import ExampleDatabase

    with ExampleDatabase.open(acq.database, "r") as db:
        acq.record = db.object(acq.cfg.scene.name)
    state["examples"] = acq
    return acq


def _truncated(ex, n_rho: int, n_u: int, G: int | None = None):
    """The example set with descriptors truncated to the orders and stamps subsampled to G."""
    from ddenrich.runtime import ExampleSet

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
    from ddenrich.runtime import KernelWidths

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

    from ddenrich.runtime import Enricher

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


@register_study("orders", "Hermite orders N_rho and N_u: cube segmentation purity, LOO error, run-time cost")
def study_orders(params: TradeoffsParams, ctx: Context, state: dict) -> StudyResult:
    import sklearn.cluster  # noqa: F401  (load its OpenMP runtime first, so threadpoolctl limits it)
    from threadpoolctl import threadpool_limits

    from ddenrich.descriptors import DescriptorWarning, site_descriptor

    from ..config import load_scene
    from ..sites import segment_sites
    from .segmentation import coarse_scene, cube_classes, override_scene, purity

    res = StudyResult()
    # segmentation quality on the cube
    from sklearn.metrics import normalized_mutual_info_score

    cube = load_scene(ctx.resolve(params.cube_scene))
    seg_rows = []
    seg = {}
    for n_rho in params.site_orders:
        cfg = override_scene(cube, regions=params.cube_regions, coarse_size=params.cube_coarse_size, site_order=n_rho)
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
                sg = segment_sites(scene.points, scene.volumes, surf.points, surf.normals, cfg.descriptors, cfg.sites,
                                   scene.density)
                t_seg = time.perf_counter() - t0
        lo, hi = scene.nodes.min(axis=0), scene.nodes.max(axis=0)
        classes = cube_classes(surf.points, lo, hi, params.class_radius * h)
        pur = purity(sg.labels, classes)
        nmi = float(normalized_mutual_info_score(classes, sg.labels))
        seg[n_rho] = (pur, nmi, t_site / len(surf.points))
        seg_rows.append([n_rho, sg.vectors.shape[1], len(surf.points), pur, nmi, 1e6 * t_site / len(surf.points),
                         t_seg])
        res.metrics[f"cube_purity_Nrho{n_rho}"] = pur
        ctx.log(f"    cube N_rho {n_rho}: purity {pur:.3f}, NMI {nmi:.3f}, site descriptor "
                f"{1e6 * t_site / len(surf.points):.0f} us/vertex")
    res.tables["orders_segmentation"] = Table(
        ["N_rho", "D_rho", "surface vertices", "cube purity", "NMI", "site descriptor us/vertex", "segment_sites s"],
        seg_rows, caption=(f"k-means (k = {params.cube_regions}) on the cube ({params.cube_scene}, coarse size "
                           f"{params.cube_coarse_size:g}) scored against corner/edge/face classes (within "
                           f"{params.class_radius:g} h), as in the segmentation experiment; the site descriptor's "
                           f"batch cost per surface vertex (reference implementation, load {_load()})."))

    # LOO error of the truncated descriptors
    acq = _example_set(params, ctx, state)
    G = params.loo_resolution
    loo = np.full((len(params.site_orders), len(params.deformation_orders)), np.nan)
    with threadpool_limits(limits=1, user_api="blas"):
        for a, n_rho in enumerate(params.site_orders):
            for b, n_u in enumerate(params.deformation_orders):
                loo[a, b] = _fit(params, _truncated(acq.examples, n_rho, n_u, G), top_k=None).loo_error_
    ref = detail_rms(_truncated(acq.examples, 0, 1, G))
    res.tables["orders_loo"] = Table(
        ["N_rho \\ N_u"] + [f"N_u {n}" for n in params.deformation_orders],
        [[n_rho] + [float(v / ref) for v in loo[a]] for a, n_rho in enumerate(params.site_orders)],
        caption=(f"LOO RMS error at the LOO-optimal widths ({params.metric}, {params.blend}) relative to the examples' "
                 f"RMS detail ({ref:.3g}), {acq.examples.n} examples, G = {G}; descriptors truncated from the "
                 f"acquisition's N_rho = {max(params.site_orders)}, N_u = {max(params.deformation_orders)}."))
    # run-time costs along the two 1-D sweeps
    n_rho0 = 3 if 3 in params.site_orders else params.site_orders[-1]
    n_u0 = 2 if 2 in params.deformation_orders else params.deformation_orders[0]
    sweep = [(n, n_u0) for n in params.site_orders] + [(n_rho0, n) for n in params.deformation_orders if n != n_u0]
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
                 f"BoundEnricher.enrich frame on the coarse pillow ({len(acq.record.surface_points)} surface vertices; "
                 f"a synthetic dent), and bind (site descriptors of every surface vertex). One BLAS thread; load "
                 f"{_load()}."))
    res.speed = {"x": "frame time [s]", "y": "LOO error (rel.)", "series": series, "logx": True, "logy": False,
                 "title": "orders N_rho / N_u"}
    res.figures["orders"] = _orders_figure(ctx.path("orders.png"), params, seg, loo / ref, cost_rows)
    pur = {n: seg[n][0] for n in seg}
    best = min(((a, b) for a in range(loo.shape[0]) for b in range(loo.shape[1])), key=lambda ab: loo[ab])
    res.metrics["best_orders"] = f"{params.site_orders[best[0]]}/{params.deformation_orders[best[1]]}"
    res.text = (f"Cube purity by N_rho: " + ", ".join(f"{n}: {p:.2f}" for n, p in pur.items()) +
                f". LOO error (relative) is smallest at N_rho/N_u = {res.metrics['best_orders']} "
                f"({loo[best] / ref:.3f}); at the defaults 3/2 it is "
                f"{res.metrics.get('loo_relative_3_2', float('nan')):.3f}.")
    return res


def _orders_figure(path, params, seg, loo_rel, cost_rows) -> Path:
    fig = _fig()((14.0, 3.9), params.dpi)
    ax1, ax2, ax3 = (fig.add_subplot(1, 3, k) for k in (1, 2, 3))
    ns = list(seg)
    ax1.plot([1e6 * seg[n][2] for n in ns], [seg[n][0] for n in ns], "o-", color="tab:blue", label="purity")
    ax1.plot([1e6 * seg[n][2] for n in ns], [seg[n][1] for n in ns], "s--", color="tab:orange", label="NMI")
    for n in ns:
        ax1.annotate(f"N_rho {n}", (1e6 * seg[n][2], seg[n][0]), fontsize=7, xytext=(3, -10), textcoords="offset points")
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
            ax3.annotate(f"{r[0]}/{r[1]}", (r[5], r[2]), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax3.set_xlabel("enriched frame [us] (one contact)")
    ax3.set_ylabel("LOO error / RMS detail")
    ax3.set_title("speed vs accuracy: orders N_rho/N_u", fontsize=9)
    ax3.grid(alpha=0.3)
    ax3.legend(fontsize=8)
    return _save(fig, path)


@register_study("resolution", "stamp resolution G: stamp accuracy against the finest G, run-time blend cost")
def study_resolution(params: TradeoffsParams, ctx: Context, state: dict) -> StudyResult:
    from threadpoolctl import threadpool_limits

    from ddenrich.runtime import sample_stamp, stamp_coordinates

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
        rows.append([G, 2 * R / (G - 1), err, c["loo"], c["stamp_us"], c["frame_us"], G * G * 3 * 8 * ex.n / 2**20])
        if G < Gm:  # G_max against itself is exact by construction
            series["G"].append((1e-6 * c["frame_us"], err, f"{G}"))
        res.metrics[f"error_G{G}"] = err
        res.metrics[f"frame_us_G{G}"] = c["frame_us"]
        ctx.log(f"    G {G}: lookup error {err:.3g}, stamp blend {c['stamp_us']:.0f} us, frame {c['frame_us']:.0f} us")
    res.tables["resolution"] = Table(
        ["G", "node spacing", "lookup error vs G_max (rel.)", "LOO error", "stamp blend us", "frame us",
         "model stamps MiB"], rows,
        caption=(f"Stamps of the {ex.n} examples at G (every k-th node of the G_max = {Gm} stamps: exact), looked up "
                 f"bilinearly (mask-aware) at the G_max nodes against the G_max stamps: RMS over the covered nodes "
                 f"relative to their RMS. LOO error at G (absolute, {acq.cfg.scene.units}); Enricher.stamp and a "
                 f"whole frame (N_rho {n_rho}, N_u {n_u}, top_k 8), best of repeated samples in CPU time, one BLAS thread, load {_load()}."))
    res.speed = {"x": "frame time [s]", "y": "stamp lookup error vs G_max (rel.)", "series": series,
                 "logx": True, "logy": True, "title": "stamp resolution G"}
    res.figures["resolution"] = _resolution_figure(ctx.path("resolution.png"), params, rows, Gm)
    fin = [r for r in rows if r[0] < Gm]
    if len(fin) >= 2:
        g = np.log([r[0] - 1 for r in fin])
        e = np.log([max(r[2], 1e-16) for r in fin])
        res.metrics["lookup_error_order"] = float(-np.polyfit(g, e, 1)[0])
    res.text = ("Lookup error against G_max: " + ", ".join(f"G {r[0]}: {r[2]:.2g}" for r in rows if r[0] < Gm) +
                (f" (order {res.metrics['lookup_error_order']:.2f} in the node spacing)" if "lookup_error_order" in res.metrics else "") +
                "; frame cost " + ", ".join(f"G {r[0]}: {r[5]:.0f} us" for r in rows) + ".")
    return res


def _resolution_figure(path, params, rows, Gm) -> Path:
    fig = _fig()((10.0, 3.8), params.dpi)
    ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    fin = [r for r in rows if r[0] < Gm]
    ax1.loglog([r[0] for r in fin], [r[2] for r in fin], "o-", color="tab:blue", label="lookup error vs G_max")
    ax1.set_xlabel("stamp resolution G")
    ax1.set_ylabel("relative RMS error")
    ax1.set_title(f"stamp accuracy against G_max = {Gm}", fontsize=9)
    ax1.grid(alpha=0.3, which="both")
    ax1.legend(fontsize=8)
    ax2.loglog([r[5] for r in fin], [r[2] for r in fin], "o-", color="tab:red", label="whole frame")
    ax2.loglog([r[4] for r in fin], [r[2] for r in fin], "s--", color="tab:orange", label="Enricher.stamp (blend)")
    for r in fin:
        ax2.annotate(f"G {r[0]}", (r[5], r[2]), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax2.set_xlabel("run-time cost [us]")
    ax2.set_ylabel("lookup error vs G_max (rel.)")
    ax2.set_title("speed vs accuracy: stamp resolution", fontsize=9)
    ax2.grid(alpha=0.3, which="both")
    ax2.legend(fontsize=8)
    return _save(fig, path)


@register_study("examples", "number of examples N: LOO error against acquisition and run-time cost")
def study_examples(params: TradeoffsParams, ctx: Context, state: dict) -> StudyResult:
    from threadpoolctl import threadpool_limits

    from ddenrich.runtime import BlendModel, Enricher, ExampleSet

    acq = _example_set(params, ctx, state)
    n_rho, n_u = (3 if 3 in params.site_orders else max(params.site_orders)), \
                 (2 if 2 in params.deformation_orders else max(params.deformation_orders))
    ex = _truncated(acq.examples, n_rho, n_u, params.loo_resolution)
    rng = np.random.default_rng(params.seed + 1)
    subsets = draw_subsets(ex.n, default_sizes(ex.n, 12), params.draws, rng)
    fit = {"grid": params.fit_grid}
    with threadpool_limits(limits=1, user_api="blas"):
        curve = loo_curve(ex, subsets, metric=params.metric, blend=params.blend, fit=fit)
    ref = detail_rms(ex)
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
            sub = ExampleSet.from_arrays(site, deform, ex.stamps[idx], ex.masks[idx], stamp_radius=ex.stamp_radius,
                                         h=ex.h, site_order=n_rho, deformation_order=n_u, descriptor=ex.descriptor)
            model = BlendModel.fit(sub, 0.05, 0.3, blend=params.blend, metric=params.metric, regularization=1e-6,
                                   top_k=8)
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
                     float(e.std() / ref) if len(e) else None, N * per_example, float(np.median(curve["seconds"][i]))])
    res.tables["examples_loo"] = Table(
        ["N", "draws", "LOO error (rel., mean)", "std", "acquisition s (N x per-example solve)", "fit s (LOO search)"],
        rows, caption=(f"LOO RMS at the LOO-optimal widths ({params.metric}, {params.blend}, {params.fit_grid}^2 "
                       f"grid) on random subsets of the {ex.n}-example set, relative to its RMS detail "
                       f"({ref:.3g}); acquisition cost: N x the mean fine-solve time per example "
                       f"({per_example:.1f} s, as stored; each solve yields {len(params.example_depths)} examples). "
                       f"Load {_load()}."))
    res.tables["examples_runtime"] = Table(
        ["N", "weights us", "weights + top-8 blend us", "keys"],
        [[N, costs[N][0], costs[N][1], "real" if N <= ex.n else "synthetic (real keys + noise)"] for N in sizes_t],
        caption=(f"Run-time cost against N (D_rho {ex.site.shape[1]}, D_u {ex.deformation.shape[1]}, G "
                 f"{ex.resolution}): best of {params.repeats} samples in CPU time, one BLAS thread, load {_load()}."))
    series = {"acquisition": [(r[4], r[2], str(r[0])) for r in rows if r[2] is not None]}
    res.speed = {"x": "acquisition time [s] (N x solve per example)", "y": "LOO error (rel.)", "series": series,
                 "logx": True, "logy": False, "title": "number of examples N"}
    res.figures["examples"] = _examples_figure(ctx.path("examples.png"), params, rows, costs, ex.n)
    res.metrics.update({"loo_relative_all": rows[-1][2], "loo_relative_n2": rows[0][2],
                        "weights_us_N1000": costs.get(1000, (None,))[0], "per_example_solve_s": per_example})
    res.text = (f"LOO error (relative) {rows[0][2]:.2f} at N = {rows[0][0]} to {rows[-1][2]:.2f} at N = {rows[-1][0]}; "
                f"weights cost " + ", ".join(f"N {N}: {costs[N][0]:.0f} us" for N in sizes_t) + ".")
    return res


def _examples_figure(path, params, rows, costs, n_real) -> Path:
    fig = _fig()((10.0, 3.8), params.dpi)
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
    ax2.loglog([r[0] for r in pts], [1e6 * r[5] for r in pts], "^:", color="tab:gray", label="offline LOO fit")
    ax2.axvline(n_real, color="k", ls=":", lw=0.8)
    ax2.set_xlabel(f"N (right of the dotted line: synthetic keys)")
    ax2.set_ylabel("cost [us]")
    ax2.set_title("cost against N", fontsize=9)
    ax2.grid(alpha=0.3, which="both")
    ax2.legend(fontsize=8)
    return _save(fig, path)


# -- the experiment ---------------------------------------------------------------------


@EXPERIMENTS.register("tradeoffs", TradeoffsParams,
                      doc="speed vs accuracy of each knob: mesh size/degree, graded mesh, Hermite orders, stamp resolution, number of examples")
def run(params: TradeoffsParams, ctx: Context) -> Result:
    """Run the listed studies, collect their tables and figures, draw the overview."""
    from ..config import load_scene

    base = load_scene(ctx.resolve(params.scene))
    top_face(base)  # a box-shaped object, else a config error
    state: dict = {"base": base}
    results: dict[str, StudyResult] = {}
    load0 = os.getloadavg()
    for name in params.studies:
        ctx.log(f"[{name}] {STUDIES[name].doc} (load {_load()})")
        t0 = time.perf_counter()
        try:
            results[name] = STUDIES[name].fn(params, ctx, state)
        except ConfigError as err:
            raise ConfigError(f"experiment ({name})", str(err)) from None
        ctx.log(f"[{name}] {time.perf_counter() - t0:.0f} s: {results[name].text}")
    metrics, tables, figures = {"load_average_start": load0[0], "load_average_end": os.getloadavg()[0]}, {}, {}
    for name, r in results.items():
        metrics.update({f"{name}_{k}": v for k, v in r.metrics.items()})
        tables.update(r.tables)
        figures.update(r.figures)
    if results:
        figures["overview"] = _overview(ctx.path("overview.png"), results, params.dpi)
    summary = "\n\n".join(f"**{name}.** {r.text}" for name, r in results.items())
    summary += (f"\n\nTimings on a shared 2-core machine (load average {load0[0]:.1f} at the start, "
                f"{metrics['load_average_end']:.1f} at the end): compare them within one table, not across runs."
                f"\n\n{INTERPRETATION}")
    return Result(metrics=metrics, tables=tables, figures=figures, summary=summary)


def _overview(path, results, dpi) -> Path:
    panels = [(n, r.speed) for n, r in results.items() if r.speed]
    fig = _fig()((4.0 * max(len(panels), 1), 3.6), dpi)
    palette = ["tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange"]
    for k, (name, sp) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1)
        for j, (sname, pts) in enumerate(sp["series"].items()):
            pts = [p for p in pts if p[0] is not None and p[1] is not None and np.isfinite(p[1])]
            if not pts:
                continue
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", ms=3, color=palette[j % len(palette)], label=sname)
            for p in pts:
                ax.annotate(str(p[2]), (p[0], p[1]), fontsize=6, xytext=(2, 2), textcoords="offset points")
        if sp.get("logx"):
            ax.set_xscale("log")
        if sp.get("logy"):
            ax.set_yscale("log")
        ax.set_xlabel(sp["x"], fontsize=8)
        ax.set_ylabel(sp["y"], fontsize=8)
        ax.set_title(sp.get("title", name), fontsize=9)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle("Speed vs accuracy of each knob (down and left is better)", fontsize=10)
    return _save(fig, path)


#: The hand-written reading of the results (written after the committed run).
INTERPRETATION = """\
**Reading.** *The detail now converges with the fine mesh.* This run uses the tool
constraint for the coarse counterpart (the default since this run). Against the P2 0.012
reference, the detail error falls from 0.80 (P1 at 0.02) through 0.38, 0.24, 0.19 and 0.15
to 0.13 (P1 at 0.004). It tracks u_fine's error (0.60 down to 0.088), and P2 reaches 0.14
at 0.02 and 0.074 at 0.015. In the previous run, with the patch rule, the detail error
stalled at 0.5-0.67 for every P1 size below 0.01, while u_fine converged just as it does
here. The patch's coarse node set followed the fine mesh, and so did u_coarse.

The force converges more slowly in P1 (0.23 at 0.004, the stiff skin and nu = 0.45); P2
gets it to 2-6 %. For the default job's budget, P1 at 0.007-0.01 (about 10 s a press here)
puts the detail within 0.19-0.24 of the reference (the default pillow uses P1 at 0.006).
Halving that error costs 4-7x the time (P1 at 0.004, or P2 at 0.02).

*Grading costs no accuracy.* At the same finest size the graded mesh has 1.8-2.8x fewer
DOFs and solves 1.3-2.7x faster. Graded and uniform u_fine differ by 0.075-0.085 and their
details by 0.11-0.13, and both are equally far from the reference (0.29 against 0.31;
0.25 against 0.26). With the patch rule the two details differed by 0.53-0.83.

*Orders.* On the cube, segmentation purity is 0.88 with N_rho = 0 and 0.94 from N_rho = 1 on
(the first moment separates faces, edges and corners; higher orders add nothing there).
For the pillow's leave-one-out error, N_u matters and N_rho does not. N_u = 3 gives
0.43-0.44 at every N_rho, against 0.54 with N_u = 2 (the default) and 0.56 with N_u = 1;
the frame costs 793 us against 656 us (+21 %). Presses on a flat top look alike in site
space, so N_rho carries little here; on objects with varied sites the site term is what
picks examples. `descriptors.deformation_order = 3` is worth its cost on the pillow. It is
not the default, because the committed experiments were all acquired with 2.

*Stamp resolution is cheap.* The lookup error falls with order 1.39 in the node spacing
(G = 25: 2.5 %, G = 49: 0.8 %), and the frame cost hardly depends on G (0.60-0.65 ms): the
per-frame cost is the deformation descriptor, not the lookup. *Examples:* on a 3 x 3 grid x
3 depths the leave-one-out error falls only from 0.59 (N = 2) to 0.54 (N = 27); the
weights cost 13 us up to N = 300 and 26 us at 1000. Solve times are wall clock on a
shared machine (load 1.2-2.1): differences under about 2x between neighbouring rows are
noise.
"""
