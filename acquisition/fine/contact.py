"""Contact of a rigid sphere with the deforming surface: penalty forms in UFL.

Notation (rest configuration): X a point of the free surface Gamma, u the displacement,
x = X + u its deformed position, c the sphere's centre, R its radius.

- gap:            g(u) = |x - c| - R            (negative = penetration)
- outward normal of the sphere at x:  n_s = (x - c) / |x - c|
- normal penalty: Pi_N = int_Gamma 1/2 k <g>_-^2 dA,  <g>_- = min(g, 0)
  (its traction on the body is t_N = -k <g>_- n_s, pushing the surface out of the tool)
- tied patch:     Pi_T = int_Gamma 1/2 k chi |u - u_ref - (c - c_ref)|^2 dA, where chi is the
  P1 indicator of the patch in contact at the start of the drag and (u_ref, c_ref) the
  state then: the patch moves rigidly with the tool (stick).
- regularised Coulomb (a residual, not an energy: friction dissipates): with the slip
  increment since the last converged step w = (u - u_n) - (c - c_n) and its tangential
  part w_T = (I - n_s n_s^T) w, the friction traction on the body is
  t_T = -mu p_N w_T / sqrt(|w_T|^2 + eps^2), p_N = -k <g>_- the contact pressure.
  For |w_T| >> eps this is sliding friction of magnitude mu p_N opposing the slip; for
  |w_T| << eps a tangential spring of stiffness mu p_N / eps (near stick).

The penalty is k = solver.penalty * E / h (Pa/m), E the modulus of the outermost
material and h the fine element size: the penetration then scales like p h / (penalty E).

The module builds UFL expressions only; the solver (``solve.py``) assembles them.
"""

from __future__ import annotations

import numpy as np
import ufl

from .._fenics import dolfinx

__all__ = [
    "coulomb_residual",
    "gap",
    "normal_penalty_energy",
    "penalty_curvature",
    "pressure",
    "sphere_normal",
    "tied_energy",
    "tool_force",
]


def gap(x, c, R):
    """Signed gap g = |x - c| - R of deformed points x to the sphere (c, R) (length)."""
    return ufl.sqrt(ufl.dot(x - c, x - c)) - R


def sphere_normal(x, c):
    """Outward unit normal of the sphere through x: n_s = (x - c) / |x - c|."""
    return (x - c) / ufl.sqrt(ufl.dot(x - c, x - c))


def _negative_part(g):
    """<g>_- = min(g, 0)."""
    return ufl.min_value(g, 0.0)


def normal_penalty_energy(x, c, R, k, ds):
    """Penalty energy Pi_N = int 1/2 k min(g, 0)^2 dA (J)."""
    return 0.5 * k * _negative_part(gap(x, c, R)) ** 2 * ds


def penalty_curvature(x, c, R, k, du, v, ds):
    """The curvature part of the penalty's tangent (a bilinear form, N/m).

    The second variation of Pi_N is k H(-g) (n_s . du)(n_s . v) + k <g>_- d2g[du, v] with
    d2g[du, v] = (du . v - (n_s . du)(n_s . v)) / |x - c|: this returns the second term,
    int k <g>_- (du . v - (n_s . du)(n_s . v)) / |x - c| dA. It is negative semi-definite
    (<g>_- <= 0) and makes the contact tangent indefinite where the penetration is large
    relative to the elastic stiffness (a first Newton iterate of a press step); the tangent
    without it (the Gauss-Newton part) is positive definite.
    """
    n_s = sphere_normal(x, c)
    r = ufl.sqrt(ufl.dot(x - c, x - c))
    return k * _negative_part(gap(x, c, R)) / r * (ufl.dot(du, v) - ufl.dot(n_s, du) * ufl.dot(n_s, v)) * ds


def pressure(x, c, R, k):
    """Contact pressure p_N = -k min(g, 0) >= 0 (Pa)."""
    return -k * _negative_part(gap(x, c, R))


def tied_energy(u, u_ref, c, c_ref, chi, k, ds):
    """Tied-patch energy Pi_T = int 1/2 k chi |u - u_ref - (c - c_ref)|^2 dA (J).

    ``chi`` must be a P1 function (a P2 indicator overshoots below 0 between nodes and
    Newton stalls; measured, ``docs/ARCHITECTURE.md §8.4``).
    """
    w = u - u_ref - (c - c_ref)
    return 0.5 * k * chi * ufl.dot(w, w) * ds


