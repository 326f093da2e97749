"""The simulator's own contact (acquisition/coarse/native_contact.py), checked by its KKT conditions
on a real coarse model: the assembled internal force (DOLFINx, independent of the active-set
solve) vanishes at every free dof but the contact nodes', where it is compressive and along
the sphere's normal; no node penetrates; every contact node lies on the sphere; and a drag
carries the nodes in contact with the tool.
"""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.fenics


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from ddenrich.acquisition._fenics import MPI
    from ddenrich.acquisition.coarse.model import CoarseModel
    from ddenrich.acquisition.mesh.meshing import build_coarse_mesh
    from ddenrich.acquisition.scene.config import parse_scene
    from tests.scenes import TINY_CUBE, scene_data

    cfg = parse_scene(scene_data(TINY_CUBE, tmp_path_factory.mktemp("native"), "tiny",
                                 {"mesh": {"coarse_size": 0.25, "fine_size": 0.25, "degree": 1}}))
    mesh = build_coarse_mesh(cfg, comm=MPI.COMM_SELF)
    return CoarseModel(mesh.data, cfg)


def internal_force(cm, u):
    from ddenrich.acquisition._fenics import PETSc, dolfinx

    fem = dolfinx.fem
    cm.u.x.array[:] = u.x.array
    r = fem.petsc.assemble_vector(fem.form(cm.residual))
    r.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    return r.array.reshape(-1, 3).copy()


@pytest.mark.parametrize("depth", [0.1, 0.3])
def test_a_press_meets_the_contact_conditions(model, depth):
    from ddenrich.acquisition.coarse.native_contact import sphere_contact

    cm, R = model, 0.4
    centre = np.array([0.06, -0.03, 2.0 + R - depth])
    u, u_s, active, info = sphere_contact(cm, centre, R)
    assert info.converged and info.active >= 3
    r = cm.surface_points + u_s - centre
    gap = np.sqrt((r * r).sum(axis=1)) - R
    assert gap.min() >= -1e-6 * R  # nobody inside
    np.testing.assert_allclose(gap[active], 0.0, atol=1e-6 * R)  # on the sphere, within the documented tol
    f = internal_force(cm, u)
    contact = cm.owned_free[active]
    others = np.setdiff1d(cm.owned_free, contact)
    scale = np.abs(f[contact]).max()
    assert scale > 0
    assert np.abs(f[others]).max() < 1e-8 * scale  # equilibrium everywhere else
    normal = r[active] / np.linalg.norm(r[active], axis=1)[:, None]
    # K u (the assembled residual) is the force the sphere exerts: it pushes away from the centre
    push = np.einsum("ij,ij->i", f[contact], normal)
    assert (push > 0).all()
    tangential = f[contact] - push[:, None] * normal
    assert np.abs(tangential).max() < 1e-5 * scale  # frictionless (to the normal tolerance 1e-6)


def test_the_contact_is_no_deeper_than_the_swept_rule_allows(model):
    """Frictionless contact lets the nodes slide off the sphere: the dent is no deeper than
    the sphere's (the largest downward displacement is at most the depth), and it is at
    least as deep as the deepest node the sweep would pick minus its own carry."""
    from ddenrich.acquisition.coarse.native_contact import sphere_contact

    cm, R, depth = model, 0.4, 0.2
    centre = np.array([0.0, 0.0, 2.0 + R - depth])
    _, u_s, active, _ = sphere_contact(cm, centre, R)
    assert -u_s[:, 2].min() <= depth * (1 + 1e-9)
    assert -u_s[:, 2].min() > 0.5 * depth


def test_nothing_touched_gives_the_rest_state(model):
    from ddenrich.acquisition.coarse.native_contact import sphere_contact

    cm, R = model, 0.4
    u, u_s, active, info = sphere_contact(cm, np.array([0.0, 0.0, 2.0 + R + 0.01]), R)
    assert active.size == 0 and np.abs(u_s).max() == 0.0 and info.converged


def test_a_drag_carries_the_tied_nodes_with_the_tool(model):
    from ddenrich.acquisition.coarse.native_contact import native_state, sphere_contact
    from ddenrich.runtime import tool_motion

    cm, R = model, 0.4
    p, n = np.array([0.06, -0.03, 2.0]), np.array([0.0, 0.0, 1.0])
    drag = np.array([0.08, 0.02, 0.0])
    _, u_press, active, _ = sphere_contact(cm, p + (R - 0.2) * n, R)
    u_all = native_state(cm, "contact", p, n, tool_motion(n, 0.2, drag), R)
    surface_rows = [int(np.argmin(((cm.vertex_points - x) ** 2).sum(axis=1)))
                    for x in cm.surface_points[active]]
    np.testing.assert_allclose(u_all[surface_rows], u_press[active] + drag, atol=1e-9)
    with pytest.raises(ValueError, match="rule: expected one of"):
        native_state(cm, "penalty", p, n, tool_motion(n, 0.2), R)
