"""The fine mesh's far field (``mesh.far_size``) and fine radius (``mesh.fine_radius``).

Checked against the requested sizes (mean edge lengths near the point and beyond the graded
zone), the exact volume of the cube, and the mesh files' reuse rules (a key left at its
default keeps the files of before; a changed one regenerates them).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tests.meshfiles import tet_volumes

from . import test_meshing as _tm

pytestmark = pytest.mark.fenics

P = np.array([0.1, -0.1, 1.0])


def _mesh(cfg):
    from ddenrich.acquisition.mesh import meshing
    from ddenrich.acquisition.mesh import views as mesh_views

    fine = meshing.build_fine_mesh(cfg, P, None, _tm.COMM)
    nodes, tets = mesh_views.mesh_arrays(fine.mesh)
    d = np.linalg.norm(nodes[tets].mean(axis=1) - P, axis=1)
    return fine, nodes, tets, d, _tm._edge_lengths(nodes, tets)


def test_far_size_coarsens_only_beyond_the_graded_zone(tmp_path):
    base = _tm._graded_scene(tmp_path / "a")  # fine 0.07 within 0.2, graded over 0.2 to 0.25
    far = _tm._graded_scene(tmp_path / "b", far_size=0.4)
    fine0, _, _, d0, h0 = _mesh(base)
    fine1, nodes, tets, d1, h1 = _mesh(far)
    assert tet_volumes(nodes, tets).sum() == pytest.approx(1.0, rel=1e-12)
    near0, near1 = h0[d0 < 0.1], h1[d1 < 0.1]
    assert abs(near1.mean() - near0.mean()) < 0.15 * near0.mean()  # the fine zone is unchanged
    beyond = d1 > 0.2 + 0.2 + 0.1
    assert beyond.sum() > 3
    assert h1[beyond].mean() > 1.3 * h0[d0 > 0.2 + 0.2 + 0.1].mean()  # coarser than 0.25 out there
    assert fine1.stats.cells < fine0.stats.cells


def test_fine_radius_shrinks_the_fine_zone(tmp_path):
    wide = _tm._graded_scene(tmp_path / "a")
    narrow = _tm._graded_scene(tmp_path / "b", fine_radius=0.1)
    _, _, _, d0, h0 = _mesh(wide)
    fine1, _, _, d1, h1 = _mesh(narrow)
    ring0, ring1 = h0[(d0 > 0.15) & (d0 < 0.2)], h1[(d1 > 0.15) & (d1 < 0.2)]
    assert ring1.mean() > 1.2 * ring0.mean()  # graded already at 0.15-0.2 from the point
    assert h1[d1 < 0.07].mean() < 1.3 * h0[d0 < 0.07].mean()  # still fine at the point


def test_far_size_left_at_its_default_keeps_the_mesh_files(tmp_path):
    from ddenrich.acquisition.mesh import meshing

    cfg = _tm._graded_scene(tmp_path)
    first = meshing.build_fine_mesh(cfg, P, None, _tm.COMM)
    same = dataclasses.replace(cfg, mesh=dataclasses.replace(cfg.mesh, far_size=None))
    assert meshing.build_fine_mesh(same, P, None, _tm.COMM).reused
    other = dataclasses.replace(cfg, mesh=dataclasses.replace(cfg.mesh, far_size=0.4))
    again = meshing.build_fine_mesh(other, P, None, _tm.COMM)
    assert not again.reused and again.stats.cells < first.stats.cells


def test_far_size_below_the_fine_size_is_refused(tmp_path):
    from ddenrich.acquisition import ConfigError

    with pytest.raises(ConfigError, match="mesh.far_size"):
        _tm._graded_scene(tmp_path, far_size=0.01)
