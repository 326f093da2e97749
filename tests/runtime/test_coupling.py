"""The coarse couplings (ddenrich.runtime._coupling): the contract a simulator adopts.

Checked against closed forms (the Wendland kernel and its derivative, barycentric
coordinates reconstructing the point, the sphere's surface), continuity in the contact
point (a node enters the kernel with weight 0; the barycentric weights are continuous
across an edge), and the stored-scene round trip.
"""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.descriptors import boundary_surface
from ddenrich.descriptors.synthetic import box_tet_mesh
from ddenrich.runtime import CoarseSurface, Coupling, tool_motion
from ddenrich.runtime._coupling import coupling_from_scene, sphere_sweep, split_motion, wendland


@pytest.fixture(scope="module")
def top():
    """The free surface of a 1 x 1 x 0.4 box meshed 10 x 10 x 4 (top face z = 0)."""
    nodes, tets = box_tet_mesh(np.array([0.0, 0.0, -0.4]), np.array([1.0, 1.0, 0.0]), (10, 10, 4))
    s = boundary_surface(nodes, tets)
    return CoarseSurface(s.points, s.normals, s.triangles)


def test_wendland_is_the_closed_form_and_c2_at_the_support_edge():
    r = np.linspace(0.0, 1.2, 121)
    expected = np.where(r < 1, (1 - r) ** 4 * (4 * r + 1), 0.0)
    np.testing.assert_allclose(wendland(r), expected, atol=1e-15)
    assert wendland(np.array(0.0)) == 1.0
    h = 1e-4  # first derivative -20 r (1 - r)^3 -> 0 at r = 1, second -> 0 too
    d1 = (wendland(np.array(1 - h)) - wendland(np.array(1 - 2 * h))) / h
    assert abs(d1) < 1e-6


def test_motion_splits_into_depth_and_tangential_drag():
    n = np.array([0.0, 0.6, 0.8])
    drag = np.array([0.3, 0.0, 0.0])
    delta = tool_motion(n, 0.02, drag)
    depth, back = split_motion(delta, n)
    assert depth == pytest.approx(0.02)
    np.testing.assert_allclose(back, drag, atol=1e-15)


def test_kernel_weights_sum_to_one_on_the_contacted_side_within_the_width(top):
    c = Coupling("kernel", width=0.25)
    p = np.array([0.43, 0.57, 0.0])
    cons = c.constraints(p, tool_motion([0, 0, 1], 0.05), top)
    assert cons.n_constraints == 1 and not cons.is_dirichlet
    assert cons.weights.sum() == pytest.approx(1.0)
    X = top.points[cons.nodes]
    assert np.all(np.linalg.norm(X - p, axis=1) < 0.25)
    assert np.all(top.normals[cons.nodes] @ [0, 0, 1] > 0)  # no side-wall node below the top
    np.testing.assert_allclose(cons.targets, [[0, 0, -0.05]])
    # the weights are the normalised Wendland kernel of the distances
    phi = wendland(np.linalg.norm(X - p, axis=1) / 0.25)
    np.testing.assert_allclose(cons.weights[0], phi / phi.sum(), rtol=1e-12)
    # a displacement that satisfies the constraint has zero residual
    u = np.zeros_like(top.points)
    u[:, 2] = -0.05
    np.testing.assert_allclose(cons.residual(u), 0.0, atol=1e-15)


def test_kernel_constraint_is_continuous_in_the_contact_point(top):
    """Moving p by eps changes the (dense) constraint row by O(eps): nodes enter with weight ~0."""
    c = Coupling("kernel", width=0.25)
    F = len(top.points)

    def row(p):
        cons = c.constraints(p, tool_motion([0, 0, 1], 0.05), top)
        w = np.zeros(F)
        w[cons.nodes] = cons.weights[0]
        return w

    p0 = np.array([0.4, 0.5, 0.0])
    for eps in (1e-3, 1e-4, 1e-5):
        jumps = [np.abs(row(p0 + [t * eps, 0, 0]) - row(p0 + [(t + 1) * eps, 0, 0])).sum() for t in range(50)]
        assert max(jumps) < 50 * eps  # Lipschitz: no jump when a node crosses the support edge


