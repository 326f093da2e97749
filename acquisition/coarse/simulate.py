"""A stand-in for the real-time simulator: the scene's coarse model under the coarse coupling.

The run-time coarse state must be built the way the examples' coarse counterparts were
(docs/METHOD.md §9). :class:`CoarseSimulator` does exactly that on the scene's coarse mesh
with the scene's coarse model (linear elastic by default): for a contact point p and the
tool's motion delta it asks the coupling (``ddenrich.runtime.Coupling``, the scene's
``coarse.coupling``: what a real simulator would call) for the linear constraints on the
coarse surface nodes and solves under them
(:meth:`~ddenrich.acquisition.coarse.model.CoarseModel.solve_coupled`; the clamped stiffness is
factorised once, a frame costs 3C back-substitutions). Used by the runtime demo of
``ddenrich run``, ``import-example`` and the held-out yardstick.

:meth:`CoarseSimulator.touch` keeps the older sphere rule (the nodes inside the sphere,
pushed onto it; :func:`~ddenrich.acquisition.coarse.rules.sphere_constraint`) for callers that
place the sphere itself.
"""

from __future__ import annotations

import numpy as np

from ddenrich.runtime import Coupling, tool_motion

from .model import CoarseModel
from .rules import scene_coupling, sphere_constraint

__all__ = ["CoarseSimulator"]


class CoarseSimulator:
    """The scene's coarse model driven by a tool contact, one solve per frame.

    Parameters
    ----------
    coarse_mesh : SceneMesh or MeshData
        The scene's coarse mesh (``meshing.build_coarse_mesh``).
    cfg : SceneConfig
        ``coarse`` (model, degree, coupling), ``object`` (materials, support),
        ``tool.params.radius``.
    coupling : ddenrich.runtime.Coupling, optional
        Default: the scene's (:func:`~ddenrich.acquisition.coarse.rules.scene_coupling`); a
        loaded model's ``Enricher(...).coupling`` is the same.
    """

    def __init__(self, coarse_mesh, cfg, coupling: Coupling | None = None):
        data = getattr(coarse_mesh, "data", coarse_mesh)
        self.model = CoarseModel(data, cfg)
        self.radius = float(cfg.tool.params.radius)
        self.coupling = coupling if coupling is not None else scene_coupling(cfg)
        if self.coupling is None:
            raise ValueError("coarse.coupling: 'patch' needs a fine solve and cannot drive a simulator; "
                             "choose kernel, barycentric or tool")

    @property
    def vertex_points(self) -> np.ndarray:
        """(P, 3) mesh vertices, the rows of every returned displacement."""
        return self.model.vertex_points

    @property
    def surface(self):
        """The coarse model's free surface (:class:`~ddenrich.runtime.CoarseSurface`)."""
        return self.model.coarse_surface

    def constraints(self, point, motion):
        """The coupling's constraints for a contact at ``point`` moved by ``motion``."""
        return self.coupling.constraints(point, motion, self.surface)

    def apply(self, point, motion) -> np.ndarray:
        """Coarse displacement (P, 3) at the mesh vertices: contact ``point`` moved by ``motion`` (3,)."""
        step, u = self.model.solve_coupled(self.constraints(point, motion))
        if not step.converged:
            raise RuntimeError(f"coarse simulator: the {self.model.model} solve did not converge "
                               f"({step.reason}) with the contact at {np.asarray(point).tolist()}")
        return self.model.vertex_values(u)

    def press(self, point, normal, depth: float, *, drag=None) -> np.ndarray:
        """The tool pressed ``depth`` deep at ``point`` along ``-normal`` (then dragged by ``drag``): (P,
        3)."""
        return self.apply(point, tool_motion(normal, depth, drag))

    def touch(self, centre, *, radius: float | None = None, contact=None, normal=None, depth=None,
              direction=None) -> np.ndarray:
        """Coarse displacement (P, 3) with the nodes inside a sphere at ``centre`` pushed onto it.

        The older sphere rule (:func:`~ddenrich.acquisition.coarse.rules.sphere_constraint`),
        independent of the scene's coupling. ``direction``: the tool's motion (default
        -normal when a normal is given, else the radial rule).
        """
        if direction is None and normal is not None:
            direction = -np.asarray(normal, dtype=np.float64)
        chosen, values = sphere_constraint(self.model.surface_points, centre, radius or self.radius,
                                           contact, normal, depth, direction)
        step, u = self.model.solve(chosen, values)
        if not step.converged:
            raise RuntimeError(f"coarse simulator: the {self.model.model} solve did not converge "
                               f"({step.reason}) with the tool at {np.asarray(centre).tolist()}")
        return self.model.vertex_values(u)
