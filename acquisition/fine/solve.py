"""The fine hyperelastic contact solve: a rigid tool pressed into (and dragged over) a mesh.

Physics (rest configuration Omega, free surface Gamma, clamped support Gamma_D):

    find u with u = 0 on Gamma_D minimising (quasi-statically, step by step)
        Pi(u) = sum_layers int_Omega_l psi_l(F) dV  +  Pi_N(u)  [+ Pi_T(u)]
    F = I + grad u,  psi_l the layer's strain energy (``materials.py``),
    Pi_N the penalty on the gap to the rigid sphere, Pi_T the tied patch of a drag and,
    for Coulomb friction, a frictional residual (``contact.py``).

The tool's centre follows a :class:`~ddenrich.acquisition.scene.patterns.LoadPath`. Each stage is
traversed by adaptive load stepping (``stepping.py``): an increment of the load fraction is
tried with SNES Newton (line search ``solver.line_search``; options ``solver_options.py``),
starting from the secant extrapolation of the last two converged states; a step that does
not converge, whose state is not finite, whose solution has min det F <= 0 at a quadrature
point, or whose penetration exceeds ``PASS_THROUGH`` x the depth (the tool passed through a
mesh too coarse for it) is rejected and halved; an increment below ``solver.min_step`` ends
the stage as failed, with diagnostics, and the solve returns (it never raises on
divergence). Steps land exactly on the pattern's recorded loads (depths, drags), whose
converged states are the examples.

What makes a solve cheaper (docs/METHOD.md §11 has the measurements and defaults):

- ``solver.reuse_problem``: the discrete problem (``fine_problem.ContactProblem``: forms,
  sparsity, MUMPS analysis) is kept for the next pattern at the same point;
- ``solver.warm_start``: the converged press states at a point are kept, a press stage
  starts from the deepest one not beyond its depth (a shear's press to the depth a press
  pattern already passed costs nothing), and a press lands on the depths the point's other
  patterns start from;
- ``mesh.fine_extent``: the solve runs on the ball of the fine mesh around the contact,
  the far field prescribed on the cut by the caller (``far_field``; ``truncation.py``).

Entry points: :func:`solve_fine`, then :func:`ddenrich.acquisition.coarse.model.solve_coarse`
and :func:`ddenrich.acquisition.coarse.model.detail`.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._fenics import MPI, PETSc, dolfinx
from ..scene.config import scene_hash
from ..scene.patterns import LoadPath, Stage, build_load_path
from .fields import as_mesh_data as _as_mesh_data
from .fields import write_fields
from .problem import ContactProblem
from .records import FineSolve, RecordedStep, StepRecord
from .solver_options import reason_text as _reason_text
from .stepping import StepController
from .truncation import FineDomain, full_domain, truncated_domain

fem = dolfinx.fem

__all__ = ["solve_fine", "release_problems"]


#: The problem class (tests patch its methods under this name).
_ContactProblem = ContactProblem

_counter = itertools.count()

#: A converged step whose penetration exceeds this fraction of the current depth is
#: rejected (the tool passed through a mesh too coarse to resolve it).
PASS_THROUGH = 0.2


# -- the kept problem ----------------------------------------------------------------------


@dataclass
class _Kept:
    """The last fine problem built (``solver.reuse_problem``) and what it was built for."""

    mesh: object
    key: tuple
    frictions: frozenset
    domain: FineDomain
    problem: ContactProblem
    press_states: dict = field(default_factory=dict)  # (point, normal, radius) -> {depth: state}


_KEPT: list[_Kept] = []


def release_problems() -> None:
    """Drop the kept fine problem (its matrices and factors), e.g. before a large solve."""
    _KEPT.clear()


def _frictions(cfg, path: LoadPath) -> frozenset:
    """Tangential laws of this path and, when the problem is kept, of every scene pattern."""
    laws = {s.friction for s in path.stages}
    if cfg.solver.reuse_problem:
        for p in cfg.patterns:
            laws |= {s.friction for s in build_load_path(p, cfg.tool.params, point=path.point,
                                                         normal=path.normal).stages}
    return frozenset(laws)


def _problem(mesh_data, cfg, frictions: frozenset, point,
             use_ball: bool) -> tuple[ContactProblem, FineDomain, _Kept | None]:
    """The problem for this mesh: the kept one when it fits, else a new one (kept if asked)."""
    msh = mesh_data.mesh
    extent = cfg.mesh.fine_extent if use_ball else None
    where = tuple(np.round(np.asarray(point, dtype=float), 12)) if extent is not None else None
    key = (scene_hash(cfg, "object", "mesh", "solver"), extent, where)
    if cfg.solver.reuse_problem and _KEPT:
        kept = _KEPT[0]
        if kept.mesh is msh and kept.key == key and frictions <= kept.frictions:
            return kept.problem, kept.domain, kept
    _KEPT.clear()  # release the old factors before building the new ones
    domain = (truncated_domain(mesh_data, point, extent, cfg.object.support) if extent is not None
              else full_domain(mesh_data))
    cp = ContactProblem(domain.mesh_data, cfg, frictions, prefix=f"ddenrich_fine_{next(_counter)}_",
                        cut_facets=domain.cut_facets, surface=domain.surface)
    if not cfg.solver.reuse_problem:
        return cp, domain, None
    kept = _Kept(mesh=msh, key=key, frictions=frictions, domain=domain, problem=cp)
    _KEPT.append(kept)
    return cp, domain, kept


# -- warm starts -----------------------------------------------------------------------------


def _path_key(path: LoadPath) -> tuple:
    return (tuple(np.round(path.point, 12)), tuple(np.round(path.normal, 12)), round(float(path.radius), 12))


def _is_press_from_rest(stage: Stage) -> bool:
    return stage.quantity == "depth" and stage.value_start == 0.0 and stage.friction == "none"


def _landings(cfg, stage: Stage, path: LoadPath) -> list[float]:
    """Load fractions of a press stage at the depths the point's other patterns start from."""
    depths = set()
    for p in cfg.patterns:
        other = build_load_path(p, cfg.tool.params, point=path.point, normal=path.normal)
        if abs(other.radius - path.radius) > 1e-12 * path.radius:
            continue
        depths |= {s.value_end for s in other.stages if _is_press_from_rest(s)}
        depths |= {s.value(t) for s in other.stages if _is_press_from_rest(s) for t in s.records}
    return sorted(d / stage.value_end for d in depths if 0.0 < d < stage.value_end * (1 - 1e-12))