def coulomb_residual(x, u, u_n, c, c_n, R, k, mu, eps, v, ds):
    """Regularised Coulomb friction residual int (-t_T) . v dA (N), see the module notes.

    Parameters
    ----------
    x, u : UFL expressions
        Deformed position X + u and displacement.
    u_n, c_n : UFL coefficients
        Displacement and tool centre of the last converged load step.
    eps : float
        Regularisation slip length (length).
    """
    n_s = sphere_normal(x, c)
    w = (u - u_n) - (c - c_n)
    w_T = w - ufl.dot(w, n_s) * n_s
    p_N = pressure(x, c, R, k)
    return mu * p_N * ufl.dot(w_T, v) / ufl.sqrt(ufl.dot(w_T, w_T) + eps**2) * ds


def tool_force(x, c, R, k, ds, *, friction=None):
    """UFL forms of the three components of the force the tool exerts on the body (N).

    F = int t dA with t = -k <g>_- n_s (+ the friction traction when ``friction`` is a
    UFL vector expression of t_T).
    """
    t = -k * _negative_part(gap(x, c, R)) * sphere_normal(x, c)
    if friction is not None:
        t = t + friction
    return [t[i] * ds for i in range(3)]


def penetration(points: np.ndarray, centre: np.ndarray, radius: float) -> float:
    """Largest penetration max(0, -min g) of deformed points (M, 3) into the sphere (length)."""
    if len(points) == 0:
        return 0.0
    g = np.linalg.norm(points - centre, axis=1) - radius
    return float(max(0.0, -g.min()))


# -- validation: Hertz contact of a rigid sphere on an elastic half-space ------------------


def hertz_force(E: float, nu: float, R: float, depth):
    """Hertz's normal force of a rigid sphere pressed into an elastic half-space (N).

    F = 4/3 E* sqrt(R) delta^(3/2),  E* = E / (1 - nu^2)  (rigid indenter), with contact
    radius a = sqrt(R delta) and mean pressure F / (pi a^2). Valid for delta << R.
    """
    return 4.0 / 3.0 * E / (1.0 - nu * nu) * np.sqrt(R) * np.asarray(depth, dtype=float) ** 1.5


def hertz_block(comm, *, half_width: float, height: float, fine_size: float, fine_radius: float,
                coarse_size: float, grading: float | None = None):
    """A block [-w, w]^2 x [-H, 0] meshed by gmsh, fine (``fine_size``) within
    ``fine_radius`` of the origin (the top centre), growing linearly to ``coarse_size``
    over ``grading`` (default ``fine_radius``): the half-space of :func:`hertz_force`.

    Returns a ``dolfinx.io.gmsh.MeshData`` with the physical groups "core" (volume),
    "support" (the bottom face z = -H) and "free" (the rest of the boundary).
    """
    import gmsh

    grading = fine_radius if grading is None else grading
    if comm.rank == 0:
        started = gmsh.isInitialized()
        if not started:
            gmsh.initialize(interruptible=False)
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("hertz_block")
        occ = gmsh.model.occ
        box = occ.addBox(-half_width, -half_width, -height, 2 * half_width, 2 * half_width, height)
        occ.synchronize()
        faces = [t for _, t in gmsh.model.getBoundary([(3, box)], oriented=False)]
        bottom = [f for f in faces if abs(gmsh.model.occ.getCenterOfMass(2, f)[2] + height) < 1e-9 * height]
        gmsh.model.addPhysicalGroup(3, [box], tag=1, name="core")
        gmsh.model.addPhysicalGroup(2, [f for f in faces if f not in bottom], tag=1, name="free")
        gmsh.model.addPhysicalGroup(2, bottom, tag=2, name="support")
        point = occ.addPoint(0.0, 0.0, 0.0)
        occ.synchronize()
        fld = gmsh.model.mesh.field
        dist = fld.add("Distance")
        fld.setNumbers(dist, "PointsList", [point])
        thr = fld.add("Threshold")
        fld.setNumber(thr, "InField", dist)
        fld.setNumber(thr, "SizeMin", fine_size)
        fld.setNumber(thr, "SizeMax", coarse_size)
        fld.setNumber(thr, "DistMin", fine_radius)
        fld.setNumber(thr, "DistMax", fine_radius + grading)
        fld.setAsBackgroundMesh(thr)
        for key in ("Mesh.MeshSizeExtendFromBoundary", "Mesh.MeshSizeFromPoints",
                    "Mesh.MeshSizeFromCurvature"):
            gmsh.option.setNumber(key, 0)
        gmsh.model.mesh.embed(0, [point], 2, [f for f in faces
                                              if abs(gmsh.model.occ.getCenterOfMass(2, f)[2]) < 1e-9][0])
        gmsh.model.mesh.generate(3)
    try:
        data = dolfinx.io.gmsh.model_to_mesh(gmsh.model if comm.rank == 0 else None, comm, 0, gdim=3)
    finally:
        if comm.rank == 0:
            gmsh.model.remove()
            if not started:
                gmsh.finalize()
    return data
