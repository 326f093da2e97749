"""ddenrich mesh SCENE: write the scene's coarse mesh and its graded fine meshes."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ddenrich.database import ExampleDatabase

from ..scene._schema import UsageError
from ..scene.config import load_scene
from ._args import output_folder

DESCRIPTION = (
    "Write <output>/meshes/coarse.msh and fine-<tag>.msh for each acquisition point, print "
    "their cells, vertices and P1/P2 vector DOFs. Points: --point (repeatable), else the "
    "acquisition points of the scene's database (after `ddenrich segment`), else the scene's "
    "sites.points snapped to the nearest coarse surface vertex, else the coarse surface vertex "
    "nearest to the top centre of the object (tag 'top'). Files whose "
    "inputs are unchanged are reused; XDMF copies for ParaView are written when "
    "output.paraview is true."
)


def add_args(parser) -> None:
    parser.add_argument("scene", help="scene config (TOML)")
    parser.add_argument("--point", action="append", default=[], metavar="X,Y,Z",
                        help="an acquisition point on the surface (scene units); repeatable")
    parser.add_argument("--uniform", action="store_true",
                        help="also write the uniform fine mesh (every cell at mesh.fine_size), the baseline")
    parser.add_argument("--coarse-only", action="store_true", help="write the coarse mesh only")
    parser.add_argument("--out", metavar="DIR",
                        help="folder of the mesh files (default <output>/meshes); a folder "
                        "that exists or can be created, checked before anything is written")
    parser.add_argument("--force", action="store_true", help="regenerate even up-to-date files")
    parser.add_argument("--verbose", action="store_true", help="let gmsh print its progress")


def _parse_point(text: str):
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 3:
        raise UsageError(f"--point: expected X,Y,Z (three numbers), got {text!r}")
    if not all(math.isfinite(v) for v in values):
        raise UsageError(f"--point: expected X,Y,Z (three finite numbers), got {text!r}")
    return tuple(values)


def _database_points(cfg):
    """Acquisition points stored in the scene's database, if there is one with them."""
    if not cfg.database_path.is_file():
        return []
    try:
        with ExampleDatabase.open(cfg.database_path, "r") as db:
            for name in db.object_names():
                rec = db.object(name)
                if rec.acquisition_vertices is not None and len(rec.acquisition_vertices):
                    # indices into the surface vertices; default file tags, as `acquire` uses
                    return [(None, tuple(map(float, rec.surface_points[v])))
                            for v in rec.acquisition_vertices]
    except (OSError, KeyError, ValueError, AttributeError):
        return []
    return []


def _check_points(cfg, given) -> None:
    """Refuse a --point off the object's surface (UsageError: bad input) before any file is written.

    The fine meshing's test (at most a quarter of ``mesh.coarse_size`` from the surface),
    done up front so that a bad point leaves no coarse mesh behind, and with the distance
    to the trimmed faces of a generated shape (a face's projection counts only inside the
    face, else its edges and corners), or to the faceted surface of a user mesh.
    """
    from ..mesh.files import _boundary_triangles, _gmsh_model
    from ..mesh.meshing import _build_geometry, _distance_to_triangles

    limit = 0.25 * cfg.mesh.coarse_size
    with _gmsh_model("points") as gmsh:
        geo = _build_geometry(gmsh, cfg)
        raw = geo.notes.get("raw")
        for text, p in given:
            p = np.asarray(p, dtype=np.float64)
            if raw is not None:
                dist = _distance_to_triangles(p, raw.nodes, _boundary_triangles(raw.tets))
            else:
                dist = _distance_to_faces(gmsh, geo.boundary, p)
            if dist > limit:
                raise UsageError(f"--point: expected a point on the surface of the object (within {limit:g} "
                                f"{cfg.scene.units}, a quarter of mesh.coarse_size), got {text!r}, "
                                f"{dist:.4g} {cfg.scene.units} from the surface")


def _distance_to_faces(gmsh, faces, p) -> float:
    """Distance from p to the union of the (trimmed) OCC faces: faces, their edges, corners."""
    best = np.inf

    def project(dim, tag):
        nonlocal best
        try:
            q, par = gmsh.model.getClosestPoint(dim, tag, list(map(float, p)))
            if gmsh.model.isInside(dim, tag, list(par), parametric=True):
                best = min(best, float(np.linalg.norm(np.asarray(q) - p)))
        except Exception:  # degenerate OCC entities (a fillet's pole) have no projection
            pass

    curves, corners = set(), set()
    for s in faces:
        project(2, s)
        curves.update(abs(c) for _, c in gmsh.model.getBoundary([(2, s)], oriented=False))
    for c in curves:
        project(1, c)
        corners.update(abs(v) for _, v in gmsh.model.getBoundary([(1, c)], oriented=False))
    for v in corners:
        best = min(best, float(np.linalg.norm(np.asarray(gmsh.model.getValue(0, v, [])) - p)))
    return best


