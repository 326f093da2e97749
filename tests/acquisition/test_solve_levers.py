"""The solver's speed options give the answer of the reference option, on a small real block.

Each option changes how the fine solve gets to the solution, not the solution: the
truncated domain with the exact far field of a full solve on its cut reproduces the full
solve inside (and reports the far field outside); a kept problem and a warm-started shear
give the fresh solves' examples; the lagged LU (GMRES), a kept factorisation (GMRES, rebuilt
when GMRES stalls), MUMPS's block low-rank factorisation, the L D L^T factorisation of a
block-assembled tangent and a looser Newton tolerance agree with a fresh LU to the tolerance;
GMRES + GAMG on the Gauss-Newton tangent agrees with the direct solve on a P2 block, and the
near-nullspace it is given is the six rigid-body motions. The block and scene are those of ``test_solve.py``,
at P1 (seconds a solve).
"""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import pytest

_spec = importlib.util.spec_from_file_location("_test_solve_helpers",
                                               Path(__file__).with_name("test_solve.py"))
_ts = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_ts)
TOP, fine_block, scene = _ts.TOP, _ts.fine_block, _ts.scene

pytestmark = pytest.mark.fenics

P1 = {"coarse_size": 0.025, "fine_size": 0.004, "degree": 1}
#: The reference solver: every speed option off (a fresh LU of an AIJ tangent each Newton
#: iteration, rtol 1e-8, a new problem per solve).
REFERENCE = {"factorization": "lu", "matrix": "aij", "rtol": 1e-8, "reuse_problem": False,
             "warm_start": False}
#: A press and a shear whose press depth (6 mm) is not one of the press's depths.
PATTERNS = [{"kind": "press", "depths": [0.004, 0.008]},
            {"kind": "shear", "depth": 0.006, "drags": [0.004], "directions": 1}]


def with_keys(cfg, **sections):
    """A copy of the scene with ``section={key: value}`` replaced."""
    for name, keys in sections.items():
        cfg = dataclasses.replace(cfg, **{name: dataclasses.replace(getattr(cfg, name), **keys)})
    return cfg


def relative_difference(a, b) -> float:
    """max |a - b| / max |b| over the surface vertices."""
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(b)).max())


@pytest.fixture(scope="module")
def block():
    return fine_block()


@pytest.fixture(scope="module")
def full_press(block):
    from ddenrich.acquisition.fine.solve import release_problems, solve_fine

    release_problems()
    cfg = scene(mesh=P1, patterns=PATTERNS, solver={"penalty": 100.0, **REFERENCE})
    return cfg, solve_fine(block, cfg, cfg.patterns[0], TOP, [0, 0, 1])


def exact_far_field(full):
    """far(points, path, centre, depth): the full solve's field at its recorded depths,
    linear in the depth between them (and 0 at rest) for the steps in between."""
    from ddenrich.acquisition.fine.fields import eval_at_points

    depths = np.array([0.0] + [r.params["depth"] for r in full.recorded])

    def far(points, path, centre, depth):
        values = np.stack([np.zeros((len(points), 3))] + [eval_at_points(u, points) for u in full.fields])
        k = int(np.clip(np.searchsorted(depths, depth), 1, len(depths) - 1))
        w = (depth - depths[k - 1]) / (depths[k] - depths[k - 1])
        return (1.0 - w) * values[k - 1] + w * values[k]

    return far


def test_truncated_domain_with_the_exact_far_field_reproduces_the_full_solve(block, full_press):
    from ddenrich.acquisition.fine.solve import solve_fine

    cfg, full = full_press
    ball = with_keys(cfg, mesh={"fine_extent": 0.03})
    tr = solve_fine(block, ball, ball.patterns[0], TOP, [0, 0, 1], far_field=exact_far_field(full))
    assert tr.status == "ok" and tr.fine_extent == 0.03
    assert tr.solved_cells < 0.8 * block.mesh.topology.index_map(3).size_global
    np.testing.assert_array_equal(tr.surface_points, full.surface_points)  # reported on the whole surface
    for a, b in zip(tr.recorded, full.recorded):
        assert a.params == b.params
        # inside: the same equilibrium (Newton converged to rtol 1e-8); outside: the far field itself
        assert relative_difference(a.displacement, b.displacement) < 1e-6
        assert a.normal_force == pytest.approx(b.normal_force, rel=1e-6)
        np.testing.assert_array_equal(a.contact, b.contact)


