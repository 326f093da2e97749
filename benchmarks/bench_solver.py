"""Measurements of the fine contact solve (prints tables; never a timed test).

    python benchmarks/bench_solver.py [--scene configs/pillow.toml] [--study NAME ...]
                                      [--set section.key=value ...] [--point X Y Z]

Studies (default: ``default``):

``default``    a press and a shear at the scene's resolution: DOFs, load steps, cuts,
               Newton and linear iterations, wall time, max penetration / depth, force,
               then the coarse counterpart and the detail.
``linear``     the linear solver of each Newton step on the press: MUMPS, SuperLU_dist,
               GMRES + GAMG (rigid-body near-nullspace), and MUMPS / GAMG with the
               factorisation (preconditioner) lagged 2 and 3 Newton iterations.
``linesearch`` SNES line searches l2, cp, bt, basic on the press.
``resolution`` P1 and P2 at several fine sizes (what fits the pipeline budget).
``graded``     the graded fine mesh against a uniform mesh of the same finest size:
               DOFs, time, and the difference of their detail fields.
``limits``     the largest depth (press) and drag (shear, tied and Coulomb) that converge.
``nu``         nu = 0.45, 0.49, 0.499: P1, P2 and the mixed P2-P1 formulation on the Hertz
               block (contact force relative to Hertz's, Newton iterations).

The default study skips a fine mesh above ``--max-dofs`` (60000; the default pillow at P2
has 82k: tens of minutes a solve here), so ``make bench`` stays bounded.
Every figure depends on the machine's load: the load average is printed before and after
each table, and the timings should be compared only within one table.
``--set`` overrides scene keys (e.g. ``--set mesh.fine_size=0.01 --set mesh.degree=1``).
Run under ``mpiexec -n 2`` to measure 2 ranks (tables print on rank 0).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _print(*args):
    from mpi4py import MPI

    if MPI.COMM_WORLD.rank == 0:
        print(*args, flush=True)


def _load():
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def override(cfg, **changes):
    """A copy of the scene with ``section.key`` values replaced (strings are parsed)."""
    for dotted, value in changes.items():
        section, key = dotted.split(".")
        sec = getattr(cfg, section)
        old = getattr(sec, key)
        if isinstance(value, str):
            if isinstance(old, bool):
                value = value.lower() == "true"
            elif isinstance(old, int) and not isinstance(old, bool):
                value = int(value)
            elif isinstance(old, float):
                value = float(value)
        cfg = dataclasses.replace(cfg, **{section: dataclasses.replace(sec, **{key: value})})
    return cfg


def with_pattern(cfg, kind, **params):
    """The scene with its patterns replaced by one pattern."""
    from ddenrich.acquisition.scene.config import PatternConfig
    from ddenrich.acquisition.scene.patterns import PATTERNS

    entry = PATTERNS[kind]
    return dataclasses.replace(cfg, patterns=(PatternConfig(kind=kind, params=entry.params(**params)),))


def top_point(cfg):
    """The centre of the object's top face (pillow/cube): the default acquisition point."""
    size = getattr(cfg.object.params, "size", None) or (cfg.object.params.edge,) * 3
    return np.array([0.0, 0.0, float(size[2])]), np.array([0.0, 0.0, 1.0])


class Meshes:
    """Fine (graded or uniform) and coarse meshes of a scene, cached per resolution."""

    def __init__(self, out: Path):
        self.out = out
        self.cache = {}

    def fine(self, cfg, point):
        from mpi4py import MPI

        from ddenrich.acquisition.mesh.meshing import build_fine_mesh

        key = ("fine", cfg.mesh.fine_size, cfg.mesh.coarse_size, cfg.mesh.uniform_fine, tuple(point))
        if key not in self.cache:
            self.cache[key] = build_fine_mesh(cfg, point, self.out / "meshes", MPI.COMM_WORLD)
        return self.cache[key]

    def coarse(self, cfg):
        from mpi4py import MPI

        from ddenrich.acquisition.mesh.meshing import build_coarse_mesh

        key = ("coarse", cfg.mesh.coarse_size)
        if key not in self.cache:
            self.cache[key] = build_coarse_mesh(cfg, self.out / "meshes", MPI.COMM_WORLD)
        return self.cache[key]


def solve(meshes, cfg, point, normal, *, coarse=False):
    """Fine solve of cfg.patterns[0] (and optionally its coarse counterpart)."""
    from ddenrich.acquisition.coarse.model import detail, solve_coarse
    from ddenrich.acquisition.fine.solve import solve_fine

    fm = meshes.fine(cfg, point)
    fine = solve_fine(fm.data, cfg, cfg.patterns[0], point, normal, [1.0, 0.0, 0.0])
    if not coarse:
        return fine, None, None
    c = solve_coarse(meshes.coarse(cfg).data, cfg, fine)
    return fine, c, detail(fine, c)


