"""Micro-benchmark of ddenrich.descriptors (a script that prints; not a test).

    .venv/bin/python benchmarks/bench_descriptors.py [--repeat 20] [--quick] [--compare REV]

Prints
1. one site descriptor and one deformation descriptor evaluation with M = 2,000 points
   in the window (orders 3 and 2, the defaults); the prepared single-point API
   (``prepare_window`` + ``DeformationWindow.descriptor``, the descriptor of an already
   prepared window, ``stamping_frame_from_vectors``, ``rotate_flat``) on the same window;
2. site descriptors of every surface vertex of a ~50k-point object (a box meshed with
   36^3 cells: 50,653 vertex-rule points, 7,778 surface vertices) for two window sizes,
   and deformation descriptors at the same vertices;
3. the stamping frames of all those vertices;
with the numpy version, the Python version, the CPU count and the load average. Times are
the best of ``--repeat`` runs (wall clock, single process). ``--compare REV`` also times git
revision REV's batch functions in the same run (benchmarks/_revision.py), alternating.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

import ddenrich.descriptors as current
from ddenrich.descriptors import (
    boundary_surface,
    mesh_quadrature,
    prepare_window,
    rotate_flat,
    site_descriptor,
    stamping_frame,
    stamping_frame_from_vectors,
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
    parser.add_argument("--compare", metavar="REV",
                        help="also time git revision REV's functions (e.g. HEAD~1)")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    big_repeat = 1 if args.quick else 3
    versions = [("this tree", current)]
    if args.compare:
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        from _revision import load_revision

        other = load_revision(args.compare)
        versions.append((f"revision {other.rev}", other.descriptors))
    width = max(len(v[0]) for v in versions)

    print(f"numpy {np.__version__}, Python {platform.python_version()}, {platform.machine()}, "
          f"{os.cpu_count()} CPUs visible, {platform.platform()}; load average {os.getloadavg()[0]:.2f}")

    h, cutoff, m = 0.1, 5.0, 2000
    points, volumes = window_of(m, h, cutoff, rng)
    u = 0.01 * np.stack([np.sin(points[:, 0] / h), points[:, 1] * points[:, 2] / h, np.cos(points[:, 1] / h)],
                        1)
    p = np.zeros(3)
    inside = np.sum(np.linalg.norm(points - p, axis=1) <= cutoff * h)
    print(f"\n[1] one contact point, M = {inside} window points")
    for label, D in versions:
        t_site = best_of(args.repeat, lambda: D.site_descriptor(points, volumes, p, h))
        t_def = best_of(args.repeat, lambda: D.deformation_descriptor(points, volumes, u, p, h))
        print(f"    {label:{width}s}  site_descriptor (order 3) {t_site * 1e3:7.3f} ms, "
              f"deformation_descriptor (order 2) {t_def * 1e3:7.3f} ms")
    window = prepare_window(points, volumes, p, h)
    t_prep = best_of(args.repeat, lambda: prepare_window(points, volumes, p, h).descriptor(u))
    t_eval = best_of(args.repeat, lambda: window.descriptor(u))
    site = site_descriptor(points, volumes, p, h)
    mu = window.descriptor(u)
    n = np.array([0.0, 0.0, 1.0])
    t_frame = best_of(args.repeat, lambda: stamping_frame_from_vectors(n, site.vector, mu.vector,
                                                                       return_rule=True))
    rule = stamping_frame_from_vectors(n, site.vector, mu.vector, return_rule=True)[1]
    B = stamping_frame(n, site, mu)
    t_rot = best_of(args.repeat, lambda: rotate_flat(np.concatenate([site.vector, mu.vector]),
                                                     [0, 1, 2, 3, 2, 3], B.T))
    print(f"    prepared API: prepare_window + descriptor {t_prep * 1e3:7.3f} ms, descriptor of a prepared "
          f"window {t_eval * 1e6:6.1f} us, stamping_frame_from_vectors {t_frame * 1e6:5.1f} us ({rule} "
          f"rule), rotate_flat of both vectors {t_rot * 1e6:5.1f} us")

    nodes, tets = box_tet_mesh([0, 0, 0], [1, 1, 1], 36)
    points, volumes, _ = mesh_quadrature(nodes, tets)
    surface = boundary_surface(nodes, tets)
    spacing = 1 / 36
    print(f"\n[2] box, {len(points)} quadrature points, {len(surface.points)} surface vertices "
          f"(spacing {spacing:.4f})")
    u = 0.01 * np.sin(3 * points)
    for factor in ((2.0,) if args.quick and args.compare else (2.0, 4.0)):
        hh = factor * spacing
        window = np.sum(np.linalg.norm(points - [0.5, 0.5, 1.0], axis=1) <= cutoff * hh)
        print(f"    h = {factor:g} x spacing ({window} points in a face-centre window):")
        times = {label: [] for label, _ in versions}
        for _ in range(big_repeat):  # alternating, so that every version sees the same load
            for label, D in versions:
                start = time.perf_counter()
                sites = D.site_descriptor(points, volumes, surface.points, hh)
                t_all = time.perf_counter() - start
                start = time.perf_counter()
                mu = D.deformation_descriptor(points, volumes, u, surface.points, hh)
                t_mu = time.perf_counter() - start
                start = time.perf_counter()
                D.stamping_frame(surface.normals, sites, mu)
                times[label].append((t_all, t_mu, time.perf_counter() - start))
        for label, rows in times.items():
            t_all, t_mu, t_frame = np.min(np.array(rows), axis=0)
            print(f"      {label:{width}s}  site descriptors of all {len(surface.points)} vertices "
                  f"{t_all:6.2f} s, deformation descriptors {t_mu:6.2f} s, stamping frames "
                  f"{t_frame * 1e3:6.1f} ms")
    print(f"\nload average at the end {os.getloadavg()[0]:.2f} on {os.cpu_count()} cpus")
    return 0


if __name__ == "__main__":
    sys.exit(main())
