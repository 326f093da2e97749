"""Hertz contact of a rigid sphere on a large elastic block: the mesh-convergence table.

    python benchmarks/hertz.py [--degree 2] [--levels 4] [--nu 0.3] [--penalty 100]

A rigid sphere of radius R = 0.5 presses a block [-2, 2]^2 x [-2, 0] (E = 1, clamped at
the bottom) at the centre of its top face to depths delta/R = 0.5 %, 1 %, 2 %. Hertz's
closed form for a rigid sphere on an elastic half-space,

    F = 4/3 E/(1 - nu^2) sqrt(R) delta^(3/2),   a = sqrt(R delta),

is compared with the computed normal force at each depth on meshes graded from h_f
within 1.5 a_max of the contact point to 0.4 far away, h_f shrinking by sqrt(2) from
a_max/1.5 (``--levels``).
Printed per mesh: cells, DOFs, a/h_f at the smallest depth, F/F_Hertz at each depth,
the exponent fitted to the three forces (3/2 exactly for Hertz), the max penetration
relative to the depth, Newton iterations and time. The block is 28 a_max deep and
57 a_max wide: on a block half as large the ratios were 1-3 % higher (finite-size
stiffening grows with a / H).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--degree", type=int, default=2, choices=(1, 2))
    parser.add_argument("--levels", type=int, default=3)
    parser.add_argument("--nu", type=float, default=0.3)
    parser.add_argument("--penalty", type=float, default=100.0)
    parser.add_argument("--formulation", default="displacement", choices=("displacement", "mixed"))
    args = parser.parse_args(argv)

    from mpi4py import MPI

    from ddenrich.acquisition.fine.contact import hertz_block, hertz_force
    from ddenrich.acquisition.fine.solve import solve_fine
    from ddenrich.acquisition.scene.config import parse_scene

    comm = MPI.COMM_WORLD
    E, nu, R = 1.0, args.nu, 0.5
    depths = [0.0025, 0.005, 0.01]
    a_max = np.sqrt(R * depths[-1])
    say = (lambda *a: print(*a, flush=True)) if comm.rank == 0 else (lambda *a: None)
    say(f"# Hertz: rigid sphere R {R} on a block 4 x 4 x 2, E {E}, nu {nu}, P{args.degree} "
        f"{args.formulation}, penalty {args.penalty} E/h, depths/R {[d / R for d in depths]}, load "
        f"{os.getloadavg()[0]:.2f}")
    say(f"{'h_f':>8} {'cells':>7} {'DOFs':>7} {'a/h_f':>6} "
        + " ".join(f"{'F/F_H @' + format(d / R, '.3f'):>12}" for d in depths)
        + f" {'exponent':>8} {'pen/depth':>9} {'Newton':>6} {'time s':>7}")
    h = a_max / 1.5
    for _ in range(args.levels):
        cfg = parse_scene({
            "scene": {"name": "hertz"},
            "object": {"shape": "cube", "edge": 4.0, "material": {"model": "neo-hookean", "E": E, "nu": nu}},
            "mesh": {"coarse_size": 0.4, "fine_size": h, "degree": args.degree},
            "descriptors": {"window": 0.1},
            "tool": {"shape": "sphere", "radius": R},
            "patterns": [{"kind": "press", "depths": depths}],
            "stamp": {"radius": 0.5},
            "solver": {"penalty": args.penalty, "formulation": args.formulation},
        })
        md = hertz_block(comm, half_width=2.0, height=2.0, fine_size=h, fine_radius=1.5 * a_max,
                         coarse_size=0.4, grading=1.0)
        cells = md.mesh.topology.index_map(3).size_global
        t0 = time.perf_counter()
        fine = solve_fine(md, cfg, cfg.patterns[0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0])
        t = time.perf_counter() - t0
        forces = np.array([r.normal_force for r in fine.recorded])
        ratio = forces / hertz_force(E, nu, R, depths[: len(forces)])
        slope = np.polyfit(np.log(depths[: len(forces)]), np.log(forces), 1)[0] if len(forces) > 1 else np.nan
        pen = max((r.penetration / r.value for r in fine.recorded), default=np.nan)
        say(f"{h:>8.4f} {cells:>7} {fine.dofs:>7} {np.sqrt(R * depths[0]) / h:>6.2f} "
            + " ".join(f"{x:>12.4f}" for x in ratio)
            + f" {slope:>8.4f} {100 * pen:>8.2f}% {fine.newton_iterations:>6} {t:>7.1f}"
            + ("" if fine.status == "ok" else f"  {fine.status}: {fine.diagnostics.get('reason')}"))
        h /= 2**0.5
    say(f"(load {os.getloadavg()[0]:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
