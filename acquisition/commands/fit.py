"""ddenrich fit SCENE_OR_DB: choose the kernel widths by leave-one-out and store the model.

Runs :class:`ddenrich.runtime.KernelWidths` on the database's usable examples with the
scene's ``[fit]`` settings (command-line options override them; ``--kernel``,
``--max-amplification`` and ``--score`` have no [fit] key and default to KernelWidths'
defaults), writes the chosen widths, the leave-one-out error surface and the folded blending
model into the database, and draws the error surface as a PNG (matplotlib, Agg) with the
stability guard's record (where lambda was raised to bound the coefficient amplification).
"""

from __future__ import annotations

import time
from pathlib import Path

from ddenrich.database import ExampleDatabase
from ddenrich.runtime import KernelWidths

from ..scene._schema import UsageError
from ..scene.config import FIT_KEYS, load_scene
from ..sites.render import plot_error_surface
from ..sites.segmentation import apply_transfer_floor
from ._args import bounded, output_file

NAME = "fit"
DESCRIPTION = (
    "Leave-one-out cross-validation of the kernel widths (sigma_rho, sigma_u) of the blending "
    "weights on a log grid (Rippa's closed form for the RBF blend), then the folded model at the "
    "minimum is written into the database, with the whole error surface; the surface is drawn as a "
    "PNG. SCENE_OR_DB is a scene config (.toml; its database and [fit] table are used) or a "
    "database (.h5; the [fit] table stored with it is used)."
)

#: The most grid points per width (the bound of [fit].grid): the fit costs grid^2 folds.
MAX_GRID = 400
#: [fit] keys of the scene config and the KernelWidths keywords they set.
_FIT_KEYS = FIT_KEYS


def add_args(parser) -> None:
    width = bounded(float, lambda v: v > 0, "a finite width > 0")
    parser.add_argument("target", metavar="SCENE_OR_DB",
                        help="scene config (.toml) or example database (.h5)")
    parser.add_argument("--metric", choices=("ncc", "ncc+magnitude"),
                        help="deformation distance (default: [fit].metric)")
    parser.add_argument("--blend", choices=("rbf", "shepard"), help="blend (default: [fit].blend)")
    parser.add_argument("--regularization", type=bounded(float, lambda v: v >= 0, "a finite number >= 0"),
                        help="lambda of Phi + lambda I (default: [fit].regularization)")
    parser.add_argument("--sigma-rho", type=width, nargs=2, metavar=("MIN", "MAX"),
                        help="grid range of sigma_rho")
    parser.add_argument("--sigma-u", type=width, nargs=2, metavar=("MIN", "MAX"),
                        help="grid range of sigma_u")
    parser.add_argument("--grid", type=bounded(int, lambda v: 1 <= v <= MAX_GRID,
                                               f"an integer in 1..{MAX_GRID}"),
                        help=f"grid points per width (at most {MAX_GRID}, as [fit].grid)")
    parser.add_argument("--top-k", type=bounded(int, lambda v: v >= 1, "an integer >= 1"),
                        help="run-time blend over the k largest weights")
    parser.add_argument("--cv", choices=("example", "point"),
                        help="hold out one example or every example of its acquisition point (default: "
                             "[fit].cv)")
    parser.add_argument("--load-scaling", choices=("none", "below", "linear"),
                        help="how the blended detail follows the load (default: [fit].load_scaling; "
                             "docs/METHOD.md §7.7)")
    parser.add_argument("--no-transfer-floor", action="store_true",
                        help="let sigma_rho go below the regions' site spread ([fit].transfer_floor = false)")
    parser.add_argument("--brute-force", action="store_true",
                        help="refit N times per grid point instead of Rippa's formula (a check)")
    parser.add_argument("--png", type=Path, help="error-surface figure, a file name ending in .png (default: "
                        "<database folder>/figures/<name>_fit.png); checked before the model is stored")
    parser.add_argument("--no-figure", action="store_true", help="do not draw the figure")
    parser.add_argument("--dry-run", action="store_true", help="fit and print, but write nothing")


