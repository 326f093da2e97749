"""Bad files and bad records: each gives a specific error naming the input; nothing changes on disk."""

from __future__ import annotations

import dataclasses
import hashlib

import h5py
import numpy as np
import pytest

from ddenrich.database import (
    SCHEMA_VERSION,
    CorruptDatabaseError,
    DatabaseError,
    Example,
    ExampleDatabase,
    ForeignFileError,
    NotADatabaseError,
    RecordError,
    SchemaVersionError,
    TruncatedDatabaseError,
)


def digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def good_db(tmp_path, build):
    path = tmp_path / "good.h5"
    with ExampleDatabase.create(path, scene={"scene": {"name": "pillow"}}) as db:
        db.write_object(build.make_object())
        for i in range(5):
            db.add_example(build.make_example(i, G=16))
    return path


def open_fails(path, exc, *patterns):
    """Both modes raise ``exc`` whose message names the file and matches every pattern."""
    before = sorted(p.name for p in path.parent.iterdir())
    before_digest = digest(path) if path.is_file() else None
    for mode in ("r", "a"):
        with pytest.raises(exc) as info:
            ExampleDatabase.open(path, mode)
        msg = str(info.value)
        assert str(path) in msg, msg
        for p in patterns:
            assert p in msg, msg
    assert sorted(p.name for p in path.parent.iterdir()) == before  # no lock file, no temporary
    if before_digest:
        assert digest(path) == before_digest
    return info.value


# ------------------------------------------------------------------ files


def test_missing_file(tmp_path):
    e = open_fails(tmp_path / "nope.h5", FileNotFoundError, "does not exist")
    assert "create" in str(e)


def test_directory(tmp_path):
    (tmp_path / "dir.h5").mkdir()
    with pytest.raises(IsADirectoryError, match="is a directory"):
        ExampleDatabase.open(tmp_path / "dir.h5")


def test_empty_file(tmp_path):
    p = tmp_path / "empty.h5"
    p.write_bytes(b"")
    open_fails(p, NotADatabaseError, "empty (0 bytes)")


def test_text_file(tmp_path):
    p = tmp_path / "scene.h5"
    p.write_text('[scene]\nname = "pillow"\n')
    open_fails(p, NotADatabaseError, "not an HDF5 file", "[scene]")


@pytest.mark.parametrize("fraction", [0.5, 0.9, 0.01])
def test_truncated_file(good_db, fraction):
    data = good_db.read_bytes()
    good_db.write_bytes(data[: max(int(len(data) * fraction), 64)])
    open_fails(good_db, TruncatedDatabaseError, "truncated or damaged")


def test_truncated_to_less_than_a_superblock(good_db):
    good_db.write_bytes(good_db.read_bytes()[:20])
    open_fails(good_db, TruncatedDatabaseError, "truncated")


def test_foreign_hdf5_file(tmp_path):
    p = tmp_path / "other.h5"
    with h5py.File(p, "w") as f:
        f["mesh/nodes"] = np.zeros((3, 3))
    e = open_fails(p, ForeignFileError, "not a ddenrich example database", "no 'format' attribute", "mesh")
    assert isinstance(e, DatabaseError) and isinstance(e, ValueError)


def test_foreign_format_marker(tmp_path):
    p = tmp_path / "other.h5"
    with h5py.File(p, "w") as f:
        f.attrs["format"] = "someone.else"
    open_fails(p, ForeignFileError, "'someone.else'")


@pytest.mark.parametrize("version,hint", [(SCHEMA_VERSION + 1, "newer"), (0, "older")])
def test_other_schema_version(good_db, version, hint):
    with h5py.File(good_db, "r+") as f:
        f.attrs["schema_version"] = np.int64(version)
    e = open_fails(good_db, SchemaVersionError, f"schema version {version}",
                   f"reads schema version {SCHEMA_VERSION}", hint)
    assert e.found == version and e.expected == SCHEMA_VERSION


def test_missing_schema_version(good_db):
    with h5py.File(good_db, "r+") as f:
        del f.attrs["schema_version"]
    open_fails(good_db, SchemaVersionError, "without a valid schema_version")


def test_missing_group(good_db):
    with h5py.File(good_db, "r+") as f:
        del f["examples"]
    open_fails(good_db, CorruptDatabaseError, "missing group /examples")


def _tamper(path, key, name, value):
    from ddenrich.database._layout import group_name

    with h5py.File(path, "r+") as f:
        g = f["examples"][group_name(key)]
        del g[name]
        g[name] = value


