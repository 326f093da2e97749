"""Acquisition throughput and accuracy: examples per minute of `ddenrich acquire`, per configuration.

    .venv/bin/python benchmarks/bench_acquire.py [--scene configs/pillow.toml] [--points N | --scene-sites]
                                                 [--configs today new ...] [--no-accuracy]
                                                 [--mpi 1,2] [--cache DIR]

Runs `ddenrich acquire` (a subprocess, as a user would) on copies of the scene that differ
only in [solver] / [mesh] keys, with the meshes generated once beforehand so that only the
acquisition is timed, and prints for each configuration: examples, wall and CPU seconds,
examples per minute (wall and CPU) and their ratio to today's pipeline, Newton iterations,
LU factorisations, the time per Newton iteration split into residual / Jacobian assembly /
LU factorisation / triangular solves (PETSc's -log_view of the fine solves' log stage), and
the detail accuracy.

Configurations (:data:`CONFIGS`): ``today`` is the default config as it was before the
speed work (every lever off), ``new`` the scene as given (the new defaults), and one
configuration per lever alone: ``rtol`` (solver.rtol 1e-6), ``lag`` (the LU lagged 2 Newton
iterations, preconditioning GMRES), ``reuse`` (solver.reuse_problem), ``warm``
(reuse_problem + warm_start: a warm start needs the kept problem), ``ball``
(mesh.fine_extent).

Accuracy, as the tradeoffs experiment measures it: every example's stamp (the detail
u_fine - u_coarse in its stamping frame, which depends only on the coarse state, so it is
the same frame in every configuration) against the reference's stamp of the same key (P2 at
fine_size 0.012, the tradeoffs study's reference, today's solver settings), RMS over the
nodes both cover, all examples together, relative to the reference's RMS detail. A
configuration is within the bound when its error is at most 1.05 x today's. The reference
is acquired once and kept in ``--cache`` (default ``runs/bench_acquire``; tens of minutes
on 2 shared cores the first time).

Default run: one contact on the top face (``--points 1``: (0.05, 0.03), the tradeoffs
point) with the scene's patterns (press 10/20/30 mm, shear 15 mm x 2 drags x 2 directions:
7 examples), serially; about 5-10 minutes on 2 shared cores. ``--scene-sites`` acquires the
scene's own sites (the default job: 4 sites, 28 examples; speed only, no reference).
``--mpi 1,2`` prints the scaling of ``mpiexec -n K ddenrich acquire`` of the new defaults
on the scene's own sites (K groups of one rank), with the time rank 0 spends writing.
A script that prints, not a test; compare figures within one run (the load average is
printed).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _levers

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent

#: The default contact (x, y) on the top face: the tradeoffs study's point.
POINTS = [(0.05, 0.03), (-0.1, -0.06), (0.12, -0.08), (-0.05, 0.09)]

#: The keys the speed work changed, at their values before it (the "today" pipeline).
TODAY = {"solver.reuse_problem": False, "solver.warm_start": False, "mesh.fine_extent": None,
         "solver.rtol": 1e-8, "solver.lag_jacobian": 1, "solver.factorization": "lu", "solver.matrix": "aij",
         "mesh.far_size": None, "mesh.fine_radius": None, "solver.divergence": 1e4, "solver.max_newton": 30,
         "solver.line_search": "l2"}

#: name -> (description, overrides applied to TODAY; None: the scene as given). "main" is
#: special: the scene file and the code of the ``--main`` revision (``git archive``).
CONFIGS = {
    "main": ("today's pipeline: the scene and the code of the --main revision", None),
    "today": ("today's settings with the current code (every lever off)", {}),
    "rtol": ("solver.rtol 1e-6 alone", {"solver.rtol": 1e-6}),
    "cp": ("solver.line_search cp alone (critical-point line search)", {"solver.line_search": "cp"}),
    "diverge": ("solver.divergence 10 + max_newton 20 alone (a blown-up step is cut at once)",
                {"solver.divergence": 10.0, "solver.max_newton": 20}),
    "lag": ("LU lagged 2 Newton its (GMRES on the fresh Jacobian) alone", {"solver.lag_jacobian": 2}),
    "reuse": ("solver.reuse_problem alone (mesh, forms, sparsity, MUMPS analysis kept per point)",
              {"solver.reuse_problem": True}),
    "warm": ("reuse_problem + warm_start (a shear's press starts from the press's states)",
             {"solver.reuse_problem": True, "solver.warm_start": True}),
    "ball": ("mesh.fine_extent 0.1 alone (ball around the contact, coarse far field on the cut)",
             {"mesh.fine_extent": 0.1}),
    "ldlt": ("solver.factorization ldlt alone (MUMPS L D L^T of the symmetric tangent)",
             {"solver.factorization": "ldlt"}),
    "baij": ("solver.matrix baij alone (the tangent assembled in 3 x 3 blocks)", {"solver.matrix": "baij"}),
    "far": ("mesh.far_size 0.03 alone (the fine mesh's far field at 1.5 x the coarse size)",
            {"mesh.far_size": 0.03}),
    "new": ("the scene as given (the new defaults)", None),
}

#: The reference of the accuracy (the tradeoffs study's mesh_reference), today's solver.
REFERENCE = {"mesh.fine_size": 0.012, "mesh.degree": 2}

#: PETSc events of the fine solves, by what they are.
EVENTS = {"residual": ["SNESFunctionEval"], "Jacobian": ["SNESJacobianEval"],
          "factorisation": ["MatLUFactorSym", "MatLUFactorNum", "MatCholFctrSym", "MatCholFctrNum"],
          "solves": ["MatSolve"], "fine total": ["SNESSolve"]}


# -- environment --------------------------------------------------------------------------


def environment() -> str:
    """CPU model, CPUs, BLAS of PETSc/MUMPS, load average, git revision."""
    cpu = ""
    try:
        cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                    if line.startswith("model name")), "")
    except OSError:
        pass
    code = ("from mpi4py import MPI\nimport dolfinx, threadpoolctl\nprint(' | '.join(f\"{i['internal_api']} "
            "{i['version']} ({i['architecture']}, {i['num_threads']} thread(s)) "
            "\"f\"{i['filepath'].split('site-packages/')[-1]}\" for i in threadpoolctl.threadpool_info()))")
    blas = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout.strip()
    rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                         text=True).stdout.strip()
    return (f"revision {rev}; cpu {cpu or 'unknown'} x {os.cpu_count()}; load average "
            f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}\n  BLAS: {blas}")


# -- scenes -------------------------------------------------------------------------------


def write_scene(base: dict, folder: Path, changes: dict, points) -> Path:
    """Write ``scene.toml`` into ``folder``: the scene dict with ``section.key`` changes (None removes) and
    points."""
    from ddenrich.acquisition.experiments._scenes import scene_toml

    d = json.loads(json.dumps(base))
    for dotted, value in changes.items():
        section, key = dotted.split(".", 1)
        if value is None:
            d.get(section, {}).pop(key, None)
        else:
            d.setdefault(section, {})[key] = value
    d["scene"]["output"] = str(folder / "out")
    if points is not None:
        d.setdefault("sites", {})["points"] = [list(map(float, p)) for p in points]
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "scene.toml"
    path.write_text(scene_toml(d, "Written by benchmarks/bench_acquire.py"))
    return path


def top_points(cfg, n: int) -> list:
    z = float(cfg.object.params.extent()[2])
    return [(x, y, z) for x, y in POINTS[:n]]


def config_changes(name: str) -> dict:
    over = CONFIGS[name][1]
    return {} if over is None else {**TODAY, **over}


def revision_tree(rev: str, tmp: Path) -> tuple[Path, str]:
    """``git archive`` of a revision's packages as ``<tmp>/rev/ddenrich`` (put it on PYTHONPATH:
    a subprocess then imports that revision's ddenrich), and its short hash."""
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", rev], check=True,
                         capture_output=True, text=True).stdout.strip()
    pkg = tmp / "rev" / "ddenrich"
    pkg.mkdir(parents=True)
    data = subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", sha, "acquisition", "database",
                           "descriptors", "runtime"], check=True, capture_output=True).stdout
    import io
    import tarfile

    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        tar.extractall(pkg, filter="data")
    return pkg.parent, sha


