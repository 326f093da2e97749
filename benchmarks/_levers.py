"""The solver-lever study of ``bench_acquire.py --levers``: what a converged-class P2 press costs.

One press of the pillow (depths 1 and 2 cm) at the top-face contact (0.05, 0.03) is acquired
with ``ddenrich acquire`` (a subprocess, one rank unless a lever says otherwise) in each
configuration of :data:`LEVERS`; every configuration is the baseline (:data:`BASELINE`: P2 at
fine_size 0.006 with the far field at the coarse size, today's direct solver: MUMPS L D L^T
every Newton iteration) with some keys changed. For each it records the CPU and wall seconds
of the acquisition, the Newton and Krylov iterations, the numeric factorisations (PETSc's
log of the fine solves), the DOFs, and the detail difference against the baseline: the
RMS difference of the detail stamps (fine minus coarse counterpart, in the stamping frame,
which depends on the coarse state only and is therefore the same in every configuration)
over the nodes both cover, relative to the baseline's RMS detail, all depths together and
per depth (:func:`bench_acquire.detail_error`).

Every run is kept in ``<cache>/levers/<name>-<digest of its scene>/`` with its timing
(``timing.json``), so that the 20-minute baseline is solved and timed once and the table
can be built up over several invocations; ``--rerun NAME`` solves a configuration again.
The table prints the load average each run saw: compare the CPU seconds (the one-rank
figures hardly depend on the other jobs of a shared machine) and read the wall seconds
with the load beside them.

``--levers-json PATH`` writes the results as an experiment payload (``results.json`` of
``docs/results/``, rendered to ``README.md`` beside it).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from pathlib import Path

#: The contact (x, y) on the top face and the press of the study.
POINT = (0.05, 0.03)
PATTERNS = [{"kind": "press", "depths": [0.01, 0.02]}]

#: Today's P2 at 0.006: the keys that make the pillow scene that solve.
BASELINE = {"mesh.degree": 2, "mesh.fine_size": 0.006, "mesh.far_size": None}

#: name -> (what it is, keys changed from BASELINE, ranks: (mpi ranks, ranks per example)).
LEVERS: dict[str, tuple[str, dict, tuple[int, int]]] = {
    "direct": ("today's P2 at 0.006: MUMPS L D L^T every Newton iteration", {}, (1, 1)),
    "blr": ("MUMPS block low-rank factorisation, tolerance 1e-4 (solver.low_rank)", {"solver.low_rank": 1e-4},
            (1, 1)),
    "kept": ("the factorisation kept as GMRES preconditioner, rebuilt after a solve not converged in 30 its "
             "(solver.refresh_iterations 30)", {"solver.refresh_iterations": 30}, (1, 1)),
    "kept+blr": ("kept + block low-rank", {"solver.refresh_iterations": 30, "solver.low_rank": 1e-4}, (1, 1)),
    "gamg": ("GMRES + GAMG (rigid-body near-nullspace) built on the Gauss-Newton tangent, Eisenstat-Walker",
             {"solver.linear": "gamg", "solver.preconditioner": "gauss-newton", "solver.inexact": True},
             (1, 1)),
    "far": ("mesh.far_size 0.03 (the fine mesh's far field at 1.5 x the coarse size)",
            {"mesh.far_size": 0.03}, (1, 1)),
}


def lever_changes(name: str) -> dict:
    return {**BASELINE, **LEVERS[name][1]}


def _digest(scene_text: str, ranks) -> str:
    return hashlib.sha256((scene_text + repr(ranks)).encode()).hexdigest()[:10]


def run_lever(bench, name: str, base: dict, points, env: dict, cache: Path, *, rerun: bool, log) -> dict:
    """Acquire one configuration (or load its kept run): stats, stamps, timing."""
    desc, _, ranks = LEVERS[name]
    tmp = cache / "levers" / f".{name}-new"
    shutil.rmtree(tmp, ignore_errors=True)
    scene = bench.write_scene(base, tmp, lever_changes(name), points)
    # the scene without its output folder identifies the run
    text = "\n".join(line for line in scene.read_text().splitlines() if not line.startswith("output"))
    folder = cache / "levers" / f"{name}-{_digest(text, ranks)}"
    timing = folder / "timing.json"
    if rerun and folder.exists():
        shutil.rmtree(folder)
    if not timing.is_file():
        shutil.rmtree(folder, ignore_errors=True)
        tmp.rename(folder)
        scene = bench.write_scene(base, folder, lever_changes(name), points)
        bench.prepare(scene, env)
        load0 = os.getloadavg()[0]
        r = bench.acquire(scene, env, mpi=ranks[0] if ranks[0] > 1 else 0, ranks_per_example=ranks[1])
        keep = {k: r[k] for k in ("wall", "cpu", "events", "examples", "newton", "linear", "steps", "dofs",
                                  "solve_s")}
        keep.update(load_start=load0, load_end=os.getloadavg()[0], when=time.strftime("%Y-%m-%d %H:%M"),
                    environment=bench.environment())
        timing.write_text(json.dumps(keep, indent=1))
        log(f"  {name}: solved now, {r['cpu']:.0f} s CPU, {r['wall']:.0f} s wall (load {load0:.2f})")
    else:
        shutil.rmtree(tmp, ignore_errors=True)
        log(f"  {name}: kept run {folder.name}")
    out = json.loads(timing.read_text())
    stats = bench.database_stats(next((folder / "out").glob("*.h5")))
    out["stamps"] = stats["stamps"]
    out["folder"] = str(folder)
    return out


def factorisations(events: dict) -> int:
    return sum(events.get(e, (0, 0.0))[0] for e in ("MatLUFactorNum", "MatCholFctrNum"))


def table(bench, results: dict) -> tuple[list, list]:
    """Columns and rows of the lever table (ratios against "direct")."""
    base = results["direct"]
    cols = ["lever", "DOFs", "CPU s", "x direct (CPU)", "wall s", "load", "Newton its", "Krylov its",
            "factorisations", "detail diff vs direct", "per depth (1 cm / 2 cm)"]
    rows = []
    for name, r in results.items():
        err = bench.detail_error(r["stamps"], base["stamps"]) if name != "direct" else 0.0
        per = [bench.detail_error({k: v}, base["stamps"]) for k, v in sorted(r["stamps"].items())]
        rows.append([name, r["dofs"], round(r["cpu"], 1), round(base["cpu"] / r["cpu"], 2),
                     round(r["wall"], 1), round(0.5 * (r["load_start"] + r["load_end"]), 2), r["newton"],
                     r["linear"], factorisations(r["events"]), round(err, 4),
                     " / ".join(f"{e:.4f}" for e in per)])
    return cols, rows


def payload(results: dict, cols, rows, args, elapsed: float) -> dict:
    """An experiment payload (``docs/results/README.md``) of the lever table."""
    from ddenrich.acquisition.experiments._runner import _jsonable, _versions

    base = rows[0]
    best = min(rows[1:], key=lambda r: r[2]) if len(rows) > 1 else base
    summary = (f"One press (depths 1 and 2 cm) of the pillow at {list(POINT)} on the top face, P2. Today's "
               f"direct solve (P2 at 0.006, {base[1]} DOFs) takes {base[2]:.0f} s CPU; the cheapest "
               f"configuration measured, '{best[0]}', {best[2]:.0f} s ({best[3]:.1f}x), its detail "
               f"{best[9]:.4f} of the direct detail away.")
    return {
        "experiment": "solver_levers", "name": "solver_levers",
        "config": {"scene": str(args.scene), "point": list(POINT), "patterns": PATTERNS, "baseline": BASELINE,
                   "levers": {k: {"what": LEVERS[k][0], "changes": LEVERS[k][1], "ranks": list(LEVERS[k][2])}
                              for k in results}},
        "summary": summary,
        "metrics": _jsonable({f"cpu_s_{r[0]}": r[2] for r in rows} | {f"detail_diff_{r[0]}": r[9]
                                                                      for r in rows}),
        "tables": {"levers": {"columns": cols, "rows": _jsonable(rows), "caption": (
            "CPU s: the acquisition's CPU seconds (`ddenrich acquire`, child processes), x direct its ratio "
            "to the direct solve's; wall s and the load average the run saw (a shared 2-core machine); "
            "Newton and Krylov iterations of every attempted load step; factorisations: numeric "
            "factorisations in the fine solves' PETSc log; detail diff: RMS difference of the detail stamps "
            "against the direct solve's over the nodes both cover, relative to the direct solve's RMS "
            "detail.")}},
        "figures": {},
        "versions": _versions(),
        "elapsed_s": elapsed,
        "runs": {k: {"when": v.get("when"), "environment": v.get("environment"),
                     "folder": Path(v["folder"]).name}
                 for k, v in results.items()},
    }


def study(bench, args, base: dict, points, env: dict) -> int:
    t0 = time.perf_counter()
    names = ["direct"] + [n for n in args.levers if n != "direct"]
    results = {}
    for name in names:
        results[name] = run_lever(bench, name, base, points, env, args.cache, rerun=name in args.rerun,
                                  log=print)
    cols, rows = table(bench, results)
    print("\n" + " | ".join(cols))
    for r in rows:
        print(" | ".join(str(x) for x in r))
    if args.levers_json:
        from ddenrich.acquisition.experiments._report import render_readme

        out = Path(args.levers_json)
        out.parent.mkdir(parents=True, exist_ok=True)
        data = payload(results, cols, rows, args, time.perf_counter() - t0)
        out.write_text(json.dumps(data, indent=2, allow_nan=False))
        (out.parent / "README.md").write_text(render_readme(data, reading=out.parent / "READING.md",
                                                            readme_dir=out.parent))
        print(f"wrote {out} and its README")
    return 0
