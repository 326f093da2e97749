"""ddenrich segment SCENE: site regions of the coarse surface and the acquisition points.

This is stage 1 of the acquisition pipeline on its own
(:func:`ddenrich.acquisition.pipeline.run.prepare_object`): the same object record, the same
files, so a later ``ddenrich acquire`` reuses what this wrote.
"""

from __future__ import annotations

import time

import numpy as np

from ..scene.config import load_scene

DESCRIPTION = (
    "Builds (or reuses) the scene's coarse mesh, evaluates the site descriptor at every "
    "surface vertex in its own frame, clusters the vertices with k-means (k from "
    "sites.regions, or chosen by sites.criterion when 'auto'), picks one acquisition point "
    "per region (the vertex nearest the centroid, off the clamped support and within "
    "sites.restrict), stores labels and points in the scene database, and writes "
    "<output>/segmentation/regions.vtu (ParaView) and regions.png. A rerun with unchanged "
    "[object], [mesh], [descriptors] and [sites] reuses the stored segmentation."
)


def add_args(parser) -> None:
    parser.add_argument("scene", help="scene config (TOML)")
    parser.add_argument("--force", action="store_true",
                        help="segment again even if the database holds a segmentation made with the same "
                             "inputs")
    parser.add_argument("--no-database", action="store_true",
                        help="do not read or write the scene database (files and summary only)")


def run(args) -> int:
    from .._fenics import MPI
    from ..pipeline.object_stage import prepare_object
    from ..pipeline.run import check_inputs, open_database

    cfg = load_scene(args.scene)
    check_inputs(cfg)  # a bad mesh file: a config error, before the database is created
    comm = MPI.COMM_WORLD
    t0 = time.perf_counter()
    db = None
    if not args.no_database and comm.rank == 0:
        db = open_database(cfg)
    try:
        info, seg, _ = prepare_object(cfg, db, comm, log=print if comm.rank == 0 else (lambda *a, **k: None),
                                      force=args.force or args.no_database)
    finally:
        if db is not None:
            db.close()
    if comm.rank != 0:
        return 0
    seconds = time.perf_counter() - t0
    rec = info.record
    S = rec.surface_points.shape[0]
    print()
    if seg is None:  # reused from the database
        k = int(rec.attrs.get("regions", int(rec.labels.max()) + 1))
        print(f"{cfg.scene.name}: stored segmentation, {S} surface vertices, k = {k} "
              f"({cfg.database_path}); --force segments again")
        print(_record_summary(rec, k))
        return 0
    how = f"k = {seg.k}" + (f" chosen by {seg.criterion}" if seg.criterion else " (sites.regions)")
    print(f"{cfg.scene.name}: {S} surface vertices, {rec.points.shape[0]} quadrature points, "
          f"h = {cfg.descriptors.window:g} {cfg.scene.units}; {how}; {seconds:.1f} s")
    if seg.scores:
        name = "elbow (distance below the chord)" if seg.criterion == "elbow" else "silhouette"
        print(f"  {name} per k: " + ", ".join(f"{k}: {v:.3f}" for k, v in sorted(seg.scores.items())))
    rules = {r: seg.rules.count(r) for r in sorted(set(seg.rules))}
    print("  frames: " + ", ".join(f"{n} by {r}" for r, n in rules.items())
          + (f" ({int(seg.reoriented.sum())} reference frames reoriented by the moment polynomial)"
             if seg.reoriented.any() else ""))
    print()
    print(seg.summary())
    print()
    out = cfg.output_dir / "segmentation"
    for name, enabled in (("regions.vtu", cfg.output.paraview), ("regions.png", cfg.output.figures)):
        if enabled and (out / name).exists():
            print(f"wrote {out / name}")
    if db is not None:
        print(f"stored labels and acquisition points of object {rec.name!r} in {cfg.database_path}")
    for i, d in enumerate(seg.snap_distances):
        if d > cfg.descriptors.window:
            print(f"warning: sites.points[{int(seg.point_indices[i])}] is {d:.3g} {cfg.scene.units} from the "
                  f"surface (more than the window h = {cfg.descriptors.window:g})")
    return 0


def _record_summary(rec, k: int) -> str:
    sizes = np.bincount(rec.labels, minlength=k)
    lines = [f"{'region':>6} {'vertices':>8}"] + [f"{r:>6} {int(n):>8}" for r, n in enumerate(sizes)]
    lines += ["", f"{'point':>5} {'region':>6} {'vertex':>7}  position"]
    for i, v in enumerate(rec.acquisition_vertices):
        x = rec.surface_points[v]
        lines.append(f"{i:>5} {int(rec.labels[v]):>6} {int(v):>7}  ({x[0]:.4g}, {x[1]:.4g}, {x[2]:.4g})")
    return "\n".join(lines)