HEADER = (
    f"{'variant':<28} {'DOFs':>7} {'steps':>5} {'cuts':>4} {'Newton':>6} {'linear':>6} "
    f"{'time s':>7} {'s/Newton':>8} {'pen/depth':>9} {'F_n N':>9} {'status':>7}"
)


def row(name, fine):
    ok = [s for s in fine.steps if s.converged]
    its = fine.newton_iterations
    lin = sum(s.linear_iterations for s in fine.steps)
    t = sum(s.time for s in fine.steps)
    fn = fine.recorded[-1].normal_force if fine.recorded else np.nan
    return (
        f"{name:<28} {fine.dofs:>7} {len(ok):>5} {len(fine.steps) - len(ok):>4} {its:>6} {lin:>6} {t:>7.1f} "
        f"{t / max(its, 1):>8.2f} {100 * fine.max_relative_penetration:>8.2f}% {fn:>9.4g} {fine.status:>7}"
    )


# -- studies -------------------------------------------------------------------------------


MAX_DOFS = [60000]


def study_default(cfg, meshes, point, normal):
    _print(f"\n## default: press and shear at the scene's resolution (load {_load()})")
    _print(f"mesh.fine_size {cfg.mesh.fine_size}, degree {cfg.mesh.degree}, formulation "
           f"{cfg.solver.formulation}, linear {cfg.solver.linear}, line search {cfg.solver.line_search}, "
           f"penalty {cfg.solver.penalty}")
    stats = meshes.fine(cfg, point).stats
    dofs = stats.p2_dofs if cfg.mesh.degree == 2 or cfg.solver.formulation == "mixed" else stats.p1_dofs
    if dofs > MAX_DOFS[0]:
        _print(f"skipped: the fine mesh has {dofs} DOFs (> --max-dofs {MAX_DOFS[0]}; at 2 cores that is tens "
               f"of minutes a solve). Rerun with --max-dofs {dofs} or e.g. --set mesh.degree=1")
        return
    _print(HEADER)
    for pattern in cfg.patterns:
        one = dataclasses.replace(cfg, patterns=(pattern,))
        t0 = time.perf_counter()
        fine, coarse, details = solve(meshes, one, point, normal, coarse=True)
        total = time.perf_counter() - t0
        _print(row(pattern.kind, fine))
        _print(f"    {fine.summary()}")
        _print(f"    {coarse.summary()}")
        for rec, d in zip(fine.recorded, details):
            mag = np.linalg.norm(d, axis=1)
            r = np.linalg.norm(fine.surface_points - point, axis=1)
            inside = mag[r < cfg.stamp.radius]
            outside = mag[r > 2 * cfg.stamp.radius]
            _print(f"    {rec.params}: |d| max {mag.max():.4g}, mean within stamp {inside.mean():.4g}, mean "
                   f"beyond 2 stamp radii {outside.mean() if len(outside) else float('nan'):.4g}; F_n "
                   f"{rec.normal_force:.4g} N, pen/depth {100 * rec.penetration / rec.params['depth']:.2f} %")
        _print(f"    fine + coarse + detail: {total:.1f} s")
    _print(f"(load {_load()})")


def study_linear(cfg, meshes, point, normal):
    press = next(p for p in cfg.patterns if p.kind == "press")
    base = dataclasses.replace(cfg, patterns=(press,))
    variants = [
        ("mumps", {}),
        ("mumps lag 2 (gmres)", {"solver.lag_jacobian": 2}),
        ("mumps lag 3 (gmres)", {"solver.lag_jacobian": 3}),
        ("superlu_dist", {"solver.linear": "superlu_dist"}),
        ("gamg (gmres, rigid modes)", {"solver.linear": "gamg"}),
        ("gamg lag 2", {"solver.linear": "gamg", "solver.lag_jacobian": 2}),
    ]
    _print(f"\n## linear solvers on the press (load {_load()}); fine_size {cfg.mesh.fine_size}, "
           f"P{cfg.mesh.degree}")
    _print(HEADER)
    for name, over in variants:
        fine, _, _ = solve(meshes, override(base, **{"solver.linear": "mumps", "solver.lag_jacobian": 1,
                                                     **over}), point, normal)
        _print(row(name, fine))
    _print(f"(load {_load()})")


LINE_SEARCHES = ["l2", "cp", "bt", "basic"]