def _warm_state(kept: _Kept | None, path: LoadPath, stage: Stage):
    """Stored press states to start a press stage from: (t, state) of the deepest one not
    beyond the stage's first record (its end without records), and (t, state) of the one
    before it (the predictor's), or (None, None)."""
    if kept is None or not _is_press_from_rest(stage):
        return None, None
    limit = stage.value(stage.records[0]) if stage.records else stage.value_end
    states = sorted((ds for ds in kept.press_states.get(_path_key(path), {}).items()
                     if ds[0] <= limit * (1 + 1e-12)),
                    key=lambda ds: ds[0])
    if not states:
        return None, None
    t_of = lambda d: min(d / stage.value_end, 1.0)
    before = (t_of(states[-2][0]), states[-2][1]) if len(states) > 1 else None
    return (t_of(states[-1][0]), states[-1][1]), before


# -- the driver ------------------------------------------------------------------------------


def _step_params(path: LoadPath, stage: Stage, value: float) -> dict:
    if stage.quantity == "depth":
        return {"depth": float(value)}
    press = path.stages[stage.branch if stage.branch is not None else 0]
    k = [i for i, s in enumerate(s for s in path.stages if s.name == "drag") if s is stage][0]
    return {
        "depth": float(press.value_end),
        "drag": float(value),
        "direction": np.asarray(stage.direction).tolist(),
        "direction_index": k,
    }


