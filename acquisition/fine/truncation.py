"""The fine domain of a solve: the whole fine mesh, or its part near the contact.

"Model only what a scene requires": the detail d = u_fine - u_coarse lives within the
stamp around the contact, and the coarse counterpart already models the far field. With
``mesh.fine_extent = r`` the fine solve runs on the cells of the fine mesh whose midpoint
lies within r of the acquisition point p (a ball cut out of the graded mesh,
:func:`truncated_domain`), with the displacement on the cut prescribed: u = u_far(X), the
coarse counterpart's displacement under the same tool state
(``ddenrich.acquisition.pipeline.task.coarse_far_field``).
The clamped support and the free (contact) surface keep their conditions where the ball
meets them. Results are still reported on the whole fine surface: a vertex outside the
ball takes the far field, so its detail is zero.

Why it pays: on the pillow's graded meshes about half the vertices lie beyond 2 stamp
radii (the 6 mm skin keeps the far field fine through its thickness), and a sparse LU of a
3D mesh costs ~ n^2; the measurements are in docs/METHOD.md §11.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._fenics import MPI, dolfinx
from .fields import all_nodes, as_mesh_data, exterior_facets, support_facets, surface_nodes

__all__ = ["FineDomain", "full_domain", "truncated_domain"]

#: Facet tags of a truncated domain's MeshData.
_SUPPORT_TAG = 2


@dataclass
class FineDomain:
    """The mesh a fine solve runs on and how it relates to the fine mesh.

    Attributes
    ----------
    mesh_data : dolfinx.io.gmsh.MeshData
        The mesh solved on (the fine mesh itself, or the ball cut out of it).
    cut_facets : ndarray of int32
        Local facets of ``mesh_data.mesh`` on the cut (u prescribed there); empty for the
        whole mesh.
    surface : tuple (nodes, points, rows) or None
        The fine mesh's surface vertices (input indices, rest positions, rows of
        ``mesh_views.mesh_arrays``) that results are reported on; None: the solved mesh's own.
    radius : float or None
        r of the ball (None: the whole mesh).
    cells, parent_cells : int
        Global cell counts of the solved mesh and of the fine mesh.
    """

    mesh_data: object
    cut_facets: np.ndarray
    surface: tuple | None
    radius: float | None
    cells: int
    parent_cells: int

    @property
    def truncated(self) -> bool:
        return self.radius is not None


def full_domain(mesh_data) -> FineDomain:
    """The whole fine mesh."""
    md = as_mesh_data(mesh_data)
    n = md.mesh.topology.index_map(md.mesh.topology.dim).size_global
    return FineDomain(md, np.zeros(0, np.int32), None, None, n, n)


def _facet_counts(msh, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per local facet: how many of ``cells`` and how many cells in all touch it (all ranks)."""
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim, tdim - 1)
    msh.topology.create_connectivity(tdim - 1, tdim)
    imap = msh.topology.index_map(tdim - 1)
    c2f = msh.topology.connectivity(tdim, tdim - 1)
    n_cells = msh.topology.index_map(tdim).size_local
    counts = []
    for chosen in (cells, np.arange(n_cells, dtype=np.int32)):
        vec = dolfinx.la.vector(imap, 1, dtype=np.float64)
        vec.array[:] = 0.0
        links = c2f.array.reshape(-1, tdim + 1)[chosen].ravel() if len(chosen) else np.zeros(0, np.int32)
        np.add.at(vec.array, links, 1.0)
        vec.scatter_reverse(dolfinx.la.InsertMode.add)
        vec.scatter_forward()
        counts.append(np.rint(vec.array).astype(np.int64))
    return counts[0], counts[1]


def _facet_keys(msh, facets: np.ndarray, to_parent=None) -> np.ndarray:
    """Sorted parent-vertex triples of facets as one int64 key each (vertex ids < 2^21)."""
    fdim = msh.topology.dim - 1
    msh.topology.create_connectivity(fdim, 0)
    f2v = msh.topology.connectivity(fdim, 0)
    verts = f2v.array.reshape(-1, 3)[facets] if len(facets) else np.zeros((0, 3), np.int32)
    if to_parent is not None and len(verts):
        verts = to_parent(verts.ravel()).reshape(-1, 3)
    verts = np.sort(verts.astype(np.int64), axis=1)
    if len(verts) and verts.max() >= 2**21:
        raise ValueError("truncated_domain: more than 2^21 local vertices on one rank")
    return (verts[:, 0] << 42) | (verts[:, 1] << 21) | verts[:, 2]