def scene_at(rev: str, scene: Path) -> dict:
    """The scene file as it is at a revision (the current file when it is not in the repository)."""
    try:
        rel = scene.resolve().relative_to(ROOT)
        text = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{rel}"], check=True,
                              capture_output=True, text=True).stdout
    except (ValueError, subprocess.CalledProcessError):
        text = scene.read_text()
    return tomllib.loads(text)


# -- running ------------------------------------------------------------------------------


def run(cmd: list[str], env: dict) -> tuple[float, float, str]:
    """(wall s, CPU s of the child processes, stdout) of a command that must succeed."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return wall, cpu, p.stdout


def prepare(scene: Path, env: dict) -> None:
    """Segment and mesh once (not timed)."""
    ddenrich = str(BIN / "ddenrich")
    run([ddenrich, "segment", str(scene)], env)
    run([ddenrich, "mesh", str(scene)], env)


def parse_log_view(path: Path, stage: str = "ddenrich fine solve") -> dict:
    """{event: (count, seconds)} of one log stage of a PETSc -log_view file (max over ranks)."""
    out = {}
    if not path.is_file():
        return out
    inside = False
    for line in path.read_text().splitlines():
        if line.startswith("--- Event Stage"):
            inside = line.split(":", 1)[1].strip() == stage
            continue
        if inside:
            parts = line.split()
            if len(parts) > 4 and re.fullmatch(r"[A-Za-z]\w*", parts[0]) and parts[1].isdigit():
                out[parts[0]] = (int(parts[1]), float(parts[3]))
            elif line.startswith("----"):
                inside = False
    return out


def database_stats(db_path: Path) -> dict:
    """Examples ok, Newton iterations and steps of the tasks in a database, and its stamps by key."""
    from ddenrich.database import ExampleDatabase

    stats = {"examples": 0, "newton": 0, "linear": 0, "steps": 0, "solve_s": 0.0, "dofs": 0, "stamps": {}}
    tasks = {}
    with ExampleDatabase.open(db_path, "r") as db:
        for key in db.select(status="ok"):
            e = db.example(key)
            stats["examples"] += 1
            stats["stamps"][key] = (np.asarray(e.stamp), np.asarray(e.mask, bool))
            task = key.rsplit("/", 2 if "-shear/" in key else 1)[0]
            tasks[task] = e.solver
    for s in tasks.values():
        stats["newton"] += int(s.get("newton_iterations", 0))
        stats["steps"] += int(s.get("steps", 0))
        stats["solve_s"] += float(s.get("wall_time", 0.0))
        stats["linear"] += sum(int(h.get("linear_iterations", 0)) for h in s.get("history", []))
        stats["dofs"] = max(stats["dofs"], int(s.get("dofs", 0)))
    stats["tasks"] = len(tasks)
    return stats


def acquire(scene: Path, env: dict, *, mpi: int = 0, ranks_per_example: int = 1) -> dict:
    """Run (and time) ``ddenrich acquire`` of a scene; its database's statistics and PETSc events."""
    out = scene.parent / "out"
    log = scene.parent / "log_view.txt"
    env = {**env, "PETSC_OPTIONS": f"-log_view :{log}"}
    cmd = ([str(BIN / "mpiexec"), "-n", str(mpi)] if mpi else []) + [str(BIN / "ddenrich"), "acquire",
                                                                     str(scene), "--no-progress"]
    if ranks_per_example > 1:
        cmd += ["--ranks-per-example", str(ranks_per_example)]
    wall, cpu, stdout = run(cmd, env)
    db = next(out.glob("*.h5"))
    stats = database_stats(db)
    stats.update(wall=wall, cpu=cpu, events=parse_log_view(log), stdout=stdout)
    return stats


