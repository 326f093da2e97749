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
    "site too short": (np.zeros(39), D36, ValueError,
                       r"site: expected an array of shape \(\.\.\., 40\), got shape \(39,\)"),
    "deformation too long": (S40, np.ones(37), ValueError,
                             r"deformation: expected an array of shape \(\.\.\., 36\), got shape \(37,\)"),
    "scalar site": (1.0, D36, ValueError, r"site: expected an array of shape \(\.\.\., 40\), got shape \(\)"),
    "batch mismatch": (np.zeros((3, 40)), np.ones((2, 36)), ValueError, "site, deformation: expected shapes"),
    "3-d batch": (np.zeros((2, 2, 40)), np.ones((2, 2, 36)), ValueError,
                  "site, deformation: expected shapes"),
    "complex site": (S40.astype(complex), D36, TypeError,
                     "site: expected a real numeric array, got dtype complex128"),
    "bool deformation": (S40, np.ones(36, bool), TypeError,
                         "deformation: expected a real numeric array, got dtype bool"),
    "string site": (np.array(["a"] * 40), D36, TypeError,
                    "site: expected a real numeric array, got dtype <U1"),
    "object site": (np.array([None] * 40, dtype=object), D36, TypeError,
                    "site: expected a real numeric array, got dtype object"),
    "huge site": (np.full(40, 1e150), D36, ValueError,
                  "site: expected descriptor components of magnitude below 1e\\+100"),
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
        ({"site_vectors": np.zeros((0, 40))}, EmptyExampleSetError,
         "site_vectors: expected at least one example, got 0"),
        ({"site_vectors": np.full((3, 40), np.nan)}, ValueError, "site_vectors: expected finite values"),
        ({"deformation_vectors": np.zeros((2, 36))}, ValueError,
         r"deformation_vectors: expected an array of shape \(3, N\)"),
        ({"deformation_vectors": np.zeros((3, 35))}, ValueError,
         "deformation_vectors: expected a deformation vector length"),
        ({"stamps": np.zeros((3, 4, 5, 3))}, ValueError, "stamps: expected an array of shape"),
        ({"stamps": np.zeros((3, 4, 4))}, ValueError, "stamps: expected an array of shape"),
        ({"masks": np.zeros((3, 4, 4), dtype=float) + 0.5}, TypeError,
         "masks: expected a bool array, got dtype float64"),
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
    with pytest.raises(EmptyExampleSetError,
                       match=r"database .*empty\.h5.*expected at least one usable example.*got none"):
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


# -- stored models (BlendModel.from_arrays -> runtime/_model_checks.py) ----------------------


@pytest.fixture(scope="module")
def stored(slab_examples):
    """A fitted model's stored form (arrays, attrs), as a database holds it."""
    ex, _ = slab_examples
    model = BlendModel.fit(ex, 0.05, 0.3, top_k=4)
    return model.to_arrays(), model.attrs()


def _edited(stored, **attrs):
    arrays, base = stored
    out = {**base, "descriptor": dict(base["descriptor"])}
    for key, value in attrs.items():
        if key.startswith("descriptor__"):
            out["descriptor"][key.removeprefix("descriptor__")] = value
        else:
            out[key] = value
    return dict(arrays), out


@pytest.mark.parametrize("attrs, match", [
    ({"sigma_rho": -1.0}, r"sigma_rho: expected a finite number > 0, got -1.0"),
    ({"sigma_u": float("inf")}, r"sigma_u: expected a finite number > 0, got inf"),
    ({"sigma_rho": "0.1"}, r"sigma_rho: expected a real number, got '0.1'"),
    ({"stamp_radius": 0.0}, r"stamp_radius: expected a finite number > 0, got 0.0"),
    ({"regularization": -1.0}, r"regularization: expected a finite number >= 0"),
    ({"h": 0.0}, r"h: expected a finite number > 0"),
    ({"top_k": 0}, r"top_k: expected none or an integer >= 1, got 0"),
    ({"top_k": 2.5}, r"top_k: expected none or an integer >= 1, got 2.5"),
    ({"site_order": -1}, r"site_order: expected an integer in 0..6, got -1"),
    ({"deformation_order": 3}, r"array 'deformation': expected shape \(\d+, 117\)"),
    ({"site_order": 2}, r"array 'site': expected shape \(\d+, 13\)"),
    ({"resolution": 5}, r"resolution: expected the coefficient stamps' grid G = \d+, got 5"),
    ({"example_keys": ["a"]}, r"example_keys: expected a list of \d+ strings"),
    ({"descriptor__taper": 2.0}, r"descriptor.taper: expected a number in \[0, 1\], got 2.0"),
    ({"descriptor__frame_threshold": -0.1}, r"descriptor.frame_threshold: expected a number in \[0, 1\]"),
    ({"descriptor__normalization": "none"},
     r"descriptor.normalization: expected one of \['quadrature', 'paper'\]"),
    ({"descriptor__stamp_kind": "fine"},
     r"descriptor.stamp_kind: a model of 'fine' stamps needs the array 'unity'"),
])
def test_a_stored_model_out_of_range_is_refused(stored, attrs, match):
    with pytest.raises(ValueError, match=rf"model: {match}.*; refit the model"):
        BlendModel.from_arrays(*_edited(stored, **attrs))


