"""The discrete contact problem of a fine solve: spaces, forms, boundary conditions, SNES, state.

One :class:`ContactProblem` is built per fine mesh (or truncated fine domain, see
``truncation.py``) and configuration, and can serve every pattern solved there: the tool
centre ``c`` and radius ``R`` are ``fem.Constant`` s, the tied patch and the Coulomb terms
are present when any pattern needs them (inactive with chi = 0 and mu = 0), and the state
is reset by the driver. Building it costs the form compilation (a JIT cache hit after the
first scene), the sparsity pattern and, at the first solve, MUMPS's symbolic analysis; a
problem kept for the next pattern at the same point skips all three (``solve.py`` keeps the
last one).

Boundary conditions: u = 0 on the clamped support; on a truncated domain, u = the far field
(the coarse counterpart's displacement, supplied by the caller at each load step) on the cut
facets; contact (penalty) on the remaining exterior facets, the free surface.
"""

from __future__ import annotations

import numpy as np
import ufl

from .._fenics import MPI, PETSc, dolfinx
from ..scene.materials import MATERIALS, MIXED_MATERIALS, material_regions
from . import contact
from .fields import (
    all_nodes,
    allreduce_array,
    exterior_facets,
    gather_nodes,
    gather_values,
    node_cells,
    support_facets,
    values_at_nodes,
)
from .solver_options import rigid_body_modes, solver_options

fem = dolfinx.fem

__all__ = ["ContactProblem", "FREE", "SUPPORT", "volume_quadrature_degree"]

#: Facet marks of the problem's boundary.
FREE, SUPPORT = 1, 2


def volume_quadrature_degree(degree: int, q: int) -> int:
    """Quadrature degree of the strain-energy integrals.

    ``q`` (``solver.quadrature_degree``) for P2 (F is linear in a cell; the DOLFINx
    snap-through demo shows 4 is enough where UFL estimates 35); for P1 the strain is
    constant in a cell, psi(F) too, and one point is exact, so degree 1.
    """
    return q if degree >= 2 else 1


def _min_det_F_expression(u, degree: int):
    import basix

    points, _ = basix.make_quadrature(basix.CellType.tetrahedron, degree)
    F = ufl.Identity(3) + ufl.grad(u)
    return fem.Expression(ufl.det(F), points)


def _cells_owned(msh) -> np.ndarray:
    return np.arange(msh.topology.index_map(msh.topology.dim).size_local, dtype=np.int32)


def _residual_satisfied_bcs(_snes, x, b, u, residual, bcs):
    """SNES residual F(x) with Dirichlet rows b_D = x_D - g_D.

    The driver keeps every state on its boundary values (the clamp is homogeneous and the
    far field is written into the state before each solve), so the residual needs no
    lifting (DOLFINx's lifting costs a Jacobian-kernel pass per residual, ~5x the residual).
    """
    dolfinx.la.petsc._ghost_update(x, PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
    fem.petsc.assign(x, u)
    with b.localForm() as b_local:
        b_local.set(0.0)
    fem.petsc.assemble_vector(b, residual)
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    fem.petsc.set_bc(b, bcs, x0=x, alpha=-1.0)
    b.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)


