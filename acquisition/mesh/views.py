"""A DOLFINx tetrahedral mesh as numbers: its sizes, its arrays in file numbering, an XDMF file.

Works on any mesh (a scene's generated mesh of :mod:`ddenrich.acquisition.mesh.meshing`, a
user's file read by :mod:`ddenrich.acquisition.mesh.files`, a truncated sub-mesh);
every function is collective on the mesh's communicator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._fenics import MPI, dolfinx
from .files import MeshError

__all__ = ["MeshStats", "mesh_arrays", "mesh_stats", "write_xdmf"]


@dataclass(frozen=True)
class MeshStats:
    """Sizes of a tetrahedral mesh (global counts over all ranks).

    Attributes
    ----------
    cells, vertices, edges : int
    p1_dofs, p2_dofs : int
        Vector (3-component) Lagrange DOFs: 3 vertices and 3 (vertices + edges).
    h_min, h_max : float
        Shortest and longest cell diameter (scene length unit).
    min_quality : float or None
        Smallest gmsh quality "minSICN" (signed inverse condition number: 1 regular, 0 flat, < 0 inverted) of
        the cells, when known.
    seconds : float or None
        Wall time gmsh took to generate the mesh (when it was generated, not reused).
    """

    cells: int
    vertices: int
    edges: int
    p1_dofs: int
    p2_dofs: int
    h_min: float
    h_max: float
    min_quality: float | None = None
    seconds: float | None = None


def mesh_stats(msh, *, min_quality=None, seconds=None) -> MeshStats:
    """Global cell, vertex, edge and P1/P2 vector DOF counts of a DOLFINx tet mesh."""
    top = msh.topology
    tdim = top.dim
    top.create_entities(1)
    cells = top.index_map(tdim).size_global
    vertices = top.index_map(0).size_global
    edges = top.index_map(1).size_global
    n_local = top.index_map(tdim).size_local
    h = msh.h(tdim, np.arange(n_local, dtype=np.int32)) if n_local else np.array([np.inf])
    comm = msh.comm
    h_min = comm.allreduce(float(h.min()) if n_local else math.inf, op=MPI.MIN)
    h_max = comm.allreduce(float(h.max()) if n_local else 0.0, op=MPI.MAX)
    return MeshStats(
        cells=cells, vertices=vertices, edges=edges,
        p1_dofs=3 * vertices, p2_dofs=3 * (vertices + edges),
        h_min=h_min, h_max=h_max, min_quality=min_quality, seconds=seconds,
    )


def mesh_arrays(msh, *, root: int = 0, all_ranks: bool = False):
    """Vertex coordinates and tet connectivity of a DOLFINx mesh, gathered to numpy.

    The numbering is the input (file) numbering: nodes in the order of the gmsh node
    tags (compressed to the nodes the cells use) and cells in the file's order, so the
    arrays are the same on any number of ranks.

    Parameters
    ----------
    msh : dolfinx.mesh.Mesh
        An affine tetrahedral mesh.
    root : int
        The rank that receives the arrays.
    all_ranks : bool
        Broadcast them to every rank.

    Returns
    -------
    nodes : ndarray of shape (P, 3), float64
    tets : ndarray of shape (C, 4), int64
        Ids into ``nodes``. ``(None, None)`` on ranks other than ``root`` unless
        ``all_ranks``.
    """
    comm = msh.comm
    top, geom = msh.topology, msh.geometry
    if top.dim != 3 or top.cell_type != dolfinx.mesh.CellType.tetrahedron:
        raise MeshError(f"mesh_arrays: expected a tetrahedral mesh, got {top.cell_type.name} cells of "
                        f"dimension {top.dim}")
    n_cells = top.index_map(3).size_local
    n_nodes = geom.index_map().size_local
    dofmap = geom.dofmaps[0][:n_cells, :4]
    inputs = np.asarray(geom.input_global_indices, dtype=np.int64)
    local = (
        inputs[:n_nodes],
        np.asarray(geom.x[:n_nodes], dtype=np.float64),
        np.asarray(top.original_cell_index[:n_cells], dtype=np.int64),
        inputs[dofmap],
    )
    parts = comm.gather(local, root=root)
    result = (None, None)
    if comm.rank == root:
        ids = np.concatenate([p[0] for p in parts])
        x = np.concatenate([p[1] for p in parts])
        cid = np.concatenate([p[2] for p in parts])
        cells = np.concatenate([p[3] for p in parts])
        order = np.argsort(ids, kind="stable")
        ids, x = ids[order], x[order]
        keep = np.concatenate([[True], ids[1:] != ids[:-1]])
        ids, x = ids[keep], x[keep]
        tets = np.searchsorted(ids, cells[np.argsort(cid, kind="stable")])
        result = (x.copy(), tets.astype(np.int64))
    if all_ranks:
        result = comm.bcast(result, root=root)
    return result


def write_xdmf(data, path) -> Path:
    """Write a mesh with its cell and facet tags to an XDMF file for ParaView."""
    path = Path(path)
    msh = data.mesh
    msh.topology.create_connectivity(msh.topology.dim - 1, msh.topology.dim)
    with dolfinx.io.XDMFFile(msh.comm, str(path), "w") as xdmf:
        xdmf.write_mesh(msh)
        if data.cell_tags is not None:
            data.cell_tags.name = "materials"
            xdmf.write_meshtags(data.cell_tags, msh.geometry)
        if data.facet_tags is not None:
            data.facet_tags.name = "surfaces"
            xdmf.write_meshtags(data.facet_tags, msh.geometry)
    return path
