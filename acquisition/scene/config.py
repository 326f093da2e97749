"""Scene configuration: one TOML file per scene, one table per pipeline stage.

:func:`load_scene` reads and validates a scene file into a frozen :class:`SceneConfig`.
Every key is documented (``docs/CONFIG.md`` is generated from this module by
``python -m ddenrich.acquisition.scene.config``); unknown keys, wrong types and bad values raise
:class:`ConfigError` with the key path, what was expected and what was given.

Units: lengths are in the scene's ``scene.units`` (a label; the solver is unit-agnostic),
moduli in Pa. Paths: ``scene.output`` is relative to the current working directory, a user
mesh's ``object.path`` to the config file's folder.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from ._schema import (
    ConfigError,
    describe,
    in_range,
    non_negative,
    option,
    parse,
    positive,
    read_toml,
    to_dict,
)
from .materials import MaterialConfig
from .mesh_sizes import MAX_CELLS
from .patterns import PATTERNS, TOOLS
from .shapes import SHAPES
from .size_checks import MAX_TOOL_FRACTION, generated_bounds, object_size_errors

__all__ = [
    "SceneConfig",
    "load_scene",
    "parse_scene",
    "scene_hash",
]

Point = tuple[float, float, float]


def _name(v: str) -> str | None:
    return (None if re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", v)
            else "a name of letters, digits, '_', '-', '.'")


@dataclass(frozen=True, kw_only=True)
class SceneSection:
    name: str = option(doc="scene name; names the database file and the default output folder", check=_name)
    units: Literal["m", "cm", "mm"] = option("m",
                                             doc="length unit of every length in the file (moduli are in Pa)")
    output: str | None = option(None,
                                doc="output folder, relative to the working directory (default runs/<name>)")
    description: str = option("", doc="free text, copied into reports")


@dataclass(frozen=True, kw_only=True)
class LayerConfig:
    name: str = option(doc="layer name; becomes a physical volume group", check=_name)
    thickness: float = option(doc="thickness measured inward from the free surface", unit="length",
                              check=positive)
    material: MaterialConfig = option(doc="the layer's material")


#: The supports of a generated shape (a user mesh may also name one of its surface groups).
GENERATED_SUPPORTS = ("bottom", "none")


@dataclass(frozen=True, kw_only=True)
class ObjectConfig:
    shape: str = option(doc="shape registry: pillow | cube | meniscus | mesh")
    params: object = option(None, doc="the shape's own keys", variant=SHAPES, key="shape")
    material: MaterialConfig = option(doc="material of the object (of its core when layers are given)")
    layers: tuple[LayerConfig, ...] = option((),
                                             doc="optional outer layers (skin over core), outermost first")
    support: str = option("bottom", doc="the clamped surface: 'bottom' (the lowest face), 'none', or a "
                                        "physical surface group of a user mesh")

    def _validate(self):
        if self.shape != "mesh" and self.support not in GENERATED_SUPPORTS:
            yield "support", (f"expected one of {', '.join(map(repr, GENERATED_SUPPORTS))} for a generated "
                              f"shape (named surface groups are a user mesh's), got {self.support!r}")
        names = [layer.name for layer in self.layers]
        if len(set(names)) != len(names):
            yield "layers", f"expected distinct layer names, got {names}"
        extent = self.params.extent()
        if extent is not None and self.layers:
            total = sum(layer.thickness for layer in self.layers)
            if total >= 0.5 * min(extent):
                yield "layers", ("expected layers thinner in total than half the smallest extent "
                                 f"({0.5 * min(extent)}), got {total}")


@dataclass(frozen=True, kw_only=True)
class MeshConfig:
    coarse_size: float = option(doc="element size of the coarse mesh (the real-time simulator's)",
                                unit="length", check=positive)
    fine_size: float = option(doc="element size of the fine mesh within stamp.radius of the acquisition "
                                  "point", unit="length", check=positive)
    fine_radius: float | None = option(None, doc="radius around the acquisition point meshed at fine_size "
                                                 "(default the stamp radius, or the tool's reach if "
                                                 "larger)", unit="length", check=positive)
    grading: float | None = option(None, doc="distance beyond the fine radius over which the size grows from "
                                             "fine_size to far_size (default "
                                             "stamp.radius)", unit="length", check=positive)
    far_size: float | None = option(None, doc="element size of a generated shape's fine mesh beyond the "
                                              "graded zone (default coarse_size; a user mesh keeps its "
                                              "own)", unit="length", check=positive)
    uniform_fine: bool = option(False,
                                doc="mesh the whole object at fine_size (a baseline for the graded mesh)")
    degree: Literal[1, 2] = option(2, doc="Lagrange degree of the fine displacement")
    fine_extent: float | None = option(None, doc="solve the fine problem only on the fine mesh's cells "
                                                 "within this distance of the acquisition point, with the "
                                                 "coarse counterpart's displacement prescribed on the cut "
                                                 "(the detail lives within the stamp; at least sqrt(2) x "
                                                 "stamp.radius, the stamp's corners); none: the whole "
                                                 "object", unit="length", check=positive)
    min_quality: float = option(0.01, doc="smallest accepted element quality (gmsh's minSICN, the signed "
                                          "inverse condition number: 1 for a regular tet, 0 flat, < 0 "
                                          "inverted); worse raises", check=in_range(0.0, 1.0))

    def _validate(self):
        if self.fine_size > self.coarse_size:
            yield "fine_size", f"expected fine_size <= coarse_size ({self.coarse_size}), got {self.fine_size}"
        if self.far_size is not None and self.far_size < self.fine_size:
            yield "far_size", f"expected far_size >= fine_size ({self.fine_size}), got {self.far_size}"


@dataclass(frozen=True, kw_only=True)
class SolverConfig:
    formulation: Literal["displacement", "mixed"] = option(
        "displacement", doc="displacement (P1/P2) or mixed u-p (Taylor-Hood P2-P1) for near-incompressible "
                            "materials")
    linear: Literal["mumps", "superlu_dist", "gamg"] = option(
        "mumps", doc="linear solver of each Newton step: direct MUMPS, direct SuperLU_dist, or CG/GMRES with "
                     "GAMG and the rigid-body near-nullspace")
    matrix: Literal["aij", "baij"] = option(
        "baij", doc="PETSc matrix the tangent is assembled into: aij, or baij (3 x 3 blocks of the "
                    "displacement formulation: half the assembly time, copied into aij for the "
                    "factorisation)")
    factorization: Literal["lu", "ldlt"] = option(
        "ldlt", doc="MUMPS factorisation of the tangent: lu, or ldlt (symmetric indefinite L D L^T, half the "
                    "flops), used when the tangent is symmetric (no Coulomb friction; else lu)")
    line_search: Literal["l2", "bt", "basic", "cp"] = option(
        "l2", doc="SNES line search (full Newton steps, " "'basic', diverge on contact)")
    rtol: float = option(1e-6, doc="relative residual tolerance of Newton (of each load step's initial "
                                   "residual; 1e-6 and 1e-8 give the same stamps to 4 digits on the pillow, "
                                   "1e-8 costs ~10 % more "
                                   "iterations)", check=in_range(0.0, 1.0, lo_open=True, hi_open=True))
    atol: float = option(1e-10, doc="absolute residual tolerance of Newton", check=positive)
    divergence: float = option(10.0, doc="a load step whose Newton residual exceeds this factor times its "
                                         "initial residual is cut at once (SNES divergence tolerance): a "
                                         "line-search step into another contact state (the residual jumps "
                                         "10-300x) does not recover within "
                                         "max_newton", check=in_range(1.0, 1e12, lo_open=True))
    max_newton: int = option(20, doc="Newton iterations per load step before the step is cut (converged "
                                     "pillow steps take 2-15)", check=in_range(1, 1000))
    initial_step: float = option(0.25, doc="first load increment, as a fraction of the pattern's load",
                                 check=in_range(0.0, 1.0, lo_open=True))
    first_increment: float = option(0.5, doc="cap on the first increment of each stage (depth or drag, where "
                                             "no predictor exists yet), as a fraction of "
                                             "mesh.fine_size", check=positive)
    min_step: float = option(1.0 / 256, doc="smallest load increment; below it the example fails",
                             check=in_range(0.0, 1.0, lo_open=True))
    max_step: float = option(0.5, doc="largest load increment", check=in_range(0.0, 1.0, lo_open=True))
    grow: float = option(1.5, doc="factor applied to the increment after an easy step",
                         check=in_range(1.0, 10.0))
    easy_iterations: int = option(6, doc="a step that converged in at most this many iterations is easy",
                                  check=in_range(1, 1000))
    penalty: float = option(100.0, doc="contact penalty k = penalty * E_outer / mesh.fine_size (E of the "
                                       "outermost layer); 100 keeps the penetration at most 0.62 % of the "
                                       "depth on the pillow (50: up to 1.03 %, 20: 1.3 %, measured; Newton "
                                       "iterations alike)", check=positive)
    quadrature_degree: int = option(4, doc="quadrature degree of the hyperelastic forms of P2 / mixed "
                                           "elements and of the contact terms (P1 strain energies use 1 "
                                           "point per cell, which is exact)", check=in_range(1, 20))
    reuse_problem: bool = option(True, doc="keep the fine mesh and its solver (compiled forms, sparsity, "
                                           "factorisation) for the next pattern at the same acquisition "
                                           "point")
    warm_start: bool = option(True, doc="start a press (or a shear's press stage) from the deepest converged "
                                        "press state at the same point, and land the press on the depths the "
                                        "point's other patterns start from; needs reuse_problem")
    lag_jacobian: int = option(1, doc="refresh the preconditioner (LU factors / AMG setup) every this many "
                                      "Newton iterations; the Jacobian is still assembled every iteration "
                                      "and the lagged factors precondition GMRES (1: a fresh factorisation "
                                      "every iteration)", check=in_range(1, 100))
    low_rank: float = option(0.0, doc="MUMPS block low-rank (BLR) factorisation of the tangent with this "
                                      "relative dropping tolerance (MUMPS CNTL(7); 0: full rank). The "
                                      "factors are approximate, Newton converges to the same rtol; at 1e-4 a "
                                      "P2 pillow solve of 83k DOFs took 3.0x less CPU with its detail "
                                      "unchanged to 1e-7 (docs/METHOD.md §11.8)", check=in_range(0.0, 0.1))
    refresh_iterations: int = option(0, doc="0: the preconditioner follows lag_jacobian. n > 0: "
                                            "Newton-Krylov with a kept preconditioner: the factorisation (or "
                                            "AMG hierarchy) of one Newton iteration preconditions GMRES on "
                                            "the later Jacobians, across Newton iterations and load steps, "
                                            "and rebuilt at the next iteration after a Krylov solve that did "
                                            "not converge within n iterations (its limit "
                                            "then)", check=in_range(0, 1000))
    krylov_rtol: float = option(1e-8,
                                doc="relative tolerance of the Krylov solves (linear = gamg, a lagged or "
                                    "kept "
                                    "factorisation)", check=in_range(0.0, 1.0, lo_open=True, hi_open=True))
    inexact: bool = option(False, doc="inexact Newton: the Krylov tolerance of each Newton iteration chosen "
                                      "by Eisenstat-Walker (PETSc -snes_ksp_ew) instead of krylov_rtol; the "
                                      "nonlinear tolerance rtol is unchanged")
    preconditioner: Literal["tangent", "gauss-newton"] = option(
        "tangent", doc="the matrix the preconditioner of a Krylov solve is built from: the tangent itself, "
                       "or its Gauss-Newton part (the tangent without the penalty's curvature term k min(g, "
                       "0) (I - n n^T) / |x - c|, which makes the contact tangent indefinite; symmetric "
                       "positive definite, what AMG needs)")

    def _validate(self):
        if self.min_step > self.initial_step:
            yield "min_step", f"expected min_step <= initial_step ({self.initial_step}), got {self.min_step}"
        if self.initial_step > self.max_step:
            yield "initial_step", (f"expected initial_step <= max_step ({self.max_step}), got "
                                   f"{self.initial_step}")
        if self.warm_start and not self.reuse_problem:
            yield "warm_start", ("expected reuse_problem = true with warm_start = true (the converged states "
                                 "live in the kept problem), got reuse_problem = false")


@dataclass(frozen=True, kw_only=True)
class CoarseConfig:
    model: Literal["linear-elastic", "neo-hookean"] = option("linear-elastic",
                                                             doc="the real-time simulator's material model "
                                                                 "for the coarse counterpart")
    degree: Literal[1, 2] = option(1, doc="Lagrange degree of the coarse displacement")
    coupling: Literal["kernel", "barycentric", "tool", "patch"] = option(
        "kernel", doc="how the tool constrains the coarse model, at acquisition and (the same code, "
                      "ddenrich.runtime.Coupling) in the run-time simulator: kernel = the kernel-weighted "
                      "mean displacement of the surface nodes within coarse.kernel_width of the contact "
                      "equals the tool's motion (continuous in the contact point); barycentric = the contact "
                      "point, embedded in its coarse surface triangle, moves with the tool (the paper's "
                      "one-point abstraction); tool = the nodes the sphere swept, carried onto it (a drag "
                      "moves them with it); patch = the coarse nodes of the fine contact patch, given the "
                      "fine displacement (acquisition only)")
    kernel_width: float = option(1.5, doc="support radius of the kernel coupling, in coarse spacings "
                                          "(mesh.coarse_size)", check=in_range(0.5, 20.0))
    constraint: Literal["tool", "patch"] | None = option(None, doc="older name of coarse.coupling (tool | "
                                                                   "patch); when set it wins")

    @property
    def effective_coupling(self) -> str:
        """``constraint`` when set (the older key), else ``coupling``."""
        return self.constraint if self.constraint is not None else self.coupling


@dataclass(frozen=True, kw_only=True)
class DescriptorConfig:
    window: float = option(doc="h, the standard deviation of the Gaussian window", unit="length",
                           check=positive)
    site_order: int = option(3, doc="N_rho, highest order of the site descriptor", check=in_range(0, 6))
    deformation_order: int = option(2, doc="N_u, highest order of the deformation descriptor",
                                    check=in_range(1, 6))
    normalization: Literal["quadrature", "paper"] = option(
        "quadrature", doc="quadrature: sum V_m/h^3 (docs/METHOD.md §3.1); paper: eq. (8), normalised by sum "
                          "of weights")
    cutoff: float = option(5.0, doc="points with |x - p|/h above this are skipped", check=in_range(1.0, 20.0))
    quadrature: Literal["vertex", "midpoint"] = option("vertex", doc="material quadrature: tet volumes "
                                                                     "lumped to vertices, or cell midpoints")
    frame_mode: Literal["blend", "switch"] = option(
        "blend", doc="how the stamping frame's b_x is chosen: blend = the site, drag, deformation-axis and "
                     "reference directions blended with smooth confidence weights (continuous as a contact "
                     "slides; the run time also follows the previous frame where no rule is confident); "
                     "switch = the first rule above its threshold decides (the paper's rule with fallbacks; "
                     "jumps at the thresholds)")
    frame_threshold: float = option(0.03, doc="tau = |tangential rho_1| / rho_0 below which the frame falls "
                                              "back to the deformation rule (0.02-0.05 suits unstructured "
                                              "gmsh meshes, whose quadrature noise in tau is ~3e-3; "
                                              "docs/METHOD.md §5.4)", check=in_range(0.0, 1.0))


@dataclass(frozen=True, kw_only=True)
class RestrictConfig:
    box: tuple[Point, Point] | None = option(None, doc="acquire only inside this axis-aligned box "
                                                       "[[x0,y0,z0],[x1,y1,z1]]")
    group: str | None = option(None,
                               doc="acquire only on this named surface region (a physical surface group)")

    def _validate(self):
        if self.box is not None and not all(a < b for a, b in zip(*self.box)):
            yield "box", f"expected box = [[x0,y0,z0],[x1,y1,z1]] with x0<x1, y0<y1, z0<z1, got {self.box}"


@dataclass(frozen=True, kw_only=True)
class SitesConfig:
    regions: int | Literal["auto"] = option(6,
                                            doc="k of k-means, or 'auto' (chosen by sites.criterion up to "
                                                "max_regions)",
                                            check=lambda v: (None if v == "auto" or v >= 1
                                                             else "an integer >= 1 or 'auto'"))
    max_regions: int = option(12, doc="largest k tried by 'auto'", check=in_range(2, 100))
    criterion: Literal["silhouette", "elbow"] = option("silhouette", doc="how 'auto' picks k")
    restrict: RestrictConfig = option(RestrictConfig(), doc="acquire only where detail appears")
    per_region: int = option(1, doc="acquisition points per region: the allowed vertices nearest the "
                                    "centroids of a k-means of the region's own site descriptors with this "
                                    "many clusters (1: the vertex nearest the region's centroid), so that "
                                    "the points cover the region's spread (distances to edges, "
                                    "thicknesses)", check=in_range(1, 100))
    points: tuple[Point, ...] = option((), doc="explicit acquisition points (override the clustering's "
                                               "choice); snapped to the nearest surface vertex")
    seed: int = option(0, doc="k-means random seed", check=non_negative)
    offsets: tuple[tuple[float, float], ...] = option(
        (), doc="sub-element phases: every acquisition point is also acquired at these offsets (a, b), in "
                "coarse spacings (mesh.coarse_size) along its site frame's b_x and b_y, projected onto the "
                "coarse surface (keys v<vertex>o<j>, j from 1). A contact between coarse vertices meets "
                "another coarse state than one at a vertex (docs/METHOD.md §12.9); examples at several "
                "phases let the deformation key pick the nearest", check=in_range(-1.0, 1.0))

    def _validate(self):
        seen = set()
        for j, (a, b) in enumerate(self.offsets):
            if a == 0.0 and b == 0.0:
                yield "offsets", (f"offsets[{j}] = [0, 0] is the acquisition point itself (always acquired); "
                                  "remove it")
            elif (a, b) in seen:
                yield "offsets", f"offsets[{j}] = [{a:g}, {b:g}] is given twice"
            seen.add((a, b))


@dataclass(frozen=True, kw_only=True)
class ToolConfig:
    shape: str = option("sphere", doc="tool registry: sphere")
    params: object = option(None, doc="the tool's own keys", variant=TOOLS, key="shape")


@dataclass(frozen=True, kw_only=True)
class PatternConfig:
    kind: str = option(doc="pattern registry: press | shear | probe")
    params: object = option(None, doc="the pattern's own keys", variant=PATTERNS, key="kind")


@dataclass(frozen=True, kw_only=True)
class StampConfig:
    radius: float = option(doc="R: the stamp covers [-R, R]^2 around the contact", unit="length",
                           check=positive)
    resolution: int = option(48, doc="G: the stamp is a G x G grid", check=in_range(4, 1024))
    taper: float = option(0.2, doc="fraction of R over which the stamp tapers to zero at its border",
                          check=in_range(0.0, 1.0))
    kind: Literal["detail", "fine"] = option(
        "detail", doc="what a stamp stores: detail = u_fine - u_coarse (the paper's d, added to the coarse "
                      "surface); fine = the fine displacement itself, from which the run time subtracts the "
                      "simulator's coarse displacement under the taper (so the coarse state's alignment with "
                      "the contact does not enter the stored field)")


@dataclass(frozen=True, kw_only=True)
class FitConfig:
    metric: Literal["ncc", "ncc+magnitude"] = option("ncc", doc="deformation distance: the paper's NCC (eq. "
                                                                "14) or NCC with a log-amplitude term")
    blend: Literal["rbf", "shepard"] = option(
        "shepard", doc="normalised Shepard weights (a convex blend of the examples' stamps, bounded by them "
                       "at any query) or interpolating RBF weights (docs/METHOD.md §7; the paper's: they "
                       "reproduce every example at its own key but extrapolate, by up to several times the "
                       "largest stamp, at contacts between and beyond the examples)")
    regularization: float = option(1e-8, doc="lambda of (Phi + lambda I)", check=non_negative)
    sigma_rho: tuple[float, float] = option((1e-3, 1e1), doc="log-grid range of sigma_rho", check=positive)
    sigma_u: tuple[float, float] = option((1e-3, 1e1), doc="log-grid range of sigma_u", check=positive)
    grid: int = option(25, doc="grid points per width", check=in_range(2, 400))
    top_k: int = option(8, doc="blend only the k largest weights at run time", check=in_range(1, 100000))
    transfer_floor: bool = option(True, doc="keep sigma_rho at least the median d_rho between a region's "
                                            "vertices and its acquisition point, so examples transfer within "
                                            "their region (leave-one-out alone, with examples at a few "
                                            "sites, favours a sigma_rho below every cross-site distance: no "
                                            "transfer at all)")
    cv: Literal["example", "point"] = option(
        "example", doc="what the width fit's cross-validation holds out: one example (leave-one-out) or "
                       "every example of its acquisition point (leave-one-point-out: it scores the widths at "
                       "points no example saw, as the runtime meets them; docs/METHOD.md §10.4)")
    load_scaling: Literal["none", "below", "linear"] = option(
        "below", doc="how the blended detail follows the load: 'below' shrinks it linearly with the query's "
                     "deformation amplitude below the blend's, to 0 at rest (no pop at first contact), "
                     "'linear' also grows it beyond, up to load_scale_max times; 'none' is the plain blend, "
                     "which cannot go below its shallowest example (docs/METHOD.md §7.7)")
    load_scale_max: float = option(1.5, doc="the largest factor of load_scaling = 'linear'",
                                   check=in_range(1.0, 1e6))

    def _validate(self):
        for key in ("sigma_rho", "sigma_u"):
            lo, hi = getattr(self, key)
            if not lo < hi:
                yield key, f"expected [min, max] with min < max, got {[lo, hi]}"


#: The [fit] keys that are KernelWidths keyword arguments (transfer_floor is applied before).
FIT_KEYS = ("metric", "blend", "regularization", "sigma_rho", "sigma_u", "grid", "top_k", "cv",
            "load_scaling", "load_scale_max")


@dataclass(frozen=True, kw_only=True)
class OutputConfig:
    paraview: bool = option(True, doc="write XDMF/VTX files of meshes, solutions and segmentations")
    figures: bool = option(True, doc="write PNG figures")
    fine_cache: bool = option(True, doc="keep each fine solve's surface fields under <output>/fine/ (about 1 "
                                        "MB a task), so that changing the coarse coupling or the stamps "
                                        "re-derives the examples without solving again")


@dataclass(frozen=True, kw_only=True)
class DemoConfig:
    frames: int = option(20, doc="frames of the runtime demo's moving contact", check=in_range(1, 100000))
    heldout: int = option(1, doc="contacts no example saw (random, inside the demo's region, not at "
                                 "vertices) solved directly with the fine model and predicted through the "
                                 "runtime for the report (0: none; each costs one fine "
                                 "solve)", check=in_range(0, 1000))
    heldout_seed: int = option(0, doc="seed of those contacts", check=non_negative)


@dataclass(frozen=True, kw_only=True)
class SceneConfig:
    scene: SceneSection = option(doc="name, units, output folder")
    object: ObjectConfig = option(doc="the object: shape, material, layers, support")
    mesh: MeshConfig = option(doc="coarse and fine meshes")
    descriptors: DescriptorConfig = option(doc="Hermite-moment descriptors")
    tool: ToolConfig = option(doc="the rigid tool")
    patterns: tuple[PatternConfig, ...] = option(doc="interaction patterns solved at every acquisition point",
                                                 check=lambda v: (None if v
                                                                  else "at least one [[patterns]] table"))
    stamp: StampConfig = option(doc="detail stamps")
    sites: SitesConfig = option(SitesConfig(), doc="site segmentation and acquisition points")
    solver: SolverConfig = option(SolverConfig(), doc="the fine hyperelastic contact solve")
    coarse: CoarseConfig = option(CoarseConfig(), doc="the coarse counterpart solve")
    fit: FitConfig = option(FitConfig(), doc="kernel widths and blending")
    output: OutputConfig = option(OutputConfig(), doc="files for people")
    demo: DemoConfig = option(DemoConfig(), doc="the runtime demo of `ddenrich run`")

    # Set by load_scene; not TOML keys.
    source: Path | None = dataclasses.field(default=None, compare=False, metadata={"internal": True})

    def _validate(self):
        corners = math.sqrt(2.0) * self.stamp.radius
        if self.mesh.fine_extent is not None and self.mesh.fine_extent < corners:
            yield "mesh.fine_extent", (f"expected fine_extent >= sqrt(2) x stamp.radius ({corners:.6g}: the "
                                       "stamp's corners must lie in the solved ball), got "
                                       f"{self.mesh.fine_extent}")
        if self.sites.restrict.group is not None:
            yield "sites.restrict.group", ("expected none: the acquisition restricts the points by "
                                           "sites.restrict.box only (a generated shape has no surface "
                                           "groups, and a user mesh's are not read for it), got "
                                           f"{self.sites.restrict.group!r}")
        extent = self.object.params.extent()
        if extent is not None:
            span = max(extent)
            if self.stamp.radius >= span:
                yield "stamp.radius", (f"expected a stamp radius smaller than the object ({span}), got "
                                       f"{self.stamp.radius}")
            if self.mesh.coarse_size > 0.5 * min(extent):
                yield "mesh.coarse_size", ("expected coarse_size <= half the smallest extent "
                                           f"({0.5 * min(extent)}), got {self.mesh.coarse_size}")
            for i, pattern in enumerate(self.patterns):
                for depth in _depths(pattern):
                    if depth >= min(extent):
                        yield f"patterns[{i}]", ("expected depths smaller than the object's smallest extent "
                                                 f"({min(extent)}), got {depth}")
            lower, upper = generated_bounds(extent)
            yield from object_size_errors(self, lower, upper, extent[0] * extent[1] * extent[2])

    @property
    def output_dir(self) -> Path:
        return Path(self.scene.output or f"runs/{self.scene.name}")

    @property
    def database_path(self) -> Path:
        return self.output_dir / f"{self.scene.name}.h5"

    def resolve(self, path: str) -> Path:
        """A path of the config, relative to the config file's folder."""
        p = Path(path)
        if p.is_absolute() or self.source is None:
            return p
        return self.source.parent / p

    def to_dict(self) -> dict:
        return to_dict(self)


