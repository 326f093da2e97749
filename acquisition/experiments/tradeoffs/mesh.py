"""Tradeoffs studies ``mesh`` and ``graded``: the acquisition solve's fine mesh, at one contact."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ddenrich.descriptors import boundary_surface

from ..._fenics import MPI
from ..._rows import index_of_rows
from ...coarse.model import detail, solve_coarse
from ...fine.solve import solve_fine
from ...mesh.meshing import build_coarse_mesh, build_fine_mesh
from ...mesh.views import mesh_arrays
from ...sites.stamps import make_stamp
from .._acquire import press
from .._figures import figure, save
from .._geometry import on_top_face
from .._runner import Context, Table
from .._scenes import point_scene, settings_digest
from .._stats import stamp_difference
from ._studies import STUDIES, StudyResult, TradeoffsParams, load_average

__all__ = ["Solve", "common_frame", "study_mesh", "study_graded"]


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

    The steps of :func:`ddenrich.acquisition.pipeline.run.run_task`: the scene's coarse mesh, the
    contact snapped to its nearest coarse surface vertex (as the pipeline snaps
    ``sites.points``), the graded (or uniform) fine mesh there, ``solve_fine``,
    ``solve_coarse`` and ``detail``; then the fine displacement, the detail and the coarse
    displacement at the fine surface vertices are rasterised in one common frame. The
    result is cached in ``<output>/solves/<label>/solve.npz`` with the scene's settings (a
    rerun with the same settings solves nothing and reports the stored times).
    """
    key = (round(size, 9), degree, uniform)
    cache = state.setdefault("solves", {})
    if key in cache:
        return cache[key]
    label = f"{'uniform' if uniform else 'graded'}-h{size:g}-P{degree}"
    folder = ctx.out_dir / "solves" / label
    pts = on_top_face(state["base"], [params.point])
    cfg = point_scene(state["base"], folder, pts, [press(params.depths)],
                      changes={"mesh.coarse_size": params.coarse_size, "mesh.fine_size": size,
                               "mesh.degree": degree, "mesh.uniform_fine": uniform},
                      header=f"Written by the tradeoffs experiment ({label}) from {params.scene} with "
                             "overrides.")
    digest = settings_digest(cfg)
    npz, side = folder / "solve.npz", folder / "solve.json"
    if npz.is_file() and side.is_file():
        info = json.loads(side.read_text())
        if info.get("inputs") == digest:
            with np.load(npz) as f:
                stamps = {k: {float(d): (f[f"{k}_{i}"], f[f"{k}_{i}_mask"]) for i,
                              d in enumerate(info["depths"])}
                          for k in STAMP_KINDS}
                frame = f["frame"]
            stats = dict(info["stats"])
            stats["normal_force"] = {float(k): v for k, v in stats["normal_force"].items()}
            out = Solve(label=label, size=size, degree=degree, uniform=uniform, stamps=stamps, frame=frame,
                        solved_now=False, **stats)
            cache[key] = out
            ctx.log(f"  {label}: reused ({out.dofs} DOFs, solved in {out.solve_seconds:.0f} s)")
            return out
    ctx.log(f"  solve {label} (load {load_average()})")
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
    out = Solve(label=label, size=size, degree=degree, uniform=uniform, stamps=stamps, frame=B,
                solved_now=True, **stats)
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


@STUDIES.register("mesh", TradeoffsParams,
                  "fine-mesh size and element degree of the acquisition solve against the finest solve")
