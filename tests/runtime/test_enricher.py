"""bind / enrich on a tiny real object: reproduction, rotation, continuity, contacts, transfer."""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.runtime import BlendModel, ContactError, Enricher, sample_stamp


@pytest.fixture(scope="module")
def model(slab_examples):
    ex, _ = slab_examples
    return BlendModel.fit(ex, 0.02, 0.3, metric="ncc+magnitude", regularization=0.0, top_k=None)


@pytest.fixture(scope="module")
def bound(model, slab):
    return Enricher(model).bind(slab.points, slab.volumes, slab.surface_points, slab.surface_normals,
                                slab.surface_triangles)


def _expected_offsets(slab, stamp, radius, p, B, R=np.eye(3)):
    local = (slab.surface_points - p) @ B
    keep = (np.abs(local) <= radius).all(axis=1) & (slab.surface_normals @ B[:, 2] > 1e-6)
    out = np.zeros_like(slab.surface_points)
    out[keep] = sample_stamp(stamp, radius, local[keep, :2]) @ (R @ B).T
    return out, keep


@pytest.mark.parametrize("rotation", ["none", "mls"])
def test_enrich_at_an_example_reproduces_its_stamp(model, slab, slab_examples, rotation):
    ex, extra = slab_examples
    b = Enricher(model).bind(slab.points, slab.volumes, slab.surface_points, slab.surface_normals,
                             slab.surface_triangles, rotation=rotation)
    for i in range(ex.n):
        p, u, B = extra[i]
        res = b.enrich(p, u)
        np.testing.assert_allclose(res.frame, B, atol=1e-12)
        R = res.rotation if rotation == "mls" else np.eye(3)
        expect, keep = _expected_offsets(slab, ex.stamps[i], ex.stamp_radius, p, B, R)
        np.testing.assert_allclose(res.offsets, expect, rtol=0, atol=1e-8 * np.abs(ex.stamps[i]).max())
        assert set(res.vertices) == set(np.flatnonzero(keep))
        np.testing.assert_allclose(Enricher(model).interpolating_weights(res.site, res.deformation),
                                   np.eye(ex.n)[i], atol=1e-8)
        if rotation == "none":
            np.testing.assert_array_equal(res.rotation, np.eye(3))


def test_fast_path_equals_the_descriptor_functions(model, slab, slab_examples, bound, syn, rng):
    ex, extra = slab_examples
    ref = Enricher(model).bind(slab.points, slab.volumes, slab.surface_points, slab.surface_normals,
                               slab.surface_triangles, fast=False)
    for _ in range(8):
        p = np.array([rng.uniform(0.15, 0.85), rng.uniform(0.15, 0.85), 0.0])
        u = syn.dent(slab.points, p, rng.uniform(0.005, 0.03), rng.uniform(0.06, 0.14),
                     rng.uniform(-0.02, 0.02, size=2))
        a, b = bound.enrich(p, u), ref.enrich(p, u)
        assert a.rule == b.rule
        np.testing.assert_allclose(a.frame, b.frame, atol=1e-11)
        np.testing.assert_allclose(a.offsets, b.offsets, rtol=0, atol=1e-10 * max(1e-30,
                                                                                  np.abs(b.offsets).max()))


def test_rigidly_rotated_state_gives_rotated_offsets(bound, slab, slab_examples, rng):
    """x + u'(x) = Q (x + u(x)) + c: the descriptors are invariant, the offsets turn by Q."""
    ex, extra = slab_examples
    p, u, _ = extra[4]
    Q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    Q *= np.sign(np.linalg.det(Q))
    c = rng.normal(size=3)
    X = slab.points
    u_rot = (X + u) @ Q.T + c - X
    a, b = bound.enrich(p, u), bound.enrich(p, u_rot)
    np.testing.assert_allclose(b.weights, a.weights, atol=1e-9)
    np.testing.assert_allclose(b.frame, a.frame, atol=1e-9)
    np.testing.assert_allclose(b.rotation, Q @ a.rotation, atol=1e-9)
    np.testing.assert_allclose(b.offsets, a.offsets @ Q.T, rtol=0, atol=1e-9 * np.abs(a.offsets).max())
    assert np.abs(a.offsets).max() > 0
    # The paper's e = B Psi (rotation="none") leaves them in the rest orientation instead.
    none = Enricher(bound.model).bind(slab.points, slab.volumes, slab.surface_points, slab.surface_normals,
                                      slab.surface_triangles, rotation="none")
    np.testing.assert_allclose(none.enrich(p, u_rot).offsets, none.enrich(p, u).offsets,
                               atol=1e-9 * np.abs(a.offsets).max())


