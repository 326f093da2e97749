"""The fine contact solve, its coarse counterpart and the detail, on small real meshes.

Checked against: Hertz's closed form (force and its delta^(3/2) law), rigid-body and
linear fields (exact point evaluation across non-matching meshes), the load paths'
geometry, and the solver's own contracts (recorded loads hit exactly, penetration below
1 % of the depth, det F > 0, failures reported instead of raised, no NaN).
"""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.acquisition.scene.config import parse_scene
from ddenrich.acquisition.scene.patterns import build_load_path, tangent_frame

TOP = np.array([0.0, 0.0, 0.0])
HALF_WIDTH, HEIGHT = 0.08, 0.05


def scene(**over) -> object:
    """A 16 x 16 x 5 cm block (top face z = 0) pressed at its top centre by a 2 cm sphere."""
    d = {
        "scene": {"name": "block"},
        "object": {"shape": "cube", "edge": 0.1, "material": {"model": "neo-hookean", "E": 5.0e4,
                                                              "nu": 0.45}},
        "mesh": {"coarse_size": 0.025, "fine_size": 0.004, "degree": 2},
        "descriptors": {"window": 0.01},
        "tool": {"shape": "sphere", "radius": 0.02},
        "patterns": [
            {"kind": "press", "depths": [0.004, 0.008]},
            {"kind": "shear", "depth": 0.004, "drags": [0.004], "directions": 1},
        ],
        "stamp": {"radius": 0.03},
        "solver": {"penalty": 100.0},
    }
    for key, value in over.items():
        if isinstance(value, dict):
            d.setdefault(key, {}).update(value)
        else:
            d[key] = value
    return parse_scene(d)


def fine_block():
    """Graded gmsh block: 4 mm within 2 cm of the top centre, 2.5 cm far away (P2: 13.6k DOFs)."""
    from ddenrich.acquisition._fenics import MPI
    from ddenrich.acquisition.fine.contact import hertz_block

    return hertz_block(MPI.COMM_WORLD, half_width=HALF_WIDTH, height=HEIGHT, fine_size=0.004,
                       fine_radius=0.02, coarse_size=0.025, grading=0.03)


def coarse_block():
    """The same block, uniform 2.5 cm (the real-time simulator's mesh)."""
    from ddenrich.acquisition._fenics import MPI
    from ddenrich.acquisition.fine.contact import hertz_block

    return hertz_block(MPI.COMM_WORLD, half_width=HALF_WIDTH, height=HEIGHT, fine_size=0.025,
                       fine_radius=0.01, coarse_size=0.025, grading=0.01)


