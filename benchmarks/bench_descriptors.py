"""Micro-benchmark of ddenrich.descriptors (a script that prints; not a test).

    .venv/bin/python benchmarks/bench_descriptors.py [--repeat 20] [--quick]

Prints
1. one site descriptor and one deformation descriptor evaluation with M = 2,000 points
   in the window (orders 3 and 2, the defaults);
2. site descriptors of every surface vertex of a ~50k-point object (a box meshed with
   36^3 cells: 50,653 vertex-rule points, 7,778 surface vertices) for two window sizes,
   and deformation descriptors at the same vertices;
3. the stamping frames of all those vertices;
with the numpy version, the Python version and the CPU count. Times are the best of
``--repeat`` runs (wall clock, single process).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

from ddenrich.descriptors import (
    boundary_surface,
    deformation_descriptor,
    mesh_quadrature,
    site_descriptor,
    stamping_frame,
)
from ddenrich.descriptors.synthetic import box_tet_mesh


def best_of(repeat, func):
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        func()
        times.append(time.perf_counter() - start)
    return min(times)


def window_of(m, h, cutoff, rng):
    """m points uniformly in the lower half of the cut-off ball below p = 0 (a flat face)."""
    radius = cutoff * h
    direction = rng.normal(size=(m, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    direction[:, 2] = -np.abs(direction[:, 2])
    points = direction * radius * rng.random(m)[:, None] ** (1 / 3)
    volumes = np.full(m, (2 / 3) * np.pi * radius**3 / m)
    return points, volumes


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=20, help="runs per single-point timing")
    parser.add_argument("--quick", action="store_true", help="fewer runs of the large cases")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    big_repeat = 1 if args.quick else 3

    print(f"numpy {np.__version__}, Python {platform.python_version()}, {platform.machine()}, "
          f"{os.cpu_count()} CPUs visible, {platform.platform()}")

    h, cutoff, m = 0.1, 5.0, 2000
    points, volumes = window_of(m, h, cutoff, rng)
    u = 0.01 * np.stack([np.sin(points[:, 0] / h), points[:, 1] * points[:, 2] / h, np.cos(points[:, 1] / h)], 1)
    p = np.zeros(3)
    inside = np.sum(np.linalg.norm(points - p, axis=1) <= cutoff * h)
    t_site = best_of(args.repeat, lambda: site_descriptor(points, volumes, p, h))
    t_def = best_of(args.repeat, lambda: deformation_descriptor(points, volumes, u, p, h))
    print(f"\n[1] one contact point, M = {inside} window points")
    print(f"    site_descriptor (order 3)        {t_site * 1e3:8.3f} ms")
    print(f"    deformation_descriptor (order 2) {t_def * 1e3:8.3f} ms")

    nodes, tets = box_tet_mesh([0, 0, 0], [1, 1, 1], 36)
    points, volumes, _ = mesh_quadrature(nodes, tets)
    surface = boundary_surface(nodes, tets)
    spacing = 1 / 36
    print(f"\n[2] box, {len(points)} quadrature points, {len(surface.points)} surface vertices "
          f"(spacing {spacing:.4f})")
    u = 0.01 * np.sin(3 * points)
    for factor in (2.0, 4.0):
        hh = factor * spacing
        window = np.sum(np.linalg.norm(points - [0.5, 0.5, 1.0], axis=1) <= cutoff * hh)
        start = time.perf_counter()
        sites = site_descriptor(points, volumes, surface.points, hh)
        t_all = time.perf_counter() - start
        if big_repeat > 1:
            t_all = min(t_all, best_of(big_repeat - 1, lambda: site_descriptor(points, volumes, surface.points, hh)))
        t_mu = best_of(big_repeat, lambda: deformation_descriptor(points, volumes, u, surface.points, hh))
        mu = deformation_descriptor(points, volumes, u, surface.points, hh)
        t_frame = best_of(big_repeat, lambda: stamping_frame(surface.normals, sites, mu))
        print(f"    h = {factor:g} x spacing ({window} points in a face-centre window):")
        print(f"      site descriptors of all {len(surface.points)} vertices        {t_all:8.2f} s")
        print(f"      deformation descriptors of all {len(surface.points)} vertices {t_mu:8.2f} s")
        print(f"      stamping frames of all vertices                   {t_frame * 1e3:8.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