def test_sliding_contact_changes_offsets_continuously(slab, slab_examples, syn):
    """A contact (and its dent) sliding across triangles: the offsets change in proportion
    to the step, without jumps (halving the step halves the largest change)."""
    ex, _ = slab_examples
    model = BlendModel.fit(ex, 0.05, 0.5, metric="ncc+magnitude", regularization=1e-8, top_k=None)
    b = Enricher(model).bind(slab.points, slab.volumes, slab.surface_points, slab.surface_normals,
                             slab.surface_triangles)

    def jumps(n):
        t = np.linspace(0.0, 1.0, n)
        start, end = np.array([0.12, 0.31, 0.0]), np.array([0.16, 0.62, 0.0])
        prev, out, rules = None, [], set()
        for s in t:
            p = start + s * (end - start)
            r = b.enrich(p, syn.dent(slab.points, p, 0.02, 0.1, (0.012, 0.0)))
            rules.add(r.rule)
            if prev is not None:
                out.append(np.abs(r.offsets - prev).max())
            prev = r.offsets
        return np.array(out), rules

    coarse, rules = jumps(41)
    fine, _ = jumps(81)
    assert len(rules) == 1  # no frame-rule switch on this path (that would be a tie by construction)
    assert rules == {"site"}
    assert fine.max() < 0.65 * coarse.max()
    # no isolated spike: every change is comparable to its neighbours' (a jump would stand out)
    spike = coarse[1:-1] / (0.5 * (coarse[:-2] + coarse[2:]))
    assert spike.max() < 2.0, spike.max()


def test_several_contacts_sum_their_stamps(bound, slab, syn):
    p1, p2 = np.array([0.3, 0.3, 0.0]), np.array([0.7, 0.65, 0.0])
    u = syn.dent(slab.points, p1, 0.02, 0.08) + syn.dent(slab.points, p2, 0.025, 0.1, (0.01, 0.0))
    both = bound.enrich(np.stack([p1, p2]), u)
    one, two = bound.enrich(p1, u), bound.enrich(p2, u)
    np.testing.assert_allclose(both.offsets, one.offsets + two.offsets, rtol=0, atol=1e-15)
    assert both.weights.shape == (2, bound.model.n) and both.frame.shape == (2, 3, 3)
    np.testing.assert_array_equal(both.weights[1], two.weights)
    assert both.rule == (one.rule, two.rule)
    np.testing.assert_array_equal(both.contact_vertex, [one.contact_vertex, two.contact_vertex])
    assert set(both.vertices) == set(one.vertices) | set(two.vertices)


def test_transfer_to_another_object(model, syn):
    """Examples from the slab, bound to a larger, finer slab elsewhere in space."""
    other = syn.slab(size=(1.6, 1.2, 0.5), divisions=(20, 15, 6), origin=(5.0, -2.0, 1.0))
    b = Enricher(model).bind(other.points, other.volumes, other.surface_points, other.surface_normals,
                             other.surface_triangles)
    p = np.array([5.8, -1.4, 1.0])
    res = b.enrich(p, syn.dent(other.points, p, 0.02, 0.08))
    assert res.offsets.shape == (other.surface_points.shape[0], 3)
    assert np.isfinite(res.offsets).all() and np.abs(res.offsets).max() > 0
    assert res.weights.shape == (model.n,)


def test_without_triangles_the_nearest_vertex_is_used(model, slab, slab_examples):
    ex, extra = slab_examples
    b = Enricher(model).bind(slab.points, slab.volumes, slab.surface_points, slab.surface_normals)
    p, u, B = extra[0]
    res = b.enrich(p, u)
    np.testing.assert_allclose(res.frame, B, atol=1e-12)
    assert np.allclose(slab.surface_points[res.contact_vertex], p)
    with pytest.raises(ContactError, match="contact_point"):
        b.enrich(p + np.array([0, 0, 0.5]), u)


def test_float32_inputs(bound, slab_examples):
    ex, extra = slab_examples
    p, u, _ = extra[5]
    a = bound.enrich(p, u)
    b = bound.enrich(p.astype(np.float32), u.astype(np.float32))
    np.testing.assert_allclose(b.offsets, a.offsets, rtol=0, atol=1e-4 * np.abs(a.offsets).max())