def study_linesearch(cfg, meshes, point, normal):
    press = next(p for p in cfg.patterns if p.kind == "press")
    base = dataclasses.replace(cfg, patterns=(press,))
    _print(f"\n## line searches on the press (load {_load()}); fine_size {cfg.mesh.fine_size}, "
           f"P{cfg.mesh.degree}")
    _print(HEADER)
    for ls in LINE_SEARCHES:
        fine, _, _ = solve(meshes, override(base, **{"solver.line_search": ls}), point, normal)
        _print(row(ls, fine))
    _print(f"(load {_load()})")


def study_resolution(cfg, meshes, point, normal, combos=None):
    """Press at (fine_size, degree) pairs; default: P1 at h, 1.5 h, 2 h and P2 at 1.5 h, 2 h, 3 h."""
    press = next(p for p in cfg.patterns if p.kind == "press")
    base = dataclasses.replace(cfg, patterns=(press,))
    h = cfg.mesh.fine_size
    combos = combos or [(h, 1), (1.5 * h, 1), (2 * h, 1), (1.5 * h, 2), (2 * h, 2), (3 * h, 2)]
    _print(f"\n## resolution: press (load {_load()})")
    _print(HEADER + "  forces at the depths")
    for size, degree in combos:
        c = override(base, **{"mesh.fine_size": size, "mesh.degree": degree})
        fine, _, _ = solve(meshes, c, point, normal)
        _print(row(f"h {size:.4g} P{degree}", fine) + "  " + " ".join(f"{r.normal_force:.4g}"
                                                                      for r in fine.recorded))
    _print(f"(load {_load()})")


def study_graded(cfg, meshes, point, normal):
    _print(f"\n## graded vs uniform fine mesh of the same finest size {cfg.mesh.fine_size} (load {_load()})")
    _print(HEADER)
    for pattern in cfg.patterns:
        one = dataclasses.replace(cfg, patterns=(pattern,))
        from ddenrich.acquisition.fine.fields import eval_at_points

        res = {}
        for uniform in (False, True):
            c = override(one, **{"mesh.uniform_fine": uniform})
            fine, coarse, details = solve(meshes, c, point, normal, coarse=True)
            res[uniform] = (fine, coarse, details)
            _print(row(f"{pattern.kind} {'uniform' if uniform else 'graded'}", fine))
        (fg, cg, dg), (fu, cu, _) = res[False], res[True]
        # compare at the graded mesh's surface vertices within the stamp: the uniform detail
        # there is u_f(uniform) - u_c(its counterpart), both evaluated at those points
        r = np.linalg.norm(fg.surface_points - point, axis=1)
        sel = np.flatnonzero(r < cfg.stamp.radius)
        x = fg.surface_points[sel]
        for k, a in enumerate(dg):
            b = eval_at_points(fu.fields[k], x) - eval_at_points(cu.fields[k], x)
            diff = np.linalg.norm(a[sel] - b, axis=1)
            ref = np.linalg.norm(b, axis=1)
            uf = np.linalg.norm(fg.recorded[k].displacement[sel] - eval_at_points(fu.fields[k], x), axis=1)
            _print(f"    {fg.recorded[k].params}: fine field |graded - uniform| rms "
                   f"{np.sqrt((uf ** 2).mean()):.3g}; constrained coarse nodes {cg.steps[k].constrained} vs "
                   f"{cu.steps[k].constrained}")
            _print(f"    {fg.recorded[k].params}: detail |graded - uniform| max {diff.max():.3g}, "
                   f"rms {np.sqrt((diff ** 2).mean()):.3g} (rms |d| {np.sqrt((ref ** 2).mean()):.3g}); "
                   f"F_n {fg.recorded[k].normal_force:.4g} vs {fu.recorded[k].normal_force:.4g} N")
    _print(f"(load {_load()})")


def study_limits(cfg, meshes, point, normal):
    _print(f"\n## limits (load {_load()}); fine_size {cfg.mesh.fine_size}, P{cfg.mesh.degree}")
    _print(HEADER)
    extent = min(getattr(cfg.object.params, "size", None) or (cfg.object.params.edge,) * 3)
    depths = tuple(round(f * extent, 6) for f in (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8))
    fine, _, _ = solve(meshes, with_pattern(cfg, "press", depths=depths), point, normal)
    _print(row("press", fine))
    _print(f"    deepest converged depth {max((r.value for r in fine.recorded), default=0):.4g} of "
           f"{depths[-1]} ({fine.diagnostics.get('reason', 'all converged')})")
    shear = next((p for p in cfg.patterns if p.kind == "shear"), None)
    depth = shear.params.depth if shear else 0.1 * extent
    drags = tuple(round(f * extent, 6) for f in (0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5))
    for friction in ("tied", "coulomb"):
        c = with_pattern(cfg, "shear", depth=depth, drags=drags, directions=1, friction=friction)
        fine, _, _ = solve(meshes, c, point, normal)
        _print(row(f"shear {friction}", fine))
        _print(f"    longest converged drag {max((r.value for r in fine.recorded), default=0):.4g} of "
               f"{drags[-1]} at depth {depth} ({fine.diagnostics.get('reason', 'all converged')})")
    _print(f"(load {_load()})")


