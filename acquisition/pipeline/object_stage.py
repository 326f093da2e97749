"""Stage 1 of the acquisition: the coarse mesh of a scene -> its :class:`ObjectRecord`.

:func:`prepare_object` meshes the object (``meshing.build_coarse_mesh``), computes its
quadrature (``docs/METHOD.md §2``), its boundary surface, the site segmentation and the
acquisition points (``docs/METHOD.md §3.5``), and stores them as the database's
:class:`ObjectRecord`, recomputed only when the sections of :data:`OBJECT_INPUTS` change.
Re-exported by :mod:`ddenrich.acquisition.pipeline.run`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ddenrich.database import ExampleDatabase, ObjectRecord
from ddenrich.descriptors import boundary_surface, mesh_quadrature

from .._fenics import dolfinx
from .._rows import nearest_rows
from ..mesh.files import SUPPORT_TAG
from ..mesh.meshing import build_coarse_mesh
from ..mesh.views import mesh_arrays
from ..scene.config import SceneConfig, scene_hash
from ..sites.segmentation import segment_sites
from ..sites.segmentation_output import plot_segmentation, write_segmentation_vtu
from .progress import format_seconds

__all__ = ["OBJECT_INPUTS", "ObjectInfo", "prepare_object"]

#: Sections the object record (quadrature, surface, segmentation) depends on.
OBJECT_INPUTS = ("object", "mesh", "descriptors", "sites")


def _support_input_nodes(scene_mesh) -> np.ndarray:
    """Input (file) indices of the mesh nodes on the clamped support surface, on rank 0."""
    msh = scene_mesh.mesh
    ft = scene_mesh.facet_tags
    ids = np.zeros(0, dtype=np.int64)
    if ft is not None:
        facets = ft.find(SUPPORT_TAG)
        if len(facets):
            msh.topology.create_connectivity(2, 3)
            geo = dolfinx.mesh.entities_to_geometry(msh, 2, facets)
            inputs = np.asarray(msh.geometry.input_global_indices, dtype=np.int64)
            ids = np.unique(inputs[geo.reshape(-1)])
    parts = msh.comm.gather(ids, root=0)
    if msh.comm.rank != 0:
        return None
    return np.unique(np.concatenate(parts)) if parts else ids


def _input_order(scene_mesh):
    """Sorted unique input indices of the mesh nodes (the numbering of mesh_arrays), rank 0."""
    msh = scene_mesh.mesh
    n = msh.geometry.index_map().size_local
    ids = np.asarray(msh.geometry.input_global_indices[:n], dtype=np.int64)
    parts = msh.comm.gather(ids, root=0)
    return np.unique(np.concatenate(parts)) if msh.comm.rank == 0 else None


def _layer_density(cfg: SceneConfig, scene_mesh, n_cells: int):
    """Per-cell density rho_m from the layers' materials (cells in file order), rank 0.

    None when every material has density 1 (the method's default, nothing to gather).
    """
    mats = [layer.material for layer in cfg.object.layers] + [cfg.object.material]
    if all(m.density == 1.0 for m in mats):
        return None
    msh = scene_mesh.mesh
    ct = scene_mesh.cell_tags
    n_local = msh.topology.index_map(3).size_local
    tags = np.zeros(n_local, dtype=np.int64)
    if ct is not None:
        keep = ct.indices < n_local
        tags[ct.indices[keep]] = ct.values[keep]
    orig = np.asarray(msh.topology.original_cell_index[:n_local], dtype=np.int64)
    parts = msh.comm.gather((orig, tags), root=0)
    if msh.comm.rank != 0:
        return None
    orig = np.concatenate([p[0] for p in parts])
    tags = np.concatenate([p[1] for p in parts])
    by_tag = {i + 1: m.density for i, m in enumerate(mats)}  # volume groups are 1.. in layer order
    order = np.argsort(orig, kind="stable")
    if len(order) != n_cells:
        raise RuntimeError(f"layer densities: {len(order)} tagged cells for {n_cells} cells")
    return np.array([by_tag.get(int(t), 1.0) for t in tags[order]])


@dataclass(frozen=True)
class ObjectInfo:
    """What the tasks need of the object, broadcast to every group (small arrays)."""

    record: ObjectRecord
    tets: np.ndarray
    rule: str


def prepare_object(cfg: SceneConfig, db: ExampleDatabase | None, comm, *, log=print, force: bool = False):
    """Stage 1: coarse mesh, quadrature, surface, segmentation -> ObjectRecord (rank 0).

    Reuses the record stored in ``db`` when its inputs (the hash of
    :data:`OBJECT_INPUTS`) are unchanged. Returns ``(ObjectInfo, segmentation or None,
    coarse SceneMesh)`` on rank 0 and ``(None, None, coarse SceneMesh)`` elsewhere.
    Writes the segmentation VTU and PNG under ``<output>/segmentation/``.
    """
    rank0 = comm.rank == 0
    digest = scene_hash(cfg, *OBJECT_INPUTS, plan=False)
    name = cfg.scene.name
    coarse = build_coarse_mesh(cfg, comm=comm)
    nodes, tets = mesh_arrays(coarse.mesh)
    support = _support_input_nodes(coarse)
    inputs = _input_order(coarse)
    density_cells = _layer_density(cfg, coarse, 0 if tets is None else len(tets))
    if not rank0:
        return None, None, coarse

    rule = cfg.descriptors.quadrature
    if db is not None and name in db.object_names() and not force:
        rec = db.object(name)
        if rec.attrs.get("inputs") == digest and rec.labels is not None:
            log(f"object {name}: reusing the stored segmentation ({rec.attrs.get('regions')} regions, "
                f"{len(rec.acquisition_vertices)} acquisition points)")
            return ObjectInfo(rec, tets, rule), None, coarse

    t0 = time.perf_counter()
    points, volumes, density = mesh_quadrature(nodes, tets, rule=rule, cell_density=density_cells)
    surf = boundary_surface(nodes, tets)
    on_support = (np.isin(inputs[surf.vertices], support) if support is not None
                  else np.zeros(len(surf.vertices), bool))
    allowed = ~on_support
    if cfg.sites.restrict.group is not None:
        raise ValueError(f"sites.restrict.group: the generated shapes have no surface group "
                         f"{cfg.sites.restrict.group!r}; use sites.restrict.box")

    seg = segment_sites(points, volumes, surf.points, surf.normals, cfg.descriptors, cfg.sites,
                        density=density, allowed=allowed)
    seg_dir = cfg.output_dir / "segmentation"
    seg_dir.mkdir(parents=True, exist_ok=True)
    if cfg.output.paraview:
        write_segmentation_vtu(seg_dir / "regions.vtu", surf.points, surf.triangles, seg)
    if cfg.output.figures:
        plot_segmentation(seg_dir / "regions.png", surf.points, surf.triangles, seg,
                          title=f"{name}: {seg.k} regions")
    surface_vertices = surf.vertices if rule == "vertex" else nearest_rows(points, surf.points)
    rec = ObjectRecord(
        name=name, points=points, volumes=volumes, density=density,
        surface_points=surf.points, surface_triangles=surf.triangles, surface_normals=surf.normals,
        surface_vertices=surface_vertices, site_vectors=seg.vectors, site_frames=seg.frames,
        labels=seg.labels, acquisition_vertices=seg.acquisition_vertices,
        attrs={
            "inputs": digest, "h": cfg.descriptors.window, "site_order": cfg.descriptors.site_order,
            "normalization": cfg.descriptors.normalization, "quadrature": rule,
            "site_vectors_frame": "own stamping frame", "regions": int(seg.k),
            "criterion": seg.criterion, "scores": {str(k): float(v) for k, v in seg.scores.items()},
            "frame_rules": list(seg.rules), "mesh": "coarse", "coarse_size": cfg.mesh.coarse_size,
            "units": cfg.scene.units, "on_support": on_support.tolist(),
        },
    )
    if db is not None:
        db.write_object(rec, replace=name in db.object_names())
    log(f"object {name}: {len(points)} quadrature points, {len(surf.points)} surface vertices, "
        f"{seg.k} regions, {len(seg.acquisition_vertices)} acquisition points "
        f"({format_seconds(time.perf_counter() - t0)})")
    return ObjectInfo(rec, tets, rule), seg, coarse
