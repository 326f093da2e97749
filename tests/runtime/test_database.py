"""Fitting a database, storing the model in it, loading it back (Enricher.load)."""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.database import ExampleDatabase
from ddenrich.runtime import (
    EmptyExampleSetError,
    Enricher,
    ExampleSet,
    KernelWidths,
    NotFittedError,
    StaleModelError,
)


@pytest.fixture
def db_path(tmp_path, syn, slab, slab_examples):
    ex, extra = slab_examples
    return syn.make_database(tmp_path / "slab.h5", slab, ex, extra, failed=2)


def test_example_set_from_database(db_path, slab_examples):
    ex, _ = slab_examples
    got = ExampleSet.from_database(db_path)
    assert got.n == ex.n and got.h == ex.h and got.stamp_radius == ex.stamp_radius
    order = np.argsort([f"slab/p{i // 3:02d}/press/l{i % 3}" for i in range(ex.n)])
    np.testing.assert_array_equal(got.site, ex.site[order])
    np.testing.assert_array_equal(got.stamps, ex.stamps[order])
    assert got.descriptor["cutoff"] == 5.0


def test_save_writes_the_fitted_model_and_load_reads_it(db_path, slab_examples, slab):
    kw = KernelWidths(grid=5, metric="ncc+magnitude", top_k=6).fit(db_path)
    with ExampleDatabase.open(db_path) as db:
        assert db.read_model() is None  # fit learns, it does not write
    assert kw.save(db_path) is kw
    with ExampleDatabase.open(db_path) as db:
        arrays, attrs = db.read_model()
        info = db.model_info()
    assert attrs["sigma_rho"] == kw.sigma_rho_ and attrs["metric"] == "ncc+magnitude" and attrs["top_k"] == 6
    np.testing.assert_array_equal(arrays["loo_errors"], kw.loo_errors_)
    np.testing.assert_array_equal(arrays["grid_u"], kw.grid_u_)
    assert info["n_examples"] == kw.n_examples_ and not info["stale"]
    en = Enricher.load(db_path)
    assert en.sigma_rho == kw.sigma_rho_ and en.n_examples == kw.n_examples_ and en.metric == "ncc+magnitude"
    ex = ExampleSet.from_database(db_path)
    s, d = ex.site[3], ex.deformation[3]
    np.testing.assert_array_equal(en.weights(s, d), kw.model_.weights(s, d))
    b = en.bind(slab.points, slab.volumes, slab.surface_points, slab.surface_normals, slab.surface_triangles)
    assert b.h == slab.h


def test_load_without_a_model_or_with_a_stale_one(db_path, syn, slab_examples):
    with pytest.raises(NotFittedError, match="holds no fitted model; run `ddenrich fit"):
        Enricher.load(db_path)
    KernelWidths(grid=3).fit(db_path).save(db_path)
    ex, extra = slab_examples
    with ExampleDatabase.open(db_path, "a") as db:
        e = db.example(db.select("ok")[0])
        import dataclasses

        db.add_example(dataclasses.replace(e, key="slab/extra/press/l0"))
    with pytest.raises(StaleModelError, match="rerun `ddenrich fit`"):
        Enricher.load(db_path)
    assert Enricher.load(db_path, allow_stale=True).n_examples == ex.n


def test_fit_of_an_empty_database_is_a_clear_error(tmp_path):
    path = tmp_path / "empty.h5"
    ExampleDatabase.create(path, fsync=False).close()
    with pytest.raises(EmptyExampleSetError, match=r"expected at least one usable example.*0 stored"):
        KernelWidths().fit(path)
    with ExampleDatabase.open(path) as db:
        assert db.read_model() is None  # nothing written