def detail_error(stamps: dict, ref: dict) -> float:
    """sqrt(sum RMS(stamp - ref)^2 / sum RMS(ref)^2) over the keys both have (tradeoffs' metric)."""
    from ddenrich.acquisition.experiments._stats import stamp_difference

    num = den = 0.0
    for key, (st, mk) in stamps.items():
        if key not in ref:
            continue
        diff, rms, _ = stamp_difference(st, mk, *ref[key])
        num += diff ** 2
        den += rms ** 2
    return float(np.sqrt(num / den)) if den > 0 else float("nan")


def reference(base: dict, points, env: dict, cache: Path, log) -> dict | None:
    """The P2 reference's stamps, acquired once into ``cache`` (keyed by the scene's settings)."""
    changes = {**TODAY, **REFERENCE}
    # what the reference's examples depend on (not the keys of the speed work, at their old values)
    physics = {k: base.get(k) for k in ("object", "tool", "patterns", "stamp", "descriptors", "coarse")}
    physics.update(coarse_size=base["mesh"]["coarse_size"], penalty=base.get("solver", {}).get("penalty"))
    digest = hashlib.sha256(json.dumps([physics, REFERENCE, points], sort_keys=True,
                                       default=str).encode()).hexdigest()[:12]
    folder = cache / f"reference-{digest}"
    db = folder / "out" / f"{base['scene']['name']}.h5"
    if not db.is_file():
        log(f"reference (P2, fine_size 0.012) not in {folder}: acquiring it once (tens of minutes here)")
        scene = write_scene(base, folder, changes, points)
        prepare(scene, env)
        wall, cpu, _ = run([str(BIN / "ddenrich"), "acquire", str(scene), "--no-progress"], env)
        log(f"reference acquired in {wall:.0f} s wall, {cpu:.0f} s CPU")
    else:
        log(f"reference: {db}")
    return database_stats(db)["stamps"]


