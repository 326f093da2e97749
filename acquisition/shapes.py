"""Scene shapes: a registry of parametric objects meshed with Gmsh.

Each shape is a parameter dataclass (its keys sit in the scene's ``[object]`` table) and a
builder that adds the geometry to the current gmsh model. gmsh is imported inside the
builders, so reading a config needs no gmsh.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ._schema import Registry, in_range, non_negative, option, positive

SHAPES = Registry("shape")


@dataclass(frozen=True, kw_only=True)
class PillowParams:
    size: tuple[float, float, float] = option(doc="edge lengths of the box (x, y, z)", unit="length", check=positive)
    fillet: float = option(0.0, doc="radius of the rounded edges and corners", unit="length", check=non_negative)

    def extent(self) -> tuple[float, float, float]:
        return self.size

    def _validate(self):
        if self.fillet >= 0.5 * min(self.size):
            yield "fillet", f"expected a fillet < half the smallest edge ({0.5 * min(self.size)}), got {self.fillet}"


@dataclass(frozen=True, kw_only=True)
class CubeParams:
    edge: float = option(2.0, doc="edge length", unit="length", check=positive)
    fillet: float = option(0.0, doc="radius of the rounded edges and corners", unit="length", check=non_negative)

    def extent(self) -> tuple[float, float, float]:
        return (self.edge,) * 3

    def _validate(self):
        if self.fillet >= 0.5 * self.edge:
            yield "fillet", f"expected a fillet < half the edge ({0.5 * self.edge}), got {self.fillet}"


@dataclass(frozen=True, kw_only=True)
class MeniscusParams:
    """A C-shaped wedge: tall at the outer wall, thin at the inner rim."""

    side: Literal["medial", "lateral"] = option("medial", doc="which meniscus (a label; the geometry is set by the other keys)")
    outer_radius: float = option(0.022, doc="radius of the outer wall (in the x-y plane)", unit="length", check=positive)
    width: float = option(0.010, doc="radial width from the outer wall to the inner rim", unit="length", check=positive)
    height: float = option(0.007, doc="height of the outer wall", unit="length", check=positive)
    rim_height: float = option(0.0012, doc="thickness of the thin inner rim", unit="length", check=positive)
    opening: float = option(120.0, doc="angular gap of the C", unit="degrees", check=in_range(0.0, 300.0, hi_open=True))

    def extent(self) -> tuple[float, float, float]:
        d = 2 * self.outer_radius
        return (d, d, self.height)

    def _validate(self):
        if self.width >= self.outer_radius:
            yield "width", f"expected a width < outer_radius ({self.outer_radius}), got {self.width}"
        if self.rim_height >= self.height:
            yield "rim_height", f"expected rim_height < height ({self.height}), got {self.rim_height}"


@dataclass(frozen=True, kw_only=True)
class MeshFileParams:
    path: str = option(doc="a volume mesh: .msh (read by dolfinx.io.gmsh) or any meshio format; relative to the config file")
    scale: float = option(1.0, doc="factor applied to the coordinates on reading", check=positive)

    def extent(self) -> None:
        return None  # known only once the file is read


# Builders: add the shape's geometry to the current gmsh model (OCC kernel) and return
# what the mesher needs. Filled in by the acquisition-physics work (issue 3).


@SHAPES.register("pillow", PillowParams)
def build_pillow(params: PillowParams, **kw):
    """A rounded box, optionally with thin skin layers over a soft core."""
    raise NotImplementedError("pillow builder: issue 3")


@SHAPES.register("cube", CubeParams)
def build_cube(params: CubeParams, **kw):
    """A cube of edge `edge` (2 in the paper's Table 1)."""
    raise NotImplementedError("cube builder: issue 3")


@SHAPES.register("meniscus", MeniscusParams)
def build_meniscus(params: MeniscusParams, **kw):
    """A C-shaped wedge with a thin inner rim (medial or lateral meniscus)."""
    raise NotImplementedError("meniscus builder: issue 3")


@SHAPES.register("mesh", MeshFileParams)
def build_mesh_file(params: MeshFileParams, **kw):
    """A user's volume mesh read from a file."""
    raise NotImplementedError("mesh-file reader: issue 3")