@pytest.mark.parametrize(
    "contact, disp, exc, match",
    [
        ("nan", None, ValueError, "contact_point: expected finite"),
        ((0.5, 0.5), None, ValueError, r"contact_point: expected an array of shape \(\.\.\., 3\)"),
        (np.zeros((2, 2, 3)), None, ValueError, "contact_point: expected shape"),
        ((0.5, 0.5, 3.0), None, ContactError, "contact_point: expected a point on the bound surface"),
        ("text", None, TypeError, "contact_point: expected a real numeric array"),
        (None, "short", ValueError, r"displacement: expected an array of shape \(\d+, 3\)"),
        (None, "nan", ValueError, r"displacement: expected finite values.*displacement\[\d+\]"),
        (None, "complex", TypeError, "displacement: expected a real numeric array"),
    ],
)
def test_bad_enrich_input_names_the_argument(bound, slab, contact, disp, exc, match):
    p = np.array([0.5, 0.5, 0.0])
    u = np.zeros_like(slab.points)
    if isinstance(contact, str):
        p = np.array([np.nan, 0.5, 0.0]) if contact == "nan" else np.array(["a", "b", "c"])
    elif contact is not None:
        p = np.asarray(contact, dtype=float)
    if disp == "short":
        u = u[:-1]
    elif disp == "nan":
        u = u.copy()
        u[np.argmin(((slab.points - p) ** 2).sum(1))] = np.nan
    elif disp == "complex":
        u = u.astype(complex)
    with pytest.raises(exc, match=match):
        bound.enrich(p, u)


@pytest.mark.parametrize(
    "which, value, exc, match",
    [
        ("points", np.zeros((5, 2)), ValueError, "points: expected an array of shape"),
        ("volumes", -np.ones(1350), ValueError, "volumes: expected non-negative"),
        ("volumes", np.ones(7), ValueError, r"volumes: expected an array of shape \(1350,\)"),
        ("surface_normals", "zero", ValueError, "surface_normals: expected non-zero normals"),
        ("surface_triangles", np.array([[0, 1, 99999]]), ValueError, "surface_triangles: expected indices"),
        ("surface_triangles", np.zeros((3, 3)), TypeError, "surface_triangles: expected an integer array"),
        ("rotation", "euler", ValueError, "rotation: expected one of"),
    ],
)
def test_bad_bind_input_names_the_argument(model, slab, which, value, exc, match):
    kw = dict(points=slab.points, volumes=slab.volumes, surface_points=slab.surface_points,
              surface_normals=slab.surface_normals, surface_triangles=slab.surface_triangles)
    if which == "rotation":
        with pytest.raises(exc, match=match):
            Enricher(model).bind(**kw, rotation=value)
        return
    if isinstance(value, str):
        value = slab.surface_normals.copy()
        value[3] = 0.0
    kw[which] = value
    with pytest.raises(exc, match=match):
        Enricher(model).bind(**kw)


def test_partial_masks_use_the_mask_aware_lookup(slab, slab_examples):
    """Stamps covering only phi <= R/4: at an example's own state the offsets are the
    example's stamp looked up mask-aware (renormalised next to the coverage edge)."""
    from ddenrich.runtime import ExampleSet, stamp_coordinates

    ex, extra = slab_examples
    phi = stamp_coordinates(ex.stamp_radius, ex.resolution)
    half = np.broadcast_to((phi <= ex.stamp_radius / 4)[:, None], ex.masks.shape[1:])
    masks = np.broadcast_to(half, ex.masks.shape).copy()
    exm = ExampleSet.from_arrays(ex.site, ex.deformation, ex.stamps, masks, stamp_radius=ex.stamp_radius,
                                 h=ex.h)
    model = BlendModel.fit(exm, 0.02, 0.3, metric="ncc+magnitude", regularization=0.0, top_k=None)
    b = Enricher(model).bind(slab.points, slab.volumes, slab.surface_points, slab.surface_normals,
                             slab.surface_triangles, rotation="none")
    p, u, B = extra[4]
    res = b.enrich(p, u)
    local = (slab.surface_points - p) @ B
    keep = (np.abs(local) <= ex.stamp_radius).all(axis=1) & (slab.surface_normals @ B[:, 2] > 1e-6)
    expect = np.zeros_like(res.offsets)
    expect[keep] = sample_stamp(exm.stamps[4], ex.stamp_radius, local[keep, :2], mask=half) @ B.T
    np.testing.assert_allclose(res.offsets, expect, rtol=0, atol=1e-8 * np.abs(ex.stamps[4]).max())
    plain = np.zeros_like(res.offsets)
    plain[keep] = sample_stamp(exm.stamps[4], ex.stamp_radius, local[keep, :2]) @ B.T
    assert np.abs(plain - expect).max() > 1e-3 * np.abs(expect).max()  # the renormalisation mattered


