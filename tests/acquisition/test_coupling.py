"""The coarse coupling on a real coarse model (DOLFINx): the constrained solve and the contract.

- The Lagrange solve with one-node rows is the Dirichlet solve (an independent DOLFINx path).
- The kernel coupling's state satisfies its constraint and is in equilibrium away from the
  constrained nodes (the KKT conditions: K u = C^T lambda), and it is continuous in the
  contact point where the tool rule jumps.
- Acquisition and the run time build the same coarse state for the same contact: the
  examples' deformation descriptors, recomputed from the stand-in simulator driven by the
  coupling read back from the database (what ``Enricher.coupling`` gives a simulator),
  agree to round-off.
"""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.acquisition.scene.config import parse_scene
from tests.scenes import TINY_CUBE, scene_data

pytestmark = pytest.mark.fenics


def cube_scene(tmp_path, **coarse):
    """The tiny cube at coarse size 0.4 (``coarse`` keys as overrides)."""
    overrides = {"mesh": {"coarse_size": 0.4, "fine_size": 0.25, "degree": 1}}
    if coarse:
        overrides["coarse"] = coarse
    return parse_scene(scene_data(TINY_CUBE, tmp_path, "tiny", overrides))


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from ddenrich.acquisition._fenics import MPI
    from ddenrich.acquisition.coarse.model import CoarseModel
    from ddenrich.acquisition.mesh.meshing import build_coarse_mesh

    cfg = cube_scene(tmp_path_factory.mktemp("coupling"))
    mesh = build_coarse_mesh(cfg, comm=MPI.COMM_SELF)
    return cfg, mesh, CoarseModel(mesh.data, cfg)


def test_lagrange_solve_with_one_node_rows_is_the_dirichlet_solve(model):
    from ddenrich.runtime import CoarseConstraints, Coupling, tool_motion

    cfg, _, cm = model
    cons = Coupling("tool", tool_radius=0.3).constraints([0.1, 0.05, 2.0], tool_motion([0, 0, 1], 0.2),
                                                         cm.coarse_surface)
    assert cons.is_dirichlet and len(cons.nodes) >= 2
    _, u_lagrange = cm.solve_constraints(cons)
    chosen = np.zeros(len(cm.surface_points), dtype=bool)
    chosen[cons.nodes] = True
    values = np.zeros((len(cm.surface_points), 3))
    values[cons.nodes] = cons.targets
    _, u_dirichlet = cm.solve(chosen, values)
    a, b = cm.vertex_values(u_lagrange), cm.vertex_values(u_dirichlet)
    np.testing.assert_allclose(a, b, atol=1e-9 * np.abs(b).max())
    assert isinstance(cons, CoarseConstraints)


def test_kernel_state_meets_its_constraint_and_is_in_equilibrium_elsewhere(model):
    from ddenrich.acquisition._fenics import PETSc, dolfinx
    from ddenrich.runtime import Coupling, tool_motion

    cfg, _, cm = model
    cons = Coupling("kernel", width=0.6).constraints([0.13, -0.21, 2.0], tool_motion([0, 0, 1], 0.1,
                                                                                     [0.02, 0, 0]),
                                                     cm.coarse_surface)
    assert len(cons.nodes) >= 4
    _, u = cm.solve_constraints(cons)
    fem = dolfinx.fem
    at_free = u.x.array.reshape(-1, 3)[cm.owned_free]
    np.testing.assert_allclose(cons.residual(at_free), 0.0, atol=1e-12)
    # K u = C^T lambda: the internal force vanishes at every free dof but the constrained ones
    cm.u.x.array[:] = u.x.array
    r = fem.petsc.assemble_vector(fem.form(cm.residual))
    r.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    rv = r.array.reshape(-1, 3)
    constrained = cm.owned_free[cons.nodes]
    others = np.setdiff1d(cm.owned_free, constrained)
    scale = np.abs(rv[constrained]).max()
    assert scale > 0
    assert np.abs(rv[others]).max() < 1e-8 * scale
    # the constrained nodes' forces are the multiplier spread by the weights: f_k = w_k lambda
    lam = rv[constrained] / cons.weights[0][:, None]
    np.testing.assert_allclose(lam, np.broadcast_to(lam[0], lam.shape), rtol=1e-6)