def study_mesh(params: TradeoffsParams, ctx: Context, state: dict) -> StudyResult:
    ref = _reference(params, ctx, state)
    runs = [_solve(params, ctx, state, float(s), int(d)) for s, d in params.mesh_variants]
    if ref.failed:
        raise RuntimeError(f"tradeoffs: the reference solve {ref.label} failed ({ref.reason}); choose "
                           "another mesh_reference")
    rows = []
    curves = {"fine": {}, "detail": {}, "force": {}}
    res = StudyResult()
    deepest = max(ref.normal_force)
    for r in runs + [ref]:
        is_ref = r is ref
        if r.failed:
            rows.append([r.label, r.size, r.degree, r.dofs, r.cells, r.solve_seconds, r.mesh_seconds,
                         r.newton, None, None, None, "/".join(map(str, r.constrained)), None,
                         f"failed: {r.reason}"])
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
         "coarse nodes constrained (per depth)", f"F_n at {deepest:g} [N]",
         "u_fine / detail error per depth"],
        rows, caption=(f"One press at {list(params.point)} (depths "
                       f"{', '.join(f'{d:g}' for d in params.depths)}) on the graded fine mesh, coarse size "
                       f"{params.coarse_size:g}. Errors against the reference ({ref.label}): RMS difference "
                       "of the stamps of the fine surface displacement u_fine and of the detail u_fine - "
                       "u_coarse (what an example stores), all in one frame, over the nodes both cover, "
                       "relative to the reference's RMS, all depths together; force: |F_n - F_n,ref| / "
                       "F_n,ref. Coarse nodes constrained: the coarse surface nodes inside the fine contact "
                       "patch, on which the coarse counterpart takes the fine displacement (so u_coarse and "
                       "the detail depend on them). Solve s: the fine solve's wall time when it was solved "
                       f"(shared machine; load now {load_average()})."))
    res.metrics["reference"] = ref.label
    res.metrics["reference_seconds"] = ref.solve_seconds
    res.metrics["reference_dofs"] = ref.dofs
    res.metrics["pareto_fine"] = _best_per_second(curves["fine"])
    res.metrics["pareto_detail"] = _best_per_second(curves["detail"])
    res.metrics["pareto_force"] = _best_per_second(curves["force"])
    res.speed = {"x": "fine solve time [s]", "y": "u_fine stamp error vs reference (rel.)",
                 "series": curves["fine"], "logx": True, "logy": True, "title": "mesh: fine size x degree"}
    res.figures["mesh"] = _mesh_figure(ctx.path("mesh.png"), curves, ref, params)
    res.text = (f"Against the {ref.label} reference ({ref.dofs} DOFs, {ref.solve_seconds:.0f} s), errors of "
                "u_fine / detail / force: " +
                "; ".join(f"P{r.degree} {r.size:g}: "
                          + " / ".join(
                              f"{res.metrics.get(f'{k}_error_h{r.size:g}_P{r.degree}', float('nan')):.2g}"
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
    fig = figure(14.0, 3.9, params.dpi)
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
    return save(fig, path)


@STUDIES.register("graded", TradeoffsParams,
                  "the graded fine mesh against a uniform fine mesh of the same size")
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
        rows.append([f"h {s:g} P{d}", g.dofs, u.dofs, g.solve_seconds, u.solve_seconds, diff_f, eg, eu,
                     diff_d, dg, du,
                     f"{g.normal_force[dmax]:.4g} / {u.normal_force.get(dmax, float('nan')):.4g}",
                     "/".join(map(str, g.constrained)) + " | " + "/".join(map(str, u.constrained)),
                     f"DOFs x{u.dofs / max(g.dofs, 1):.1f}, time x{u.solve_seconds / g.solve_seconds:.1f}"])
        series["graded"].append((g.solve_seconds, eg, f"{s:g} P{d}", g.dofs))
        series["uniform"].append((u.solve_seconds, eu, f"{s:g} P{d}", u.dofs))
        key = f"h{s:g}_P{d}"
        res.metrics.update({f"dofs_ratio_{key}": u.dofs / max(g.dofs, 1),
                            f"time_ratio_{key}": u.solve_seconds / g.solve_seconds,
                            f"graded_vs_uniform_fine_{key}": diff_f,
                            f"graded_vs_uniform_detail_{key}": diff_d, f"graded_fine_error_{key}": eg,
                            f"uniform_fine_error_{key}": eu})
    res.tables["graded"] = Table(
        ["fine size / degree", "graded DOFs", "uniform DOFs", "graded solve s", "uniform solve s",
         "u_fine: graded vs uniform", "u_fine: graded vs ref.", "u_fine: uniform vs ref.",
         "detail: graded vs uniform", "detail: graded vs ref.", "detail: uniform vs ref.",
         "F_n graded / uniform [N]", "coarse nodes constrained graded | uniform", "uniform costs"],
        rows,
        caption=(f"Graded (fine within the stamp radius, growing to {params.coarse_size:g} over the grading "
                 "distance) against uniform (the whole object at the fine size), same contact and depths as "
                 "the mesh study; relative RMS stamp differences (of the second's RMS; reference "
                 f"{ref.label}); F_n at the deepest press (reference "
                 f"{ref.normal_force[max(ref.normal_force)]:.4g} N). Load now {load_average()}."))
    res.speed = {"x": "fine solve time [s]", "y": "u_fine stamp error vs reference (rel.)", "series": series,
                 "logx": True, "logy": True, "title": "graded vs uniform"}
    res.figures["graded"] = _graded_figure(ctx.path("graded.png"), series, ref, params)
    res.text = " ".join(
        f"At h {r[0][2:]}: the uniform mesh has {r[2] / max(r[1], 1):.1f}x the DOFs and takes "
        f"{r[4] / r[3]:.1f}x the time; graded and uniform u_fine differ by {r[5]:.2g} (relative), their "
        f"errors from the reference are {r[6]:.2g} (graded) and {r[7]:.2g} (uniform); the details differ by "
        f"{r[8]:.2g}."
        for r in rows if r[5] is not None)
    return res


def _graded_figure(path, series, ref, params) -> Path:
    fig = figure(6.0, 4.0, params.dpi)
    ax = fig.add_subplot(1, 1, 1)
    for k, c in (("graded", "tab:green"), ("uniform", "tab:purple")):
        pts = series[k]
        ax.loglog([p[0] for p in pts], [p[1] for p in pts], "o", color=c, ms=7, label=k)
        for p in pts:
            ax.annotate(f"{p[2]}, {p[3]} DOFs", (p[0], p[1]), fontsize=7, xytext=(4, 4),
                        textcoords="offset points")
    for pg, pu in zip(series["graded"], series["uniform"]):
        ax.annotate("", (pu[0], pu[1]), (pg[0], pg[1]), arrowprops=dict(arrowstyle="->", color="gray",
                                                                        lw=0.8))
    ax.set_xlabel("fine solve wall time [s]")
    ax.set_ylabel(f"u_fine stamp error vs {ref.label} (rel.)")
    ax.set_title("graded vs uniform fine mesh (arrow: same fine size)", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return save(fig, path)
