"""ddenrich experiment CONFIG: run a config-driven experiment (configs/experiments/).

    ddenrich experiment CONFIG                  run; results in <output>/<name>/
    ddenrich experiment CONFIG --docs           run, and publish into docs/results/<name>/
    ddenrich experiment CONFIG --docs --from-results
                                                render docs/results/<name>/README.md from the
                                                stored results.json (nothing is run)
    ddenrich experiment CONFIG --docs --stamp-reading
                                                stamp docs/results/<name>/READING.md for the
                                                stored results (after rereading it), render
    ddenrich experiment --list                  the registered experiments
"""

from __future__ import annotations

from pathlib import Path

from ..experiments import EXPERIMENTS, load_all, render_stored, restamp_reading, run_experiment
from ..scene._schema import UsageError


def add_args(parser) -> None:
    parser.add_argument("config", nargs="?", help="experiment config (TOML)")
    parser.add_argument("--docs", nargs="?", const="docs/results", default=None, metavar="DIR",
                        help="also publish results.json, the report and the figures into DIR/<name>/ "
                             "(default docs/results), where the report links DIR/<name>/READING.md")
    parser.add_argument("--from-results", action="store_true",
                        help="run nothing: render the README from the stored results.json (in DIR/<name>/ "
                             "with --docs, else in the run folder)")
    parser.add_argument("--stamp-reading", action="store_true",
                        help="run nothing: stamp DIR/<name>/READING.md as describing the stored results.json "
                             "(after a person has reread it against them) and render the README")
    parser.add_argument("--list", action="store_true", help="list the registered experiments")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress output")


def run(args) -> int:
    if args.list:
        load_all()
        for name in EXPERIMENTS.names():
            print(f"{name:22s} {EXPERIMENTS[name].doc}")
        return 0
    if not args.config:
        raise UsageError("give an experiment config, e.g. configs/experiments/deformation_modes.toml (or "
                         "--list)")
    docs = Path(args.docs) if args.docs else None
    if args.stamp_reading:
        reading = restamp_reading(args.config, docs=docs or Path("docs/results"))
        print(f"experiment {args.config}: {reading} stamped for the stored results; README rendered")
        return 0
    if args.from_results:
        readme = render_stored(args.config, docs=docs)
        print(f"experiment {args.config}: {readme} rendered from the stored results.json")
        return 0
    out_dir, result = run_experiment(args.config, docs=docs, verbose=not args.quiet)
    print(f"experiment {args.config}: results in {out_dir}/ (results.json, README.md)")
    for k, v in result.metrics.items():
        print(f"  {k}: {v:.4g}" if isinstance(v, float) else f"  {k}: {v}")
    return 0
