"""The checks of :meth:`Enricher.bind` and :meth:`BoundEnricher.enrich` that need the object.

Shapes, dtypes and NaN are :mod:`ddenrich.descriptors._validation`'s; these are the rules
that relate an input to the bound object or to the model, each refused with a ValueError
that names the argument, states the rule and gives the value:

- ``volumes``: a positive total (all-zero volumes are no material: every descriptor is 0);
- ``surface_triangles``: at least one triangle when given (an empty array made every
  contact away from a vertex fail; pass None for the nearest-vertex lookup);
- ``surface_points``: every surface vertex has material within the window's reach
  (``cutoff`` h of a point of positive volume), i.e. a site descriptor rho_0 > 0; a
  surface 100 m from its points has none;
- ``contact_point``: at least one contact;
- ``displacement`` (and ``surface_displacement``): finite, every component at most
  :data:`MAX_DISPLACEMENT_FACTOR` = 1e6 times the bound object's size L (the diagonal of the
  bounding box of its points and surface vertices). A larger coarse displacement is no
  simulation state (a 0.4 m pillow displaced by 400 km) and its products overflow the
  descriptors (OverflowError at ~1e130, NaN offsets at ~1e300);
- ``tool``: a radius at most :data:`MAX_TOOL_TO_STAMP` = 10 times the model's stamp radius,
  and a sphere that does not contain the whole deformed render surface
  (surface_points + surface_displacement). Either is almost surely a unit error (a 2 cm
  tool written in mm, 20.0 for 0.02, gave offsets of 19.9 m: the whole stamp pushed onto
  the sphere).
"""

from __future__ import annotations

import numpy as np

__all__ = ["MAX_DISPLACEMENT_FACTOR", "MAX_TOOL_TO_STAMP", "check_volumes", "check_triangles",
           "check_surface_on_material", "check_contacts", "check_displacement", "check_tool",
           "extreme_vertices"]

#: The largest coarse displacement component, as a multiple of the bound object's size.
MAX_DISPLACEMENT_FACTOR = 1.0e6
#: The largest tool radius, as a multiple of the model's stamp radius.
MAX_TOOL_TO_STAMP = 10.0


def check_volumes(V: np.ndarray) -> None:
    """``volumes``: non-negative (checked before) with a positive sum."""
    if not float(V.sum()) > 0.0:
        raise ValueError(f"volumes: expected quadrature volumes with a positive sum (the material's volume), "
                         f"got all {V.size} zero")


def check_triangles(tri: np.ndarray) -> None:
    """``surface_triangles``: at least one triangle when given."""
    if tri.shape[0] == 0:
        raise ValueError(f"surface_triangles: expected at least one triangle (or None: the nearest vertex's "
                         f"descriptors), got shape {tri.shape}")


def check_surface_on_material(rho0: np.ndarray, surface_points: np.ndarray, points: np.ndarray,
                              volumes: np.ndarray, reach: float) -> None:
    """Every surface vertex sees material: its site descriptor's rho_0 (the window's mass,
    computed at bind) is > 0. ``reach`` is the window's cutoff distance (cutoff h)."""
    bare = np.flatnonzero(~(rho0 > 0.0))
    if bare.size == 0:
        return
    v = int(bare[0])
    solid = points[volumes > 0] if (volumes > 0).any() else points
    dist = float(np.sqrt(((solid - surface_points[v]) ** 2).sum(axis=1).min()))
    raise ValueError("surface_points: expected surface vertices on the material (each within the window's "
                     f"cutoff, {reach:.4g}, of a point of positive volume and density), got {bare.size} of "
                     f"{rho0.size} vertices without material there: vertex {v} at "
                     f"{np.array2string(surface_points[v], precision=4)} is {dist:.4g} from the nearest "
                     "point")


def check_contacts(cps: np.ndarray) -> None:
    """``contact_point``: at least one contact."""
    if cps.shape[0] == 0:
        raise ValueError(f"contact_point: expected at least one contact of shape (3,) or (C, 3), got shape "
                         f"{cps.shape}")


def check_displacement(U: np.ndarray, name: str, size: float) -> None:
    """``name`` (M, 3): finite, every component at most ``MAX_DISPLACEMENT_FACTOR`` x ``size``.

    Two reductions in the common case (the largest and the smallest component; a NaN fails
    both comparisons), no temporary array; the offending row is searched only when they fail.
    """
    limit = MAX_DISPLACEMENT_FACTOR * size
    if U.size == 0 or (-limit <= float(U.min()) and float(U.max()) <= limit):
        return
    finite = np.isfinite(U).all(axis=1)
    if not finite.all():
        bad = int(np.flatnonzero(~finite)[0])
        raise ValueError(f"{name}: expected finite values, got {U[bad]} at {name}[{bad}]")
    big = np.abs(U).max(axis=1)
    bad = int(np.argmax(big))
    raise ValueError(f"{name}: expected components of magnitude at most {MAX_DISPLACEMENT_FACTOR:g} x the "
                     f"bound object's size ({size:.4g}: at most {limit:.4g}), got {float(big[bad]):.4g} at "
                     f"{name}[{bad}] (a unit error?)")


def extreme_vertices(P: np.ndarray) -> np.ndarray:
    """The surface vertices of least and greatest x, y and z (6 indices): if one of them,
    displaced, lies outside a sphere, the sphere does not contain the whole surface."""
    return np.unique(np.concatenate([P.argmin(axis=0), P.argmax(axis=0)]))


def check_tool(centre: np.ndarray, radius: float, stamp_radius: float, surface_points: np.ndarray,
               surface_displacement: np.ndarray, extremes: np.ndarray) -> None:
    """``tool`` (centre, radius) against the model and the deformed render surface
    ``surface_points + surface_displacement`` (S, 3): the 6 ``extremes`` first (one of them
    outside the sphere settles it), every vertex only when all 6 are inside."""
    if radius > MAX_TOOL_TO_STAMP * stamp_radius:
        raise ValueError(f"tool radius: expected at most {MAX_TOOL_TO_STAMP:g} x the model's stamp radius "
                         f"({stamp_radius:.4g}: at most {MAX_TOOL_TO_STAMP * stamp_radius:.4g}), got "
                         f"{radius:g}; a unit error (mm for m?)")
    r2 = radius * radius
    ends = surface_points.take(extremes, axis=0) + surface_displacement.take(extremes, axis=0) - centre
    if float((ends * ends).sum(axis=1).max()) >= r2:
        return
    d = surface_points + surface_displacement - centre
    if float((d * d).sum(axis=1).max()) < r2:
        raise ValueError("tool: expected a sphere that does not contain the whole render surface, got centre "
                         f"{np.array2string(centre, precision=4)} and radius {radius:g}, which holds all "
                         f"{surface_points.shape[0]} deformed surface vertices; a unit error (mm for m?)")
