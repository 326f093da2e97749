"""Which coarse surface nodes a tool constrains, and to what (the rules of ``coarse.coupling``).

:func:`scene_coupling` builds the scene's :class:`~ddenrich.runtime.Coupling` (the run-time
contract; its constraints are solved by
:meth:`ddenrich.acquisition.coarse.model.CoarseModel.solve_constraints`);
:func:`patch_nodes` is the rule of ``coarse.coupling = "patch"`` (the coarse nodes in the
fine contact patch) and :func:`sphere_constraint` the older sphere rule. numpy only; the
physics and the choice of rule are described in :mod:`ddenrich.acquisition.coarse.model`.
"""

from __future__ import annotations

import numpy as np

from ddenrich.runtime import Coupling, sphere_sweep

__all__ = ["patch_nodes", "scene_coupling", "sphere_constraint"]


def scene_coupling(cfg) -> Coupling | None:
    """The scene's coarse coupling as a :class:`~ddenrich.runtime.Coupling` (None for "patch").

    ``coarse.coupling`` (or its older name ``coarse.constraint`` when set); the kernel's
    width is ``coarse.kernel_width`` coarse spacings (``mesh.coarse_size``), the tool's
    radius ``tool.radius``.
    """
    name = cfg.coarse.effective_coupling
    if name == "patch":
        return None
    if name == "kernel":
        return Coupling("kernel", width=cfg.coarse.kernel_width * cfg.mesh.coarse_size)
    if name == "tool":
        return Coupling("tool", tool_radius=float(cfg.tool.params.radius))
    return Coupling(name)


def sphere_constraint(points: np.ndarray, centre, radius: float, contact=None, normal=None, depth=None,
                      direction=None):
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
    direction : array_like of shape (3,), optional
        The tool's direction of motion m (it travelled ``depth`` along m): a node it swept is
        carried along m onto the sphere's front surface (the larger root t of
        |X + t m - c| = R). Without it, the nodes inside, radially.

    Returns
    -------
    chosen : ndarray of bool, shape (F,)
    values : ndarray of shape (F, 3)
    """
    X = np.asarray(points, dtype=np.float64)
    c = np.asarray(centre, dtype=np.float64)
    r = X - c
    dist = np.linalg.norm(r, axis=1)
    values = np.zeros_like(X)
    if direction is not None:
        # swept: what the sphere passed through on its way, carried along m onto it
        travel = float(depth) if depth is not None and depth > 0 else 0.0
        chosen, values = sphere_sweep(X, c, radius, direction, travel)
    else:
        # radially onto the sphere; a node at the centre goes down the inward normal
        chosen = dist < radius
        radial = np.zeros_like(X)
        far = dist > 1e-9 * radius
        radial[far] = r[far] / dist[far, None]
        if normal is not None:
            radial[~far] = -np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)
        inside = np.flatnonzero(chosen & (far | (normal is not None)))
        values[inside] = c + radius * radial[inside] - X[inside]
    if not chosen.any() and contact is not None and depth is not None and depth > 0:
        k = int(np.argmin(np.linalg.norm(X - np.asarray(contact), axis=1)))
        chosen[k] = True
        values[k] = -depth * np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)
    return chosen, values


def patch_nodes(points: np.ndarray, surface_points: np.ndarray, contact: np.ndarray, h: float) -> np.ndarray:
    """Which coarse surface nodes lie in the fine contact patch.

    Parameters
    ----------
    points : ndarray of shape (M, 3)
        Coarse free-surface nodes (rest positions).
    surface_points : ndarray of shape (S, 3)
        Fine surface vertices (rest positions).
    contact : ndarray of shape (S,), bool
        The fine contact patch.
    h : float
        Fine element size: a node farther than h from every fine surface vertex is out.

    Returns
    -------
    ndarray of shape (M,), bool
        Nodes whose nearest fine surface vertex is in the patch (within h); when there is
        none but the patch is not empty, the one node nearest to the patch.
    """
    chosen = np.zeros(len(points), dtype=bool)
    if not contact.any() or len(points) == 0:
        return chosen
    patch = surface_points[contact]
    centre = patch.mean(axis=0)
    reach = np.linalg.norm(patch - centre, axis=1).max() + 2 * h
    near = np.flatnonzero(np.linalg.norm(points - centre, axis=1) <= reach)
    for start in range(0, len(near), 256):
        rows = near[start : start + 256]
        d2 = ((points[rows, None, :] - surface_points[None, :, :]) ** 2).sum(axis=2)
        j = np.argmin(d2, axis=1)
        chosen[rows] = contact[j] & (d2[np.arange(len(rows)), j] <= h * h)
    if not chosen.any():
        d2 = ((points[:, None, :] - patch[None, :, :]) ** 2).sum(axis=2).min(axis=1)
        chosen[int(np.argmin(d2))] = True
    return chosen
