"""merge_databases and ``ddenrich merge``: shards of one scene join into one database."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from ddenrich.acquisition.cli import main
from ddenrich.database import ExampleDatabase, MergeConflictError, merge_databases

SCENE = {"scene": {"name": "pillow"}, "stamp": {"radius": 0.05}}


def shard(path, build, indices, *, scene=SCENE, failed=(), obj=None, model=False):
    with ExampleDatabase.create(path, scene=scene, scene_toml="[scene]\n",
                                versions={"dolfinx": "0.11.0"}) as db:
        db.write_object(obj or build.make_object())
        with db.transaction():
            for i in indices:
                db.add_example(build.make_example(i, status="failed" if i in failed else "ok"))
        if model:
            db.write_model({"w": np.ones(3)}, {"sigma_rho": 1.0})
    return path


def test_disjoint_shards_merge_to_their_union(tmp_path, build):
    a = shard(tmp_path / "a.h5", build, range(0, 5), failed=(3,))
    b = shard(tmp_path / "b.h5", build, range(5, 9), model=True)
    out = tmp_path / "all.h5"
    report = merge_databases(out, [a, b])
    assert report.examples == {"ok": 8, "failed": 1} and report.duplicates == 0 and report.objects == 1
    assert any("b.h5" in n and "refit" in n for n in report.notes)
    with ExampleDatabase.open(out) as db:
        db.validate()
        assert db.scene == SCENE and db.versions["dolfinx"] == "0.11.0"
        assert db.keys() == sorted(build.make_example(i).key for i in range(9))
        for i in range(9):
            ex = build.make_example(i, status="failed" if i == 3 else "ok")
            assert db.example(ex.key) == ex
        assert db.object("pillow") == build.make_object()
        assert db.read_model() is None


def test_identical_duplicates_kept_once_ok_beats_failed(tmp_path, build):
    a = shard(tmp_path / "a.h5", build, range(0, 4), failed=(2,))
    b = shard(tmp_path / "b.h5", build, range(2, 6))  # 2 ok here, 3 identical
    report = merge_databases(tmp_path / "m.h5", [a, b])
    assert report.duplicates == 2 and report.examples == {"ok": 6, "failed": 0}
    with ExampleDatabase.open(tmp_path / "m.h5") as db:
        assert db.example(build.make_example(2).key).status == "ok"
    # the same shard twice is harmless
    report = merge_databases(tmp_path / "m2.h5", [a, a])
    assert report.duplicates == 4 and sum(report.examples.values()) == 4


def test_conflicting_duplicate_is_an_error_naming_key_and_files(tmp_path, build):
    a = shard(tmp_path / "a.h5", build, range(0, 3))
    b = tmp_path / "b.h5"
    with ExampleDatabase.create(b, scene=SCENE, scene_toml="[scene]\n") as db:
        db.write_object(build.make_object())
        other = build.make_example(7, key=build.make_example(1).key)  # same key, other content
        db.add_example(other)
    with pytest.raises(MergeConflictError) as info:
        merge_databases(tmp_path / "m.h5", [a, b])
    msg = str(info.value)
    assert build.make_example(1).key in msg and "a.h5" in msg and "b.h5" in msg and "site" in msg, msg
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.h5", "b.h5"]  # no output, no lock


def test_other_scene_or_object_is_an_error(tmp_path, build):
    a = shard(tmp_path / "a.h5", build, [0])
    b = shard(tmp_path / "b.h5", build, [1], scene={"scene": {"name": "pillow"}, "stamp": {"radius": 0.06}})
    with pytest.raises(MergeConflictError, match=r"scene config differs .*tables \['stamp'\] differ"):
        merge_databases(tmp_path / "m.h5", [a, b])
    c = shard(tmp_path / "c.h5", build, [2], obj=build.make_object(seed=3))
    with pytest.raises(MergeConflictError, match="object 'pillow' differs between .*a.h5 and .*c.h5"):
        merge_databases(tmp_path / "m.h5", [a, c])
    assert not (tmp_path / "m.h5").exists()


def test_output_rules(tmp_path, build):
    a = shard(tmp_path / "a.h5", build, [0])
    with pytest.raises(ValueError, match="is also an input"):
        merge_databases(a, [a])
    merge_databases(tmp_path / "m.h5", [a])
    with pytest.raises(FileExistsError, match="already exists"):
        merge_databases(tmp_path / "m.h5", [a])
    merge_databases(tmp_path / "m.h5", [a], overwrite=True)
    with pytest.raises(FileNotFoundError, match="nope.h5"):
        merge_databases(tmp_path / "n.h5", [a, tmp_path / "nope.h5"])


def test_cli_merge(tmp_path, build, capsys):
    a = shard(tmp_path / "a.h5", build, range(0, 3))
    b = shard(tmp_path / "b.h5", build, range(3, 5), failed=(4,))
    out = tmp_path / "m.h5"
    assert main(["merge", str(out), str(a), str(b)]) == 0
    text = capsys.readouterr().out
    assert "merged 2 databases: 5 examples (4 ok, 1 failed), 1 objects" in text
    assert main(["merge", str(out), str(a)]) == 1
    assert "already exists" in capsys.readouterr().err
    assert main(["merge", str(tmp_path / "x.h5"), str(a), str(tmp_path / "missing.h5")]) == 2
    assert "missing.h5" in capsys.readouterr().err


def test_merge_killed_leaves_no_output_then_succeeds(tmp_path, build):
    """A real kill -9 of ``ddenrich merge`` just before its atomic rename."""
    a = shard(tmp_path / "a.h5", build, range(0, 3))
    b = shard(tmp_path / "b.h5", build, range(3, 6))
    out = tmp_path / "m.h5"
    cmd = [sys.executable, "-m", "ddenrich.acquisition.cli", "merge", str(out), str(a), str(b)]
    env = {**os.environ, "DDENRICH_DB_FAULT": "synced@1"}
    killed = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert not out.exists()
    env.pop("DDENRICH_DB_FAULT")
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    with ExampleDatabase.open(out) as db:
        db.validate()
        assert len(db) == 6
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.h5", "b.h5", "m.h5"]
