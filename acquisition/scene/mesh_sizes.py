"""The element sizes of a scene's meshes, and the cell counts they imply (no gmsh needed).

The graded fine mesh of an acquisition point p (``ddenrich.acquisition.mesh.meshing``) has the
element size

    s(d) = fine_size                                   d <= R
    s(d) = fine_size + (far - fine_size) (d - R) / g   R < d < R + g
    s(d) = far                                         d >= R + g

at the distance d from p, with R = :func:`fine_radius`, g = :func:`grading` and far =
:func:`far_size`. A tetrahedral mesh of element size s holds about :data:`CELLS_PER_CUBE`
cells per volume s^3 (measured with gmsh's HXT mesher: 5.9 on the tiny cube, 6.7 on the
tiny pillow, 7.4 on the default pillow's coarse mesh), so

    cells(uniform s) ~ 6 V / s^3,        cells(graded) ~ 6 integral dV / s(d)^3

where the integral runs over the object (volume V) and the region within d of p is taken
as a half ball (p on a flat face), 2/3 pi d^3, until it holds all of V. The estimates let
``ddenrich check`` refuse a scene whose meshes could not be built (more than
:data:`MAX_CELLS` cells: gmsh meshes on one process, about 1 KB a cell) before anything is
written, and print the counts of a valid one.
"""

from __future__ import annotations

import math

__all__ = ["CELLS_PER_CUBE", "MAX_CELLS", "fine_radius", "far_size", "grading", "uniform_cells",
           "graded_cells"]

#: Tetrahedra per volume size^3 of a mesh of element size ``size`` (gmsh HXT, measured).
CELLS_PER_CUBE = 6.0
#: The most cells an estimated scene mesh may have (``ddenrich check`` refuses more).
MAX_CELLS = 5.0e7
#: Shells the graded zone is integrated over.
_SHELLS = 64


def fine_radius(cfg) -> float:
    """R: the radius around p meshed at ``fine_size``.

    ``mesh.fine_radius`` when given; else the stamp radius, or the tool's reach (its
    radius, or a probe's tip radius, plus the longest drag of a shear pattern) if that is
    larger.
    """
    if cfg.mesh.fine_radius is not None:
        return float(cfg.mesh.fine_radius)
    tool = cfg.tool.params.radius
    reach = tool
    for pattern in cfg.patterns:
        p = pattern.params
        r = getattr(p, "tip_radius", tool)
        reach = max(reach, r + max(getattr(p, "drags", (0.0,))))
    return max(cfg.stamp.radius, reach)


def far_size(cfg) -> float:
    """Element size of a generated fine mesh beyond its graded zone (``mesh.far_size``, default
    coarse_size)."""
    return float(cfg.mesh.far_size) if cfg.mesh.far_size is not None else float(cfg.mesh.coarse_size)


def grading(cfg) -> float:
    """g: the distance beyond R over which the fine size grows to the far size (``mesh.grading``,
    default ``stamp.radius``)."""
    return float(cfg.mesh.grading) if cfg.mesh.grading is not None else float(cfg.stamp.radius)


def uniform_cells(volume: float, size: float) -> float:
    """Estimated cells of a uniform mesh of element size ``size``: 6 V / size^3."""
    return CELLS_PER_CUBE * volume / size**3


def _half_ball(volume: float, d: float) -> float:
    """The object's volume within d of a point on a flat face: min(V, 2/3 pi d^3)."""
    return min(volume, 2.0 / 3.0 * math.pi * d**3)


def graded_cells(volume: float, fine: float, radius: float, grade: float, far: float) -> float:
    """Estimated cells of a graded fine mesh (module docstring): 6 integral dV / s(d)^3, the
    graded zone in 64 shells (each at the size of its middle distance), the rest at ``far``."""
    inner = _half_ball(volume, radius)
    cells = inner / fine**3
    edges = [radius + grade * k / _SHELLS for k in range(_SHELLS + 1)]
    for d0, d1 in zip(edges, edges[1:]):
        s = fine + (far - fine) * (0.5 * (d0 + d1) - radius) / grade
        cells += (_half_ball(volume, d1) - _half_ball(volume, d0)) / s**3
    cells += (volume - _half_ball(volume, radius + grade)) / far**3
    return CELLS_PER_CUBE * cells