def _surface_nodes(coarse):
    """Coordinates (S, 3) of the coarse mesh's boundary vertices (on every rank)."""
    from ..mesh.files import _boundary_triangles
    from ..mesh.views import mesh_arrays

    nodes, tets = mesh_arrays(coarse.mesh, all_ranks=True)
    return nodes[np.unique(_boundary_triangles(tets))]


def _snap(surface, point):
    """The surface vertex nearest to ``point`` (how sites.points are snapped)."""
    return tuple(map(float, surface[np.argmin(np.linalg.norm(surface - np.asarray(point), axis=1))]))


def _top_point(surface):
    """The surface vertex nearest to the top centre of the bounding box."""
    lo, hi = surface.min(axis=0), surface.max(axis=0)
    return _snap(surface, (0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), hi[2]))


def run(args) -> int:
    cfg = load_scene(args.scene)  # a bad scene is refused before DOLFINx and gmsh load
    from .._fenics import MPI
    from ..mesh.meshing import build_coarse_mesh, build_fine_mesh
    from ..mesh.views import write_xdmf
    from ..pipeline.run import check_inputs

    comm = MPI.COMM_WORLD
    points = [(None, _parse_point(p)) for p in args.point]
    if args.out is not None:
        output_folder(args.out, "--out")
    check_inputs(cfg)  # a bad mesh file: a config error, before anything is written
    if points and not args.coarse_only:
        _check_points(cfg, list(zip(args.point, (p for _, p in points))))
    meshes = [build_coarse_mesh(cfg, args.out, comm, verbose=args.verbose, force=args.force)]
    if not args.coarse_only:
        if not points:
            points = _database_points(cfg)
        if not points and cfg.sites.points:
            surface = _surface_nodes(meshes[0])
            points = [(None, _snap(surface, p)) for p in cfg.sites.points]
        if not points:
            points = [("top", _top_point(_surface_nodes(meshes[0])))]
        for tag, p in points:
            meshes.append(build_fine_mesh(cfg, p, args.out, comm, tag=tag, verbose=args.verbose,
                                          force=args.force))
        if args.uniform and not cfg.mesh.uniform_fine:
            ucfg = dataclasses.replace(cfg, mesh=dataclasses.replace(cfg.mesh, uniform_fine=True))
            meshes.append(build_fine_mesh(ucfg, points[0][1], args.out, comm, verbose=args.verbose,
                                          force=args.force))
    if cfg.output.paraview:
        for m in meshes:
            write_xdmf(m.data, m.path.with_suffix(".xdmf"))
    if comm.rank == 0:
        u = cfg.scene.units
        print(f"{'mesh':<16} {'cells':>8} {'vertices':>8} {'P1 DOFs':>9} {'P2 DOFs':>9} "
              f"{'h_min':>8} {'h_max':>8} {'quality':>7} {'gmsh s':>7}  point [{u}]")
        for m in meshes:
            s = m.stats
            q = f"{s.min_quality:.3f}" if s.min_quality is not None else "-"
            t = f"{s.seconds:.2f}" if s.seconds is not None else "-"
            where = "" if m.point is None else ", ".join(f"{v:.4g}" for v in m.point)
            flag = " (reused)" if m.reused else ""
            print(f"{m.path.stem:<16} {s.cells:>8} {s.vertices:>8} {s.p1_dofs:>9} {s.p2_dofs:>9} "
                  f"{s.h_min:>8.3g} {s.h_max:>8.3g} {q:>7} {t:>7}  {where}{flag}", flush=True)
        fine = meshes[1:]
        reused = sum(m.reused for m in meshes)
        extra = (f", {len(fine)} fine mesh{'es' if len(fine) != 1 else ''} (largest "
                 f"{max(m.stats.cells for m in fine)} cells, {max(m.stats.p2_dofs for m in fine)} P2 "
                 "DOFs)") if fine else ""
        print(f"{cfg.scene.name}: coarse {meshes[0].stats.cells} cells{extra} in {meshes[0].path.parent}"
              f" ({reused} reused{', XDMF written' if cfg.output.paraview else ''})", flush=True)
    return 0

