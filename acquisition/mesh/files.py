"""Mesh files: reading and checking a tetrahedral mesh file, writing this package's ``.msh`` files.

A user's mesh (``object.shape = "mesh"``; gmsh's ``.msh`` or any meshio format of
:data:`MESHIO_EXTENSIONS`) is read into plain arrays, checked (:func:`check_volume_mesh`)
and put into a gmsh model as discrete entities with the physical groups of a scene mesh
(the table in :mod:`ddenrich.acquisition.mesh.meshing`): its physical volumes (or meshio cell
sets) become the material groups, its boundary "free" and "support".
:func:`load_mesh` reads any such file into DOLFINx; :func:`add_mesh_file_to_model` is the
reader the "mesh" shape's builder is handed (``acquisition/scene/shapes.py``).

Files are read with gmsh itself (``gmsh.merge``) and handed to
``dolfinx.io.gmsh.model_to_mesh``, as ``dolfinx.io.gmsh.read_from_msh`` does, so that the
checks run first and gmsh stays quiet. gmsh runs on rank 0 of the communicator only; an
error there is raised on every rank.

The meshes :mod:`ddenrich.acquisition.mesh.meshing` generates are written here (``.msh``, gmsh
4.1 binary, atomically); a file whose JSON sidecar ``<file>.json`` names the current
:data:`MESHER_VERSION` is loaded as it is, without the checks.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._fenics import MPI, dolfinx
from ..scene.shapes import ShapeGeometry

__all__ = [
    "MESHIO_EXTENSIONS",
    "MeshError",
    "add_mesh_file_to_model",
    "check_volume_mesh",
    "load_mesh",
    "read_with_meshio",
]

#: Bumped when the meshing procedure changes, so that old files are regenerated.
MESHER_VERSION = 1

#: Physical surface tags (volume groups are numbered 1.. in layer order).
FREE_TAG, SUPPORT_TAG = 1, 2

#: Mesh-file formats read by meshio, by extension (gmsh's .msh is read by gmsh itself).
MESHIO_EXTENSIONS = (".vtu", ".vtk", ".xdmf", ".xmf", ".mesh", ".med", ".inp", ".off", ".ply", ".stl", ".obj",
                     ".h5m", ".bdf", ".nas", ".f3grid", ".su2", ".dat", ".tet", ".node", ".ele")


class MeshError(ValueError):
    """A mesh (a file or a generated shape) is unusable; the message names it and why."""


def read_with_meshio(path):
    """``meshio.read(path)``, its failures as one MeshError ("meshio cannot read it (...)").

    meshio raises many kinds of exception, and on some malformed files (an empty or garbled
    .vtu) prints "Error: Couldn't read file ..." and calls ``sys.exit(1)``: the SystemExit
    and the printed line become the MeshError's message. The caller prefixes the file's role.
    """
    import meshio

    said = io.StringIO()
    try:
        with contextlib.redirect_stdout(said):
            return meshio.read(str(path))
    except (Exception, SystemExit) as err:
        printed = said.getvalue().strip()
        why = printed if isinstance(err, SystemExit) and printed else f"{type(err).__name__}: {err}"
        raise MeshError(f"meshio cannot read it ({why})") from None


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
        raise MeshError(f"{name}: {int(np.sum(~np.isfinite(nodes).all(axis=1)))} node(s) have NaN or "
                        "infinite coordinates")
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
        raise MeshError(f"{name}: non-manifold: {n} face(s) are shared by more than two cells (e.g. vertices "
                        f"{faces[np.argmax(counts)].tolist()})")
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
        raise MeshError(f"mesh file {str(path)!r}: unknown format {ext!r}; valid: .msh, "
                        f"{', '.join(MESHIO_EXTENSIONS)}")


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
            raise MeshError(f"mesh file {str(path)!r}: expected linear tetrahedra, got {', '.join(names)} "
                            "cells")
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
                raise MeshError(f"mesh file {str(path)!r}: every cell must be in exactly one physical "
                                f"volume; {len(tets)} of {total} cell entries are")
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
    try:
        m = read_with_meshio(path)
    except MeshError as err:
        raise MeshError(f"mesh file {str(path)!r}: {err}") from None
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
                        names[int(t)] = inv.get(int(t),
                                                f"{'volume' if kind == 'tetra' else 'surface'}{int(t)}")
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
        raw = dataclasses.replace(raw, nodes=raw.nodes[used], tets=new[raw.tets],
                                  triangles=new[raw.triangles[ok]], tri_group=raw.tri_group[ok])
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
            raise MeshError(f"{name}: support = 'bottom' but no boundary face lies on the lowest plane z = "
                            f"{z.min():g}")
        return mask
    wanted = [k for k, v in raw.tri_names.items() if v == support]
    if not wanted:
        valid = ", ".join(repr(v) for v in raw.tri_names.values()) or "none in the file"
        raise MeshError(f"{name}: object.support = {support!r} is not a physical surface group; valid: "
                        f"'bottom', 'none', {valid}")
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


def load_mesh(path, comm=None, *, support: str = "bottom", scale: float = 1.0, min_quality: float = 0.0,
              verbose: bool = False):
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


# -- the "mesh" shape, writing files ----------------------------------------------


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
    return ShapeGeometry(volumes=volumes, boundary=boundary, notes={"meshed": True, "name": name, "raw": raw,
                                                                    "support": bnd[mask]})


def _sidecar(path: Path) -> Path:
    return path.with_name(path.name + ".json")


def _write_model(gmsh, path: Path) -> None:
    """Write the current model's mesh to ``path`` atomically (gmsh 4.1 binary)."""
    gmsh.option.setNumber("Mesh.SaveAll", 0)
    gmsh.option.setNumber("Mesh.Binary", 1)
    gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.msh")
    gmsh.write(str(tmp))
    os.replace(tmp, path)