def box(n):
    """A create_box block (no gmsh) with the same extent, n x n x n/2 cells."""
    from ddenrich.acquisition._fenics import MPI, dolfinx

    corners = [[-HALF_WIDTH, -HALF_WIDTH, -HEIGHT], [HALF_WIDTH, HALF_WIDTH, 0.0]]
    return dolfinx.mesh.create_box(MPI.COMM_WORLD, corners, [n, n, max(1, n // 2)],
                                   dolfinx.mesh.CellType.tetrahedron)


# -- load paths (pure numpy) ------------------------------------------------------------


def test_press_path_hits_every_depth():
    cfg = scene()
    path = build_load_path(cfg.patterns[0], cfg.tool.params, point=TOP, normal=[0, 0, 2])
    (stage,) = path.stages
    assert np.allclose(stage.start, TOP + [0, 0, 0.02])  # touching: c0 = p + R n
    assert [stage.value(t) for t in stage.records] == pytest.approx([0.004, 0.008])
    for t in stage.records:
        c = stage.centre(t)
        assert np.linalg.norm(c - TOP) == pytest.approx(0.02 - stage.value(t))


def test_shear_path_drags_tangentially_in_evenly_spaced_directions():
    cfg = scene(patterns=[{"kind": "shear", "depth": 0.004, "drags": [0.002, 0.004], "directions": 3}])
    n = np.array([1.0, 2.0, 2.0]) / 3.0
    path = build_load_path(cfg.patterns[0], cfg.tool.params, point=TOP, normal=n, axis=[1, 0, 0])
    press, *drags = path.stages
    assert press.records == () and len(drags) == 3
    dirs = np.array([s.direction for s in drags])
    assert np.allclose(dirs @ n, 0.0)
    assert np.allclose(np.linalg.norm(dirs, axis=1), 1.0)
    assert np.allclose(dirs.sum(axis=0), 0.0, atol=1e-12)  # 120 degrees apart
    bx, by, nz = tangent_frame(n, [1, 0, 0])
    assert np.allclose(dirs[0], bx) and np.allclose(np.cross(bx, by), nz)
    for s in drags:
        assert s.branch == 0 and np.allclose(s.start, press.end)
        assert np.allclose(s.centre(1.0) - s.start, 0.004 * s.direction)


def test_probe_uses_the_tip_radius():
    cfg = scene(patterns=[{"kind": "probe", "tip_radius": 0.003, "depths": [0.01]}])
    path = build_load_path(cfg.patterns[0], cfg.tool.params, point=TOP, normal=[0, 0, 1])
    assert path.radius == 0.003
    assert np.allclose(path.stages[0].start, TOP + [0, 0, 0.003])


# -- shared solves (module scope: each costs seconds) ------------------------------------


@pytest.fixture(scope="module")
def press(tmp_path_factory):
    from ddenrich.acquisition.coarse.model import detail, solve_coarse
    from ddenrich.acquisition.fine.solve import solve_fine

    cfg = scene(coarse={"coupling": "tool"})
    fine = solve_fine(fine_block(), cfg, cfg.patterns[0], TOP, [0, 0, 1], [1, 0, 0])
    pv = tmp_path_factory.mktemp("paraview")
    coarse = solve_coarse(coarse_block(), cfg, fine, paraview_dir=pv)
    assert (pv / "coarse_press.xdmf").is_file()
    return cfg, fine, coarse, detail(fine, coarse)


@pytest.mark.fenics
def test_press_records_every_depth_with_small_penetration(press):
    cfg, fine, coarse, _ = press
    assert fine.status == "ok", fine.summary()
    assert [r.params["depth"] for r in fine.recorded] == pytest.approx([0.004, 0.008])
    for rec in fine.recorded:
        step = fine.steps[rec.step]
        assert step.converged and abs(step.value - rec.value) < 1e-15
        assert rec.penetration < 0.01 * rec.value
        assert rec.min_det_F > 0
        assert rec.normal_force > 0
        # (unstructured tets are not mirror-symmetric: a small lateral force remains)
        assert abs(rec.force[0]) < 1e-2 * rec.normal_force and abs(rec.force[1]) < 1e-2 * rec.normal_force
        assert rec.displacement.shape == fine.surface_points.shape
        assert np.all(np.isfinite(rec.displacement))
    # the deepest surface point follows the tool: u_z = -depth (to the discretisation)
    k = int(np.argmin(np.linalg.norm(fine.surface_points - TOP, axis=1)))
    for rec in fine.recorded:
        assert rec.displacement[k, 2] == pytest.approx(-rec.value, rel=0.03)
        assert rec.contact[k] and rec.contact.sum() >= 7
    # the force grows faster than linearly with depth (Hertz-like stiffening)
    f1, f2 = (r.normal_force for r in fine.recorded)
    assert f2 / f1 > 2.0 ** 1.2
    # every attempted step has its Newton history
    for s in fine.steps:
        assert len(s.residuals) == s.iterations + 1 and s.time > 0
    assert "press" in fine.summary() and "ok" in fine.summary()


@pytest.mark.fenics
def test_coarse_counterpart_and_detail_concentrate_around_the_contact(press):
    cfg, fine, coarse, details = press
    assert coarse.status == "ok", coarse.summary()
    assert len(details) == len(fine.recorded) == len(coarse.vertex_displacement)
    top = fine.surface_points[:, 2] > -1e-9
    r = np.linalg.norm(fine.surface_points[:, :2], axis=1)
    for d, rec, pts, uc in zip(details, fine.recorded, coarse.constrained_points, coarse.vertex_displacement):
        assert d.shape == fine.surface_points.shape and np.all(np.isfinite(d))
        assert len(pts) >= 1  # the tool is imposed on the coarse mesh
        mag = np.linalg.norm(d, axis=1)
        near = mag[top & (r < 0.015)].mean()
        far = mag[top & (r > 0.05)].mean()
        assert near > 3 * far, (near, far)
        assert np.abs(uc).max() > 0 and uc.shape == coarse.vertex_points.shape
        # coarse.coupling = "tool": the constrained coarse nodes sit on the sphere,
        # and the fine surface there (in contact too) differs from them by little
        R = cfg.tool.params.radius
        for p in pts:
            i = int(np.argmin(np.linalg.norm(coarse.vertex_points - p, axis=1)))
            assert np.linalg.norm(p + uc[i] - rec.centre) == pytest.approx(R, rel=1e-9)
            j = int(np.argmin(np.linalg.norm(fine.surface_points - p, axis=1)))
            if np.linalg.norm(fine.surface_points[j] - p) < 1e-12:
                assert np.linalg.norm(d[j]) < 0.05 * rec.value
    assert "coarse linear-elastic" in coarse.summary()


@pytest.mark.fenics
def test_patch_constraint_gives_zero_detail_on_the_constrained_nodes(press):
    """coarse.constraint = "patch": the coarse nodes of the fine contact patch get the fine
    displacement, so the detail vanishes there."""
    import dataclasses

    from ddenrich.acquisition.coarse.model import detail, solve_coarse

    cfg, fine, _, _ = press
    cfg = dataclasses.replace(cfg, coarse=dataclasses.replace(cfg.coarse, constraint="patch"))
    coarse = solve_coarse(coarse_block(), cfg, fine)
    checked = 0
    for d, rec, pts in zip(detail(fine, coarse), fine.recorded, coarse.constrained_points):
        assert len(pts) >= 1
        for p in pts:
            j = int(np.argmin(np.linalg.norm(fine.surface_points - p, axis=1)))
            if np.linalg.norm(fine.surface_points[j] - p) < 1e-12:
                assert np.linalg.norm(d[j]) < 1e-8 * rec.value
                checked += 1
    assert checked > 0


@pytest.mark.fenics
def test_shear_tied_drag_gives_a_finite_detail_and_a_tangential_force():
    from ddenrich.acquisition.coarse.model import detail, solve_coarse
    from ddenrich.acquisition.fine.solve import solve_fine

    cfg = scene(mesh={"degree": 1}, coarse={"coupling": "tool"})
    fine = solve_fine(fine_block(), cfg, cfg.patterns[1], TOP, [0, 0, 1], [1, 0, 0])
    assert fine.status == "ok", fine.summary()
    (rec,) = fine.recorded
    assert rec.params["drag"] == pytest.approx(0.004) and rec.params["direction"] == pytest.approx([1, 0, 0])
    # the tool drags the surface along +x: the body is pulled in +x
    assert rec.force[0] > 0.05 * rec.normal_force
    k = int(np.argmin(np.linalg.norm(fine.surface_points - TOP, axis=1)))
    assert rec.displacement[k, 0] == pytest.approx(0.004, rel=0.1)
    coarse = solve_coarse(coarse_block(), cfg, fine)
    (d,) = detail(fine, coarse)
    assert np.all(np.isfinite(d)) and np.abs(d).max() > 0
    # the tool constraint drags the pressed patch with the tool (tied): +0.004 in x on each node
    (pts,), (uc,) = coarse.constrained_points, coarse.vertex_displacement
    rows = [int(np.argmin(np.linalg.norm(coarse.vertex_points - p, axis=1))) for p in pts]
    assert len(rows) >= 1
    np.testing.assert_allclose(uc[rows, 0], 0.004, rtol=1e-9)
    np.testing.assert_allclose(uc[rows, 1], 0.0, atol=1e-12)


@pytest.mark.fenics
def test_coulomb_friction_bounds_the_tangential_force():
    """Sliding: |F_t| <= mu F_n (regularised law); mu = 0 drags without tangential force."""
    from ddenrich.acquisition.fine.solve import solve_fine

    for mu in (0.0, 0.3):
        cfg = scene(
            mesh={"degree": 1},
            patterns=[{"kind": "shear", "depth": 0.004, "drags": [0.006], "directions": 1,
                       "friction": "coulomb", "mu": mu}],
        )
        fine = solve_fine(fine_block(), cfg, cfg.patterns[0], TOP, [0, 0, 1], [1, 0, 0])
        assert fine.status == "ok", fine.summary()
        (rec,) = fine.recorded
        ft = np.hypot(rec.force[0], rec.force[1])
        # (+2 % of F_n: the frictionless sphere's normal pressure tilts a little on a
        # finite, unstructured block)
        assert ft <= (1.05 * mu + 0.02) * rec.normal_force
        if mu > 0:
            assert rec.force[0] > 0.5 * mu * rec.normal_force  # it slides: friction near mu F_n


@pytest.mark.fenics
def test_probe_presses_with_the_tip():
    from ddenrich.acquisition.fine.solve import solve_fine

    cfg = scene(mesh={"degree": 1}, patterns=[{"kind": "probe", "tip_radius": 0.008,
                                               "depths": [0.004, 0.008]}])
    fine = solve_fine(fine_block(), cfg, cfg.patterns[0], TOP, [0, 0, 1])
    assert fine.status == "ok", fine.summary()
    assert fine.path.radius == 0.008
    # (P1, contact radius sqrt(8 mm x 4 mm) ~ 1.4 elements: 3.3 % measured; P2 gives 1.2 %)
    assert all(r.penetration < 0.05 * r.value for r in fine.recorded)
    # a smaller tool makes a smaller patch than the 2 cm sphere at the same depth
    press = solve_fine(fine_block(), cfg_sphere := scene(mesh={"degree": 1}), cfg_sphere.patterns[0], TOP,
                       [0, 0, 1])
    assert fine.recorded[-1].contact.sum() < press.recorded[-1].contact.sum()
    assert fine.recorded[-1].normal_force < press.recorded[-1].normal_force


# -- failures are reported, not raised ------------------------------------------------------


@pytest.mark.fenics
def test_step_floor_returns_a_failed_result_with_diagnostics():
    from ddenrich.acquisition.fine.solve import solve_fine

    cfg = scene(
        mesh={"degree": 1},
        solver={"max_newton": 2, "initial_step": 0.5, "min_step": 0.25, "max_step": 0.5},
        patterns=[{"kind": "press", "depths": [0.004, 0.012]}],
    )
    fine = solve_fine(fine_block(), cfg, cfg.patterns[0], TOP, [0, 0, 1])
    assert fine.status == "failed"
    d = fine.diagnostics
    assert {"last_converged_load", "residuals", "min_det_F", "reason", "attempted_load"} <= set(d)
    assert d["attempted_load"] > d["last_converged_load"] >= 0.0
    assert len(d["residuals"]) >= 1 and np.all(np.isfinite(d["residuals"]))
    assert fine.missing and all(m["quantity"] == "depth" for m in fine.missing)
    assert len(fine.recorded) + len(fine.missing) == 2
    for rec in fine.recorded:
        assert np.all(np.isfinite(rec.displacement))
    assert "failed" in fine.summary()


@pytest.mark.fenics
def test_a_step_with_inverted_elements_is_cut(monkeypatch, tmp_path):
    """The det F > 0 guard: a converged step whose min det F <= 0 is rejected and halved.

    (The same solve writes its ParaView file.)
    """
    from ddenrich.acquisition.fine import solve

    calls = {"n": 0}
    original = solve._ContactProblem.min_det_F

    def flaky(self):
        calls["n"] += 1
        return -1.0 if calls["n"] == 1 else original(self)

    monkeypatch.setattr(solve._ContactProblem, "min_det_F", flaky)
    cfg = scene(mesh={"degree": 1}, patterns=[{"kind": "press", "depths": [0.004]}])
    fine = solve.solve_fine(fine_block(), cfg, cfg.patterns[0], TOP, [0, 0, 1], paraview_dir=tmp_path / "pv")
    first = fine.steps[0]
    assert not first.converged and first.reason == "det F <= 0"
    assert fine.steps[1].increment == pytest.approx(first.increment / 2)
    assert fine.status == "ok" and fine.steps[-1].converged
    assert (tmp_path / "pv" / "fine_press.xdmf").is_file()
    assert (tmp_path / "pv" / "fine_press.h5").stat().st_size > 0


# -- Hertz ---------------------------------------------------------------------------------


@pytest.mark.fenics
def test_hertz_force_law_on_a_graded_block():
    """F = 4/3 E/(1 - nu^2) sqrt(R) delta^(3/2) within 20 % and the exponent 3/2 within 0.15.

    A coarse version of benchmarks/hertz.py (which converges to ~5 %): a wrong contact
    (no penalty, a wrong gap, a force linear in delta) fails it.
    """
    from ddenrich.acquisition._fenics import MPI
    from ddenrich.acquisition.fine.contact import hertz_block, hertz_force
    from ddenrich.acquisition.fine.solve import solve_fine

    E, nu, R = 1.0, 0.3, 0.5
    depths = [0.004, 0.008]
    cfg = parse_scene(
        {
            "scene": {"name": "hertz"},
            "object": {"shape": "cube", "edge": 2.0, "material": {"model": "neo-hookean", "E": E, "nu": nu}},
            "mesh": {"coarse_size": 0.3, "fine_size": 0.04, "degree": 2},
            "descriptors": {"window": 0.1},
            "tool": {"shape": "sphere", "radius": R},
            "patterns": [{"kind": "press", "depths": depths}],
            "stamp": {"radius": 0.5},
            "solver": {"penalty": 100.0},
        }
    )
    md = hertz_block(MPI.COMM_WORLD, half_width=1.0, height=1.0, fine_size=0.04, fine_radius=0.1,
                     coarse_size=0.3, grading=0.5)
    fine = solve_fine(md, cfg, cfg.patterns[0], [0, 0, 0], [0, 0, 1])
    assert fine.status == "ok", fine.summary()
    forces = np.array([r.normal_force for r in fine.recorded])
    ratio = forces / hertz_force(E, nu, R, depths)
    assert np.all(np.abs(ratio - 1) < 0.2), ratio
    slope = np.log(forces[1] / forces[0]) / np.log(depths[1] / depths[0])
    assert slope == pytest.approx(1.5, abs=0.15)


# -- parallel-safe helpers ------------------------------------------------------------------


@pytest.mark.fenics
def test_point_evaluation_across_non_matching_meshes_is_exact_for_linear_fields():
    """eval_at_points reproduces a linear field at points inside, on and outside a mesh."""
    from ddenrich.acquisition._fenics import dolfinx
    from ddenrich.acquisition.fine.fields import eval_at_points

    msh = box(3)
    V = dolfinx.fem.functionspace(msh, ("Lagrange", 1, (3,)))
    u = dolfinx.fem.Function(V)
    A = np.array([[0.1, 0.2, -0.3], [0.0, 0.5, 0.1], [0.4, -0.2, 0.2]])
    b = np.array([0.01, -0.02, 0.03])
    u.interpolate(lambda x: (A @ x) + b[:, None])
    pts = np.array([[0.0, 0.0, 0.0], [0.01, -0.02, -0.03], [0.08, 0.08, -0.05], [0.0, 0.0, 0.0003],
                    [0.081, 0.0, -0.02]])
    assert np.allclose(eval_at_points(u, pts), pts @ A.T + b, atol=1e-12)


@pytest.mark.fenics
def test_surface_vertices_match_mesh_arrays_and_boundary_surface():
    from ddenrich.acquisition.fine.fields import all_nodes, surface_nodes
    from ddenrich.acquisition.mesh.views import mesh_arrays
    from ddenrich.descriptors import boundary_surface

    msh = box(4)
    nodes, tets = mesh_arrays(msh, all_ranks=True)
    surf = boundary_surface(nodes, tets)
    s_nodes, s_points, _, _ = surface_nodes(msh)
    every = all_nodes(msh)[0]
    rows = np.searchsorted(every, s_nodes)
    assert np.array_equal(np.sort(surf.vertices), rows)
    assert np.allclose(nodes[rows], s_points)
