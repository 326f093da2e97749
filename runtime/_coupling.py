"""The coarse coupling: how a tool contact constrains the coarse (real-time) model.

The detail an example stores is only reusable if the run-time simulator builds the coarse
state the way the acquisition did (docs/METHOD.md §9). This module is that contract, in
numpy only: given the contact point, the tool's motion and the coarse surface, a coupling
returns **linear equality constraints on the coarse surface nodes' displacements**,

    sum_k W[c, k] u[nodes[k]] = targets[c]        c = 0..C-1 (each a vector in R^3)

(:class:`CoarseConstraints`). The acquisition's coarse counterpart
(``ddenrich.acquisition.coarse.model``) and the stand-in simulator impose exactly these; a
simulator author imposes them in their own coarse model, for instance with Lagrange
multipliers (solve ``[[K, C^T], [C, 0]] [u, lam] = [f, t]`` with ``C = W (x) I_3`` on the
nodes' degrees of freedom), which is what ddenrich does, or approximately with stiff
penalty springs ``k |sum_k W_ck u_k - t_c|^2``.

Couplings (:data:`COUPLINGS`):

``kernel`` (default)
    One vector constraint: the kernel-weighted mean displacement of the surface nodes
    within ``width`` of the contact point p equals the tool's motion,
    ``sum_k phi_k u_k / sum_k phi_k = delta``, with the Wendland C2 kernel
    ``phi(r) = (1 - r)^4 (4 r + 1)``, ``r = |X_k - p| / width`` (only nodes on the
    contacted side, ``n_k . n > 0``). Its Lagrange multiplier is a smooth pressure of
    width ``width``. The constraint is a continuous function of p (a node enters with
    weight 0), so the coarse state, and the detail, vary continuously as the contact
    slides; with ``width`` of at least ~1.5 coarse spacings it hardly depends on where p
    sits relative to the nodes.
``barycentric``
    The paper's abstraction of the contact as one point (paper §3; SOFA's barycentric contact
    mapping): p is located on its coarse surface triangle with barycentric weights
    lambda, and ``sum_k lambda_k u_k = delta`` on the triangle's three nodes. Continuous
    in p (a vertex leaving the triangle has weight 0), but the dent is as narrow as one
    element and its shape changes with p's position inside the triangle.
``tool``
    The nodes the sphere swept on its way in, carried along the press onto its front
    surface, then moved with the tool by a drag (each node a Dirichlet constraint: one row
    of W per node, with a single 1). Discontinuous in p: a node is caught or not.

The tool's motion ``delta`` is the displacement of the tool since first contact: a press
of depth d along the inward normal is ``-d n``; a press followed by a drag s along the
tangent t is ``-d n + s t``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ddenrich.descriptors import as_positive_float, as_real_array

from ._surface import closest_on_triangles

__all__ = ["COUPLINGS", "DEFAULT_COUPLING", "CoarseConstraints", "CoarseSurface", "Coupling", "wendland",
           "sphere_sweep", "tool_motion", "split_motion", "coupling_from_scene"]

#: The couplings a scene can choose (``coarse.coupling``).
COUPLINGS = ("kernel", "barycentric", "tool")
DEFAULT_COUPLING = "kernel"


def wendland(r: np.ndarray) -> np.ndarray:
    """The Wendland C2 kernel ``(1 - r)^4 (4 r + 1)`` for ``r < 1``, 0 beyond (phi(0) = 1)."""
    r = np.asarray(r, dtype=np.float64)
    s = np.clip(1.0 - r, 0.0, None)
    return s**4 * (4.0 * r + 1.0)


def tool_motion(normal, depth: float, drag=None) -> np.ndarray:
    """The tool's displacement since first contact: ``-depth n + drag`` (drag tangential, (3,))."""
    n = _unit(normal, "normal")
    delta = -float(depth) * n
    if drag is not None:
        delta = delta + np.asarray(drag, dtype=np.float64)
    return delta