def test_truncation_without_a_far_field_solves_the_whole_mesh(block, full_press):
    from ddenrich.acquisition.fine.solve import solve_fine

    cfg, full = full_press
    ball = with_keys(cfg, mesh={"fine_extent": 0.03})
    whole = solve_fine(block, ball, ball.patterns[0], TOP, [0, 0, 1])
    assert whole.fine_extent is None and whole.dofs == full.dofs
    assert relative_difference(whole.recorded[-1].displacement, full.recorded[-1].displacement) < 1e-9


def test_a_ball_holding_no_cell_is_refused(block, full_press):
    from ddenrich.acquisition.fine.solve import solve_fine

    cfg, full = full_press
    ball = with_keys(cfg, mesh={"fine_extent": 1e-4})
    with pytest.raises(ValueError, match="mesh.fine_extent"):
        solve_fine(block, ball, ball.patterns[0], [0.07, 0.07, -0.04], [0, 0, 1],
                   far_field=exact_far_field(full))


def test_kept_problem_and_warm_start_give_the_fresh_solves_examples(block, full_press):
    from ddenrich.acquisition.fine import solve

    cfg, press = full_press
    solve.release_problems()
    shear = solve.solve_fine(block, cfg, cfg.patterns[1], TOP, [0, 0, 1], [1, 0, 0])

    fast = with_keys(cfg, solver={"reuse_problem": True, "warm_start": True})
    solve.release_problems()
    press2 = solve.solve_fine(block, fast, fast.patterns[0], TOP, [0, 0, 1])
    kept = solve._KEPT[0].problem
    shear2 = solve.solve_fine(block, fast, fast.patterns[1], TOP, [0, 0, 1], [1, 0, 0])
    assert solve._KEPT[0].problem is kept  # one problem for both patterns
    # the press landed on the shear's depth (6 mm, between its records) and the shear's
    # press stage started from that state: no Newton iteration in stage 0
    assert any(abs(s.value - 0.006) < 1e-12 for s in press2.steps if s.converged)
    assert sum(s.iterations for s in shear2.steps if s.stage == 0) == 0
    assert sum(s.iterations for s in shear.steps if s.stage == 0) > 0
    for new, old in ((press2, press), (shear2, shear)):
        assert new.status == "ok" and len(new.recorded) == len(old.recorded)
        for a, b in zip(new.recorded, old.recorded):
            assert a.params == b.params
            assert relative_difference(a.displacement, b.displacement) < 1e-6
            assert a.normal_force == pytest.approx(b.normal_force, rel=1e-5)
    solve.release_problems()


def test_warm_start_needs_the_kept_problem():
    from ddenrich.acquisition import ConfigError

    with pytest.raises(ConfigError, match="solver.warm_start"):
        scene(mesh=P1, solver={"warm_start": True, "reuse_problem": False})


@pytest.mark.parametrize("keys, tol", [({"lag_jacobian": 2}, 1e-6), ({"rtol": 1e-6}, 1e-4),
                                       ({"factorization": "ldlt", "matrix": "baij"}, 1e-9),
                                       ({"low_rank": 1e-4}, 1e-6), ({"refresh_iterations": 30}, 1e-6),
                                       ({"refresh_iterations": 30, "low_rank": 1e-4, "inexact": True}, 1e-6)])
def test_lagged_lu_ldlt_and_a_looser_tolerance_agree_with_a_fresh_lu(block, full_press, keys, tol):
    from ddenrich.acquisition.fine.solve import release_problems, solve_fine

    cfg, full = full_press
    release_problems()
    other = solve_fine(block, with_keys(cfg, solver=keys), cfg.patterns[0], TOP, [0, 0, 1])
    assert other.status == "ok"
    for a, b in zip(other.recorded, full.recorded):
        assert relative_difference(a.displacement, b.displacement) < tol


