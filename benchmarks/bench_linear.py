"""Linear solvers of one Newton step of the pillow's P2 press, on its real tangents (prints a table).

    .venv/bin/python benchmarks/bench_linear.py [--scene configs/pillow.toml] [--set section.key=value ...]
                                                [--variants NAME ...]

The press (depths 1 and 2 cm) at the top-face contact (0.05, 0.03) is solved once (P2 at
fine_size 0.006, far field at the coarse size: 126k DOFs; a kept block low-rank
factorisation, a few minutes), then two tangents of its Newton path are assembled:

- ``start``: the first Newton iterate of a step from the converged 1 cm state to 1.5 cm
  (the tool 5 mm into the surface, the contact set about to grow: the hardest system);
- ``end``: the converged 2 cm state (the last Newton iterations of a step look like it).

Each linear solver variant (:data:`VARIANTS`) solves J dx = -F on each, from zero: CPU
seconds of the set-up (factorisation or AMG hierarchy) and of the solve, Krylov iterations,
reason (PETSc's KSPConvergedReason: > 0 converged) and the true relative residual
|J dx + F| / |F|. ``kept`` variants factor or set up on the ``start`` tangent and solve the
``end`` system with it (a preconditioner kept across a load step). The tangent of the
operator is always the full J; "on P" builds the preconditioner from the Gauss-Newton part
P (J without the penalty's curvature term), "P only" solves with P as operator too.

A script that prints, not a test; CPU seconds of one process (the one-rank figures hardly
depend on the other jobs of a shared machine; the load is printed).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

GAMG = {"pc_type": "gamg", "pc_gamg_type": "agg", "pc_gamg_threshold": 0.01, "pc_gamg_agg_nsmooths": 1,
        "mg_levels_ksp_type": "chebyshev", "mg_levels_pc_type": "sor", "mg_levels_ksp_max_it": 3}
GMRES = {"ksp_type": "gmres", "ksp_gmres_restart": 200, "ksp_rtol": 1e-8, "ksp_max_it": 300,
         "ksp_pc_side": "right", "ksp_norm_type": "unpreconditioned"}
LDLT = {"ksp_type": "preonly", "pc_type": "cholesky", "pc_factor_mat_solver_type": "mumps"}

#: name -> (operator, preconditioner matrix: "J" or "P", options, kept: set up on "start")
VARIANTS = {
    "mumps ldlt": ("J", "J", LDLT, False),
    "mumps blr 1e-5": ("J", "J", {**LDLT, "mat_mumps_icntl_35": 2, "mat_mumps_cntl_7": 1e-5}, False),
    "mumps blr 1e-4": ("J", "J", {**LDLT, "mat_mumps_icntl_35": 2, "mat_mumps_cntl_7": 1e-4}, False),
    "mumps blr 1e-3": ("J", "J", {**LDLT, "mat_mumps_icntl_35": 2, "mat_mumps_cntl_7": 1e-3}, False),
    "kept ldlt + gmres": ("J", "J", {**LDLT, **GMRES}, True),
    "kept blr 1e-4 + gmres": ("J", "J", {**LDLT, **GMRES, "mat_mumps_icntl_35": 2, "mat_mumps_cntl_7": 1e-4},
                              True),
    "gmres + gamg": ("J", "J", {**GMRES, **GAMG}, False),
    "gmres + gamg on P": ("J", "P", {**GMRES, **GAMG}, False),
    "gmres + gamg on P, threshold 0": ("J", "P", {**GMRES, **GAMG, "pc_gamg_threshold": 0.0}, False),
    "gmres + gamg on P, threshold 0.05": ("J", "P", {**GMRES, **GAMG, "pc_gamg_threshold": 0.05}, False),
    "gmres + gamg on P, 2 smooths": ("J", "P", {**GMRES, **GAMG, "mg_levels_ksp_max_it": 2}, False),
    "gmres + gamg on P, 5 smooths": ("J", "P", {**GMRES, **GAMG, "mg_levels_ksp_max_it": 5}, False),
    "gmres + gamg on P, unsmoothed agg": ("J", "P", {**GMRES, **GAMG, "pc_gamg_agg_nsmooths": 0}, False),
    "gmres + gamg on P, jacobi": ("J", "P", {**GMRES, **GAMG, "mg_levels_pc_type": "jacobi"}, False),
    "kept gmres + gamg on P": ("J", "P", {**GMRES, **GAMG}, True),
    "cg + gamg, P only": ("P", "P", {**GAMG, "ksp_type": "cg", "ksp_rtol": 1e-8, "ksp_max_it": 300}, False),
    "cg + gamg on J": ("J", "J", {**GAMG, "ksp_type": "cg", "ksp_rtol": 1e-8, "ksp_max_it": 300}, False),
}


def _load():
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def tangents(cfg, point, normal, log):
    """(J, P, F) at the 'start' and 'end' states of the press, and the problem's near-nullspace."""
    from ddenrich.acquisition._fenics import MPI
    from ddenrich.acquisition.fine import solve, solver_options
    from ddenrich.acquisition.mesh.meshing import build_fine_mesh
    from ddenrich.acquisition.scene import patterns

    fast = dataclasses.replace(cfg, solver=dataclasses.replace(cfg.solver, refresh_iterations=30,
                                                               low_rank=1e-4, reuse_problem=True))
    mesh = build_fine_mesh(fast, point, None, MPI.COMM_SELF, force=True)
    t0 = time.process_time()
    fine = solve.solve_fine(mesh.data, fast, fast.patterns[0], point, normal)
    log(f"press solved: {fine.summary()} ({time.process_time() - t0:.0f} s CPU)")
    cp = solve._KEPT[0].problem
    cp.use_gauss_newton_preconditioner()  # P beside J from now on
    path = patterns.build_load_path(fast.patterns[0], fast.tool.params, point=point, normal=normal)
    stage = path.stages[0]
    states = {r.params["depth"]: f for r, f in zip(fine.recorded, fine.fields)}
    out = {}
    for name, (state_depth, tool_depth) in {"start": (0.01, 0.015), "end": (0.02, 0.02)}.items():
        cp.w.x.array[:] = states[state_depth].x.array
        cp.w.x.scatter_forward()
        cp.c.value[:] = stage.centre(tool_depth / stage.value_end)
        x = cp.w.x.petsc_vec.copy()
        F = x.duplicate()
        cp.snes.computeFunction(x, F)
        cp.snes.computeJacobian(x, cp.A, cp.P)
        out[name] = (cp.A.copy(), cp.P.copy(), F)
    nullspace = solver_options.rigid_body_modes(cp.W)
    return out, nullspace, fine.dofs