def split_motion(delta, normal) -> tuple[float, np.ndarray]:
    """``(depth, drag)`` of a tool motion: ``depth = -delta . n``, drag its tangential part."""
    n = _unit(normal, "normal")
    d = np.asarray(delta, dtype=np.float64)
    depth = -float(d @ n)
    return depth, d + depth * n


@dataclass(frozen=True)
class CoarseConstraints:
    """Linear equality constraints ``sum_k weights[c, k] u[nodes[k]] = targets[c]``.

    Attributes
    ----------
    nodes : ndarray of int, shape (K,)
        Indices into the surface points the coupling was given.
    weights : ndarray of shape (C, K)
        Each row one vector constraint (dimensionless).
    targets : ndarray of shape (C, 3)
        Prescribed values (length).
    coupling : str
        The coupling that made them.
    """

    nodes: np.ndarray
    weights: np.ndarray
    targets: np.ndarray
    coupling: str

    @property
    def n_constraints(self) -> int:
        return int(self.weights.shape[0])

    @property
    def is_dirichlet(self) -> bool:
        """One node per constraint with weight 1: plain prescribed displacements."""
        W = self.weights
        return W.shape[0] == W.shape[1] and bool(np.array_equal(W, np.eye(W.shape[0])))

    def residual(self, displacement) -> np.ndarray:
        """``W u[nodes] - targets`` (C, 3) for the surface displacement (F, 3) it refers to."""
        u = np.asarray(displacement, dtype=np.float64)
        return self.weights @ u[self.nodes] - self.targets

    def concatenate(self, other: "CoarseConstraints") -> "CoarseConstraints":
        """Both sets at once (several contacts): nodes merged, rows stacked."""
        nodes = np.union1d(self.nodes, other.nodes)
        W = np.zeros((self.n_constraints + other.n_constraints, len(nodes)))
        W[: self.n_constraints, np.searchsorted(nodes, self.nodes)] = self.weights
        W[self.n_constraints:, np.searchsorted(nodes, other.nodes)] = other.weights
        return CoarseConstraints(nodes, W, np.vstack([self.targets, other.targets]),
                                 self.coupling if self.coupling == other.coupling else "mixed")


class CoarseSurface:
    """The free surface of a coarse model, as a coupling sees it.

    Parameters
    ----------
    points : array_like of shape (F, 3)
        Rest positions of the nodes a constraint may act on (not the clamped support).
    normals : array_like of shape (F, 3)
        Their outward normals (normalised here).
    triangles : array_like of int, shape (T, 3), optional
        Surface triangles into ``points``. With them a contact is projected onto the
        closest triangle and its normal interpolated (continuous in p); without, the
        nearest node's position and normal are used.
    """

    def __init__(self, points, normals, triangles=None):
        self.points = as_real_array(points, "points", (None, 3))
        if len(self.points) == 0:
            raise ValueError("points: expected at least one coarse surface node, got none")
        N = as_real_array(normals, "normals", (len(self.points), 3))
        length = np.sqrt((N * N).sum(axis=1))
        if (length <= 0).any():
            raise ValueError("normals: expected non-zero normals, got a zero normal at node "
                             f"{int(np.argmin(length))}")
        self.normals = N / length[:, None]
        self.triangles = None
        if triangles is not None:
            T = np.asarray(triangles)
            if T.ndim != 2 or T.shape[1] != 3 or T.dtype.kind not in "iu":
                raise ValueError(f"triangles: expected an integer array of shape (T, 3), got {T.dtype} "
                                 f"{T.shape}")
            if T.size and (T.min() < 0 or T.max() >= len(self.points)):
                raise ValueError(f"triangles: expected indices in 0..{len(self.points) - 1}, got "
                                 f"{T.min()}..{T.max()}")
            self.triangles = np.ascontiguousarray(T, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.points)

    def locate(self, contact_point):
        """``(q, normal, triangle, bary)``: p projected onto the surface.

        With triangles: the closest point q of the closest triangle (index ``triangle``,
        barycentric weights ``bary``) and the barycentric blend of its corners' normals;
        without: the nearest node (``triangle`` and ``bary`` None).
        """
        p = as_real_array(contact_point, "contact_point", (3,))
        if self.triangles is None or len(self.triangles) == 0:
            k = int(np.argmin(((self.points - p) ** 2).sum(axis=1)))
            return self.points[k].copy(), self.normals[k].copy(), None, None
        T = self.triangles
        X = self.points
        dist2, bary = closest_on_triangles(p, X[T[:, 0]], X[T[:, 1]], X[T[:, 2]])
        t = int(np.argmin(dist2))
        lam = bary[t]
        q = lam @ X[T[t]]
        n = lam @ self.normals[T[t]]
        norm = float(np.sqrt(n @ n))
        n = n / norm if norm > 0 else self.normals[T[t][int(np.argmax(lam))]]
        return q, n, t, lam


