"""One acquisition task: a fine contact solve, its coarse counterpart, and the examples.

A task is one interaction pattern at one contact point. It runs in two halves:

1. :func:`solve_task_fine` -- the fine mesh around the point and the fine hyperelastic
   contact solve. What the examples need of it is a :class:`FineResult`: the fine surface
   (points, triangles, normals) and, per recorded load step, the fine displacement there
   and the tool's position. It depends only on the physics (object, mesh, solver, tool,
   pattern, point), so it is cached under ``<output>/fine/`` (:func:`fine_cache_path`):
   changing the coarse coupling or the stamps re-derives the examples without a new
   fine solve.
2. :func:`coarse_counterparts` and :func:`build_examples` -- the coarse state of every
   recorded step under the scene's coupling (``coarse.coupling``, the contract of
   :mod:`ddenrich.runtime`'s couplings), the descriptors, the frame and the stamp.

:func:`run_task` does both (what ``ddenrich acquire`` calls per task).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from ddenrich.database import Example, to_jsonable
from ddenrich.descriptors import (
    boundary_surface,
    deformation_descriptor,
    site_descriptor,
    stamping_frame,
)
from ddenrich.runtime import CoarseConstraints, Coupling, closest_on_triangles

from .._rows import index_of_rows
from ..coarse.model import CoarseModel
from ..coarse.rules import patch_nodes, scene_coupling
from ..fine.fields import eval_at_points
from ..fine.solve import solve_fine
from ..mesh.meshing import build_fine_mesh
from ..mesh.views import mesh_arrays
from ..scene._schema import to_dict
from ..scene.config import SceneConfig, scene_hash
from ..sites.stamps import make_stamp

__all__ = ["Task", "FineResult", "CoarseState", "example_keys", "solve_task_fine", "coarse_counterparts",
           "build_examples", "run_task", "fine_cache_path", "vertex_to_quadrature", "coarse_far_field",
           "FINE_INPUTS"]

#: Scene sections a fine solve depends on (with the task's pattern, point and normal).
FINE_INPUTS = ("object", "mesh", "solver", "tool")


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def example_keys(object_name: str, vertex: int, pattern_index: int, pattern,
                 offset: int = 0) -> list[tuple[str, dict]]:
    """The examples a (point, pattern) task produces: (key, load) in the solver's order.

    Keys are deterministic and name the acquisition point by its coarse surface vertex, so a
    changed segmentation (other sites, other site numbers) never mistakes one point's
    examples for another's: e.g. ``pillow/v00231/p0-press/d0.01`` or
    ``pillow/v00231/p1-shear/k1/s0.02`` (p: the pattern's index in the config, k: the drag
    direction index, s: the drag). A sub-element phase of the point (``sites.offsets``,
    ``offset`` j >= 1) is ``v00231o<j>``.
    """
    point = f"v{vertex:05d}" + (f"o{offset}" if offset else "")
    base = f"{object_name}/{point}/p{pattern_index}-{pattern.kind}"
    p = pattern.params
    if pattern.kind == "shear":
        return [(f"{base}/k{k}/s{_fmt(s)}", {"direction_index": k, "drag": float(s), "depth": float(p.depth)})
                for k in range(p.directions) for s in p.drags]
    return [(f"{base}/d{_fmt(d)}", {"depth": float(d)}) for d in p.depths]


@dataclass(frozen=True)
class Task:
    """One fine solve: a pattern at an acquisition point; it yields ``keys``.

    ``point`` and ``normal`` are the contact on the coarse surface (rest configuration)
    and its outward normal; ``axis`` the in-plane direction shear directions count from.
    ``pattern`` overrides ``cfg.patterns[pattern_index]`` (held-out contacts draw their
    own loads). ``offset``: the sub-element phase of the acquisition point (``sites.offsets``;
    0 the point itself, j >= 1 its j-th offset).
    """

    index: int
    site: int
    vertex: int
    point: tuple
    normal: tuple
    axis: tuple
    pattern_index: int
    kind: str
    keys: tuple
    loads: tuple
    pattern: object = None
    offset: int = 0

    @property
    def label(self) -> str:
        """``site02/p1-press``: the site (the region's acquisition point) and the pattern
        (``site02o1/...`` at the point's first offset)."""
        phase = f"o{self.offset}" if self.offset else ""
        return f"site{self.site:02d}{phase}/p{self.pattern_index}-{self.kind}"

    def pattern_of(self, cfg: SceneConfig):
        return self.pattern if self.pattern is not None else cfg.patterns[self.pattern_index]


def vertex_to_quadrature(values: np.ndarray, tets: np.ndarray, rule: str) -> np.ndarray:
    """Vertex values (P, k) at the material quadrature points of ``rule`` (vertex: as is)."""
    if rule == "vertex":
        return values
    return values[tets].mean(axis=1)


# -- the fine half -----------------------------------------------------------------------


@dataclass
class FineResult:
    """What a task's fine solve leaves for its examples (savable: :meth:`save`, :meth:`load`).

    Attributes
    ----------
    kind : str
        The pattern kind.
    point, normal : ndarray of shape (3,)
        The contact on the coarse surface and its outward normal (the task's).
    fine_point : ndarray of shape (3,)
        ``point`` projected onto the fine surface (where the fine solve's tool starts).
    radius : float
        The tool's radius.
    surface_points, surface_normals : ndarray of shape (S, 3)
        The fine mesh's boundary surface (``descriptors.boundary_surface`` order).
    surface_triangles : ndarray of int, shape (T, 3)
    steps : list of dict
        One per recorded (converged) load step: ``params`` (the load), ``centre`` (3,),
        ``displacement`` (S, 3) at the surface points, ``contact`` (S,) bool, ``force``
        (3,), ``normal_force``, ``penetration``, ``min_det_F``, ``step``.
    at_coarse : list of ndarray of shape (F, 3), or None
        The fine displacement at the coarse model's free surface nodes per step (what
        ``coarse.coupling = "patch"`` prescribes); None when not computed.
    solver : dict
        The solve's statistics (DOFs, steps, Newton iterations, times, mesh).
    status : str
        "ok" or "failed" (see ``diagnostics``, ``summary``).
    """

    kind: str
    point: np.ndarray
    normal: np.ndarray
    fine_point: np.ndarray
    radius: float
    surface_points: np.ndarray
    surface_triangles: np.ndarray
    surface_normals: np.ndarray
    steps: list
    solver: dict
    status: str
    diagnostics: dict = field(default_factory=dict)
    summary: str = ""
    at_coarse: list | None = None

    def initial_centre(self) -> np.ndarray:
        """The tool centre at first contact, ``fine_point + R n``."""
        return self.fine_point + self.radius * self.normal

    def motion(self, i: int) -> np.ndarray:
        """The tool's displacement since first contact at recorded step ``i`` (3,)."""
        return np.asarray(self.steps[i]["centre"]) - self.initial_centre()

    # -- storage ---------------------------------------------------------------------

    def save(self, path: Path) -> None:
        """Write to ``path`` (HDF5; atomically: a temporary file renamed into place)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + f".tmp{os.getpid()}")
        with h5py.File(tmp, "w") as f:
            for name in ("point", "normal", "fine_point", "surface_points", "surface_triangles",
                         "surface_normals"):
                f.create_dataset(name, data=np.asarray(getattr(self, name)))
            meta = {"kind": self.kind, "radius": float(self.radius), "solver": self.solver,
                    "status": self.status, "diagnostics": self.diagnostics, "summary": self.summary}
            f.attrs["meta"] = json.dumps(_jsonable(meta))
            for i, st in enumerate(self.steps):
                g = f.create_group(f"step{i:03d}")
                for k in ("centre", "displacement", "contact", "force"):
                    g.create_dataset(k, data=np.asarray(st[k]))
                g.attrs["meta"] = json.dumps(_jsonable({k: st[k] for k in st if k not in ("centre",
                                                                                          "displacement",
                                                                                       "contact", "force")}))
                if self.at_coarse is not None:
                    g.create_dataset("at_coarse", data=np.asarray(self.at_coarse[i]))
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: Path) -> "FineResult":
        with h5py.File(path, "r") as f:
            meta = json.loads(f.attrs["meta"])
            arrays = {k: f[k][()] for k in ("point", "normal", "fine_point", "surface_points",
                                            "surface_triangles", "surface_normals")}
            steps, at_coarse = [], []
            for name in sorted(k for k in f if k.startswith("step")):
                g = f[name]
                st = json.loads(g.attrs["meta"])
                for k in ("centre", "displacement", "contact", "force"):
                    st[k] = g[k][()]
                steps.append(st)
                at_coarse.append(g["at_coarse"][()] if "at_coarse" in g else None)
        if any(a is None for a in at_coarse) or not at_coarse:
            at_coarse = None
        return cls(kind=meta["kind"], radius=meta["radius"], steps=steps, solver=meta["solver"],
                   status=meta["status"], diagnostics=meta["diagnostics"], summary=meta["summary"],
                   at_coarse=at_coarse, **arrays)


def fine_cache_path(cfg: SceneConfig, task: Task) -> Path:
    """``<output>/fine/<digest>.h5``: the digest of the fine physics and the task's contact and loads.

    A truncated fine domain (``mesh.fine_extent``) also depends on the coarse far field
    prescribed on its cut, so the ``coarse`` section joins the digest then.
    """
    pattern = task.pattern_of(cfg)
    sections = FINE_INPUTS + (("coarse",) if cfg.mesh.fine_extent is not None else ())

    inputs = {"scene": scene_hash(cfg, *sections), "kind": pattern.kind, "params": to_dict(pattern.params),
              "point": [float(x) for x in task.point], "normal": [float(x) for x in task.normal],
              "axis": None if task.axis is None else [float(x) for x in task.axis]}
    digest = hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()[:20]
    return cfg.output_dir / "fine" / f"{digest}.h5"


def _project_on_surface(p: np.ndarray, points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """The closest point of a triangulated surface to ``p``."""
    d2, bary = closest_on_triangles(p, points[triangles[:, 0]], points[triangles[:, 1]],
                                    points[triangles[:, 2]])
    k = int(np.argmin(d2))
    return bary[k] @ points[triangles[k]]


def solve_task_fine(task: Task, cfg: SceneConfig, comm, *, coarse_points=None, cache: bool = True,
                    log=None, far_field=None) -> FineResult | None:
    """The fine half of a task on ``comm``: mesh, solve, surface fields (rank 0 gets them).

    Parameters
    ----------
    task : Task
    cfg : SceneConfig
    comm : MPI communicator
        The group that solves this task.
    coarse_points : ndarray of shape (F, 3), optional
        The coarse free surface nodes: the fine displacement is also evaluated there
        (:attr:`FineResult.at_coarse`, for ``coarse.coupling = "patch"``).
    cache : bool
        Read / write :func:`fine_cache_path` (a cached result is used when it was made
        with the same physics and, if ``coarse_points`` are asked for, holds them; only
        results with status "ok" are written).
    far_field : callable, optional
        The coarse far field on the cut of a truncated fine domain (``mesh.fine_extent``;
        :func:`coarse_far_field`).

    Returns
    -------
    FineResult on comm rank 0, None elsewhere.
    """
    path = fine_cache_path(cfg, task)
    hit = None
    if comm.rank == 0 and cache and path.exists():
        try:
            hit = FineResult.load(path)
            if (coarse_points is not None and (hit.at_coarse is None
                                               or len(hit.at_coarse[0]) != len(coarse_points))):
                hit = None
        except (OSError, KeyError, ValueError):  # a damaged cache file is solved again
            hit = None
    if comm.bcast(hit is not None, root=0):
        return hit if comm.rank == 0 else None

    t0, c0 = time.perf_counter(), time.process_time()
    pattern = task.pattern_of(cfg)
    p = np.array(task.point, dtype=np.float64)
    n = np.array(task.normal, dtype=np.float64)
    fine_mesh = build_fine_mesh(cfg, p, comm=comm)
    f_nodes, f_tets = mesh_arrays(fine_mesh.mesh, all_ranks=True)
    surf = boundary_surface(f_nodes, f_tets)
    fine_point = _project_on_surface(p, surf.points, surf.triangles)
    pv = cfg.output_dir / "paraview" / task.label.replace("/", "-") if cfg.output.paraview else None
    fine = solve_fine(fine_mesh.data, cfg, pattern, fine_point, n,
                      None if task.axis is None else np.array(task.axis), comm=comm, paraview_dir=pv, log=log,
                      far_field=far_field)
    at_coarse = None
    if coarse_points is not None:
        at_coarse = [eval_at_points(u, np.asarray(coarse_points)) for u in fine.fields]
    if comm.rank != 0:
        return None
    to_solver = index_of_rows(np.asarray(fine.surface_points), surf.points, "fine surface")
    steps = [{"params": dict(r.params), "centre": np.asarray(r.centre, dtype=np.float64),
              "displacement": np.asarray(r.displacement)[to_solver],
              "contact": np.asarray(r.contact)[to_solver], "force": np.asarray(r.force, dtype=np.float64),
              "normal_force": float(r.normal_force), "penetration": float(r.penetration),
              "min_det_F": float(r.min_det_F), "step": int(r.step)}
             for r in fine.recorded]
    solver = {
        "status": fine.status, "dofs": int(fine.dofs), "steps": len(fine.steps),
        "accepted_steps": sum(s.converged for s in fine.steps),
        "newton_iterations": int(fine.newton_iterations), "wall_time": float(fine.wall_time),
        "max_penetration": float(fine.max_penetration), "penalty": float(fine.penalty),
        "formulation": fine.formulation, "degree": int(fine.degree),
        "fine_mesh": {"cells": fine_mesh.stats.cells, "vertices": fine_mesh.stats.vertices,
                      "h_min": fine_mesh.stats.h_min, "path": str(fine_mesh.path)},
        "history": [s.as_dict() for s in fine.steps],
        "missing": [_jsonable(m) for m in fine.missing],
        "task_time": time.perf_counter() - t0,
        # this rank's CPU seconds (a loaded machine stretches the wall time)
        "task_cpu_time": time.process_time() - c0,
    }
    result = FineResult(kind=pattern.kind, point=p, normal=n, fine_point=np.asarray(fine_point),
                        radius=fine.path.radius, surface_points=surf.points, surface_triangles=surf.triangles,
                        surface_normals=surf.normals, steps=steps, solver=solver, status=fine.status,
                        diagnostics=_jsonable(fine.diagnostics), summary=fine.summary(), at_coarse=at_coarse)
    if cache and result.status == "ok":
        # only a complete solve: a failed one is solved again on --retry-failed, and a solve
        # broken off by an interrupt (PETSc reports a failed linear solve) is not a result
        result.save(path)
    return result


# -- the coarse half ---------------------------------------------------------------------


@dataclass
class CoarseState:
    """The coarse counterpart of one recorded step.

    ``vertex_displacement`` (P, 3) at the coarse mesh vertices (``mesh_arrays`` order),
    ``surface_displacement`` (S, 3) at the fine surface points, ``constrained`` the number
    of constrained coarse nodes, ``converged``, ``reason``, ``time`` (s).
    """

    vertex_displacement: np.ndarray
    surface_displacement: np.ndarray
    constrained: int
    converged: bool
    reason: str
    time: float


def coarse_counterparts(fine: FineResult, cfg: SceneConfig, model, *, comm=None) -> list[CoarseState]:
    """The coarse state of every recorded step of ``fine`` under the scene's coupling.

    Collective on the coarse model's communicator (``fine`` must be given on every rank).
    The coupling's constraints (:func:`scene_coupling`) are computed from the contact
    point, the tool's motion (:meth:`FineResult.motion`) and the coarse model's free
    surface exactly as a run-time simulator computes them
    (``ddenrich.runtime.Coupling.constraints``) and imposed by
    :meth:`~ddenrich.acquisition.coarse.model.CoarseModel.solve_constraints` (linear model) or as
    Dirichlet values (``tool`` / ``patch`` with a nonlinear coarse model).
    """
    coupling = scene_coupling(cfg)
    surface = model.coarse_surface
    out = []
    for i, st in enumerate(fine.steps):
        if coupling is None:  # patch: the fine contact patch's coarse nodes get the fine displacement
            if fine.at_coarse is None:
                raise ValueError("coarse.coupling = 'patch' needs the fine displacement at the coarse nodes")
            chosen = patch_nodes(surface.points, fine.surface_points, np.asarray(st["contact"], bool),
                                 cfg.mesh.fine_size)
            nodes = np.flatnonzero(chosen)
            cons = CoarseConstraints(nodes, np.eye(len(nodes)), np.asarray(fine.at_coarse[i])[nodes], "patch")
        else:
            cons = coupling.constraints(fine.point, fine.motion(i), surface)
        step, u = model.solve_coupled(cons)
        out.append(CoarseState(model.vertex_values(u), eval_at_points(u, fine.surface_points),
                               int(step.constrained), bool(step.converged), step.reason, float(step.time)))
    return out


def coarse_far_field(coarse_model, cfg):
    """The far field of the coarse counterpart: ``far(points, path, centre, depth) -> (M, 3)``.

    For the tool of load path ``path`` at centre c the coarse model (``coarse.CoarseModel``)
    is solved under the scene's coupling (``coarse.scene_coupling``: the constraints a
    run-time simulator imposes for the tool's motion c - (p + R n) since first contact; the
    "tool" coupling for ``coarse.coupling = "patch"``, whose rule needs the fine solution the
    far field bounds), and its displacement is evaluated at ``points`` ((M, 3) rest
    positions, the same on every rank; collective). Solves are cached per tool state (a cut
    step asks again; the recorded steps' surface values ask at the same state).
    """
    coupling = scene_coupling(cfg) or Coupling("tool", tool_radius=float(cfg.tool.params.radius))
    surface = coarse_model.coarse_surface
    cache: dict = {}

    def far(points: np.ndarray, path, centre, depth: float) -> np.ndarray:
        c = np.asarray(centre, dtype=np.float64)
        p, n = np.asarray(path.point, dtype=np.float64), np.asarray(path.normal, dtype=np.float64)
        key = (tuple(np.round(p, 12)), tuple(np.round(n, 12)), round(float(path.radius), 12),
               tuple(np.round(c, 12)))
        if key not in cache:
            motion = c - (p + float(path.radius) * n)
            step, u = coarse_model.solve_coupled(coupling.constraints(p, motion, surface))
            if not step.converged:
                raise RuntimeError(f"far field: the coarse model did not converge at depth {depth:g} "
                                   f"({step.reason})")
            if len(cache) >= 32:
                cache.pop(next(iter(cache)))
            cache[key] = u
        return eval_at_points(cache[key], points)

    return far


def _load_of(step_params: dict, kind: str) -> tuple:
    if kind == "shear":
        return (int(step_params["direction_index"]), round(float(step_params["drag"]), 12))
    return (round(float(step_params["depth"]), 12),)


def build_examples(task: Task, fine: FineResult, coarse: list[CoarseState], cfg: SceneConfig, obj,
                   *, t0: float | None = None) -> list[Example]:
    """The examples of a task from its fine result and coarse states (one per key).

    "ok" for each converged recorded load whose coarse counterpart converged, "failed"
    (with the solver's diagnostics) for the others. Per example: the site descriptor at
    p (coarse quadrature), the deformation descriptor of the coarse state, the frame
    ``B = stamping_frame(n, site, deformation)`` and the stamp of ``stamp.kind``:
    "detail" rasterises ``d = u_fine - u_coarse``, "fine" the fine displacement itself,
    both in the co-rotated frame R B (R: the MLS rotation of the coarse state at p), so
    that the runtime's ``R_p B Psi`` gives back the stored field at the example's own state.
    """
    rec = obj.record
    pattern = task.pattern_of(cfg)
    p = np.asarray(fine.point)
    n = np.asarray(fine.normal)
    dcfg = cfg.descriptors
    site = site_descriptor(rec.points, rec.volumes, p, dcfg.window, dcfg.site_order, density=rec.density,
                           normalization=dcfg.normalization, cutoff=dcfg.cutoff)
    solver_stats = dict(fine.solver)
    solver_stats["coarse"] = {"coupling": cfg.coarse.effective_coupling, "model": cfg.coarse.model,
                              "degree": int(cfg.coarse.degree),
                              "status": "ok" if all(c.converged for c in coarse) else "failed",
                              "wall_time": float(sum(c.time for c in coarse)),
                              "constrained": [int(c.constrained) for c in coarse]}
    by_load = {_load_of(st["params"], task.kind): i for i, st in enumerate(fine.steps)}

    examples = []
    for key, load in zip(task.keys, task.loads):
        i = by_load.get(_load_of(load, task.kind))
        if i is not None and not coarse[i].converged:
            i = None  # the coarse counterpart failed: no detail for this load
        params = {**to_dict(pattern.params), **load}
        common = dict(key=key, object=rec.name, pattern=task.kind, contact_point=p, normal=n,
                      h=dcfg.window, site_order=dcfg.site_order, deformation_order=dcfg.deformation_order,
                      provenance="solved", attrs={"site": task.site, "vertex": task.vertex,
                                                  "pattern_index": task.pattern_index, "offset": task.offset})
        if i is None:
            B, rule = stamping_frame(n, site, None, threshold=dcfg.frame_threshold, return_rule=True)
            examples.append(Example(
                **common, params=params, frame=B, frame_rule=rule, site=site.in_frame(B).vector,
                deformation=None, status="failed", solver=solver_stats,
                diagnostics={**fine.diagnostics, "summary": fine.summary},
            ))
            continue
        st, cs = fine.steps[i], coarse[i]
        u_q = vertex_to_quadrature(np.asarray(cs.vertex_displacement), obj.tets, obj.rule)
        deform = deformation_descriptor(rec.points, rec.volumes, u_q, p, dcfg.window, dcfg.deformation_order,
                                        cutoff=dcfg.cutoff)
        B, rule = stamping_frame(n, site, deform, threshold=dcfg.frame_threshold, return_rule=True,
                                 mode=dcfg.frame_mode, motion=fine.motion(i))
        u_f = np.asarray(st["displacement"])
        field_ = u_f if cfg.stamp.kind == "fine" else u_f - np.asarray(cs.surface_displacement)
        # in the co-rotated frame R B (R: the MLS rotation at p), so that the runtime's
        # e = R_p B Psi gives back the field at the example's own state (docs/METHOD.md §8)
        d = field_ @ np.asarray(deform.R)
        stamp, mask = make_stamp(fine.surface_points, fine.surface_triangles, fine.surface_normals, d, p, B,
                                 cfg.stamp.radius, cfg.stamp.resolution, cfg.stamp.taper)
        detail = u_f - np.asarray(cs.surface_displacement)
        examples.append(Example(
            **common, params=params, frame=B, frame_rule=rule,
            site=site.in_frame(B).vector, deformation=deform.in_frame(B).vector,
            stamp=stamp, mask=mask, stamp_radius=cfg.stamp.radius,
            solver={**solver_stats, "step": int(st["step"]), "force": np.asarray(st["force"]).tolist(),
                    "normal_force": float(st["normal_force"]), "penetration": float(st["penetration"]),
                    "min_det_F": float(st["min_det_F"]), "tool_centre": np.asarray(st["centre"]).tolist()},
            status="ok",
            diagnostics={"det_F": float(deform.det_F), "inverted": bool(deform.inverted),
                         "detail_max": float(np.abs(detail).max()), "stamp_kind": cfg.stamp.kind,
                         "task_time": (time.perf_counter() - t0) if t0 is not None else float("nan")},
        ))
    return examples


def run_task(task: Task, cfg: SceneConfig, obj, coarse_mesh, comm, *, log=None, model=None,
             cache: bool | None = None) -> list[Example]:
    """Solve one task on ``comm`` and build its examples (returned on comm rank 0).

    ``model``: a :class:`~ddenrich.acquisition.coarse.model.CoarseModel` on ``coarse_mesh`` (built
    here when not given; pass one to reuse its factorisation across tasks). ``cache``:
    use the fine-solve cache (default ``output.fine_cache``).
    """
    t0 = time.perf_counter()
    model = model if model is not None else CoarseModel(coarse_mesh.data, cfg)
    need_nodes = cfg.coarse.effective_coupling == "patch"
    use_cache = cfg.output.fine_cache if cache is None else cache
    far_field = coarse_far_field(model, cfg) if cfg.mesh.fine_extent is not None else None
    fine = solve_task_fine(task, cfg, comm, coarse_points=model.coarse_surface.points if need_nodes else None,
                           cache=use_cache, far_field=far_field)
    fine = comm.bcast(fine, root=0)
    coarse = coarse_counterparts(fine, cfg, model)
    if comm.rank != 0:
        return []
    examples = build_examples(task, fine, coarse, cfg, obj, t0=t0)
    if log:
        log(fine.summary)
    return examples


def _jsonable(value):
    """Plain JSON types (numpy arrays and scalars converted; NaN kept, as JSON text allows)."""
    return to_jsonable(value, "fine result", allow_nan=True)