def test_barycentric_weights_reconstruct_the_point_and_are_continuous_across_an_edge(top):
    c = Coupling("barycentric")
    p = np.array([0.437, 0.561, 0.0])
    cons = c.constraints(p, tool_motion([0, 0, 1], 0.02), top)
    assert len(cons.nodes) == 3 and cons.weights.shape == (1, 3)
    assert np.all(cons.weights >= 0) and cons.weights.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(cons.weights[0] @ top.points[cons.nodes], p, atol=1e-14)
    # across the edge x = 0.5 (a mesh line): the dense rows agree to O(eps)
    F = len(top.points)

    def row(q):
        k = c.constraints(q, tool_motion([0, 0, 1], 0.02), top)
        w = np.zeros(F)
        w[k.nodes] = k.weights[0]
        return w

    left, right = row(np.array([0.5 - 1e-9, 0.53, 0.0])), row(np.array([0.5 + 1e-9, 0.53, 0.0]))
    assert np.abs(left - right).sum() < 1e-7


def test_tool_coupling_puts_the_swept_nodes_on_the_sphere_and_drags_them(top):
    R, depth = 0.15, 0.08
    c = Coupling("tool", tool_radius=R)
    p = np.array([0.5, 0.5, 0.0])
    drag = np.array([0.03, 0.0, 0.0])
    cons = c.constraints(p, tool_motion([0, 0, 1], depth, drag), top)
    assert cons.is_dirichlet and len(cons.nodes) >= 5
    centre = p + (R - depth) * np.array([0, 0, 1]) + drag
    moved = top.points[cons.nodes] + cons.targets
    np.testing.assert_allclose(np.linalg.norm(moved - centre, axis=1), R, rtol=1e-12)
    # the same nodes and values as the sweep itself
    chosen, values = sphere_sweep(top.points, p + (R - depth) * np.array([0, 0, 1]), R, [0, 0, -1], depth)
    np.testing.assert_array_equal(np.flatnonzero(chosen), cons.nodes)
    np.testing.assert_allclose(values[cons.nodes] + drag, cons.targets)


def test_shallow_tool_press_between_nodes_pushes_the_nearest_node(top):
    c = Coupling("tool", tool_radius=0.01)
    cons = c.constraints([0.55, 0.55, 0.0], tool_motion([0, 0, 1], 1e-4), top)
    assert len(cons.nodes) == 1
    np.testing.assert_allclose(cons.targets, [[0, 0, -1e-4]])


def test_concatenated_constraints_keep_both_rows(top):
    a = Coupling("kernel", width=0.2).constraints([0.3, 0.3, 0.0], [0, 0, -0.01], top)
    b = Coupling("barycentric").constraints([0.7, 0.7, 0.0], [0, 0, -0.02], top)
    both = a.concatenate(b)
    assert both.n_constraints == 2 and both.coupling == "mixed"
    u = np.random.default_rng(0).normal(size=top.points.shape)
    np.testing.assert_allclose(both.residual(u), np.vstack([a.residual(u), b.residual(u)]), atol=1e-14)


def test_coupling_round_trips_and_is_read_from_a_stored_scene():
    for c in (Coupling("kernel", width=0.03), Coupling("barycentric"), Coupling("tool", tool_radius=0.02)):
        assert Coupling.from_dict(c.to_dict()) == c
    scene = {"coarse": {"coupling": "kernel", "kernel_width": 2.0}, "mesh": {"coarse_size": 0.02},
             "tool": {"shape": "sphere", "radius": 0.02}}
    assert coupling_from_scene(scene) == {"name": "kernel", "width": pytest.approx(0.04), "tool_radius": 0.02}
    # a database made before couplings existed: the tool rule
    old = {"coarse": {"constraint": "tool"}, "mesh": {"coarse_size": 0.02}, "tool": {"radius": 0.02}}
    assert coupling_from_scene(old) == {"name": "tool", "tool_radius": 0.02}
    assert coupling_from_scene({"coarse": {"constraint": "patch"}}) is None


@pytest.mark.parametrize("bad, match", [
    (dict(name="nope"), "coupling: expected one of"),
    (dict(name="kernel"), "width"),
    (dict(name="tool"), "tool_radius"),
    (dict(name="kernel", width=-1.0), "width"),
])
def test_bad_couplings_name_the_argument(bad, match):
    name = bad.pop("name")
    with pytest.raises(ValueError, match=match):
        Coupling(name, **bad)


def test_barycentric_needs_triangles_and_a_surface_object(top):
    bare = CoarseSurface(top.points, top.normals)
    with pytest.raises(ValueError, match="triangles"):
        Coupling("barycentric").constraints([0.5, 0.5, 0.0], [0, 0, -0.01], bare)
    with pytest.raises(TypeError, match="CoarseSurface"):
        Coupling("barycentric").constraints([0.5, 0.5, 0.0], [0, 0, -0.01], top.points)
