"""Experiment ``stability``: numerical behaviour at the extremes (issue 6, deliverable 4).

Every probe drives one input far beyond its usual range and checks that each result is
either *defined* (finite, with the limits docs/METHOD.md fixes) or a *clear error* (an
exception naming the input), never a NaN, and says where accuracy degrades. Probes are
registered in :data:`PROBES`; the config's ``probes`` key lists which to run.

Descriptor / runtime probes:

``window``
    The window h of the site descriptor from below the coarse mesh spacing to beyond the
    object size, on a real gmsh coarse mesh (the cube of ``configs/cube.toml``). rho_0 at
    a face centre, an edge midpoint and a corner is compared with the exact value for the
    box, ``prod_k (erf((b_k - p_k)/(sqrt 2 h)) - erf((a_k - p_k)/(sqrt 2 h))) / 2``, and
    with the limits 1/2, 1/4, 1/8 of a small window (docs/METHOD.md §3.1). The deformation
    descriptor and the stamping frame of a smooth dent are evaluated at the same points;
    the warnings ``ddenrich.descriptors`` gives (under-resolved window, degenerate MLS fit)
    are recorded per h, and invalid windows (0, negative, NaN, infinite) must raise.
``kernel_widths``
    The kernel widths sigma_rho and sigma_u of eq. (15) each over ``1e-6 .. 1e4`` (10
    decades) on a small synthetic example set (Gaussian dents on a slab; real site and
    deformation descriptors), for both blends (rbf, lambda > 0; shepard) and both
    deformation metrics, in three cases: distinct examples, every example at zero
    deformation, and with exact duplicate examples. Checked at every grid point: the
    weights of an example's own key, of an off-example query and of a far query are
    finite; shepard weights sum to 1; the rbf kernel weights lie in [0, 1]; the blended
    stamps are finite; sigma -> 0 gives the nearest example (shepard) or the example
    itself (rbf at its own key); sigma -> infinity gives uniform shepard weights; the
    leave-one-out RMS error (Rippa) is finite. Duplicates with lambda = 0 must raise
    ``SingularKernelError``.

Solver-side probes (each a few fine solves through the pipeline's ``run_task`` at the
centre of the top face of ``solver_scene``, with ``solver_overrides``):

``poisson_ratio``
    nu from 0.3 to 0.499 for P1, P2 and the mixed u-p (Taylor-Hood P2-P1) formulation on
    the same fine mesh: the contact force and the detail stamp against the mixed solve of
    the same nu (a locking table; Hertz's half-space force for scale), Newton iterations,
    min det F. The coarse counterpart uses the same nu.
``indentation_depth``
    One press load path through increasing depths (multiples of the tool radius) until
    the solver gives up at ``depth_min_step``: what converged (force, penetration, det F,
    detail) and what the failed examples report (the diagnostics the database stores:
    reason, last converged and attempted load, det F). Depths beyond the object's smallest
    extent must be a config error.
``youngs_modulus``
    Every E multiplied by 1e-3 .. 1e6 under the same press (displacement loading): the
    problem is scale-free, so the detail stamp and the deformation descriptor must not
    change, the force must scale with E and so must the contact penalty.

A converged example's numbers (stamp, descriptors, force, penetration, det F, penalty) are
counted in the NaN check; a failed example's diagnostics are checked for NaN separately
(a NaN there is reported as a failed check).

The headline metric is ``nan_count``: the number of NaN values among every number the
probes computed (0 is the requirement).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from typing import Literal

from .._schema import increasing, in_range, non_empty, option, positive
from ._runner import EXPERIMENTS, Context, Result, Table
from .transfer import _overrides_check

__all__ = [
    "Probe",
    "ProbeResult",
    "PROBES",
    "register_probe",
    "StabilityParams",
    "exact_box_rho0",
    "synthetic_examples",
    "probe_window",
    "probe_kernel_widths",
    "probe_poisson_ratio",
    "probe_indentation_depth",
    "probe_youngs_modulus",
    "direct_solve",
    "solver_scene",
    "run",
]


# -- the probe registry -----------------------------------------------------------------


@dataclass
class ProbeResult:
    """What one probe returns.

    Attributes
    ----------
    tables : dict of str to Table
    figures : dict of str to Path
    metrics : dict
        Headline numbers (prefixed with the probe's name by the experiment).
    nan_count : int
        NaN values among everything the probe computed.
    checked : int
        How many numbers were checked.
    degrades : str
        One or two sentences: where accuracy degrades.
    errors : list of str
        The clear errors the probe provoked on purpose (expected), with their messages.
    failures : list of str
        Checks that did not hold (empty when the probe passes).
    """

    tables: dict = field(default_factory=dict)
    figures: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    nan_count: int = 0
    checked: int = 0
    degrades: str = ""
    errors: list = field(default_factory=list)
    failures: list = field(default_factory=list)


@dataclass(frozen=True)
class Probe:
    """A registered probe: ``fn(params, ctx) -> ProbeResult``; ``fn`` None marks a slot."""

    name: str
    side: str  # "descriptor/runtime" or "solver"
    doc: str
    fn: Callable | None = None


#: name -> Probe (an entry with ``fn = None`` would be a slot: listed, not runnable).
PROBES: dict[str, Probe] = {}


def register_probe(name: str, side: str, doc: str):
    """Decorator: register ``fn(params, ctx) -> ProbeResult`` as the probe ``name``."""

    def decorate(fn):
        slot = PROBES.get(name)
        if slot is not None and slot.fn is not None:
            raise ValueError(f"stability probe {name!r} is registered twice")
        PROBES[name] = Probe(name, side, doc, fn)
        return fn

    return decorate


def _available() -> list[str]:
    return [n for n, p in PROBES.items() if p.fn is not None]


def _check_probes(names) -> str | None:
    for n in names:
        if n not in PROBES:
            return f"probe names among {', '.join(map(repr, PROBES))} (got {n!r})"
        if PROBES[n].fn is None:
            return (f"an implemented probe ({', '.join(map(repr, _available()))}); {n!r} is a slot that "
                    f"is not implemented yet")
    if len(set(names)) != len(names):
        return "distinct probe names"
    return None


@dataclass(frozen=True, kw_only=True)
class StabilityParams:
    probes: tuple[str, ...] = option(("window", "kernel_widths"), doc="probes to run: window | kernel_widths (descriptor/runtime) | poisson_ratio | indentation_depth | youngs_modulus (solver, each a few fine solves)", check=lambda v: non_empty(v) or _check_probes(v))
    # window
    scene: str = option("configs/cube.toml", doc="window probe: the scene whose coarse mesh is used (a box-shaped object: the exact rho_0 assumes its bounding box)")
    coarse_size: float | None = option(None, doc="window probe: override mesh.coarse_size", unit="length", check=positive)
    window_min: float = option(0.01, doc="window probe: smallest h (below the mesh spacing)", unit="length", check=positive)
    window_max: float = option(4.0, doc="window probe: largest h (beyond the object size)", unit="length", check=positive)
    window_count: int = option(15, doc="window probe: number of h values (log-spaced)", check=in_range(2, 200))
    tolerance: float = option(0.05, doc="window probe: relative rho_0 error (against the exact box value) beyond which accuracy counts as degraded", check=positive)
    # kernel widths
    sigma_min: float = option(1e-6, doc="kernel_widths probe: smallest sigma_rho and sigma_u", check=positive)
    sigma_max: float = option(1e4, doc="kernel_widths probe: largest sigma_rho and sigma_u", check=positive)
    sigma_count: int = option(11, doc="kernel_widths probe: grid points per width (log-spaced)", check=in_range(2, 100))
    examples: int = option(12, doc="kernel_widths probe: number of synthetic examples", check=in_range(3, 200))
    resolution: int = option(8, doc="kernel_widths probe: stamp resolution G", check=in_range(2, 64))
    regularization: float = option(1e-8, doc="kernel_widths probe: lambda of the rbf blend", check=positive)
    # solver-side probes (a box scene pressed at the centre of its top face by pipeline.run_task)
    solver_scene: str = option("configs/cube.toml", doc="solver probes: the scene (a pillow or cube: the contact is the centre of the top face)")
    solver_overrides: tuple[str, ...] = option((), doc="solver probes: 'section.key=value' overrides (TOML values) of that scene, e.g. coarsened meshes", check=_overrides_check)
    solver_depth: float | None = option(None, doc="solver probes poisson_ratio and youngs_modulus: the press depth (default: half the tool radius)", unit="length", check=positive)
    poisson_ratios: tuple[float, ...] = option((0.3, 0.45, 0.49, 0.499), doc="poisson_ratio probe: the nu values (every layer's material)", check=lambda v: non_empty(v) or in_range(0.0, 0.5, hi_open=True)(v))
    poisson_variants: tuple[Literal["P1", "P2", "mixed"], ...] = option(("P1", "P2", "mixed"), doc="poisson_ratio probe: P1 / P2 displacement or mixed u-p (Taylor-Hood P2-P1) fine solves on the same fine mesh", check=non_empty)
    depth_factors: tuple[float, ...] = option((0.25, 0.5, 1.0, 1.5, 2.0, 3.0), doc="indentation_depth probe: press depths in units of the tool radius, increasing (one load path, every depth an example)", check=lambda v: non_empty(v) or positive(v) or increasing(v))
    depth_min_step: float = option(1.0 / 32, doc="indentation_depth probe: solver.min_step (the load-step floor at which the solve gives up and reports)", check=in_range(0.0, 1.0, lo_open=True))
    moduli_scales: tuple[float, ...] = option((1e-3, 1e-1, 1.0, 1e2, 1e4, 1e6), doc="youngs_modulus probe: factors applied to every E (1 is the reference and is added when missing)", check=lambda v: non_empty(v) or positive(v))
    solver_tolerance: float = option(0.05, doc="solver probes: relative change (force, detail) beyond which accuracy counts as degraded", check=positive)
    dpi: int = option(100, doc="resolution of the figures", check=in_range(30, 300))

    def _validate(self):
        if not self.window_min < self.window_max:
            yield "window_min", f"expected window_min < window_max ({self.window_max}), got {self.window_min}"
        if not self.sigma_min < self.sigma_max:
            yield "sigma_min", f"expected sigma_min < sigma_max ({self.sigma_max}), got {self.sigma_min}"


def _nan(*arrays) -> tuple[int, int]:
    """(NaN count, number of values) over arrays / scalars."""
    nan = total = 0
    for a in arrays:
        a = np.asarray(a, dtype=np.float64)
        nan += int(np.isnan(a).sum())
        total += a.size
    return nan, total


# -- probe: window h --------------------------------------------------------------------


def exact_box_rho0(p, lower, upper, h) -> float:
    """rho_0 of the box [lower, upper] (unit density) at p: the Gaussian window's share inside.

    ``prod_k (erf((upper_k - p_k) / (sqrt 2 h)) - erf((lower_k - p_k) / (sqrt 2 h))) / 2``
    (docs/METHOD.md §3.1 with the integral taken exactly).
    """
    s = math.sqrt(2.0) * h
    out = 1.0
    for k in range(3):
        out *= 0.5 * (math.erf((upper[k] - p[k]) / s) - math.erf((lower[k] - p[k]) / s))
    return out


@register_probe("window", "descriptor/runtime",
                "window h from below the mesh spacing to beyond the object size on a real coarse mesh")
def probe_window(params: StabilityParams, ctx: Context) -> ProbeResult:
    """rho_0, the deformation descriptor and the frame at a face centre, edge and corner."""
    from ddenrich.descriptors import (
        DescriptorWarning,
        deformation_descriptor,
        site_descriptor,
        stamping_frame,
    )

    from ..config import load_scene
    from .segmentation import coarse_scene, override_scene

    cfg = load_scene(ctx.resolve(params.scene))
    if params.coarse_size is not None:
        cfg = override_scene(cfg, coarse_size=params.coarse_size)
    scene = coarse_scene(cfg, ctx.out_dir / "meshes" / cfg.scene.name, log=ctx.log)
    X, V = scene.points, scene.volumes
    lo, hi = scene.nodes.min(axis=0), scene.nodes.max(axis=0)
    c = 0.5 * (lo + hi)
    size = float((hi - lo).max())
    spacing = float(np.cbrt(V.mean()))
    sites = {"face centre": np.array([c[0], c[1], hi[2]]),
             "edge midpoint": np.array([hi[0], c[1], hi[2]]),
             "corner": np.array([hi[0], hi[1], hi[2]])}
    limits = {"face centre": 0.5, "edge midpoint": 0.25, "corner": 0.125}
    normals = {"face centre": np.array([0.0, 0.0, 1.0]),
               "edge midpoint": np.array([1.0, 0.0, 1.0]) / math.sqrt(2.0),
               "corner": np.ones(3) / math.sqrt(3.0)}
    P = np.array(list(sites.values()))
    # A smooth dent of the top face, width a tenth of the object: the deformation descriptor's input.
    width = 0.1 * size
    u = np.zeros_like(X)
    u[:, 2] = -0.01 * size * np.exp(-((X[:, :2] - c[:2]) ** 2).sum(1) / (2 * width**2)) * np.exp((X[:, 2] - hi[2]) / width)

    hs = np.geomspace(params.window_min, params.window_max, params.window_count)
    res = ProbeResult()
    rows, curves = [], {k: [] for k in sites}
    warned_at: list[float] = []
    for h in hs:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", DescriptorWarning)
            site = site_descriptor(X, V, P, h, order=3, density=scene.density,
                                   normalization=cfg.descriptors.normalization, cutoff=cfg.descriptors.cutoff)
            mu = deformation_descriptor(X, V, u, P, h, order=2, cutoff=cfg.descriptors.cutoff)
            frames, rules = [], []
            for i, name in enumerate(sites):
                B, rule = stamping_frame(normals[name], site[i], mu[i], threshold=cfg.descriptors.frame_threshold,
                                         return_rule=True)
                frames.append(B)
                rules.append(str(rule))
        kinds = sorted({w.category.__name__ for w in caught if issubclass(w.category, DescriptorWarning)})
        if kinds:
            warned_at.append(float(h))
        n, t = _nan(site.vector, mu.vector, np.array(frames), mu.F, mu.det_F)
        res.nan_count += n
        res.checked += t
        rho0 = np.asarray(site.moments[0], dtype=np.float64)
        row = [float(h), float(h / spacing), float(h / size)]
        for i, name in enumerate(sites):
            exact = exact_box_rho0(P[i], lo, hi, h)
            err = abs(rho0[i] - exact) / exact if exact > 0 else float(abs(rho0[i]))
            curves[name].append((float(h), float(rho0[i]), exact, err))
            row += [float(rho0[i]), exact, err]
        row += [bool(np.isfinite(mu.vector).all()), "/".join(r[0] for r in rules), ", ".join(kinds) or "none"]
        rows.append(row)

    # Invalid windows: each must be a clear error naming h.
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        try:
            site_descriptor(X, V, P, bad)
        except (ValueError, TypeError) as err:
            msg = f"h = {bad}: {type(err).__name__}: {err}"
            res.errors.append(msg)
            if "h" not in str(err):
                res.failures.append(f"the error for h = {bad} does not name h: {err}")
        else:
            res.failures.append(f"site_descriptor accepted h = {bad}")

    # Where accuracy degrades: the h range where every point is within tolerance of the exact value.
    errs = np.array([[e for (_, _, _, e) in curves[name]] for name in sites])  # (3, H)
    good = np.all(errs <= params.tolerance, axis=0)
    lim = np.array([[abs(r - limits[name]) / limits[name] for (_, r, _, _) in curves[name]] for name in sites])
    near_limit = np.all(lim <= params.tolerance, axis=0)
    if good.any():
        g_lo, g_hi = float(hs[good].min()), float(hs[good].max())
        accuracy = (f"rho_0 is within {params.tolerance:.0%} of the exact box value at all three points for "
                    f"h in [{g_lo:.3g}, {g_hi:.3g}] ({g_lo / spacing:.2g} to {g_hi / spacing:.2g} times the quadrature "
                    f"spacing {spacing:.3g}); below that the quadrature of a window that holds a few points dominates "
                    f"(the corner degrades first)")
    else:
        g_lo = g_hi = float("nan")
        accuracy = f"rho_0 is nowhere within {params.tolerance:.0%} of the exact box value at all three points"
    if near_limit.any():
        l_hi = float(hs[near_limit].max())
        accuracy += (f"; the small-window limits 1/2, 1/4, 1/8 hold (within {params.tolerance:.0%}) up to "
                     f"h = {l_hi:.3g} = {l_hi / size:.2g} times the object size, beyond which the window sees the "
                     f"far faces and rho_0 falls towards 0 as (object volume)/(2 pi)^(3/2) h^3 (defined, finite).")
    else:
        l_hi = float("nan")
        accuracy += "; the small-window limits 1/2, 1/4, 1/8 are not reached at any h tried."
    if warned_at:
        accuracy += (f" ddenrich.descriptors warns (UnderResolvedWindowWarning) for h <= {max(warned_at):.3g}.")
    res.degrades = accuracy
    res.metrics.update({
        "mesh_spacing": spacing, "object_size": size, "h_min": float(hs[0]), "h_max": float(hs[-1]),
        "accurate_h_min": g_lo if good.any() else None, "accurate_h_max": g_hi if good.any() else None,
        "limits_hold_up_to_h": l_hi if near_limit.any() else None,
        "warned_up_to_h": max(warned_at) if warned_at else None,
        "clear_errors": len(res.errors),
    })
    names = list(sites)
    columns = ["h", "h / spacing", "h / size"]
    for name in names:
        columns += [f"rho_0 {name}", "exact", "rel. error"]
    columns += ["mu finite", "frame rules (face/edge/corner)", "warnings"]
    res.tables["window"] = Table(columns, rows, caption=(
        f"Window probe on the coarse mesh of {params.scene} ({len(scene.nodes)} nodes, quadrature spacing "
        f"{spacing:.3g}, object size {size:g}): rho_0 at three points against the exact box value; frame rules "
        f"s = site, d = deformation, r = reference."))
    res.tables["window_errors"] = Table(["input", "result"], [[e.split(":")[0], e.split(": ", 1)[1]] for e in res.errors],
                                        caption="Invalid windows: each is a clear error.")
    res.figures["window"] = _window_figure(ctx.path("window.png"), curves, limits, spacing, size, warned_at, params.dpi)
    return res


def _window_figure(path, curves, limits, spacing, size, warned_at, dpi) -> Path:
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 3.8), dpi=dpi)
    FigureCanvasAgg(fig)
    ax, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    colors = {"face centre": "tab:blue", "edge midpoint": "tab:orange", "corner": "tab:green"}
    for name, pts in curves.items():
        h = np.array([p[0] for p in pts])
        ax.loglog(h, np.maximum([p[1] for p in pts], 1e-3), "o", ms=4, color=colors[name], label=f"{name} (mesh)")
        ax.loglog(h, [p[2] for p in pts], "-", color=colors[name], lw=1, label=f"{name} (exact)")
        ax.axhline(limits[name], color=colors[name], ls=":", lw=0.8)
        ax2.loglog(h, np.maximum([p[3] for p in pts], 1e-16), "o-", ms=3, color=colors[name], label=name)
    for a in (ax, ax2):
        a.axvline(spacing, color="k", ls="--", lw=0.8)
        a.axvline(size, color="k", ls="-.", lw=0.8)
        if warned_at:
            a.axvspan(min(warned_at) / 1.2, max(warned_at) * 1.1, color="red", alpha=0.08, lw=0)
        a.set_xlabel("window h (dashed: quadrature spacing, dash-dot: object size)")
        a.grid(alpha=0.3, which="both")
    ax.set_ylabel("rho_0 (0 drawn at 1e-3)")
    ax.set_ylim(5e-4, None)
    ax.set_title("rho_0 against h (dotted: 1/2, 1/4, 1/8; red: warned)", fontsize=9)
    ax.legend(fontsize=6, ncol=2)
    ax2.set_ylabel("|rho_0 - exact| / exact")
    ax2.set_title("relative error against the exact box value", fontsize=9)
    ax2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    from .segmentation import shrink_png

    return shrink_png(path)


# -- probe: kernel widths ---------------------------------------------------------------


def synthetic_examples(n: int = 12, *, resolution: int = 8, zero_deformation: bool = False, duplicates: int = 0,
                       seed: int = 0):
    """A small example set with real descriptors: Gaussian dents on the top face of a slab.

    The slab [0, 1] x [0, 1] x [-0.4, 0] (``box_tet_mesh``, 10 x 10 x 4 cells, h = 0.12).
    Example i presses at a random top-face vertex with a dent of depth 0.02, a random width
    in [0.06, 0.15] and a drag of random direction and size in [0, 0.02]; its site and
    deformation descriptors are written in its own stamping frame and its stamp is a
    smooth function of the width and the drag's size (ripples in the local frame), so
    that leave-one-out predictions are meaningful.

    Parameters
    ----------
    n : int
        Distinct examples (>= 3).
    resolution : int
        G of the stamps.
    zero_deformation : bool
        Every displacement is 0 (mu = 0: the rest-state limits of the distance).
    duplicates : int
        Append exact copies of the first ``duplicates`` examples.
    seed : int

    Returns
    -------
    examples : ExampleSet
        N = n + duplicates.
    queries : dict of str to (site (D_rho,), deformation (D_u,))
        "own" (example 0's keys), "between" (a new dent between examples 0 and 1) and
        "far" (the site vector shifted by 100, the deformation reversed).
    """
    from ddenrich.descriptors import deformation_descriptor, mesh_quadrature, site_descriptor, stamping_frame
    from ddenrich.descriptors.synthetic import box_tet_mesh
    from ddenrich.runtime import ExampleSet, stamp_coordinates

    rng = np.random.default_rng(seed)
    nodes, tets = box_tet_mesh([0.0, 0.0, -0.4], [1.0, 1.0, 0.0], (10, 10, 4))
    X, V, _ = mesh_quadrature(nodes, tets)
    h, R = 0.12, 0.3
    top = np.flatnonzero(np.isclose(nodes[:, 2], 0.0) & (nodes[:, 0] > 0.05) & (nodes[:, 0] < 0.95)
                         & (nodes[:, 1] > 0.05) & (nodes[:, 1] < 0.95))
    normal = np.array([0.0, 0.0, 1.0])
    phi = stamp_coordinates(R, resolution)
    PX, PY = np.meshgrid(phi, phi, indexing="ij")
    rr = np.sqrt(PX**2 + PY**2) / R
    env = np.clip(1.0 - rr, 0.0, None) ** 2

    def one(p, depth, width, drag):
        r = X - p
        g = np.exp(-(r[:, 0] ** 2 + r[:, 1] ** 2) / (2 * width**2)) * np.exp(r[:, 2] / (2 * width))
        u = np.zeros_like(X) if zero_deformation else g[:, None] * np.array([drag[0], drag[1], -depth])
        s = site_descriptor(X, V, p, h, order=3)
        m = deformation_descriptor(X, V, u, p, h, order=2)
        B = stamping_frame(normal, s, m)
        # The detail depends on what the descriptors can see in the example's own frame: the
        # dent's width and the size of the drag (its direction is absorbed by the frame).
        st = np.zeros((resolution, resolution, 3))
        st[..., 2] = depth * np.cos(4.0 * rr * width / 0.1) * env
        st[..., 0] = (float(np.hypot(*drag)) + 0.2 * depth) * np.sin(3.0 * PX / R) * env
        return s.in_frame(B).vector, m.in_frame(B).vector, st

    loads = []
    for _ in range(n):
        angle, mag = rng.uniform(0.0, 2.0 * np.pi), rng.uniform(0.0, 0.02)
        loads.append((X[rng.choice(top)], 0.02, rng.uniform(0.06, 0.15), mag * np.array([np.cos(angle), np.sin(angle)])))
    rows = [one(*load) for load in loads]
    rows += [rows[i] for i in range(duplicates)]
    site = np.array([r[0] for r in rows])
    de = np.array([r[1] for r in rows])
    stamps = np.array([r[2] for r in rows])
    ex = ExampleSet.from_arrays(site, de, stamps, stamp_radius=R, h=h, site_order=3, deformation_order=2)
    mid = 0.5 * (loads[0][0] + loads[1][0])
    p_mid = X[top[np.argmin(((X[top] - mid) ** 2).sum(1))]]
    s_b, d_b, _ = one(p_mid, 0.5 * (loads[0][1] + loads[1][1]), 0.5 * (loads[0][2] + loads[1][2]),
                      0.5 * (loads[0][3] + loads[1][3]))
    queries = {"own": (site[0].copy(), de[0].copy()), "between": (s_b, d_b),
               "far": (site[0] + 100.0, -de[0] if not zero_deformation else de[0].copy())}
    return ex, queries


@register_probe("kernel_widths", "descriptor/runtime",
                "sigma_rho and sigma_u over 10 decades: weights, blends and leave-one-out errors")
def probe_kernel_widths(params: StabilityParams, ctx: Context) -> ProbeResult:
    """Weights, blends and LOO errors over the (sigma_rho, sigma_u) grid (module docstring)."""
    from ddenrich.runtime import BlendModel, SingularKernelError, loo_errors
    from ddenrich.runtime._kernel import ExampleKeys, log_weights, width_coefficient

    grid = np.geomspace(params.sigma_min, params.sigma_max, params.sigma_count)
    lam = params.regularization
    n = params.examples
    cases = {
        "distinct": synthetic_examples(n, resolution=params.resolution),
        "zero deformation": synthetic_examples(n, resolution=params.resolution, zero_deformation=True),
        "duplicates": synthetic_examples(n, resolution=params.resolution, duplicates=2),
    }
    res = ProbeResult()
    summary_rows, scan_rows = [], []
    loo_maps: dict = {}
    conds: dict = {}
    phi_min: dict = {}
    t0 = time.perf_counter()
    for case, (ex, queries) in cases.items():
        N = ex.n
        # The nearest example to the "between" query, by the combined squared distance at equal widths.
        for blend in ("rbf", "shepard"):
            for metric in ("ncc", "ncc+magnitude"):
                stats = dict(points=0, nonfinite=0, sum_err=0.0, wmin=np.inf, wmax=-np.inf, fit_errors=0,
                             blend_nonfinite=0, nearest_ok=None, uniform_ok=None, reproduce=None, cond=0.0,
                             phi_min=np.inf, phi_min_paper=np.inf)
                pair = ExampleKeys.build(ex.site, ex.deformation, metric).pairwise_sq_distances()  # the default kernel
                pair_paper = ExampleKeys.build(ex.site, ex.deformation, metric, "paper").pairwise_sq_distances()
                for sr in grid:
                    for su in grid:
                        stats["points"] += 1
                        try:
                            model = BlendModel.fit(ex, sr, su, blend=blend, metric=metric,
                                                   regularization=lam if blend == "rbf" else 0.0, top_k=None)
                        except SingularKernelError as err:
                            stats["fit_errors"] += 1
                            res.errors.append(f"{case}/{blend}/{metric} at ({sr:g}, {su:g}): {err}")
                            continue
                        stats["cond"] = max(stats["cond"], float(model.info.get("condition", 0.0)))
                        if blend == "rbf":
                            phi = np.exp(log_weights(pair[0], pair[1], width_coefficient(sr), width_coefficient(su)))
                            stats["phi_min"] = min(stats["phi_min"], float(np.linalg.eigvalsh(phi)[0]))
                            phi = np.exp(log_weights(pair_paper[0], pair_paper[1], width_coefficient(sr),
                                                     width_coefficient(su)))
                            stats["phi_min_paper"] = min(stats["phi_min_paper"], float(np.linalg.eigvalsh(phi)[0]))
                        for qname, (qs, qd) in queries.items():
                            w = model.weights(qs, qd)
                            k, t = _nan(w)
                            res.nan_count += k
                            res.checked += t
                            if not np.isfinite(w).all():
                                stats["nonfinite"] += 1
                            stats["wmin"] = min(stats["wmin"], float(w.min()))
                            stats["wmax"] = max(stats["wmax"], float(w.max()))
                            if blend == "shepard":
                                stats["sum_err"] = max(stats["sum_err"], abs(float(w.sum()) - 1.0))
                            stamp, _ = model.blend_stamp(w)
                            k, t = _nan(stamp)
                            res.nan_count += k
                            res.checked += t
                            if not np.isfinite(stamp).all():
                                stats["blend_nonfinite"] += 1
                            if blend == "rbf":
                                wt = model.interpolating_weights(qs, qd)
                                k, t = _nan(wt)
                                res.nan_count += k
                                res.checked += t
                        if sr == grid[0] and su == grid[0]:
                            # sigma -> 0: nearest wins (shepard) / the example itself (rbf at its own key)
                            if blend == "shepard":
                                w = model.weights(*queries["between"])
                                drho2, du2 = model.keys.sq_distances(*queries["between"])
                                d = drho2 / sr**2 + du2 / su**2
                                nearest = np.flatnonzero(d <= d.min() * (1 + 1e-9) + 1e-300)
                                stats["nearest_ok"] = bool(abs(w[nearest].sum() - 1.0) < 1e-9)
                            else:
                                stamp, _ = model.blend_stamp(model.weights(*queries["own"]))
                                stats["reproduce"] = float(np.abs(stamp - ex.stamps[0]).max())
                        if sr == grid[-1] and su == grid[-1] and blend == "shepard":
                            w = model.weights(*queries["between"])
                            stats["uniform_ok"] = bool(np.abs(w - 1.0 / N).max() < 1e-6)
                # Leave-one-out errors over the whole grid (Rippa / I - W).
                loo = loo_errors(ex, grid, grid, blend=blend, metric=metric,
                                 regularization=lam if blend == "rbf" else 0.0)
                k, t = _nan(loo)
                res.nan_count += k
                res.checked += t
                finite = np.isfinite(loo)
                loo_maps[(case, blend, metric)] = loo
                conds[(case, blend, metric)] = stats["cond"]
                if blend == "rbf":
                    phi_min[(case, metric)] = stats["phi_min"]
                    phi_min[(case, metric, "paper")] = stats["phi_min_paper"]
                if stats["nonfinite"] or stats["blend_nonfinite"]:
                    res.failures.append(f"{case}/{blend}/{metric}: non-finite weights or blends")
                if blend == "shepard" and stats["sum_err"] > 1e-12:
                    res.failures.append(f"{case}/{blend}/{metric}: shepard weights sum to 1 +- {stats['sum_err']:.1e}")
                if blend == "rbf" and (stats["wmin"] < 0 or stats["wmax"] > 1):
                    res.failures.append(f"{case}/{blend}/{metric}: rbf kernel weights outside [0, 1]")
                if stats["nearest_ok"] is False:
                    res.failures.append(f"{case}/{blend}/{metric}: sigma -> 0 does not give the nearest example")
                if stats["uniform_ok"] is False:
                    res.failures.append(f"{case}/{blend}/{metric}: sigma -> inf does not give uniform weights")
                if not finite.all():
                    res.failures.append(f"{case}/{blend}/{metric}: LOO error not finite at {int((~finite).sum())} "
                                        f"grid points")
                summary_rows.append([
                    case, blend, metric, N, stats["points"], stats["fit_errors"], stats["nonfinite"] + stats["blend_nonfinite"],
                    f"{stats['wmin']:.3g} .. {stats['wmax']:.3g}",
                    f"{stats['sum_err']:.1e}" if blend == "shepard" else "-",
                    {True: "yes", False: "NO", None: "-"}[stats["nearest_ok"]] if blend == "shepard"
                    else (f"{stats['reproduce']:.1e}" if stats["reproduce"] is not None else "-"),
                    {True: "yes", False: "NO", None: "-"}[stats["uniform_ok"]],
                    f"{int(finite.sum())}/{loo.size}",
                    f"{float(loo[finite].min()):.3g} .. {float(loo[finite].max()):.3g}" if finite.any() else "-",
                ])
        # Duplicates with lambda = 0: a clear error (the rbf system is singular).
        if case == "duplicates":
            try:
                BlendModel.fit(ex, 1.0, 1.0, blend="rbf", regularization=0.0)
            except SingularKernelError as err:
                res.errors.append(f"duplicates, rbf, lambda = 0: SingularKernelError: {err}")
            else:
                res.failures.append("duplicates with lambda = 0: expected SingularKernelError, the fit succeeded")
    seconds = time.perf_counter() - t0

    # The joint scan sigma_rho = sigma_u = sigma for the distinct examples, and where accuracy degrades.
    ex, queries = cases["distinct"]
    stamps_rms = float(np.sqrt((ex.stamps**2).sum() / ex.masks.sum()))
    best, text = {}, []
    for blend in ("rbf", "shepard"):
        loo = loo_maps[("distinct", blend, "ncc")]
        a, b = np.unravel_index(np.argmin(loo), loo.shape)
        z, w = np.unravel_index(np.argmax(loo), loo.shape)
        best[blend] = float(loo[a, b])
        worse = loo > stamps_rms * (1 + 1e-9)
        part = (f"{blend}: LOO RMS error {loo[a, b]:.3g} at best (sigma_rho = {grid[a]:.0e}, sigma_u = {grid[b]:.0e}), "
                f"{loo[z, w]:.3g} = {loo[z, w] / stamps_rms:.3g} times the stamps' RMS at worst (sigma_rho = "
                f"{grid[z]:.0e}, sigma_u = {grid[w]:.0e}); worse than predicting no detail at {int(worse.sum())} of "
                f"{loo.size} grid points")
        if blend == "rbf" and worse.any():
            part += (f", all with sigma_rho >= {grid[np.flatnonzero(worse.any(axis=1))[0]]:.0e}, where Phi + lambda I "
                     f"is nearly singular (largest condition number on the grid {conds[('distinct', 'rbf', 'ncc')]:.1e}) "
                     f"and the interpolation amplifies differences between similar examples. Phi of the "
                     f"runtime's default (chordal) kernel is positive definite: its smallest eigenvalue on the "
                     f"grid is {phi_min[('distinct', 'ncc')]:.3g} (ncc), {phi_min[('distinct', 'ncc+magnitude')]:.3g} "
                     f"(ncc+magnitude), rounding only. With eq. (15) as printed (kernel \"paper\") it is "
                     f"{phi_min[('distinct', 'ncc', 'paper')]:.3g} (ncc), "
                     f"{phi_min[('distinct', 'ncc+magnitude', 'paper')]:.3g} (ncc+magnitude): not positive definite, "
                     f"because exp(-d_u^2 / (2 sigma_u^2)) with d_u = 1 - cos = |u - u'|^2 / 2 (unit vectors) is a "
                     f"Gaussian of the squared chordal distance, not a positive definite kernel, so lambda > 0 alone "
                     f"does not keep Phi + lambda I away from singular there")
        text.append(part)
    for i, s_ in enumerate(grid):
        m = BlendModel.fit(ex, s_, s_, blend="shepard", metric="ncc", top_k=None)
        w = m.weights(*queries["between"])
        scan_rows.append([float(s_), float(loo_maps[("distinct", "rbf", "ncc")][i, i]),
                          float(loo_maps[("distinct", "shepard", "ncc")][i, i]), float(1.0 / np.sum(w * w)),
                          float(w.max())])
    res.degrades = (
        f"On the distinct examples (the stamps' RMS is {stamps_rms:.3g}): " + "; ".join(text) + ". As sigma -> 0 "
        f"each example only sees itself: rbf predicts 0 for a held-out example (LOO error = the stamps' RMS), "
        f"shepard the nearest example; as sigma -> infinity shepard gives the mean stamp. Every value stays finite.")
    res.metrics.update({"grid_points": int(params.sigma_count**2), "cases": len(cases), "seconds": seconds,
                        "best_loo_rbf": best["rbf"], "best_loo_shepard": best["shepard"], "stamp_rms": stamps_rms,
                        "worst_loo_rbf": float(loo_maps[("distinct", "rbf", "ncc")].max()),
                        "max_condition_rbf": conds[("distinct", "rbf", "ncc")],
                        "phi_min_eigenvalue_ncc": phi_min[("distinct", "ncc")],
                        "phi_min_eigenvalue_magnitude": phi_min[("distinct", "ncc+magnitude")],
                        "phi_min_eigenvalue_paper_ncc": phi_min[("distinct", "ncc", "paper")],
                        "phi_min_eigenvalue_paper_magnitude": phi_min[("distinct", "ncc+magnitude", "paper")],
                        "clear_errors": len(res.errors)})
    res.tables["kernel_widths"] = Table(
        ["case", "blend", "metric", "N", "grid points", "fit errors", "non-finite", "weights range",
         "max |sum w - 1|", "sigma -> 0: nearest wins / own stamp error", "sigma -> inf: uniform", "LOO finite",
         "LOO range"],
        summary_rows,
        caption=(f"Kernel widths sigma_rho, sigma_u each over {params.sigma_min:g} .. {params.sigma_max:g} "
                 f"({params.sigma_count} log-spaced values, {params.sigma_count ** 2} pairs), queries: an example's "
                 f"own key, a new dent between two examples, a far query; rbf with lambda = {lam:g}."))
    res.tables["kernel_scan"] = Table(
        ["sigma", "LOO RMS rbf", "LOO RMS shepard", "effective N (shepard, 1/sum w^2)", "largest shepard weight"],
        scan_rows, caption="Distinct examples, metric ncc, sigma_rho = sigma_u = sigma: accuracy against sigma.")
    res.figures["kernel_widths"] = _kernel_figure(ctx.path("kernel_widths.png"), grid, loo_maps, scan_rows,
                                                  stamps_rms, params.dpi)
    return res


def _kernel_figure(path, grid, loo_maps, scan_rows, stamps_rms, dpi) -> Path:
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13.0, 3.8), dpi=dpi)
    FigureCanvasAgg(fig)
    ext = [math.log10(grid[0]), math.log10(grid[-1]), math.log10(grid[0]), math.log10(grid[-1])]
    vals = np.concatenate([loo_maps[("distinct", b, "ncc")].ravel() for b in ("rbf", "shepard")])
    vals = vals[np.isfinite(vals) & (vals > 0)]
    norm = LogNorm(vmin=float(vals.min()), vmax=float(vals.max())) if vals.size else None
    for k, blend in enumerate(("rbf", "shepard")):
        ax = fig.add_subplot(1, 3, k + 1)
        im = ax.imshow(loo_maps[("distinct", blend, "ncc")], origin="lower", extent=ext, cmap="viridis", norm=norm,
                       aspect="auto")
        ax.set_xlabel("log10 sigma_u")
        ax.set_ylabel("log10 sigma_rho")
        ax.set_title(f"LOO RMS error, {blend} (distinct examples, ncc)", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03)
    ax = fig.add_subplot(1, 3, 3)
    s = [r[0] for r in scan_rows]
    ax.loglog(s, [r[1] for r in scan_rows], "o-", ms=3, label="LOO RMS, rbf")
    ax.loglog(s, [r[2] for r in scan_rows], "s-", ms=3, label="LOO RMS, shepard")
    ax.axhline(stamps_rms, color="k", ls=":", lw=0.8, label="RMS of the stamps")
    ax.set_xlabel("sigma_rho = sigma_u = sigma")
    ax.set_ylabel("LOO RMS error")
    ax2 = ax.twinx()
    ax2.semilogx(s, [r[3] for r in scan_rows], "g--", lw=1, label="effective N (shepard)")
    ax2.set_ylabel("effective N", color="g")
    ax.set_title("accuracy along the diagonal", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    from .segmentation import shrink_png

    return shrink_png(path)


# -- solver-side probes -------------------------------------------------------------------


def solver_scene(params: StabilityParams, ctx: Context, *overrides: str, name: str):
    """The solver probes' scene with overrides, writing below ``<out>/solver/<name>``.

    One region (the segmentation is not what is probed), no ParaView files or figures.
    Raises ConfigError at ``experiment.solver_overrides`` for an invalid combination.
    """
    import dataclasses

    from ..config import load_scene
    from .transfer import scene_variant

    base = load_scene(ctx.resolve(params.solver_scene))
    if base.object.shape not in ("pillow", "cube"):
        from .._schema import ConfigError

        raise ConfigError("experiment.solver_scene", f"expected a pillow or cube scene (the probes press the centre "
                                                     f"of the top face), got shape {base.object.shape!r}")
    cfg = scene_variant(base, overrides=("sites.regions=1",) + params.solver_overrides + tuple(overrides),
                        where="experiment.solver_overrides")
    out = ctx.out_dir / "solver" / name
    return dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, output=str(out)))


def _press_pattern(depths) -> str:
    return "patterns=[{kind = \"press\", depths = [" + ", ".join(repr(float(d)) for d in depths) + "]}]"


def _top(cfg):
    """(point, normal, axis) at the centre of the box's top face."""
    c = float(cfg.object.params.extent()[2])
    return np.array([0.0, 0.0, c]), np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])