def _depths(pattern: PatternConfig) -> tuple[float, ...]:
    p = pattern.params
    if hasattr(p, "depths"):
        return tuple(p.depths)
    return (p.depth,) if hasattr(p, "depth") else ()


def parse_scene(data: dict, source: str | Path | None = None) -> SceneConfig:
    """Validate a parsed TOML document into a :class:`SceneConfig`."""
    try:
        cfg = parse(SceneConfig, {k: v for k, v in data.items()}, "")
    except ConfigError as err:
        raise err.with_source(str(source)) if source else err
    return dataclasses.replace(cfg, source=Path(source) if source else None)


def load_scene(path: str | Path) -> SceneConfig:
    """Read and validate a scene file (:func:`~ddenrich.acquisition.scene._schema.read_toml`: UTF-8 TOML).

    Raises ConfigError (bad content, not UTF-8 text, an HDF5 file), FileNotFoundError or
    IsADirectoryError.
    """
    path = Path(path)
    return parse_scene(read_toml(path, "scene config"), path)


#: Keys that only plan tasks (which points are solved), not the object or its segmentation:
#: left out of a stage's hash when absent-equivalent (empty), so that a scene written before
#: they existed keeps its digest.
PLAN_ONLY_KEYS = {"sites": ("offsets",)}


