"""Scene shapes: a registry of parametric objects meshed with Gmsh.

Each shape is a parameter dataclass (its keys sit in the scene's ``[object]`` table) and a
builder that adds the geometry to the current gmsh model and returns a
:class:`ShapeGeometry` (which model volumes form which material group, which boundary
surfaces are supported). gmsh is imported inside the builders, so reading a config needs
no gmsh.

Placement (scene units): every shape stands on the plane z = 0 and is centred on the
z axis. The pillow and the cube span [-a/2, a/2] x [-b/2, b/2] x [0, c]; the meniscus's
C is centred on the origin with its opening facing +x. The pillow may carry a slot cut
into its top face (``cut``: a topology change, for the ``cut`` experiment).

Builders are called as ``builder(params, layers=((name, thickness), ...), support=,
source=, read_mesh_file=)`` with the layers outermost first (empty: one material); a
builder takes the keywords it needs and ignores the rest (``**kw``). They raise
:class:`ValueError` for what the shape cannot build. This module imports no other
acquisition module but the schema: the mesher imports it, never the other way round.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from ._schema import Registry, in_range, non_negative, option, positive

SHAPES = Registry("shape")


@dataclass(frozen=True, kw_only=True)
class CutParams:
    """A straight slot cut into the top face: the box removed from the object (a topology change).

    The slot is the axis-aligned box ``[cx - length/2, cx + length/2] x [cy - width/2,
    cy + width/2] x [size_z - depth, size_z]`` (its length along x), subtracted from every
    material volume (skin and core alike) by an OCC boolean difference.
    """

    centre: tuple[float, float] = option(doc="(x, y) of the slot's centre on the top face", unit="length")
    length: float = option(doc="extent of the slot along x", unit="length", check=positive)
    width: float = option(doc="extent of the slot along y (a thin slot: width << length)", unit="length",
                          check=positive)
    depth: float = option(doc="how deep the slot reaches down from the top face", unit="length",
                          check=positive)


@dataclass(frozen=True, kw_only=True)
class PillowParams:
    size: tuple[float, float, float] = option(doc="edge lengths of the box (x, y, z)", unit="length",
                                              check=positive)
    fillet: float = option(0.0, doc="radius of the rounded edges and corners", unit="length",
                           check=non_negative)
    cut: CutParams | None = option(None, doc="optional slot cut into the top face (removed from every "
                                             "layer), a table with centre = [x, y] (the slot's centre on the "
                                             "top face), length (along x), width (along y) and depth (down "
                                             "from the top face), e.g. cut = { centre = [0.05, 0.0], length "
                                             "= 0.12, width = 0.006, depth = 0.04 }; default none")

    def extent(self) -> tuple[float, float, float]:
        return self.size

    def _validate(self):
        if self.fillet >= 0.5 * min(self.size):
            yield "fillet", (f"expected a fillet < half the smallest edge ({0.5 * min(self.size)}), got "
                             f"{self.fillet}")
        c = self.cut
        if c is not None:
            a, b, h = self.size
            if not (abs(c.centre[0]) < 0.5 * a and abs(c.centre[1]) < 0.5 * b):
                yield "cut.centre", (f"expected a centre on the top face, |x| < {0.5 * a} and |y| < "
                                     f"{0.5 * b}, got {list(c.centre)}")
            if c.depth >= h:
                yield "cut.depth", (f"expected a depth < the height ({h}; the slot must not cut through the "
                                    f"support), got {c.depth}")
            if c.width >= b:
                yield "cut.width", f"expected a width < the y extent ({b}), got {c.width}"


@dataclass(frozen=True, kw_only=True)
class CubeParams:
    edge: float = option(2.0, doc="edge length", unit="length", check=positive)
    fillet: float = option(0.0, doc="radius of the rounded edges and corners", unit="length",
                           check=non_negative)

    def extent(self) -> tuple[float, float, float]:
        return (self.edge,) * 3

    def _validate(self):
        if self.fillet >= 0.5 * self.edge:
            yield "fillet", f"expected a fillet < half the edge ({0.5 * self.edge}), got {self.fillet}"


@dataclass(frozen=True, kw_only=True)
class MeniscusParams:
    """A C-shaped wedge: tall at the outer wall, thin at the inner rim."""

    side: Literal["medial", "lateral"] = option("medial", doc="which meniscus (a label; the geometry is set "
                                                              "by the other keys)")
    outer_radius: float = option(0.022, doc="radius of the outer wall (in the x-y plane)", unit="length",
                                 check=positive)
    width: float = option(0.010, doc="radial width from the outer wall to the inner rim", unit="length",
                          check=positive)
    height: float = option(0.007, doc="height of the outer wall", unit="length", check=positive)
    rim_height: float = option(0.0012, doc="thickness of the thin inner rim", unit="length", check=positive)
    opening: float = option(120.0, doc="angular gap of the C", unit="degrees",
                            check=in_range(0.0, 300.0, hi_open=True))
    aspect: float = option(1.0, doc="plan-view elongation: the shape is stretched by this factor along y "
                                    "(antero-posterior)", check=in_range(0.2, 5.0))
    concavity: float = option(0.3, doc="sag of the concave upper (femoral) surface, as a fraction of height "
                                       "- rim_height (0: a straight wedge)", check=in_range(0.0, 0.9))

    def extent(self) -> tuple[float, float, float]:
        d = 2 * self.outer_radius
        return (d, d * self.aspect, self.height)

    def profile(self) -> tuple[tuple[float, float], ...]:
        """The radial cross-section (r, z), counter-clockwise.

        Returns the corner points ``(r_inner, 0), (r_outer, 0), (r_outer, height)``, then
        the control point of the quadratic Bezier upper surface, then its end
        ``(r_inner, rim_height)``; the section closes with the straight inner rim back to
        the first point. The control point lies below the chord by ``concavity`` times
        (height - rim_height), so the upper surface is concave.
        """
        ro, ri = self.outer_radius, self.outer_radius - self.width
        h, hr = self.height, self.rim_height
        mid_z = 0.5 * (h + hr) - self.concavity * (h - hr)
        return ((ri, 0.0), (ro, 0.0), (ro, h), (ri + 0.5 * self.width, mid_z), (ri, hr))

    def _validate(self):
        if self.width >= self.outer_radius:
            yield "width", f"expected a width < outer_radius ({self.outer_radius}), got {self.width}"
        if self.rim_height >= self.height:
            yield "rim_height", f"expected rim_height < height ({self.height}), got {self.rim_height}"
        if 0.5 * (self.height + self.rim_height) - self.concavity * (self.height - self.rim_height) <= 0.0:
            yield "concavity", ("expected the upper surface to stay above z = 0, got concavity "
                                f"{self.concavity}")


@dataclass(frozen=True, kw_only=True)
class MeshFileParams:
    path: str = option(doc="a volume mesh: .msh (read by dolfinx.io.gmsh) or any meshio format; relative to "
                           "the config file")
    scale: float = option(1.0, doc="factor applied to the coordinates on reading", check=positive)

    def extent(self) -> None:
        return None  # known only once the file is read



@dataclass
class ShapeGeometry:
    """What a builder added to the gmsh model.

    Attributes
    ----------
    volumes : dict of str to list of int
        Material group name -> gmsh volume tags; the layers outermost first, then "core".
    boundary : list of int
        Tags of the surfaces that bound the object (interfaces between layers excluded).
    exact_volume : float or None
        The closed-form volume of the shape (scene units cubed), when there is one.
    """

    volumes: dict[str, list[int]]
    boundary: list[int]
    exact_volume: float | None = None
    notes: dict = field(default_factory=dict)


def _rounded_box(occ, lo, size, fillet):
    """Add a box of edge lengths ``size`` at corner ``lo`` with all 12 edges rounded."""
    import gmsh

    tag = occ.addBox(*lo, *size)
    if fillet <= 0.0:
        return tag
    occ.synchronize()
    faces = gmsh.model.getBoundary([(3, tag)], combined=False, oriented=False)
    edges = sorted({abs(c) for f in faces for _, c in gmsh.model.getBoundary([f], combined=False,
                                                                             oriented=False)})
    out = occ.fillet([tag], edges, [fillet], removeVolume=True)
    vols = [t for d, t in out if d == 3]
    if len(vols) != 1:
        raise RuntimeError(f"gmsh OCC fillet of a box {size} with radius {fillet} gave {len(vols)} volumes")
    return vols[0]


def rounded_box_volume(size, fillet: float) -> float:
    """Exact volume of a box with every edge and corner rounded by radius r.

    Steiner's formula for the inner box (a', b', c') = (a, b, c) - 2r grown by a ball:
    V = a'b'c' + 2r (a'b' + b'c' + c'a') + pi r^2 (a' + b' + c') + 4/3 pi r^3.
    """
    a, b, c = (s - 2 * fillet for s in size)
    r = fillet
    return a * b * c + 2 * r * (a * b + b * c + c * a) + math.pi * r * r * (a + b
                                                                            + c) + 4.0 / 3.0 * math.pi * r**3


def _layered_rounded_box(size, fillet, layers) -> ShapeGeometry:
    """A rounded box; each layer is the shell between two offset rounded boxes.

    Offsetting a rounded box inward by t gives the rounded box of size - 2t and fillet
    max(fillet - t, 0) (exact when fillet >= t; otherwise the inner box has sharp edges,
    which is the exact inward offset of sharp edges too).
    """
    import gmsh

    occ = gmsh.model.occ
    a, b, c = size
    boxes, depth = [], 0.0
    for _, thickness in [(None, 0.0), *layers]:
        depth += thickness
        s = (a - 2 * depth, b - 2 * depth, c - 2 * depth)
        boxes.append(_rounded_box(occ, (-s[0] / 2, -s[1] / 2, depth), s, max(fillet - depth, 0.0)))
    occ.synchronize()
    if not layers:
        volumes = {"core": [boxes[0]]}
    else:
        # Shells: box_i minus box_{i+1}, kept conforming by a fragment of the nested boxes.
        out, children = occ.fragment([(3, boxes[0])], [(3, t) for t in boxes[1:]])
        occ.synchronize()
        # children[i] lists the pieces of input i (boxes in order); a piece belongs to the
        # innermost box that contains it, i.e. layer i holds the pieces of box i not in box i+1.
        pieces = [{t for d, t in ch if d == 3} for ch in children]
        volumes = {}
        names = [name for name, _ in layers] + ["core"]
        for i, name in enumerate(names):
            own = pieces[i] - (pieces[i + 1] if i + 1 < len(pieces) else set())
            volumes[name] = sorted(own)
    all_vols = [(3, t) for ts in volumes.values() for t in ts]
    boundary = [abs(t) for _, t in gmsh.model.getBoundary(all_vols, combined=True, oriented=False)]
    return ShapeGeometry(volumes=volumes, boundary=boundary)


def _cut_slot(geo: ShapeGeometry, size, cut: CutParams) -> ShapeGeometry:
    """Subtract the slot box of ``cut`` from every volume of ``geo`` (one OCC boolean cut).

    All volumes are cut together, so the shared faces of the layers stay shared (a
    conforming mesh); each group keeps the pieces of its volumes.
    """
    import gmsh

    occ = gmsh.model.occ
    a, b, h = size
    cx, cy = cut.centre
    margin = 0.1 * h  # the box reaches above the top face, so no sliver of it is left
    tool = occ.addBox(cx - 0.5 * cut.length, cy - 0.5 * cut.width, h - cut.depth, cut.length, cut.width,
                      cut.depth + margin)
    names = [name for name, tags in geo.volumes.items() for _ in tags]
    objects = [(3, t) for tags in geo.volumes.values() for t in tags]
    _, pieces = occ.cut(objects, [(3, tool)], removeObject=True, removeTool=True)
    occ.synchronize()
    volumes: dict[str, list[int]] = {name: [] for name in geo.volumes}
    for name, out in zip(names, pieces[:len(objects)]):
        volumes[name] += [t for d, t in out if d == 3]
    volumes = {k: sorted(v) for k, v in volumes.items() if v}
    all_vols = [(3, t) for ts in volumes.values() for t in ts]
    boundary = [abs(t) for _, t in gmsh.model.getBoundary(all_vols, combined=True, oriented=False)]
    return ShapeGeometry(volumes=volumes, boundary=boundary, notes={**geo.notes, "cut": True})


@SHAPES.register("pillow", PillowParams)
def build_pillow(params: PillowParams, *, layers=(), **kw) -> ShapeGeometry:
    """A rounded box, optionally with thin skin layers over a soft core and a slot cut into its top."""
    geo = _layered_rounded_box(params.size, params.fillet, layers)
    volume = rounded_box_volume(params.size, params.fillet)
    c = params.cut
    if c is not None:
        geo = _cut_slot(geo, params.size, c)
        a, b, _ = params.size
        r = params.fillet
        inside = (abs(c.centre[0]) + 0.5 * c.length <= 0.5 * a - r and abs(c.centre[1])
                  + 0.5 * c.width <= 0.5 * b - r)
        # the slot removes exactly its box when it lies within the flat part of the top face
        volume = volume - c.length * c.width * c.depth if inside else None
    geo.exact_volume = volume
    return geo


@SHAPES.register("cube", CubeParams)
def build_cube(params: CubeParams, *, layers=(), **kw) -> ShapeGeometry:
    """A cube of edge `edge` (2 in the paper's Table 1)."""
    size = (params.edge,) * 3
    geo = _layered_rounded_box(size, params.fillet, layers)
    geo.exact_volume = rounded_box_volume(size, params.fillet)
    return geo


def meniscus_volume(params: MeniscusParams) -> float:
    """Volume by Pappus's theorem: V = aspect * theta * integral of r over the section.

    The section integral int r dA is the contour integral of r^2/2 dz (Green's theorem),
    exact on the straight sides and, by 3-point Gauss-Legendre, on the quadratic Bezier
    (r^2 z' is a polynomial of degree 5).
    """
    p0, p1, p2, c, p3 = params.profile()

    def seg(a, b):  # int r^2/2 dz along a straight segment a -> b
        (ra, za), (rb, zb) = a, b
        return (zb - za) * (ra * ra + ra * rb + rb * rb) / 6.0

    total = seg(p0, p1) + seg(p1, p2) + seg(p3, p0)
    nodes = (0.5 - 0.5 * math.sqrt(0.6), 0.5, 0.5 + 0.5 * math.sqrt(0.6))
    weights = (5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0)
    for t, w in zip(nodes, weights):
        r = (1 - t) ** 2 * p2[0] + 2 * t * (1 - t) * c[0] + t * t * p3[0]
        dz = 2 * (1 - t) * (c[1] - p2[1]) + 2 * t * (p3[1] - c[1])
        total += w * 0.5 * r * r * dz
    theta = math.radians(360.0 - params.opening)
    return params.aspect * theta * total


@SHAPES.register("meniscus", MeniscusParams)
def build_meniscus(params: MeniscusParams, *, layers=(), **kw) -> ShapeGeometry:
    """A C-shaped wedge with a thin inner rim (medial or lateral meniscus).

    The section :meth:`MeniscusParams.profile` (flat tibial bottom on z = 0, vertical
    outer wall, concave femoral surface down to the thin inner rim) is revolved about the
    z axis through 360 - opening degrees, the gap centred on +x, then stretched by
    ``aspect`` along y.
    """
    import gmsh

    if layers:
        raise ValueError("object.layers: the meniscus shape has no layers (one material); remove "
                         "[[object.layers]]")
    occ = gmsh.model.occ
    (ri, _), p1, p2, c, p3 = params.profile()
    pts = [occ.addPoint(r, 0.0, z) for r, z in ((ri, 0.0), p1, p2, c, p3)]
    curves = [
        occ.addLine(pts[0], pts[1]),
        occ.addLine(pts[1], pts[2]),
        occ.addBezier([pts[2], pts[3], pts[4]]),
        occ.addLine(pts[4], pts[0]),
    ]
    section = occ.addPlaneSurface([occ.addCurveLoop(curves)])
    half_gap = math.radians(0.5 * params.opening)
    occ.rotate([(2, section)], 0, 0, 0, 0, 0, 1, half_gap)
    sweep = 2 * math.pi - 2 * half_gap
    out = occ.revolve([(2, section)], 0, 0, 0, 0, 0, 1, sweep)
    vols = [t for d, t in out if d == 3]
    if params.aspect != 1.0:
        occ.dilate([(3, t) for t in vols], 0, 0, 0, 1.0, params.aspect, 1.0)
    occ.synchronize()
    # A full ring (opening 0) leaves the section as an internal seam: drop stray entities.
    occ.removeAllDuplicates()
    occ.synchronize()
    vols = [t for _, t in gmsh.model.getEntities(3)]
    boundary = [abs(t) for _, t in gmsh.model.getBoundary([(3, t) for t in vols], combined=True,
                                                          oriented=False)]
    return ShapeGeometry(volumes={"core": vols}, boundary=boundary, exact_volume=meniscus_volume(params))


@SHAPES.register("mesh", MeshFileParams)
def build_mesh_file(params: MeshFileParams, *, layers=(), support="bottom", source=None, read_mesh_file=None,
                    **kw) -> ShapeGeometry:
    """A user's volume mesh read from a file.

    The file's tets are put into the current gmsh model as they are (discrete entities,
    already meshed; ``notes["meshed"]`` is True), with its physical volumes (or meshio
    cell sets) as material groups and its boundary split into "support" and "free". They
    are the coarse mesh; fine meshes refine them near the acquisition point (see
    :mod:`ddenrich.acquisition.mesh.meshing`).

    Reading a mesh file is the mesher's work, and the mesher imports this module, so the
    mesher hands its reader in: ``read_mesh_file(params, support=, source=)`` is
    :func:`ddenrich.acquisition.mesh.files.add_mesh_file_to_model`.
    """
    if layers:
        raise ValueError("object.layers: a user mesh takes its material groups from the file's physical "
                         "volumes; remove [[object.layers]]")
    if read_mesh_file is None:
        raise TypeError("build_mesh_file: expected read_mesh_file (the mesher's reader, "
                        "ddenrich.acquisition.mesh.meshing.add_mesh_file_to_model), got None")
    return read_mesh_file(params, support=support, source=source)