# -- tables -------------------------------------------------------------------------------


def per_newton(r: dict) -> dict:
    n = max(r["newton"], 1)
    ev = r["events"]
    return {name: sum(ev.get(e, (0, 0.0))[1] for e in names) / n * 1e3 for name, names in EVENTS.items()}


def factorisations(r: dict) -> int:
    return sum(r["events"].get(e, (0, 0.0))[0] for e in ("MatLUFactorNum", "MatCholFctrNum"))


def print_tables(results: dict, errors: dict) -> None:
    base = "main" if "main" in results else "today"
    t0 = results.get(base)
    print(f"\n{'config':8s} {'examples':>8s} {'wall s':>7s} {'CPU s':>7s} {'ex/min wall':>11s} "
          f"{'ex/min CPU':>10s} {'x ' + base + ' (wall/CPU)':>18s} {'Newton':>6s} {'LU':>5s} {'steps':>5s} "
          f"{'detail err':>10s} {'/ ' + base:>7s}")
    for name, r in results.items():
        rate_w, rate_c = 60 * r["examples"] / r["wall"], 60 * r["examples"] / r["cpu"]
        if t0:
            x = (f"{rate_w / (60 * t0['examples'] / t0['wall']):.2f} / "
                 f"{rate_c / (60 * t0['examples'] / t0['cpu']):.2f}")
        else:
            x = "-"
        e = errors.get(name, float("nan"))
        rel = e / errors[base] if base in errors and errors[base] > 0 else float("nan")
        print(f"{name:8s} {r['examples']:8d} {r['wall']:7.1f} {r['cpu']:7.1f} {rate_w:11.2f} {rate_c:10.2f} "
              f"{x:>18s} {r['newton']:6d} {factorisations(r):5d} {r['steps']:5d} {e:10.4f} {rel:7.3f}")
    print("\ntime per Newton iteration of the fine solves (ms, wall, PETSc log stage 'ddenrich fine solve'):")
    print(f"{'config':8s} " + " ".join(f"{k:>13s}" for k in EVENTS))
    for name, r in results.items():
        pn = per_newton(r)
        print(f"{name:8s} " + " ".join(f"{pn[k]:13.1f}" for k in EVENTS))