def study_nu(cfg, meshes, point, normal):
    from mpi4py import MPI

    from ddenrich.acquisition.fine.contact import hertz_block, hertz_force
    from ddenrich.acquisition.fine.solve import solve_fine
    from ddenrich.acquisition.scene.config import parse_scene

    E, R, depth = 1.0, 0.5, 0.01
    _print(f"\n## near incompressibility on the Hertz block (R {R}, depth {depth}) (load {_load()})")
    _print(f"{'nu':>6} {'variant':<14} {'DOFs':>7} {'Newton':>6} {'time s':>7} {'F/F_Hertz':>9} "
           f"{'F/F_mixed':>9} {'status':>7}")
    for nu in (0.45, 0.49, 0.499):
        results = {}
        for name, degree, formulation, h in (("P1", 1, "displacement", 0.02), ("P2", 2, "displacement", 0.04),
                                             ("mixed P2-P1", 2, "mixed", 0.04)):
            c = parse_scene({
                "scene": {"name": "hertz"},
                "object": {"shape": "cube", "edge": 2.0, "material": {"model": "neo-hookean", "E": E,
                                                                      "nu": nu}},
                "mesh": {"coarse_size": 0.3, "fine_size": h, "degree": degree},
                "descriptors": {"window": 0.1}, "tool": {"shape": "sphere", "radius": R},
                "patterns": [{"kind": "press", "depths": [depth]}], "stamp": {"radius": 0.5},
                "solver": {"penalty": 100.0, "formulation": formulation},
            })
            md = hertz_block(MPI.COMM_WORLD, half_width=1.0, height=1.0, fine_size=h, fine_radius=0.15,
                             coarse_size=0.3, grading=0.5)
            t0 = time.perf_counter()
            fine = solve_fine(md, c, c.patterns[0], [0, 0, 0], [0, 0, 1])
            results[name] = (fine, time.perf_counter() - t0)
        fm = (results["mixed P2-P1"][0].recorded[-1].normal_force if results["mixed P2-P1"][0].recorded
              else np.nan)
        for name, (fine, t) in results.items():
            f = fine.recorded[-1].normal_force if fine.recorded else np.nan
            _print(f"{nu:>6} {name:<14} {fine.dofs:>7} {fine.newton_iterations:>6} {t:>7.1f} "
                   f"{f / hertz_force(E, nu, R, depth):>9.3f} {f / fm:>9.3f} {fine.status:>7}")
    _print(f"(load {_load()})")


STUDIES = {
    "default": study_default,
    "linear": study_linear,
    "linesearch": study_linesearch,
    "resolution": study_resolution,
    "graded": study_graded,
    "limits": study_limits,
    "nu": study_nu,
}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scene", default=str(ROOT / "configs" / "pillow.toml"))
    parser.add_argument("--study", nargs="+", default=["default"], choices=sorted(STUDIES))
    parser.add_argument("--set", action="append", default=[], metavar="section.key=value")
    parser.add_argument("--point", nargs=3, type=float, default=None)
    parser.add_argument("--out", default=None, help="folder for the meshes (default: a temporary one)")
    parser.add_argument("--line-searches", nargs="+", default=LINE_SEARCHES, help="for the linesearch study")
    parser.add_argument("--max-dofs", type=int, default=MAX_DOFS[0],
                        help="the default study skips larger fine meshes")
    args = parser.parse_args(argv)

    from mpi4py import MPI

    from ddenrich.acquisition.scene.config import load_scene

    LINE_SEARCHES[:] = args.line_searches
    MAX_DOFS[0] = args.max_dofs
    cfg = load_scene(args.scene)
    cfg = override(cfg, **dict(kv.split("=", 1) for kv in args.set))
    point, normal = top_point(cfg)
    if args.point is not None:
        point = np.array(args.point)
    _print(f"# bench_solver: {args.scene}, {MPI.COMM_WORLD.size} rank(s), point {point}, load {_load()}")
    with tempfile.TemporaryDirectory() as tmp:
        out = (Path(args.out) if args.out else Path(MPI.COMM_WORLD.bcast(tmp if MPI.COMM_WORLD.rank == 0
                                                                         else None)))
        meshes = Meshes(out)
        for name in args.study:
            STUDIES[name](cfg, meshes, point, normal)
    return 0


if __name__ == "__main__":
    sys.exit(main())