def scene_hash(cfg: SceneConfig, *sections: str, plan: bool = True) -> str:
    """A short stable hash of the named sections (all when none): a stage's inputs.

    :data:`PLAN_ONLY_KEYS` are dropped when empty (an empty list hashes as if unset), and
    always with ``plan=False`` (a stage they do not enter: the object and its segmentation)."""
    d = cfg.to_dict()
    for section, keys in PLAN_ONLY_KEYS.items():
        if isinstance(d.get(section), dict):
            d[section] = {k: v for k, v in d[section].items() if not (k in keys and (not v or not plan))}
    if sections:
        d = {k: d.get(k) for k in sections}
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def _markdown_reference() -> str:
    lines = [
        "# Scene config reference",
        "",
        "Generated by `python -m ddenrich.acquisition.scene.config` from `acquisition/scene/config.py`;",
        "do not edit by hand. Lengths are in `scene.units`, moduli in Pa.",
        "",
        "| key | type | default | meaning |",
        "|---|---|---|---|",
    ]
    for key, tp, default, doc in describe(SceneConfig):
        lines.append(f"| `{key}` | {tp} | `{default}` | {doc} |")
    lines += ["", "## Checks across keys", "",
              "Besides each key's own type and range, a scene is refused (exit 2, the message names the key) "
              "when one of these fails. The extent is the object's bounding box (a generated shape's from "
              "its keys; a user mesh's once `ddenrich check`, `mesh`, `segment` or `acquire` reads the "
              "file).", "",
              "| key | rule |", "|---|---|"]
    lines += [f"| `{key}` | {rule} |" for key, rule in CROSS_CHECKS]
    return "\n".join(lines) + "\n"


