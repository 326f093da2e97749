"""ddenrich import-example: a deformed surface with a known detail becomes an example whose
stamp holds that detail (paper 6.6, captured pillow)."""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.acquisition.cli import main
from ddenrich.database import ExampleDatabase
from tests.scenes import press, tiny_cube

pytestmark = pytest.mark.fenics

A, WIDTH = 0.02, 0.15  # the bump written into the "scan": A exp(-r^2 / (2 WIDTH^2)) along the normal


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scan")
    path = tiny_cube(folder, name="scan", sites={"regions": 2}, patterns=[press(0.1)], solver=None,
                     mesh={"coarse_size": 0.4, "fine_size": 0.2, "degree": 1},
                     stamp={"radius": 0.6, "resolution": 25, "taper": 0.2},
                     **{"object.support": None, "descriptors.window": 0.6})
    assert main(["segment", str(path)]) == 0
    return path, folder


def _scan(cfg, contact, delta, path):
    """The coarse deformed surface of the same tool displacement (the scene's coupling), finely subdivided,
    with a
    Gaussian bump added along the outward normal: an exactly known detail."""
    import meshio

    from ddenrich.acquisition._fenics import MPI
    from ddenrich.acquisition._rows import index_of_rows
    from ddenrich.acquisition.coarse.simulate import CoarseSimulator
    from ddenrich.acquisition.mesh.meshing import build_coarse_mesh
    from ddenrich.acquisition.sites.render import subdivide_surface

    with ExampleDatabase.open(cfg.database_path) as db:
        rec = db.object(cfg.scene.name)
    S = rec.surface_points
    v = int(np.argmin(np.linalg.norm(S - contact, axis=1)))
    p, n = S[v], rec.surface_normals[v]
    sim = CoarseSimulator(build_coarse_mesh(cfg, comm=MPI.COMM_SELF), cfg)
    u = sim.apply(p, delta)  # the scene's coupling: what import-example builds the coarse state with
    nodes = index_of_rows(sim.vertex_points, S, "surface")
    r = subdivide_surface(S, rec.surface_triangles, rec.surface_normals, 4)
    moved = r.points + r.interpolate(u[nodes])
    rr = np.linalg.norm((moved - p) - ((moved - p) @ n)[:, None] * n, axis=1)
    bump = A * np.exp(-rr**2 / (2 * WIDTH**2)) * (r.normals @ n > 0.99)
    meshio.write(str(path), meshio.Mesh(moved + bump[:, None] * n, [("triangle", r.triangles)]))
    return p, n


def test_imported_stamp_reproduces_the_known_detail(scene, tmp_path):
    from ddenrich.acquisition.scene.config import load_scene
    from ddenrich.acquisition.sites.stamps import stamp_nodes, taper_weights

    path, _ = scene
    cfg = load_scene(path)
    contact, delta = np.array([0.0, 0.0, 2.0]), np.array([0.0, 0.0, -0.1])
    scan = tmp_path / "pressed.vtu"
    p, n = _scan(cfg, contact, delta, scan)
    assert main(["import-example", str(path), "--deformed", str(scan), "--contact", "0,0,2",
                 "--tool-displacement", "0,0,-0.1"]) == 0
    with ExampleDatabase.open(cfg.database_path) as db:
        e = db.example("scan/imported/pressed")
    assert e.provenance == "imported" and e.pattern == "imported"
    assert np.allclose(e.frame[:, 2], n)
    # the deformation descriptor is the coarse press's: not zero
    assert np.linalg.norm(e.deformation) > 0
    # the stamp holds the bump along b_z, tapered; the tangential components are zero
    phi = stamp_nodes(cfg.stamp.radius, cfg.stamp.resolution)
    X, Y = np.meshgrid(phi, phi, indexing="ij")
    # the frame may be rotated about n, the bump is radially symmetric: compare radially,
    # with the coarse deformed surface's tangential shift of the contact neglected
    expected = A * np.exp(-(X**2 + Y**2) / (2 * WIDTH**2)) * taper_weights(cfg.stamp.radius,
                                                                           cfg.stamp.resolution,
                                                                           cfg.stamp.taper)
    assert e.mask[cfg.stamp.resolution // 2, cfg.stamp.resolution // 2]
    # stored as B^T R^T d: the height along the rotated b_z (R ~ I at a centred press)
    local_bz = e.stamp / np.maximum(np.linalg.norm(e.stamp, axis=-1, keepdims=True), 1e-300)
    err = np.abs(np.linalg.norm(e.stamp, axis=-1) * np.sign(e.stamp[..., 2]) - expected)[e.mask]
    assert err.max() < 0.05 * A, err.max()
    tilt = np.linalg.norm(local_bz[..., :2], axis=-1)[e.mask & (np.abs(expected) > 0.1 * A)]
    assert tilt.max() < 1e-2  # the co-rotation is small there


def test_import_errors_name_the_input(scene, tmp_path, capsys):
    path, _ = scene
    scan = tmp_path / "missing.vtu"
    assert main(["import-example", str(path), "--deformed", str(scan), "--contact", "0,0,2",
                 "--tool-displacement", "0,0,-0.1"]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["import-example", str(path), "--deformed", str(scan), "--contact", "0,0",
                 "--tool-displacement", "0,0,-0.1"]) == 2
    assert "--contact" in capsys.readouterr().err
    # a contact far from the surface
    import meshio

    meshio.write(str(tmp_path / "flat.vtu"), meshio.Mesh(np.array([[0, 0, 2.0], [1, 0, 2], [0, 1, 2]]),
                                                         [("triangle", np.array([[0, 1, 2]]))]))
    assert main(["import-example", str(path), "--deformed", str(tmp_path / "flat.vtu"), "--contact", "0,0,5",
                 "--tool-displacement", "0,0,-0.1"]) == 2  # bad input, as in every command
    assert "from the surface" in capsys.readouterr().err


@pytest.mark.parametrize("depth_over_radius", [0.25, 0.5, 1.0, 1.5])
def test_sphere_constraint_carries_nodes_along_the_press_onto_the_sphere(depth_over_radius):
    """A press along -z into the plane z = 0 (closed form): the nodes within the footprint
    rho < sqrt(2 R d - d^2) (rho < R for d >= R) move straight down onto the lower
    hemisphere, u_z = (R - d) - sqrt(R^2 - rho^2); none moves up or sideways (the radial rule
    pushed the centre node up for d > R)."""
    from ddenrich.acquisition.coarse.rules import sphere_constraint

    R = 0.3
    d = depth_over_radius * R
    g = np.linspace(-0.5, 0.5, 41)
    X = np.stack(np.meshgrid(g, g, [0.0], indexing="ij"), axis=-1).reshape(-1, 3)
    n = np.array([0.0, 0.0, 1.0])
    c = (R - d) * n
    chosen, values = sphere_constraint(X, c, R, contact=np.zeros(3), normal=n, depth=d, direction=-n)
    rho = np.hypot(X[:, 0], X[:, 1])
    footprint = np.sqrt(2 * R * d - d * d) if d < R else R
    np.testing.assert_array_equal(chosen, rho < footprint - 1e-12)
    assert chosen.sum() > 1
    np.testing.assert_allclose(values[chosen, :2], 0.0, atol=1e-15)
    np.testing.assert_allclose(values[chosen, 2], (R - d) - np.sqrt(R**2 - rho[chosen] ** 2), rtol=1e-12,
                               atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(X[chosen] + values[chosen] - c, axis=1), R, rtol=1e-12)
    assert (values[chosen, 2] < 0).all()
    assert values[0 == rho, 2] == pytest.approx(-d)
