"""Cost of the copy-on-write commit: time per add_example and file size.

    .venv/bin/python tests/database/bench_commit.py [--n 100] [--G 48] [--big 1000]

Builds an N-example database (G x G x 3 float64 stamps, a 5000-point object with 2000
surface vertices and site descriptors) one committed example at a time, with and without
fsync, and in one transaction; then times single commits on a database of --big examples.
Not a test (nothing is asserted); prints a table.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# the repository
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
from ddenrich.database import ExampleDatabase, ObjectRecord
from tests.builders import make_example


def big_object() -> ObjectRecord:
    rng = np.random.default_rng(0)
    M, S = 5000, 2000
    pts = rng.uniform(-1, 1, (M, 3))
    n = rng.normal(size=(S, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return ObjectRecord(name="pillow", points=pts, volumes=np.ones(M), density=np.ones(M),
                        surface_points=pts[:S], surface_triangles=rng.integers(0, S, (2 * S, 3)),
                        surface_normals=n, surface_vertices=np.arange(S),
                        site_vectors=rng.normal(size=(S, 40)), labels=rng.integers(0, 6, S))


def one_by_one(path: Path, n: int, G: int, fsync: bool) -> list[float]:
    examples = [make_example(i, G=G) for i in range(n)]
    times = []
    with ExampleDatabase.create(path, fsync=fsync) as db:
        db.write_object(big_object())
        for ex in examples:
            t = time.perf_counter()
            db.add_example(ex)
            times.append(time.perf_counter() - t)
    return times


def fmt(ts: list[float]) -> str:
    ms = [1e3 * t for t in ts]
    return (f"mean {statistics.mean(ms):6.2f} ms  median {statistics.median(ms):6.2f}  "
            f"first10 {statistics.mean(ms[:10]):6.2f}  last10 {statistics.mean(ms[-10:]):6.2f}")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--G", type=int, default=48)
    ap.add_argument("--big", type=int, default=1000)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(dir=os.environ.get("BENCH_DIR")) as d:
        d = Path(d)
        print(f"{a.n} examples, stamps {a.G}x{a.G}x3 float64 ({a.G * a.G * 3 * 8 / 1024:.0f} KiB each), "
              f"object 5000 points / 2000 surface vertices; folder {d}")
        for fsync in (True, False):
            p = d / f"fsync{fsync}.h5"
            ts = one_by_one(p, a.n, a.G, fsync)
            print(f"  add_example, fsync={fsync!s:<5}: {fmt(ts)}  total {sum(ts):6.2f} s  file "
                  f"{p.stat().st_size / 2**20:6.2f} MiB")
        p = d / "batch.h5"
        examples = [make_example(i, G=a.G) for i in range(a.n)]
        t = time.perf_counter()
        with ExampleDatabase.create(p) as db:
            db.write_object(big_object())
            with db.transaction():
                for ex in examples:
                    db.add_example(ex)
        print(f"  one transaction of {a.n}: {time.perf_counter() - t:6.2f} s  file "
              f"{p.stat().st_size / 2**20:6.2f} MiB")
        t = time.perf_counter()
        with ExampleDatabase.open(p) as db:
            got = db.examples()
        print(f"  read all {len(got)} examples: {1e3 * (time.perf_counter() - t):6.1f} ms")
        if a.big:
            p = d / "big.h5"
            with ExampleDatabase.create(p) as db:
                db.write_object(big_object())
                with db.transaction():
                    for i in range(a.big):
                        db.add_example(make_example(i, G=a.G))
                ts = []
                for i in range(a.big, a.big + 10):
                    t = time.perf_counter()
                    db.add_example(make_example(i, G=a.G))
                    ts.append(time.perf_counter() - t)
            print(f"  add_example on a {a.big}-example database ({p.stat().st_size / 2**20:.0f} MiB), "
                  f"fsync=True: {fmt(ts)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