class _Run:
    """The state of one :func:`solve_fine` call: records, the far field, the examples."""

    def __init__(self, cp: ContactProblem, path: LoadPath, far_field, log, rank0: bool):
        self.cp, self.path, self.far_field, self.log, self.rank0 = cp, path, far_field, log, rank0
        self.steps: list[StepRecord] = []
        self.recorded: list[RecordedStep] = []
        self.missing: list[dict] = []
        self.fields: list = []
        self.diagnostics: dict = {}

    def press_depth(self, stage: Stage, src: int, t: float) -> float:
        return stage.value(t) if stage.quantity == "depth" else self.path.stages[src].value_end

    def impose_far_field(self, centre, depth: float) -> None:
        """u on the cut of a truncated domain: the far field at this tool state."""
        if self.cp.truncated:
            self.cp.set_far_field(self.far_field(self.cp.cut_points, self.path, centre, depth))

    def measure(self, rec: StepRecord, depth_now: float):
        """Penetration, force, pass-through check of a converged step; returns the gaps."""
        cp = self.cp
        gaps = cp.facet_gaps()
        rec.penetration = cp.penetration(gaps)
        rec.force = cp.force()
        rec.normal_force = float(-rec.force @ self.path.normal)
        if rec.penetration > PASS_THROUGH * depth_now:
            # the surface wrapped around the tool between quadrature points (a mesh too
            # coarse for the tool): not a solution of the contact problem
            rec.converged = False
            rec.reason = f"penetration {rec.penetration:.3g} > {PASS_THROUGH:g} x depth"
        return gaps

    def surface_displacement(self, u_copy, centre, depth: float) -> np.ndarray:
        """u at the fine surface vertices: the solution, and the far field outside a ball."""
        cp = self.cp
        u_s = cp.surface_displacement(u_copy)
        if not cp.s_covered.all():
            out = ~cp.s_covered
            u_s[out] = self.far_field(cp.s_points[out], self.path, centre, depth)
        return u_s

    def record(self, si: int, stage: Stage, rec: StepRecord, gaps, centre, depth: float) -> None:
        cp = self.cp
        u_copy = cp.copy_displacement()
        self.recorded.append(RecordedStep(
            stage=si, quantity=stage.quantity, value=rec.value,
            params=_step_params(self.path, stage, rec.value), centre=centre.copy(),
            displacement=self.surface_displacement(u_copy, centre, depth),
            contact=cp.contact_vertices(cp.contact_facets(gaps)), force=rec.force,
            normal_force=rec.normal_force, penetration=rec.penetration, min_det_F=rec.min_det_F,
            step=len(self.steps) - 1,
        ))
        self.fields.append(u_copy)

    def mark_missing(self, si: int, stage: Stage, fractions) -> None:
        for t_rec in fractions:
            v = stage.value(t_rec)
            self.missing.append({"stage": si, "quantity": stage.quantity, "value": v,
                                 "params": _step_params(self.path, stage, v)})

    def say(self, stage: Stage, rec: StepRecord, t_try: float) -> None:
        if self.log is not None and self.rank0:
            self.log(
                f"  {stage.name} {stage.quantity}={rec.value:.5g} (t={t_try:.4f}, dt={rec.increment:.4f}): "
                f"{rec.reason}, {rec.iterations} its ({rec.linear_iterations} linear), {rec.time:.2f} s, det "
                f"F {rec.min_det_F:.3f}, residuals "
                + " ".join(f"{r:.1e}" for r in rec.residuals)
            )


def _start_stage(run: _Run, cfg, si: int, stage: Stage, start_state) -> None:
    """Reset the tangential terms of a stage that starts from ``start_state``."""
    cp = run.cp
    cp.restore(start_state)
    if cp.has_tied:
        cp.chi.x.array[:] = 0.0
        if stage.friction == "tied":
            cp.u_ref.x.array[:] = cp.displacement().x.array
            cp.c_ref.value[:] = stage.start
            cp.set_patch(stage.start)
    if cp.has_coulomb:
        cp.mu.value = stage.mu if stage.friction == "coulomb" else 0.0
        cp.eps.value = stage.slip * cfg.mesh.fine_size
        cp.u_n.x.array[:] = cp.displacement().x.array
        cp.c_n.value[:] = stage.start


def _record_stored(run: _Run, cfg, si: int, src: int, stage: Stage, t: float) -> None:
    """Record the current (stored, converged) state as the example at load fraction t."""
    cp = run.cp
    centre = stage.centre(t)
    depth = run.press_depth(stage, src, t)
    cp.c.value[:] = centre
    t0 = time.perf_counter()
    rec = StepRecord(stage=si, stage_name=stage.name, quantity=stage.quantity, t=t, value=stage.value(t),
                     increment=0.0, centre=centre.copy(), converged=True, reason="stored state (warm start)",
                     iterations=0, residuals=[], time=0.0, min_det_F=cp.min_det_F())
    gaps = run.measure(rec, depth)
    rec.time = time.perf_counter() - t0
    run.steps.append(rec)
    run.say(stage, rec, t)
    run.record(si, stage, rec, gaps, centre, depth)


