"""ddenrich experiment CONFIG: run a config-driven experiment (configs/experiments/)."""

from __future__ import annotations

from pathlib import Path

HELP = "run an experiment described by a TOML file (configs/experiments/*.toml)"


def add_args(parser) -> None:
    parser.add_argument("config", nargs="?", help="experiment config (TOML)")
    parser.add_argument("--docs", nargs="?", const="docs/results", default=None, metavar="DIR",
                        help="also copy the report and figures into DIR/<name>/ (default docs/results)")
    parser.add_argument("--list", action="store_true", help="list the registered experiments")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress output")


def run(args) -> int:
    from ..cli import UsageError
    from ..experiments import EXPERIMENTS, load_all, run_experiment

    if args.list:
        load_all()
        for name in EXPERIMENTS.names():
            print(f"{name:22s} {EXPERIMENTS[name].doc}")
        return 0
    if not args.config:
        raise UsageError("give an experiment config, e.g. configs/experiments/deformation_modes.toml (or --list)")
    out_dir, result = run_experiment(args.config, docs=Path(args.docs) if args.docs else None,
                                     verbose=not args.quiet)
    print(f"experiment {args.config}: results in {out_dir}/ (results.json, README.md)")
    for k, v in result.metrics.items():
        print(f"  {k}: {v:.4g}" if isinstance(v, float) else f"  {k}: {v}")
    return 0