def test_a_kept_factorisation_is_rebuilt_only_when_gmres_stalls(block, full_press):
    from ddenrich.acquisition.fine import solve

    cfg, full = full_press
    kept_cfg = with_keys(cfg, solver={"refresh_iterations": 30, "reuse_problem": True})
    solve.release_problems()
    kept = solve.solve_fine(block, kept_cfg, kept_cfg.patterns[0], TOP, [0, 0, 1])
    problem = solve._KEPT[0].problem
    solve.release_problems()
    assert kept.status == "ok"
    rebuilds = problem.kept_preconditioner.rebuilds
    # the fresh-LU solve factorises at every Newton iteration; the kept one far less often,
    # and GMRES then takes more than one iteration per Newton step
    assert 1 <= rebuilds < kept.newton_iterations / 3
    assert sum(s.linear_iterations for s in kept.steps) > 2 * kept.newton_iterations


def test_the_near_nullspace_is_the_six_rigid_body_motions():
    """K b = 0 for each of the six vectors, K the assembled stiffness of linear elasticity
    on an unclamped P2 box (no boundary condition: rigid motions cost no energy); the six
    are orthonormal and K is not zero on other vectors."""
    import ufl

    from ddenrich.acquisition._fenics import MPI, PETSc, dolfinx
    from ddenrich.acquisition.fine.solver_options import rigid_body_modes

    fem = dolfinx.fem
    msh = dolfinx.mesh.create_box(MPI.COMM_WORLD, [[0.0, 0.0, 0.0], [1.0, 0.7, 0.4]], [3, 2, 2],
                                  dolfinx.mesh.CellType.tetrahedron)
    V = fem.functionspace(msh, ("Lagrange", 2, (3,)))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    eps = lambda w: ufl.sym(ufl.grad(w))
    a = fem.form((2.0 * ufl.inner(eps(u), eps(v)) + 1.5 * ufl.div(u) * ufl.div(v)) * ufl.dx)
    K = dolfinx.fem.petsc.assemble_matrix(a)
    K.assemble()
    modes = rigid_body_modes(V).getVecs()
    assert len(modes) == 6
    gram = np.array([[m.dot(n) for n in modes] for m in modes])
    np.testing.assert_allclose(gram, np.eye(6), atol=1e-12)
    scale = K.norm(PETSc.NormType.INFINITY)
    y = modes[0].duplicate()
    for m in modes:
        K.mult(m, y)
        assert y.norm(PETSc.NormType.INFINITY) < 1e-11 * scale
    other = modes[0].duplicate()
    other.array[:] = V.tabulate_dof_coordinates()[: len(other.array) // 3, 0].repeat(3) ** 2
    K.mult(other, y)
    assert y.norm(PETSc.NormType.INFINITY) > 1e-3 * scale * other.norm(PETSc.NormType.INFINITY)


@pytest.mark.slow
def test_gamg_on_the_gauss_newton_tangent_agrees_with_the_direct_solve_at_p2(block):
    from ddenrich.acquisition.fine.solve import release_problems, solve_fine

    results = {}
    for name, keys in (("direct", {}), ("gamg", {"linear": "gamg", "preconditioner": "gauss-newton",
                                                 "inexact": True})):
        cfg = scene(mesh={"coarse_size": 0.025, "fine_size": 0.004, "degree": 2},
                    patterns=[{"kind": "press", "depths": [0.004]}],
                    solver={"penalty": 100.0, "rtol": 1e-8, **keys})
        release_problems()
        results[name] = solve_fine(block, cfg, cfg.patterns[0], TOP, [0, 0, 1])
    direct, gamg = results["direct"], results["gamg"]
    assert direct.status == gamg.status == "ok" and gamg.dofs == direct.dofs > 10000
    # the Krylov solves ran (more than one iteration per Newton step)
    assert sum(s.linear_iterations for s in gamg.steps) > 3 * gamg.newton_iterations
    # both Newton solves converged to rtol 1e-8: the same equilibrium
    assert relative_difference(gamg.recorded[0].displacement, direct.recorded[0].displacement) < 1e-6
    assert gamg.recorded[0].normal_force == pytest.approx(direct.recorded[0].normal_force, rel=1e-6)