def test_kernel_coarse_state_is_continuous_in_the_contact_where_the_tool_rule_jumps(model):
    from ddenrich.runtime import Coupling, tool_motion

    cfg, _, cm = model
    motion = tool_motion([0, 0, 1], 0.15)
    path = [np.array([x, 0.1, 2.0]) for x in np.linspace(-0.3, 0.3, 25)]
    steps = {}
    for coupling in (Coupling("kernel", width=0.6), Coupling("tool", tool_radius=0.3)):
        states = [cm.vertex_values(cm.solve_constraints(coupling.constraints(p, motion,
                                                                             cm.coarse_surface))[1])
                  for p in path]
        jumps = [np.abs(a - b).max() for a, b in zip(states[:-1], states[1:])]
        steps[coupling.name] = max(jumps) / 0.15
    # 2.5 cm steps on a 40 cm mesh: the kernel state moves smoothly, the tool rule snaps
    assert steps["kernel"] < 0.15, steps
    assert steps["tool"] > 2 * steps["kernel"], steps


def test_acquisition_and_runtime_build_the_same_coarse_state(tmp_path):
    """The contract: the coupling read back from the database drives the stand-in simulator
    to the coarse state the acquisition used, so the descriptors agree to round-off."""
    from ddenrich.acquisition._fenics import MPI
    from ddenrich.acquisition.coarse.simulate import CoarseSimulator
    from ddenrich.acquisition.mesh.meshing import build_coarse_mesh
    from ddenrich.acquisition.mesh.views import mesh_arrays
    from ddenrich.acquisition.pipeline.run import acquire
    from ddenrich.acquisition.pipeline.task import vertex_to_quadrature
    from ddenrich.database import ExampleDatabase
    from ddenrich.descriptors import deformation_descriptor, site_descriptor, stamping_frame
    from ddenrich.runtime import Coupling, tool_motion
    from ddenrich.runtime._coupling import coupling_from_scene

    cfg = cube_scene(tmp_path)
    summary = acquire(cfg, progress=False, log=lambda *a: None)
    assert summary.examples_ok == 4
    with ExampleDatabase.open(cfg.database_path, "r") as db:
        coupling = Coupling.from_dict(coupling_from_scene(db.scene))
        rec = db.object("tiny")
        examples = db.examples(status="ok")
    assert coupling == Coupling("kernel", width=1.5 * 0.4, tool_radius=0.3)
    coarse = build_coarse_mesh(cfg, comm=MPI.COMM_SELF)
    sim = CoarseSimulator(coarse, cfg, coupling=coupling)
    _, tets = mesh_arrays(coarse.mesh)
    for e in examples:
        u = sim.press(e.contact_point, e.normal, e.params["depth"])
        u_q = vertex_to_quadrature(u, tets, cfg.descriptors.quadrature)
        mu = deformation_descriptor(rec.points, rec.volumes, u_q, e.contact_point, cfg.descriptors.window,
                                    cfg.descriptors.deformation_order, cutoff=cfg.descriptors.cutoff)
        np.testing.assert_allclose(mu.in_frame(e.frame).vector, e.deformation,
                                   atol=1e-10 * np.abs(e.deformation).max())
        d = cfg.descriptors
        site = site_descriptor(rec.points, rec.volumes, e.contact_point, d.window, d.site_order,
                               density=rec.density, normalization=d.normalization, cutoff=d.cutoff)
        B = stamping_frame(e.normal, site, mu, threshold=d.frame_threshold, mode=d.frame_mode)
        np.testing.assert_allclose(B, e.frame, atol=1e-9)
    assert tool_motion(examples[0].normal, 0.05) @ examples[0].normal == pytest.approx(-0.05)
