"""Hand-written volume meshes for the tests: a 6-tet unit cube and twelve kinds of bad mesh file.

Used by tests/acquisition/test_meshing.py (``load_mesh`` on each bad kind) and the
reliability catalogue (the same files through ``ddenrich check``, ``mesh`` and ``acquire``).
Needs meshio (and gmsh for the "surface-msh" kind).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["BAD_KINDS", "tet_volumes", "tet_block", "write_mesh", "bad_mesh_file"]

#: The kinds of bad mesh file :func:`bad_mesh_file` writes.
BAD_KINDS = ("missing", "empty-msh", "empty-vtu", "surface-vtu", "surface-msh", "inverted", "degenerate",
             "bowtie", "three-on-a-face", "hexahedra", "unknown-format", "garbage-msh")


def tet_volumes(nodes, tets):
    """Signed volumes (T,) of tetrahedra ``tets`` (T, 4) of ``nodes`` (N, 3): det[b-a, c-a, d-a] / 6."""
    a, b, c, d = (nodes[tets[:, i]] for i in range(4))
    return np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a) / 6.0


def tet_block():
    """A unit cube split into 6 positive tets (Kuhn triangulation)."""
    nodes = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=np.float64)
    tets = np.array([[0, 1, 3, 7], [0, 1, 7, 5], [0, 5, 7, 4], [0, 3, 2, 7], [0, 2, 6, 7], [0, 6, 4, 7]])
    vol = tet_volumes(nodes, tets)
    tets[vol < 0] = tets[vol < 0][:, [0, 2, 1, 3]]
    return nodes, tets


def write_mesh(path, nodes, cells):
    """Write a mesh with meshio (format from the suffix); ``cells`` [(type, (C, k) ints)]. Returns
    ``path``."""
    import meshio

    meshio.write(str(path), meshio.Mesh(nodes, cells))
    return path


def bad_mesh_file(folder: Path, kind: str) -> Path:
    """A bad user mesh file of one of the kinds of :data:`BAD_KINDS` in ``folder``; returns its path
    ("missing" returns a path that does not exist)."""
    nodes, tets = tet_block()
    if kind == "missing":
        return folder / "nothere.msh"
    if kind == "empty-msh":
        (folder / "empty.msh").write_bytes(b"")
        return folder / "empty.msh"
    if kind == "empty-vtu":
        (folder / "empty.vtu").write_bytes(b"")
        return folder / "empty.vtu"
    if kind == "surface-vtu":
        faces = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6]])
        return write_mesh(folder / "surface.vtu", nodes, [("triangle", faces)])
    if kind == "surface-msh":
        import gmsh

        from ddenrich.acquisition.mesh import files as mesh_files

        with mesh_files._gmsh_model("surf") as g:
            g.model.occ.addRectangle(0, 0, 0, 1, 1)
            g.model.occ.synchronize()
            g.model.addPhysicalGroup(2, [1], name="plate")
            g.model.mesh.generate(2)
            gmsh.write(str(folder / "surface.msh"))
        return folder / "surface.msh"
    if kind == "inverted":
        t = tets.copy()
        t[2] = t[2][[1, 0, 2, 3]]
        return write_mesh(folder / "inverted.vtu", nodes, [("tetra", t)])
    if kind == "degenerate":
        n = np.vstack([nodes, [[0.5, 0.5, 1.0]]])
        t = np.vstack([tets, [[4, 5, 7, 8]]])  # four points on the plane z = 1
        return write_mesh(folder / "degenerate.vtu", n, [("tetra", t)])
    if kind == "bowtie":  # two blocks sharing only the edge x = y = 1
        both = np.vstack([nodes, nodes + [1.0, 1.0, 0.0]])
        merged, inverse = np.unique(both, axis=0, return_inverse=True)
        assert len(merged) == 14
        return write_mesh(folder / "bowtie.vtu", merged, [("tetra", inverse.ravel()[np.vstack([tets, tets
                                                                                               + 8])])])
    if kind == "three-on-a-face":
        n = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1], [0.3, 0.3, 1.0]],
                     dtype=np.float64)
        t = np.array([[0, 1, 2, 3], [0, 2, 1, 4], [0, 1, 2, 5]])
        return write_mesh(folder / "three.vtu", n, [("tetra", t)])
    if kind == "hexahedra":
        return write_mesh(folder / "hex.vtu", nodes, [("hexahedron", np.array([[0, 1, 3, 2, 4, 5, 7, 6]]))])
    if kind == "unknown-format":
        (folder / "mesh.foo").write_text("1 2 3")
        return folder / "mesh.foo"
    if kind == "garbage-msh":
        (folder / "garbage.msh").write_text("this is not a mesh\n")
        return folder / "garbage.msh"
    raise KeyError(kind)