#: The checks that relate several keys (documented in docs/CONFIG.md; each is done by a
#: ``_validate`` above or by :func:`~ddenrich.acquisition.scene.size_checks.tool_size_errors`).
CROSS_CHECKS = (
    ("mesh.fine_size", "at most `mesh.coarse_size`"),
    ("mesh.coarse_size", "at most half the object's smallest extent"),
    ("stamp.radius", "smaller than the object's largest extent"),
    ("patterns[i].depths", "every depth (and a shear's `depth`) smaller than the object's smallest extent"),
    ("tool.radius", f"at most {MAX_TOOL_FRACTION:g} x the object's smallest extent (half the thickness of a "
                    "flat object): a larger sphere presses a whole face at once, not a local contact; e.g. "
                    "on the 0.4 x 0.3 x 0.12 pillow at most 0.06"),
    ("patterns[i].tip_radius", "a probe's tip radius replaces `tool.radius` and obeys the same bound"),
    ("object.layers", "thinner in total than half the object's smallest extent; distinct names"),
    ("object.fillet", "below half the smallest edge (pillow, cube)"),
    ("object.cut", "its centre on the top face, its depth below the height (pillow)"),
    ("object.width, object.rim_height, object.concavity", "width < outer_radius, rim_height < height, the "
                                                          "upper surface above z = 0 (meniscus)"),
    ("sites.restrict.box", "x0 < x1, y0 < y1, z0 < z1; the box meets the object's bounding box (a generated "
                           "shape stands on z = 0, centred on the z axis) and holds part of its surface (a "
                           "user mesh's boundary vertex, or the bounding box of a generated shape's face; "
                           "read by `ddenrich check`, `mesh`, `segment` and `acquire`)"),
    ("sites.restrict.group", "unset: the acquisition restricts its points by `sites.restrict.box` only"),
    ("object.support", "`'bottom'` or `'none'` for a generated shape; a user mesh may also name one of its "
                       "physical surface groups"),
    ("patterns[i].drags", "every drag of a shear smaller than the object's smallest extent (a longer drag "
                          "carries the tool off the object)"),
    ("mesh.fine_extent", "at least sqrt(2) x `stamp.radius` (the stamp's corners lie in the solved ball)"),
    ("mesh.coarse_size, mesh.fine_size", "the estimated cells of the coarse mesh (generated shapes) and of "
                                         f"one fine mesh at most {MAX_CELLS:.0e}: 6 V / size^3 for a uniform "
                                         "mesh (V the object's volume: its bounding box for a generated "
                                         "shape, the file's cells for a user mesh), and for a graded fine "
                                         "mesh the same integrated over half balls around the point "
                                         "(acquisition/scene/mesh_sizes.py); `ddenrich check` prints the "
                                         "estimates"),
    ("solver.min_step", "at most `solver.initial_step`, which is at most `solver.max_step`"),
    ("fit.sigma_rho, fit.sigma_u", "`[min, max]` with min < max"),
)


if __name__ == "__main__":
    print(_markdown_reference(), end="")
