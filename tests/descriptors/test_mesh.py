"""Quadrature and boundary surface of tet meshes (docs/METHOD.md §2)."""

import numpy as np
import pytest

from ddenrich.descriptors import boundary_surface, mesh_quadrature
from ddenrich.descriptors.synthetic import box_tet_mesh


def ball_mesh(n=6):
    """A box mesh mapped onto a ball (curved faces, generic normals)."""
    nodes, tets = box_tet_mesh([-1] * 3, [1] * 3, n)
    r_inf = np.max(np.abs(nodes), axis=1)
    r_2 = np.linalg.norm(nodes, axis=1)
    scale = np.divide(r_inf, r_2, out=np.ones_like(r_2), where=r_2 > 0)
    return nodes * scale[:, None], tets


def divergence_volume(surface):
    """(1/3) sum_T (centroid . vector area): the enclosed volume by the divergence theorem."""
    tri = surface.points[surface.triangles]
    area = 0.5 * np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return np.sum(tri.mean(axis=1) * area) / 3.0


def signed_volumes(nodes, tets):
    x = nodes[tets]
    return np.einsum("ij,ij->i", x[:, 1] - x[:, 0], np.cross(x[:, 2] - x[:, 0], x[:, 3] - x[:, 0])) / 6


@pytest.mark.parametrize("rule", ["vertex", "midpoint"])
def test_quadrature_volumes_and_mass(rule, rng):
    nodes, tets = box_tet_mesh([0, 0, 0], [2, 1, 0.5], (6, 4, 3), jitter=0.2, rng=rng)
    density = rng.uniform(1, 3, len(tets))
    points, volumes, rho = mesh_quadrature(nodes, tets, rule=rule, cell_density=density)
    cell_volume = signed_volumes(nodes, tets)
    assert np.all(cell_volume > 0)
    assert volumes.sum() == pytest.approx(1.0, rel=1e-13)
    assert np.sum(volumes * rho) == pytest.approx(np.sum(cell_volume * density), rel=1e-13)
    # first moment (centroid) is exact for the vertex rule too (linear functions)
    np.testing.assert_allclose(points.T @ volumes, [1.0, 0.5, 0.25], rtol=1e-12)
    assert len(points) == (len(nodes) if rule == "vertex" else len(tets))


@pytest.mark.parametrize("mesh", ["box", "jittered", "ball", "flipped"])
def test_divergence_theorem_volume_equals_the_tet_volumes(mesh, rng):
    if mesh == "ball":
        nodes, tets = ball_mesh()
    else:
        nodes, tets = box_tet_mesh([0, 0, 0], [1.5, 1, 0.5], (6, 4, 3),
                                   jitter=0.2 if mesh == "jittered" else 0, rng=rng)
    if mesh == "flipped":  # orientation of the tets must not matter
        flip = rng.random(len(tets)) < 0.5
        tets = tets.copy()
        tets[flip] = tets[flip][:, [1, 0, 2, 3]]
    surface = boundary_surface(nodes, tets)
    total = np.sum(np.abs(signed_volumes(nodes, tets)))
    assert divergence_volume(surface) == pytest.approx(total, rel=1e-12)
    assert mesh_quadrature(nodes, tets)[1].sum() == pytest.approx(total, rel=1e-12)


def test_box_normals_point_outward_and_are_exact_on_faces():
    nodes, tets = box_tet_mesh([-1] * 3, [1] * 3, 4)
    s = boundary_surface(nodes, tets)
    assert len(s.vertices) == 6 * 16 + 2  # 5^3 - 3^3 boundary nodes
    np.testing.assert_array_equal(s.points, nodes[s.vertices])
    np.testing.assert_allclose(np.linalg.norm(s.normals, axis=1), 1.0)
    assert np.all(np.sum(s.normals * s.points, axis=1) > 0)
    on_face = np.sum(np.isclose(np.abs(s.points), 1.0), axis=1) == 1
    expected = np.where(np.isclose(np.abs(s.points), 1.0), np.sign(s.points), 0.0)
    np.testing.assert_allclose(s.normals[on_face], expected[on_face], atol=1e-14)
    corner = np.all(np.isclose(np.abs(s.points), 1.0), axis=1)
    assert np.all(np.sum(s.normals[corner] * np.sign(s.points[corner]), axis=1) > 0.5)
    # every triangle's outward right-hand normal: (centroid . n) > 0 for the centred box
    tri = s.points[s.triangles]
    assert np.all(np.sum(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]) * tri.mean(1), axis=1) > 0)


def test_surface_is_closed_and_consistently_oriented():
    nodes, tets = ball_mesh(5)
    s = boundary_surface(nodes, tets)
    edges = np.concatenate([s.triangles[:, [0, 1]], s.triangles[:, [1, 2]], s.triangles[:, [2, 0]]])
    forward = {tuple(e) for e in edges.tolist()}
    assert len(forward) == len(edges)  # no directed edge twice
    assert all((b, a) in forward for a, b in forward)  # each edge used once each way
    assert np.all(np.sum(s.normals * s.points, axis=1) > 0)


def test_mesh_input_errors():
    nodes, tets = box_tet_mesh([0] * 3, [1] * 3, 1)
    with pytest.raises(ValueError, match=r"tets: expected an array of shape \(C, 4\)"):
        boundary_surface(nodes, tets[:, :3])
    with pytest.raises(ValueError, match="tets: expected indices < "):
        mesh_quadrature(nodes, tets + 100)
    with pytest.raises(TypeError, match="integer"):
        mesh_quadrature(nodes, tets.astype(float))
    with pytest.raises(ValueError, match="rule: expected one of"):
        mesh_quadrature(nodes, tets, rule="gauss")
    with pytest.raises(ValueError, match="cell_density: expected values >= 0"):
        mesh_quadrature(nodes, tets, cell_density=-np.ones(len(tets)))
    with pytest.raises(ValueError, match="more than two tets"):
        boundary_surface(nodes, np.vstack([tets, tets[:1]]))