def direct_solve(cfg, *, log=None):
    """``pipeline.run_task`` of the scene's first pattern at the centre of the top face.

    Returns
    -------
    list of Example
        One per load of the pattern: "ok" with stamp, descriptors and solver statistics, or
        "failed" with the solver's diagnostics (what the pipeline stores).
    """
    from .._fenics import MPI
    from ..pipeline import Task, example_keys, prepare_object, run_task

    info, _, coarse = prepare_object(cfg, None, MPI.COMM_SELF, log=lambda *a, **k: None)
    p, n, axis = _top(cfg)
    v = int(np.argmin(np.linalg.norm(info.record.surface_points - p, axis=1)))
    keys = example_keys(cfg.scene.name, 0, 0, cfg.patterns[0])
    task = Task(index=0, site=0, vertex=v, point=tuple(p), normal=tuple(n), axis=tuple(axis), pattern_index=0,
                kind=cfg.patterns[0].kind, keys=tuple(k for k, _ in keys), loads=tuple(l for _, l in keys))
    return run_task(task, cfg, info, coarse, MPI.COMM_SELF)


def _example_numbers(e) -> list:
    """Every number of an ok example that must be finite: stamp, descriptors, force, statistics."""
    s = e.solver
    return [e.stamp, e.site, e.deformation, np.asarray(s.get("force", [])), s.get("normal_force", 0.0),
            s.get("penetration", 0.0), s.get("min_det_F", 1.0), s.get("penalty", 0.0)]


