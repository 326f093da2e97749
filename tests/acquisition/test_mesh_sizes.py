"""The cell counts ``ddenrich check`` estimates (acquisition/scene/mesh_sizes.py) against closed
forms and against the meshes gmsh builds."""

from __future__ import annotations

import math

import pytest

from ddenrich.acquisition.scene.config import load_scene
from ddenrich.acquisition.scene.mesh_sizes import CELLS_PER_CUBE, graded_cells, uniform_cells
from ddenrich.acquisition.scene.size_checks import estimated_cells
from tests.scenes import tiny_cube, tiny_pillow


def test_a_graded_mesh_of_one_size_is_a_uniform_mesh():
    """fine = far: the shells add up to the whole volume at one size, 6 V / s^3 by hand."""
    V, s = 8.0, 0.25
    assert graded_cells(V, s, 0.6, 0.6, s) == pytest.approx(6.0 * 8.0 / 0.25**3, rel=1e-12)
    assert uniform_cells(V, s) == pytest.approx(3072.0, rel=1e-12)


def test_a_small_object_lies_within_the_fine_radius():
    """An object smaller than the half ball of radius R is meshed at the fine size throughout."""
    V = 0.5 * (2.0 / 3.0) * math.pi * 1.0**3
    assert graded_cells(V, 0.01, 1.0, 0.5, 0.2) == pytest.approx(CELLS_PER_CUBE * V / 0.01**3, rel=1e-12)


def test_the_graded_zone_counts_between_its_ends():
    """A large object: the count lies between the object at the far size plus the fine half
    ball at the fine size (the zone's cells counted at far), and the zone counted at fine."""
    V, fine, R, g, far = 1.0e3, 0.01, 0.1, 0.2, 0.5
    ball = lambda r: 2.0 / 3.0 * math.pi * r**3
    low = CELLS_PER_CUBE * (ball(R) / fine**3 + (V - ball(R)) / far**3)
    high = CELLS_PER_CUBE * (ball(R + g) / fine**3 + (V - ball(R + g)) / far**3)
    n = graded_cells(V, fine, R, g, far)
    assert low < n < high


def test_uniform_fine_estimates_the_whole_object_at_the_fine_size(tmp_path):
    cfg = load_scene(tiny_cube(tmp_path, **{"mesh.uniform_fine": True}))
    assert estimated_cells(cfg, 8.0) == pytest.approx({"coarse": 6 * 8 / 0.5**3, "fine": 6 * 8 / 0.25**3})


@pytest.mark.fenics
@pytest.mark.parametrize("scene", [tiny_cube, tiny_pillow], ids=["cube", "pillow"])
def test_the_estimates_are_within_a_factor_of_two_of_gmsh(tmp_path, scene):
    """The coarse and one fine mesh of each tiny scene, built by gmsh, against the estimate
    from the bounding box's volume (the shapes are boxes: their volume)."""
    from ddenrich.acquisition.mesh.meshing import build_coarse_mesh, build_fine_mesh

    cfg = load_scene(scene(tmp_path))
    ex, ey, ez = cfg.object.params.extent()
    expect = estimated_cells(cfg, ex * ey * ez)
    coarse = build_coarse_mesh(cfg).stats.cells
    fine = build_fine_mesh(cfg, cfg.sites.points[0]).stats.cells
    assert 0.5 < coarse / expect["coarse"] < 2.0, (coarse, expect)
    assert 0.5 < fine / expect["fine"] < 2.0, (fine, expect)