class Coupling:
    """A coarse coupling (module docstring) with its parameters.

    Parameters
    ----------
    name : {"kernel", "barycentric", "tool"}
    width : float, optional
        Kernel support radius (length); required for "kernel".
    tool_radius : float, optional
        The sphere's radius (length); required for "tool", recorded for the others (a
        simulator that keeps the enriched surface out of the tool needs it).
    """

    def __init__(self, name: str = DEFAULT_COUPLING, *, width: float | None = None,
                 tool_radius: float | None = None):
        if name not in COUPLINGS:
            raise ValueError(f"coupling: expected one of {', '.join(COUPLINGS)}, got {name!r}")
        self.name = name
        self.width = None if width is None else as_positive_float(width, "width")
        self.tool_radius = None if tool_radius is None else as_positive_float(tool_radius, "tool_radius")
        if name == "kernel" and self.width is None:
            raise ValueError("width: the kernel coupling needs its support radius (a length), got None")
        if name == "tool" and self.tool_radius is None:
            raise ValueError("tool_radius: the tool coupling needs the sphere's radius (a length), got None")

    def __repr__(self) -> str:
        extra = {"kernel": f", width={self.width:g}",
                 "tool": f", tool_radius={self.tool_radius:g}"}.get(self.name, "")
        return f"Coupling({self.name!r}{extra})"

    def __eq__(self, other) -> bool:
        return isinstance(other, Coupling) and self.to_dict() == other.to_dict()

    def to_dict(self) -> dict:
        """The parameters as stored with a model (``Coupling.from_dict`` reads them back)."""
        out = {"name": self.name}
        if self.width is not None:
            out["width"] = float(self.width)
        if self.tool_radius is not None:
            out["tool_radius"] = float(self.tool_radius)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> "Coupling":
        if not isinstance(data, dict) or "name" not in data:
            raise ValueError(f"coupling: expected a dict with a 'name', got {data!r}")
        return cls(data["name"], width=data.get("width"), tool_radius=data.get("tool_radius"))

    def constraints(self, contact_point, motion, surface) -> CoarseConstraints:
        """The constraints of one contact on the coarse surface nodes.

        Parameters
        ----------
        contact_point : array_like of shape (3,)
            The contact point p on the coarse surface (rest configuration); it is
            projected onto ``surface`` first (:meth:`CoarseSurface.locate`).
        motion : array_like of shape (3,)
            The tool's displacement since first contact (:func:`tool_motion`).
        surface : CoarseSurface
            The coarse model's free surface nodes (``nodes`` index its points), their
            normals and, for "barycentric", its triangles.

        Returns
        -------
        CoarseConstraints
        """
        if not isinstance(surface, CoarseSurface):
            raise TypeError(f"surface: expected a CoarseSurface, got {type(surface).__name__}")
        delta = as_real_array(motion, "motion", (3,))
        q, normal, tri, bary = surface.locate(contact_point)
        if self.name == "kernel":
            return self._kernel(q, delta, surface, normal)
        if self.name == "barycentric":
            if tri is None:
                raise ValueError("surface: the barycentric coupling needs the coarse surface triangles")
            nodes, order = np.unique(surface.triangles[tri], return_index=True)
            w = np.asarray(bary, dtype=np.float64)[order][None, :]
            return CoarseConstraints(nodes.astype(np.int64), w, delta[None, :].copy(), "barycentric")
        return self._tool(q, delta, surface.points, normal)

    # -- the couplings -------------------------------------------------------------------

    def _kernel(self, p, delta, surface, normal) -> CoarseConstraints:
        X = surface.points
        d = np.sqrt(((X - p) ** 2).sum(axis=1))
        side = surface.normals @ normal > 0.0
        phi = np.where(side, wendland(d / self.width), 0.0)
        nodes = np.flatnonzero(phi > 0.0)
        if nodes.size == 0:  # no node within the support: the nearest node carries the tool
            nodes = np.array([int(np.argmin(np.where(side, d, np.inf)))])
            w = np.ones((1, 1))
        else:
            w = (phi[nodes] / phi[nodes].sum())[None, :]
        return CoarseConstraints(nodes, w, delta[None, :].copy(), "kernel")

    def _tool(self, p, delta, X, n) -> CoarseConstraints:
        depth, drag = split_motion(delta, n)
        R = self.tool_radius
        pressed = p + (R - depth) * n
        chosen, values = sphere_sweep(X, pressed, R, -n, depth)
        if not chosen.any() and depth > 0:  # a shallow press between nodes: the nearest node
            k = int(np.argmin(((X - p) ** 2).sum(axis=1)))
            chosen[k] = True
            values[k] = -depth * n
        nodes = np.flatnonzero(chosen)
        targets = values[nodes] + drag
        return CoarseConstraints(nodes, np.eye(len(nodes)), targets, "tool")