def _run_stage(run: _Run, cfg, si: int, src: int, stage: Stage, kept: _Kept | None) -> bool:
    """Step one stage to t = 1; True when it got there (the state is then the stage's end)."""
    cp, s, msh = run.cp, cfg.solver, run.cp.msh
    warm, prev = _warm_state(kept, run.path, stage) if s.warm_start else (None, None)
    # prev: (t, state) of the converged step before the current one (the predictor's)
    t = 0.0
    pending = list(stage.records)
    if warm is not None:
        t = warm[0]
        cp.restore(warm[1])
        if pending and abs(pending[0] - t) < 1e-12:  # a stored state is this record's solution
            pending.pop(0)
            _record_stored(run, cfg, si, src, stage, t)
    landings = _landings(cfg, stage, run.path) if s.warm_start and _is_press_from_rest(stage) else []
    store = (kept.press_states.setdefault(_path_key(run.path), {})
             if (kept is not None and s.warm_start and _is_press_from_rest(stage)) else None)
    stepper = StepController(s, cfg.mesh.fine_size, abs(stage.value_end - stage.value_start),
                             list(pending) + landings, start=t)
    last_det = 1.0
    while not stepper.done:
        t_try = stepper.propose()
        inc = t_try - t
        state = cp.save()
        if prev is not None and t - prev[0] > 1e-12:
            # secant predictor: extrapolate the last two converged states to t_try
            cp.restore(state + (inc / (t - prev[0])) * (state - prev[1]))
        centre = stage.centre(t_try)
        depth_now = run.press_depth(stage, src, t_try)
        cp.c.value[:] = centre
        run.impose_far_field(centre, depth_now)
        t0 = time.perf_counter()
        reason, its, hist, lin = cp.newton()
        finite = bool(msh.comm.allreduce(bool(np.all(np.isfinite(cp.w.x.array))), op=MPI.LAND))
        converged = reason > 0 and finite
        det = cp.min_det_F() if finite else float("nan")
        text = _reason_text(reason)
        if converged and not det > 0:
            converged, text = False, "det F <= 0"
        rec = StepRecord(stage=si, stage_name=stage.name, quantity=stage.quantity, t=t_try,
                         value=stage.value(t_try), increment=inc, centre=centre.copy(), converged=converged,
                         reason=text, iterations=its, residuals=hist, time=0.0, linear_iterations=lin,
                         min_det_F=det)
        gaps = run.measure(rec, depth_now) if converged else None
        converged = rec.converged
        rec.time = time.perf_counter() - t0
        run.steps.append(rec)
        run.say(stage, rec, t_try)
        if converged:
            prev = (t, state)
            t = t_try
            last_det = det
            stepper.accept(t_try, its)
            if cp.has_coulomb and stage.friction == "coulomb":
                cp.u_n.x.array[:] = cp.displacement().x.array
                cp.c_n.value[:] = centre
            if store is not None:
                store[round(stage.value(t), 12)] = cp.save()
            if pending and abs(t - pending[0]) < 1e-12:
                pending.pop(0)
                run.record(si, stage, rec, gaps, centre, depth_now)
        else:
            cp.restore(state)
            if not stepper.reject(t_try):
                run.diagnostics = {
                    "stage": si, "stage_name": stage.name, "quantity": stage.quantity,
                    "last_converged_load": stage.value(t), "last_converged_t": t,
                    "attempted_load": stage.value(t_try), "increment": inc, "reason": text, "residuals": hist,
                    "min_det_F": det, "last_converged_min_det_F": last_det,
                }
                run.mark_missing(si, stage, pending)
                return False
    return True


