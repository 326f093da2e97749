"""Property tests (hypothesis): finite outputs for random valid inputs, symmetry, invariance."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from ddenrich.runtime import BlendModel, Enricher, ExampleSet, SingularKernelError, loo_errors, sample_stamp
from ddenrich.runtime._kernel import ExampleKeys, log_weights, width_coefficient

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False, width=64)
sigmas = st.floats(1e-8, 1e8, allow_nan=False, allow_infinity=False)


@st.composite
def example_sets(draw, max_n=12):
    n = draw(st.integers(2, max_n))
    G = draw(st.integers(2, 5))
    site = draw(arrays(np.float64, (n, 4), elements=finite))
    de = draw(arrays(np.float64, (n, 9), elements=finite))
    zero = draw(st.lists(st.integers(0, n - 1), max_size=2))
    de[zero] = 0.0  # rest states
    stamps = draw(arrays(np.float64, (n, G, G, 3), elements=st.floats(-1, 1, width=64)))
    masks = draw(arrays(np.bool_, (n, G, G)))
    return ExampleSet.from_arrays(site, de, stamps, masks, stamp_radius=draw(st.floats(1e-3, 1e3)))


SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(ex=example_sets(), metric=st.sampled_from(["ncc", "ncc+magnitude"]))
def test_kernel_matrix_symmetric_unit_diagonal(ex, metric):
    drho2, du2 = ExampleKeys.build(ex.site, ex.deformation, metric).pairwise_sq_distances()
    for sr, su in ((1e-3, 1e-3), (1.0, 0.5), (1e6, 1e6)):
        phi = np.exp(log_weights(drho2, du2, width_coefficient(sr), width_coefficient(su)))
        np.testing.assert_array_equal(phi, phi.T)
        np.testing.assert_array_equal(np.diag(phi), 1.0)
        assert np.isfinite(phi).all() and (phi >= 0).all() and (phi <= 1).all()


@SETTINGS
@given(ex=example_sets(), sr=sigmas, su=sigmas, lam=st.sampled_from([0.0, 1e-10, 1e-6, 1.0]),
       blend=st.sampled_from(["rbf", "shepard"]), metric=st.sampled_from(["ncc", "ncc+magnitude"]),
       top_k=st.sampled_from([None, 1, 3]), q=st.data())
def test_weights_and_blend_finite_for_random_valid_inputs(ex, sr, su, lam, blend, metric, top_k, q):
    try:
        model = BlendModel.fit(ex, sr, su, blend=blend, metric=metric, regularization=lam, top_k=top_k)
    except SingularKernelError:
        assert blend == "rbf"
        return
    s = q.draw(arrays(np.float64, 4, elements=finite))
    d = q.draw(arrays(np.float64, 9, elements=finite))
    beta = Enricher(model).weights(s, d)
    assert beta.shape == (ex.n,) and np.isfinite(beta).all() and (beta >= 0).all()
    if blend == "shepard":
        assert beta.sum() == pytest.approx(1.0, abs=1e-12)
    else:
        assert (beta <= 1.0).all()
    stamp, coverage = model.blend_stamp(beta)
    assert np.isfinite(stamp).all() and stamp.shape == ex.stamps.shape[1:]
    assert np.isfinite(coverage).all() and coverage.min() >= 0 and coverage.max() <= 1


@SETTINGS
@given(ex=example_sets(max_n=8), blend=st.sampled_from(["rbf", "shepard"]), lam=st.sampled_from([0.0, 1e-8]),
       grid=st.lists(sigmas, min_size=1, max_size=3))
def test_loo_errors_never_nan(ex, blend, lam, grid):
    err = loo_errors(ex, grid, grid[::-1], blend=blend, regularization=lam)
    assert err.shape == (len(grid), len(grid)) and not np.isnan(err).any() and (err >= 0).all()


@SETTINGS
@given(st.data())
def test_sample_stamp_finite_for_any_finite_coordinates(data):
    G = data.draw(st.integers(2, 9))
    R = data.draw(st.floats(1e-6, 1e6))
    stamp = data.draw(arrays(np.float64, (G, G, 3), elements=finite))
    coords = data.draw(arrays(np.float64, (data.draw(st.integers(0, 20)), 2),
                              elements=st.floats(-1e300, 1e300, allow_nan=False, allow_infinity=False)))
    out = sample_stamp(stamp, R, coords)
    assert out.shape == (coords.shape[0], 3) and np.isfinite(out).all()
    assert np.abs(out).max(initial=0.0) <= np.abs(stamp).max() * (1 + 1e-12)  # convex combination


@pytest.fixture(scope="module")
def bound(slab, slab_examples):
    ex, _ = slab_examples
    return Enricher(BlendModel.fit(ex, 0.05, 0.5, metric="ncc+magnitude", top_k=4)).bind(
        slab.points, slab.volumes, slab.surface_points, slab.surface_normals, slab.surface_triangles)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(x=st.floats(0.0, 1.0), y=st.floats(0.0, 1.0), depth=st.floats(0.0, 0.05), width=st.floats(0.03, 0.3),
       drag=st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05)), angle=st.floats(0, 2 * np.pi),
       axis=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(0.1, 1)))
def test_enrich_finite_and_rigid_motion_covariant(bound, slab, syn, x, y, depth, width, drag, angle, axis):
    p = np.array([x, y, 0.0])
    u = syn.dent(slab.points, p, depth, width, drag)
    res = bound.enrich(p, u)
    assert np.isfinite(res.offsets).all() and np.isfinite(res.weights).all()
    assert res.rule in ("site", "deformation", "reference")
    # A rigid motion of the deformed state rotates the offsets (rotation="mls").
    a = np.asarray(axis) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    Q = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    X = slab.points
    moved = bound.enrich(p, (X + u) @ Q.T + np.array([0.3, -1.0, 2.0]) - X)
    scale = max(1e-12, np.abs(res.offsets).max())
    # (a frame-rule tie may flip under rounding; and a deformation below ~1e-6 of the rigid
    # motion is at the precision limit of removing that motion, ~1e-16 |x| / h relative)
    if res.rule == moved.rule and max(depth, *np.abs(drag)) > 1e-6:
        np.testing.assert_allclose(moved.offsets, res.offsets @ Q.T, rtol=0, atol=1e-6 * scale)
