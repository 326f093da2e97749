"""Examples from outside a solver: a captured or modelled deformed surface (paper §6.6).

The paper scans a real pillow, registers the partial scan with the base mesh, marks the
deformed contact point and "generates a displacement map"; the deformation descriptor comes
from the real-time (coarse) simulation with the contact point displaced the same way.
:func:`import_example` does the same with a surface mesh in any meshio format:

1. The coarse model is solved with the rigid tool touching the rest surface at the contact
   point p (outward normal n) and moved by the tool displacement Delta: sphere centre
   c = p + R n + Delta (:class:`~ddenrich.acquisition.coarse.simulate.CoarseSimulator`). Its
   displacement u_c gives the deformation descriptor at p, and with the site descriptor the
   stamping frame B (docs/METHOD.md §4-§5), exactly as for a solved example.
2. The detail is a **height field along b_z** (what a displacement map of a scan is): on the
   stamp grid, d = (h_scan - h_coarse) b_z (stored, like every stamp, as B^T R^T d with R
   the coarse MLS rotation at p), where h is the height b_z . (y - p) of the scanned
   surface and of the coarse deformed surface y = x + u_c(x), each interpolated from its
   projected triangles (:func:`~ddenrich.acquisition.sites.stamps.make_stamp`). The grid
   coordinates are those of the deformed surfaces; they differ from the rest coordinates of
   a solved example's stamp by the coarse tangential displacement, which is small near a
   press (a documented approximation). The mask is where both surfaces cover the node.

The example is stored with provenance ``"imported"`` and the file, the contact and the
tool displacement in its parameters.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ddenrich.database import Example, ExampleDatabase
from ddenrich.descriptors import deformation_descriptor, site_descriptor, stamping_frame

from .._fenics import MPI
from .._rows import index_of_rows
from ..coarse.simulate import CoarseSimulator
from ..mesh.files import MeshError, read_with_meshio
from ..mesh.meshing import build_coarse_mesh
from ..mesh.views import mesh_arrays
from ..scene._schema import UsageError
from ..sites.render import subdivide_surface, subdivision_levels
from ..sites.stamps import make_stamp, taper_weights
from .task import vertex_to_quadrature

__all__ = ["read_surface", "import_example"]


def read_surface(path) -> tuple[np.ndarray, np.ndarray]:
    """Points (V, 3) and triangles (T, 3) of a surface mesh file (any meshio format).

    Quads are split in two; a file without triangles or quads, or one meshio cannot read
    (meshio calls ``sys.exit`` on some), raises ValueError naming it; a missing file
    FileNotFoundError, a folder IsADirectoryError, an empty file UsageError.
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"--deformed: expected a surface mesh file, got {str(path)!r}, which is a "
                                "folder")
    if not path.is_file():
        raise FileNotFoundError(f"deformed surface {str(path)!r} does not exist")
    if path.stat().st_size == 0:
        raise UsageError(f"--deformed: expected a surface mesh file, got {str(path)!r}, which is empty (0 "
                         "bytes)")
    try:
        m = read_with_meshio(path)
    except MeshError as err:
        raise ValueError(f"deformed surface {str(path)!r}: {err}") from None
    tris = [c.data for c in m.cells if c.type == "triangle"]
    quads = [c.data for c in m.cells if c.type == "quad"]
    for q in quads:
        tris.append(np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]]))
    if not tris:
        kinds = sorted({c.type for c in m.cells}) or ["none"]
        raise ValueError(f"deformed surface {str(path)!r}: expected triangles or quads, got cells {kinds}")
    points = np.asarray(m.points, dtype=np.float64)
    if points.shape[1] == 2:
        points = np.column_stack([points, np.zeros(len(points))])
    tri = np.concatenate(tris).astype(np.int64)
    if not np.all(np.isfinite(points)):
        raise ValueError(f"deformed surface {str(path)!r}: NaN or infinite coordinates")
    return points, tri


