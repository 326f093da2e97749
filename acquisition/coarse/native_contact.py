"""The simulator's own contact: what a user sees without ddenrich (the yardstick's baseline).

A real-time simulator that does not enrich resolves the tool against its coarse mesh
itself. Two common ways, both on the scene's linear-elastic coarse model:

- **"tool"**, the swept-node rule (:class:`ddenrich.runtime.Coupling` ``"tool"``): the nodes
  the sphere swept on its way in are carried onto its front surface and moved with the
  drag (projection contact);
- **"contact"**, frictionless node-on-sphere contact solved exactly (the limit of a penalty
  contact as its stiffness grows): the free surface nodes may not enter the sphere,
  ``g_k = |X_k + u_k - c| - R >= 0``, with compressive reactions only. An active set:
  every node inside the sphere gets the row ``n_k . u_k = n_k . u_k' - g_k'`` (the gap
  linearised at the last iterate u', ``n_k`` the outward direction from the centre), nodes
  whose reaction pulls (``lambda_k < 0``) leave the set, and the loop repeats until the set
  is stable, no node penetrates by more than ``tol`` R, the contact nodes lie on the sphere
  within ``tol`` R and their normals changed by less than ``tol`` in the last iteration (a
  Newton iteration on the gap; ``CoarseModel.solve_rows``; one
  factorisation, a few back-substitutions per node and iteration).
  A drag keeps the nodes in contact at the end of the press stage tied to the tool (their
  displacement moves with it, as the fine model's tied drag does) while other nodes keep
  the frictionless rule.

:func:`native_state` gives either for a contact point, its normal and the tool's motion
since first contact; the held-out yardstick scores the enrichment against the better of the
two (docs/METHOD.md §12.10).
"""

from __future__ import annotations

import numpy as np

from ddenrich.runtime import Coupling, split_motion

__all__ = ["NATIVE_RULES", "sphere_contact", "native_state", "ContactInfo"]

#: The native contact rules (module docstring).
NATIVE_RULES = ("tool", "contact")


class ContactInfo:
    """What :func:`sphere_contact` did: ``iterations``, ``active`` (node count),
    ``penetration`` (largest remaining depth inside the sphere, length), ``converged``."""

    def __init__(self, iterations: int, active: int, penetration: float, converged: bool):
        self.iterations, self.active = iterations, active
        self.penetration, self.converged = penetration, converged

    def __repr__(self) -> str:
        return (f"ContactInfo(iterations={self.iterations}, active={self.active}, "
                f"penetration={self.penetration:.3g}, converged={self.converged})")