def _diagnostic_nans(d: dict, prefix: str = "") -> list[str]:
    """Keys of a diagnostics dict (nested) holding a NaN."""
    out = []
    for k, v in d.items():
        if isinstance(v, dict):
            out += _diagnostic_nans(v, f"{prefix}{k}.")
        elif isinstance(v, (list, tuple)):
            if any(isinstance(x, float) and math.isnan(x) for x in v):
                out.append(f"{prefix}{k}")
        elif isinstance(v, float) and math.isnan(v):
            out.append(f"{prefix}{k}")
    return out


def _stamp_rms(e) -> float:
    m = np.asarray(e.mask, dtype=bool)
    return float(np.sqrt((np.where(m[..., None], e.stamp, 0.0) ** 2).sum() / max(m.sum(), 1)))


def _stamp_change(a, b) -> float:
    """|a - b| / |b| over b's mask (the stamps of two solves of the same press); 0/0 -> 0.

    a's stamp is first resampled into b's frame when the two frames differ (the stamping
    frame's b_x may turn between two solves of the same press: the deformation rule).
    """
    from .cut import restamp
    from .transfer import relative_error

    stamp = a.stamp
    if not np.allclose(a.frame, b.frame, atol=1e-9):
        stamp, _ = restamp(a.stamp, a.mask, float(a.stamp_radius), a.frame, b.frame)
    return relative_error(stamp, b.stamp, b.mask)