def solve_fine(mesh_data, cfg, pattern, point, normal, axis=None, *, comm=None, paraview_dir=None, log=None,
               far_field=None) -> FineSolve:
    """High-resolution hyperelastic contact solve of one pattern at one acquisition point.

    Parameters
    ----------
    mesh_data : dolfinx.io.gmsh.MeshData or dolfinx.mesh.Mesh
        The fine mesh (``.mesh``; ``.cell_tags``/``.physical_groups`` name the layers,
        ``.facet_tags`` may hold the support group). Its communicator is used.
    cfg : SceneConfig
        Uses ``object`` (materials, layers, support), ``mesh.fine_size``,
        ``mesh.degree`` and ``mesh.fine_extent``, ``tool``, ``solver``; with
        ``solver.reuse_problem`` / ``warm_start``, ``patterns`` (the point's other patterns).
    pattern : PatternConfig
        One ``[[patterns]]`` entry (kind + params).
    point, normal : array of shape (3,)
        Acquisition point on the surface (rest configuration, length) and the outward
        surface normal there.
    axis : array of shape (3,), optional
        In-plane axis b_x from which shear directions are counted.
    comm : MPI communicator, optional
        Must be the mesh's (checked); default the mesh's.
    paraview_dir : path, optional
        Write ``fine_<pattern>.xdmf`` (displacement interpolated to P1, one time per
        recorded step) there.
    log : callable, optional
        Called with one line per attempted step (rank 0 only).
    far_field : callable, optional
        ``far_field(points, path, centre, depth) -> (M, 3)``: the displacement at rest
        positions ``points`` ((M, 3), the same on every rank; collective) when the tool of
        ``path`` has centre ``centre`` after a press to ``depth`` (e.g.
        :func:`ddenrich.acquisition.pipeline.task.coarse_far_field`). With
        ``mesh.fine_extent`` set, the solve runs on the ball of that radius and the far
        field is prescribed on its cut; without a far field the whole mesh is solved.

    Returns
    -------
    FineSolve
        Never raises on divergence: a stage that reaches ``solver.min_step`` ends the
        solve with status "failed" and diagnostics.
    """
    t_start = time.perf_counter()
    mesh_data = _as_mesh_data(mesh_data)
    msh = mesh_data.mesh
    if comm is not None and MPI.Comm.Compare(comm, msh.comm) not in (MPI.IDENT, MPI.CONGRUENT):
        raise ValueError("comm: expected the fine mesh's communicator")
    path = build_load_path(pattern, cfg.tool.params, point=point, normal=normal, axis=axis)
    cp, domain, kept = _problem(mesh_data, cfg, _frictions(cfg, path), path.point,
                                use_ball=cfg.mesh.fine_extent is not None and far_field is not None)
    cp.use_path(path)
    run = _Run(cp, path, far_field, log, msh.comm.rank == 0)
    stage_log = PETSc.Log.Stage("ddenrich fine solve")
    stage_log.push()
    try:
        end_states: dict[int, np.ndarray] = {}
        stage_ok: dict[int, bool] = {}
        zero = cp.save()
        zero[:] = 0.0
        for si, stage in enumerate(path.stages):
            src = si - 1 if stage.branch is None else stage.branch
            if si > 0 and not stage_ok.get(src, False):
                run.mark_missing(si, stage, stage.records)
                stage_ok[si] = False
                continue
            _start_stage(run, cfg, si, stage, end_states[src] if si > 0 else zero)
            stage_ok[si] = _run_stage(run, cfg, si, src, stage, kept)
            if stage_ok[si]:
                end_states[si] = cp.save()
    finally:
        stage_log.pop()

    result = FineSolve(
        status="ok" if not run.missing else "failed", pattern=pattern.kind, path=path, steps=run.steps,
        recorded=run.recorded, missing=run.missing, surface_nodes=cp.s_nodes, surface_vertices=cp.s_rows,
        surface_points=cp.s_points, dofs=cp.dofs, diagnostics=run.diagnostics, wall_time=0.0,
        penalty=cp.k_value, formulation=cfg.solver.formulation, degree=cp.degree, fields=run.fields,
        fine_extent=domain.radius, solved_cells=domain.cells,
    )
    if paraview_dir is not None and run.fields:
        write_fields(cp.msh, run.fields, Path(paraview_dir) / f"fine_{pattern.kind}.xdmf", name="u")
    result.wall_time = time.perf_counter() - t_start
    return result
