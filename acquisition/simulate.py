"""A stand-in for the real-time simulator: the coarse model with the tool as a hard constraint.

The paper's run-time coarse simulation imposes the tool's collision points as hard
constraints (paper §3). :class:`CoarseSimulator` does that on the scene's coarse mesh with the
scene's coarse model (linear elastic by default): for a rigid sphere of centre c and
radius R that moved along the unit direction m (a press: m = -n) by the depth, every
free-surface node X it swept (inside it, or passed through by it) is carried along m onto
its front surface, u(X) = t m with t = sqrt(R^2 - rho^2) - (X - c).m and rho the distance
of X from the sphere's axis of motion (without a direction, radially: u = c + R (X - c)/|X - c| - X); when the sphere
touches no node (a shallow press between nodes) the node nearest the contact is pushed by
the depth along -n, so the model always feels the tool.

The radial rule is wrong for presses as deep as the radius or deeper: a node at the centre
level goes sideways, one below the centre goes *up* (an inverted dent). Measured on the
pillow (R = 2 cm) at its acquisition points, the radial rule gave the stand-in's
deformation descriptor 0.25-0.5 of the acquisition's norm at 2-3 cm, and the opposite sign
at 3 cm; carried along m, every depth agrees. Used by the runtime demo of ``ddenrich run`` and by ``import-example``.
"""

from __future__ import annotations

import numpy as np

from .coarse import CoarseModel, sphere_constraint

__all__ = ["CoarseSimulator", "sphere_constraint"]


class CoarseSimulator:
    """The scene's coarse model driven by a rigid sphere, one solve per frame.

    Parameters
    ----------
    coarse_mesh : SceneMesh or MeshData
        The scene's coarse mesh (``meshing.build_coarse_mesh``).
    cfg : SceneConfig
        ``coarse`` (model, degree), ``object`` (materials, support), ``tool.params.radius``.
    """

    def __init__(self, coarse_mesh, cfg):
        data = getattr(coarse_mesh, "data", coarse_mesh)
        self.model = CoarseModel(data, cfg)
        self.radius = float(cfg.tool.params.radius)

    @property
    def vertex_points(self) -> np.ndarray:
        """(P, 3) mesh vertices, the rows of every returned displacement."""
        return self.model.vertex_points

    def touch(self, centre, *, radius: float | None = None, contact=None, normal=None, depth=None,
              direction=None) -> np.ndarray:
        """Coarse displacement (P, 3) at the mesh vertices with the sphere at ``centre``.

        ``direction``: the tool's motion (default -normal when a normal is given, else the
        radial rule; :func:`sphere_constraint`)."""
        if direction is None and normal is not None:
            direction = -np.asarray(normal, dtype=np.float64)
        chosen, values = sphere_constraint(self.model.surface_points, centre, radius or self.radius,
                                           contact, normal, depth, direction)
        step, u = self.model.solve(chosen, values)
        if not step.converged:
            raise RuntimeError(f"coarse simulator: the {self.model.model} solve did not converge "
                               f"({step.reason}) with the tool at {np.asarray(centre).tolist()}")
        return self.model.vertex_values(u)

    def press(self, point, normal, depth: float, *, radius: float | None = None) -> np.ndarray:
        """The sphere pressed ``depth`` deep at ``point`` along the inward normal: (P, 3)."""
        R = radius or self.radius
        n = np.asarray(normal, dtype=np.float64)
        n = n / np.linalg.norm(n)
        centre = np.asarray(point, dtype=np.float64) + (R - depth) * n
        return self.touch(centre, radius=R, contact=point, normal=n, depth=depth)