def sphere_sweep(points: np.ndarray, centre, radius: float, direction,
                 travel: float) -> tuple[np.ndarray, np.ndarray]:
    """The nodes a sphere swept moving ``travel`` along ``direction`` to ``centre``, carried onto it.

    A node X is swept when it lies within ``radius`` of the axis of motion m, not ahead of
    the sphere and not farther behind its rear surface than the travel. It is carried along
    m onto the sphere's front surface: ``u = (sqrt(R^2 - rho^2) - (X - c) . m) m`` (rho: the
    distance of X from the axis).

    Returns
    -------
    chosen : ndarray of bool, shape (F,)
    values : ndarray of shape (F, 3)
    """
    X = np.asarray(points, dtype=np.float64)
    r = X - np.asarray(centre, dtype=np.float64)
    m = _unit(direction, "direction")
    b = r @ m
    rho2 = np.maximum((r * r).sum(axis=1) - b * b, 0.0)
    half = np.sqrt(np.maximum(radius * radius - rho2, 0.0))
    travel = max(float(travel), 0.0)
    chosen = (rho2 < radius * radius) & (b < half) & (b > -half - travel)
    values = np.zeros_like(X)
    values[chosen] = (half[chosen] - b[chosen])[:, None] * m
    return chosen, values


def _unit(v, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(3)
    n = float(np.sqrt(a @ a))
    if not np.isfinite(n) or n == 0.0:
        raise ValueError(f"{name}: expected a non-zero finite vector, got {a.tolist()}")
    return a / n


def coupling_from_scene(scene: dict | None) -> dict | None:
    """The coupling a scene's examples were made with, as :meth:`Coupling.to_dict` (None: unknown / patch).

    Reads the scene config stored with a database: ``coarse.coupling`` (or the older
    ``coarse.constraint``; a database made before couplings existed used "tool"), the
    kernel width ``coarse.kernel_width * mesh.coarse_size`` and ``tool.radius``.
    """
    if not isinstance(scene, dict):
        return None
    coarse = scene.get("coarse") or {}
    name = coarse.get("constraint") or coarse.get("coupling") or "tool"
    if name not in COUPLINGS:
        return None
    out = {"name": name}
    if name == "kernel":
        size = (scene.get("mesh") or {}).get("coarse_size")
        if size is None:
            return None
        out["width"] = float(coarse.get("kernel_width", 1.5)) * float(size)
    radius = (scene.get("tool") or {}).get("radius")
    if radius is not None:
        out["tool_radius"] = float(radius)  # the tool the examples were made with (every coupling)
    elif name == "tool":
        return None
    return out