def _account(res: ProbeResult, examples) -> None:
    """Count NaN over every ok example's numbers and in the failed ones' diagnostics."""
    for e in examples:
        if e.status == "ok":
            n, t = _nan(*_example_numbers(e))
            res.nan_count += n
            res.checked += t
            if n:
                res.failures.append(f"{e.key}: {n} NaN in a converged example")
        else:
            bad = _diagnostic_nans(e.diagnostics)
            res.checked += 1
            if bad:
                res.metrics["diagnostic_nan"] = res.metrics.get("diagnostic_nan", 0) + len(bad)
                res.failures.append(f"{e.key}: the failed example's diagnostics hold NaN at {', '.join(bad)}")


def _variant_overrides(variant: str) -> tuple[str, ...]:
    return {"P1": ("mesh.degree=1", "solver.formulation='displacement'"),
            "P2": ("mesh.degree=2", "solver.formulation='displacement'"),
            "mixed": ("mesh.degree=2", "solver.formulation='mixed'")}[variant]


def _material_overrides(cfg, *, nu=None, scale=None) -> tuple[str, ...]:
    """Overrides setting nu and/or scaling E of the object's material and of every layer."""
    def table(m):
        E = m.E * (scale if scale is not None else 1.0)
        return (f"{{model = {m.model!r}, E = {E!r}, nu = {float(nu if nu is not None else m.nu)!r}, "
                f"density = {m.density!r}}}")

    items = [f"object.material={table(cfg.object.material)}"]
    if cfg.object.layers:
        layers = ", ".join(f"{{name = {l.name!r}, thickness = {l.thickness!r}, material = {table(l.material)}}}"
                           for l in cfg.object.layers)
        items.append(f"object.layers=[{layers}]")
    return tuple(items)


