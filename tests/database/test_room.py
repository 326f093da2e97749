"""A write the disk cannot hold is refused before HDF5 starts it (a full disk makes h5py
crash otherwise): a subprocess under a file-size limit (RLIMIT_FSIZE) adds an example too big
for it; the error is clean, the process does not crash and the file is unchanged."""

from __future__ import annotations

import hashlib
import subprocess
import sys
import textwrap
from pathlib import Path

from ddenrich.database import ExampleDatabase

ROOT = Path(__file__).resolve().parents[2]  # the repository: tests/ is a package there


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_record_too_big_for_the_file_size_limit_is_refused(tmp_path, build):
    path = tmp_path / "room.h5"
    with ExampleDatabase.create(path, scene={"scene": {"name": "pillow"}}) as db:
        db.write_object(build.make_object())
        db.add_example(build.make_example(0))
    before = _digest(path)
    limit = path.stat().st_size + 2 * 2**20  # the copy fits; a 6 MiB stamp does not
    script = textwrap.dedent(f"""
        import resource, sys
        sys.path.insert(0, {str(ROOT)!r})
        from tests import builders
        from ddenrich.database import ExampleDatabase
        resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit}))
        with ExampleDatabase.open({str(path)!r}, "a") as db:
            try:
                db.add_example(builders.make_example(1, G=800))
            except OSError as err:
                print("refused:", err)
                sys.exit(3)
        sys.exit(0)
    """)
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert run.returncode == 3, run.stdout + run.stderr
    assert "not enough room for example" in run.stdout and "ulimit -f" in run.stdout
    assert _digest(path) == before
    assert not [p for p in tmp_path.iterdir() if p.name != "room.h5" and not p.name.endswith(".lock")]
    with ExampleDatabase.open(path) as db:
        assert db.keys() == [build.make_example(0).key] and db.validate().ok