def _jacobian_blocked(_snes, x, J, P, u, jacobian, bcs, blocked):
    """SNES Jacobian assembled into the 3 x 3 block matrix ``blocked`` (BAIJ inserts a P1/P2
    displacement tangent in half the time of AIJ, measured) and copied into J (AIJ, what
    MUMPS factors; the copy keeps J's nonzero pattern, so the symbolic analysis is kept)."""
    dolfinx.la.petsc._ghost_update(x, PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
    fem.petsc.assign(x, u)
    blocked.zeroEntries()
    fem.petsc.assemble_matrix(blocked, jacobian, bcs, diag=1.0)
    blocked.assemble()
    blocked.convert("aij", out=J)


class KeptPreconditioner:
    """KSP pre-solve hook of ``solver.refresh_iterations``: keep the preconditioner
    (factorisation or AMG hierarchy) from one Newton iteration to the next, across load
    steps, and rebuild it only after a Krylov solve that did not converge within its
    iteration limit (``ksp_max_it`` = ``refresh_iterations``). SNES marks the preconditioner
    for a rebuild after every Jacobian assembly (lag 1); this hook, called at the start of
    each Krylov solve (before its set-up), overrides that. ``rebuilds`` counts the builds."""

    def __init__(self):
        self.rebuilds = 0

    def __call__(self, ksp, _b, _x):
        stale = self.rebuilds == 0 or ksp.getConvergedReason() < 0  # the previous solve's reason
        ksp.getPC().setReusePreconditioner(not stale)
        self.rebuilds += stale


class ContactProblem:
    """Spaces, forms, SNES and state of the fine solves on one mesh.

    Parameters
    ----------
    mesh_data : dolfinx.io.gmsh.MeshData
        The mesh to solve on (``.cell_tags`` / ``.physical_groups`` name the layers,
        ``.facet_tags`` may hold the support group).
    cfg : SceneConfig
        Uses ``object``, ``mesh.fine_size`` and ``mesh.degree``, ``solver``.
    frictions : set of str
        The tangential laws the problem must support ("none", "tied", "coulomb").
    prefix : str
        PETSc options prefix (unique per problem).
    cut_facets : ndarray of int32, optional
        Local facets of a truncated domain's cut, where u is prescribed (:meth:`set_far_field`).
    surface : tuple (nodes, points, rows), optional
        The surface the results are reported on (input indices, rest positions, rows of
        ``mesh_views.mesh_arrays``); default this mesh's exterior. A truncated domain reports
        on its parent mesh's surface; the rows it does not cover are ``~covered``.
    """

    def __init__(self, mesh_data, cfg, frictions, *, prefix: str, cut_facets=None, surface=None):
        self.cfg = cfg
        msh = mesh_data.mesh
        self.msh = msh
        self.comm = msh.comm
        scfg = cfg.solver
        self.mixed = scfg.formulation == "mixed"
        self.degree = 2 if self.mixed else cfg.mesh.degree
        self.has_tied = "tied" in frictions
        self.has_coulomb = "coulomb" in frictions
        self._spaces(msh)
        cut = np.zeros(0, np.int32) if cut_facets is None else np.asarray(cut_facets, dtype=np.int32)
        self._boundary(mesh_data, cfg, cut)
        residual, jacobian, tangential = self._forms(mesh_data, cfg)
        self._snes(residual, jacobian, scfg, prefix)
        self._measurements(cfg, tangential)
        self._surface(surface)
        n_dofs = self.W.dofmap.index_map.size_global * self.W.dofmap.index_map_bs
        self.dofs = int(n_dofs)

    # -- construction ------------------------------------------------------------------------

    def _spaces(self, msh):
        """Displacement P_k, or Taylor-Hood P2-P1 (u, p); the state w."""
        import basix.ufl

        cell = msh.basix_cell()
        Pu = basix.ufl.element("Lagrange", cell, self.degree, shape=(3,))
        if self.mixed:
            Pp = basix.ufl.element("Lagrange", cell, 1)
            self.W = fem.functionspace(msh, basix.ufl.mixed_element([Pu, Pp]))
            self.V, to_W = self.W.sub(0).collapse()
            self.V_to_W = np.asarray(to_W).reshape(-1)  # collapsed (unrolled) dof -> W dof
        else:
            self.W = fem.functionspace(msh, Pu)
            self.V = self.W
            self.V_to_W = None
        self.w = fem.Function(self.W, name="state")
        self.u_expr, self.p_expr = ufl.split(self.w) if self.mixed else (self.w, None)

    def _dofs_on(self, facets):
        """(dofs of W's displacement on the facets, as bc dof argument) for a Dirichlet BC."""
        fdim = self.msh.topology.dim - 1
        if self.mixed:
            return fem.locate_dofs_topological((self.W.sub(0), self.V), fdim, facets)
        return fem.locate_dofs_topological(self.W, fdim, facets)

    def _boundary(self, mesh_data, cfg, cut):
        """Clamp the support, prescribe the far field on the cut, contact on the rest."""
        msh = self.msh
        tdim = msh.topology.dim
        if cfg.object.support == "none":
            raise ValueError("object.support: the contact solve needs a clamped support, got 'none'")
        clamp = support_facets(mesh_data, cfg.object.support)
        n_clamp = self.comm.allreduce(len(clamp), op=MPI.SUM)
        n_cut = self.comm.allreduce(len(cut), op=MPI.SUM)
        if n_clamp == 0 and n_cut == 0:
            raise ValueError(f"object.support: no facets found for support {cfg.object.support!r}")
        ext = exterior_facets(msh)
        free = np.setdiff1d(np.setdiff1d(ext, clamp), cut)
        facets = np.concatenate([free, clamp]).astype(np.int32)
        marks = np.concatenate([np.full(len(free), FREE, np.int32), np.full(len(clamp), SUPPORT, np.int32)])
        order = np.argsort(facets)
        self.facet_tags = dolfinx.mesh.meshtags(msh, tdim - 1, facets[order], marks[order])
        self.free_facets = free
        self.clamp_facets = np.asarray(clamp, dtype=np.int32)
        if self.mixed:
            self.bcs = [fem.dirichletbc(fem.Function(self.V), self._dofs_on(clamp), self.W.sub(0))]
        else:
            self.bcs = [fem.dirichletbc(np.zeros(3, dtype=PETSc.ScalarType), self._dofs_on(clamp), self.W)]
        self.truncated = n_cut > 0
        self.cut_facets = cut
        if self.truncated:
            dofs = self._dofs_on(cut)
            self.g_cut = fem.Function(self.V, name="far field")
            if self.mixed:
                self.bcs.append(fem.dirichletbc(self.g_cut, dofs, self.W.sub(0)))
                self._cut_V = np.asarray(dofs[1], dtype=np.int32)  # blocked dofs of V
                self._cut_W = np.asarray(dofs[0], dtype=np.int32)
            else:
                self.bcs.append(fem.dirichletbc(self.g_cut, dofs))
                self._cut_V = self._cut_W = np.asarray(dofs, dtype=np.int32)
            self._cut_points = self._gathered_cut_points()

    def _gathered_cut_points(self):
        """Coordinates of the cut's displacement nodes, gathered on every rank, and this rank's rows."""
        X = self.V.tabulate_dof_coordinates()
        if self.mixed:  # collapsed V: 3 unrolled dofs per node; keep one per node
            nodes = np.unique(self._cut_V // 3)
        else:
            nodes = self._cut_V
        n_owned = self.V.dofmap.index_map.size_local
        owned = nodes[nodes < n_owned]
        pts = np.concatenate(self.comm.allgather(X[owned]))
        counts = self.comm.allgather(len(owned))
        start = int(np.sum(counts[: self.comm.rank]))
        self._cut_nodes = owned
        self._cut_rows = slice(start, start + len(owned))
        return pts

    def _forms(self, mesh_data, cfg):
        """Energy (layers + penalty contact [+ tied patch]), residual [+ Coulomb], Jacobian."""
        msh = self.msh
        scfg = cfg.solver
        q = scfg.quadrature_degree
        u, p = self.u_expr, self.p_expr
        cell_tags = getattr(mesh_data, "cell_tags", None)
        dx = ufl.Measure("dx", domain=msh, subdomain_data=cell_tags,
                         metadata={"quadrature_degree": volume_quadrature_degree(self.degree, q)})
        ds = ufl.Measure("ds", domain=msh, subdomain_data=self.facet_tags, metadata={"quadrature_degree": q})
        self.ds_free = ds(FREE)

        # Materials per layer (E, nu as Constants: one compiled form for every value)
        regions = material_regions(cfg.object, getattr(mesh_data, "physical_groups", None))
        F = ufl.Identity(3) + ufl.grad(u)
        self.F = F
        energy = 0
        self.material_constants = []
        for mat, tag in regions:
            E = fem.Constant(msh, PETSc.ScalarType(mat.E))
            nu = fem.Constant(msh, PETSc.ScalarType(mat.nu))
            self.material_constants.append((E, nu))
            psi = (MIXED_MATERIALS[mat.model].builder(F, p, E, nu) if self.mixed
                   else MATERIALS[mat.model].builder(F, E, nu))
            energy = energy + psi * (dx if tag is None else dx(tag))
        if cell_tags is None and len(regions) > 1:
            raise ValueError("object.layers: a layered object needs a mesh with cell tags")

        # Contact: penalty k = penalty * E_outer / h_fine
        E_outer = regions[0][0].E
        self.k_value = scfg.penalty * E_outer / cfg.mesh.fine_size
        self.k = fem.Constant(msh, PETSc.ScalarType(self.k_value))
        self.R = fem.Constant(msh, PETSc.ScalarType(1.0))
        self.c = fem.Constant(msh, np.zeros(3, dtype=PETSc.ScalarType))
        x = ufl.SpatialCoordinate(msh) + u
        self.x_expr = x
        energy = energy + contact.normal_penalty_energy(x, self.c, self.R, self.k, self.ds_free)
        if self.has_tied:
            self.Q1 = fem.functionspace(msh, ("Lagrange", 1))
            self.chi = fem.Function(self.Q1, name="patch")
            self.u_ref = fem.Function(self.V)
            self.c_ref = fem.Constant(msh, np.zeros(3, dtype=PETSc.ScalarType))
            energy = energy + contact.tied_energy(u, self.u_ref, self.c, self.c_ref, self.chi, self.k,
                                                  self.ds_free)
        self.energy = energy

        dw = ufl.TestFunction(self.W)
        residual = ufl.derivative(energy, self.w, dw)
        tangential = None
        if self.has_coulomb:
            self.u_n = fem.Function(self.V)
            self.c_n = fem.Constant(msh, np.zeros(3, dtype=PETSc.ScalarType))
            self.mu = fem.Constant(msh, PETSc.ScalarType(0.0))
            self.eps = fem.Constant(msh, PETSc.ScalarType(1.0))
            v = ufl.split(dw)[0] if self.mixed else dw
            residual = residual + contact.coulomb_residual(
                x, u, self.u_n, self.c, self.c_n, self.R, self.k, self.mu, self.eps, v, self.ds_free
            )
            n_s = contact.sphere_normal(x, self.c)
            wv = (u - self.u_n) - (self.c - self.c_n)
            wT = wv - ufl.dot(wv, n_s) * n_s
            tangential = -self.mu * contact.pressure(x, self.c, self.R,
                                                     self.k) * wT / ufl.sqrt(ufl.dot(wT, wT) + self.eps**2)
        if self.has_tied:  # the tied patch's traction on the body, -k chi (u - u_ref - (c - c_ref))
            t_tied = -self.k * self.chi * (u - self.u_ref - (self.c - self.c_ref))
            tangential = t_tied if tangential is None else tangential + t_tied
        self.residual = residual
        return residual, ufl.derivative(residual, self.w, ufl.TrialFunction(self.W)), tangential

    def _snes(self, residual, jacobian, scfg, prefix):
        opts = solver_options(scfg, symmetric=not self.has_coulomb)
        self.problem = fem.petsc.NonlinearProblem(
            residual, self.w, bcs=self.bcs, J=jacobian, petsc_options_prefix=prefix, petsc_options=opts
        )
        self.snes = self.problem.solver
        self.snes.setFunction(
            _residual_satisfied_bcs, self.problem.b, kargs={"u": self.w, "residual": self.problem.F,
                                                            "bcs": self.bcs}
        )
        self.snes.setConvergenceHistory(reset=True)
        self.A = self.problem.A
        if scfg.matrix == "baij" and not self.mixed:
            # the pattern is filled by a first assembly (an empty preallocated matrix would
            # be compressed to nothing by its assembly)
            self._blocked = fem.petsc.create_matrix(self.problem.J, kind="baij")
            self._blocked.zeroEntries()
            fem.petsc.assemble_matrix(self._blocked, self.problem.J, self.bcs, diag=1.0)
            self._blocked.assemble()
            self.A = PETSc.Mat()
            self._blocked.convert("aij", out=self.A)
            self.snes.setJacobian(_jacobian_blocked, self.A, self.A, kargs={
                "u": self.w, "jacobian": self.problem.J, "bcs": self.bcs, "blocked": self._blocked})
        if scfg.linear == "gamg" and self.mixed:
            raise ValueError("solver.linear: 'gamg' needs formulation = 'displacement' (the mixed system is "
                             "a saddle point); use 'mumps'")
        self.P = self.A
        if scfg.preconditioner == "gauss-newton":
            if self.mixed:
                raise ValueError("solver.preconditioner: 'gauss-newton' needs formulation = 'displacement', "
                                 "got 'mixed'")
            self.use_gauss_newton_preconditioner()
        if scfg.linear == "gamg":
            self.P.setNearNullSpace(rigid_body_modes(self.W))
        self.kept_preconditioner = None
        if scfg.refresh_iterations > 0:
            self.kept_preconditioner = KeptPreconditioner()
            self.snes.getKSP().setPreSolve(self.kept_preconditioner)

    def use_gauss_newton_preconditioner(self):
        """P = J - (the penalty's curvature term), rebuilt after each Jacobian assembly (the
        surface form only; P keeps J's nonzero pattern)."""
        du, v = ufl.TrialFunction(self.W), ufl.TestFunction(self.W)
        self._curvature_form = fem.form(contact.penalty_curvature(self.x_expr, self.c, self.R, self.k, du, v,
                                                                  self.ds_free))
        self._curvature = fem.petsc.create_matrix(self._curvature_form)
        self.P = self.A.duplicate(copy=True)
        jacobian, args, kargs = self.snes.getJacobian()[2]

        def both(snes, x, J, P):
            jacobian(snes, x, J, J, *args, **(kargs or {}))
            J.copy(P, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
            self._curvature.zeroEntries()
            fem.petsc.assemble_matrix(self._curvature, self._curvature_form, self.bcs, diag=0.0)
            self._curvature.assemble()
            P.axpy(-1.0, self._curvature, structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)

        self.snes.setJacobian(both, self.A, self.P)

    def _measurements(self, cfg, tangential):
        """Force forms, det F and gap expressions, the owned free facets."""
        import basix

        msh = self.msh
        tdim = msh.topology.dim
        q = cfg.solver.quadrature_degree
        self.force_forms = [
            fem.form(f) for f in contact.tool_force(self.x_expr, self.c, self.R, self.k, self.ds_free,
                                                    friction=tangential)
        ]
        self.u_fun = fem.Function(self.V, name="u")
        self.det_expr = _min_det_F_expression(self.u_fun, q)
        self.cells = _cells_owned(msh)
        # the gap at the contact quadrature points and the corners of every owned free
        # facet: the penetration, and which facets touch the tool
        pts, _ = basix.make_quadrature(basix.CellType.triangle, q)
        pts = np.vstack([pts, [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]])
        self.gap_expr = fem.Expression(contact.gap(self.x_expr, self.c, self.R), pts)
        msh.topology.create_connectivity(tdim, tdim - 1)
        n_facets = msh.topology.index_map(tdim - 1).size_local
        self.owned_free = self.free_facets[self.free_facets < n_facets].astype(np.int32)
        self.free_pairs = np.asarray(
            fem.compute_integration_domains(fem.IntegralType.exterior_facet, msh.topology, self.owned_free)
        ).reshape(-1, 2)

    def _surface(self, surface):
        """The reported surface and the part of it this mesh covers (its free + clamped facets)."""
        msh = self.msh
        fdim = msh.topology.dim - 1
        own = np.concatenate([self.free_facets, self.clamp_facets]).astype(np.int32)
        geo = dolfinx.mesh.entities_to_geometry(msh, fdim, own) if len(own) else np.zeros((0, 3), np.int32)
        nodes, points, local, order = gather_nodes(msh, geo.ravel())
        if surface is None:
            every = all_nodes(msh)[0]
            self.s_nodes, self.s_points = nodes, points
            self.s_rows = np.searchsorted(every, nodes)
            self.s_covered = np.ones(len(nodes), dtype=bool)
            self.s_order = order
        else:
            self.s_nodes, self.s_points, self.s_rows = surface
            rows = np.searchsorted(self.s_nodes, nodes)
            if (len(nodes) and (rows.max() >= len(self.s_nodes) or not np.array_equal(self.s_nodes[rows],
                                                                                      nodes))):
                raise RuntimeError("truncated domain: its surface is not part of the parent mesh's surface")
            self.s_covered = np.zeros(len(self.s_nodes), dtype=bool)
            self.s_covered[rows] = True
            self.s_order = rows[order]
        self.s_local = local
        self.node_cells = node_cells(msh)

    # -- state -----------------------------------------------------------------------------

    def use_path(self, path) -> None:
        """Set the tool radius of a load path (the centre is set per step)."""
        self.R.value = float(path.radius)

    def displacement(self) -> "fem.Function":
        """The current displacement as a Function of V (a copy for the mixed form)."""
        if self.mixed:
            self.u_fun.x.array[:] = self.w.x.array[self.V_to_W]
        else:
            self.u_fun.x.array[:] = self.w.x.array
        self.u_fun.x.scatter_forward()
        return self.u_fun

    def copy_displacement(self) -> "fem.Function":
        u = fem.Function(self.V, name="u")
        u.x.array[:] = self.displacement().x.array
        return u

    def save(self) -> np.ndarray:
        return self.w.x.array.copy()

    def restore(self, state: np.ndarray) -> None:
        self.w.x.array[:] = state
        self.w.x.scatter_forward()

    @property
    def cut_points(self) -> np.ndarray:
        """(M, 3) rest positions of the cut's displacement nodes (every rank, the same array)."""
        return self._cut_points if self.truncated else np.zeros((0, 3))

    def set_far_field(self, values: np.ndarray) -> None:
        """Prescribe u on the cut, (M, 3) rows as :attr:`cut_points`, in the BC and the state."""
        if not self.truncated:
            return
        values = np.asarray(values, dtype=np.float64).reshape(-1, 3)
        g = self.g_cut.x.array.reshape(-1, 3)
        g[self._cut_nodes] = values[self._cut_rows]
        self.g_cut.x.scatter_forward()
        flat = self.g_cut.x.array
        if self.mixed:
            self.w.x.array[self._cut_W] = flat[self._cut_V]
        else:
            cut = self._cut_V
            self.w.x.array.reshape(-1, 3)[cut] = g[cut]
        self.w.x.scatter_forward()

    # -- measurements ------------------------------------------------------------------------

    def min_det_F(self) -> float:
        self.displacement()
        if len(self.cells):
            vals = self.det_expr.eval(self.msh, self.cells)
            local = float(np.min(vals)) if np.all(np.isfinite(vals)) else -np.inf
        else:
            local = np.inf
        return self.comm.allreduce(local, op=MPI.MIN)

    def facet_gaps(self) -> np.ndarray:
        """Gap at the quadrature points and corners of each owned free facet: (f, n_points)."""
        if len(self.free_pairs) == 0:
            return np.zeros((0, self.gap_expr.X().shape[0]))
        return self.gap_expr.eval(self.msh, self.free_pairs).reshape(len(self.free_pairs), -1)

    def penetration(self, gaps=None) -> float:
        """max(0, -min g) over the contact quadrature points (where the penalty acts)."""
        gaps = self.facet_gaps() if gaps is None else gaps
        local = float(max(0.0, -gaps.min())) if gaps.size else 0.0
        return self.comm.allreduce(local, op=MPI.MAX)

    def contact_facets(self, gaps=None) -> np.ndarray:
        """Owned free facets with a quadrature point or corner in contact (g <= 0)."""
        gaps = self.facet_gaps() if gaps is None else gaps
        return self.owned_free[gaps.min(axis=1) <= 0.0] if gaps.size else self.owned_free[:0]

    def contact_vertices(self, facets) -> np.ndarray:
        """(S,) bool over the surface vertices: vertices of the given facets (all ranks)."""
        tdim = self.msh.topology.dim
        geo = (dolfinx.mesh.entities_to_geometry(self.msh, tdim - 1, facets) if len(facets)
               else np.zeros((0, 3), np.int32))
        gidx = np.asarray(self.msh.geometry.input_global_indices,
                          dtype=np.int64)[np.unique(geo.ravel()).astype(np.int32)]
        mark = np.zeros(len(self.s_nodes), dtype=np.int8)
        rows = np.searchsorted(self.s_nodes, gidx)
        ok = (rows < len(self.s_nodes)) & (self.s_nodes[np.minimum(rows, len(self.s_nodes) - 1)] == gidx)
        mark[rows[ok]] = 1
        return allreduce_array(self.comm, mark, MPI.MAX).astype(bool)

    def force(self) -> np.ndarray:
        return np.array([self.comm.allreduce(fem.assemble_scalar(f), op=MPI.SUM) for f in self.force_forms])

    def surface_displacement(self, u=None) -> np.ndarray:
        """(S, 3) displacement at the reported surface vertices (0 where not ``s_covered``)."""
        u = self.displacement() if u is None else u
        local = values_at_nodes(u, self.s_local, self.node_cells)
        return gather_values(self.comm, local, self.s_order, len(self.s_nodes))

    def set_patch(self, centre: np.ndarray) -> int:
        """chi = 1 at the P1 nodes of the free facets in contact with the tool, else 0.

        Returns the number of patch nodes.
        """
        self.c.value[:] = centre
        facets = self.contact_facets()
        chi = self.chi.x
        chi.array[:] = 0.0
        # collective (it resolves dofs on shared entities): every rank calls it, also one
        # that owns no contact facet (skipping it there deadlocked a 2-rank shear whose patch
        # lay on one rank's part of the mesh)
        dofs = fem.locate_dofs_topological(self.Q1, self.msh.topology.dim - 1,
                                           np.asarray(facets, dtype=np.int32))
        chi.array[dofs] = 1.0
        chi.scatter_reverse(dolfinx.la.InsertMode.add)
        np.minimum(chi.array, 1.0, out=chi.array)
        chi.scatter_forward()
        n_local = self.Q1.dofmap.index_map.size_local
        return int(self.comm.allreduce(int(chi.array[:n_local].sum()), op=MPI.SUM))

    # -- one Newton solve ---------------------------------------------------------------------

    def newton(self) -> tuple[int, int, list, int]:
        """One SNES solve: (reason, Newton iterations, residual norms, linear iterations)."""
        self.snes.setConvergenceHistory(reset=True)
        try:
            self.problem.solve()
        except PETSc.Error:  # a failed factorisation etc.: a diverged step
            return -100, self.snes.getIterationNumber(), [], self.snes.getLinearSolveIterations()
        reason = self.snes.getConvergedReason()
        its = self.snes.getIterationNumber()
        hist = self.snes.getConvergenceHistory()[0]
        return reason, its, [float(r) for r in hist[: its + 1]], self.snes.getLinearSolveIterations()