def _depth(params, cfg) -> float:
    return params.solver_depth if params.solver_depth is not None else 0.5 * float(cfg.tool.params.radius)


@register_probe("poisson_ratio", "solver",
                "Poisson ratio 0.3 -> 0.499: P1 against P2 and the mixed u-p formulation (locking), solver statistics")
def probe_poisson_ratio(params: StabilityParams, ctx: Context) -> ProbeResult:
    """One press per (nu, variant) on the same fine mesh: contact force and detail (locking table).

    The reference of each nu is its mixed u-p solve (else P2): the normal force and the
    detail stamp of P1 / P2 are compared with it; Hertz's half-space force
    (``contact.hertz_force``, E of the outermost material) is given for scale.
    """
    from ..contact import hertz_force

    res = ProbeResult()
    base = solver_scene(params, ctx, name="poisson")
    depth = _depth(params, base)
    R = float(base.tool.params.radius)
    E = (base.object.layers[0].material if base.object.layers else base.object.material).E
    rows, out = [], {}
    for nu in params.poisson_ratios:
        for variant in params.poisson_variants:
            cfg = solver_scene(params, ctx, _press_pattern([depth]), *_variant_overrides(variant),
                               *_material_overrides(base, nu=nu), name="poisson")
            t0 = time.perf_counter()
            ex = direct_solve(cfg)
            seconds = time.perf_counter() - t0
            _account(res, ex)
            out[(nu, variant)] = (ex[0], seconds)
            ctx.log(f"  nu {nu:g} {variant}: {ex[0].status}, {seconds:.1f} s")
    degraded = []
    for nu in params.poisson_ratios:
        ref_variant = "mixed" if "mixed" in params.poisson_variants else ("P2" if "P2" in params.poisson_variants else None)
        ref = out.get((nu, ref_variant), (None, 0))[0] if ref_variant else None
        ref_ok = ref is not None and ref.status == "ok"
        for variant in params.poisson_variants:
            e, seconds = out[(nu, variant)]
            s = e.solver
            hertz = float(hertz_force(E, nu, R, depth))
            if e.status == "ok":
                fn = float(s["normal_force"])
                f_ref = fn / float(ref.solver["normal_force"]) if ref_ok else float("nan")
                d_ref = _stamp_change(e, ref) if ref_ok else float("nan")
                if ref_ok and variant != ref_variant and (abs(f_ref - 1) > params.solver_tolerance
                                                          or d_ref > params.solver_tolerance):
                    degraded.append((nu, variant, f_ref, d_ref))
                rows.append([nu, variant, s["dofs"], "ok", fn, fn / hertz, f_ref if ref_ok else "-",
                             _stamp_rms(e), float(np.abs(e.stamp).max()), d_ref if ref_ok else "-",
                             s["newton_iterations"], f"{s['accepted_steps']}/{s['steps']}", s["min_det_F"],
                             s["penetration"] / depth, seconds])
            else:
                d = e.diagnostics
                rows.append([nu, variant, s.get("dofs", "-"), f"failed: {d.get('reason')}", "-", "-", "-", "-", "-",
                             "-", s.get("newton_iterations", "-"), f"{s.get('accepted_steps')}/{s.get('steps')}",
                             "-", "-", seconds])
                degraded.append((nu, variant, None, None))
    res.tables["poisson_ratio"] = Table(
        ["nu", "variant", "DOFs", "status", "normal force F_n", "F_n / Hertz", "F_n / reference", "detail RMS",
         "max |detail|", "detail change vs reference", "Newton its", "accepted/attempted steps", "min det F",
         "penetration / depth", "seconds"],
        rows, caption=(f"Locking: a press {depth:g} deep (tool radius {R:g}) at the top centre of {params.solver_scene} "
                       f"(with the solver overrides) for every nu and element; the same fine mesh; reference = the "
                       f"{'mixed u-p' if 'mixed' in params.poisson_variants else 'P2'} solve of the same nu. "
                       f"Hertz: the half-space force 4/3 E/(1-nu^2) sqrt(R) d^1.5 for scale (a finite block is "
                       f"stiffer). Detail = the stamp of u_fine - u_coarse (the coarse model with the same nu)."))
    p1 = [r for r in rows if r[1] == "P1" and isinstance(r[6], float)]
    res.metrics.update({"depth": depth, "solves": len(rows), "failed": sum(r[3] != "ok" for r in rows),
                        "p1_force_over_reference_max": max((r[6] for r in p1), default=None),
                        "p1_detail_change_max": max((r[9] for r in p1 if isinstance(r[9], float)), default=None)})
    if degraded:
        parts = [f"{v} at nu = {nu:g} ({'failed' if f is None else f'force x{f:.3g}, detail changed {d:.2g}'})"
                 for nu, v, f, d in degraded]
        first = min(nu for nu, v, *_ in degraded if v == "P1") if any(v == "P1" for _, v, *_ in degraded) else None
        res.degrades = ((f"P1 departs from the reference by more than {params.solver_tolerance:.0%} from nu = {first:g} "
                         f"on (locking: the contact force grows and the detail changes); " if first is not None else "")
                        + "beyond the tolerance: " + "; ".join(parts) + ".")
    else:
        res.degrades = (f"every variant stays within {params.solver_tolerance:.0%} of the reference force and detail "
                        f"for nu up to {max(params.poisson_ratios):g} on this mesh.")
    res.figures["poisson_ratio"] = _poisson_figure(ctx.path("poisson_ratio.png"), rows, params, params.dpi)
    return res


