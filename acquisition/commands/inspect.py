"""ddenrich inspect DB: print what an example database holds.

Imports only numpy, h5py, :mod:`ddenrich.database` and :mod:`ddenrich.runtime` (whose
``BlendModel.from_arrays`` checks the stored model), so it works in a runtime-only
environment (no dolfinx, gmsh or scikit-learn).
"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np

from ddenrich.database import ExampleDatabase
from ddenrich.runtime import BlendModel

DESCRIPTION = (
    "Print a summary of an example database (HDF5): the scene and package versions it was made "
    "with, the objects (quadrature and surface sizes, regions), the examples by pattern and status, "
    "and the fitted model (widths, leave-one-out error) if any. The whole file is validated first, the "
    "model too (its attributes in range, its arrays of the shapes they imply): a damaged one is an "
    "error (exit 1)."
)


def add_args(parser) -> None:
    parser.add_argument("db", help="example database (.h5)")
    parser.add_argument("--examples", action="store_true", help="list every example")
    parser.add_argument("--failed", action="store_true",
                        help="list the failed examples with their diagnostics")
    parser.add_argument("--json", action="store_true", help="print JSON (non-finite numbers as null)")


def _example_row(ex) -> dict:
    solver = ex.solver
    return {
        "key": ex.key, "object": ex.object, "pattern": ex.pattern, "status": ex.status,
        "provenance": ex.provenance, "frame_rule": ex.frame_rule, "params": ex.params,
        "resolution": ex.resolution, "stamp_radius": ex.stamp_radius,
        "deformation_norm": None if ex.deformation is None else float(np.linalg.norm(ex.deformation)),
        "stamp_max": None if ex.stamp is None else float(np.abs(ex.stamp).max()),
        "coverage": None if ex.mask is None else float(ex.mask.mean()),
        "steps": solver.get("steps"), "newton_iterations": solver.get("newton_iterations"),
        "converged": solver.get("converged"),
    }


def check_stored_model(db) -> list[str]:
    """Load the stored model as the runtime will (``BlendModel.from_arrays``: ValueError naming
    the entry when it is damaged); returns its warnings (a format-1 model), [] without a model."""
    stored = db.read_model()
    if stored is None:
        return []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        BlendModel.from_arrays(*stored, where=f"{db.path}: /model")
    return [str(w.message) for w in caught]


def collect(db, *, examples: bool, failed: bool) -> dict:
    """The summary the command prints (a JSON-able dict)."""
    report = db.validate()
    out = db.summary()
    out["warnings"] = report.warnings + check_stored_model(db)
    if examples:
        out["example_list"] = [_example_row(ex) for ex in db.examples(status=None)]
    if failed:
        out["failed_list"] = [{"key": ex.key, "pattern": ex.pattern, "params": ex.params,
                               "diagnostics": ex.diagnostics, "solver": ex.solver} for ex in db.failed()]
    return out


def _finite(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value


def _scalar_text(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, dict)):
        text = json.dumps(value)
        return text if len(text) <= 60 else text[:57] + "..."
    return str(value)


def _flat(attrs: dict, prefix: str = ""):
    """(dotted key, value) pairs; nested dicts are opened one level (model ``info``)."""
    for k, v in attrs.items():
        if isinstance(v, dict) and not prefix:
            yield from _flat(v, f"{k}.")
        else:
            yield prefix + k, v


def _fmt_num(v) -> str:
    return "-" if v is None else (f"{v:.3g}" if isinstance(v, float) else str(v))


def format_text(s: dict) -> str:
    lines = [f"{s['path']}: ddenrich example database, schema {s['schema_version']}, "
             f"written by ddenrich {s['ddenrich_version']}"]
    scene = s["scene"]
    lines.append(f"  scene      {scene['name'] or '(unnamed)'}" + ("" if scene["stored"]
                                                                   else " (no scene config stored)")
                 + ("" if scene["toml"] else ", no TOML"))
    lines.append(f"  created    {s['created']}, modified {s['modified']} ({s['generation']} commits)")
    lines.append("  versions   " + ", ".join(f"{k} {v}" for k, v in sorted(s["versions"].items())))
    if not s["objects"]:
        lines.append("  objects    none")
    for o in s["objects"]:
        reg = "not segmented" if o["regions"] is None else (
            f"{len(o['regions'])} regions (" + ", ".join(f"{k}: {v}" for k, v in o["regions"].items())
            + " vertices)")
        acq = "" if o["acquisition_points"] is None else f", {o['acquisition_points']} acquisition points"
        lines.append(f"  object     {o['name']}: {o['points']} quadrature points, {o['surface_points']} "
                     f"surface vertices, {o['surface_triangles']} triangles; {reg}{acq}")
    e = s["examples"]
    lines.append(f"  examples   {e['total']} ({e['ok']} ok, {e['failed']} failed)"
                 + "".join(f"; {n} {k}" for k, n in sorted(e["by_provenance"].items())))
    for pattern, counts in e["by_pattern"].items():
        lines.append(f"    {pattern:<12} {counts['ok']:>5} ok {counts['failed']:>5} failed")
    m = s["model"]
    if m is None:
        lines.append("  model      not fitted")
    else:
        lines.append(f"  model      fitted {m['written']} on {m['n_examples']} ok examples"
                     + (" -- STALE: the examples changed since; refit" if m["stale"] else ""))
        for k, v in _flat(m["attrs"]):
            if not isinstance(v, (list, dict)) or len(json.dumps(v)) <= 60:
                lines.append(f"    {k:<20} {_scalar_text(v)}")
            else:
                lines.append(f"    {k:<20} ({type(v).__name__} of {len(v)})")
        lines.append("    arrays               " + ", ".join(
            f"{k} {tuple(a['shape'])} {a['dtype']}" for k, a in m["arrays"].items()))
    for w in s.get("warnings", []):
        lines.append(f"  warning    {w}")
    if "example_list" in s:
        lines.append("")
        lines.append(f"  {'key':<40} {'status':<7} {'rule':<11} {'G':>4} {'|u|':>9} {'max stamp':>10} "
                     f"{'cover':>6} {'steps':>5}")
        for r in s["example_list"]:
            lines.append(f"  {r['key']:<40} {r['status']:<7} {r['frame_rule']:<11} "
                         f"{_fmt_num(r['resolution']):>4} {_fmt_num(r['deformation_norm']):>9} "
                         f"{_fmt_num(r['stamp_max']):>10} {_fmt_num(r['coverage']):>6} "
                         f"{_fmt_num(r['steps']):>5}")
    if "failed_list" in s:
        lines.append("")
        lines.append(f"  failed examples: {len(s['failed_list'])}")
        for r in s["failed_list"]:
            lines.append(f"  {r['key']}  ({r['pattern']} {json.dumps(_finite(r['params']))})")
            for k, v in r["diagnostics"].items():
                lines.append(f"      {k:<24} {_scalar_text(v)}")
    return "\n".join(lines)


def run(args) -> int:
    with ExampleDatabase.open(args.db, "r") as db:
        s = collect(db, examples=args.examples, failed=args.failed)
    if args.json:
        print(json.dumps(_finite(s), indent=2, allow_nan=False))
    else:
        print(format_text(s))
    return 0
