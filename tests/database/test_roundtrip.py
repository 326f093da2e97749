"""Round trips of every record field through a real HDF5 file, selection and the model."""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.database import (
    SCHEMA_VERSION,
    DuplicateExampleError,
    ExampleDatabase,
    ReadOnlyError,
)


def test_create_add_reopen_roundtrip(tmp_path, build):
    path = tmp_path / "scene.h5"
    scene = {"scene": {"name": "pillow", "units": "m"}, "stamp": {"radius": 0.05, "resolution": 8}}
    toml = '[scene]\nname = "pillow"\n'
    written = [build.make_example(i) for i in range(6)] + [build.make_example(6, status="failed")]
    obj = build.make_object(labels=np.arange(20) % 3, acquisition_vertices=[0, 5, 7],
                            site_vectors=np.ones((20, 40)), site_frames=np.tile(np.eye(3), (20, 1, 1)),
                            attrs={"coarse_size": 0.02})
    with ExampleDatabase.create(path, scene=scene, scene_toml=toml, versions={"dolfinx": "0.11.0"}) as db:
        db.write_object(obj)
        for ex in written:
            db.add_example(ex)
        assert len(db) == 7
    with ExampleDatabase.open(path) as db:
        assert db.schema_version == SCHEMA_VERSION
        assert db.scene == scene
        assert db.scene_toml == toml
        assert db.versions["dolfinx"] == "0.11.0" and db.versions["h5py"]
        assert db.object_names() == ["pillow"]
        assert db.object("pillow") == obj
        assert db.keys() == sorted(e.key for e in written)
        back = {e.key: e for e in db}
        for ex in written:
            got = back[ex.key]
            assert got == ex
            for name in ("contact_point", "normal", "frame", "site"):
                np.testing.assert_array_equal(getattr(got, name), getattr(ex, name))
                assert getattr(got, name).dtype == np.float64
        ok = written[0]
        got = db.example(ok.key)
        assert got.stamp.shape == (8, 8, 3) and got.mask.dtype == np.bool_
        assert got.solver == ok.solver and got.params == ok.params
        failed = db.failed()
        assert [e.key for e in failed] == [written[-1].key]
        assert failed[0].stamp is None and failed[0].deformation is None
        assert np.isnan(failed[0].diagnostics["min_det_F"])
        report = db.validate()
        assert report.examples == {"ok": 6, "failed": 1} and report.objects == 1


def test_selection(tmp_path, build):
    with ExampleDatabase.create(tmp_path / "s.h5") as db:
        for i in range(9):
            db.add_example(build.make_example(i, status="failed" if i == 4 else "ok"))
        db.add_example(build.make_example(20, obj="cube"))
        press = db.examples(pattern="press")
        assert press and all(e.pattern == "press" and e.status == "ok" for e in press)
        assert {e.key for e in db.examples(status=None)} == set(db.keys())
        assert [e.object for e in db.examples(object="cube")] == ["cube"]
        assert len(db.examples(pattern=["press", "shear"], status=None)) == 10
        assert db.select(status="failed") == [build.make_example(4, status="failed").key]
        with pytest.raises(ValueError, match="status"):
            db.examples(status="done")


def test_duplicate_and_replace(tmp_path, build):
    with ExampleDatabase.create(tmp_path / "d.h5") as db:
        failed = build.make_example(1, status="failed")
        db.add_example(failed)
        with pytest.raises(DuplicateExampleError, match="already stored"):
            db.add_example(failed)
        retried = build.make_example(1)
        assert retried.key == failed.key
        db.add_example(retried, replace=True)
        assert db.example(retried.key) == retried and len(db) == 1
        db.remove_example(retried.key)
        assert not db.has_example(retried.key) and len(db) == 0


def test_model_roundtrip_and_staleness(tmp_path, build):
    with ExampleDatabase.create(tmp_path / "m.h5") as db:
        assert db.read_model() is None
        for i in range(3):
            db.add_example(build.make_example(i))
        arrays = {"coefficients": np.arange(24.0).reshape(2, 4, 3), "order": np.array([2, 0, 1])}
        db.write_model(arrays, {"sigma_rho": 0.2, "sigma_u": 0.3, "loo_error": 1e-4, "blend": "rbf"})
        a, attrs = db.read_model()
        assert set(a) == set(arrays) and attrs["blend"] == "rbf"
        np.testing.assert_array_equal(a["coefficients"], arrays["coefficients"])
        assert a["order"].dtype == arrays["order"].dtype
        assert not db.model_info()["stale"]
        db.add_example(build.make_example(3))
        assert db.model_info()["stale"]
        db.write_model({"x": np.zeros(2)}, {})
        assert set(db.read_model()[0]) == {"x"}


def test_read_only_refuses_writes(tmp_path, build):
    path = tmp_path / "r.h5"
    ExampleDatabase.create(path).close()
    with ExampleDatabase.open(path, "r") as db:
        with pytest.raises(ReadOnlyError, match="read-only"):
            db.add_example(build.make_example(0))
        with pytest.raises(ReadOnlyError):
            db.write_model({}, {})


def test_transaction_commits_once_or_not_at_all(tmp_path, build):
    path = tmp_path / "t.h5"
    with ExampleDatabase.create(path) as db:
        g0 = db.info["generation"]
        with db.transaction():
            for i in range(4):
                db.add_example(build.make_example(i))
            assert len(db) == 4 and db.has_example(build.make_example(2).key)
        assert db.info["generation"] == g0 + 1
        with pytest.raises(RuntimeError):
            with db.transaction():
                db.add_example(build.make_example(10))
                raise RuntimeError("abandon")
        assert len(db) == 4 and not db.has_example(build.make_example(10).key)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.h5"]


@pytest.mark.parametrize("key", [".hidden/a", "..", "%2Fliteral", "a b/c%d", "päd/∂Ω/1", "x" * 1000])
def test_any_printable_key_roundtrips(tmp_path, build, key):
    path = tmp_path / "k.h5"
    with ExampleDatabase.create(path) as db:
        db.add_example(build.make_example(0, key=key))
        db.add_example(build.make_example(1, key=key + "/more"))
    with ExampleDatabase.open(path) as db:
        assert db.keys() == sorted([key, key + "/more"])
        assert db.example(key) == build.make_example(0, key=key)
        db.validate()


def test_commits_through_a_symlink_keep_the_link(tmp_path, build):
    real = tmp_path / "data" / "scene.h5"
    real.parent.mkdir()
    link = tmp_path / "scene.h5"
    ExampleDatabase.create(real).close()
    link.symlink_to(real)
    with ExampleDatabase.open(link, "a") as db:
        db.add_example(build.make_example(0))
    assert link.is_symlink()
    with ExampleDatabase.open(real) as db:
        assert len(db) == 1


def test_example_info_reads_no_arrays(tmp_path, build):
    with ExampleDatabase.create(tmp_path / "i.h5") as db:
        db.add_example(build.make_example(0, status="failed"))
        assert db.example_info(build.make_example(0).key) == {
            "status": "failed", "pattern": "shear", "object": "pillow", "provenance": "solved"}
        with pytest.raises(KeyError):
            db.example_info("nope")
