"""A stand-in for the real-time simulator: the coarse model with the tool as a hard constraint.

The paper's run-time coarse simulation imposes the tool's collision points as hard
constraints (§3). :class:`CoarseSimulator` does that on the scene's coarse mesh with the
scene's coarse model (linear elastic by default): for a rigid sphere of centre c and
radius R, every free-surface node X inside it is moved radially onto its surface,
u(X) = c + R (X - c)/|X - c| - X; when the sphere touches no node (a shallow press between
nodes) the node nearest the contact is pushed by the depth along -n, so the model always
feels the tool. Used by the runtime demo of ``ddenrich run`` and by ``import-example``.
"""

from __future__ import annotations

import numpy as np

from .coarse import CoarseModel

__all__ = ["CoarseSimulator", "sphere_constraint"]


def sphere_constraint(points: np.ndarray, centre, radius: float, contact=None, normal=None, depth=None):
    """Nodes inside a sphere and their displacement onto its surface.

    Parameters
    ----------
    points : ndarray of shape (F, 3)
        Free-surface nodes (rest positions).
    centre : array_like of shape (3,)
    radius : float
    contact, normal : array_like of shape (3,), optional
        Contact point and outward normal, for the fallback when no node is inside.
    depth : float, optional
        Indentation depth of the fallback.

    Returns
    -------
    chosen : ndarray of bool, shape (F,)
    values : ndarray of shape (F, 3)
    """
    X = np.asarray(points, dtype=np.float64)
    c = np.asarray(centre, dtype=np.float64)
    r = X - c
    dist = np.linalg.norm(r, axis=1)
    chosen = dist < radius
    values = np.zeros_like(X)
    # radial directions; a node at the centre (a press as deep as the radius) goes down the
    # inward normal, onto the sphere's lowest point
    direction = np.zeros_like(X)
    far = dist > 1e-9 * radius
    direction[far] = r[far] / dist[far, None]
    if normal is not None:
        direction[~far] = -np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)
    inside = np.flatnonzero(chosen & (far | (normal is not None)))
    values[inside] = c + radius * direction[inside] - X[inside]
    if not chosen.any() and contact is not None and depth is not None and depth > 0:
        k = int(np.argmin(np.linalg.norm(X - np.asarray(contact), axis=1)))
        chosen[k] = True
        values[k] = -depth * np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)
    return chosen, values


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

    def touch(self, centre, *, radius: float | None = None, contact=None, normal=None, depth=None) -> np.ndarray:
        """Coarse displacement (P, 3) at the mesh vertices with the sphere at ``centre``."""
        chosen, values = sphere_constraint(self.model.surface_points, centre, radius or self.radius,
                                           contact, normal, depth)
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
