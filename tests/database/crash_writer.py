"""The writer process of the crash tests: acquire N synthetic examples, resumably.

    python crash_writer.py DB N [--failed I,J,...] [--retry] [--model]

Creates DB (with its object) if it does not exist, otherwise opens it for appending, then
for i in 0..N-1 prints ``start KEY``, adds example i and prints ``done KEY`` (flushed), or
prints ``skip KEY`` when the key is already stored. ``--failed`` stores those examples as
failed; ``--retry`` replaces stored failed examples with ok ones (replace=True);
``--model`` writes a model at the end. Prints ``finished`` last. Faults are injected by the
library's DDENRICH_DB_FAULT / DDENRICH_DB_FAULT_SLEEP variables (database/_faults.py).
"""

from __future__ import annotations

import argparse
import os
import sys

# the repository
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

import numpy as np

from ddenrich.database import ExampleDatabase
from tests.builders import make_example, make_object

SCENE = {"scene": {"name": "pillow", "units": "m"}, "stamp": {"radius": 0.05, "resolution": 8}}


def say(*words) -> None:
    print(*words, flush=True)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("db")
    ap.add_argument("n", type=int)
    ap.add_argument("--failed", default="")
    ap.add_argument("--retry", action="store_true")
    ap.add_argument("--model", action="store_true")
    ap.add_argument("--G", type=int, default=8)
    a = ap.parse_args()
    failed = {int(x) for x in a.failed.split(",") if x}
    if os.path.exists(a.db):
        db = ExampleDatabase.open(a.db, "a")
        say("opened")
    else:
        db = ExampleDatabase.create(a.db, scene=SCENE, scene_toml="[scene]\n")
        say("created")
    with db:
        if "pillow" not in db.object_names():
            db.write_object(make_object())
            say("object")
        for i in range(a.n):
            key = make_example(i).key
            if db.has_example(key):
                if a.retry and db.example(key).status == "failed":
                    say("start", key)
                    db.add_example(make_example(i, G=a.G), replace=True)
                    say("done", key)
                else:
                    say("skip", key)
                continue
            say("start", key)
            db.add_example(make_example(i, G=a.G, status="failed" if i in failed else "ok"))
            say("done", key)
        if a.model:
            say("model started")
            db.write_model({"weights": np.arange(float(len(db)))}, {"n": len(db)})
            say("model written")
    say("finished")
    return 0


if __name__ == "__main__":
    sys.exit(main())
