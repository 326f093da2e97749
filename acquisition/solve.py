"""The fine hyperelastic contact solve: a rigid tool pressed into (and dragged over) a mesh.

Physics (rest configuration Omega, free surface Gamma, clamped support Gamma_D):

    find u with u = 0 on Gamma_D minimising (quasi-statically, step by step)
        Pi(u) = sum_layers int_Omega_l psi_l(F) dV  +  Pi_N(u)  [+ Pi_T(u)]
    F = I + grad u,  psi_l the layer's strain energy (``materials.py``),
    Pi_N the penalty on the gap to the rigid sphere, Pi_T the tied patch of a drag and,
    for Coulomb friction, a frictional residual (``contact.py``).

The tool's centre follows a :class:`~ddenrich.acquisition.patterns.LoadPath`. Each stage is
traversed by adaptive load stepping: an increment of the load fraction is tried with SNES
Newton (line search ``solver.line_search``), starting from the secant extrapolation of the
last two converged states (the first increment of a stage is capped at
``solver.first_increment`` x ``mesh.fine_size``); a step that does not converge, whose
state is not finite, whose solution has min det F <= 0 at a quadrature point, or whose
penetration exceeds ``PASS_THROUGH`` x the depth (the tool passed through a mesh too coarse
for it) is rejected and halved; an easy step (at most ``solver.easy_iterations``
iterations) grows the next increment by ``solver.grow`` up to ``solver.max_step``; an
increment below ``solver.min_step`` ends the stage as failed, with diagnostics, and the
solve returns (it never raises on divergence). Steps land exactly on the pattern's
recorded loads (depths, drags), whose converged states are the examples. Measurements and
defaults: docs/METHOD.md §11.

Entry points: :func:`solve_fine`, then :func:`ddenrich.acquisition.coarse.solve_coarse`
and :func:`ddenrich.acquisition.coarse.detail`.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import ufl

from ._fenics import MPI, PETSc, dolfinx
from . import contact
from .materials import MATERIALS, MIXED_MATERIALS, material_regions
from .patterns import LoadPath, Stage, build_load_path

fem = dolfinx.fem

__all__ = [
    "FineSolve",
    "RecordedStep",
    "StepRecord",
    "solve_fine",
    "solver_options",
    "surface_nodes",
    "all_nodes",
    "gather_nodes",
    "eval_at_points",
    "allreduce_array",
]

_counter = itertools.count()

#: A converged step whose penetration exceeds this fraction of the current depth is
#: rejected (the tool passed through a mesh too coarse to resolve it).
PASS_THROUGH = 0.2

#: SNES converged reasons by value (for diagnostics)
_REASONS = {
    v: k
    for k, v in vars(PETSc.SNES.ConvergedReason).items()
    if not k.startswith("_") and isinstance(v, int)
}


# -- records ----------------------------------------------------------------------------


@dataclass
class StepRecord:
    """One attempted load step (accepted or rejected).

    Attributes
    ----------
    stage : int
        Index of the stage in the load path; ``stage_name`` "press" or "drag".
    quantity : str
        "depth" or "drag"; ``value`` its value at this step (length), ``t`` the stage's
        load fraction, ``increment`` the fraction tried.
    centre : ndarray of shape (3,)
        Tool centre.
    converged : bool
        SNES converged, the solution is finite and min det F > 0 (the step was accepted).
    reason : str
        SNES converged reason (e.g. CONVERGED_FNORM_RELATIVE, DIVERGED_MAX_IT, or
        "det F <= 0").
    iterations : int
        Newton iterations; ``residuals`` the residual norm history (iterations + 1 values).
    time : float
        Wall time of the step (s).
    linear_iterations : int
        Krylov iterations of the step (1 per Newton iteration for a direct solve).
    penetration : float
        Largest penetration max(0, -g) into the tool over the contact quadrature points
        and facet corners of the free surface (length).
    force : ndarray of shape (3,)
        Force the tool exerts on the body (N); ``normal_force`` = -force . n (>0 pressing).
    min_det_F : float
        Smallest det F at the quadrature points.
    """

    stage: int
    stage_name: str
    quantity: str
    t: float
    value: float
    increment: float
    centre: np.ndarray
    converged: bool
    reason: str
    iterations: int
    residuals: list
    time: float
    linear_iterations: int = 0
    penetration: float = float("nan")
    force: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    normal_force: float = float("nan")
    min_det_F: float = float("nan")

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["centre"] = np.asarray(self.centre).tolist()
        d["force"] = np.asarray(self.force).tolist()
        d["residuals"] = [float(r) for r in self.residuals]
        return d


@dataclass
class RecordedStep:
    """A converged step that is an example.

    Attributes
    ----------
    stage : int
        Stage index; ``quantity`` ("depth"/"drag") and ``value`` its load.
    params : dict
        The pattern's load of this example: {"depth": d} for a press/probe,
        {"depth": d, "drag": s, "direction": [e_x, e_y, e_z], "direction_index": k} for a
        shear.
    centre : ndarray of shape (3,)
        Tool centre.
    displacement : ndarray of shape (S, 3)
        Fine displacement at the fine surface vertices (``FineSolve.surface_points``).
    contact : ndarray of shape (S,), bool
        The contact patch: vertices of the free facets with a quadrature point (or a
        corner) inside the tool, g <= 0.
    force, normal_force, penetration, min_det_F
        As in :class:`StepRecord`.
    step : int
        Index of its :class:`StepRecord` in ``FineSolve.steps``.
    """

    stage: int
    quantity: str
    value: float
    params: dict
    centre: np.ndarray
    displacement: np.ndarray
    contact: np.ndarray
    force: np.ndarray
    normal_force: float
    penetration: float
    min_det_F: float
    step: int


@dataclass
class FineSolve:
    """Result of :func:`solve_fine`.

    Attributes
    ----------
    status : str
        "ok" when every recorded load of the pattern converged, else "failed" (some stage
        reached the step floor; its converged examples are still in ``recorded``, the
        unreached ones in ``missing``, the reason in ``diagnostics``).
    pattern : str
        The pattern kind; ``path`` the :class:`LoadPath`.
    steps : list of StepRecord
        Every attempted load step in order (rejected ones included).
    recorded : list of RecordedStep
        The examples (converged recorded loads) in path order.
    missing : list of dict
        The recorded loads not reached: {"stage", "quantity", "value", "params"}.
    surface_nodes : ndarray of shape (S,), int64
        Input (mesh-file) indices of the fine surface vertices, increasing.
    surface_vertices : ndarray of shape (S,), int64
        The same vertices as rows of ``meshing.mesh_arrays(fine mesh)``'s nodes.
    surface_points : ndarray of shape (S, 3)
        Their rest positions.
    dofs : int
        Global number of unknowns.
    diagnostics : dict
        For a failed solve: "stage", "quantity", "last_converged_load",
        "attempted_load", "increment", "reason", "residuals" (last attempt's history),
        "min_det_F" (last attempt, nan when not computed), "last_converged_min_det_F".
    wall_time : float
        Seconds for the whole solve (setup included).
    penalty : float
        The contact penalty k (Pa/m).
    fields : list
        The displacement Functions of the recorded steps (live DOLFINx objects, for the
        coarse counterpart and the ParaView output in the same process).
    """

    status: str
    pattern: str
    path: LoadPath
    steps: list
    recorded: list
    missing: list
    surface_nodes: np.ndarray
    surface_vertices: np.ndarray
    surface_points: np.ndarray
    dofs: int
    diagnostics: dict
    wall_time: float
    penalty: float
    formulation: str = "displacement"
    degree: int = 2
    fields: list = field(default_factory=list, repr=False)

    @property
    def newton_iterations(self) -> int:
        """Newton iterations of all attempted steps."""
        return sum(s.iterations for s in self.steps)

    @property
    def max_penetration(self) -> float:
        """Largest penetration of the accepted steps (length)."""
        ok = [s.penetration for s in self.steps if s.converged]
        return max(ok) if ok else float("nan")

    @property
    def max_relative_penetration(self) -> float:
        """Largest penetration / depth over the recorded steps (the < 1 % criterion)."""
        rel = [r.penetration / r.params["depth"] for r in self.recorded if r.params.get("depth", 0) > 0]
        return max(rel) if rel else float("nan")

    def summary(self) -> str:
        """One line: pattern, DOFs, steps (cuts), Newton iterations, time, contact, status."""
        ok = [s for s in self.steps if s.converged]
        cuts = len(self.steps) - len(ok)
        last = ok[-1] if ok else None
        pen = self.max_penetration
        rel = self.max_relative_penetration
        text = (
            f"fine {self.pattern} at {np.array2string(self.path.point, precision=4)}: "
            f"{self.dofs} DOFs ({self.formulation}, P{self.degree}), {len(ok)} steps ({cuts} cut), "
            f"{self.newton_iterations} Newton its, {self.wall_time:.1f} s, "
            f"{len(self.recorded)}/{len(self.recorded) + len(self.missing)} examples, "
            f"max penetration {pen:.3g} (max {100 * rel:.2f} % of the depth)"
        )
        if last is not None:
            text += f", |F| {np.linalg.norm(last.force):.4g} N, min det F {min(s.min_det_F for s in ok):.3f}"
        text += f": {self.status}"
        if self.status != "ok":
            d = self.diagnostics
            text += (
                f" ({d.get('reason')} at {d.get('quantity')} {d.get('attempted_load', float('nan')):.4g}, "
                f"last converged {d.get('last_converged_load', float('nan')):.4g})"
            )
        return text


# -- PETSc options ----------------------------------------------------------------------


def solver_options(solver_cfg, *, symmetric: bool = True) -> dict:
    """SNES/KSP/PC options for a :class:`~ddenrich.acquisition.config.SolverConfig`.

    - ``linear = "mumps"`` / ``"superlu_dist"``: direct LU (``preonly``). With
      ``lag_jacobian = n > 1`` the LU factors are refreshed every n Newton iterations and
      used as the preconditioner of GMRES on the current Jacobian (lagged
      preconditioner: the Jacobian is still assembled every iteration, so Newton stays
      Newton; only the factorisation, the expensive part, is lagged).
    - ``linear = "gamg"``: GMRES with smoothed-aggregation AMG (Chebyshev/SOR smoothing)
      and the six rigid-body modes as the near-nullspace; ``lag_jacobian`` lags the AMG
      setup the same way.
    """
    s = solver_cfg
    opts = {
        "snes_type": "newtonls",
        "snes_linesearch_type": s.line_search,
        "snes_rtol": s.rtol,
        "snes_atol": s.atol,
        "snes_stol": 0.0,
        "snes_max_it": s.max_newton,
        "snes_max_funcs": 100000,
        "snes_lag_preconditioner": s.lag_jacobian,
    }
    if s.linear in ("mumps", "superlu_dist"):
        opts.update({"pc_type": "lu", "pc_factor_mat_solver_type": s.linear})
        if s.lag_jacobian > 1:
            opts.update({"ksp_type": "gmres", "ksp_rtol": 1e-10, "ksp_atol": 1e-14, "ksp_max_it": 200, "ksp_gmres_restart": 200})
        else:
            opts["ksp_type"] = "preonly"
        if s.linear == "mumps":
            opts["mat_mumps_icntl_14"] = 100  # workspace headroom for penalty-stiff rows
    else:
        # GMRES, not CG: away from equilibrium the hyperelastic tangent can be indefinite
        # (CG broke down on 5 of 17 pillow press steps, measured); SOR smoothing halved
        # the Krylov iterations against Chebyshev/Jacobi.
        opts.update(
            {
                "ksp_type": "gmres",
                "ksp_gmres_restart": 200,
                "ksp_rtol": 1e-8,
                "ksp_atol": 1e-14,
                "ksp_max_it": 1000,
                "pc_type": "gamg",
                "pc_gamg_type": "agg",
                "pc_gamg_threshold": 0.01,
                "pc_gamg_agg_nsmooths": 1,
                "mg_levels_ksp_type": "chebyshev",
                "mg_levels_pc_type": "sor",
                "mg_levels_ksp_max_it": 3,
            }
        )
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


# -- mesh helpers -------------------------------------------------------------------------


def _as_mesh_data(mesh_data):
    if isinstance(mesh_data, dolfinx.mesh.Mesh):
        return dolfinx.io.gmsh.MeshData(mesh_data, None, None, None, None, {})
    return mesh_data


def _exterior_facets(msh) -> np.ndarray:
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim - 1, tdim)
    return dolfinx.mesh.exterior_facet_indices(msh.topology)


def support_facets(mesh_data, support: str) -> np.ndarray:
    """Local indices of the clamped facets.

    ``support = "bottom"``: a physical surface group named "bottom" or "support" when the
    mesh has one, else the exterior facets lying in the plane z = min z (within 1e-6 of
    the object's extent); another name: that physical surface group.
    """
    msh = mesh_data.mesh
    tdim = msh.topology.dim
    groups = dict(getattr(mesh_data, "physical_groups", None) or {})
    ftags = getattr(mesh_data, "facet_tags", None)
    names = [support] if support != "bottom" else ["bottom", "support"]
    for name in names:
        if name in groups and ftags is not None:
            dim, tag = groups[name]
            if dim == tdim - 1:
                return ftags.find(tag)
    if support != "bottom":
        raise ValueError(
            f"object.support: expected 'bottom', 'none' or a physical surface group of the mesh, got {support!r} "
            f"(surface groups: {sorted(n for n, g in groups.items() if g[0] == tdim - 1)})"
        )
    x = msh.geometry.x
    comm = msh.comm
    zmin = comm.allreduce(x[:, 2].min() if len(x) else np.inf, op=MPI.MIN)
    zmax = comm.allreduce(x[:, 2].max() if len(x) else -np.inf, op=MPI.MAX)
    tol = 1e-6 * max(zmax - zmin, 1e-300)
    ext = _exterior_facets(msh)
    on_plane = dolfinx.mesh.locate_entities_boundary(msh, tdim - 1, lambda p: np.abs(p[2] - zmin) <= tol)
    return np.intersect1d(ext, on_plane)


def gather_nodes(msh, local: np.ndarray):
    """Gather a set of owned local geometry nodes on every rank, in input (file) order.

    Parameters
    ----------
    local : ndarray of int
        Local geometry node indices (ghosts are dropped).

    Returns
    -------
    nodes : ndarray of shape (S,), int64
        Their input (mesh-file) indices, increasing.
    points : ndarray of shape (S, 3)
        Their rest positions.
    local : ndarray of shape (s,), int32
        This rank's owned ones.
    order : ndarray of shape (s,), int64
        Their rows in ``nodes`` (``gathered[order] = local values``).
    """
    comm = msh.comm
    n_owned = msh.geometry.index_map().size_local
    local = np.unique(np.asarray(local)).astype(np.int32)
    local = local[local < n_owned]
    gidx = np.asarray(msh.geometry.input_global_indices, dtype=np.int64)[local]
    all_idx = np.concatenate(comm.allgather(gidx))
    all_pts = np.concatenate(comm.allgather(np.asarray(msh.geometry.x[local], dtype=np.float64)))
    perm = np.argsort(all_idx, kind="stable")
    nodes = all_idx[perm]
    points = all_pts[perm]
    order = np.searchsorted(nodes, gidx)
    return nodes, points, local, order


def all_nodes(msh):
    """Every geometry node, gathered in input order (the order of ``meshing.mesh_arrays``)."""
    return gather_nodes(msh, np.arange(msh.geometry.index_map().size_local, dtype=np.int32))


def surface_nodes(msh):
    """The mesh's surface vertices (nodes of exterior facets), gathered on every rank.

    Returns ``(nodes, points, local, order)`` as :func:`gather_nodes`; ``nodes`` are
    input (mesh-file) indices, increasing.
    """
    tdim = msh.topology.dim
    ext = _exterior_facets(msh)
    geo = dolfinx.mesh.entities_to_geometry(msh, tdim - 1, ext)
    return gather_nodes(msh, geo.ravel())


def allreduce_array(comm, array: np.ndarray, op) -> np.ndarray:
    """Element-wise Allreduce of a numpy array (op = MPI.SUM, MPI.MIN, MPI.MAX)."""
    array = np.ascontiguousarray(array)
    out = np.empty_like(array)
    comm.Allreduce(array, out, op=op)
    return out


def gather_values(comm, local_values: np.ndarray, order: np.ndarray, n: int) -> np.ndarray:
    """Assemble per-rank rows ``local_values`` (s, k) at rows ``order`` of an (n, k) array on every rank."""
    k = local_values.shape[1] if local_values.ndim == 2 else 1
    out = np.zeros((n, k))
    out[order] = local_values.reshape(-1, k)
    return allreduce_array(comm, out, MPI.SUM)


def node_cells(msh) -> np.ndarray:
    """A cell containing each local geometry node: (n_nodes,) int32."""
    dofmap = msh.geometry.dofmaps[0]
    out = np.full(msh.geometry.x.shape[0], -1, dtype=np.int32)
    out[dofmap.ravel()] = np.repeat(np.arange(dofmap.shape[0], dtype=np.int32), dofmap.shape[1])
    return out


def values_at_nodes(u, local_nodes, cells) -> np.ndarray:
    """Values of a Function at local geometry nodes (exact nodal evaluation): (s, bs)."""
    msh = u.function_space.mesh
    if len(local_nodes) == 0:
        return np.zeros((0, u.function_space.dofmap.index_map_bs))
    return u.eval(msh.geometry.x[local_nodes], cells[local_nodes])


def eval_at_points(u, points: np.ndarray, *, padding: float = 0.0) -> np.ndarray:
    """Evaluate a Function at arbitrary points, in parallel; every rank gets all values.

    Each rank evaluates the points that fall in its owned cells (bounding-box tree +
    collision); a point in several ranks' cells gets the average. A point outside the
    mesh (a fine surface vertex beyond the faceted coarse surface) takes the value
    extrapolated from its closest cell (``compute_closest_entity``; the closest over all
    ranks wins).

    Parameters
    ----------
    u : dolfinx.fem.Function
    points : ndarray of shape (M, 3)
        The same array on every rank.

    Returns
    -------
    ndarray of shape (M, value_size)
    """
    V = u.function_space
    msh = V.mesh
    comm = msh.comm
    tdim = msh.topology.dim
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    bs = int(np.prod(u.ufl_shape)) if u.ufl_shape else 1
    M = len(pts)
    n_owned = msh.topology.index_map(tdim).size_local
    owned = np.arange(n_owned, dtype=np.int32)
    tree = dolfinx.geometry.bb_tree(msh, tdim, padding=padding, entities=owned)
    cand = dolfinx.geometry.compute_collisions_points(tree, pts)
    coll = dolfinx.geometry.compute_colliding_cells(msh, cand, pts)
    offsets = coll.offsets
    has = np.diff(offsets) > 0
    cells = np.full(M, -1, dtype=np.int32)
    cells[has] = coll.array[offsets[:-1][has]]
    vals = np.zeros((M, bs))
    if has.any():
        vals[has] = u.eval(pts[has], cells[has]).reshape(-1, bs)
    count = has.astype(np.float64)
    vals = allreduce_array(comm, vals, MPI.SUM)
    count = allreduce_array(comm, count, MPI.SUM)
    miss = count == 0
    if miss.any():
        q = pts[miss]
        if n_owned > 0:
            mid = dolfinx.geometry.create_midpoint_tree(msh, tdim, owned)
            closest = dolfinx.geometry.compute_closest_entity(tree, mid, msh, q)
            d2 = dolfinx.geometry.squared_distance(msh, tdim, closest, q)
        else:
            closest = np.full(len(q), -1, dtype=np.int32)
            d2 = np.full(len(q), np.inf)
        dmin = allreduce_array(comm, np.asarray(d2, dtype=np.float64), MPI.MIN)
        rank = np.where(d2 <= dmin, comm.rank, comm.size)
        winner = allreduce_array(comm, rank.astype(np.int64), MPI.MIN)
        mine = (winner == comm.rank) & (closest >= 0)
        extra = np.zeros((len(q), bs))
        if mine.any():
            extra[mine] = u.eval(q[mine], closest[mine]).reshape(-1, bs)
        extra = allreduce_array(comm, extra, MPI.SUM)
        vals[miss] = extra
        count[miss] = 1.0
    return vals / count[:, None]


def volume_quadrature_degree(degree: int, q: int) -> int:
    """Quadrature degree of the strain-energy integrals.

    ``q`` (``solver.quadrature_degree``) for P2 (F is linear in a cell; the DOLFINx
    snap-through demo shows 4 is enough where UFL estimates 35); for P1 the strain is
    constant in a cell, psi(F) too, and one point is exact, so degree 1.
    """
    return q if degree >= 2 else 1


def _min_det_F_expression(u, degree: int):
    import basix

    msh = u.function_space.mesh
    points, _ = basix.make_quadrature(basix.CellType.tetrahedron, degree)
    F = ufl.Identity(3) + ufl.grad(u)
    return fem.Expression(ufl.det(F), points)


def _cells_owned(msh) -> np.ndarray:
    return np.arange(msh.topology.index_map(msh.topology.dim).size_local, dtype=np.int32)


def _residual_homogeneous_bcs(_snes, x, b, u, residual, bcs):
    """SNES residual F(x) with homogeneous Dirichlet rows b_D = x_D (x satisfies them)."""
    dolfinx.la.petsc._ghost_update(x, PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
    fem.petsc.assign(x, u)
    with b.localForm() as b_local:
        b_local.set(0.0)
    fem.petsc.assemble_vector(b, residual)
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    fem.petsc.set_bc(b, bcs, x0=x, alpha=-1.0)
    b.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)


# -- the contact problem --------------------------------------------------------------------


class _ContactProblem:
    """Spaces, forms, SNES and state of one fine solve (internal)."""

    def __init__(self, mesh_data, cfg, path: LoadPath, *, prefix: str):
        self.cfg = cfg
        self.path = path
        msh = mesh_data.mesh
        self.msh = msh
        self.comm = msh.comm
        tdim = msh.topology.dim
        scfg = cfg.solver
        self.mixed = scfg.formulation == "mixed"
        self.degree = 2 if self.mixed else cfg.mesh.degree
        q = scfg.quadrature_degree

        # Spaces: displacement P_k (or Taylor-Hood P2-P1 u-p)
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
        if self.mixed:
            u, p = ufl.split(self.w)
        else:
            u, p = self.w, None
        self.u_expr = u

        # Boundary: clamp the support, contact on the rest of the exterior
        clamp = support_facets(mesh_data, cfg.object.support) if cfg.object.support != "none" else None
        if clamp is None:
            raise ValueError("object.support: the contact solve needs a clamped support, got 'none'")
        n_clamp = self.comm.allreduce(len(clamp), op=MPI.SUM)
        if n_clamp == 0:
            raise ValueError(f"object.support: no facets found for support {cfg.object.support!r}")
        ext = _exterior_facets(msh)
        free = np.setdiff1d(ext, clamp)
        facets = np.concatenate([free, clamp]).astype(np.int32)
        marks = np.concatenate([np.full(len(free), 1, np.int32), np.full(len(clamp), 2, np.int32)])
        order = np.argsort(facets)
        self.facet_tags = dolfinx.mesh.meshtags(msh, tdim - 1, facets[order], marks[order])
        self.free_facets = free
        Wu = self.W.sub(0) if self.mixed else self.W
        if self.mixed:
            clamp_dofs = fem.locate_dofs_topological((self.W.sub(0), self.V), tdim - 1, clamp)
            zero = fem.Function(self.V)
            self.bcs = [fem.dirichletbc(zero, clamp_dofs, self.W.sub(0))]
        else:
            clamp_dofs = fem.locate_dofs_topological(self.W, tdim - 1, clamp)
            self.bcs = [fem.dirichletbc(np.zeros(3, dtype=PETSc.ScalarType), clamp_dofs, self.W)]
        del Wu

        cell_tags = getattr(mesh_data, "cell_tags", None)
        dx = ufl.Measure("dx", domain=msh, subdomain_data=cell_tags, metadata={"quadrature_degree": volume_quadrature_degree(self.degree, q)})
        ds = ufl.Measure("ds", domain=msh, subdomain_data=self.facet_tags, metadata={"quadrature_degree": q})
        self.ds_free = ds(1)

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
            if self.mixed:
                psi = MIXED_MATERIALS[mat.model].builder(F, p, E, nu)
            else:
                psi = MATERIALS[mat.model].builder(F, E, nu)
            energy = energy + psi * (dx if tag is None else dx(tag))
        if cell_tags is None and len(regions) > 1:
            raise ValueError("object.layers: a layered object needs a mesh with cell tags")

        # Contact: penalty k = penalty * E_outer / h_fine
        E_outer = regions[0][0].E
        self.k_value = scfg.penalty * E_outer / cfg.mesh.fine_size
        self.k = fem.Constant(msh, PETSc.ScalarType(self.k_value))
        self.R = fem.Constant(msh, PETSc.ScalarType(path.radius))
        self.c = fem.Constant(msh, np.zeros(3, dtype=PETSc.ScalarType))
        X = ufl.SpatialCoordinate(msh)
        x = X + u
        self.x_expr = x
        energy = energy + contact.normal_penalty_energy(x, self.c, self.R, self.k, self.ds_free)

        frictions = {s.friction for s in path.stages}
        self.has_tied = "tied" in frictions
        self.has_coulomb = "coulomb" in frictions
        if self.has_tied:
            self.Q1 = fem.functionspace(msh, ("Lagrange", 1))
            self.chi = fem.Function(self.Q1, name="patch")
            self.u_ref = fem.Function(self.V)
            self.c_ref = fem.Constant(msh, np.zeros(3, dtype=PETSc.ScalarType))
            energy = energy + contact.tied_energy(u, self.u_ref, self.c, self.c_ref, self.chi, self.k, self.ds_free)
        self.energy = energy

        dw = ufl.TestFunction(self.W)
        residual = ufl.derivative(energy, self.w, dw)
        self.friction_traction = None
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
            self.friction_traction = -self.mu * contact.pressure(x, self.c, self.R, self.k) * wT / ufl.sqrt(
                ufl.dot(wT, wT) + self.eps**2
            )
        self.residual = residual
        jacobian = ufl.derivative(residual, self.w, ufl.TrialFunction(self.W))

        opts = solver_options(scfg, symmetric=not self.has_coulomb)
        self.problem = fem.petsc.NonlinearProblem(
            residual, self.w, bcs=self.bcs, J=jacobian, petsc_options_prefix=prefix, petsc_options=opts
        )
        self.snes = self.problem.solver
        # The clamp is homogeneous and every state satisfies it, so the residual needs no
        # lifting (which costs a Jacobian-kernel pass per residual, ~5x the residual).
        self.snes.setFunction(
            _residual_homogeneous_bcs, self.problem.b, kargs={"u": self.w, "residual": self.problem.F, "bcs": self.bcs}
        )
        self.snes.setConvergenceHistory(reset=True)
        if scfg.linear == "gamg":
            if self.mixed:
                raise ValueError("solver.linear: 'gamg' needs formulation = 'displacement' (the mixed system is a saddle point); use 'mumps'")
            self.problem.A.setNearNullSpace(rigid_body_modes(self.W))

        # Quantities of interest
        tangential = self.friction_traction
        if self.has_tied:  # the tied patch's traction on the body, -k chi (u - u_ref - (c - c_ref))
            t_tied = -self.k * self.chi * (u - self.u_ref - (self.c - self.c_ref))
            tangential = t_tied if tangential is None else tangential + t_tied
        self.force_forms = [
            fem.form(f) for f in contact.tool_force(x, self.c, self.R, self.k, self.ds_free, friction=tangential)
        ]
        self.u_fun = fem.Function(self.V, name="u")
        self.det_expr = _min_det_F_expression(self.u_fun, q)
        self.cells = _cells_owned(msh)
        # the gap at the contact quadrature points and the corners of every owned free
        # facet: the penetration, and which facets touch the tool
        import basix

        pts, _ = basix.make_quadrature(basix.CellType.triangle, q)
        pts = np.vstack([pts, [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]])
        self.gap_expr = fem.Expression(contact.gap(x, self.c, self.R), pts)
        msh.topology.create_connectivity(tdim, tdim - 1)
        n_facets = msh.topology.index_map(tdim - 1).size_local
        self.owned_free = free[free < n_facets].astype(np.int32)
        self.free_pairs = np.asarray(
            fem.compute_integration_domains(fem.IntegralType.exterior_facet, msh.topology, self.owned_free)
        ).reshape(-1, 2)
        # surface vertices
        self.s_nodes, self.s_points, self.s_local, self.s_order = surface_nodes(msh)
        every = all_nodes(msh)[0]
        self.s_rows = np.searchsorted(every, self.s_nodes)
        self.node_cells = node_cells(msh)
        n_dofs = self.W.dofmap.index_map.size_global * self.W.dofmap.index_map_bs
        self.dofs = int(n_dofs)

    # -- state -----------------------------------------------------------------------------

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
        geo = dolfinx.mesh.entities_to_geometry(self.msh, tdim - 1, facets) if len(facets) else np.zeros((0, 3), np.int32)
        gidx = np.asarray(self.msh.geometry.input_global_indices, dtype=np.int64)[np.unique(geo.ravel()).astype(np.int32)]
        mark = np.zeros(len(self.s_nodes), dtype=np.int8)
        rows = np.searchsorted(self.s_nodes, gidx)
        ok = (rows < len(self.s_nodes)) & (self.s_nodes[np.minimum(rows, len(self.s_nodes) - 1)] == gidx)
        mark[rows[ok]] = 1
        return allreduce_array(self.comm, mark, MPI.MAX).astype(bool)

    def force(self) -> np.ndarray:
        return np.array([self.comm.allreduce(fem.assemble_scalar(f), op=MPI.SUM) for f in self.force_forms])

    def surface_displacement(self, u=None) -> np.ndarray:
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
        dofs = fem.locate_dofs_topological(self.Q1, self.msh.topology.dim - 1, np.asarray(facets, dtype=np.int32))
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


# -- the driver ------------------------------------------------------------------------------


def _reason_text(reason: int) -> str:
    if reason == -100:
        return "PETSc error in the linear solve"
    return _REASONS.get(reason, str(reason))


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


def solve_fine(mesh_data, cfg, pattern, point, normal, axis=None, *, comm=None, paraview_dir=None, log=None) -> FineSolve:
    """High-resolution hyperelastic contact solve of one pattern at one acquisition point.

    Parameters
    ----------
    mesh_data : dolfinx.io.gmsh.MeshData or dolfinx.mesh.Mesh
        The fine mesh (``.mesh``; ``.cell_tags``/``.physical_groups`` name the layers,
        ``.facet_tags`` may hold the support group). Its communicator is used.
    cfg : SceneConfig
        Uses ``object`` (materials, layers, support), ``mesh.fine_size`` and
        ``mesh.degree``, ``tool``, ``solver``.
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
    prefix = f"ddenrich_fine_{next(_counter)}_"
    cp = _ContactProblem(mesh_data, cfg, path, prefix=prefix)
    s = cfg.solver
    rank0 = msh.comm.rank == 0

    steps: list[StepRecord] = []
    recorded: list[RecordedStep] = []
    missing: list[dict] = []
    fields: list = []
    diagnostics: dict = {}
    end_states: dict[int, np.ndarray] = {}
    stage_ok: dict[int, bool] = {}
    zero = cp.save()
    zero[:] = 0.0

    for si, stage in enumerate(path.stages):
        src = si - 1 if stage.branch is None else stage.branch
        if si > 0 and not stage_ok.get(src, False):
            for t_rec in stage.records:
                missing.append({"stage": si, "quantity": stage.quantity, "value": stage.value(t_rec), "params": _step_params(path, stage, stage.value(t_rec))})
            stage_ok[si] = False
            continue
        cp.restore(end_states[src] if si > 0 else zero)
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

        t = 0.0
        span = abs(stage.value_end - stage.value_start)
        dt = min(s.initial_step, s.first_increment * cfg.mesh.fine_size / span) if span > 0 else s.initial_step
        dt = max(dt, s.min_step)
        last_det = 1.0
        prev = None  # (t, state) of the converged step before the current one (predictor)
        pending = list(stage.records)
        ok = True
        while t < 1.0 - 1e-12:
            target = next((r for r in pending if r > t + 1e-12), 1.0)
            t_try = min(t + dt, target)
            if target - t_try < 0.2 * dt:  # do not leave a sliver before a record
                t_try = target
            inc = t_try - t
            state = cp.save()
            if prev is not None and t - prev[0] > 1e-12:
                # secant predictor: extrapolate the last two converged states to t_try
                cp.restore(state + (inc / (t - prev[0])) * (state - prev[1]))
            centre = stage.centre(t_try)
            cp.c.value[:] = centre
            t0 = time.perf_counter()
            reason, its, hist, lin = cp.newton()
            finite = bool(msh.comm.allreduce(bool(np.all(np.isfinite(cp.w.x.array))), op=MPI.LAND))
            converged = reason > 0 and finite
            det = cp.min_det_F() if finite else float("nan")
            text = _reason_text(reason)
            if converged and not det > 0:
                converged, text = False, "det F <= 0"
            rec = StepRecord(
                stage=si,
                stage_name=stage.name,
                quantity=stage.quantity,
                t=t_try,
                value=stage.value(t_try),
                increment=inc,
                centre=centre.copy(),
                converged=converged,
                reason=text,
                iterations=its,
                residuals=hist,
                time=0.0,
                linear_iterations=lin,
                min_det_F=det,
            )
            if converged:
                gaps = cp.facet_gaps()
                rec.penetration = cp.penetration(gaps)
                rec.force = cp.force()
                rec.normal_force = float(-rec.force @ path.normal)
                depth_now = stage.value(t_try) if stage.quantity == "depth" else path.stages[src].value_end
                if rec.penetration > PASS_THROUGH * depth_now:
                    # the surface wrapped around the tool between quadrature points (a
                    # mesh too coarse for the tool): not a solution of the contact problem
                    converged = rec.converged = False
                    text = rec.reason = f"penetration {rec.penetration:.3g} > {PASS_THROUGH:g} x depth"
            rec.time = time.perf_counter() - t0
            steps.append(rec)
            if log is not None and rank0:
                log(
                    f"  {stage.name} {stage.quantity}={rec.value:.5g} (t={t_try:.4f}, dt={inc:.4f}): {text}, "
                    f"{its} its ({lin} linear), {rec.time:.2f} s, det F {det:.3f}, residuals "
                    + " ".join(f"{r:.1e}" for r in hist)
                )
            if converged:
                prev = (t, state)
                t = t_try
                last_det = det
                if cp.has_coulomb and stage.friction == "coulomb":
                    cp.u_n.x.array[:] = cp.displacement().x.array
                    cp.c_n.value[:] = centre
                if pending and abs(t - pending[0]) < 1e-12:
                    pending.pop(0)
                    u_copy = cp.copy_displacement()
                    recorded.append(
                        RecordedStep(
                            stage=si,
                            quantity=stage.quantity,
                            value=rec.value,
                            params=_step_params(path, stage, rec.value),
                            centre=centre.copy(),
                            displacement=cp.surface_displacement(u_copy),
                            contact=cp.contact_vertices(cp.contact_facets(gaps)),
                            force=rec.force,
                            normal_force=rec.normal_force,
                            penetration=rec.penetration,
                            min_det_F=det,
                            step=len(steps) - 1,
                        )
                    )
                    fields.append(u_copy)
                if its <= s.easy_iterations:
                    dt = min(dt * s.grow, s.max_step)
                else:
                    dt = min(dt, s.max_step)
            else:
                cp.restore(state)
                dt = inc / 2.0
                if dt < s.min_step * (1 - 1e-12):
                    ok = False
                    diagnostics = {
                        "stage": si,
                        "stage_name": stage.name,
                        "quantity": stage.quantity,
                        "last_converged_load": stage.value(t),
                        "last_converged_t": t,
                        "attempted_load": stage.value(t_try),
                        "increment": inc,
                        "reason": text,
                        "residuals": hist,
                        "min_det_F": det,
                        "last_converged_min_det_F": last_det,
                    }
                    break
        stage_ok[si] = ok
        if ok:
            end_states[si] = cp.save()
        else:
            for t_rec in pending:
                missing.append({"stage": si, "quantity": stage.quantity, "value": stage.value(t_rec), "params": _step_params(path, stage, stage.value(t_rec))})

    status = "ok" if not missing else "failed"
    result = FineSolve(
        status=status,
        pattern=pattern.kind,
        path=path,
        steps=steps,
        recorded=recorded,
        missing=missing,
        surface_nodes=cp.s_nodes,
        surface_vertices=cp.s_rows,
        surface_points=cp.s_points,
        dofs=cp.dofs,
        diagnostics=diagnostics,
        wall_time=0.0,
        penalty=cp.k_value,
        formulation=s.formulation,
        degree=cp.degree,
        fields=fields,
    )
    if paraview_dir is not None and fields:
        write_fields(msh, fields, Path(paraview_dir) / f"fine_{pattern.kind}.xdmf", name="u")
    result.wall_time = time.perf_counter() - t_start
    return result


def write_fields(msh, fields, filename: Path, *, name: str = "u") -> Path:
    """Write displacement Functions as one XDMF time series (interpolated to P1, t = 0, 1, ...)."""
    filename = Path(filename)
    if msh.comm.rank == 0:
        filename.parent.mkdir(parents=True, exist_ok=True)
    msh.comm.barrier()
    V1 = fem.functionspace(msh, ("Lagrange", 1, (3,)))
    u1 = fem.Function(V1, name=name)
    with dolfinx.io.XDMFFile(msh.comm, str(filename), "w") as xdmf:
        xdmf.write_mesh(msh)
        for i, u in enumerate(fields):
            u1.interpolate(u)
            xdmf.write_function(u1, float(i))
    return filename
