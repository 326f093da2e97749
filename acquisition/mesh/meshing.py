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
(``General.Terminal = 0``) unless ``verbose=True``. Reading, checking and writing mesh files
is :mod:`ddenrich.acquisition.mesh.files`; the numpy views of a mesh (``mesh_stats``,
``mesh_arrays``, ``write_xdmf``) are :mod:`ddenrich.acquisition.mesh.views`; import them
from there.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._fenics import MPI, dolfinx
from ..scene.mesh_sizes import far_size, fine_radius, grading
from ..scene.shapes import SHAPES, ShapeGeometry
from .files import (
    FREE_TAG,
    MESHER_VERSION,
    SUPPORT_TAG,
    MeshError,
    _boundary_triangles,
    _gmsh_model,
    _model_to_meshdata,
    _on_root,
    _qualities,
    _raw_to_model,
    _RawMesh,
    _sidecar,
    _signed_volumes,
    _write_model,
    add_mesh_file_to_model,
    check_volume_mesh,
    load_mesh,
)
from .views import MeshStats, mesh_stats

__all__ = ["SceneMesh", "build_coarse_mesh", "build_fine_mesh", "point_tag"]


# -- results -----------------------------------------------------------------------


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


# -- generation --------------------------------------------------------------------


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
        d["grading"] = grading(cfg)
        if cfg.mesh.far_size is not None:  # only when set: the files of unchanged configs stay valid
            d["far_size"] = far_size(cfg)
    return d


def _hash(inputs: dict) -> str:
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()[:16]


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
            raise MeshError(f"{name}: support = 'bottom' but the shape has no flat face at its lowest z = "
                            f"{zmin:g}")
    else:
        raise MeshError(f"{name}: object.support = {support!r}: a generated shape supports 'bottom' or "
                        "'none' (named groups are for user meshes)")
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
        # HXT: far fewer slivers than Delaunay (min SICN 0.25 vs 0.007 on the pillow)
        opt("Mesh.Algorithm3D", 10)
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
                    f"{name}: acquisition point {p.tolist()} is {dist:.4g} from the surface; expected a "
                    f"point on the surface (within a quarter of mesh.coarse_size = {m.coarse_size:g})"
                )
            radius = fine_radius(cfg)
            grade = grading(cfg)
            f = gmsh.model.mesh.field
            d = f.add("MathEval")
            px, py, pz = (repr(float(v)) for v in p)
            f.setString(d, "F", f"Sqrt((x-({px}))^2+(y-({py}))^2+(z-({pz}))^2)")
            th = f.add("Threshold")
            f.setNumber(th, "InField", d)
            f.setNumber(th, "SizeMin", m.fine_size)
            f.setNumber(th, "SizeMax", far_size(cfg))
            f.setNumber(th, "DistMin", radius)
            f.setNumber(th, "DistMax", radius + grade)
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
    if (keep and reused and _KEPT_MESH and _KEPT_MESH[0][0] == (str(path), meta.get("hash"))
        and _KEPT_MESH[0][1] is comm):
        return dataclasses.replace(_KEPT_MESH[0][2], reused=True)
    data = load_mesh(path, comm, verbose=verbose)
    stats = mesh_stats(data.mesh, min_quality=meta.get("min_quality"), seconds=meta.get("seconds"))
    out = SceneMesh(path=path, data=data, stats=stats, kind=kind,
                    point=None if point is None else tuple(map(float, point)), reused=reused)
    _KEPT_MESH.clear()
    if keep:
        _KEPT_MESH.append(((str(path), meta.get("hash")), comm, out))
    return out


#: The last fine mesh read with ``solver.reuse_problem``: ((file, input hash), comm, SceneMesh).
#: The same Mesh object lets ``solve.py`` keep its problem for the point's next pattern.
_KEPT_MESH: list = []


def _target_size(cfg, kind: str, point):
    """Element size as a function of the distance d from p (the graded fine mesh)."""
    m = cfg.mesh
    if kind == "coarse":
        return lambda d: np.full_like(d, m.coarse_size)
    if kind == "uniform-fine":
        return lambda d: np.full_like(d, m.fine_size)
    radius = fine_radius(cfg)
    grade = grading(cfg)
    return lambda d: m.fine_size + (m.coarse_size - m.fine_size) * np.clip((d - radius) / grade, 0.0, 1.0)


