"""The ``ddenrich`` batch command line.

``main(argv=None) -> int`` parses the arguments and runs one subcommand. Each subcommand
is a module of :mod:`ddenrich.acquisition.commands` with ``NAME``, ``HELP``,
``add_args(parser)`` and ``run(args) -> int``. Library code raises; this is the only
place where exceptions become messages and exit codes, through one table (:data:`FAULTS`),
the same for every command:

    0  success
    1  the work failed: a solve, a database or mesh file that cannot be read or written,
       no room on the disk, no memory (ValueError, TypeError, OSError, RuntimeError,
       MemoryError); and, as the last row, any other exception: an internal error (a bug),
       reported with its type, never as a traceback
    2  bad input: the scene config (ConfigError), the arguments (UsageError: a bad value, a
       point or contact off the object's surface), a named path that does not exist
    130  interrupted (Ctrl-C); rerunning the same command resumes

argparse's own errors (an unknown option, ``--frames abc``) are returned as 2, not raised
as SystemExit, so in-process callers always get an exit code. A value that starts with a
minus sign is a value, not an option, when it reads as a number or a comma-separated list
of numbers (``--contact -0.11,-0.12,0.12``, ``--slide -1e-3 0 0``; :data:`NUMBER_LIKE`).
Set DDENRICH_TRACEBACK=1 to print the full traceback of an error.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
import traceback
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version

from .scene._schema import ConfigError, UsageError

#: Subcommands in the order `--help` lists them: name -> (module commands/<module>.py, one-line help).
#: Only the module of the command that runs is imported (``ddenrich --help`` imports none).
COMMANDS = {
    "run": ("run", "run the whole pipeline on a scene (mesh, segment, acquire, fit, runtime demo, report)"),
    "mesh": ("mesh", "mesh a scene: the coarse mesh and the fine mesh of each acquisition point"),
    "segment": ("segment", "segment the coarse surface into site regions and choose the acquisition points"),
    "acquire": ("acquire",
                "solve the scene's examples (fine contact + coarse counterpart) into its database"),
    "import-example": ("import_example",
                       "store a captured or modelled deformed surface as an example (provenance 'imported')"),
    "merge": ("merge", "join the databases of shards of one scene (acquire --shard i/n) into one"),
    "fit": ("fit", "fit the kernel widths by leave-one-out and store the blending model in the database"),
    "enrich": ("enrich", "enrich a few frames with the fitted model and write the offsets (.npz)"),
    "experiment": ("experiment", "run an experiment described by a TOML file (configs/experiments/*.toml)"),
    "inspect": ("inspect",
                "print an example database's contents: scene, versions, objects, examples, model, failures"),
    "check": ("check", "validate a scene config and print it with every default filled in"),
}

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


@dataclass(frozen=True)
class Fault:
    """A class of faults: the exceptions it covers, its exit code and its message
    (``{command}``: the subcommand, ``{err}``: the exception's message, ``{kind}``: its type)."""

    name: str
    errors: tuple
    exit: int
    message: str


#: One exit code per fault class, for every command. The first row that matches an
#: exception wins (ConfigError and UsageError are ValueErrors, so they come first). The
#: last row takes every other Exception: a bug (a KeyError, an OverflowError that no check
#: turned into a message), reported in one line with its type; SystemExit, GeneratorExit
#: and other BaseExceptions are no fault and propagate.
FAULTS = (
    Fault("interrupted", (KeyboardInterrupt,), EXIT_INTERRUPTED,
          "\nddenrich {command}: interrupted; finished work is saved. Rerun the same command to resume."),
    Fault("bad config", (ConfigError,), EXIT_USAGE, "ddenrich {command}: config error: {err}"),
    Fault("bad input", (UsageError, FileNotFoundError, IsADirectoryError, NotADirectoryError), EXIT_USAGE,
          "ddenrich {command}: {err}"),
    Fault("work failed", (ValueError, TypeError, OSError, RuntimeError, MemoryError), EXIT_FAILED,
          "ddenrich {command}: error: {err}"),
    Fault("internal error", (Exception,), EXIT_FAILED,
          "ddenrich {command}: internal error ({kind}: {err}); this is a bug in ddenrich, please report it "
          "with the traceback that DDENRICH_TRACEBACK=1 prints"),
)

#: A command-line token that starts with '-' but is a value: a number (``-1e-3``, ``-.5``,
#: ``-inf``) or comma-separated numbers (``-0.11,-0.12,0.12``): a minus sign followed by a
#: digit, a point and a digit, "inf" or "nan". argparse's own test takes only ``-1`` and
#: ``-0.5`` for numbers, so ``--contact -0.11,-0.12,0.12`` was an unknown option; the CLI's
#: parsers use this pattern instead (no option of ddenrich looks like it).
NUMBER_LIKE = re.compile(r"^-(?:\d|\.\d|inf|nan)", re.IGNORECASE)


class _Parser(argparse.ArgumentParser):
    """argparse's parser with :data:`NUMBER_LIKE` as its test of a negative number (subparsers
    are of the same class)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NUMBER_LIKE


def fault_of(err: BaseException) -> Fault | None:
    """The row of :data:`FAULTS` that covers ``err`` (None: not a fault the CLI reports)."""
    return next((f for f in FAULTS if isinstance(err, f.errors)), None)


def _command_module(name: str):
    """The module of subcommand ``name`` (imported on demand)."""
    return importlib.import_module(f"{__package__}.commands.{COMMANDS[name][0]}")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s module is imported and gets its arguments (the others
    are listed with their help line, which is all ``ddenrich --help`` shows)."""
    parser = _Parser(
        prog="ddenrich",
        description="Offline example generation and training for data-driven deformation enrichment.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_line) in COMMANDS.items():
        if name != command:
            sub.add_parser(name, help=help_line)
            continue
        mod = _command_module(name)
        p = sub.add_parser(name, help=help_line, description=getattr(mod, "DESCRIPTION", help_line))
        mod.add_args(p)
        p.set_defaults(_run=mod.run)
    return parser


def _command_of(argv: list[str]) -> str | None:
    """The subcommand named in ``argv`` (the first argument that is one), or None."""
    return next((a for a in argv if a in COMMANDS), None)


def _version() -> str:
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
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(_command_of(argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as done:  # argparse: --help, --version (0) or a bad argument (2, already printed)
        return done.code if isinstance(done.code, int) else (EXIT_OK if done.code is None else EXIT_USAGE)
    if getattr(args, "_run", None) is None:
        parser.print_help()
        return EXIT_USAGE
    try:
        return int(args._run(args) or EXIT_OK)
    except BaseException as err:
        fault = fault_of(err)
        if fault is None:
            raise
        _error(fault.message.format(command=args.command, err=err, kind=type(err).__name__))
        return fault.exit


if __name__ == "__main__":
    sys.exit(main())
