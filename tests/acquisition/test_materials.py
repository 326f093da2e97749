"""Materials: closed-form stresses, and patch tests of the assembled reaction force.

The patch test stretches a block homogeneously (uniaxial stretch lambda along x, lateral
faces free, symmetry planes x = 0, y = 0, z = 0). The exact solution is homogeneous,
F = diag(lambda, lambda_t, lambda_t) with the lateral stretch lambda_t solving P_yy = 0,
so every Lagrange element reproduces it, and the reaction on the face x = L is
P_xx(F) L^2 with the closed-form first Piola-Kirchhoff stress.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ddenrich.acquisition.scene.materials import (
    MATERIALS,
    MaterialConfig,
    lame,
    material_regions,
    neo_hookean_piola,
)


def _psi_neo_hookean(F, E, nu):
    mu, lmbda = lame(E, nu)
    J = np.linalg.det(F)
    return mu / 2 * (np.trace(F.T @ F) - 3) - mu * np.log(J) + lmbda / 2 * np.log(J) ** 2


def test_piola_is_the_derivative_of_the_energy(rng):
    """P = d psi / dF by central differences at a random F (det F > 0)."""
    E, nu = 3.0e4, 0.4
    F = np.eye(3) + 0.2 * rng.standard_normal((3, 3))
    assert np.linalg.det(F) > 0
    P = neo_hookean_piola(F, E, nu)
    h = 1e-6
    num = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            dF = np.zeros((3, 3))
            dF[i, j] = h
            num[i, j] = (_psi_neo_hookean(F + dF, E, nu) - _psi_neo_hookean(F - dF, E, nu)) / (2 * h)
    assert np.allclose(P, num, rtol=1e-6, atol=1e-6 * E)


def test_piola_small_strain_limit_is_hooke():
    """For F = I + eps (tiny), P -> 2 mu eps + lambda tr(eps) I."""
    E, nu = 1.0e5, 0.3
    mu, lmbda = lame(E, nu)
    eps = 1e-7 * np.array([[1.0, 0.3, 0.0], [0.3, -0.5, 0.2], [0.0, 0.2, 0.7]])
    P = neo_hookean_piola(np.eye(3) + eps, E, nu)
    assert np.allclose(P, 2 * mu * eps + lmbda * np.trace(eps) * np.eye(3), rtol=1e-5, atol=1e-9 * E)


def test_piola_rejects_inverted_F():
    with pytest.raises(ValueError, match="det F"):
        neo_hookean_piola(np.diag([1.0, 1.0, -1.0]), 1.0, 0.3)


def _uniaxial_closed_form(model, lam, E, nu):
    """(lambda_t, P_xx) of a uniaxial stretch lambda with free lateral faces."""
    mu, lm = lame(E, nu)
    if model == "linear-elastic":
        eps = lam - 1
        return 1 - nu * eps, E * eps

    def p_yy(lt):
        J = lam * lt * lt
        return mu * (lt - 1 / lt) + lm * math.log(J) / lt

    lo, hi = 0.2, 1.5  # p_yy(lo) < 0 < p_yy(hi): bisection
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if p_yy(mid) > 0:
            hi = mid
        else:
            lo = mid
    lt = 0.5 * (lo + hi)
    return lt, neo_hookean_piola(np.diag([lam, lt, lt]), E, nu)[0, 0]


def _patch_reaction(model, lam, E, nu, *, mixed=False, degree=1, n=2, L=0.1):
    """Reaction force on x = L of the FE uniaxial stretch, and the computed lateral stretch."""
    import basix.ufl
    import ufl

    from ddenrich.acquisition._fenics import MPI, dolfinx
    from ddenrich.acquisition.scene.materials import MIXED_MATERIALS

    fem = dolfinx.fem
    msh = dolfinx.mesh.create_box(MPI.COMM_WORLD, [[0, 0, 0], [L, L, L]], [n, n, n],
                                  dolfinx.mesh.CellType.tetrahedron)
    cell = msh.basix_cell()
    Pu = basix.ufl.element("Lagrange", cell, 2 if mixed else degree, shape=(3,))
    if mixed:
        W = fem.functionspace(msh, basix.ufl.mixed_element([Pu, basix.ufl.element("Lagrange", cell, 1)]))
        Vu, _ = W.sub(0).collapse()
        w = fem.Function(W)
        u, p = ufl.split(w)
    else:
        W = fem.functionspace(msh, Pu)
        w = fem.Function(W)
        u, p = w, None
    F = ufl.Identity(3) + ufl.grad(u)
    dx = ufl.Measure("dx", metadata={"quadrature_degree": 4})
    if mixed:
        psi = MIXED_MATERIALS[model].builder(F, p, E, nu)
    else:
        psi = MATERIALS[model].builder(F, E, nu)
    residual = ufl.derivative(psi * dx, w, ufl.TestFunction(W))
    fdim = 2
    bcs = []
    for axis, where, value in ((0, 0.0, 0.0), (1, 0.0, 0.0), (2, 0.0, 0.0), (0, L, (lam - 1) * L)):
        facets = dolfinx.mesh.locate_entities_boundary(msh, fdim, lambda x, a=axis, c=where: np.isclose(x[a],
                                                                                                        c))
        sub = W.sub(0).sub(axis) if mixed else W.sub(axis)
        Vs, _ = sub.collapse()
        dofs = fem.locate_dofs_topological((sub, Vs), fdim, facets)
        g = fem.Function(Vs)
        g.x.array[:] = value
        bcs.append(fem.dirichletbc(g, dofs, sub))
    problem = fem.petsc.NonlinearProblem(
        residual,
        w,
        bcs=bcs,
        petsc_options_prefix=f"patch_{model}_{mixed}_{degree}_",
        petsc_options={
            "snes_type": "newtonls",
            "snes_linesearch_type": "l2",
            "snes_rtol": 1e-12,
            "snes_atol": 1e-14,
            "ksp_type": "preonly",
            "pc_type": "lu",
            "pc_factor_mat_solver_type": "mumps",
        },
    )
    problem.solve()
    assert problem.solver.getConvergedReason() > 0
    # reaction: the residual tested with a field equal to e_x on the face x = L, 0 elsewhere
    # (zero at the x = 0 face; the lateral faces carry no traction)
    probe = fem.Function(W)
    sub = W.sub(0).sub(0) if mixed else W.sub(0)
    Vs, to_W = sub.collapse()
    xdofs = fem.locate_dofs_geometrical(Vs, lambda x: np.isclose(x[0], L))
    probe.x.array[np.asarray(to_W).reshape(-1)[xdofs]] = 1.0
    reaction = fem.assemble_scalar(fem.form(ufl.replace(residual, {ufl.TestFunction(W): probe})))
    reaction = msh.comm.allreduce(reaction, op=MPI.SUM)
    # lateral stretch from the displacement of the corner (L, L, L)
    u_h = w.sub(0).collapse() if mixed else w
    corner = fem.Function(fem.functionspace(msh, ("Lagrange", 1, (3,))))
    corner.interpolate(u_h)
    X = corner.function_space.tabulate_dof_coordinates()
    k = np.flatnonzero(np.all(np.isclose(X, L), axis=1))
    lt = 1 + corner.x.array.reshape(-1, 3)[k, 1] / L if len(k) else np.array([])
    lt = np.concatenate(msh.comm.allgather(lt))
    return reaction, float(lt[0])


@pytest.mark.fenics
@pytest.mark.parametrize(
    "model, lam, nu, mixed",
    [
        ("neo-hookean", 1.3, 0.3, False),
        ("neo-hookean", 0.8, 0.45, False),
        ("neo-hookean", 1.2, 0.499, True),
        ("linear-elastic", 1.01, 0.3, False),
        ("linear-elastic", 1.01, 0.49, True),
    ],
)
def test_patch_test_reaction_force_matches_closed_form(model, lam, nu, mixed):
    E, L = 2.0e4, 0.1
    reaction, lt = _patch_reaction(model, lam, E, nu, mixed=mixed, L=L)
    lt_exact, P_xx = _uniaxial_closed_form(model, lam, E, nu)
    assert lt == pytest.approx(lt_exact, rel=1e-8)
    assert reaction == pytest.approx(P_xx * L * L, rel=1e-8)


def test_material_regions_of_a_layered_object():
    from pathlib import Path

    from ddenrich.acquisition.scene.config import load_scene

    cfg = load_scene(Path(__file__).resolve().parents[2] / "configs" / "pillow.toml")
    groups = {"free": (2, 1), "support": (2, 2), "skin": (3, 1), "core": (3, 2)}
    regions = material_regions(cfg.object, groups)
    assert [(m.E, tag) for m, tag in regions] == [(5.0e5, 1), (5.0e4, 2)]
    coarse = material_regions(cfg.object, groups, model="linear-elastic")
    assert {m.model for m, _ in coarse} == {"linear-elastic"}
    with pytest.raises(ValueError, match="skin"):
        material_regions(cfg.object, {"core": (3, 2)})


def test_every_material_has_a_mixed_form():
    from ddenrich.acquisition.scene.materials import MIXED_MATERIALS

    assert set(MATERIALS.names()) == set(MIXED_MATERIALS.names())
    assert MaterialConfig(E=1.0, nu=0.3).model == "neo-hookean"
