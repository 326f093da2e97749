"""A simulator-like loop: enrich 500 frames of a moving contact with a fitted database.

    python examples/simulator.py runs/pillow/pillow.h5 [--frames 500] [--object NAME]

This is what a real-time simulator does with ``ddenrich.runtime``, and it needs nothing but
numpy and h5py (plus the ``ddenrich.runtime``, ``ddenrich.database`` and
``ddenrich.descriptors`` modules, which import nothing else).

The coarse simulation is the simulator's business. Here a stand-in produces, every frame,
a smooth coarse displacement: a Gaussian dent pressed into the surface under the tool,
dragged slightly along the direction of motion. The loop is the part to copy:

1. once: load the fitted model, bind the object (precomputes site descriptors and
   neighbour lists);
2. every frame: ``bound.enrich(contact_point, displacement)`` and add the offsets to the
   coarse surface, ``s~ = x + u + e`` (eq. 1).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from ddenrich.database import ExampleDatabase
from ddenrich.runtime import Enricher

# -- The moving contact --------------------------------------------------------------------
#
# The tool slides on the part of the surface that faces up (the pillow's top; the support is
# at the bottom): an ellipse around the centre of the surface vertices with n_z > 0.7. Each
# frame's contact is put on the surface by taking the height of the nearest up-facing vertex;
# the enricher projects it exactly onto the closest triangle.


def contact_path(surface_points: np.ndarray, surface_normals: np.ndarray, frames: int) -> np.ndarray:
    """(frames, 3) contact points on the up-facing surface, one loop of an ellipse."""
    up = surface_normals[:, 2] > 0.7
    if not up.any():
        up = surface_normals[:, 2] >= surface_normals[:, 2].max() - 1e-9
    top = surface_points[up]
    centre = top.mean(axis=0)
    half = 0.3 * (top.max(axis=0) - top.min(axis=0))
    t = np.linspace(0.0, 2.0 * np.pi, frames, endpoint=False)
    xy = centre[:2] + np.stack([half[0] * np.cos(t), half[1] * np.sin(t)], axis=1)
    nearest = np.argmin(((top[None, :, :2] - xy[:, None, :]) ** 2).sum(-1), axis=1)
    return np.column_stack([xy, top[nearest, 2]])


# -- The stand-in coarse simulation --------------------------------------------------------
#
# u(x) = g(x) (-depth n + drag d),  g(x) = exp(-|x - p|^2 / (2 width^2))
# with the normal n at the contact and the unit direction of motion d.


def coarse_displacement(points, p, normal, direction, depth, width, drag):
    g = np.exp(-((points - p) ** 2).sum(axis=1) / (2.0 * width * width))
    return g[:, None] * (-depth * normal + drag * direction)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("database", help="a fitted example database (.h5); see `ddenrich fit`")
    parser.add_argument("--frames", type=int, default=500, help="frames of the moving contact (default 500)")
    parser.add_argument("--object", help="object to bind (default: the first stored)")
    parser.add_argument("--depth", type=float, help="dent depth of the stand-in coarse simulation (default h/3)")
    parser.add_argument("--width", type=float, help="dent width (default h)")
    parser.add_argument("--rotation", choices=("mls", "none"), default="mls")
    args = parser.parse_args(argv)

    # 1. Load and bind, once.
    t0 = time.perf_counter()
    enricher = Enricher.load(args.database)
    with ExampleDatabase.open(args.database, "r") as db:
        obj = db.object(args.object or db.object_names()[0])
    t1 = time.perf_counter()
    bound = enricher.bind(obj.points, obj.volumes, obj.surface_points, obj.surface_normals,
                          obj.surface_triangles, density=obj.density, rotation=args.rotation)
    t2 = time.perf_counter()
    print(f"loaded  {enricher} in {1e3 * (t1 - t0):.1f} ms")
    print(f"bound   object {obj.name!r}: {bound} in {1e3 * (t2 - t1):.1f} ms")

    h = bound.h
    depth = h / 3.0 if args.depth is None else args.depth
    width = h if args.width is None else args.width
    path = contact_path(obj.surface_points, bound.surface_normals, args.frames)
    normal = np.array([0.0, 0.0, 1.0])

    # 2. The frame loop.
    times = np.empty(args.frames)
    largest = 0.0
    rules: dict[str, int] = {}
    for k in range(args.frames):
        p = path[k]
        step = path[(k + 1) % args.frames] - p
        direction = step / max(np.linalg.norm(step), 1e-300)
        u = coarse_displacement(obj.points, p, normal, direction, depth, width, 0.3 * depth)
        start = time.perf_counter()
        result = bound.enrich(p, u)
        times[k] = time.perf_counter() - start
        enriched = obj.surface_points + u[obj.surface_vertices] + result.offsets  # eq. (1)
        if not np.isfinite(enriched).all():
            print(f"frame {k}: non-finite enriched surface", file=sys.stderr)
            return 1
        largest = max(largest, float(np.abs(result.offsets).max()))
        rules[result.rule] = rules.get(result.rule, 0) + 1

    ms = 1e3 * times
    print(f"frames  {args.frames}: enrich median {np.median(ms):.3f} ms, p95 {np.percentile(ms, 95):.3f} ms, "
          f"max {ms.max():.3f} ms")
    print(f"offsets largest |e| = {largest:.4g} (dent depth {depth:.4g}); frame rules {rules}")
    print("all frames finite")
    return 0


if __name__ == "__main__":
    sys.exit(main())
