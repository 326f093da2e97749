"""Stamps of the fine displacement ("fine" stamp kind) and the tool's non-penetration.

A "fine" model stores the fine displacement; ``enrich`` subtracts the simulator's coarse
displacement under the taper and the interpolated mask share, so at an example's own
state the enriched surface is the fine one, and far from every example (RBF weights -> 0)
the enrichment vanishes instead of removing the coarse displacement. Checked with fields
linear on the surface (rasterisation and bilinear lookup exact) against the closed form.
"""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.runtime import BlendModel, Enricher, ExampleSet


def _fine_example(slab, syn, p, depth=0.02):
    """One example at p: a coarse dent and a fine field linear on the surface (world components)."""
    from ddenrich.descriptors import deformation_descriptor, site_descriptor, stamping_frame

    X = slab.points
    u = syn.dent(X, p, depth, 0.09, (0.005, 0.0))
    site = site_descriptor(X, slab.volumes, p, slab.h)
    mu = deformation_descriptor(X, slab.volumes, u, p, slab.h)
    B = stamping_frame([0.0, 0.0, 1.0], site, mu)
    A = np.array([[0.01, -0.02, 0.005], [0.015, 0.004, -0.01], [-0.008, 0.012, 0.02]])
    u_f = np.array([0.001, -0.002, -depth]) + (slab.surface_points - p) @ A.T
    return site.in_frame(B).vector, mu.in_frame(B).vector, B, mu.R, u, u_f


@pytest.fixture(scope="module")
def fine_model(slab, syn):
    from ddenrich.acquisition.sites.stamps import make_stamp

    R, G = 0.3, 16
    sites, defs, stamps, masks, states = [], [], [], [], []
    for p in ([5 / 14, 7 / 14, 0.0], [9 / 14, 7 / 14, 0.0]):
        p = np.array(p)
        s, d, B, Ri, u, u_f = _fine_example(slab, syn, p)
        st, mk = make_stamp(slab.surface_points, slab.surface_triangles, slab.surface_normals, u_f @ Ri, p, B,
                            R, G, 0.0)
        sites.append(s), defs.append(d), stamps.append(st), masks.append(mk), states.append((p, u, u_f, B))
    ex = ExampleSet.from_arrays(np.array(sites), np.array(defs), np.array(stamps), np.array(masks),
                                stamp_radius=R, h=slab.h, descriptor={"stamp_kind": "fine", "taper": 0.0})
    model = BlendModel.fit(ex, 0.02, 0.05, metric="ncc+magnitude", regularization=0.0, top_k=None)
    return model, states


def test_fine_model_folds_the_mask_share(fine_model):
    model, _ = fine_model
    assert "unity" in model.extra and model.extra["unity"].shape == model.masks.shape
    assert Enricher(model).stamp_kind == "fine"


def test_own_state_gives_the_fine_surface(fine_model, slab):
    """At an example's own coarse state: s + e = x + u_fine on the stamp (taper 0, full mask)."""
    model, states = fine_model
    bound = Enricher(model).bind(slab.points, slab.volumes, slab.surface_points, slab.surface_normals,
                                 slab.surface_triangles)
    p, u, u_f, B = states[0]
    u_s = u[slab.surface_vertices]
    res = bound.enrich(p, u, surface_displacement=u_s)
    local = (slab.surface_points - p) @ B
    keep = (np.abs(local) <= model.stamp_radius).all(axis=1) & (slab.surface_normals @ B[:, 2] > 1e-6)
    assert keep.sum() > 20
    np.testing.assert_allclose(u_s[keep] + res.offsets[keep], u_f[keep], atol=1e-8 * np.abs(u_f).max())
    # the surface vertices are bound points here: the coarse surface displacement is taken from them
    again = bound.enrich(p, u)
    np.testing.assert_allclose(again.offsets, res.offsets, atol=1e-15)


def test_far_from_every_example_the_fine_enrichment_vanishes(slab, syn, fine_model):
    """RBF weights underflow far from the keys: e -> 0 (the coarse surface stays), not -u_coarse."""
    model, states = fine_model
    narrow = BlendModel(model.keys, model.coefficients, model.masks, model.stamp_radius, 1e-9, 1e-9,
                        model.blend, model.regularization, model.top_k, model.example_keys, model.h,
                        model.site_order, model.deformation_order, model.descriptor, model.info, model.extra)
    bound = Enricher(narrow).bind(slab.points, slab.volumes, slab.surface_points, slab.surface_normals,
                                  slab.surface_triangles)
    p = np.array([7 / 14, 7 / 14, 0.0])
    u = syn.dent(slab.points, p, 0.05, 0.06)  # another site and another deformation
    res = bound.enrich(p, u)
    assert np.abs(res.weights).max() < 1e-300
    assert np.abs(res.offsets).max() == 0.0


def test_fine_model_needs_the_surface_displacement_of_a_foreign_surface(fine_model, slab, syn):
    from ddenrich.acquisition.sites.render import subdivide_surface

    model, states = fine_model
    render = subdivide_surface(slab.surface_points, slab.surface_triangles, slab.surface_normals, 1)
    bound = Enricher(model).bind(slab.points, slab.volumes, render.points, render.normals, render.triangles)
    p, u, _, _ = states[0]
    with pytest.raises(ValueError, match="surface_displacement"):
        bound.enrich(p, u)
    res = bound.enrich(p, u, surface_displacement=render.interpolate(u[slab.surface_vertices]))
    assert np.isfinite(res.offsets).all() and np.abs(res.offsets).max() > 0


def test_tool_keeps_the_enriched_surface_out_of_the_sphere(slab, slab_examples, syn):
    """With tool=(c, R) no enriched vertex ends inside the sphere; those outside are untouched."""
    ex, extra = slab_examples
    model = BlendModel.fit(ex, 0.05, 0.5, metric="ncc+magnitude")
    bound = Enricher(model).bind(slab.points, slab.volumes, slab.surface_points, slab.surface_normals,
                                 slab.surface_triangles)
    p, u, _ = extra[4]
    u_s = u[slab.surface_vertices]
    plain = bound.enrich(p, u, surface_displacement=u_s)
    y = slab.surface_points + u_s + plain.offsets
    k = int(np.argmin(np.linalg.norm(slab.surface_points - p, axis=1)))
    R = 0.1
    centre = y[k] + np.array([0.0, 0.0, R - 0.03])  # 3 cm deep into the enriched surface
    res = bound.enrich(p, u, surface_displacement=u_s, tool=(centre, R))
    moved = slab.surface_points + u_s + res.offsets
    dist = np.linalg.norm(moved - centre, axis=1)
    assert res.penetration_before == pytest.approx(0.03, rel=1e-9)
    assert res.penetration_after <= 1e-12
    assert dist.min() >= R - 1e-12
    outside = np.linalg.norm(y - centre, axis=1) >= R
    np.testing.assert_array_equal(res.offsets[outside], plain.offsets[outside])
    with pytest.raises(ValueError, match="tool radius"):
        bound.enrich(p, u, surface_displacement=u_s, tool=(centre, -1.0))
    with pytest.raises(ValueError, match="'centre' and 'radius'"):
        bound.enrich(p, u, surface_displacement=u_s, tool={"c": centre})
