"""ddenrich merge OUT IN1 IN2 ...: join shard databases of one scene."""

from __future__ import annotations

from ddenrich.database import merge_databases

DESCRIPTION = (
    "Merge example databases of the same scene (same scene config and schema version) into a new "
    "database OUT. Objects must agree; an example found in several inputs is kept once when the "
    "copies are identical (an ok copy wins over a failed one); any other difference is an error. "
    "Fitted models are not carried over: refit the merged database. OUT is written atomically."
)


def add_args(parser) -> None:
    parser.add_argument("output", help="the merged database to write (.h5)")
    parser.add_argument("inputs", nargs="+", help="shard databases (.h5)")
    parser.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")


def run(args) -> int:
    r = merge_databases(args.output, args.inputs, overwrite=args.overwrite)
    total = sum(r.examples.values())
    print(f"{r.output}: merged {len(r.inputs)} databases: {total} examples "
          f"({r.examples['ok']} ok, {r.examples['failed']} failed), {r.objects} objects"
          + (f", {r.duplicates} duplicates kept once" if r.duplicates else ""))
    for note in r.notes:
        print(f"  note: {note}")
    return 0
