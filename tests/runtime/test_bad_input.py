"""The runtime's bad-input catalogue (issue 7): each bad input gives a specific error that
names the argument, what was expected and what was given, and changes nothing on disk."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from ddenrich.runtime import BlendModel, EmptyExampleSetError, Enricher, ExampleSet, KernelWidths


@pytest.fixture(scope="module")
def enricher(slab_examples):
    ex, _ = slab_examples
    return Enricher(BlendModel.fit(ex, 0.05, 0.3, top_k=4))


S40, D36 = np.zeros(40), np.ones(36)

WEIGHTS_CASES = {
    "site NaN": (np.r_[np.nan, np.zeros(39)], D36, ValueError, "site: expected finite values, got 1 NaN"),
    "site inf": (np.r_[np.inf, np.zeros(39)], D36, ValueError, "site: expected finite values"),
    "deformation NaN": (S40, np.r_[D36[:-1], np.nan], ValueError, "deformation: expected finite values"),
    "site too short": (np.zeros(39), D36, ValueError, r"site: expected an array of shape \(\.\.\., 40\), got shape \(39,\)"),
    "deformation too long": (S40, np.ones(37), ValueError, r"deformation: expected an array of shape \(\.\.\., 36\), got shape \(37,\)"),
    "scalar site": (1.0, D36, ValueError, r"site: expected an array of shape \(\.\.\., 40\), got shape \(\)"),
    "batch mismatch": (np.zeros((3, 40)), np.ones((2, 36)), ValueError, "site, deformation: expected shapes"),
    "3-d batch": (np.zeros((2, 2, 40)), np.ones((2, 2, 36)), ValueError, "site, deformation: expected shapes"),
    "complex site": (S40.astype(complex), D36, TypeError, "site: expected a real numeric array, got dtype complex128"),
    "bool deformation": (S40, np.ones(36, bool), TypeError, "deformation: expected a real numeric array, got dtype bool"),
    "string site": (np.array(["a"] * 40), D36, TypeError, "site: expected a real numeric array, got dtype <U1"),
    "object site": (np.array([None] * 40, dtype=object), D36, TypeError, "site: expected a real numeric array, got dtype object"),
    "huge site": (np.full(40, 1e150), D36, ValueError, "site: expected descriptor components of magnitude below 1e\\+100"),
    "list of str": (["x"] * 40, D36, TypeError, "site: expected a real numeric array"),
}


@pytest.mark.parametrize("case", sorted(WEIGHTS_CASES))
def test_bad_weights_input(enricher, case):
    site, deformation, exc, match = WEIGHTS_CASES[case]
    with pytest.raises(exc, match=match):
        enricher.weights(site, deformation)


def test_integer_and_float32_queries_are_accepted(enricher):
    a = enricher.weights(np.zeros(40, np.int64), np.ones(36, np.int32))
    b = enricher.weights(np.zeros(40), np.ones(36))
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        ({"site_vectors": np.zeros((0, 40))}, EmptyExampleSetError, "site_vectors: expected at least one example, got 0"),
        ({"site_vectors": np.full((3, 40), np.nan)}, ValueError, "site_vectors: expected finite values"),
        ({"deformation_vectors": np.zeros((2, 36))}, ValueError, r"deformation_vectors: expected an array of shape \(3, N\)"),
        ({"deformation_vectors": np.zeros((3, 35))}, ValueError, "deformation_vectors: expected a deformation vector length"),
        ({"stamps": np.zeros((3, 4, 5, 3))}, ValueError, "stamps: expected an array of shape"),
        ({"stamps": np.zeros((3, 4, 4))}, ValueError, "stamps: expected an array of shape"),
        ({"masks": np.zeros((3, 4, 4), dtype=float) + 0.5}, TypeError, "masks: expected a bool array, got dtype float64"),
        ({"masks": np.ones((3, 5, 5), bool)}, ValueError, r"masks: expected an array of shape \(3, 4, 4\)"),
        ({"stamp_radius": 0.0}, ValueError, "stamp_radius: expected a finite number > 0, got 0.0"),
        ({"stamp_radius": "1"}, TypeError, "stamp_radius: expected a real number"),
        ({"keys": ["a"]}, ValueError, "keys: expected 3 keys, got 1"),
        ({"site_order": 2}, ValueError, "site_vectors: expected length 13 for site_order 2, got 40"),
    ],
)
def test_bad_example_arrays(kwargs, exc, match):
    args = {"site_vectors": np.zeros((3, 40)), "deformation_vectors": np.ones((3, 36)),
            "stamps": np.zeros((3, 4, 4, 3))}
    extra = {k: v for k, v in kwargs.items() if k not in args}
    args.update({k: v for k, v in kwargs.items() if k in args})
    with pytest.raises(exc, match=match):
        ExampleSet.from_arrays(args["site_vectors"], args["deformation_vectors"], args["stamps"], **extra)


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_fit_of_an_empty_database_changes_nothing(tmp_path):
    from ddenrich.database import ExampleDatabase

    path = tmp_path / "empty.h5"
    ExampleDatabase.create(path, fsync=False).close()
    before = _digest(path)
    with pytest.raises(EmptyExampleSetError, match=r"database .*empty\.h5.*expected at least one usable example.*got none"):
        KernelWidths().fit(path)
    assert _digest(path) == before


def test_fit_with_bad_settings_changes_nothing(tmp_path, syn, slab, slab_examples):
    ex, extra = slab_examples
    path = syn.make_database(tmp_path / "db.h5", slab, ex, extra)
    before = _digest(path)
    for kwargs in ({"grid": 0}, {"sigma_rho": (float("nan"), 1.0)}, {"metric": "euclid"}, {"top_k": -3}):
        with pytest.raises((ValueError, TypeError)):
            KernelWidths(**kwargs).fit(path)
    assert _digest(path) == before


def test_model_needs_h_to_bind(slab, slab_examples):
    from ddenrich.runtime import NotFittedError

    ex, _ = slab_examples
    no_h = ExampleSet.from_arrays(ex.site, ex.deformation, ex.stamps)
    with pytest.raises(NotFittedError, match="window h"):
        Enricher(BlendModel.fit(no_h, 0.1, 0.1)).bind(slab.points, slab.volumes, slab.surface_points,
                                                      slab.surface_normals)


def test_enricher_rejects_a_non_model():
    with pytest.raises(TypeError, match="model: expected a BlendModel, got dict"):
        Enricher({})