def test_a_stored_model_of_wrong_shapes_is_refused(stored):
    arrays, attrs = stored
    n = arrays["site"].shape[0]
    for name, bad, match in (("site", arrays["site"][:, :-1], rf"array 'site': expected shape \({n}, 40\)"),
                             ("coefficients", arrays["coefficients"][:, :1, :1],
                              r"arrays disagree in shape: .* coefficients \(\d+, 1, 1, 3\)"),
                             ("masks", arrays["masks"][:, :-1],
                              r"arrays disagree in shape: .* masks \(\d+, 15, 16\)")):
        with pytest.raises(ValueError, match=match):
            BlendModel.from_arrays({**arrays, name: bad}, attrs)
    one = {**arrays, "coefficients": arrays["coefficients"][:, :1, :1], "masks": arrays["masks"][:, :1, :1]}
    with pytest.raises(ValueError, match=r"array 'coefficients': expected shape \(N, G, G, 3\) with G >= 2"):
        BlendModel.from_arrays(one, attrs)
    with pytest.raises(ValueError, match=r"array 'site': expected shape \(N, D_rho\) with N >= 1"):
        BlendModel.from_arrays({**arrays, "site": arrays["site"][:0],
                                "deformation": arrays["deformation"][:0],
                                "coefficients": arrays["coefficients"][:0], "masks": arrays["masks"][:0]},
                               attrs)


def test_the_stored_model_itself_loads_to_the_same_weights(stored, enricher):
    """The control: an unedited model passes the checks and weighs as the fitted one."""
    model = BlendModel.from_arrays(*stored)
    site, deformation = np.zeros(40), np.ones(36)
    np.testing.assert_array_equal(model.query_weights(site, deformation), enricher.weights(site, deformation))


# -- bind and enrich against the object (runtime/_bound_checks.py) ---------------------------


def test_one_surface_vertex_off_the_material_is_named(enricher, slab):
    P = slab.surface_points.copy()
    P[7] += [0.0, 0.0, 100.0]
    assert slab.surface_points[7, 2] <= 0.0  # below the top face z = 0: its nearest point is straight below
    with pytest.raises(ValueError, match=rf"got 1 of \d+ vertices without material there: vertex 7 at .* is "
                                         rf"{P[7, 2]:.4g} from the nearest point"):
        enricher.bind(slab.points, slab.volumes, P, slab.surface_normals, slab.surface_triangles)


def test_a_rigid_translation_below_the_limit_changes_no_offset(enricher, slab, syn):
    """1000 x the object's size, far below the 1e6 limit: accepted, and (the descriptors see
    only the gradients) the offsets are those of the untranslated state."""
    bound = enricher.bind(slab.points, slab.volumes, slab.surface_points, slab.surface_normals,
                          slab.surface_triangles)
    p = np.array([5 / 14, 5 / 14, 0.0])
    u = syn.dent(slab.points, p, 0.02, 0.1)
    a = bound.enrich(p, u).offsets
    b = bound.enrich(p, u + 1000.0 * bound.size * np.array([1.0, -0.5, 0.25])).offsets
    assert np.abs(a).max() > 0
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-6 * np.abs(a).max())


def test_a_tool_at_the_radius_limit_is_accepted(enricher, slab, syn):
    """A sphere of 10 x the stamp radius resting on the top face: not a unit error; the
    enriched surface is pushed out of it."""
    bound = enricher.bind(slab.points, slab.volumes, slab.surface_points, slab.surface_normals,
                          slab.surface_triangles)
    p = np.array([5 / 14, 5 / 14, 0.0])
    radius = 10.0 * enricher.stamp_radius
    u = syn.dent(slab.points, p, 0.02, 0.1)
    res = bound.enrich(p, u, tool=(p + [0.0, 0.0, radius - 0.02], radius))
    assert np.isfinite(res.offsets).all() and res.penetration_after < 1e-12
    with pytest.raises(ValueError, match="tool radius: expected at most 10 x the model's stamp radius"):
        bound.enrich(p, u, tool=(p + [0.0, 0.0, 1.01 * radius - 0.02], 1.01 * radius))