@pytest.mark.parametrize("name,value,pattern", [
    ("stamp", np.zeros((16, 16, 3), np.float32), "dtype float64, got float32"),
    ("site", np.zeros(39), "site: expected an array of shape (40,), got shape (39,)"),
    ("site", np.full(40, np.nan), "site: expected finite values"),
    ("frame", np.ones((3, 3)), "frame: expected orthonormal"),
    ("mask", np.ones((16, 16), np.int8), "dtype bool"),
    ("params", "not json {", "not valid JSON"),
])
def test_stored_content_is_validated_on_read(good_db, build, name, value, pattern):
    key = build.make_example(2).key
    _tamper(good_db, key, name, value)
    with ExampleDatabase.open(good_db) as db:  # the file's metadata is intact: it opens
        with pytest.raises(CorruptDatabaseError) as info:
            db.validate()
        msg = str(info.value)
        assert str(good_db) in msg and key in msg and pattern in msg, msg
        with pytest.raises(CorruptDatabaseError):
            db.example(key)
        db.example(build.make_example(1).key)  # the others still read


# ------------------------------------------------------------------ records


def _ex(build, **changes) -> Example:
    return dataclasses.replace(build.make_example(0), **changes)


G = 8


@pytest.mark.parametrize("changes,pattern", [
    (dict(site=np.r_[np.nan, np.zeros(39)]), "site: expected finite values, got 1 NaN"),
    (dict(deformation=np.full(36, np.inf)), "deformation: expected finite values"),
    (dict(contact_point=[0, np.nan, 0]), "contact_point: expected finite"),
    (dict(stamp=np.full((G, G, 3), np.nan), mask=np.ones((G, G), bool)), "stamp: expected finite"),
    (dict(site=np.zeros(39)), "site: expected an array of shape (40,), got shape (39,)"),
    (dict(deformation=np.zeros(9)), "deformation: expected an array of shape (36,)"),
    (dict(site=np.zeros(13), site_order=2, deformation_order=1, deformation=np.zeros(9)), None),  # valid
    (dict(deformation=None), "deformation: expected a vector of shape (36,) for an 'ok' example"),
    (dict(frame=np.diag([1.0, 1.0, 2.0])), "frame: expected orthonormal"),
    (dict(frame=np.diag([-1.0, 1.0, 1.0]), normal=[0, 0, 1.0]), "right-handed"),
    (dict(frame=np.eye(3), normal=[0, 1.0, 0]), "b_z"),
    (dict(normal=[0, 0, 2.0]), "normal: expected a unit vector"),
    (dict(status="done"), "status: expected one of 'ok', 'failed'"),
    (dict(provenance="scanned"), "provenance: expected one of 'solved', 'imported'"),
    (dict(frame_rule="random"), "frame_rule: expected one of 'site', 'deformation', 'reference'"),
    (dict(stamp=None, mask=None, stamp_radius=None), "stamp: expected an array of shape (G, G, 3)"),
    (dict(stamp=np.zeros((G, G + 1, 3))), "stamp: expected an array of shape (G, G, 3)"),
    (dict(mask=np.ones((G, G), np.int64)), "mask: expected a bool array"),
    (dict(mask=np.ones((G - 1, G - 1), bool)), "mask: expected an array of shape (8, 8)"),
    (dict(mask=np.zeros((G, G), bool)), "stamp: expected 0 where mask is false"),
    (dict(stamp_radius=0.0), "stamp_radius: expected a finite number > 0"),
    (dict(h=-1.0), "h: expected a finite number > 0"),
    (dict(h="0.03"), "h: expected a real number"),
    (dict(site_order=1.5), "site_order: expected an integer"),
    (dict(params={"depth": np.nan}), "params['depth']: expected a finite number"),
    (dict(params={"tags": {1, 2}}), "params['tags']: expected JSON-able values"),
    (dict(params={1: 2}), "params: expected string keys"),
    (dict(solver=[1, 2]), "solver: expected a dict"),
    (dict(key=""), "Example.key: expected a non-empty string"),
    (dict(key="a\nb"), "printable"),
    (dict(object="a/b"), "object: expected a name without '/'"),
    (dict(site=np.array(["a"] * 40)), "site: expected a real numeric array"),
    (dict(site=np.zeros(40, complex)), "site: expected a real numeric array"),
])
def test_bad_example_fields(build, changes, pattern):
    if pattern is None:
        _ex(build, **changes)
        return
    with pytest.raises(RecordError) as info:
        _ex(build, **changes)
    msg = str(info.value)
    assert pattern in msg, msg
    if "key" not in changes:
        assert repr(build.make_example(0).key) in msg, msg  # names the example


