"""Quadrature of the material and the boundary surface of a tetrahedral mesh (docs/METHOD.md §2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validation import as_choice, as_index_array, as_points, as_weights

__all__ = ["mesh_quadrature", "boundary_surface", "Surface", "tet_volumes"]

QUADRATURE_RULES = ("vertex", "midpoint")


@dataclass(frozen=True, eq=False)
class Surface:
    """Boundary surface of a tetrahedral mesh.

    Attributes
    ----------
    vertices : ndarray of shape (S,), intp
        Indices of the surface vertices into the mesh nodes (increasing).
    points : ndarray of shape (S, 3)
        Their positions, ``nodes[vertices]``.
    triangles : ndarray of shape (T, 3), intp
        Boundary faces as indices into 0..S-1, ordered counter-clockwise seen from outside
        (right-hand normal points out of the object).
    normals : ndarray of shape (S, 3)
        Area-weighted outward unit vertex normals: the normalised sum of the adjacent
        triangles' vector areas.
    """

    vertices: np.ndarray
    points: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray

    @property
    def vector_areas(self) -> np.ndarray:
        """Per-triangle vector area (1/2) (b - a) x (c - a), outward, shape (T, 3)."""
        a, b, c = (self.points[self.triangles[:, k]] for k in range(3))
        return 0.5 * np.cross(b - a, c - a)


def mesh_quadrature(nodes, tets, rule="vertex", cell_density=None):
    """Quadrature points, volumes and densities of a tetrahedral mesh (docs/METHOD.md §2).

    ``rule="vertex"`` (default): each tet's volume |det[x1-x0, x2-x0, x3-x0]| / 6 is split
    equally among its four vertices; the points are all the nodes (a node in no tet gets
    volume 0) and the density of a node is the volume-weighted mean of its tets'
    densities, so that sum_m V_m rho_m equals the mesh's mass.
    ``rule="midpoint"``: one point per tet at its centroid with the tet's volume and
    density.

    Parameters
    ----------
    nodes : array_like of shape (N, 3)
    tets : array_like of int, shape (C, 4)
        Node indices per tetrahedron, either orientation.
    rule : {"vertex", "midpoint"}, default "vertex"
    cell_density : array_like of shape (C,), optional
        Density per tet (default 1).

    Returns
    -------
    points : ndarray of shape (M, 3)
        M = N (vertex) or C (midpoint).
    volumes : ndarray of shape (M,)
    density : ndarray of shape (M,)
    """
    nodes = as_points(nodes, "nodes")
    tets = as_cells(tets, "tets", 4, nodes.shape[0])
    rule = as_choice(rule, "rule", QUADRATURE_RULES)
    density = as_weights(cell_density, "cell_density", tets.shape[0], default=1.0)
    volume = tet_volumes(nodes, tets)
    if rule == "midpoint":
        return nodes[tets].mean(axis=1), volume, density.copy()
    share = np.repeat(volume / 4.0, 4)
    node_volume = np.bincount(tets.ravel(), weights=share, minlength=nodes.shape[0])
    node_mass = np.bincount(tets.ravel(), weights=share * np.repeat(density, 4), minlength=nodes.shape[0])
    node_density = np.divide(node_mass, node_volume, out=np.ones_like(node_mass), where=node_volume > 0)
    return nodes.copy(), node_volume, node_density


def tet_volumes(nodes, tets):
    """Unsigned tet volumes |det[x1 - x0, x2 - x0, x3 - x0]| / 6, shape (C,)."""
    x = nodes[tets]
    return np.abs(signed_tet_volumes(x))


def signed_tet_volumes(x):
    """det[x1 - x0, x2 - x0, x3 - x0] / 6 for x of shape (C, 4, 3)."""
    e1, e2, e3 = x[:, 1] - x[:, 0], x[:, 2] - x[:, 0], x[:, 3] - x[:, 0]
    return np.einsum("ij,ij->i", e1, np.cross(e2, e3)) / 6.0


def boundary_surface(nodes, tets):
    """Boundary surface of a tetrahedral mesh: outward triangles and vertex normals.

    A face belongs to the boundary when exactly one tet has it. Each boundary face is
    ordered so that its right-hand normal points away from the fourth vertex of its tet
    (outward, whatever the tet's orientation). Vertex normals are the normalised sums of
    the adjacent faces' vector areas (area weighting).

    Parameters
    ----------
    nodes : array_like of shape (N, 3)
    tets : array_like of int, shape (C, 4)

    Returns
    -------
    Surface
    """
    nodes = as_points(nodes, "nodes")
    tets = as_cells(tets, "tets", 4, nodes.shape[0])
    if tets.shape[0] == 0:
        raise ValueError("tets must hold at least one tetrahedron")
    local = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
    faces = tets[:, local].reshape(-1, 3)  # (4C, 3)
    opposite = tets[:, [0, 1, 2, 3]].reshape(-1)
    keys = np.sort(faces, axis=1)
    _, first, counts = np.unique(keys, axis=0, return_index=True, return_counts=True)
    if np.any(counts > 2):
        raise ValueError("tets is not a valid mesh: a face is shared by more than two tets")
    boundary = np.sort(first[counts == 1])
    faces, opposite = faces[boundary], opposite[boundary]

    a, b, c = nodes[faces[:, 0]], nodes[faces[:, 1]], nodes[faces[:, 2]]
    normal = np.cross(b - a, c - a)
    inward = np.einsum("ij,ij->i", normal, nodes[opposite] - a) > 0
    faces[inward] = faces[inward][:, [0, 2, 1]]

    vertices, triangles = np.unique(faces, return_inverse=True)
    triangles = triangles.reshape(-1, 3)
    points = nodes[vertices]
    vector_area = 0.5 * np.cross(points[triangles[:, 1]] - points[triangles[:, 0]],
                                 points[triangles[:, 2]] - points[triangles[:, 0]])
    summed = np.zeros_like(points)
    for k in range(3):
        np.add.at(summed, triangles[:, k], vector_area)
    length = np.linalg.norm(summed, axis=1)
    if np.any(length == 0):
        bad = int(vertices[np.flatnonzero(length == 0)[0]])
        raise ValueError(f"surface vertex {bad} has zero area-weighted normal (degenerate faces)")
    return Surface(vertices, points, triangles, summed / length[:, None])


def as_cells(cells, name, width, n_nodes):
    """Integer cell array of shape (C, width) with node indices in [0, n_nodes)."""
    return as_index_array(cells, name, ("C", width), low=0, high=n_nodes).astype(np.intp, copy=False)