def _settings(args) -> tuple[Path, dict, bool]:
    """(database path, KernelWidths keywords, figures wanted) from the target and the options."""
    target = Path(args.target)
    figures = True
    if target.suffix.lower() == ".toml":
        cfg = load_scene(target)
        db_path = cfg.database_path
        fit = {k: getattr(cfg.fit, k) for k in _FIT_KEYS + ("transfer_floor",)}
        figures = cfg.output.figures
        if not db_path.exists():
            raise UsageError(f"scene {str(target)!r}: its database {str(db_path)!r} does not exist yet; "
                             f"run `ddenrich acquire {target}` first")
    else:
        if not target.exists():
            raise FileNotFoundError(f"database {str(target)!r} does not exist")
        db_path = target
        fit = {}

        with ExampleDatabase.open(db_path, "r") as db:
            scene = db.scene or {}
        stored = scene.get("fit", {}) if isinstance(scene, dict) else {}
        fit = {k: (tuple(stored[k]) if k in ("sigma_rho", "sigma_u") else stored[k])
               for k in _FIT_KEYS + ("transfer_floor",) if k in stored}
    for option, value in (("--sigma-rho", args.sigma_rho), ("--sigma-u", args.sigma_u)):
        if value is not None and not value[0] <= value[1]:
            raise UsageError(f"{option}: expected MIN <= MAX, got {value[0]:g} {value[1]:g}")
    for key, value in (("metric", args.metric), ("blend", args.blend),
                       ("regularization", args.regularization), ("sigma_rho", args.sigma_rho),
                       ("sigma_u", args.sigma_u), ("grid", args.grid), ("top_k", args.top_k), ("cv", args.cv),
                       ("load_scaling", args.load_scaling)):
        if value is not None:
            fit[key] = tuple(value) if isinstance(value, list) else value
    for key, value in (("kernel", getattr(args, "kernel", None)), ("score", getattr(args, "score", None)),
                       ("max_amplification", getattr(args, "max_amplification", None))):
        if value is not None:
            fit[key] = value
    if getattr(args, "no_guard", False):
        fit["max_amplification"] = None
    if args.brute_force:
        fit["method"] = "brute"
    return db_path, fit, figures


def _figure_path(args, db_path: Path, figures: bool) -> Path | None:
    """The error-surface PNG to draw (None: no figure), checked before anything is written."""
    if not figures or args.no_figure:
        return None
    if args.png is not None:
        return output_file(args.png, "--png", ".png")
    return db_path.parent / "figures" / f"{db_path.stem}_fit.png"


def run(args) -> int:
    db_path, fit, figures = _settings(args)
    png = _figure_path(args, db_path, figures)
    if args.sigma_rho is not None or getattr(args, "no_transfer_floor", False):
        fit["transfer_floor"] = False  # an explicit range is taken as given
    with ExampleDatabase.open(db_path, "r") as db:
        names = db.object_names()
        record = db.object(names[0]) if len(names) == 1 else None
    fit, floor = apply_transfer_floor(fit, record)
    if floor is not None:
        print(f"  sigma_rho floored at {floor:.4g} (the median site distance within the regions; "
              "--no-transfer-floor to remove)")
    kw = KernelWidths(**fit)
    start = time.perf_counter()
    if args.dry_run:
        kw.fit(db_path)
    else:
        with ExampleDatabase.open(db_path, "a") as db:  # one lock: no example can come between fit and save
            kw.fit(db).save(db)
    elapsed = time.perf_counter() - start
    info = kw.model_.info
    print(f"{db_path}: fitted {kw.n_examples_} examples ({kw.blend}, {kw.metric}, "
          f"lambda={kw.regularization:g}, {'brute force' if kw.method == 'brute' else 'Rippa'}) in "
          f"{elapsed:.2f} s")
    if info.get("skipped"):
        print(f"  skipped  {len(info['skipped'])} 'ok' examples without a stamp")
    print(f"  widths   sigma_rho = {kw.sigma_rho_:.4g}, sigma_u = {kw.sigma_u_:.4g} (grid "
          f"{len(kw.grid_rho_)} x {len(kw.grid_u_)}: sigma_rho "
          f"{kw.grid_rho_[0]:.3g}..{kw.grid_rho_[-1]:.3g}, sigma_u "
          f"{kw.grid_u_[0]:.3g}..{kw.grid_u_[-1]:.3g})")
    held = ("leave-one-out" if kw.cv == "example"
            else f"leave-one-point-out over {info.get('cv_points', '?')} points")
    print(f"  LOO RMS  {kw.loo_error_:.4g} (masked stamp error, length units; {held}); kernel {kw.kernel}, "
          f"chosen by {'LOO + top-k truncation' if kw.score == 'runtime' else 'LOO'}")
    if kw.at_grid_edge_:
        print("  note     the minimum lies on the border of the grid; widen --sigma-rho / --sigma-u")
    if "condition" in info:
        print(f"  cond     {info['condition']:.3g} (Phi + lambda I at the chosen widths; smallest eigenvalue "
              f"of Phi {info.get('min_eigenvalue', float('nan')):.3g})")
    if kw.blend == "rbf":
        bound = info.get("max_amplification")
        line = f"  guard    amplification (largest coefficient stamp / largest stamp) {kw.amplification_:.3g}"
        if bound is None:
            line += " (no guard)"
        else:
            line += f" <= {bound:g}; lambda {kw.regularization_:.3g}"
            if kw.regularization_ > kw.regularization:
                line += f" (raised from {kw.regularization:g})"
            line += (f"; lambda raised at {info.get('regularization_raised_points', 0)} of "
                     f"{kw.loo_errors_.size} grid points")
        print(line)
    print(f"  top-k    k = {kw.top_k}, truncation RMS at the examples' own keys {kw.top_k_error_:.3g}")
    if args.dry_run:
        print("  dry run: nothing written")
    else:
        print(f"  written  model, widths and error surface -> {db_path}:/model")
    if png is not None:
        plot_error_surface(kw, png)
        print(f"  figure   {png}")
    return 0