def sphere_contact(model, centre, radius: float, *, tied: dict | None = None, tol: float = 1e-6,
                   max_iterations: int = 40):
    """Frictionless contact of the coarse free surface with a rigid sphere (module docstring).

    Parameters
    ----------
    model : CoarseModel
        Linear elastic (``solve_rows``).
    centre : array_like of shape (3,)
        The sphere's centre (length).
    radius : float
    tied : dict of int to array_like (3,), optional
        Free-surface nodes (rows of ``model.surface_points``) held at these displacements
        (the tied drag); they take no contact row.
    tol : float
        Accepted penetration, as a fraction of the radius.
    max_iterations : int

    Returns
    -------
    u : dolfinx.fem.Function
        The coarse displacement.
    u_surface : ndarray of shape (F, 3)
        It at the free surface nodes.
    active : ndarray of int
        The nodes in (frictionless) contact at the end.
    info : ContactInfo
    """
    X = model.surface_points
    c = np.asarray(centre, dtype=np.float64)
    tied = {} if tied is None else {int(k): np.asarray(v, dtype=np.float64) for k, v in tied.items()}
    tied_nodes = np.array(sorted(tied), dtype=np.int64)
    u_s = np.zeros_like(X)
    for k in tied_nodes:
        u_s[k] = tied[k]
    active = _penetrating(X + u_s, c, radius, tol, tied_nodes)
    converged = False
    for it in range(1, max_iterations + 1):
        nodes = np.flatnonzero(active)
        r = X[nodes] + u_s[nodes] - c
        dist = np.sqrt(np.einsum("ij,ij->i", r, r))
        n = r / np.maximum(dist, 1e-300)[:, None]
        targets = np.einsum("ij,ij->i", n, u_s[nodes]) - (dist - radius)  # n . u = n . u' - g(u')
        u, u_s, lam = _solve_contact_rows(model, nodes, n, targets, tied_nodes, tied)
        new = _penetrating(X + u_s, c, radius, tol, tied_nodes)
        new[nodes[lam < 0]] = False  # a pulling reaction: the node leaves the sphere
        new[nodes[lam >= 0]] = True
        r = X[nodes] + u_s[nodes] - c
        dist = np.sqrt(np.einsum("ij,ij->i", r, r))
        off = np.abs(dist - radius)  # the linearised gap's error
        turn = np.abs(r / np.maximum(dist, 1e-300)[:, None] - n)  # the normal's change (the slide)
        if (np.array_equal(new, active) and (off.size == 0 or (off.max() <= tol * radius
                                                               and turn.max() <= tol))):
            converged = True
            break
        active = new
    r = X + u_s - c
    gap = np.sqrt(np.einsum("ij,ij->i", r, r)) - radius
    gap[tied_nodes] = np.inf
    penetration = float(max(0.0, -gap.min())) if len(gap) else 0.0
    return u, u_s, np.flatnonzero(active), ContactInfo(it, int(active.sum()), penetration, converged)


def _penetrating(positions, centre, radius, tol, tied_nodes) -> np.ndarray:
    r = positions - centre
    inside = np.sqrt(np.einsum("ij,ij->i", r, r)) - radius < -tol * radius
    inside[tied_nodes] = False
    return inside


def _solve_contact_rows(model, nodes, normals, targets, tied_nodes, tied):
    """One solve with a normal row per contact node and three rows per tied node."""
    K, T = len(nodes), len(tied_nodes)
    rows = np.zeros((K + 3 * T, K + T, 3))
    rows[np.arange(K), np.arange(K)] = normals
    for i in range(T):
        rows[K + 3 * i + np.arange(3), K + i, np.arange(3)] = 1.0
    values = np.concatenate([targets] + [tied[int(k)] for k in tied_nodes]) if T else targets
    _, u, lam = model.solve_rows(np.concatenate([nodes, tied_nodes]), rows, values, reason="sphere contact")
    return u, model.surface_values(u), lam[:K]


def native_state(model, rule: str, point, normal, motion, radius: float) -> np.ndarray:
    """The coarse displacement (P, 3) at the mesh vertices of a simulator's own contact.

    Parameters
    ----------
    model : CoarseModel
    rule : {"tool", "contact"}
    point, normal : array_like of shape (3,)
        The contact on the coarse surface (rest) and its outward unit normal.
    motion : array_like of shape (3,)
        The tool's motion since first contact (``tool_motion(normal, depth, drag)``).
    radius : float
        The sphere's radius.
    """
    if rule not in NATIVE_RULES:
        raise ValueError(f"rule: expected one of {list(NATIVE_RULES)}, got {rule!r}")
    p, n = np.asarray(point, dtype=np.float64), np.asarray(normal, dtype=np.float64)
    if rule == "tool":
        constraints = Coupling("tool", tool_radius=radius).constraints(p, motion, model.coarse_surface)
        _, u = model.solve_coupled(constraints)
        return model.vertex_values(u)
    depth, drag = split_motion(motion, n)
    pressed = p + (radius - depth) * n
    u, u_s, active, _ = sphere_contact(model, pressed, radius)
    if float(np.sqrt(drag @ drag)) > 0.0:
        tied = {int(k): u_s[k] + drag for k in active}
        u, _, _, _ = sphere_contact(model, pressed + drag, radius, tied=tied)
    return model.vertex_values(u)