def test_failed_example_needs_no_stamp_but_no_mask_alone(build):
    ex = build.make_example(0, status="failed")
    assert ex.stamp is None
    with pytest.raises(RecordError, match="mask/stamp_radius: expected None without a stamp"):
        dataclasses.replace(ex, mask=np.ones((4, 4), bool))


def test_records_are_read_only_copies(build):
    site = np.zeros(40)
    ex = _ex(build, site=site)
    site[0] = 1.0
    assert ex.site[0] == 0.0
    with pytest.raises(ValueError):
        ex.site[0] = 2.0


@pytest.mark.parametrize("changes,pattern", [
    (dict(surface_triangles=[[0, 1, 20]]), "surface_triangles: expected indices < 20, got 20"),
    (dict(surface_triangles=[[0, 1, -1]]), "expected indices >= 0"),
    (dict(surface_triangles=np.zeros((2, 3))), "surface_triangles: expected an integer array"),
    (dict(volumes=-np.ones(40)), "volumes: expected values >= 0"),
    (dict(volumes=np.ones(39)), "volumes: expected an array of shape (40,), got shape (39,)"),
    (dict(points=np.full((40, 3), np.nan)), "points: expected finite"),
    (dict(surface_vertices=np.arange(20) + 21), "surface_vertices: expected indices < 40"),
    (dict(labels=np.zeros(20)), "labels: expected an integer array"),
    (dict(labels=np.zeros(19, int)), "labels: expected an array of shape (20,)"),
    (dict(acquisition_vertices=[3, 25]), "acquisition_vertices: expected indices < 20"),
    (dict(site_vectors=np.zeros((19, 40))), "site_vectors: expected an array of shape (20, N)"),
    (dict(name="a/b"), "ObjectRecord.name"),
])
def test_bad_object_fields(build, changes, pattern):
    with pytest.raises(RecordError) as info:
        build.make_object(**changes)
    assert pattern in str(info.value), str(info.value)


# ------------------------------------------------------------------ writes


def test_rejected_writes_change_nothing_on_disk(good_db, build):
    before = digest(good_db)
    with ExampleDatabase.open(good_db, "a") as db:
        with pytest.raises(TypeError, match="expected an Example, got dict"):
            db.add_example({"key": "x"})
        with pytest.raises(DatabaseError, match="already stored"):
            db.add_example(build.make_example(0))
        with pytest.raises(RecordError, match="expected a numeric or bool array, got dtype object"):
            db.write_model({"bad": np.array([object()])}, {})
        with pytest.raises(RecordError, match="without '/'"):
            db.write_model({"a/b": np.zeros(2)}, {})
        with pytest.raises(RecordError, match=r"write_model attrs\['x'\]"):
            db.write_model({}, {"x": object()})
        with pytest.raises(DatabaseError, match="already stored with other content"):
            db.write_object(build.make_object(seed=1))
        db.write_object(build.make_object())  # identical: no-op
        with pytest.raises(KeyError, match="no example 'absent'"):
            db.example("absent")
        with pytest.raises(KeyError, match="stored objects: \\['pillow'\\]"):
            db.object("cube")
    assert digest(good_db) == before
    assert sorted(p.name for p in good_db.parent.iterdir()) == ["good.h5"]


def test_create_refuses_to_overwrite_and_needs_the_folder(good_db, tmp_path):
    before = digest(good_db)
    with pytest.raises(FileExistsError, match="already exists; open it with"):
        ExampleDatabase.create(good_db)
    assert digest(good_db) == before
    with pytest.raises(FileNotFoundError, match="does not exist"):
        ExampleDatabase.create(tmp_path / "no" / "such" / "x.h5")
    with pytest.raises(RecordError, match="versions: expected a dict of package name to version string"):
        ExampleDatabase.create(tmp_path / "v.h5", versions={"dolfinx": 11})
    with pytest.raises(RecordError, match=r"scene\['x'\]: expected a finite number"):
        ExampleDatabase.create(tmp_path / "s.h5", scene={"x": float("nan")})
    assert not (tmp_path / "v.h5").exists() and not (tmp_path / "s.h5").exists()
    with ExampleDatabase.create(good_db, overwrite=True) as db:
        assert len(db) == 0


def test_mode_is_checked(good_db):
    with pytest.raises(ValueError, match="mode: expected 'r' or 'a', got 'w'"):
        ExampleDatabase.open(good_db, "w")
