"""Meshing: the coarse mesh and the graded fine meshes of a scene (gmsh -> DOLFINx).

Each scene has two kinds of tetrahedral mesh (paper §3: the real-time simulation runs on
a coarse mesh; the examples come from high-resolution solves):

* the **coarse** mesh, uniform at ``mesh.coarse_size``: what a real-time simulator uses;
* a **fine** mesh per acquisition point p, graded by gmsh size fields: ``mesh.fine_size``
  within the fine radius R of p (``mesh.fine_radius``, default the stamp radius, or the
  tool's reach if larger), growing linearly to ``mesh.far_size`` (default
  ``mesh.coarse_size``) over ``mesh.grading`` beyond it ("model only what the scene
  requires"); ``mesh.uniform_fine`` meshes everything at ``fine_size`` (a baseline).

Meshes are written as ``.msh`` (gmsh 4.1) under ``<output>/meshes/``, each with a JSON
sidecar ``<file>.json`` holding the hash of its inputs; a rerun whose inputs are unchanged
reuses the file. Physical groups (DOLFINx ``MeshData.physical_groups``):

========  ====  ==========================================================
name      dim   what
========  ====  ==========================================================
free      2     the boundary that is not supported (where the tool acts)
support   2     the clamped surface (``object.support``; absent for "none")
<layer>   3     each ``[[object.layers]]`` shell, outermost first
core      3     the rest of the object (all of it without layers)
========  ====  ==========================================================

A user mesh (``object.shape = "mesh"``, any meshio format or ``.msh``) is checked
(:func:`check_volume_mesh`) and is itself the coarse mesh; its fine meshes refine it near
p (DOLFINx Plaza refinement to the same graded size target), keeping its faceted surface
and its groups (physical volumes or meshio cell sets become the material groups).

Tets come from gmsh's HXT mesher (``Mesh.Algorithm3D = 10``): on the pillow's thin skin
the default Delaunay left slivers of quality 0.007, HXT none below 0.25. Its edges
average about 1.2-1.3 times the requested size.

gmsh runs on rank 0 of the communicator only; DOLFINx distributes the mesh. gmsh is quiet
(``General.Terminal = 0``) unless ``verbose=True``. Files are read with gmsh itself
(``gmsh.merge``) and handed to ``dolfinx.io.gmsh.model_to_mesh``, as
``dolfinx.io.gmsh.read_from_msh`` does, so that the checks run first and gmsh stays quiet.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._fenics import MPI, dolfinx
from .shapes import SHAPES, ShapeGeometry

__all__ = [
    "MeshError",
    "MeshStats",
    "SceneMesh",
    "build_coarse_mesh",
    "build_fine_mesh",
    "check_volume_mesh",
    "far_size",
    "fine_radius",
    "load_mesh",
    "mesh_arrays",
    "mesh_stats",
    "point_tag",
    "write_xdmf",
]

#: Bumped when the meshing procedure changes, so that old files are regenerated.
MESHER_VERSION = 1

#: Physical surface tags (volume groups are numbered 1.. in layer order).
FREE_TAG, SUPPORT_TAG = 1, 2

#: Mesh-file formats read by meshio, by extension (gmsh's .msh is read by gmsh itself).
MESHIO_EXTENSIONS = (".vtu", ".vtk", ".xdmf", ".xmf", ".mesh", ".med", ".inp", ".off", ".ply", ".stl", ".obj", ".h5m", ".bdf", ".nas", ".f3grid", ".su2", ".dat", ".tet", ".node", ".ele")


class MeshError(ValueError):
    """A mesh (a file or a generated shape) is unusable; the message names it and why."""


# -- results -----------------------------------------------------------------------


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
        Smallest gmsh quality "minSICN" (signed inverse condition number: 1 regular, 0 flat, < 0 inverted) of the cells, when known.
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


@dataclass(frozen=True)
class SceneMesh:
    """A mesh of a scene on disk and in DOLFINx.

    Attributes
    ----------
    path : Path
        The ``.msh`` file.
    data : dolfinx.io.gmsh.MeshData
        ``.mesh``, ``.cell_tags``, ``.facet_tags``, ``.physical_groups``.
    stats : MeshStats
    kind : str
        "coarse", "fine" or "uniform-fine".
    point : tuple of float or None
        The acquisition point p of a fine mesh.
    reused : bool
        True when the file existed with the same inputs and was not regenerated.
    """

    path: Path
    data: object
    stats: MeshStats
    kind: str
    point: tuple[float, float, float] | None = None
    reused: bool = False

    @property
    def mesh(self):
        return self.data.mesh

    @property
    def cell_tags(self):
        return self.data.cell_tags

    @property
    def facet_tags(self):
        return self.data.facet_tags

    @property
    def physical_groups(self) -> dict:
        return self.data.physical_groups


# -- gmsh session ------------------------------------------------------------------


@contextlib.contextmanager
def _gmsh_model(name: str, verbose: bool = False):
    """A fresh gmsh model; initialises (and finalises) gmsh unless it already runs."""
    import gmsh

    owner = not gmsh.isInitialized()
    if owner:
        gmsh.initialize(readConfigFiles=False, interruptible=False)
    gmsh.option.setNumber("General.Terminal", 1 if verbose else 0)
    gmsh.option.setNumber("General.Verbosity", 5 if verbose else 1)
    gmsh.option.setNumber("General.NumThreads", 1)
    gmsh.model.add(name)
    try:
        yield gmsh
    finally:
        gmsh.model.remove()
        if owner:
            gmsh.finalize()


def _on_root(comm, fn):
    """Run ``fn()`` on rank 0 and share its result; an exception there is raised on every
    rank (the same object on rank 0, the same type and message elsewhere), so that no rank
    waits in a collective call that rank 0 never reaches."""
    result, error = None, None
    if comm.rank == 0:
        try:
            result = fn()
        except Exception as err:  # re-raised below, on every rank
            error = err
    if comm.size > 1:
        msg = comm.bcast(None if error is None else (type(error), str(error)), root=0)
        if comm.rank != 0 and msg is not None:
            try:
                raise msg[0](msg[1])
            except TypeError:
                raise RuntimeError(msg[1]) from None
    if error is not None:
        raise error
    return comm.bcast(result, root=0) if comm.size > 1 else result


# -- validation --------------------------------------------------------------------


def _signed_volumes(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed tet volumes det[x1-x0, x2-x0, x3-x0] / 6 (positive: gmsh/VTK orientation)."""
    a, b, c, d = (nodes[tets[:, i]] for i in range(4))
    return np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a) / 6.0