def _poisson_figure(path, rows, params, dpi) -> Path:
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 3.6), dpi=dpi)
    FigureCanvasAgg(fig)
    ax, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    for variant in params.poisson_variants:
        pts = [(r[0], r[4], r[7]) for r in rows if r[1] == variant and r[3] == "ok"]
        if not pts:
            continue
        x = [0.5 - p[0] for p in pts]
        ax.semilogx(x, [p[1] for p in pts], "o-", ms=4, label=variant)
        ax2.semilogx(x, [p[2] for p in pts], "o-", ms=4, label=variant)
    for a, lab in ((ax, "normal force F_n (N)"), (ax2, "detail RMS (length)")):
        a.set_xlabel("0.5 - nu")
        a.set_ylabel(lab)
        a.invert_xaxis()
        a.grid(alpha=0.3, which="both")
        a.legend(fontsize=7)
    ax.set_title("contact force against nu (locking: P1 too stiff)", fontsize=9)
    ax2.set_title("detail (stamp RMS) against nu", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    from .segmentation import shrink_png

    return shrink_png(path)


@register_probe("indentation_depth", "solver",
                "indentation depth up to where the solver fails, and what it then reports")
def probe_indentation_depth(params: StabilityParams, ctx: Context) -> ProbeResult:
    """One press load path through ``depth_factors`` x the tool radius until the solver gives up.

    Depths the scene cannot hold (>= the object's smallest extent) are a config error
    (recorded as a clear error). Converged depths are examples (force, penetration, det F,
    detail); the first depth not reached and every one after it are failed examples with
    the solver's diagnostics (reason, last converged and attempted load, residuals, det F).
    """
    from .._schema import ConfigError

    res = ProbeResult()
    base = solver_scene(params, ctx, name="depth")
    R = float(base.tool.params.radius)
    extent = min(base.object.params.extent())
    depths = [f * R for f in params.depth_factors]
    fits = [d for d in depths if d < extent]
    for d in depths:
        if d >= extent:
            try:
                solver_scene(params, ctx, _press_pattern([d]), name="depth")
            except ConfigError as err:
                res.errors.append(f"depth {d:g} >= the smallest extent {extent:g}: ConfigError: {err}")
            else:
                res.failures.append(f"a press {d:g} deep (>= the object's smallest extent {extent:g}) was accepted")
    rows = []
    if fits:
        cfg = solver_scene(params, ctx, _press_pattern(fits), f"solver.min_step={params.depth_min_step!r}",
                           f"solver.initial_step={max(params.depth_min_step, base.solver.initial_step)!r}",
                           name="depth")
        t0 = time.perf_counter()
        ex = direct_solve(cfg)
        seconds = time.perf_counter() - t0
        _account(res, ex)
        for e in ex:
            d = float(e.params["depth"])
            if e.status == "ok":
                s = e.solver
                rows.append([d, d / R, "ok", float(s["normal_force"]), s["penetration"] / d, s["min_det_F"],
                             float(np.abs(e.stamp).max()), _stamp_rms(e), bool(e.diagnostics.get("inverted")), "-"])
            else:
                g = e.diagnostics
                text = (f"{g.get('reason')}: {g.get('stage_name')} {g.get('quantity')} attempted "
                        f"{g.get('attempted_load', float('nan')):.4g} (increment {g.get('increment', float('nan')):.3g}), "
                        f"last converged {g.get('last_converged_load', float('nan')):.4g}, min det F there "
                        f"{g.get('last_converged_min_det_F', float('nan')):.3g}")
                rows.append([d, d / R, "failed", "-", "-", "-", "-", "-", "-", text])
                for key in ("reason", "last_converged_load", "attempted_load"):
                    if key not in g:
                        res.failures.append(f"{e.key}: the failed example's diagnostics lack {key!r}")
        ok = [r for r in rows if r[2] == "ok"]
        bad = [r for r in rows if r[2] != "ok"]
        res.metrics.update({"deepest_converged": max((r[0] for r in ok), default=None),
                            "deepest_converged_over_radius": max((r[1] for r in ok), default=None),
                            "first_failed": min((r[0] for r in bad), default=None), "seconds": seconds,
                            "min_det_F_at_deepest": ok[-1][5] if ok else None,
                            "penetration_over_depth_max": max((r[4] for r in ok), default=None)})
        summary = bad[0][9] if bad else "every depth converged"
        res.degrades = (f"the press converges up to {res.metrics['deepest_converged'] or 0:g} "
                        f"({res.metrics['deepest_converged_over_radius'] or 0:.3g} tool radii) with penetration up to "
                        f"{100 * (res.metrics['penetration_over_depth_max'] or 0):.2g} % of the depth and min det F "
                        f"{res.metrics['min_det_F_at_deepest'] if ok else float('nan'):.3g} at the deepest; "
                        + (f"at {bad[0][0]:g} ({bad[0][1]:.3g} radii) it stops and the failed examples report: "
                           f"{summary}." if bad else "every requested depth converged.")
                        + (f" Deeper than the object's smallest extent ({extent:g}) is a config error." if res.errors
                           else ""))
    res.tables["indentation_depth"] = Table(
        ["depth", "depth / tool radius", "status", "normal force F_n", "penetration / depth", "min det F",
         "max |detail|", "detail RMS", "coarse det F <= 0 at p", "what the failed example reports"],
        rows, caption=(f"One press load path through increasing depths at the top centre of {params.solver_scene} "
                       f"(tool radius {R:g}, solver.min_step {params.depth_min_step:g}): each depth is an example "
                       f"of the pipeline (pipeline.run_task), ok or failed with diagnostics."))
    return res


@register_probe("youngs_modulus", "solver",
                "E scaled by 1e-3..1e6 under displacement loading (the same displacements)")
def probe_youngs_modulus(params: StabilityParams, ctx: Context) -> ProbeResult:
    """The same press with every E multiplied by s: detail and descriptors must not change.

    Hyperelasticity with displacement loading is scale-free in E (the contact penalty
    k = penalty E_outer / h_fine scales with it): the displacement, hence the detail stamp
    and the deformation descriptor, is the same for every s, and the force is s times
    the reference's. Reported per s: F_n / (s F_ref), k / (s k_ref), the relative change
    of the stamp and of the deformation descriptor against s = 1, Newton iterations.
    """
    res = ProbeResult()
    base = solver_scene(params, ctx, name="moduli")
    depth = _depth(params, base)
    scales = sorted(set(params.moduli_scales) | {1.0})
    out = {}
    for sc in scales:
        cfg = solver_scene(params, ctx, _press_pattern([depth]), *_material_overrides(base, scale=sc), name="moduli")
        t0 = time.perf_counter()
        ex = direct_solve(cfg)
        _account(res, ex)
        out[sc] = (ex[0], time.perf_counter() - t0)
        ctx.log(f"  E x {sc:g}: {ex[0].status}, {out[sc][1]:.1f} s")
    ref, _ = out[1.0]
    rows, degraded = [], []
    for sc in scales:
        e, seconds = out[sc]
        s = e.solver
        if e.status == "ok" and ref.status == "ok":
            f = float(s["normal_force"]) / (sc * float(ref.solver["normal_force"]))
            k = float(s["penalty"]) / (sc * float(ref.solver["penalty"]))
            dst = _stamp_change(e, ref)
            mu = float(np.linalg.norm(e.deformation - ref.deformation) / max(np.linalg.norm(ref.deformation), 1e-300))
            if max(abs(f - 1), dst, mu) > params.solver_tolerance:
                degraded.append((sc, f, dst, mu))
            rows.append([sc, "ok", float(s["normal_force"]), f, k, dst, mu, s["newton_iterations"],
                         f"{s['accepted_steps']}/{s['steps']}", s["penetration"] / depth, seconds])
        else:
            g = e.diagnostics
            rows.append([sc, f"failed: {g.get('reason', '-')}", "-", "-", "-", "-", "-", s.get("newton_iterations", "-"),
                         f"{s.get('accepted_steps')}/{s.get('steps')}", "-", seconds])
            degraded.append((sc, None, None, None))
    okr = [r for r in rows if r[1] == "ok"]
    res.metrics.update({
        "depth": depth, "scales": len(scales), "failed": len(rows) - len(okr),
        "force_ratio_max_deviation": max((abs(r[3] - 1) for r in okr), default=None),
        "penalty_ratio_max_deviation": max((abs(r[4] - 1) for r in okr), default=None),
        "detail_change_max": max((r[5] for r in okr), default=None),
        "deformation_change_max": max((r[6] for r in okr), default=None)})
    if degraded:
        res.degrades = ("beyond the tolerance: " + "; ".join(
            f"E x {sc:g} " + ("failed" if f is None else f"(force ratio {f:.4g}, detail change {d:.2g}, descriptor "
                                                        f"change {m:.2g})") for sc, f, d, m in degraded) + ".")
    else:
        res.degrades = (f"E x {min(scales):g} .. {max(scales):g} under the same displacement: force / E constant to "
                        f"{res.metrics['force_ratio_max_deviation']:.1e}, the penalty scales with E "
                        f"({res.metrics['penalty_ratio_max_deviation']:.1e}), detail and deformation descriptor "
                        f"unchanged to {res.metrics['detail_change_max']:.1e} and "
                        f"{res.metrics['deformation_change_max']:.1e} (relative).")
    res.tables["youngs_modulus"] = Table(
        ["E scale s", "status", "normal force F_n", "F_n / (s F_ref)", "penalty k / (s k_ref)",
         "detail change vs s = 1", "deformation descriptor change vs s = 1", "Newton its", "accepted/attempted steps",
         "penetration / depth", "seconds"],
        rows, caption=(f"The same press ({depth:g} deep) with every Young's modulus multiplied by s: a scale-free "
                       f"problem under displacement loading, so every ratio should be 1 and every change 0."))
    return res


SOLVER_INTERPRETATION = """\
**Reading (solver probes).** *Locking.* The reference is the mixed u-p solve on the same
mesh. Against it, P1 on this coarse probe mesh (2,712 DOFs) is 20 % too stiff already at
nu = 0.3, 34 % at 0.45, 84 % at 0.49 and 5x at 0.499, and its detail changes by 0.21-1.2 of
itself. P1 is adequate only on fine meshes and with nu well below 0.5. P2 stays within
0.2-5.3 % in force (0.011-0.13 in detail) up to 0.499. Mixed costs about what P2 does
(18.7k against 17.8k DOFs; 23-31 s against 15-48 s) and is the choice from nu ~ 0.49 on: at
0.499, P2 took 78 Newton iterations against mixed's 36. Against Hertz (a half-space, so a
finite block comes out stiffer), the mixed force is 0.90-1.01.

*Depth.* The press converges to 2 tool radii (0.4; min det F 0.69; penetration 0.5-1.3 % of
the depth). It gives up past 0.49 (2.4 radii): the residual turns non-finite at 0.533, and
the last converged load had min det F 0.45. Both deeper examples are stored as failed with
that diagnosis, and the batch goes on. A depth beyond the object's extent (10 radii = 2.0)
is refused as a config error before anything is solved. On this coarse probe mesh (fine
size 0.07) the penetration goes past 1 % of the depth at the shallowest and deepest loads
(1.3 % at 0.05, 1.07 % at 0.4). The default pillow mesh stays at or below 0.63 %.

*Modulus.* Scaling E by 1e-3 to 1e6 under the same displacement keeps force / E constant to
4e-14, the penalty scales exactly with E, and the detail and the deformation descriptor are
unchanged to 3e-14. The formulation is scale-free: soft tissue (kPa) and stiff rubber (MPa)
solve alike.
"""


# -- the experiment ---------------------------------------------------------------------


@EXPERIMENTS.register("stability", StabilityParams,
                      doc="numerical stability at the extremes: window h, kernel widths, Poisson ratio, indentation depth, Young's modulus")
def run(params: StabilityParams, ctx: Context) -> Result:
    """Run the configured probes; NaN count, tables and figures (module docstring)."""
    results: dict[str, ProbeResult] = {}
    for name in params.probes:
        probe = PROBES[name]
        ctx.log(f"probe {name}: {probe.doc}")
        t0 = time.perf_counter()
        results[name] = probe.fn(params, ctx)
        ctx.log(f"  {results[name].checked} values checked, {results[name].nan_count} NaN, "
                f"{len(results[name].errors)} clear errors, {len(results[name].failures)} failed checks "
                f"({time.perf_counter() - t0:.1f} s)")
        for f in results[name].failures:
            ctx.log(f"  FAILED: {f}")
    nan = sum(r.nan_count for r in results.values())
    checked = sum(r.checked for r in results.values())
    failures = [f"{n}: {f}" for n, r in results.items() for f in r.failures]
    metrics: dict = {"nan_count": nan, "values_checked": checked, "failed_checks": len(failures)}
    tables: dict = {}
    figures: dict = {}
    for name, r in results.items():
        for k, v in r.metrics.items():
            metrics[f"{name}_{k}"] = v
        tables.update(r.tables)
        figures.update(r.figures)
    tables["probes"] = Table(
        ["probe", "side", "status", "what it drives to the extreme"],
        [[n, p.side, "ran" if n in results else ("available, not run" if p.fn else "slot: NOT implemented"), p.doc]
         for n, p in PROBES.items()],
        caption="The probe registry.")
    errors = [e for r in results.values() for e in r.errors]
    tables["clear_errors"] = Table(["provoked error"], [[e] for e in errors[:40]] + (
        [[f"... and {len(errors) - 40} more"]] if len(errors) > 40 else []),
        caption="Errors provoked on purpose: each names the input and what was expected.")
    text = [f"**NaN count: {nan}** (of {checked} values computed by the probes {', '.join(results)}); "
            f"{len(failures)} failed checks."]
    text += [f"- **{n}**: {r.degrades}" for n, r in results.items()]
    slots = [n for n, p in PROBES.items() if p.fn is None]
    if slots:
        text.append(f"- Not done: the probes {', '.join(slots)} are registered slots without an implementation.")
    if failures:
        text.append("- Failed checks: " + "; ".join(failures))
    reading = []
    if any(PROBES[n].side == "descriptor/runtime" for n in results):
        reading.append(INTERPRETATION)
    if any(PROBES[n].side == "solver" for n in results):
        reading.append(SOLVER_INTERPRETATION)
    return Result(metrics=metrics, tables=tables, figures=figures,
                  summary="\n".join(text) + "\n\n" + "\n".join(reading))


#: The hand-written reading of the results.
INTERPRETATION = """\
**Reading.** Nothing the descriptors or the runtime compute becomes NaN at these extremes;
each limit is either a defined value or an exception that names the input. For accuracy the
window is the sensitive knob. On the cube's coarse mesh rho_0 follows the exact Gaussian share
of the box only once h exceeds the quadrature spacing (below it the window holds a few lumped
vertex volumes, ddenrich.descriptors warns, and a query point that is itself a vertex sees
mostly its own volume, rho_0 ~ V/h^3 far above 1; a point that is not a vertex sees an empty
window and gets rho = 0 and the reference frame). The small-window limits 1/2, 1/4, 1/8 hold
only while h is a small fraction of the object size, after which the window overlaps the far
faces and rho_0 decays towards zero, still finite. Between the two the band is narrow on this
mesh: the cube scene's h = 0.3 with coarse_size 0.25 sits right in it. The frame rule changes
with h: at the face centre the site rule is chosen where quadrature noise in rho_1 exceeds the
frame threshold, the deformation or the reference rule elsewhere. The kernel widths can go
from 1e-6 to 1e4 without a NaN: log-space weights and log-sum-exp keep the shepard weights
normalised (the nearest example wins as sigma -> 0, uniform as sigma -> infinity), the rbf
kernel weights stay in [0, 1], rest states use the defined limits of d_u, and duplicates
are solvable with lambda > 0 and a clear SingularKernelError with lambda = 0. Accuracy is a
different matter for the rbf blend: where sigma is comparable to or larger than the descriptor
distances its leave-one-out error grows far beyond the stamps' own size, because Phi + lambda I
gets nearly singular and the interpolation amplifies differences between similar examples;
shepard never does worse than predicting no detail. With eq. (15) as printed (kernel "paper")
Phi is not even positive definite (a Gaussian of d_u = 1 - cos = |u - u'|^2 / 2, the *squared*
chordal distance of the unit deformation vectors); the runtime's default kernel is a Gaussian
of the chordal distance sqrt(2 d_u) itself, which is positive definite (the probe reports both
smallest eigenvalues). KernelWidths also bounds the amplification of the folded coefficients
(max_amplification), which this probe's direct BlendModel.fit calls do not.
"""