def _vertex_normals(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals of a triangulation (orientation as given)."""
    a, b, c = points[tri[:, 0]], points[tri[:, 1]], points[tri[:, 2]]
    fn = np.cross(b - a, c - a)
    n = np.zeros_like(points)
    for k in range(3):
        np.add.at(n, tri[:, k], fn)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.maximum(norm, 1e-300)


def _heights(points, tri, normals, p, B, cfg):
    """Height b_z . (y - p) of a surface on the stamp grid, and its coverage."""
    stamp, mask = make_stamp(points, tri, normals, points - p, p, B, cfg.stamp.radius,
                             cfg.stamp.resolution, 0.0)
    return stamp[..., 2], mask


def import_example(cfg, deformed, contact, tool_displacement, *, database=None, key=None,
                   replace: bool = False) -> Example:
    """Turn a deformed surface into an example and store it in the scene's database.

    Parameters
    ----------
    cfg : SceneConfig
    deformed : path
        The deformed surface (a registered scan or a modelled surface), scene units, in the
        object's coordinates; any format meshio reads.
    contact : array_like of shape (3,)
        The contact point on the *rest* surface (snapped to the nearest coarse surface vertex).
    tool_displacement : array_like of shape (3,)
        How far the tool (and the contact) moved: p' = p + Delta.
    database : path, optional
        Default: the scene's database, which must hold the object (run ``ddenrich segment``
        or ``acquire`` first).
    key : str, optional
        Default ``<object>/imported/<file stem>``.

    Returns
    -------
    Example
    """
    db_path = Path(database) if database is not None else cfg.database_path
    contact = _vec(contact, "--contact")
    delta = _vec(tool_displacement, "--tool-displacement")
    if np.linalg.norm(delta) == 0:
        raise UsageError("--tool-displacement: expected a non-zero displacement (the tool must move), got "
                         "0,0,0")
    scan, scan_tri = read_surface(deformed)
    if not db_path.exists():
        raise FileNotFoundError(f"database {str(db_path)!r} does not exist; run `ddenrich segment` first")
    with ExampleDatabase.open(db_path, "r") as db:
        if cfg.scene.name not in db.object_names():
            raise ValueError(f"{db_path}: no object {cfg.scene.name!r}; run `ddenrich segment {cfg.source}` "
                             "first")
        rec = db.object(cfg.scene.name)

    S = rec.surface_points
    dist = np.linalg.norm(S - contact, axis=1)
    v = int(np.argmin(dist))
    if dist[v] > cfg.mesh.coarse_size:
        raise UsageError("--contact: expected a point on the rest surface (within mesh.coarse_size = "
                         f"{cfg.mesh.coarse_size:g}), got {contact.tolist()}, {dist[v]:.4g} "
                         f"{cfg.scene.units} from the surface")
    p, n = S[v], rec.surface_normals[v]

    coarse = build_coarse_mesh(cfg, comm=MPI.COMM_SELF)
    sim = CoarseSimulator(coarse, cfg)
    u_nodes = sim.apply(p, delta)  # the scene's coupling, as at acquisition and in a simulator
    _, tets = mesh_arrays(coarse.mesh)
    u_q = vertex_to_quadrature(u_nodes, tets, cfg.descriptors.quadrature)
    d = cfg.descriptors
    site = site_descriptor(rec.points, rec.volumes, p, d.window, d.site_order, density=rec.density,
                           normalization=d.normalization, cutoff=d.cutoff)
    deform = deformation_descriptor(rec.points, rec.volumes, u_q, p, d.window, d.deformation_order,
                                    cutoff=d.cutoff)
    B, rule = stamping_frame(n, site, deform, threshold=d.frame_threshold, return_rule=True,
                             mode=d.frame_mode, motion=delta)

    # the coarse deformed surface, refined so that its heights are well sampled
    nodes = index_of_rows(sim.vertex_points, S, "coarse surface vertices")
    cell = 2 * cfg.stamp.radius / (cfg.stamp.resolution - 1)
    levels = subdivision_levels(S, rec.surface_triangles, cell, most=4)
    render = subdivide_surface(S, rec.surface_triangles, rec.surface_normals, levels)
    moved = render.points + render.interpolate(u_nodes[nodes])
    h_coarse, m_coarse = _heights(moved, render.triangles, render.normals, p, B, cfg)

    scan_n = _vertex_normals(scan, scan_tri)
    near = np.linalg.norm(scan - (p + delta), axis=1) < cfg.stamp.radius
    if not near.any():
        raise ValueError(f"{deformed}: no vertex within stamp.radius = {cfg.stamp.radius:g} of the displaced "
                         f"contact {(p + delta).tolist()}; is the scan registered to the object?")
    if float(np.mean(scan_n[near] @ B[:, 2])) < 0:
        scan_n = -scan_n  # the scan's triangles are wound inward: flip so normals face the tool
    h_scan, m_scan = _heights(scan, scan_tri, scan_n, p, B, cfg)
    mask = m_coarse & m_scan
    if not mask.any():
        raise ValueError(f"{deformed}: the scan and the coarse surface do not overlap on the stamp grid")
    w = taper_weights(cfg.stamp.radius, cfg.stamp.resolution, cfg.stamp.taper)
    # d = dh b_z, written in the co-rotated frame R B like a solved example's stamp
    dh = np.where(mask, (h_scan - h_coarse) * w, 0.0)
    local = B.T @ np.asarray(deform.R).T @ B[:, 2]  # b_z in the co-rotated frame
    stamp = dh[..., None] * local

    name = key or f"{rec.name}/imported/{Path(deformed).stem}"
    example = Example(
        key=name, object=rec.name, pattern="imported",
        params={"file": str(Path(deformed).resolve()), "contact": p.tolist(),
                "tool_displacement": delta.tolist(), "depth": float(max(-delta @ n, 0.0))},
        contact_point=p, normal=n, frame=B, frame_rule=rule,
        site=site.in_frame(B).vector, deformation=deform.in_frame(B).vector,
        h=d.window, site_order=d.site_order, deformation_order=d.deformation_order,
        stamp=stamp, mask=mask, stamp_radius=cfg.stamp.radius,
        solver={"coarse_model": cfg.coarse.model, "render_levels": levels,
                "scan_vertices": int(len(scan)), "scan_triangles": int(len(scan_tri))},
        status="ok", provenance="imported",
        diagnostics={"det_F": float(deform.det_F), "inverted": bool(deform.inverted),
                     "detail_max": float(np.abs(stamp).max()), "coverage": float(mask.mean())},
    )
    with ExampleDatabase.open(db_path, "a") as db:
        db.add_example(example, replace=replace)
    return example


def _vec(value, name: str) -> np.ndarray:
    given = value
    if isinstance(value, str):
        try:
            value = [float(x) for x in value.split(",")]
        except ValueError:
            raise UsageError(f"{name}: expected X,Y,Z (three numbers), got {given!r}") from None
    try:
        a = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise UsageError(f"{name}: expected three finite numbers X,Y,Z, got {given!r}") from None
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise UsageError(f"{name}: expected three finite numbers X,Y,Z, got {given!r}")
    return a