def test_own_detail_is_reproduced_with_mls_rotation_under_the_stamp_convention(slab, slab_examples, syn):
    """Stamps store B_i^T R_i^T d_i (R_i: the MLS rotation of the example's coarse state at
    p_i; docs/INTERFACES.md "Stamps", acquisition/pipeline/run.py): enriching the example's own
    state with rotation="mls" gives back d_i itself, also when R_i is far from I. The stamp
    is written here as the pipeline does, with ``make_stamp(..., d @ R_i, ...)``; d_i is linear
    in x, so rasterisation and bilinear lookup are exact. With the older B_i^T d_i the
    offsets would be R_i d_i."""
    from ddenrich.acquisition.sites.stamps import make_stamp
    from ddenrich.descriptors import deformation_descriptor, site_descriptor, stamping_frame
    from ddenrich.runtime import ExampleSet

    ex, extra = slab_examples
    X = slab.points
    p = np.array([7 / 14, 7 / 14, 0.0])  # the face centre: the stamp square lies on the top face
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    Q = np.eye(3) + np.sin(0.5) * K + (1 - np.cos(0.5)) * K @ K  # 0.5 rad
    u0 = syn.dent(X, p, 0.02, 0.09, (0.01, 0.004))
    u = (X + u0) @ Q.T + np.array([0.2, -0.1, 0.05]) - X  # the dented state, rigidly moved
    site = site_descriptor(X, slab.volumes, p, slab.h)
    mu = deformation_descriptor(X, slab.volumes, u, p, slab.h)
    R_i = mu.R
    angle = np.arccos(np.clip((np.trace(R_i) - 1) / 2, -1, 1))
    assert angle > 0.4  # non-trivial
    B = stamping_frame([0.0, 0.0, 1.0], site, mu)
    A = np.array([[0.01, -0.02, 0.005], [0.015, 0.004, -0.01], [-0.008, 0.012, 0.02]])
    d = np.array([0.003, -0.002, 0.004]) + (slab.surface_points - p) @ A.T  # detail, world components
    R, G = ex.stamp_radius, ex.resolution
    stamp, mask = make_stamp(slab.surface_points, slab.surface_triangles, slab.surface_normals, d @ R_i, p, B,
                             R, G, 0.0)
    assert mask.all()
    own = ExampleSet.from_arrays(np.vstack([ex.site, site.in_frame(B).vector]),
                                 np.vstack([ex.deformation, mu.in_frame(B).vector]),
                                 np.concatenate([ex.stamps, stamp[None]]), stamp_radius=R, h=slab.h)
    model = BlendModel.fit(own, 0.02, 0.3, metric="ncc+magnitude", regularization=0.0, top_k=None)
    bound = Enricher(model).bind(X, slab.volumes, slab.surface_points, slab.surface_normals,
                                 slab.surface_triangles, rotation="mls")
    res = bound.enrich(p, u)
    np.testing.assert_allclose(res.frame, B, atol=1e-12)
    np.testing.assert_allclose(res.rotation, R_i, atol=1e-12)
    local = (slab.surface_points - p) @ B
    keep = (np.abs(local) <= R).all(axis=1) & (slab.surface_normals @ B[:, 2] > 1e-6)
    assert keep.sum() > 20 and set(res.vertices) == set(np.flatnonzero(keep))
    np.testing.assert_allclose(res.offsets[keep], d[keep], rtol=0, atol=1e-8 * np.abs(d).max())
    assert np.abs(res.offsets[~keep]).max() == 0.0
    # the older convention (B^T d, no R_i^T) gives R_i d instead
    old_stamp, _ = make_stamp(slab.surface_points, slab.surface_triangles, slab.surface_normals, d, p, B, R,
                              G, 0.0)
    old = ExampleSet.from_arrays(own.site, own.deformation, np.concatenate([ex.stamps, old_stamp[None]]),
                                 stamp_radius=R, h=slab.h)
    old_bound = Enricher(BlendModel.fit(old, 0.02, 0.3, metric="ncc+magnitude", regularization=0.0,
                                        top_k=None)).bind(X, slab.volumes, slab.surface_points,
                                                          slab.surface_normals, slab.surface_triangles,
                                                          rotation="mls")
    got = old_bound.enrich(p, u).offsets[keep]
    np.testing.assert_allclose(got, d[keep] @ R_i.T, rtol=0, atol=1e-8 * np.abs(d).max())
    assert np.abs(got - d[keep]).max() > 0.2 * np.abs(d).max()
