"""Nodes and fields of DOLFINx meshes: gathering in file order, point evaluation, output.

Helpers of the fine solve (``solve.py``) and its coarse counterpart (``coarse.py``) that do
not depend on the physics: the support facets, surface and mesh nodes gathered on every
rank in input (mesh-file) order (so arrays are the same on any number of ranks), nodal and
non-matching point evaluation of Functions, element-wise reductions, and XDMF output.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._fenics import MPI, dolfinx

fem = dolfinx.fem

__all__ = [
    "all_nodes",
    "allreduce_array",
    "as_mesh_data",
    "eval_at_points",
    "exterior_facets",
    "gather_nodes",
    "gather_values",
    "node_cells",
    "support_facets",
    "surface_nodes",
    "values_at_nodes",
    "write_fields",
]


def as_mesh_data(mesh_data):
    """``mesh_data`` as a ``dolfinx.io.gmsh.MeshData`` (a bare Mesh gets no tags and no groups)."""
    if isinstance(mesh_data, dolfinx.mesh.Mesh):
        return dolfinx.io.gmsh.MeshData(mesh_data, None, None, None, None, {})
    return mesh_data


def exterior_facets(msh) -> np.ndarray:
    """Local indices of the exterior facets of ``msh`` (creates the facet-cell connectivity)."""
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
            "object.support: expected 'bottom', 'none' or a physical surface group of the mesh, got "
            f"{support!r} (surface groups: {sorted(n for n, g in groups.items() if g[0] == tdim - 1)})"
        )
    x = msh.geometry.x
    comm = msh.comm
    zmin = comm.allreduce(x[:, 2].min() if len(x) else np.inf, op=MPI.MIN)
    zmax = comm.allreduce(x[:, 2].max() if len(x) else -np.inf, op=MPI.MAX)
    tol = 1e-6 * max(zmax - zmin, 1e-300)
    ext = exterior_facets(msh)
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
    """Every geometry node, gathered in input order (the order of ``mesh_views.mesh_arrays``)."""
    return gather_nodes(msh, np.arange(msh.geometry.index_map().size_local, dtype=np.int32))


def surface_nodes(msh):
    """The mesh's surface vertices (nodes of exterior facets), gathered on every rank.

    Returns ``(nodes, points, local, order)`` as :func:`gather_nodes`; ``nodes`` are
    input (mesh-file) indices, increasing.
    """
    tdim = msh.topology.dim
    ext = exterior_facets(msh)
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