def solve_variant(name, systems, nullspace):
    from ddenrich.acquisition._fenics import PETSc

    op_key, pc_key, opts, kept = VARIANTS[name]
    rows = []
    prefix = f"bl{abs(hash(name))}_"
    o = PETSc.Options()
    for k, v in opts.items():
        o[prefix + k] = v
    ksp = PETSc.KSP().create()
    ksp.setOptionsPrefix(prefix)
    for system in (["start", "end"] if not kept else ["end"]):
        J, P, F = systems[system]
        setup_on = systems["start"] if kept else systems[system]
        op = {"J": J, "P": P}[op_key]
        pm = {"J": setup_on[0], "P": setup_on[1]}[pc_key]
        pm.setNearNullSpace(nullspace)
        ksp.setOperators(op, pm)
        ksp.setFromOptions()
        c0 = time.process_time()
        ksp.setUp()
        setup = time.process_time() - c0
        if kept:
            ksp.setOperators(op, pm)  # the end operator, the start preconditioner kept
            ksp.getPC().setReusePreconditioner(True)
        b = F.copy()
        b.scale(-1.0)
        x = b.duplicate()
        c1 = time.process_time()
        ksp.solve(b, x)
        solve_s = time.process_time() - c1
        r = b.duplicate()
        op.mult(x, r)
        r.axpy(-1.0, b)
        rows.append((system + (" (set up on start)" if kept else ""), setup, solve_s,
                     ksp.getIterationNumber(), ksp.getConvergedReason(), r.norm() / b.norm()))
    ksp.destroy()
    for k in opts:
        o.delValue(prefix + k)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default=str(ROOT / "configs" / "pillow.toml"))
    ap.add_argument("--set", action="append", default=[], metavar="section.key=value")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    args = ap.parse_args(argv)

    from bench_acquire import environment
    from bench_solver import override, with_pattern

    from ddenrich.acquisition._fenics import MPI
    from ddenrich.acquisition.mesh.meshing import build_coarse_mesh
    from ddenrich.acquisition.mesh.views import mesh_arrays
    from ddenrich.acquisition.scene.config import load_scene
    from ddenrich.descriptors import boundary_surface

    cfg = load_scene(args.scene)
    cfg = override(cfg, **{"mesh.degree": 2, "mesh.fine_size": 0.006})
    cfg = dataclasses.replace(cfg, mesh=dataclasses.replace(cfg.mesh, far_size=None))
    cfg = override(cfg, **dict(kv.split("=", 1) for kv in args.set))
    cfg = with_pattern(cfg, "press", depths=(0.01, 0.02))
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        cfg = dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, output=tmp))
        coarse = build_coarse_mesh(cfg, Path(tmp) / "meshes", MPI.COMM_SELF)
        surf = boundary_surface(*mesh_arrays(coarse.mesh))
        z = float(cfg.object.params.extent()[2])
        i = int(np.argmin(np.linalg.norm(surf.points - np.array([0.05, 0.03, z]), axis=1)))
        point, normal = surf.points[i], surf.normals[i]
        print(f"# bench_linear: {args.scene}, P{cfg.mesh.degree} at {cfg.mesh.fine_size}, point "
              f"{point.round(4).tolist()}\n  "
              + environment(), flush=True)
        systems, nullspace, dofs = tangents(cfg, point, normal, lambda s: print(s, flush=True))
        print(f"\n{dofs} DOFs; CPU seconds (load {_load()})")
        print(f"{'variant':36s} {'system':24s} {'setup s':>8s} {'solve s':>8s} {'its':>5s} {'reason':>6s} "
              f"{'rel res':>9s}")
        for name in args.variants:
            for system, setup, solve_s, its, reason, rel in solve_variant(name, systems, nullspace):
                print(f"{name:36s} {system:24s} {setup:8.2f} {solve_s:8.2f} {its:5d} {reason:6d} {rel:9.1e}",
                      flush=True)
        print(f"(load {_load()})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