def test_fit_of_only_failed_examples_says_so(tmp_path, syn, slab, slab_examples):
    ex, extra = slab_examples
    path = syn.make_database(tmp_path / "f.h5", slab, ex.subset(slice(0, 1)), extra[:1], failed=3)
    with pytest.raises(EmptyExampleSetError, match="at least 2 examples, got 1"):
        KernelWidths().fit(path)
    with ExampleDatabase.open(path, "a") as db:
        for key in db.select("ok"):
            e = db.example(key)
        import dataclasses

        db.add_example(dataclasses.replace(e, status="failed", stamp=None, mask=None, stamp_radius=None,
                                           deformation=None, diagnostics={"reason": "test"}), replace=True)
    with pytest.raises(EmptyExampleSetError, match=r"got none \(4 stored, 4 failed"):
        KernelWidths().fit(path)


def test_load_of_missing_or_foreign_files(tmp_path):
    with pytest.raises(FileNotFoundError):
        Enricher.load(tmp_path / "nope.h5")
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5 at all")
    with pytest.raises(ValueError):
        Enricher.load(bad)


# -- fit learns, save stores -------------------------------------------------------------


def _sha(path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_fit_writes_nothing_to_a_path_or_an_open_database(db_path):
    before = _sha(db_path)
    KernelWidths(grid=3).fit(db_path)
    assert _sha(db_path) == before
    with ExampleDatabase.open(db_path, "a") as db:
        KernelWidths(grid=3).fit(db)
        assert db.read_model() is None


def test_save_before_fit_is_a_clear_error(db_path):
    with pytest.raises(NotFittedError, match="not fitted yet"):
        KernelWidths().save(db_path)


def test_deprecated_write_true_fits_and_saves_like_fit_then_save(tmp_path, db_path):
    import shutil

    other = tmp_path / "other.h5"
    shutil.copy2(db_path, other)
    with pytest.warns(DeprecationWarning, match=r"fit\(write=\.\.\.\) is deprecated.*save\(database\)"):
        old = KernelWidths(grid=4).fit(db_path, write=True)
    new = KernelWidths(grid=4).fit(other).save(other)
    with ExampleDatabase.open(db_path) as a, ExampleDatabase.open(other) as b:
        (arrays_a, attrs_a), (arrays_b, attrs_b) = a.read_model(), b.read_model()
        assert not a.model_info()["stale"]
    assert attrs_a["sigma_rho"] == old.sigma_rho_ == new.sigma_rho_ == attrs_b["sigma_rho"]
    assert arrays_a.keys() == arrays_b.keys()
    for name in arrays_a:
        np.testing.assert_array_equal(arrays_a[name], arrays_b[name])
    with pytest.warns(DeprecationWarning):
        KernelWidths(grid=3).fit(other, write=False)


def test_save_refuses_a_database_whose_examples_changed_since_fit(db_path):
    import dataclasses

    kw = KernelWidths(grid=3).fit(db_path)
    with ExampleDatabase.open(db_path, "a") as db:
        e = db.example(db.select("ok")[0])
        db.add_example(dataclasses.replace(e, key="slab/extra/press/l0"))
    before = _sha(db_path)
    with pytest.raises(StaleModelError,
                       match=r"expected the 12 'ok' examples the model was fitted to, got 13 "
                                              r"\(1 not fitted, 0 gone\); fit it again"):
        kw.save(db_path)
    assert _sha(db_path) == before
    kw.fit(db_path).save(db_path)  # fitted again: saved
    with ExampleDatabase.open(db_path) as db:
        assert db.model_info()["n_examples"] == 13 and not db.model_info()["stale"]


def test_save_of_an_example_set_fit_needs_the_same_examples(db_path):
    full = KernelWidths(grid=3).fit(ExampleSet.from_database(db_path))
    part = KernelWidths(grid=3).fit(ExampleSet.from_database(db_path).subset(slice(0, 6)))
    with pytest.raises(StaleModelError, match="got 12 \\(6 not fitted, 0 gone\\)"):
        part.save(db_path)
    full.save(db_path)
    assert Enricher.load(db_path).n_examples == 12