def _faces(tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique triangular faces of tets (sorted vertex triples) and how many tets share each."""
    f = np.concatenate([tets[:, [1, 2, 3]], tets[:, [0, 3, 2]], tets[:, [0, 1, 3]], tets[:, [0, 2, 1]]])
    return np.unique(np.sort(f, axis=1), axis=0, return_counts=True)


def _boundary_triangles(tets: np.ndarray) -> np.ndarray:
    """Faces that belong to exactly one tet, (T, 3) vertex ids (orientation not fixed)."""
    faces, counts = _faces(tets)
    return faces[counts == 1]


def check_volume_mesh(nodes, tets, *, name: str, min_quality: float = 0.0, qualities=None) -> None:
    """Raise :class:`MeshError` unless ``tets`` form a valid, manifold, positive mesh.

    Parameters
    ----------
    nodes : ndarray of shape (P, 3)
    tets : ndarray of shape (C, 4)
        Vertex ids into ``nodes``, gmsh/VTK orientation (positive signed volume).
    name : str
        The file or shape, for the messages.
    min_quality : float
        Smallest accepted quality (gmsh minSICN) (``mesh.min_quality``).
    qualities : ndarray of shape (C,), optional
        gmsh's "minSICN" of each cell.

    Checks, in order: finite coordinates; no inverted (negative volume) cells; no
    degenerate (zero volume, relative to the mean edge length cubed) cells; quality >=
    min_quality; every face shared by at most two cells; every boundary edge shared by
    exactly two boundary faces (a closed, manifold boundary).
    """
    nodes = np.asarray(nodes, dtype=np.float64)
    tets = np.asarray(tets)
    if tets.ndim != 2 or tets.shape[1] != 4 or len(tets) == 0:
        raise MeshError(f"{name}: not a volume mesh (no tetrahedra)")
    if not np.all(np.isfinite(nodes)):
        raise MeshError(f"{name}: {int(np.sum(~np.isfinite(nodes).all(axis=1)))} node(s) have NaN or infinite coordinates")
    vol = _signed_volumes(nodes, tets)
    edges = nodes[tets[:, [1, 2, 3, 2, 3, 3]]] - nodes[tets[:, [0, 0, 0, 1, 1, 2]]]
    scale = float(np.mean(np.linalg.norm(edges, axis=2))) ** 3 / (6.0 * math.sqrt(2.0))
    degenerate = np.abs(vol) <= 1e-10 * scale
    inverted = (vol < 0) & ~degenerate
    if inverted.any():
        hint = " (every cell is: the file may use the opposite vertex order)" if inverted.all() else ""
        raise MeshError(
            f"{name}: {int(inverted.sum())} of {len(tets)} cells are inverted (negative volume; "
            f"worst {vol.min():.4g}, cell {int(np.argmin(vol))}){hint}"
        )
    if degenerate.any():
        raise MeshError(
            f"{name}: {int(degenerate.sum())} of {len(tets)} cells are degenerate (zero volume; "
            f"smallest |V| = {np.abs(vol).min():.4g}, cell {int(np.argmin(np.abs(vol)))})"
        )
    if qualities is not None:
        q = np.asarray(qualities, dtype=np.float64)
        bad = q < min_quality
        if bad.any():
            raise MeshError(
                f"{name}: {int(bad.sum())} of {len(tets)} cells have a quality (gmsh minSICN) below "
                f"mesh.min_quality = {min_quality} (worst {q.min():.3g}, cell {int(np.argmin(q))})"
            )
    faces, counts = _faces(tets)
    if counts.max() > 2:
        n = int(np.sum(counts > 2))
        raise MeshError(f"{name}: non-manifold: {n} face(s) are shared by more than two cells (e.g. vertices {faces[np.argmax(counts)].tolist()})")
    bnd = faces[counts == 1]
    e = np.sort(np.concatenate([bnd[:, [0, 1]], bnd[:, [1, 2]], bnd[:, [0, 2]]]), axis=1)
    ue, ec = np.unique(e, axis=0, return_counts=True)
    if np.any(ec != 2):
        worst = ue[np.argmax(np.abs(ec - 2))]
        raise MeshError(
            f"{name}: non-manifold boundary: {int(np.sum(ec != 2))} boundary edge(s) are shared by "
            f"{sorted(set(ec[ec != 2].tolist()))} boundary faces instead of 2 (e.g. edge {worst.tolist()})"
        )


# -- reading files -----------------------------------------------------------------


@dataclass
class _RawMesh:
    """A volume mesh as plain arrays (0-based ids)."""

    nodes: np.ndarray  # (P, 3)
    tets: np.ndarray  # (C, 4)
    cell_group: np.ndarray  # (C,) group id >= 1
    cell_names: dict  # group id -> name
    triangles: np.ndarray  # (T, 3) tagged surface triangles of the file
    tri_group: np.ndarray  # (T,)
    tri_names: dict


def _check_file(path: Path) -> None:
    if not path.exists():
        raise FileNotFoundError(f"mesh file {str(path)!r} does not exist")
    if path.is_dir():
        raise MeshError(f"mesh file {str(path)!r} is a directory")
    if path.stat().st_size == 0:
        raise MeshError(f"mesh file {str(path)!r} is empty (0 bytes)")
    ext = path.suffix.lower()
    if ext != ".msh" and ext not in MESHIO_EXTENSIONS:
        raise MeshError(f"mesh file {str(path)!r}: unknown format {ext!r}; valid: .msh, {', '.join(MESHIO_EXTENSIONS)}")


def _read_msh(path: Path, verbose: bool) -> _RawMesh:
    """Read a gmsh file through the gmsh API (physical groups become groups)."""
    with _gmsh_model("read", verbose) as gmsh:
        try:
            gmsh.merge(str(path))
        except Exception as err:
            raise MeshError(f"mesh file {str(path)!r}: gmsh cannot read it ({err})") from None
        tags, coords, _ = gmsh.model.mesh.getNodes()
        if len(tags) == 0:
            raise MeshError(f"mesh file {str(path)!r} holds no nodes")
        nodes = coords.reshape(-1, 3)
        index = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
        index[tags] = np.arange(len(tags))
        types = set(gmsh.model.mesh.getElementTypes(3))
        other = types - {4}
        if other:
            names = sorted(gmsh.model.mesh.getElementProperties(t)[0] for t in other)
            raise MeshError(f"mesh file {str(path)!r}: expected linear tetrahedra, got {', '.join(names)} cells")
        if 4 not in types:
            n2 = sum(len(t) for t in gmsh.model.mesh.getElements(2)[1])
            raise MeshError(f"mesh file {str(path)!r}: not a volume mesh (no tetrahedra; {n2} surface cells)")

        def elements(dim, etype, entity_tags):
            out = [np.empty((0, etype == 4 and 4 or 3), dtype=np.int64)]
            for ent in entity_tags:
                _, nt = gmsh.model.mesh.getElementsByType(etype, ent)
                out.append(index[nt.reshape(-1, 4 if etype == 4 else 3)])
            return np.concatenate(out)

        groups3 = gmsh.model.getPhysicalGroups(3)
        if groups3:
            tets, cg, names = [], [], {}
            for i, (d, t) in enumerate(groups3, start=1):
                e = elements(3, 4, gmsh.model.getEntitiesForPhysicalGroup(d, t))
                tets.append(e)
                cg.append(np.full(len(e), i))
                names[i] = gmsh.model.getPhysicalName(d, t) or f"volume{t}"
            tets, cg = np.concatenate(tets), np.concatenate(cg)
            _, etags, _ = gmsh.model.mesh.getElements(3)
            total = sum(len(t) for t in etags)
            if len(tets) != total or len(np.unique(np.sort(tets, axis=1), axis=0)) != len(tets):
                raise MeshError(f"mesh file {str(path)!r}: every cell must be in exactly one physical volume; {len(tets)} of {total} cell entries are")
        else:
            tets = elements(3, 4, [t for _, t in gmsh.model.getEntities(3)])
            cg, names = np.ones(len(tets), dtype=np.int64), {1: "core"}
        tris, tg, tnames = [np.empty((0, 3), dtype=np.int64)], [np.empty(0, dtype=np.int64)], {}
        for i, (d, t) in enumerate(gmsh.model.getPhysicalGroups(2), start=1):
            e = elements(2, 2, gmsh.model.getEntitiesForPhysicalGroup(d, t))
            tris.append(e)
            tg.append(np.full(len(e), i))
            tnames[i] = gmsh.model.getPhysicalName(d, t) or f"surface{t}"
        return _RawMesh(nodes, tets, cg, names, np.concatenate(tris), np.concatenate(tg), tnames)


def _read_meshio(path: Path) -> _RawMesh:
    """Read any meshio format; cell sets (or gmsh:physical data) become groups."""
    import meshio

    try:
        m = meshio.read(str(path))
    except Exception as err:
        raise MeshError(f"mesh file {str(path)!r}: meshio cannot read it ({type(err).__name__}: {err})") from None
    kinds = [b.type for b in m.cells]
    if "tetra" not in kinds:
        other = ", ".join(sorted(set(kinds))) or "no cells"
        raise MeshError(f"mesh file {str(path)!r}: not a volume mesh (no tetrahedra; found {other})")
    bad = sorted({k for k in kinds if k in ("tetra10", "hexahedron", "wedge", "pyramid", "hexahedron27")})
    if bad:
        raise MeshError(f"mesh file {str(path)!r}: expected linear tetrahedra, got {', '.join(bad)} cells")
    nodes = np.asarray(m.points, dtype=np.float64)
    if nodes.shape[1] == 2:
        raise MeshError(f"mesh file {str(path)!r}: 2-D points; expected a 3-D volume mesh")

    def labels(kind):
        """Per-block integer labels and their names, from cell_sets or cell_data."""
        blocks = [i for i, b in enumerate(m.cells) if b.type == kind]
        n = [len(m.cells[i].data) for i in blocks]
        lab = [np.zeros(k, dtype=np.int64) for k in n]
        names = {}
        sets = {k: v for k, v in m.cell_sets.items() if not k.startswith("gmsh:")}
        for j, (set_name, per_block) in enumerate(sorted(sets.items()), start=1):
            hit = False
            for bi, i in enumerate(blocks):
                idx = per_block[i] if i < len(per_block) and per_block[i] is not None else []
                if len(idx):
                    lab[bi][np.asarray(idx, dtype=np.int64)] = j
                    hit = True
            if hit:
                names[j] = set_name
        if not names:
            # Integer cell data: gmsh/medit tags (names from field_data), or meshio's form
            # of cell sets in formats without them (key "a-b-c", value i -> set i, -1 none).
            tagged = [k for k in ("gmsh:physical", "medit:ref", "cell_tags") if k in m.cell_data]
            converted = [k for k, v in m.cell_data.items() if k not in tagged and not k.startswith("gmsh:")
                         and all(np.asarray(a).dtype.kind in "iu" and np.asarray(a).ndim == 1 for a in v)]
            inv = {int(v[0]): k for k, v in (m.field_data or {}).items() if len(np.atleast_1d(v))}
            for key in tagged[:1] or converted[:1]:
                set_names = key.split("-")
                for bi, i in enumerate(blocks):
                    lab[bi] = np.asarray(m.cell_data[key][i], dtype=np.int64)
                    if key in converted:
                        lab[bi] = lab[bi] + 1  # -1 (in no set) -> 0
                for t in np.unique(np.concatenate(lab)) if lab else []:
                    if t <= 0:
                        continue
                    if key in converted:
                        names[int(t)] = set_names[t - 1] if t - 1 < len(set_names) else f"{key}{t - 1}"
                    else:
                        names[int(t)] = inv.get(int(t), f"{'volume' if kind == 'tetra' else 'surface'}{int(t)}")
        data = [np.asarray(m.cells[i].data, dtype=np.int64) for i in blocks]
        width = 4 if kind == "tetra" else 3
        cells = np.concatenate(data) if data else np.empty((0, width), dtype=np.int64)
        lab = np.concatenate(lab) if lab else np.empty(0, dtype=np.int64)
        return cells, lab, names

    tets, cg, cnames = labels("tetra")
    if not cnames or np.any(cg == 0):
        cg, cnames = np.ones(len(tets), dtype=np.int64), {1: "core"}
    else:  # renumber 1..n
        keys = sorted(cnames)
        remap = {k: i for i, k in enumerate(keys, start=1)}
        cg = np.vectorize(remap.get)(cg)
        cnames = {remap[k]: cnames[k] for k in keys}
    tris, tg, tnames = labels("triangle")
    keep = tg > 0
    return _RawMesh(nodes, tets, cg, cnames, tris[keep], tg[keep], tnames)


def _read_raw(path: Path, scale: float, verbose: bool) -> _RawMesh:
    _check_file(path)
    raw = _read_msh(path, verbose) if path.suffix.lower() == ".msh" else _read_meshio(path)
    if raw.tets.size and (raw.tets.min() < 0 or raw.tets.max() >= len(raw.nodes)):
        raise MeshError(f"mesh file {str(path)!r}: cells refer to nodes that do not exist")
    # Drop nodes no tet uses (e.g. geometry points), renumbering the cells.
    used = np.unique(raw.tets)
    if len(used) < len(raw.nodes):
        new = np.full(len(raw.nodes), -1, dtype=np.int64)
        new[used] = np.arange(len(used))
        ok = np.all(new[raw.triangles] >= 0, axis=1) if len(raw.triangles) else np.zeros(0, bool)
        raw = dataclasses.replace(raw, nodes=raw.nodes[used], tets=new[raw.tets], triangles=new[raw.triangles[ok]], tri_group=raw.tri_group[ok])
    if scale != 1.0:
        raw.nodes = raw.nodes * scale
    return raw


# -- surfaces of a raw mesh, the gmsh model built from it ---------------------------


def _support_faces(raw: _RawMesh, bnd: np.ndarray, support: str, name: str) -> np.ndarray:
    """Boolean mask over the boundary triangles ``bnd`` that form the supported surface."""
    if support == "none":
        return np.zeros(len(bnd), dtype=bool)
    if support == "bottom":
        z = raw.nodes[:, 2]
        extent = float(np.ptp(raw.nodes, axis=0).max())
        tol = 1e-6 * extent
        mask = np.all(np.abs(z[bnd] - z.min()) <= tol, axis=1)
        if not mask.any():
            raise MeshError(f"{name}: support = 'bottom' but no boundary face lies on the lowest plane z = {z.min():g}")
        return mask
    wanted = [k for k, v in raw.tri_names.items() if v == support]
    if not wanted:
        valid = ", ".join(repr(v) for v in raw.tri_names.values()) or "none in the file"
        raise MeshError(f"{name}: object.support = {support!r} is not a physical surface group; valid: 'bottom', 'none', {valid}")
    tagged = {tuple(t) for t in np.sort(raw.triangles[raw.tri_group == wanted[0]], axis=1).tolist()}
    mask = np.array([tuple(t) in tagged for t in bnd.tolist()], dtype=bool)
    if not mask.any():
        raise MeshError(f"{name}: the surface group {support!r} has no face on the boundary of the volume")
    return mask


def _raw_to_model(gmsh, raw: _RawMesh, support_mask: np.ndarray, bnd: np.ndarray) -> None:
    """Put a raw mesh into the current gmsh model as discrete entities with physical groups.

    Returns (volumes: group name -> [entity tag], boundary surface entity tags).
    """
    volumes, boundary = {}, []
    node_tags = np.arange(1, len(raw.nodes) + 1)
    first = True
    elem = 1
    for gid in sorted(raw.cell_names):
        ent = gmsh.model.addDiscreteEntity(3)
        if first:
            gmsh.model.mesh.addNodes(3, ent, node_tags, raw.nodes.ravel())
            first = False
        cells = raw.tets[raw.cell_group == gid]
        gmsh.model.mesh.addElementsByType(ent, 4, np.arange(elem, elem + len(cells)), (cells + 1).ravel())
        elem += len(cells)
        gmsh.model.addPhysicalGroup(3, [ent], tag=gid, name=raw.cell_names[gid])
        volumes[raw.cell_names[gid]] = [ent]
    for tag, name, mask in ((FREE_TAG, "free", ~support_mask), (SUPPORT_TAG, "support", support_mask)):
        if not mask.any():
            continue
        ent = gmsh.model.addDiscreteEntity(2)
        tris = bnd[mask]
        gmsh.model.mesh.addElementsByType(ent, 2, np.arange(elem, elem + len(tris)), (tris + 1).ravel())
        elem += len(tris)
        gmsh.model.addPhysicalGroup(2, [ent], tag=tag, name=name)
        boundary.append(ent)
    return volumes, boundary


def _qualities(gmsh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(nodes (P, 3), tets (C, 4), minSICN (C,)) of the current gmsh model's tets."""
    tags, coords, _ = gmsh.model.mesh.getNodes()
    index = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
    index[tags] = np.arange(len(tags))
    etags, enodes = gmsh.model.mesh.getElementsByType(4)
    q = np.asarray(gmsh.model.mesh.getElementQualities(etags, "minSICN")) if len(etags) else np.empty(0)
    return coords.reshape(-1, 3), index[enodes.reshape(-1, 4)], q


def _model_to_meshdata(gmsh, comm):
    """``dolfinx.io.gmsh.model_to_mesh`` on rank 0's current model."""
    return dolfinx.io.gmsh.model_to_mesh(gmsh.model if gmsh is not None else None, comm, 0, gdim=3)


def load_mesh(path, comm=None, *, support: str = "bottom", scale: float = 1.0, min_quality: float = 0.0, verbose: bool = False):
    """Read a tetrahedral volume mesh into DOLFINx.

    A ``.msh`` file is read by gmsh; any other format by meshio. A file written by this
    module (with "free"/"support" groups) is loaded as it is. Any other file is checked
    (:func:`check_volume_mesh`) and given the standard groups: its physical volumes (or
    meshio cell sets) become the material groups ("core" when it has none); its boundary
    becomes "free" and "support" (``support``: "bottom", "none" or a named surface group
    of the file).

    Parameters
    ----------
    path : str or Path
    comm : MPI communicator, default MPI.COMM_WORLD
    support : str
        Which boundary is supported (ignored for files written by this module).
    scale : float
        Factor applied to the coordinates.
    min_quality : float
        Smallest accepted gmsh minSICN.

    Returns
    -------
    dolfinx.io.gmsh.MeshData
        ``.mesh``, ``.cell_tags``, ``.facet_tags``, ``.physical_groups``.

    Raises
    ------
    FileNotFoundError
        The file does not exist.
    MeshError
        Empty, unreadable, not a volume mesh (surface-only, no tets), inverted or degenerate
        cells, quality below ``min_quality``, non-manifold or open boundary, an unknown
        ``support`` group.
    """
    comm = MPI.COMM_WORLD if comm is None else comm
    path = Path(path)
    name = f"mesh file {str(path)!r}"
    stack = contextlib.ExitStack()

    def prepare():
        # Everything that can fail runs here, on rank 0, before the collective mesh creation.
        if not path.is_file() or path.stat().st_size == 0 or not (_is_own_file(path) and scale == 1.0):
            raw = _read_raw(path, scale, verbose)
            check_volume_mesh(raw.nodes, raw.tets, name=name)
            bnd = _boundary_triangles(raw.tets)
            mask = _support_faces(raw, bnd, support, name)
        else:
            raw = None
        with contextlib.ExitStack() as attempt:
            gmsh = attempt.enter_context(_gmsh_model("load", verbose))
            if raw is None:
                gmsh.merge(str(path))
            else:
                _raw_to_model(gmsh, raw, mask, bnd)
                _, _, q = _qualities(gmsh)
                check_volume_mesh(raw.nodes, raw.tets, name=name, min_quality=min_quality, qualities=q)
            stack.push(attempt.pop_all())  # keep the model open for model_to_mesh
        return None

    _on_root(comm, prepare)
    with stack:
        if comm.rank == 0:
            import gmsh

            return _model_to_meshdata(gmsh, comm)
        return _model_to_meshdata(None, comm)


def _is_own_file(path: Path) -> bool:
    side = _sidecar(path)
    if path.suffix.lower() != ".msh" or not side.is_file():
        return False
    try:
        return json.loads(side.read_text()).get("mesher") == MESHER_VERSION
    except (OSError, ValueError):
        return False


# -- generation --------------------------------------------------------------------


def fine_radius(cfg) -> float:
    """R: the radius around p meshed at ``fine_size``.

    ``mesh.fine_radius`` when given; else the stamp radius, or the tool's reach (its
    radius, or a probe's tip radius, plus the longest drag of a shear pattern) if that is
    larger.
    """
    if cfg.mesh.fine_radius is not None:
        return float(cfg.mesh.fine_radius)
    tool = cfg.tool.params.radius
    reach = tool
    for pattern in cfg.patterns:
        p = pattern.params
        r = getattr(p, "tip_radius", tool)
        reach = max(reach, r + max(getattr(p, "drags", (0.0,))))
    return max(cfg.stamp.radius, reach)


def far_size(cfg) -> float:
    """Element size of a generated fine mesh beyond its graded zone (``mesh.far_size``, default coarse_size)."""
    return float(cfg.mesh.far_size) if cfg.mesh.far_size is not None else float(cfg.mesh.coarse_size)


def point_tag(point) -> str:
    """A short stable name for an acquisition point (8 hex digits of its coordinates)."""
    p = np.asarray(point, dtype=np.float64).reshape(3)
    return hashlib.sha256(json.dumps([float(f"{v:.9g}") for v in p]).encode()).hexdigest()[:8]


def _inputs(cfg, kind: str, point=None) -> dict:
    """What a mesh depends on (the hashed inputs)."""
    import gmsh

    obj = cfg.object
    d = {
        "mesher": MESHER_VERSION,
        "gmsh": gmsh.__version__,
        "kind": kind,
        "shape": obj.shape,
        "params": dataclasses.asdict(obj.params),
        "layers": [[layer.name, layer.thickness] for layer in obj.layers],
        "support": obj.support,
        "coarse_size": cfg.mesh.coarse_size,
        "min_quality": cfg.mesh.min_quality,
    }
    if obj.shape == "mesh":
        f = cfg.resolve(obj.params.path)
        d["file_sha256"] = hashlib.sha256(f.read_bytes()).hexdigest() if f.is_file() else None
    if kind != "coarse":
        d["fine_size"] = cfg.mesh.fine_size
    if kind == "fine":
        d["point"] = [float(v) for v in point]
        d["radius"] = fine_radius(cfg)
        d["grading"] = cfg.mesh.grading if cfg.mesh.grading is not None else cfg.stamp.radius
        if cfg.mesh.far_size is not None:  # only when set: the files of unchanged configs stay valid
            d["far_size"] = far_size(cfg)
    return d


def _hash(inputs: dict) -> str:
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()[:16]


def _sidecar(path: Path) -> Path:
    return path.with_name(path.name + ".json")


def _up_to_date(path: Path, digest: str) -> dict | None:
    side = _sidecar(path)
    if not (path.is_file() and side.is_file()):
        return None
    try:
        meta = json.loads(side.read_text())
    except (OSError, ValueError):
        return None
    return meta if meta.get("hash") == digest else None


def _build_geometry(gmsh, cfg) -> ShapeGeometry:
    obj = cfg.object
    entry = SHAPES[obj.shape]
    layers = tuple((layer.name, layer.thickness) for layer in obj.layers)
    return entry.builder(obj.params, layers=layers, support=obj.support, source=cfg.resolve,
                         read_mesh_file=add_mesh_file_to_model)


def _tag_groups(gmsh, cfg, geo: ShapeGeometry, name: str) -> None:
    """Physical volume groups per material, "support" and "free" surfaces."""
    for i, (group, vols) in enumerate(geo.volumes.items(), start=1):
        gmsh.model.addPhysicalGroup(3, vols, tag=i, name=group)
    support = cfg.object.support
    if support == "none":
        sup = []
    elif support == "bottom":
        boxes = {s: gmsh.model.getBoundingBox(2, s) for s in geo.boundary}
        zmin = min(b[2] for b in boxes.values())
        zmax = max(b[5] for b in boxes.values())
        tol = 1e-3 * (zmax - zmin)  # OCC bounding boxes are padded by ~1e-7 (absolute)
        sup = [s for s, b in boxes.items() if b[5] - b[2] <= tol and abs(b[2] - zmin) <= tol]
        if not sup:
            raise MeshError(f"{name}: support = 'bottom' but the shape has no flat face at its lowest z = {zmin:g}")
    else:
        raise MeshError(f"{name}: object.support = {support!r}: a generated shape supports 'bottom' or 'none' (named groups are for user meshes)")
    gmsh.model.addPhysicalGroup(2, [s for s in geo.boundary if s not in sup], tag=FREE_TAG, name="free")
    if sup:
        gmsh.model.addPhysicalGroup(2, sup, tag=SUPPORT_TAG, name="support")


def _distance_to_triangles(p: np.ndarray, nodes: np.ndarray, tris: np.ndarray) -> float:
    """Euclidean distance from the point p (3,) to a triangulated surface (T, 3)."""
    a, b, c = nodes[tris[:, 0]], nodes[tris[:, 1]], nodes[tris[:, 2]]
    n = np.cross(b - a, c - a)
    nn = np.einsum("ij,ij->i", n, n)
    ok = nn > 0
    # inside the triangle's prism: the distance to its plane
    w = p - a
    t = np.where(ok, np.einsum("ij,ij->i", w, n) / np.where(ok, nn, 1.0), 0.0)
    q = p - t[:, None] * n
    inside = ok.copy()
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("ij,ij->i", np.cross(v - u, q - u), n) >= 0
    best = np.abs(t * np.sqrt(nn))[inside].min() if inside.any() else np.inf
    # otherwise the nearest point lies on an edge
    for u, v in ((a, b), (b, c), (c, a)):
        e = v - u
        ee = np.maximum(np.einsum("ij,ij->i", e, e), 1e-300)
        s_ = np.clip(np.einsum("ij,ij->i", p - u, e) / ee, 0.0, 1.0)
        best = min(best, float(np.linalg.norm(u + s_[:, None] * e - p, axis=1).min()))
    return float(best)


def _distance_to_boundary(gmsh, geo: ShapeGeometry, point) -> float:
    best = math.inf
    for s in geo.boundary:
        q, _ = gmsh.model.getClosestPoint(2, s, list(map(float, point)))
        best = min(best, float(np.linalg.norm(np.asarray(q) - point)))
    return best


def _generate(cfg, kind: str, point, path: Path, verbose: bool) -> dict:
    """Mesh the scene's shape with gmsh and write ``path`` (rank 0 only). Returns metadata."""
    name = f"scene {cfg.scene.name!r} ({cfg.object.shape})"
    m = cfg.mesh
    t0 = time.perf_counter()
    with _gmsh_model(f"{cfg.scene.name}-{kind}", verbose) as gmsh:
        geo = _build_geometry(gmsh, cfg)
        _tag_groups(gmsh, cfg, geo, name)
        opt = gmsh.option.setNumber
        opt("Mesh.MeshSizeFromPoints", 0)
        opt("Mesh.MeshSizeFromCurvature", 0)
        opt("Mesh.MeshSizeExtendFromBoundary", 0)
        opt("Mesh.Algorithm", 6)
        opt("Mesh.Algorithm3D", 10)  # HXT: far fewer slivers than Delaunay (min SICN 0.25 vs 0.007 on the pillow)
        opt("Mesh.Optimize", 1)
        opt("Mesh.ElementOrder", 1)
        if kind == "coarse":
            opt("Mesh.MeshSizeMax", m.coarse_size)
        elif kind == "uniform-fine":
            opt("Mesh.MeshSizeMax", m.fine_size)
        else:
            p = np.asarray(point, dtype=np.float64)
            dist = _distance_to_boundary(gmsh, geo, p)
            if dist > 0.25 * m.coarse_size:
                raise MeshError(
                    f"{name}: acquisition point {p.tolist()} is {dist:.4g} from the surface; "
                    f"expected a point on the surface (within a quarter of mesh.coarse_size = {m.coarse_size:g})"
                )
            radius = fine_radius(cfg)
            grading = m.grading if m.grading is not None else cfg.stamp.radius
            f = gmsh.model.mesh.field
            d = f.add("MathEval")
            px, py, pz = (repr(float(v)) for v in p)
            f.setString(d, "F", f"Sqrt((x-({px}))^2+(y-({py}))^2+(z-({pz}))^2)")
            th = f.add("Threshold")
            f.setNumber(th, "InField", d)
            f.setNumber(th, "SizeMin", m.fine_size)
            f.setNumber(th, "SizeMax", far_size(cfg))
            f.setNumber(th, "DistMin", radius)
            f.setNumber(th, "DistMax", radius + grading)
            f.setAsBackgroundMesh(th)
            opt("Mesh.MeshSizeMax", far_size(cfg))
        gmsh.model.mesh.generate(3)
        seconds = time.perf_counter() - t0
        nodes, tets, q = _qualities(gmsh)
        check_volume_mesh(nodes, tets, name=f"{name}, {kind} mesh", min_quality=m.min_quality, qualities=q)
        mesh_volume = float(_signed_volumes(nodes, tets).sum())
        _write_model(gmsh, path)
    return {
        "seconds": seconds,
        "min_quality": float(q.min()),
        "cells": int(len(tets)),
        "mesh_volume": mesh_volume,
        "exact_volume": geo.exact_volume,
    }


def _build(cfg, kind: str, point, path: Path, comm, verbose: bool, force: bool) -> SceneMesh:
    comm = MPI.COMM_WORLD if comm is None else comm
    inputs = _inputs(cfg, kind, point) if comm.rank == 0 else None

    def make():
        digest = _hash(inputs)
        meta = None if force else _up_to_date(path, digest)
        if meta is not None:
            return meta, True
        if cfg.object.shape == "mesh":
            meta = _user_mesh(cfg, kind, point, path, verbose)
        else:
            meta = _generate(cfg, kind, point, path, verbose)
        meta.update(hash=digest, mesher=MESHER_VERSION, inputs=inputs)
        side = _sidecar(path)
        tmp = side.with_name(f".{side.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(meta, indent=1, sort_keys=True))
        os.replace(tmp, side)  # after the mesh: a crash in between leaves a stale hash -> remesh
        return meta, False

    meta, reused = _on_root(comm, make)
    keep = kind != "coarse" and cfg.solver.reuse_problem
    if keep and reused and _KEPT_MESH and _KEPT_MESH[0][0] == (str(path), meta.get("hash")) and _KEPT_MESH[0][1] is comm:
        return dataclasses.replace(_KEPT_MESH[0][2], reused=True)
    data = load_mesh(path, comm, verbose=verbose)
    stats = mesh_stats(data.mesh, min_quality=meta.get("min_quality"), seconds=meta.get("seconds"))
    out = SceneMesh(path=path, data=data, stats=stats, kind=kind, point=None if point is None else tuple(map(float, point)), reused=reused)
    _KEPT_MESH.clear()
    if keep:
        _KEPT_MESH.append(((str(path), meta.get("hash")), comm, out))
    return out


#: The last fine mesh read with ``solver.reuse_problem``: ((file, input hash), comm, SceneMesh).
#: The same Mesh object lets ``solve.py`` keep its problem for the point's next pattern.
_KEPT_MESH: list = []


def add_mesh_file_to_model(params, *, support: str = "bottom", source=None) -> ShapeGeometry:
    """Read, check and add a user's mesh file to the current gmsh model (the "mesh" shape).

    Parameters
    ----------
    params : MeshFileParams
        ``path`` (relative to the config's folder through ``source``) and ``scale``.
    support : str
        "bottom", "none" or a physical surface group of the file.
    source : callable, optional
        Resolves ``params.path`` (``SceneConfig.resolve``).
    """
    import gmsh

    path = source(params.path) if source is not None else Path(params.path)
    name = f"mesh file {str(path)!r}"
    raw = _read_raw(Path(path), params.scale, verbose=False)
    check_volume_mesh(raw.nodes, raw.tets, name=name)
    bnd = _boundary_triangles(raw.tets)
    mask = _support_faces(raw, bnd, support, name)
    volumes, boundary = _raw_to_model(gmsh, raw, mask, bnd)
    return ShapeGeometry(volumes=volumes, boundary=boundary, notes={"meshed": True, "name": name, "raw": raw, "support": bnd[mask]})


def _write_model(gmsh, path: Path) -> None:
    """Write the current model's mesh to ``path`` atomically (gmsh 4.1 binary)."""
    gmsh.option.setNumber("Mesh.SaveAll", 0)
    gmsh.option.setNumber("Mesh.Binary", 1)
    gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.msh")
    gmsh.write(str(tmp))
    os.replace(tmp, path)


def _target_size(cfg, kind: str, point):
    """Element size as a function of the distance d from p (the graded fine mesh)."""
    m = cfg.mesh
    if kind == "coarse":
        return lambda d: np.full_like(d, m.coarse_size)
    if kind == "uniform-fine":
        return lambda d: np.full_like(d, m.fine_size)
    radius = fine_radius(cfg)
    grading = m.grading if m.grading is not None else cfg.stamp.radius
    return lambda d: m.fine_size + (m.coarse_size - m.fine_size) * np.clip((d - radius) / grading, 0.0, 1.0)


def _user_mesh(cfg, kind: str, point, path: Path, verbose: bool) -> dict:
    """Meshes of a user-mesh scene (rank 0, serial DOLFINx).

    The coarse mesh is the file's mesh itself. A fine mesh refines it (DOLFINx's Plaza
    refinement of the marked cells' edges, repeated) until every cell is no longer than
    the graded target size at its distance from p; the surface stays the file's faceted
    surface and the material and surface groups carry over to the children.
    """
    params = cfg.object.params
    t0 = time.perf_counter()
    with _gmsh_model("user", verbose) as gmsh:
        geo = _build_geometry(gmsh, cfg)
        raw, name = geo.notes["raw"], geo.notes["name"]
        _, _, q = _qualities(gmsh)
        check_volume_mesh(raw.nodes, raw.tets, name=name, min_quality=cfg.mesh.min_quality, qualities=q)
        if kind == "coarse":
            _write_model(gmsh, path)
            return {"seconds": time.perf_counter() - t0, "min_quality": float(q.min()), "cells": int(len(raw.tets)),
                    "mesh_volume": float(_signed_volumes(raw.nodes, raw.tets).sum()), "exact_volume": None}
        data = _model_to_meshdata(gmsh, MPI.COMM_SELF)
    msh, ct, ft = data.mesh, data.cell_tags, data.facet_tags
    if point is not None:
        p = np.asarray(point, dtype=np.float64)
        dist = _distance_to_triangles(p, raw.nodes, _boundary_triangles(raw.tets))
        if dist > 0.25 * cfg.mesh.coarse_size:
            raise MeshError(
                f"{name}: acquisition point {p.tolist()} is {dist:.4g} from the surface; "
                f"expected a point on the surface (within a quarter of mesh.coarse_size = {cfg.mesh.coarse_size:g})"
            )
    target = _target_size(cfg, kind, point)
    for _ in range(16):
        tdim = msh.topology.dim
        cells = np.arange(msh.topology.index_map(tdim).size_local, dtype=np.int32)
        x = msh.geometry.x[msh.geometry.dofmaps[0][cells]]
        h = np.linalg.norm(x[:, [1, 2, 3, 2, 3, 3]] - x[:, [0, 0, 0, 1, 1, 2]], axis=2).mean(axis=1)
        d = np.zeros(len(cells)) if point is None else np.maximum(np.linalg.norm(x.mean(axis=1) - p, axis=1) - h, 0.0)
        size = target(d)
        # mean edge length against the target; a split halves it, so 1.4 lands near 0.7-1.0
        marked = cells[(h > 1.4 * size) & (size < cfg.mesh.coarse_size)]
        if marked.size == 0:
            break
        msh.topology.create_connectivity(tdim, 1)
        msh.topology.create_connectivity(tdim - 1, tdim)
        edges = dolfinx.mesh.compute_incident_entities(msh.topology, marked, tdim, 1)
        fine, parent_cell, parent_facet = dolfinx.mesh.refine(
            msh, edges, partitioner=None, option=dolfinx.mesh.RefinementOption.parent_cell_and_facet
        )
        fine.topology.create_connectivity(tdim - 1, tdim)
        ct = dolfinx.mesh.transfer_meshtag(ct, fine, parent_cell)
        ft = dolfinx.mesh.transfer_meshtag(ft, fine, parent_cell, parent_facet)
        msh = fine
    # Back to arrays and into gmsh (for the quality check and the .msh file).
    nodes = np.asarray(msh.geometry.x, dtype=np.float64)
    tets = np.asarray(msh.geometry.dofmaps[0], dtype=np.int64)
    vol = _signed_volumes(nodes, tets)
    tets[vol < 0] = tets[vol < 0][:, [0, 2, 1, 3]]  # DOLFINx orders cell vertices by index
    cell_group = np.zeros(len(tets), dtype=np.int64)
    cell_group[ct.indices] = ct.values
    msh.topology.create_connectivity(2, 3)
    sup_facets = ft.indices[ft.values == SUPPORT_TAG]
    sup = np.sort(np.asarray(dolfinx.mesh.entities_to_geometry(msh, 2, sup_facets), dtype=np.int64), axis=1)
    bnd = _boundary_triangles(tets)
    sup_set = {tuple(t) for t in sup.tolist()}
    mask = np.array([tuple(t) in sup_set for t in bnd.tolist()], dtype=bool)
    refined = _RawMesh(nodes, tets, cell_group, dict(raw.cell_names), np.empty((0, 3), np.int64), np.empty(0, np.int64), {})
    with _gmsh_model("refined", verbose) as gmsh:
        _raw_to_model(gmsh, refined, mask, bnd)
        _, _, q = _qualities(gmsh)
        check_volume_mesh(nodes, tets, name=f"{name}, {kind} mesh", min_quality=cfg.mesh.min_quality, qualities=q)
        _write_model(gmsh, path)
    return {"seconds": time.perf_counter() - t0, "min_quality": float(q.min()), "cells": int(len(tets)),
            "mesh_volume": float(_signed_volumes(nodes, tets).sum()), "exact_volume": None}


def _mesh_dir(cfg, out_dir) -> Path:
    return Path(out_dir) if out_dir is not None else cfg.output_dir / "meshes"


def build_coarse_mesh(cfg, out_dir=None, comm=None, *, verbose: bool = False, force: bool = False) -> SceneMesh:
    """The scene's coarse mesh (uniform ``mesh.coarse_size``), generated or reused.

    Parameters
    ----------
    cfg : SceneConfig
    out_dir : path, optional
        Folder of the mesh files; default ``<scene output>/meshes``. Writes ``coarse.msh``
        and its sidecar ``coarse.msh.json``.
    comm : MPI communicator, default MPI.COMM_WORLD
    verbose : bool
        Let gmsh print its progress.
    force : bool
        Regenerate even when the file is up to date.

    Returns
    -------
    SceneMesh

    For ``shape = "mesh"`` the coarse mesh is the user's file itself (checked, scaled,
    given the standard physical groups).
    """
    return _build(cfg, "coarse", None, _mesh_dir(cfg, out_dir) / "coarse.msh", comm, verbose, force)


def build_fine_mesh(cfg, point, out_dir=None, comm=None, *, tag: str | None = None, verbose: bool = False, force: bool = False) -> SceneMesh:
    """The fine mesh for the acquisition point p, graded by gmsh size fields.

    Element size ``mesh.fine_size`` within :func:`fine_radius` R of p, growing linearly
    to :func:`far_size` (``mesh.far_size``, default ``mesh.coarse_size``) at R +
    ``mesh.grading`` (default ``stamp.radius``) (a gmsh Threshold field on the distance
    |x - p|). With ``mesh.uniform_fine = true`` the whole
    object is meshed at ``fine_size`` (one file, ``fine-uniform.msh``, for every point).

    Parameters
    ----------
    cfg : SceneConfig
    point : array_like of shape (3,)
        p, a point on the object's surface (scene units); farther than a quarter of
        ``mesh.coarse_size`` from it raises :class:`MeshError`.
    out_dir : path, optional
        Default ``<scene output>/meshes``; writes ``fine-<tag>.msh`` (+ ``.json``).
    comm : MPI communicator, default MPI.COMM_WORLD
    tag : str, optional
        Names the file; default :func:`point_tag` of p.

    Returns
    -------
    SceneMesh
    """
    p = np.asarray(point, dtype=np.float64)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise MeshError(f"point: expected 3 finite coordinates, got {np.asarray(point).tolist()}")
    if cfg.mesh.uniform_fine:
        return _build(cfg, "uniform-fine", None, _mesh_dir(cfg, out_dir) / "fine-uniform.msh", comm, verbose, force)
    name = f"fine-{tag or point_tag(p)}.msh"
    return _build(cfg, "fine", p, _mesh_dir(cfg, out_dir) / name, comm, verbose, force)


# -- numpy views -------------------------------------------------------------------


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
        raise MeshError(f"mesh_arrays: expected a tetrahedral mesh, got {top.cell_type.name} cells of dimension {top.dim}")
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