def scaling(runs: dict, tmp: Path, ranks: list[int]) -> None:
    """Examples per minute of ``mpiexec -n K ddenrich acquire`` on the scene's own sites (K groups of
    one rank), for each ``runs[name] = (scene dict, env)``; with rank 0's database write time."""
    print(f"\n## MPI: mpiexec -n K ddenrich acquire, K groups of 1 rank, the scene's own sites "
          f"(load {os.getloadavg()[0]:.2f})")
    print(f"{'config':8s} {'K':>3s} {'examples':>8s} {'wall s':>7s} {'CPU s':>7s} {'ex/min':>7s} "
          f"{'speed-up':>8s} {'writes s':>8s}")
    for name, (base, env) in runs.items():
        seed = tmp / f"mpi-{name}"
        prepare(write_scene(base, seed, {}, None), env)
        first = None
        for k in ranks:
            folder = tmp / f"mpi-{name}-{k}"
            shutil.copytree(seed, folder)
            r = acquire(write_scene(base, folder, {}, None), env, mpi=k if k > 1 else 0)
            writes = re.findall(r"database writes ([0-9.]+) s", r["stdout"])
            first = first or r["wall"]
            print(f"{name:8s} {k:3d} {r['examples']:8d} {r['wall']:7.1f} {r['cpu']:7.1f} "
                  f"{60 * r['examples'] / r['wall']:7.2f} {first / r['wall']:7.2f}x "
                  f"{writes[0] if writes else '-':>8s}  (load {os.getloadavg()[0]:.2f})",
                  flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", type=Path, default=ROOT / "configs" / "pillow.toml")
    ap.add_argument("--points", type=int, default=1, help=f"contacts on the top face (1-{len(POINTS)})")
    ap.add_argument("--scene-sites", action="store_true", help="acquire the scene's own sites (no accuracy)")
    ap.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    ap.add_argument("--no-accuracy", action="store_true", help="skip the P2 reference comparison")
    ap.add_argument("--press-only", action="store_true", help="only the scene's press patterns (quicker)")
    ap.add_argument("--try", dest="extra", action="append", default=[], metavar="NAME:section.key=value,...",
                    help="an extra configuration: today's with these keys changed (values as TOML/JSON "
                         "scalars)")
    ap.add_argument("--mpi", default=None, help="comma-separated rank counts for the scaling table, e.g. 1,2")
    ap.add_argument("--cache", type=Path, default=ROOT / "runs" / "bench_acquire",
                    help="where the reference is kept")
    ap.add_argument("--main", default="main",
                    help="the revision whose code and scene file are 'main' (today's pipeline)")
    ap.add_argument("--levers", nargs="*", default=None, choices=list(_levers.LEVERS),
                    help="the solver-lever study of a P2 press instead (benchmarks/_levers.py); no names: "
                         "all")
    ap.add_argument("--rerun", nargs="*", default=[], help="with --levers: solve these configurations again")
    ap.add_argument("--levers-json", default=None,
                    help="with --levers: write the results payload here (results.json)")
    args = ap.parse_args(argv)

    from ddenrich.acquisition.scene.config import load_scene

    for spec in args.extra:
        name, _, pairs = spec.partition(":")
        changes = {}
        for pair in filter(None, pairs.split(",")):
            key, _, value = pair.partition("=")
            changes[key.strip()] = None if value.strip() == "none" else json.loads(value.strip())
        CONFIGS[name] = (f"extra: {pairs}", changes)
        args.configs.append(name)

    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    cfg = load_scene(args.scene)
    base = tomllib.loads(args.scene.read_text())  # the keys the file sets (the others: each code's defaults)
    base.pop("demo", None)
    full_base = cfg.to_dict()
    full_base.pop("demo", None)
    main_base = scene_at(args.main, args.scene)
    if args.press_only:
        base["patterns"] = [p for p in base["patterns"] if p["kind"] == "press"]
        main_base["patterns"] = [p for p in main_base["patterns"] if p["kind"] == "press"]
    if args.levers is not None:
        args.levers = args.levers or list(_levers.LEVERS)
        base["patterns"] = _levers.PATTERNS
        print(f"# bench_acquire --levers: {args.scene}, {_levers.PATTERNS} at {_levers.POINT}\n  "
              + environment())
        z = float(cfg.object.params.extent()[2])
        return _levers.study(sys.modules[__name__], args, base, [(*_levers.POINT, z)], env)
    points = None if args.scene_sites else top_points(cfg, args.points)
    print(f"# bench_acquire: {args.scene}, "
          + ("the scene's own sites" if points is None else f"{len(points)} contact(s) {points}")
          + ", serial")
    print("  " + environment())
    for name in args.configs:
        print(f"  {name:6s} {CONFIGS[name][0]}: {config_changes(name) or '(scene as given)'}")
    results, errors = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ref = None
        if not args.no_accuracy and points is not None:
            ref = reference(full_base, points, env, args.cache, print)
        seed = tmp / "seed"
        prepare(write_scene(base, seed, {}, points), env)
        main_env = None
        if "main" in args.configs:
            tree, sha = revision_tree(args.main, tmp)
            main_env = {**env, "PYTHONPATH": os.pathsep.join([str(tree)] + [p for p in [env.get("PYTHONPATH")]
                                                                            if p])}
            print(f"  main = {args.main} at {sha}")
        for name in args.configs:
            folder = tmp / name
            shutil.copytree(seed, folder)
            is_main = name == "main"
            scene = write_scene(main_base if is_main else base, folder, config_changes(name), points)
            run_env = main_env if is_main else env
            # new meshes only where [mesh] changes them
            run([str(BIN / "ddenrich"), "mesh", str(scene)], run_env)
            r = acquire(scene, run_env)
            results[name] = r
            if ref is not None:
                errors[name] = detail_error(r["stamps"], ref)
            print(f"  {name}: {r['examples']} examples in {r['wall']:.1f} s wall, {r['cpu']:.1f} s CPU, "
                  f"{r['newton']} Newton its (load {os.getloadavg()[0]:.2f})", flush=True)
        print_tables(results, errors)
        if args.mpi:
            runs = {"new": (base, env)}
            if main_env is not None:
                runs = {"main": (main_base, main_env), **runs}
            scaling(runs, tmp, [int(k) for k in args.mpi.split(",")])
    print(f"\n(load average at the end {' '.join(f'{x:.2f}' for x in os.getloadavg())})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
