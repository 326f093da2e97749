"""The coarse counterpart of a fine solve, and the detail displacement (paper §3).

The real-time simulator sees the tool only through the boundary conditions it induces:
"we record the boundary conditions induced by the tool ... and apply them as hard
constraints while the real-time simulation runs". For every recorded fine step we
therefore solve the coarse mesh (``coarse.model``, linear elastic by default) with

- the support clamped (u = 0), as in the fine solve;
- the tool coupled to the coarse surface by ``coarse.coupling``, exactly as a run-time
  simulator couples it (:class:`ddenrich.runtime.Coupling`, solved by
  :meth:`CoarseModel.solve_constraints`: Lagrange multipliers, one factorisation per
  model): ``kernel`` (the default) moves a smooth Gaussian-weighted average of the surface
  nodes near the contact with the tool, so the coarse state does not depend on where the
  contact falls between nodes (docs/METHOD.md §5.5 has the phase measurements);
  ``barycentric`` moves the contact's point in its coarse surface triangle; ``tool``
  (:func:`sphere_constraint`, the rule of earlier versions) carries the nodes the sphere
  swept onto it and moves them with a drag;
- or (``coarse.coupling = "patch"``) the fine contact patch as a Dirichlet condition: the fine contact patch
  is the set of fine surface vertices of the free facets with a contact quadrature point (g <= 0, see
  ``RecordedStep.contact``); a coarse free-surface node X_c is in it when its nearest fine
  surface vertex (rest positions, within ``mesh.fine_size``) is, and gets the fine
  displacement u_c(X_c) = u_f(X_c) (u_f evaluated at the coarse node by non-matching
  point evaluation in the fine mesh). When no coarse node falls inside a patch smaller
  than the coarse elements, the coarse node nearest to the patch is constrained, so the
  coarse model always feels the tool (what a simulator's collision would pick). (A test
  on the deformed gap |X_c + u_f(X_c) - c| - R <= tol is not used: with P2 and penalty
  contact the fine surface between quadrature points may sit slightly off the sphere,
  so vertices inside the patch can show a small positive gap.)
- no other load (the coarse model is what the simulator would compute from the same
  constraints).

The detail is then d = u_f - u_c at the fine surface vertices (rest positions), with the
coarse field evaluated there (:func:`~ddenrich.acquisition.fine.fields.eval_at_points`: points
outside the faceted coarse surface take the value extrapolated from the nearest coarse
cell).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import ufl

from ddenrich.descriptors import boundary_surface
from ddenrich.runtime import CoarseConstraints, CoarseSurface

from .._fenics import MPI, PETSc, dolfinx
from .._rows import nearest_rows
from ..fine.fields import (
    all_nodes,
    eval_at_points,
    gather_values,
    node_cells,
    support_facets,
    values_at_nodes,
    write_fields,
)
from ..fine.fields import as_mesh_data as _as_mesh_data
from ..fine.fields import exterior_facets as _exterior_facets
from ..fine.problem import volume_quadrature_degree
from ..fine.solver_options import reason_text as _reason_text
from ..mesh.views import mesh_arrays
from ..scene.materials import MATERIALS, material_regions
from .rules import patch_nodes, scene_coupling

fem = dolfinx.fem

__all__ = ["CoarseModel", "CoarseSolve", "CoarseStep", "detail", "solve_coarse"]


_counter = itertools.count()


@dataclass
class CoarseStep:
    """The coarse solve of one recorded fine step.

    Attributes
    ----------
    constrained : int
        Number of coarse surface nodes given the fine displacement.
    converged : bool
        The solve converged (every load increment of a neo-Hookean coarse model).
    reason : str
        SNES reason of the last solve.
    iterations : int
        Newton iterations (1 for the linear model).
    time : float
        Wall time (s).
    """

    constrained: int
    converged: bool
    reason: str
    iterations: int
    time: float


@dataclass
class CoarseSolve:
    """Result of :func:`solve_coarse`.

    Attributes
    ----------
    status : str
        "ok" when every step converged, else "failed" (see ``steps``).
    model : str
        ``coarse.model``; ``degree`` the Lagrange degree.
    steps : list of CoarseStep
        One per recorded fine step.
    vertex_points : ndarray of shape (P, 3)
        Coarse mesh vertices, in the order of ``mesh_views.mesh_arrays(coarse mesh)``.
    vertex_displacement : list of ndarray of shape (P, 3)
        Coarse displacement at them, per recorded fine step (what the deformation
        descriptor uses).
    surface_displacement : list of ndarray of shape (S, 3)
        Coarse displacement at the fine surface vertices (``FineSolve.surface_points``).
    constrained_points : list of ndarray of shape (k, 3)
        Rest positions of the constrained coarse nodes, per step.
    dofs : int
        Global number of coarse unknowns.
    fields : list
        Coarse displacement Functions (live DOLFINx objects).
    wall_time : float
    """

    status: str
    model: str
    degree: int
    steps: list
    vertex_points: np.ndarray
    vertex_displacement: list
    surface_displacement: list
    constrained_points: list
    dofs: int
    wall_time: float
    fields: list = field(default_factory=list, repr=False)

    def summary(self) -> str:
        """One line: model, DOFs, steps, constrained nodes, time, status."""
        k = [s.constrained for s in self.steps]
        return (
            f"coarse {self.model} P{self.degree}: {self.dofs} DOFs, {len(self.steps)} steps, "
            f"{min(k, default=0)}-{max(k, default=0)} constrained nodes, "
            f"{sum(s.iterations for s in self.steps)} Newton its, {self.wall_time:.1f} s: {self.status}"
        )


def _options(linear: bool) -> dict:
    opts = {
        "snes_type": "ksponly" if linear else "newtonls",
        "snes_rtol": 1e-9,
        "snes_atol": 1e-12,
        "snes_stol": 0.0,
        "snes_max_it": 30,
        "ksp_type": "preonly",
        "pc_type": "lu",
        "pc_factor_mat_solver_type": "mumps",
    }
    if not linear:
        opts["snes_linesearch_type"] = "l2"
    return opts


class CoarseModel:
    """The coarse model of a scene on its coarse mesh, solved under hard constraints.

    Built once (function space, energy, clamped support, free-surface nodes); each
    :meth:`solve` prescribes displacements on a subset of the free-surface nodes and
    solves (one linear solve for ``coarse.model = "linear-elastic"``, load-stepped Newton
    otherwise). This is both the coarse counterpart of the fine solves (:func:`solve_coarse`)
    and the stand-in for a real-time simulator (:mod:`ddenrich.acquisition.coarse.simulate`).

    Parameters
    ----------
    coarse_mesh_data : dolfinx.io.gmsh.MeshData or dolfinx.mesh.Mesh
    cfg : SceneConfig
        Uses ``coarse.model``, ``coarse.degree``, ``object`` (materials, support),
        ``solver.quadrature_degree``.

    Attributes
    ----------
    surface_points : ndarray of shape (F, 3)
        Rest positions of the free-surface nodes (every rank; the order :meth:`solve`'s
        ``chosen`` and ``values`` refer to).
    vertex_points : ndarray of shape (P, 3)
        All mesh vertices in the order of ``mesh_views.mesh_arrays``.
    """

    def __init__(self, coarse_mesh_data, cfg):
        md = _as_mesh_data(coarse_mesh_data)
        msh = md.mesh
        self.msh = msh
        self.model = cfg.coarse.model
        self.degree = cfg.coarse.degree
        self.linear = self.model == "linear-elastic"
        tdim = msh.topology.dim
        V = fem.functionspace(msh, ("Lagrange", cfg.coarse.degree, (3,)))
        self.V = V
        self.u = fem.Function(V, name="u_coarse")
        v = ufl.TestFunction(V)
        clamp = support_facets(md, cfg.object.support)
        free = np.setdiff1d(_exterior_facets(msh), clamp)
        clamp_dofs = fem.locate_dofs_topological(V, tdim - 1, clamp)
        free_dofs = np.setdiff1d(fem.locate_dofs_topological(V, tdim - 1, free), clamp_dofs)
        self.bc_clamp = fem.dirichletbc(np.zeros(3, dtype=PETSc.ScalarType), clamp_dofs, V)
        n_owned = V.dofmap.index_map.size_local
        self.owned_free = free_dofs[free_dofs < n_owned]
        X_local = V.tabulate_dof_coordinates()[self.owned_free]
        self.surface_points = np.concatenate(msh.comm.allgather(X_local))
        offsets = np.cumsum([0] + msh.comm.allgather(len(X_local)))
        self._mine = slice(offsets[msh.comm.rank], offsets[msh.comm.rank + 1])

        q = {"quadrature_degree": volume_quadrature_degree(cfg.coarse.degree, cfg.solver.quadrature_degree)}
        dx = ufl.Measure("dx", domain=msh, subdomain_data=md.cell_tags, metadata=q)
        F = ufl.Identity(3) + ufl.grad(self.u)
        energy = 0
        for mat, tag in material_regions(cfg.object, md.physical_groups, model=self.model):
            E = fem.Constant(msh, PETSc.ScalarType(mat.E))
            nu = fem.Constant(msh, PETSc.ScalarType(mat.nu))
            energy = energy + MATERIALS[mat.model].builder(F, E, nu) * (dx if tag is None else dx(tag))
        self.residual = ufl.derivative(energy, self.u, v)
        self.jacobian = ufl.derivative(self.residual, self.u, ufl.TrialFunction(V))
        self._g = fem.Function(V, name="prescribed")
        self._mask = fem.Function(V)  # 1 in every component of a constrained node
        self.nodes, self.vertex_points, self._local_nodes, self._order = all_nodes(msh)
        self._cells = node_cells(msh)
        self.dofs = int(V.dofmap.index_map.size_global * 3)
        self._surface = None
        self._K = self._ksp = None

    def solve(self, chosen: np.ndarray, values: np.ndarray):
        """Solve with the free-surface nodes ``chosen`` displaced by ``values``.

        Parameters
        ----------
        chosen : ndarray of bool, shape (F,)
            Which of :attr:`surface_points` are constrained (the same on every rank).
        values : ndarray of shape (F, 3)
            Their prescribed displacements (rows of unchosen nodes are ignored).

        Returns
        -------
        (CoarseStep, dolfinx.fem.Function)
            The step's statistics and a copy of the displacement.
        """
        msh, V, u, g, mask, mine = self.msh, self.V, self.u, self._g, self._mask, self._mine
        t0 = time.perf_counter()
        g.x.array[:] = 0.0
        mask.x.array[:] = 0.0
        sel = self.owned_free[chosen[mine]]
        g.x.array.reshape(-1, 3)[sel] = values[mine][chosen[mine]]
        mask.x.array.reshape(-1, 3)[sel] = 1.0
        g.x.scatter_forward()
        mask.x.scatter_forward()
        patch = np.flatnonzero(mask.x.array.reshape(-1, 3)[:, 0] > 0.5).astype(np.int32)
        target = g.x.array.copy()
        g_bc = fem.Function(V)
        bcs = [self.bc_clamp, fem.dirichletbc(g_bc, patch)]
        problem = fem.petsc.NonlinearProblem(
            self.residual, u, bcs=bcs, J=self.jacobian,
            petsc_options_prefix=f"ddenrich_coarse_{next(_counter)}_", petsc_options=_options(self.linear)
        )
        # One linear solve, or load steps s = 1/4, 1/2, 3/4, 1 of the prescribed values
        u.x.array[:] = 0.0
        scales = [1.0] if self.linear else [0.25, 0.5, 0.75, 1.0]
        its, ok, reason, done = 0, True, "", 0.0
        pending = list(scales)
        while pending:
            s = pending[0]
            saved = u.x.array.copy()
            g_bc.x.array[:] = s * target
            g_bc.x.scatter_forward()
            problem.solve()
            r = problem.solver.getConvergedReason()
            its += problem.solver.getIterationNumber()
            reason = _reason_text(r)
            finite = bool(msh.comm.allreduce(bool(np.all(np.isfinite(u.x.array))), op=MPI.LAND))
            if r > 0 and finite:
                done = s
                pending.pop(0)
            else:
                u.x.array[:] = saved
                mid = 0.5 * (done + s)
                if mid - done < 1.0 / 64:
                    ok = False
                    break
                pending.insert(0, mid)
        n_con = int(msh.comm.allreduce(int(chosen[mine].sum()), op=MPI.SUM))
        step = CoarseStep(constrained=n_con, converged=ok, reason=reason, iterations=its,
                          time=time.perf_counter() - t0)
        u_copy = fem.Function(V, name="u_coarse")
        u_copy.x.array[:] = u.x.array
        del problem
        return step, u_copy

    # -- constraints of a coupling (ddenrich.runtime's contract) --------------------------

    @property
    def coarse_surface(self) -> CoarseSurface:
        """The free surface nodes (:attr:`surface_points`) with normals and triangles.

        Normals: the area-weighted vertex normals of the coarse mesh's boundary surface
        (``descriptors.boundary_surface``); triangles: its triangles whose three corners
        are all free (degree 1 only; None for P2, whose dofs are not all vertices).
        Built on first use; the same on every rank.
        """
        if self._surface is None:
            self._surface = _free_surface(self.msh, self.surface_points, self.degree)
        return self._surface

    def _factorised(self):
        """The clamped stiffness matrix K, factorised once (MUMPS LU), and its KSP."""
        if self._ksp is None:
            if not self.linear:
                raise ValueError("coarse.model: a coupling by linear constraints needs the linear-elastic "
                                 f"coarse model, got {self.model!r}")
            self.u.x.array[:] = 0.0
            K = fem.petsc.assemble_matrix(fem.form(self.jacobian), bcs=[self.bc_clamp])
            K.assemble()
            ksp = PETSc.KSP().create(self.msh.comm)
            ksp.setOperators(K)
            ksp.setType("preonly")
            ksp.getPC().setType("lu")
            ksp.getPC().setFactorSolverType("mumps")
            ksp.setUp()
            self._K, self._ksp = K, ksp
        return self._ksp

    def solve_constraints(self, constraints: CoarseConstraints):
        """Solve ``K u = C^T lam`` with ``C u = t``: the coarse state under a coupling's constraints.

        ``C`` is ``constraints.weights (x) I_3`` on the free surface nodes
        ``constraints.nodes`` (rows of :attr:`surface_points`), ``t`` the targets: the
        minimum-energy state that satisfies the constraints exactly (for one-node rows,
        the Dirichlet solution; :meth:`solve_rows`). Linear-elastic coarse model only.

        Returns
        -------
        (CoarseStep, dolfinx.fem.Function)
        """
        nodes = np.asarray(constraints.nodes, dtype=np.int64)
        W = np.asarray(constraints.weights, dtype=np.float64)
        C = W.shape[0]
        rows = np.zeros((3 * C, len(nodes), 3))
        for j in range(3):
            rows[j::3, :, j] = W  # row (c, j): sum_k W[c, k] u_j[node_k]
        targets = np.asarray(constraints.targets, dtype=np.float64).reshape(-1)
        step, u, _ = self.solve_rows(nodes, rows, targets, reason="linear constraints")
        return step, u

    def solve_rows(self, nodes, rows, targets, *, reason: str = "linear rows"):
        """Solve ``K u = A^T lam`` with ``A u = t`` for scalar constraint rows.

        Row r reads ``sum_k rows[r, k] . u[nodes[k]] = targets[r]`` (``rows`` (R, K, 3),
        ``nodes`` (K,) rows of :attr:`surface_points`). With K factorised once,
        ``X = K^-1 A^T`` costs R back-substitutions, ``S = A X`` is (R x R), ``lam = S^-1 t``
        and ``u = X lam``; ``lam[r]`` is the force of row r (along its coefficients).
        Linear-elastic coarse model only.

        Returns
        -------
        (CoarseStep, dolfinx.fem.Function, ndarray of shape (R,))
        """
        t0 = time.perf_counter()
        ksp = self._factorised()
        V, mine = self.V, self._mine
        nodes = np.asarray(nodes, dtype=np.int64)
        A = np.asarray(rows, dtype=np.float64)
        R = A.shape[0]
        local = (nodes >= mine.start) & (nodes < mine.stop)
        blocks = self.owned_free[nodes[local] - mine.start]
        b, x = fem.Function(V), fem.Function(V)
        bs = 3
        columns = []
        S = np.zeros((R, R))
        A_local = A[:, local, :]  # (R, k_local, 3)
        for r in range(R):
            b.x.array[:] = 0.0
            b.x.array.reshape(-1, bs)[blocks] = A_local[r]
            ksp.solve(b.x.petsc_vec, x.x.petsc_vec)
            x.x.scatter_forward()
            col = x.x.array.copy()
            columns.append(col)
            # S[r', r] = sum_k A[r', k] . x[node_k] (summed over ranks)
            S[:, r] = np.einsum("rkd,kd->r", A_local, col.reshape(-1, bs)[blocks])
        S = self.msh.comm.allreduce(S, op=MPI.SUM)
        lam = np.linalg.solve(S, np.asarray(targets, dtype=np.float64).reshape(-1)) if R else np.zeros(0)
        u_copy = fem.Function(V, name="u_coarse")
        u_copy.x.array[:] = np.asarray(columns).T @ lam if R else 0.0
        u_copy.x.scatter_forward()
        step = CoarseStep(constrained=int(len(nodes)), converged=True, reason=reason, iterations=1,
                          time=time.perf_counter() - t0)
        return step, u_copy, lam

    def solve_coupled(self, constraints: CoarseConstraints):
        """The coarse state under a coupling's constraints: :meth:`solve_constraints` for the
        linear model; a nonlinear model takes one-node (Dirichlet) constraints only."""
        if self.linear:
            return self.solve_constraints(constraints)
        if not constraints.is_dirichlet:
            raise ValueError(f"coarse.coupling: {constraints.coupling!r} imposes averaged constraints, which "
                             f"need coarse.model = 'linear-elastic' (got {self.model!r})")
        chosen = np.zeros(len(self.surface_points), dtype=bool)
        chosen[constraints.nodes] = True
        values = np.zeros((len(self.surface_points), 3))
        values[constraints.nodes] = constraints.targets
        return self.solve(chosen, values)

    def surface_values(self, u_fn) -> np.ndarray:
        """A displacement Function at the free surface nodes (:attr:`surface_points` order), on every rank:
        (F, 3)."""
        local = u_fn.x.array.reshape(-1, 3)[self.owned_free]
        return np.concatenate(self.msh.comm.allgather(local))

    def vertex_values(self, u_fn) -> np.ndarray:
        """A displacement Function at every mesh vertex (mesh_arrays order), on every rank: (P, 3)."""
        return gather_values(self.msh.comm, values_at_nodes(u_fn, self._local_nodes, self._cells),
                             self._order, len(self.nodes))


def solve_coarse(coarse_mesh_data, cfg, fine, *, comm=None, paraview_dir=None,
                 model: CoarseModel | None = None) -> CoarseSolve:
    """The coarse counterpart of every recorded step of a fine solve.

    Parameters
    ----------
    coarse_mesh_data : dolfinx.io.gmsh.MeshData or dolfinx.mesh.Mesh
        The scene's coarse mesh, on the same communicator as the fine one.
    cfg : SceneConfig
        Uses ``coarse.model``, ``coarse.degree``, ``object`` (materials, support).
    fine : FineSolve
        From :func:`~ddenrich.acquisition.fine.solve.solve_fine` in this process (its
        ``fields`` are needed).
    comm : MPI communicator, optional
        Must be the coarse mesh's.
    paraview_dir : path, optional
        Write ``coarse_<pattern>.xdmf`` there.
    model : CoarseModel, optional
        A model built earlier on this mesh and config (saves its setup).

    Returns
    -------
    CoarseSolve
        A step that does not converge is marked so (status "failed"); nothing raises on
        divergence.
    """
    t_start = time.perf_counter()
    msh = _as_mesh_data(coarse_mesh_data).mesh
    if comm is not None and MPI.Comm.Compare(comm, msh.comm) not in (MPI.IDENT, MPI.CONGRUENT):
        raise ValueError("comm: expected the coarse mesh's communicator")
    if len(fine.fields) != len(fine.recorded):
        raise ValueError("fine: expected a FineSolve of this process (its displacement fields are missing)")
    cm = model if model is not None else CoarseModel(coarse_mesh_data, cfg)
    X_all = cm.surface_points
    coupling = scene_coupling(cfg)
    start = np.asarray(fine.path.point) + fine.path.radius * np.asarray(fine.path.normal)

    steps, vertex_u, surface_u, constrained_pts, fields = [], [], [], [], []
    for rec, u_f in zip(fine.recorded, fine.fields):
        if coupling is not None:  # the run-time contract (ddenrich.runtime.Coupling)
            cons = coupling.constraints(fine.path.point, np.asarray(rec.centre) - start, cm.coarse_surface)
        else:  # the fine contact patch's nodes, with the fine displacement
            chosen = patch_nodes(X_all, fine.surface_points, rec.contact, cfg.mesh.fine_size)
            nodes = np.flatnonzero(chosen)
            cons = CoarseConstraints(nodes, np.eye(len(nodes)), eval_at_points(u_f, X_all[nodes]), "patch")
        constrained_pts.append(X_all[cons.nodes])
        step, u_copy = cm.solve_coupled(cons)
        steps.append(step)
        fields.append(u_copy)
        vertex_u.append(cm.vertex_values(u_copy))
        surface_u.append(eval_at_points(u_copy, fine.surface_points))

    result = CoarseSolve(
        status="ok" if all(s.converged for s in steps) else "failed",
        model=cm.model,
        degree=cm.degree,
        steps=steps,
        vertex_points=cm.vertex_points,
        vertex_displacement=vertex_u,
        surface_displacement=surface_u,
        constrained_points=constrained_pts,
        dofs=cm.dofs,
        wall_time=0.0,
        fields=fields,
    )
    if paraview_dir is not None and fields:
        write_fields(msh, fields, Path(paraview_dir) / f"coarse_{fine.pattern}.xdmf", name="u_coarse")
    result.wall_time = time.perf_counter() - t_start
    return result


def detail(fine, coarse) -> list[np.ndarray]:
    """The detail displacement of every recorded step (paper §3).

    d = u_fine - u_coarse at the fine surface vertices (rest positions).

    Parameters
    ----------
    fine : FineSolve
    coarse : CoarseSolve
        Its counterpart (same recorded steps).

    Returns
    -------
    list of ndarray of shape (S, 3)
        One per recorded step, rows as ``fine.surface_points``.
    """
    if len(coarse.surface_displacement) != len(fine.recorded):
        raise ValueError(
            f"coarse: expected the counterpart of the fine solve ({len(fine.recorded)} steps), got "
            f"{len(coarse.surface_displacement)}"
        )
    return [r.displacement - c for r, c in zip(fine.recorded, coarse.surface_displacement)]


def _free_surface(msh, free_points: np.ndarray, degree: int) -> CoarseSurface:
    """The :class:`CoarseSurface` of a coarse mesh's free surface dofs (see CoarseModel.coarse_surface)."""
    nodes, tets = mesh_arrays(msh, all_ranks=True)
    surf = boundary_surface(nodes, tets)
    at = nearest_rows(surf.points, free_points)  # dof coordinates equal the vertices up to rounding (P1)
    normals = surf.normals[at]
    triangles = None
    if degree == 1:
        where = np.full(len(surf.points), -1, dtype=np.int64)
        where[at] = np.arange(len(at))
        tri = where[surf.triangles]
        triangles = tri[(tri >= 0).all(axis=1)]
    return CoarseSurface(free_points, normals, triangles)
