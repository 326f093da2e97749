"""The stability experiment's probe registry, its parameters and what a probe returns."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from ...scene._schema import Registry, in_range, increasing, non_empty, option, positive
from .._options import Part, registered, scene_overrides

__all__ = ["PROBES", "SIDES", "register_probe", "ProbeResult", "StabilityParams"]

#: The probes, in the order the report lists them: ``builder(params, ctx) -> ProbeResult``.
PROBES = Registry("stability probe")

#: name -> "descriptor/runtime" or "solver".
SIDES: dict[str, str] = {}


def register_probe(name: str, side: str, doc: str):
    """Decorator: register ``fn(params, ctx) -> ProbeResult`` as the probe ``name`` of ``side``."""

    def decorate(fn):
        fn = PROBES.register(name, StabilityParams, doc)(fn)
        SIDES[name] = side
        return fn

    return decorate


@dataclass
class ProbeResult(Part):
    """What one probe returns: tables, figures and metrics (:class:`.._options.Part`), and

    Attributes
    ----------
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

    nan_count: int = 0
    checked: int = 0
    degrades: str = ""
    errors: list = field(default_factory=list)
    failures: list = field(default_factory=list)


@dataclass(frozen=True, kw_only=True)
class StabilityParams:
    probes: tuple[str, ...] = option(("window", "kernel_widths"),
                                     doc="probes to run: window | kernel_widths (descriptor/runtime) | "
                                         "poisson_ratio | indentation_depth | youngs_modulus (solver, each a "
                                         "few fine solves)", check=lambda v: registered(PROBES)(v))
    # window
    scene: str = option("configs/cube.toml", doc="window probe: the scene whose coarse mesh is used (a "
                                                 "box-shaped object: the exact rho_0 assumes its bounding "
                                                 "box)")
    coarse_size: float | None = option(None, doc="window probe: override mesh.coarse_size", unit="length",
                                       check=positive)
    window_min: float = option(0.01, doc="window probe: smallest h (below the mesh spacing)", unit="length",
                               check=positive)
    window_max: float = option(4.0, doc="window probe: largest h (beyond the object size)", unit="length",
                               check=positive)
    window_count: int = option(15, doc="window probe: number of h values (log-spaced)",
                               check=in_range(2, 200))
    tolerance: float = option(0.05, doc="window probe: relative rho_0 error (against the exact box value) "
                                        "beyond which accuracy counts as degraded", check=positive)
    # kernel widths
    sigma_min: float = option(1e-6, doc="kernel_widths probe: smallest sigma_rho and sigma_u", check=positive)
    sigma_max: float = option(1e4, doc="kernel_widths probe: largest sigma_rho and sigma_u", check=positive)
    sigma_count: int = option(11, doc="kernel_widths probe: grid points per width (log-spaced)",
                              check=in_range(2, 100))
    examples: int = option(12, doc="kernel_widths probe: number of synthetic examples",
                           check=in_range(3, 200))
    resolution: int = option(8, doc="kernel_widths probe: stamp resolution G", check=in_range(2, 64))
    regularization: float = option(1e-8, doc="kernel_widths probe: lambda of the rbf blend", check=positive)
    # solver-side probes (a box scene pressed at the centre of its top face by pipeline.run_task)
    solver_scene: str = option("configs/cube.toml", doc="solver probes: the scene (a pillow or cube: the "
                                                        "contact is the centre of the top face)")
    solver_overrides: tuple[str, ...] = option((), doc="solver probes: 'section.key=value' overrides (TOML "
                                                       "values) of that scene, e.g. coarsened "
                                                       "meshes", check=scene_overrides)
    solver_depth: float | None = option(None, doc="solver probes poisson_ratio and youngs_modulus: the press "
                                                  "depth (default: half the tool "
                                                  "radius)", unit="length", check=positive)
    poisson_ratios: tuple[float, ...] = option((0.3, 0.45, 0.49, 0.499),
                                               doc="poisson_ratio probe: the nu values (every layer's "
                                                   "material)", check=lambda v: non_empty(v)
                                               or in_range(0.0, 0.5, hi_open=True)(v))
    poisson_variants: tuple[Literal["P1", "P2", "mixed"], ...] = option(
        ("P1", "P2", "mixed"), doc="poisson_ratio probe: P1 / P2 displacement or mixed u-p (Taylor-Hood "
                                   "P2-P1) fine solves on the same fine mesh", check=non_empty)
    depth_factors: tuple[float, ...] = option((0.25, 0.5, 1.0, 1.5, 2.0, 3.0),
                                              doc="indentation_depth probe: press depths in units of the "
                                                  "tool radius, increasing (one load path, every depth an "
                                                  "example)", check=lambda v: non_empty(v) or positive(v)
                                              or increasing(v))
    depth_min_step: float = option(1.0 / 32, doc="indentation_depth probe: solver.min_step (the load-step "
                                                 "floor at which the solve gives up and "
                                                 "reports)", check=in_range(0.0, 1.0, lo_open=True))
    moduli_scales: tuple[float, ...] = option((1e-3, 1e-1, 1.0, 1e2, 1e4, 1e6),
                                              doc="youngs_modulus probe: factors applied to every E (1 is "
                                                  "the reference and is added when "
                                                  "missing)", check=lambda v: non_empty(v) or positive(v))
    solver_tolerance: float = option(0.05, doc="solver probes: relative change (force, detail) beyond which "
                                               "accuracy counts as degraded", check=positive)
    dpi: int = option(100, doc="resolution of the figures", check=in_range(30, 300))

    def _validate(self):
        if not self.window_min < self.window_max:
            yield "window_min", f"expected window_min < window_max ({self.window_max}), got {self.window_min}"
        if not self.sigma_min < self.sigma_max:
            yield "sigma_min", f"expected sigma_min < sigma_max ({self.sigma_max}), got {self.sigma_min}"