def _user_mesh(cfg, kind: str, point, path: Path, verbose: bool) -> dict:
    """Meshes of a user-mesh scene (rank 0, serial DOLFINx).

    The coarse mesh is the file's mesh itself. A fine mesh refines it (DOLFINx's Plaza
    refinement of the marked cells' edges, repeated) until every cell is no longer than
    the graded target size at its distance from p; the surface stays the file's faceted
    surface and the material and surface groups carry over to the children.
    """
    t0 = time.perf_counter()
    with _gmsh_model("user", verbose) as gmsh:
        geo = _build_geometry(gmsh, cfg)
        raw, name = geo.notes["raw"], geo.notes["name"]
        _, _, q = _qualities(gmsh)
        check_volume_mesh(raw.nodes, raw.tets, name=name, min_quality=cfg.mesh.min_quality, qualities=q)
        if kind == "coarse":
            _write_model(gmsh, path)
            return {"seconds": time.perf_counter() - t0, "min_quality": float(q.min()),
                    "cells": int(len(raw.tets)),
                    "mesh_volume": float(_signed_volumes(raw.nodes, raw.tets).sum()), "exact_volume": None}
        data = _model_to_meshdata(gmsh, MPI.COMM_SELF)
    msh, ct, ft = data.mesh, data.cell_tags, data.facet_tags
    if point is not None:
        p = np.asarray(point, dtype=np.float64)
        dist = _distance_to_triangles(p, raw.nodes, _boundary_triangles(raw.tets))
        if dist > 0.25 * cfg.mesh.coarse_size:
            raise MeshError(
                f"{name}: acquisition point {p.tolist()} is {dist:.4g} from the surface; expected a point on "
                f"the surface (within a quarter of mesh.coarse_size = {cfg.mesh.coarse_size:g})"
            )
    target = _target_size(cfg, kind, point)
    for _ in range(16):
        tdim = msh.topology.dim
        cells = np.arange(msh.topology.index_map(tdim).size_local, dtype=np.int32)
        x = msh.geometry.x[msh.geometry.dofmaps[0][cells]]
        h = np.linalg.norm(x[:, [1, 2, 3, 2, 3, 3]] - x[:, [0, 0, 0, 1, 1, 2]], axis=2).mean(axis=1)
        d = (np.zeros(len(cells)) if point is None else np.maximum(np.linalg.norm(x.mean(axis=1) - p,
                                                                                  axis=1) - h, 0.0))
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
    refined = _RawMesh(nodes, tets, cell_group, dict(raw.cell_names), np.empty((0, 3), np.int64),
                       np.empty(0, np.int64), {})
    with _gmsh_model("refined", verbose) as gmsh:
        _raw_to_model(gmsh, refined, mask, bnd)
        _, _, q = _qualities(gmsh)
        check_volume_mesh(nodes, tets, name=f"{name}, {kind} mesh", min_quality=cfg.mesh.min_quality,
                          qualities=q)
        _write_model(gmsh, path)
    return {"seconds": time.perf_counter() - t0, "min_quality": float(q.min()), "cells": int(len(tets)),
            "mesh_volume": float(_signed_volumes(nodes, tets).sum()), "exact_volume": None}


def _mesh_dir(cfg, out_dir) -> Path:
    return Path(out_dir) if out_dir is not None else cfg.output_dir / "meshes"


def build_coarse_mesh(cfg, out_dir=None, comm=None, *, verbose: bool = False,
                      force: bool = False) -> SceneMesh:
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


def build_fine_mesh(cfg, point, out_dir=None, comm=None, *, tag: str | None = None, verbose: bool = False,
                    force: bool = False) -> SceneMesh:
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
        return _build(cfg, "uniform-fine", None, _mesh_dir(cfg, out_dir) / "fine-uniform.msh", comm, verbose,
                      force)
    name = f"fine-{tag or point_tag(p)}.msh"
    return _build(cfg, "fine", p, _mesh_dir(cfg, out_dir) / name, comm, verbose, force)
