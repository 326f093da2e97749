"""The ``ddenrich`` batch command line.

``main(argv=None) -> int`` parses the arguments and runs one subcommand. Each subcommand
is a module of :mod:`ddenrich.acquisition.commands` with ``NAME``, ``HELP``,
``add_args(parser)`` and ``run(args) -> int``. Library code raises; this is the only
place where exceptions become messages and exit codes:

    0  success        1  the work failed (a solve, a file)     2  bad input (config, arguments)
    130  interrupted (Ctrl-C); rerunning the same command resumes

argparse's own errors (an unknown option, ``--frames abc``) are returned as 2, not raised
as SystemExit, so in-process callers always get an exit code. Set DDENRICH_TRACEBACK=1 to print the full traceback of an error.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback

from ._schema import ConfigError, UsageError

#: Subcommands in the order `--help` lists them; each is commands/<module>.py.
COMMANDS = {
    "run": "run",
    "mesh": "mesh",
    "segment": "segment",
    "acquire": "acquire",
    "import-example": "import_example",
    "merge": "merge",
    "fit": "fit",
    "enrich": "enrich",
    "experiment": "experiment",
    "inspect": "inspect",
    "check": "check",
}

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def _available_commands() -> dict[str, object]:
    mods = {}
    for name, module in COMMANDS.items():
        try:
            mods[name] = importlib.import_module(f"{__package__}.commands.{module}")
        except ModuleNotFoundError as err:
            if err.name == f"{__package__}.commands.{module}":
                continue  # not built yet
            raise
    return mods


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ddenrich",
        description="Offline example generation and training for data-driven deformation enrichment.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, mod in _available_commands().items():
        p = sub.add_parser(name, help=mod.HELP, description=getattr(mod, "DESCRIPTION", mod.HELP))
        mod.add_args(p)
        p.set_defaults(_run=mod.run)
    return parser


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("ddenrich")
    except PackageNotFoundError:
        return "unknown"


def _is_mpi_root() -> bool:
    """True unless this process is a non-zero rank of an MPI job (which stays quiet)."""
    mpi = sys.modules.get("mpi4py.MPI")
    return mpi is None or mpi.COMM_WORLD.rank == 0


def _error(text: str) -> None:
    if os.environ.get("DDENRICH_TRACEBACK"):
        traceback.print_exc()
    if _is_mpi_root():
        print(text, file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as done:  # argparse: --help, --version (0) or a bad argument (2, already printed)
        return done.code if isinstance(done.code, int) else (EXIT_OK if done.code is None else EXIT_USAGE)
    if getattr(args, "_run", None) is None:
        parser.print_help()
        return EXIT_USAGE
    try:
        return int(args._run(args) or EXIT_OK)
    except ConfigError as err:
        _error(f"ddenrich {args.command}: config error: {err}")
        return EXIT_USAGE
    except (UsageError, FileNotFoundError, IsADirectoryError, NotADirectoryError) as err:
        _error(f"ddenrich {args.command}: {err}")
        return EXIT_USAGE
    except KeyboardInterrupt:
        _error(f"\nddenrich {args.command}: interrupted; finished work is saved. "
               "Rerun the same command to resume.")
        return EXIT_INTERRUPTED
    except (ValueError, TypeError, OSError, RuntimeError) as err:
        _error(f"ddenrich {args.command}: error: {err}")
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
