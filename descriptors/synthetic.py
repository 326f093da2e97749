"""Synthetic objects and deformation fields for tests and experiments.

* ``box_tet_mesh``: a structured tetrahedral mesh of an axis-aligned box (six tets per
  grid cell, Kuhn subdivision), optionally with jittered interior nodes.
* ``TABLE1_MODES`` / ``table1_displacement``: the eight synthetic deformations of the
  paper's Table 1 (6.2) on a cube of edge 2 centred at the origin, contact at the top
  centre (0, 0, 1) with normal +z (docs/METHOD.md §12.2).
* ``deformation_mode_table``: the whole Table-1 experiment, the matrix of pairwise
  deformation distances of the eight modes, each descriptor in its own stamping frame.

Everything here is numpy only and deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._deformation import deformation_descriptor
from ._distance import deformation_distance
from ._frame import stamping_frame
from ._mesh import mesh_quadrature
from ._site import site_descriptor
from ._validation import as_choice, as_points, as_positive_float

__all__ = [
    "box_tet_mesh",
    "TABLE1_MODES",
    "TABLE1_CONTACT",
    "TABLE1_NORMAL",
    "table1_displacement",
    "DeformationModeTable",
    "deformation_mode_table",
]

#: The eight deformation modes of Table 1, in the paper's order.
TABLE1_MODES = (
    "rest",
    "bent up",
    "bent down",
    "twisted",
    "tapered",
    "stretched",
    "dented",
    "dented rotated",
)
#: Contact point (top centre) and outward normal of the Table-1 cube [-1, 1]^3.
TABLE1_CONTACT = np.array([0.0, 0.0, 1.0])
TABLE1_NORMAL = np.array([0.0, 0.0, 1.0])
TABLE1_CONTACT.setflags(write=False)
TABLE1_NORMAL.setflags(write=False)

# Kuhn subdivision of the unit cube: the six tets sharing the diagonal (0,0,0)-(1,1,1),
# one per permutation of the axes; corner index = x + 2 y + 4 z.
_KUHN = np.array(
    [[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]]
)


def box_tet_mesh(lower, upper, divisions, *, jitter=0.0, rng=None):
    """Structured tetrahedral mesh of the box [lower, upper].

    Parameters
    ----------
    lower, upper : array_like of shape (3,)
        Opposite corners, lower < upper componentwise.
    divisions : int or sequence of 3 ints
        Grid cells per axis (>= 1).
    jitter : float, default 0.0
        Interior nodes are moved by up to ``jitter`` times the cell size per axis
        (uniformly at random; < 0.25 keeps every tet positive). Boundary nodes stay on
        the boundary (they move only within their face / edge).
    rng : numpy.random.Generator, optional
        Required when ``jitter > 0``.

    Returns
    -------
    nodes : ndarray of shape ((n_x + 1)(n_y + 1)(n_z + 1), 3)
    tets : ndarray of shape (6 n_x n_y n_z, 4), intp
        Positively oriented.
    """
    lower = np.asarray(lower, dtype=np.float64)
    upper = np.asarray(upper, dtype=np.float64)
    if lower.shape != (3,) or upper.shape != (3,) or np.any(upper <= lower):
        raise ValueError(f"lower and upper must be (3,) with lower < upper; got {lower} and {upper}")
    n = np.broadcast_to(np.asarray(divisions), (3,)).astype(int)
    if np.any(n < 1):
        raise ValueError(f"divisions must be >= 1; got {divisions}")
    axes = [np.linspace(lower[k], upper[k], n[k] + 1) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    index = np.arange(grid[..., 0].size).reshape(grid.shape[:3])
    if jitter:
        if rng is None:
            raise ValueError("rng is required when jitter > 0")
        step = (upper - lower) / n
        shift = rng.uniform(-jitter, jitter, grid.shape) * step
        for k in range(3):
            on_face = np.zeros(grid.shape[:3], dtype=bool)
            on_face[(slice(None),) * k + (0,)] = True
            on_face[(slice(None),) * k + (-1,)] = True
            shift[..., k][on_face] = 0.0
        grid = grid + shift
    nodes = grid.reshape(-1, 3)

    corners = np.empty(tuple(n) + (8,), dtype=np.intp)
    for c in range(8):
        dx, dy, dz = c & 1, (c >> 1) & 1, (c >> 2) & 1
        corners[..., c] = index[dx : dx + n[0], dy : dy + n[1], dz : dz + n[2]]
    tets = corners.reshape(-1, 8)[:, _KUHN].reshape(-1, 4)
    return nodes, _orient_positive(nodes, tets)


def _orient_positive(nodes, tets):
    x = nodes[tets]
    det = np.einsum("ij,ij->i", x[:, 1] - x[:, 0], np.cross(x[:, 2] - x[:, 0], x[:, 3] - x[:, 0]))
    tets = tets.copy()
    tets[det < 0] = tets[det < 0][:, [0, 2, 1, 3]]
    return tets


def table1_displacement(mode, points, *, amplitude=0.05, dent_angle=np.pi / 6):
    """Displacement field of one Table-1 deformation mode on the cube [-1, 1]^3.

    All modes are smooth fields of the rest positions X = (x, y, z); ``amplitude`` a
    (a length for the cube of edge 2, or an angle / strain where stated) sets their size:

    ``"rest"``        u = 0
    ``"bent up"``     bending about the y axis, neutral plane z = 0, curvature a:
                      u = (-a x z, 0, a x^2 / 2) (the ends of the top rise)
    ``"bent down"``   the opposite field of "bent up"
    ``"twisted"``     rotation about the z axis by theta(z) = a (z + 1) / 2 (a radians at
                      the top): u = Q_z(theta) (x, y, 0) - (x, y, 0)
    ``"tapered"``     cross-sections shrink towards the top: u = -a (z + 1) / 2 (x, y, 0)
    ``"stretched"``   uniform, volume-preserving (to first order) stretch along x by
                      strain a: u = a (x, -y / 2, -z / 2)
    ``"dented"``      an elongated dent at the contact: u_z = -a exp(-x^2 / (2 * 0.4^2)
                      - y^2 / (2 * 0.15^2)) exp(-(1 - z) / 0.3), long axis along x
    ``"dented rotated"`` the same dent turned by ``dent_angle`` about the normal through
                      the contact point: u(X) = u_dent(Q^T X)

    Parameters
    ----------
    mode : str
        One of ``TABLE1_MODES``.
    points : array_like of shape (M, 3)
    amplitude : float, default 0.05
    dent_angle : float, default pi / 6
        Rotation of "dented rotated" about the z axis (radians).

    Returns
    -------
    ndarray of shape (M, 3)
    """
    mode = as_choice(mode, "mode", TABLE1_MODES)
    X = as_points(points, "points")
    a = float(amplitude)
    x, y, z = X[:, 0], X[:, 1], X[:, 2]
    u = np.zeros_like(X)
    if mode in ("bent up", "bent down"):
        sign = 1.0 if mode == "bent up" else -1.0
        u[:, 0] = -sign * a * x * z
        u[:, 2] = sign * a * x * x / 2.0
    elif mode == "twisted":
        theta = a * (z + 1.0) / 2.0
        u[:, 0] = x * np.cos(theta) - y * np.sin(theta) - x
        u[:, 1] = x * np.sin(theta) + y * np.cos(theta) - y
    elif mode == "tapered":
        u[:, 0] = -a * (z + 1.0) / 2.0 * x
        u[:, 1] = -a * (z + 1.0) / 2.0 * y
    elif mode == "stretched":
        u[:, 0] = a * x
        u[:, 1] = -a * y / 2.0
        u[:, 2] = -a * z / 2.0
    elif mode in ("dented", "dented rotated"):
        angle = dent_angle if mode == "dented rotated" else 0.0
        c, s = np.cos(angle), np.sin(angle)
        xr, yr = c * x + s * y, -s * x + c * y  # Q^T X
        u[:, 2] = -a * np.exp(-0.5 * (xr / 0.4) ** 2 - 0.5 * (yr / 0.15) ** 2) * np.exp(-(1.0 - z) / 0.3)
    return u


@dataclass(frozen=True, eq=False)
class DeformationModeTable:
    """Result of ``deformation_mode_table``.

    Attributes
    ----------
    modes : tuple of str
    distances : ndarray of shape (8, 8)
        Pairwise deformation distances (unscaled d_u for metric "ncc").
    rules : tuple of str
        Stamping-frame rule of each mode.
    frames : ndarray of shape (8, 3, 3)
    norms : ndarray of shape (8,)
        ||mu|| of each mode.
    """

    modes: tuple
    distances: np.ndarray
    rules: tuple
    frames: np.ndarray
    norms: np.ndarray

    def format(self, scale=1.0, digits=2) -> str:
        """The matrix as text, entries multiplied by ``scale``."""
        width = max(len(m) for m in self.modes)
        head = " " * (width + 4) + " ".join(f"{k + 1:>{digits + 3}d}" for k in range(len(self.modes)))
        lines = [head]
        for i, mode in enumerate(self.modes):
            row = " ".join(f"{scale * d:>{digits + 3}.{digits}f}" for d in self.distances[i])
            lines.append(f"{i + 1:>2d} {mode:<{width}} {row}")
        return "\n".join(lines)


def deformation_mode_table(
    *, divisions=32, h=0.25, amplitude=0.05, dent_angle=np.pi / 6, order=2, metric="ncc"
):
    """Table 1 of the paper: distances between the eight synthetic deformation modes.

    The cube [-1, 1]^3 (edge 2) is meshed with ``box_tet_mesh(divisions)`` and the vertex
    quadrature; every mode's displacement (``table1_displacement``) gives a deformation
    descriptor at the top centre; each is written in its own stamping frame (normal +z,
    site descriptor of order 3, the mode's deformation descriptor) and the pairwise
    distances are taken with ``deformation_distance(metric=metric)``.

    Returns
    -------
    DeformationModeTable
    """
    h = as_positive_float(h, "h")
    nodes, tets = box_tet_mesh([-1.0] * 3, [1.0] * 3, divisions)
    points, volumes, _ = mesh_quadrature(nodes, tets)
    site = site_descriptor(points, volumes, TABLE1_CONTACT, h, order=3)
    vectors, rules, frames, norms = [], [], [], []
    for mode in TABLE1_MODES:
        u = table1_displacement(mode, points, amplitude=amplitude, dent_angle=dent_angle)
        mu = deformation_descriptor(points, volumes, u, TABLE1_CONTACT, h, order=order)
        B, rule = stamping_frame(TABLE1_NORMAL, site, mu, return_rule=True)
        local = mu.in_frame(B)
        vectors.append(local.vector)
        rules.append(rule)
        frames.append(B)
        norms.append(local.norm)
    V = np.array(vectors)
    D = deformation_distance(V[:, None, :], V[None, :, :], metric=metric)
    return DeformationModeTable(TABLE1_MODES, D, tuple(rules), np.array(frames), np.array(norms))
