"""A simulator-like loop: enrich 500 frames of a moving contact with a fitted database.

    python examples/simulator.py runs/pillow/pillow.h5 [--frames 500] [--object NAME]

This is what a real-time simulator does with ``ddenrich.runtime``, and it needs nothing but
numpy and h5py (plus the ``ddenrich.runtime``, ``ddenrich.database`` and
``ddenrich.descriptors`` modules, which import nothing else).

The coarse simulation is the simulator's business, but *how the tool drives it* is part of
the contract: the examples' coarse states were made with a coupling
(``enricher.coupling``; docs/METHOD.md §9), and the simulator must impose the same one, or
its coarse state -- and so the descriptors and the detail -- will not match the examples'.
The loop is the part to copy:

1. once: load the fitted model, bind the object (precomputes site descriptors and
   neighbour lists), describe the coarse model's free surface (``CoarseSurface``);
2. every frame: ask the coupling for the constraints of the contact and the tool's motion,
   impose them on the coarse model (here with Lagrange multipliers), and
   ``bound.enrich(contact_point, displacement, tool=(centre, radius))``; add the offsets to
   the coarse surface, ``s~ = x + u + e`` (eq. 1).

The stand-in coarse model is a smooth compliance, ``u(x) = sum_k g(x - X_k) f_k`` with the
forces f_k at the constrained nodes and ``g(r) = exp(-|r|^2 / (2 w^2))``: the constraints
``C u = t`` give ``(C G C^T) lambda = t``, ``f = C^T lambda`` -- exactly how a finite-element
simulator imposes them with its stiffness (``[[K, C^T], [C, 0]]``), with ``G`` in place of
``K^-1``.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from ddenrich.database import ExampleDatabase
from ddenrich.runtime import CoarseSurface, Enricher, tool_motion

# -- The moving contact --------------------------------------------------------------------
#
# The tool slides on the part of the surface that faces up (the pillow's top; the support is
# at the bottom): an ellipse around the centre of the surface vertices with n_z > 0.7. Each
# frame's contact is put on the surface by taking the height of the nearest up-facing vertex;
# the coupling and the enricher project it exactly onto the closest triangle.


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


# -- The stand-in coarse simulation, driven by the coupling ------------------------------------


class SmoothCompliance:
    """u(x) = sum_k g(x - X_k) f_k: the coarse response to forces at surface nodes."""

    def __init__(self, points: np.ndarray, surface: CoarseSurface, width: float):
        self.points = points
        self.surface = surface
        self.width = width

    def _g(self, x: np.ndarray, nodes: np.ndarray) -> np.ndarray:
        d2 = ((x[:, None, :] - self.surface.points[nodes][None, :, :]) ** 2).sum(-1)
        return np.exp(-d2 / (2.0 * self.width**2))

    def solve(self, constraints) -> np.ndarray:
        """The displacement (M, 3) at ``points`` that satisfies ``sum_k W_ck u(X_k) = t_c``."""
        nodes, W = constraints.nodes, constraints.weights
        G = self._g(self.surface.points[nodes], nodes)  # (K, K): the compliance among the nodes
        S = W @ G @ W.T  # (C, C), the same for the three components
        lam = np.linalg.solve(S, constraints.targets)  # (C, 3)
        forces = W.T @ lam  # (K, 3): f = C^T lambda
        return self._g(self.points, nodes) @ forces


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("database", help="a fitted example database (.h5); see `ddenrich fit`")
    parser.add_argument("--frames", type=int, default=500, help="frames of the moving contact (default 500)")
    parser.add_argument("--object", help="object to bind (default: the first stored)")
    parser.add_argument("--depth", type=float,
                        help="press depth of the tool (default: 2/3 of the tool radius, "
                                                    "or h/2 when the model does not record the tool)")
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
    coupling = enricher.coupling
    if coupling is None:
        print("the database does not record the coarse coupling of its examples; refit it with this version",
              file=sys.stderr)
        return 1
    print(f"coupling {coupling}: the coarse model is driven the way the examples' coarse states were")

    # The coarse model's free surface: every surface vertex off the clamped support.
    free = ~np.asarray(obj.attrs.get("on_support", np.zeros(len(obj.surface_points), bool)), dtype=bool)
    index = np.full(len(free), -1)
    index[free] = np.arange(int(free.sum()))
    tri = index[obj.surface_triangles]
    surface = CoarseSurface(obj.surface_points[free], obj.surface_normals[free], tri[(tri >= 0).all(axis=1)])
    h = bound.h
    model = SmoothCompliance(obj.points, surface, width=h)
    radius = coupling.tool_radius
    depth = args.depth if args.depth is not None else (2.0 * radius / 3.0 if radius else 0.5 * h)
    path = contact_path(obj.surface_points, bound.surface_normals, args.frames)

    # 2. The frame loop.
    times = np.empty(args.frames)
    largest, deepest = 0.0, 0.0
    rules: dict[str, int] = {}
    for k in range(args.frames):
        q, n, _, _ = surface.locate(path[k])
        step = path[(k + 1) % args.frames] - path[k]
        drag = 0.2 * depth * (step - (step @ n) * n) / max(np.linalg.norm(step), 1e-300)
        motion = tool_motion(n, depth, drag)
        u = model.solve(coupling.constraints(q, motion, surface))  # the coupling, imposed
        u_s = u[obj.surface_vertices]
        tool = None if radius is None else (q + radius * n + motion, radius)
        start = time.perf_counter()
        result = bound.enrich(q, u, surface_displacement=u_s, tool=tool, motion=motion)
        times[k] = time.perf_counter() - start
        enriched = obj.surface_points + u_s + result.offsets  # eq. (1)
        if not np.isfinite(enriched).all():
            print(f"frame {k}: non-finite enriched surface", file=sys.stderr)
            return 1
        largest = max(largest, float(np.abs(result.offsets).max()))
        if result.penetration_after is not None:
            deepest = max(deepest, result.penetration_after)
        rules[result.rule] = rules.get(result.rule, 0) + 1

    ms = 1e3 * times
    print(f"frames  {args.frames}: enrich median {np.median(ms):.3f} ms, p95 {np.percentile(ms, 95):.3f} ms, "
          f"max {ms.max():.3f} ms")
    print(f"offsets largest |e| = {largest:.4g} (press depth {depth:.4g}); frame rules {rules}")
    if radius is not None:
        print(f"tool    radius {radius:.4g}: largest penetration of the enriched surface {deepest:.3g}")
    print("all frames finite")
    return 0


if __name__ == "__main__":
    sys.exit(main())