def truncated_domain(mesh_data, point, radius: float, support: str) -> FineDomain:
    """The cells of the fine mesh whose midpoint lies within ``radius`` of ``point``.

    Parameters
    ----------
    mesh_data : dolfinx.io.gmsh.MeshData
        The fine mesh (its cell tags name the layers; facet tags may hold the support).
    point : array_like of shape (3,)
        The acquisition point p.
    radius : float
        r (length); the ball must hold more than the stamp (the stamp's square reaches
        sqrt(2) x stamp.radius from p).
    support : str
        ``object.support``: the parent's clamped facets stay clamped in the ball.

    Returns
    -------
    FineDomain
        With the ball's MeshData (layer cell tags, a "support" facet group), the cut
        facets (interior facets of the fine mesh between a kept and a dropped cell) and
        the fine mesh's surface. When the ball holds every cell, the whole mesh.
    """
    md = as_mesh_data(mesh_data)
    msh = md.mesh
    comm = msh.comm
    tdim = msh.topology.dim
    fdim = tdim - 1
    p = np.asarray(point, dtype=np.float64).reshape(3)
    n_cells = msh.topology.index_map(tdim).size_local
    mid = dolfinx.mesh.compute_midpoints(msh, tdim, np.arange(n_cells, dtype=np.int32))
    keep = np.flatnonzero(np.linalg.norm(mid - p, axis=1) < radius).astype(np.int32)
    n_keep = comm.allreduce(len(keep), op=MPI.SUM)
    n_all = comm.allreduce(n_cells, op=MPI.SUM)
    if n_keep == n_all:
        return full_domain(md)
    if n_keep == 0:
        raise ValueError(f"mesh.fine_extent: no fine cell within {radius:g} of the acquisition point "
                         f"{p.tolist()}")

    kept, every = _facet_counts(msh, keep)
    cut_parent = np.flatnonzero((kept == 1) & (every == 2)).astype(np.int32)
    clamp_parent = (np.asarray(support_facets(md, support), dtype=np.int32) if support != "none"
                    else np.zeros(0, np.int32))
    clamp_parent = clamp_parent[kept[clamp_parent] == 1]

    sub, cell_map, vertex_map, _ = dolfinx.mesh.create_submesh(msh, tdim, keep)
    sub.topology.create_connectivity(fdim, tdim)
    n_sub_facets = sub.topology.index_map(fdim).size_local + sub.topology.index_map(fdim).num_ghosts
    sub_keys = _facet_keys(sub, np.arange(n_sub_facets, dtype=np.int32),
                           lambda v: vertex_map.sub_topology_to_topology(v.astype(np.int32), inverse=False))

    def on_sub(parent_facets):
        keys = np.sort(_facet_keys(msh, parent_facets))
        pos = np.searchsorted(keys, sub_keys)
        hit = ((pos < len(keys)) & (keys[np.minimum(pos, max(len(keys) - 1, 0))] == sub_keys) if len(keys)
               else np.zeros(len(sub_keys), bool))
        return np.flatnonzero(hit).astype(np.int32)

    ext_sub = exterior_facets(sub)
    cut = np.intersect1d(on_sub(cut_parent), ext_sub)
    clamp = np.intersect1d(on_sub(clamp_parent), ext_sub)

    cell_tags = None
    if md.cell_tags is not None:
        n_sub = sub.topology.index_map(tdim).size_local
        parent_of = cell_map.sub_topology_to_topology(np.arange(n_sub, dtype=np.int32), inverse=False)
        tag_of = np.full(n_cells, -1, dtype=np.int32)
        ct = md.cell_tags
        mine = ct.indices < n_cells
        tag_of[ct.indices[mine]] = ct.values[mine]
        values = tag_of[parent_of]
        ok = values >= 0
        cell_tags = dolfinx.mesh.meshtags(sub, tdim, np.arange(n_sub, dtype=np.int32)[ok], values[ok])
    facet_tags = dolfinx.mesh.meshtags(sub, fdim, clamp, np.full(len(clamp), _SUPPORT_TAG, np.int32))
    groups = {name: g for name, g in (md.physical_groups or {}).items() if g[0] == tdim}
    groups["support"] = (fdim, _SUPPORT_TAG)
    sub_md = dolfinx.io.gmsh.MeshData(sub, cell_tags, facet_tags, None, None, groups)

    nodes, points, _, _ = surface_nodes(msh)
    rows = np.searchsorted(all_nodes(msh)[0], nodes)
    return FineDomain(sub_md, cut.astype(np.int32), (nodes, points, rows), float(radius), n_keep, n_all)
