"""ddenrich enrich DB: a small enrichment with the fitted model; writes the offsets.

Binds an object stored in the database, enriches one frame (or a short slide of the
contact along a line), and writes the offsets, weights and frames to an ``.npz`` file.
The coarse displacement is read from a ``.npy`` file (M, 3) at the object's quadrature
points, or -- for a look at the model without a coarse simulation -- a synthetic Gaussian
dent pressed into the surface at the contact (``--dent``).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ddenrich.database import ExampleDatabase
from ddenrich.runtime import ContactError, Enricher

from ..scene._schema import UsageError
from ._args import MAX_FRAMES, frame_count, output_file

NAME = "enrich"
#: The narrowest synthetic dent, as a fraction of the descriptor window h (--width).
MIN_WIDTH_FRACTION = 0.01
DESCRIPTION = (
    "Load the fitted model of DB (see `ddenrich fit`), bind one of its objects and enrich "
    "contact frames: at --contact X Y Z (repeat for several simultaneous contacts), at surface "
    "vertices (--vertex), or at a stored example's contact (--example KEY). The coarse displacement "
    "comes from --displacement U.npy (shape (M, 3) at the object's points) or is a synthetic dent "
    "(--dent DEPTH, --width W). --slide DX DY DZ --frames N moves the contact(s) by that vector over "
    "N frames. The result (offsets per surface vertex and frame, weights, frames, rules) is written "
    "to --out (default <database folder>/<name>_enrich.npz). Every argument is checked before anything "
    "is written: --dent below the object's smallest extent in magnitude, --width at least "
    "h / 100 (a narrower dent holds no point of the descriptor window), --frames at most "
    f"{MAX_FRAMES}, --out a file name ending in .npz."
)


def add_args(parser) -> None:
    parser.add_argument("db", help="example database (.h5) with a fitted model")
    parser.add_argument("--object", help="object to bind (default: the only one, or the first)")
    where = parser.add_argument_group("contact (one of)")
    where.add_argument("--contact", type=float, nargs=3, action="append", metavar=("X", "Y", "Z"),
                       help="contact point (rest position on the surface); repeat for several contacts")
    where.add_argument("--vertex", type=int, action="append",
                       help="contact at this surface vertex; repeatable")
    where.add_argument("--example",
                       help="contact of this stored example (default: the first acquisition vertex)")
    load = parser.add_argument_group("coarse displacement (one of)")
    load.add_argument("--displacement", type=Path,
                      help=".npy file of shape (M, 3): the coarse displacement at the object's points")
    load.add_argument("--dent", type=float,
                      help="synthetic Gaussian dent of this depth along -normal at each contact "
                      "(default: h / 3; |depth| below the object's smallest extent)")
    parser.add_argument("--width", type=float,
                        help="width (standard deviation) of the synthetic dent (default: h; "
                        "at least h / 100)")
    parser.add_argument("--slide", type=float, nargs=3, metavar=("DX", "DY", "DZ"),
                        help="move the contacts by this vector over --frames frames (they must stay on the "
                             "surface)")
    parser.add_argument("--frames", type=frame_count(), default=1,
                        help=f"frames (default 1; with --slide, at least 2; at most {MAX_FRAMES})")
    parser.add_argument("--rotation", choices=("mls", "none"), default="mls",
                        help="offsets follow the coarse rotation (mls) or not (none)")
    parser.add_argument("--allow-stale", action="store_true",
                        help="use a model fitted to another set of examples")
    parser.add_argument("--out", type=Path, help="output file, a name ending in .npz "
                        "(default: <database folder>/<name>_enrich.npz)")


def synthetic_dent(points, contacts, normals, depth: float, width: float):
    """A smooth coarse displacement: Gaussian dents of ``depth`` along ``-normal`` at each contact.

    ``u(x) = -sum_c depth exp(-|x - p_c|^2 / (2 width^2)) n_c`` (length units); (M, 3).
    """
    u = np.zeros_like(points)
    for p, n in zip(contacts, normals):
        g = np.exp(-((points - p) ** 2).sum(axis=1) / (2.0 * width * width))
        u -= depth * g[:, None] * n
    return u


def _check_numbers(args) -> None:
    """Command-line numbers: finite (argparse's float accepts 'nan' and 'inf'), a width > 0."""
    for option, values in (("--contact", [v for c in args.contact or () for v in c]),
                           ("--slide", args.slide or ()),
                           ("--dent", () if args.dent is None else (args.dent,)),
                           ("--width", () if args.width is None else (args.width,))):
        if not all(math.isfinite(v) for v in values):
            raise UsageError(f"{option}: expected finite numbers, got {' '.join(map(str, values))}")
    if args.width is not None and not args.width > 0:
        raise UsageError("--width: expected a width > 0 (a length, the dent's standard deviation), got "
                         f"{args.width}")


def _check_dent(args, points: np.ndarray, h: float) -> None:
    """--dent and --width against the object: |depth| below the smallest extent of the bounding
    box of ``points`` (a deeper dent goes through the object; 1e130 overflowed the descriptors),
    width at least ``MIN_WIDTH_FRACTION`` h (a narrower Gaussian holds no point of the window h,
    and its square underflows: 0 / 0 at the contact)."""
    smallest = float((points.max(axis=0) - points.min(axis=0)).min())
    if args.dent is not None and not abs(args.dent) < smallest:
        raise UsageError(f"--dent: expected a depth of magnitude below the object's smallest extent "
                         f"({smallest:.4g}), got {args.dent:g}")
    if args.width is not None and args.width < MIN_WIDTH_FRACTION * h:
        raise UsageError(f"--width: expected a width of at least {MIN_WIDTH_FRACTION:g} x the window h "
                         f"({MIN_WIDTH_FRACTION * h:.4g}), got {args.width:g}")


def _object_and_example(db, args, db_path: Path):
    """The object to bind (--object) and the stored example (--example) named on the command line."""
    names = db.object_names()
    if not names:
        raise UsageError(f"database {str(db_path)!r}: no object is stored; nothing to bind")
    if args.object is not None and args.object not in names:
        raise UsageError(f"--object: expected one of the objects stored in {str(db_path)!r} ({names}), "
                         f"got {args.object!r}")
    name = args.object or names[0]
    if args.example is None:
        return name, db.object(name), None
    if not db.has_example(args.example):
        keys = db.keys()
        hint = f", e.g. {keys[0]!r}" if keys else ""
        raise UsageError(f"--example: expected the key of an example stored in {str(db_path)!r} ({len(keys)} "
                         f"stored{hint}; `ddenrich inspect --examples` lists them), got {args.example!r}")
    return name, db.object(name), db.example(args.example)


def load_displacement(path: Path):
    """The array of a --displacement .npy file (its dtype, shape and values are checked by
    ``bound.enrich``). A missing file raises FileNotFoundError, a folder IsADirectoryError, an
    unreadable one (not .npy, pickled objects) ValueError, all naming the option."""
    if path.is_dir():
        raise IsADirectoryError(f"--displacement: expected a .npy file of shape (M, 3), got {str(path)!r}, "
                                "which is a folder")
    if not path.is_file():
        raise FileNotFoundError(f"--displacement: expected a .npy file of shape (M, 3), got {str(path)!r}, "
                                "which does not exist")
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as err:
        raise ValueError("--displacement: expected a .npy file of a real array of shape (M, 3), got "
                         f"{str(path)!r}, which numpy cannot read ({err})") from None


def run(args) -> int:
    db_path = Path(args.db)
    if not db_path.exists():
        raise FileNotFoundError(f"database {str(db_path)!r} does not exist")
    given = sum(x is not None for x in (args.contact, args.vertex, args.example))
    if given > 1:
        raise UsageError("--contact, --vertex and --example: expected at most one of them")
    if args.displacement is not None and args.dent is not None:
        raise UsageError("--displacement and --dent: expected at most one of them")
    if args.slide is not None and args.frames < 2:
        raise UsageError(f"--frames: expected an integer >= 2 with --slide, got {args.frames}")
    _check_numbers(args)
    out = (db_path.parent / f"{db_path.stem}_enrich.npz" if args.out is None
           else output_file(args.out, "--out", ".npz"))
    enricher = Enricher.load(db_path, allow_stale=args.allow_stale)
    with ExampleDatabase.open(db_path, "r") as db:
        name, obj, example = _object_and_example(db, args, db_path)
    _check_dent(args, obj.points, float(enricher.model.h))
    S = obj.surface_points.shape[0]
    bad = [v for v in args.vertex or () if not 0 <= v < S]
    if bad:
        raise UsageError(f"--vertex: expected surface vertex indices in 0..{S - 1}, got {bad}")
    bound = enricher.bind(obj.points, obj.volumes, obj.surface_points, obj.surface_normals,
                          obj.surface_triangles, density=obj.density, rotation=args.rotation)
    if args.contact:
        contacts = np.asarray(args.contact, dtype=float)
    elif args.vertex:
        contacts = obj.surface_points[np.asarray(args.vertex)]
    elif example is not None:
        contacts = example.contact_point[None, :]
    else:
        acq = obj.acquisition_vertices
        contacts = obj.surface_points[[int(acq[0]) if acq is not None and len(acq) else 0]]
    h = bound.h
    depth = h / 3.0 if args.dent is None else args.dent
    width = h if args.width is None else args.width
    U_file = None
    if args.displacement is not None:
        U_file = load_displacement(args.displacement)
    slide = np.zeros(3) if args.slide is None else np.asarray(args.slide, dtype=float)
    steps = np.linspace(0.0, 1.0, args.frames) if args.frames > 1 else np.zeros(1)
    offsets, weights, frames, rules, times, points = [], [], [], [], [], []
    for k, s in enumerate(steps):
        cps = contacts + s * slide
        if U_file is not None:
            U = U_file
        else:
            near = [int(np.argmin(((obj.surface_points - p) ** 2).sum(1))) for p in cps]
            U = synthetic_dent(obj.points, cps, bound.surface_normals[near], depth, width)
        t0 = time.perf_counter()
        try:
            res = bound.enrich(cps if len(cps) > 1 else cps[0], U)
        except ContactError as err:
            if k > 0:  # the first frame's contacts were on the surface: the slide took them off
                raise UsageError("--slide: expected a slide that keeps the contacts on the bound surface, "
                                 f"got {' '.join(f'{v:g}' for v in slide)}: at frame {k + 1} of "
                                 f"{len(steps)}, {str(err).removeprefix('contact_point: ')}") from None
            if not args.contact:  # a stored vertex or example off the bound surface: the database's fault
                raise
            raise UsageError(f"--contact: {err}") from None
        times.append(time.perf_counter() - t0)
        offsets.append(res.offsets)
        weights.append(np.atleast_2d(res.weights))
        frames.append(res.frame.reshape(-1, 3, 3))
        rules.append(list(res.rule) if isinstance(res.rule, tuple) else [res.rule])
        points.append(np.atleast_2d(res.contact_point))
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        out, offsets=np.stack(offsets), weights=np.stack(weights), frames=np.stack(frames),
        rules=np.array(rules, dtype=str), contact_points=np.stack(points), surface_points=obj.surface_points,
        example_keys=np.array(enricher.example_keys, dtype=str), frame_seconds=np.array(times))
    last = offsets[-1]
    top = np.argsort(weights[-1][0])[::-1][:3]
    print(f"{db_path}: enriched {len(steps)} frame(s) of object {name!r} ({S} surface vertices, "
          f"{len(contacts)} contact(s), rotation={args.rotation})")
    print(f"  model    {enricher}")
    print(f"  contact  {np.array2string(points[-1], precision=4)}  rule(s) {', '.join(rules[-1])}")
    print("  weights  " + ", ".join(f"{enricher.example_keys[i]}: {weights[-1][0][i]:.3g}" for i in top))
    print(f"  offsets  max |e| = {np.abs(last).max():.3g} at {int((np.abs(last).sum(1) > 0).sum())} vertices "
          f"(last frame)")
    print(f"  time     {1e3 * np.median(times):.3f} ms per frame (median)")
    print(f"  written  {out}")
    return 0
