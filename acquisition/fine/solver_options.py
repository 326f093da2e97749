"""PETSc options of the fine solve: SNES, line search, linear solver, near-nullspace.

:func:`solver_options` turns the ``[solver]`` section into the options of the SNES of one
fine solve; :func:`rigid_body_modes` is the near-nullspace GAMG needs; :func:`reason_text`
names SNES converged reasons for diagnostics.
"""

from __future__ import annotations

from .._fenics import PETSc, dolfinx

__all__ = ["REASONS", "reason_text", "rigid_body_modes", "solver_options", "uses_krylov"]

#: SNES converged reasons by value (for diagnostics)
REASONS = {
    v: k
    for k, v in vars(PETSc.SNES.ConvergedReason).items()
    if not k.startswith("_") and isinstance(v, int)
}


def uses_krylov(solver_cfg) -> bool:
    """True when each Newton step is a Krylov solve (GMRES): AMG, or a factorisation that is
    lagged (``lag_jacobian > 1``) or kept (``refresh_iterations > 0``) as its preconditioner."""
    s = solver_cfg
    return s.linear == "gamg" or s.lag_jacobian > 1 or s.refresh_iterations > 0


def solver_options(solver_cfg, *, symmetric: bool = True) -> dict:
    """SNES/KSP/PC options for a :class:`~ddenrich.acquisition.scene.config.SolverConfig`.

    - ``linear = "mumps"`` / ``"superlu_dist"``: direct LU (``preonly``); with MUMPS,
      ``factorization = "ldlt"`` and a symmetric tangent (``symmetric``: no Coulomb
      friction) factor it as L D L^T instead (MUMPS's symmetric indefinite factorisation,
      2x2 pivots: half the flops of LU; 19 % less time on the pillow's 17k-DOF P1 tangent,
      measured). ``low_rank = eps > 0``: MUMPS's block low-rank factorisation (ICNTL(35) = 2,
      CNTL(7) = eps): off-diagonal blocks compressed to rank-revealing products dropping
      singular values below eps x the block's norm; the solve is then an inexact Newton
      step (at eps = 1e-4 a P2 pillow solve of 83k DOFs took 3.0x less CPU, its detail
      unchanged to 1e-7; docs/METHOD.md §11.8).
      With ``lag_jacobian = n > 1`` the factors are refreshed every n Newton iterations and
      used as the preconditioner of GMRES on the current Jacobian (lagged
      preconditioner: the Jacobian is still assembled every iteration, so Newton stays
      Newton; only the factorisation, the expensive part, is lagged); with
      ``refresh_iterations > 0`` they are kept until a linear solve needs more than that
      many GMRES iterations (the rebuild is decided per Newton iteration by
      ``fine_problem.ContactProblem``; PETSc only reuses here).
    - ``linear = "gamg"``: GMRES with smoothed-aggregation AMG (Chebyshev/SOR smoothing)
      and the six rigid-body modes as the near-nullspace; ``lag_jacobian`` lags the AMG
      setup the same way.
    - Krylov solves stop at ``krylov_rtol`` of the right-hand side, or, with ``inexact``,
      at the Eisenstat-Walker tolerance of each Newton iteration (PETSc ``snes_ksp_ew``,
      its version 2: rtol_k = |F_k| / |F_{k-1}|^... bounded by 0.9).
    """
    s = solver_cfg
    opts = {
        "snes_type": "newtonls",
        "snes_linesearch_type": s.line_search,
        "snes_rtol": s.rtol,
        "snes_atol": s.atol,
        "snes_stol": 0.0,
        "snes_max_it": s.max_newton,
        "snes_divergence_tolerance": s.divergence,
        "snes_max_funcs": 100000,
        "snes_lag_preconditioner": s.lag_jacobian,
    }
    krylov = {"ksp_type": "gmres", "ksp_gmres_restart": 200, "ksp_rtol": s.krylov_rtol, "ksp_atol": 1e-14}
    if s.inexact:
        krylov["snes_ksp_ew"] = True
    if s.linear in ("mumps", "superlu_dist"):
        ldlt = s.linear == "mumps" and s.factorization == "ldlt" and symmetric
        opts.update({"pc_type": "cholesky" if ldlt else "lu", "pc_factor_mat_solver_type": s.linear})
        if s.linear == "mumps" and s.low_rank > 0:
            opts.update({"mat_mumps_icntl_35": 2, "mat_mumps_cntl_7": s.low_rank})
        if uses_krylov(s):
            opts.update({**krylov, "ksp_max_it": s.refresh_iterations or 200})
        else:
            opts["ksp_type"] = "preonly"
    else:
        # GMRES, not CG: away from equilibrium the hyperelastic contact tangent is
        # indefinite (the penalty's curvature term; CG broke down on 5 of 17 pillow press
        # steps, measured); SOR smoothing halved the Krylov iterations against
        # Chebyshev/Jacobi.
        opts.update(
            {
                **krylov,
                "ksp_max_it": s.refresh_iterations or 1000,
                "pc_type": "gamg",
                "pc_gamg_type": "agg",
                "pc_gamg_threshold": 0.01,
                "pc_gamg_agg_nsmooths": 1,
                "mg_levels_ksp_type": "chebyshev",
                "mg_levels_pc_type": "sor",
                "mg_levels_ksp_max_it": 3,
            }
        )
    if s.refresh_iterations > 0:
        # a Krylov solve that stops short of its tolerance does not end the Newton step:
        # the preconditioner is rebuilt and Newton goes on from the line search's step
        opts["snes_max_linear_solve_fail"] = s.max_newton
    return opts


def rigid_body_modes(V) -> "PETSc.NullSpace":
    """The six rigid-body motions of a vector space V (translations, rotations), orthonormal."""
    index_map = V.dofmap.index_map
    bs = V.dofmap.index_map_bs
    vecs = [dolfinx.la.vector(index_map, bs=bs, dtype=PETSc.ScalarType) for _ in range(6)]
    b = [v.array for v in vecs]
    x = V.tabulate_dof_coordinates()
    n = index_map.size_local + index_map.num_ghosts
    for i in range(3):
        b[i][i::3] = 1.0
    x0, x1, x2 = x[:n, 0], x[:n, 1], x[:n, 2]
    b[3][0::3], b[3][1::3] = -x1, x0
    b[4][0::3], b[4][2::3] = x2, -x0
    b[5][2::3], b[5][1::3] = x1, -x2
    dolfinx.la.orthonormalize(vecs)
    petsc_vecs = [
        PETSc.Vec().createWithArray(v[: bs * index_map.size_local], bsize=bs, comm=V.mesh.comm) for v in b
    ]
    return PETSc.NullSpace().create(vectors=petsc_vecs)


def reason_text(reason: int) -> str:
    """The name of a SNES converged reason (-100: a PETSc error in the linear solve)."""
    if reason == -100:
        return "PETSc error in the linear solve"
    return REASONS.get(reason, str(reason))
