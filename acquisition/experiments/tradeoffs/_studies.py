"""The tradeoffs experiment's study registry, its parameters and its timing helpers."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ddenrich.runtime import BLENDS, METRICS

from ...scene._schema import Registry, in_range, non_empty, option, positive
from .._options import Part, one_of, registered

__all__ = ["STUDIES", "StudyResult", "TradeoffsParams", "median_time", "load_average"]

#: The studies, in the order the report shows them: ``builder(params, ctx, state) -> StudyResult``
#: (``state`` is shared by the studies of one run: the base scene, the cached solves, the example set).
STUDIES = Registry("tradeoffs study")


@dataclass
class StudyResult(Part):
    """What one study returns: tables, figures and metrics (:class:`.._options.Part`), and

    Attributes
    ----------
    speed : dict
        The speed/accuracy panel of the overview: ``{"x": label, "y": label, "series":
        {name: [(time, error, point label), ...]}, "logx": bool, "logy": bool}``.
    text : str
        One or two sentences for the report.
    """

    speed: dict = field(default_factory=dict)
    text: str = ""


def _variants(v) -> str | None:
    for s, d in v:
        if not s > 0 or d not in (1, 2):
            return f"[size > 0, degree 1 or 2] pairs (got {[s, d]})"
    return None


@dataclass(frozen=True, kw_only=True)
class TradeoffsParams:
    studies: tuple[str, ...] = option(("mesh", "graded", "orders", "resolution", "examples"),
                                      doc="studies to run: mesh | graded | orders | resolution | examples",
                                      check=lambda v: registered(STUDIES)(v))
    scene: str = option("configs/pillow.toml",
                        doc="the scene (a pillow or cube: contacts lie on its flat top face)")
    coarse_size: float = option(0.02, doc="mesh.coarse_size of every solve (and of the run-time object)",
                                unit="length", check=positive)
    # mesh / graded
    point: tuple[float, float] = option(
        (0.05, 0.03), doc="mesh, graded: the contact (x, y) on the top face (snapped to the nearest coarse "
                          "surface vertex)", unit="length")
    depths: tuple[float, ...] = option((0.01, 0.02),
                                       doc="mesh, graded: press depths (the stamps of all are compared)",
                                       unit="length", check=lambda v: non_empty(v) or positive(v))
    mesh_variants: tuple[tuple[float, int], ...] = option(((0.02, 1), (0.015, 1), (0.01, 1), (0.007, 1),
                                                           (0.02, 2), (0.015, 2)),
                                                          doc="mesh: [fine_size, degree] pairs solved",
                                                          check=lambda v: non_empty(v) or _variants(v))
    mesh_reference: tuple[float, int] = option(
        (0.012, 2), doc="mesh: the [fine_size, degree] of the reference solve (the most accurate "
                        "one)", check=lambda v: _variants((v,)))
    graded_variants: tuple[tuple[float, int], ...] = option(((0.015, 1), (0.01, 1)),
                                                            doc="graded: [fine_size, degree] pairs solved on "
                                                                "the graded and on the uniform mesh",
                                                            check=lambda v: non_empty(v) or _variants(v))
    # the example set (orders, resolution, examples)
    grid: tuple[int, int] = option((3, 3), doc="orders, resolution, examples: contact points of the example "
                                               "set (a jittered grid over the flat top "
                                               "face)", check=in_range(1, 100))
    jitter: float = option(0.5, doc="jitter of the example set's grid (fraction of a cell)",
                           check=in_range(0.0, 1.0))
    example_depths: tuple[float, ...] = option((0.01, 0.02, 0.03), doc="press depths of the example set",
                                               unit="length", check=lambda v: non_empty(v) or positive(v))
    fine_size: float = option(0.012, doc="mesh.fine_size of the example set", unit="length", check=positive)
    degree: Literal[1, 2] = option(1, doc="mesh.degree of the example set")
    resolution_max: int = option(97, doc="resolution, orders, examples: G of the example set's stamps (the "
                                         "finest G of the resolution study)", check=in_range(5, 513))
    resolutions: tuple[int, ...] = option(
        (5, 7, 9, 13, 17, 25, 33, 49), doc="resolution: the G compared with resolution_max; each G - 1 must "
                                           "divide resolution_max - 1", check=non_empty)
    loo_resolution: int = option(49, doc="orders, examples: the G of the stamps the LOO errors are measured "
                                         "on (a divisor grid of resolution_max)", check=in_range(3, 513))
    site_orders: tuple[int, ...] = option((0, 1, 2, 3, 4), doc="orders: N_rho values",
                                          check=lambda v: non_empty(v) or in_range(0, 6)(v))
    deformation_orders: tuple[int, ...] = option((1, 2, 3), doc="orders: N_u values",
                                                 check=lambda v: non_empty(v) or in_range(1, 6)(v))
    cube_scene: str = option("configs/cube.toml",
                             doc="orders: the cube whose segmentation purity is measured")
    cube_coarse_size: float = option(0.1, doc="orders: mesh.coarse_size of the cube (the segmentation "
                                              "experiment's)", unit="length", check=positive)
    cube_regions: int = option(6, doc="orders: k of the cube's k-means", check=in_range(2, 50))
    class_radius: float = option(1.0, doc="orders: cube corner/edge vertices lie within class_radius * h of "
                                          "a corner/edge", check=positive)
    metric: str = option("ncc+magnitude", doc="orders, resolution, examples: the deformation metric of the "
                                              "LOO fits", check=one_of(METRICS))
    blend: str = option("rbf", doc="orders, resolution, examples: the blend of the LOO fits",
                        check=one_of(BLENDS))
    fit_grid: int = option(13, doc="grid points per kernel width of the LOO searches", check=in_range(2, 100))
    draws: int = option(4, doc="examples: random subsets per N", check=in_range(1, 1000))
    timing_sizes: tuple[int, ...] = option(
        (2, 5, 10, 30, 100, 300, 1000), doc="examples: N of the run-time weights timing (synthetic beyond "
                                            "the example set)", check=non_empty)
    repeats: int = option(200, doc="samples per run-time timing (the minimum is reported; each sample "
                                   "averages calls over about 0.2 ms)", check=in_range(3, 100000))
    seed: int = option(0, doc="seed of the jitter, the subsets and the synthetic keys",
                       check=in_range(0, 2**31 - 1))
    dpi: int = option(100, doc="resolution of the figures", check=in_range(30, 300))

    def _validate(self):
        for G in self.resolutions:
            if G < 3 or G >= self.resolution_max or (self.resolution_max - 1) % (G - 1):
                yield "resolutions", (f"expected G with 3 <= G < resolution_max ({self.resolution_max}) and "
                                      f"G - 1 dividing {self.resolution_max - 1}, got {G}")
        if (self.resolution_max - 1) % (self.loo_resolution - 1) or self.loo_resolution > self.resolution_max:
            yield "loo_resolution", ("expected G - 1 dividing resolution_max - 1 = "
                                     f"{self.resolution_max - 1}, got {self.loo_resolution}")
        if any(n < 2 for n in self.timing_sizes):
            yield "timing_sizes", f"expected sizes >= 2, got {list(self.timing_sizes)}"



def median_time(fn, repeats: int, *, warmup: int = 3, clock=time.process_time, stat=np.min) -> float:
    """Time of one ``fn()`` call (seconds): ``stat`` (default the minimum) over ``repeats``
    samples, after ``warmup`` calls.

    The default clock is the process's CPU time (``time.process_time``): on a machine whose
    cores other jobs share, a call's wall time includes the time the process waited for a
    core, its CPU time does not (the run-time timings run on one BLAS thread, so CPU time is
    the call's own cost). Even CPU time varies by 2-3x there (shared caches and sibling
    hyperthreads), so the minimum over the samples, the least disturbed one, is reported
    (as ``timeit`` advises). Each sample times as many calls as take about 0.2 ms, so that
    the clock's resolution does not matter.
    """
    for _ in range(warmup):
        fn()
    t0 = clock()
    fn()
    single = max(clock() - t0, 1e-7)
    number = max(1, int(2e-4 / single))
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = clock()
        for _ in range(number):
            fn()
        out[i] = (clock() - t0) / number
    return float(stat(out))


def load_average() -> str:
    """The 1, 5 and 15 minute load averages, as text."""
    return " ".join(f"{x:.1f}" for x in os.getloadavg())

