"""Experiment ``tradeoffs``: what each knob buys, as error against time.

Every study is a function registered in :data:`STUDIES`; the config's ``studies`` key lists
which to run. Each gives a table, a speed/accuracy figure (error against time) and its
headline numbers; ``overview.png`` puts the studies' speed/accuracy panels side by side.
Every scene is the pillow (``scene``, default ``configs/pillow.toml``) with ``mesh.coarse_size
= coarse_size``, written with its overrides into its own folder of the output; every solve
is cached there (a rerun with the same settings solves nothing and reports the stored
solver times).

``mesh``
    Fine-mesh size and element degree of the acquisition solve: every ``[size, degree]``
    of ``mesh_variants`` and the ``mesh_reference`` solve one press (``depths``) at
    ``point`` on the graded fine mesh, with the steps of the pipeline's ``run_task``
    (coarse mesh, contact snapped to a coarse surface vertex, fine mesh, ``solve_fine``,
    ``solve_coarse``, ``detail``). The fine displacement u_fine, the detail u_fine - u_coarse
    (what an example stores) and u_coarse at the fine surface vertices are rasterised with
    ``make_stamp`` in one common frame (b_z the normal, b_x world x), so variants compare
    node by node. Accuracy: the RMS difference of each variant's stamps from the
    reference's, over the nodes both cover, relative to the reference's RMS; and the contact
    force. Cost: the fine solve's wall time, DOFs, the fine mesh's gmsh time. Acquisition
    only: the mesh has no run-time cost. (Solves are cached in ``solves/<label>/solve.npz``.)
``graded``
    The graded fine mesh (``fine_size`` within the stamp radius of the contact, growing to
    the coarse size) against a uniform mesh of the same ``fine_size`` over the whole object
    (``mesh.uniform_fine``), for each ``[size, degree]`` of ``graded_variants``: DOFs, solve
    time, the graded-uniform stamp difference and both errors against the mesh study's
    reference.
``orders``
    Hermite orders N_rho (site) and N_u (deformation). Segmentation quality: the purity and
    NMI of k-means regions on the cube against its corner/edge/face classes, as the
    segmentation experiment measures them (its functions are imported), for each N_rho in
    ``site_orders``, with the time of the site descriptors of all surface vertices. LOO
    error: an example set (``grid`` of contacts x ``example_depths`` on the top face)
    acquired once with the largest orders, whose flat descriptor vectors are truncated to
    each (N_rho, N_u) (the vectors are the moments concatenated by order, so a prefix is
    exactly the lower-order descriptor; the stamping frames stay those chosen at the
    largest orders -- an approximation for frames chosen by the deformation rule); the LOO
    RMS at the LOO-optimal widths for every pair. Run-time cost: ``Enricher.weights`` and a
    whole ``BoundEnricher.enrich`` frame (one contact on the coarse pillow, a synthetic
    dent) for N_rho with N_u = 2 and for N_u with N_rho = 3, and the bind time (site
    descriptors of every surface vertex).
``resolution``
    Stamp resolution G. The example set is acquired at ``resolution_max`` (G_max); a stamp
    at G with (G_max - 1) divisible by (G - 1) is *exactly* every k-th node of it (the same
    node coordinates, rasterisation and taper), so no re-solve is needed. Accuracy: the
    run-time bilinear lookup of each example's G stamp (mask-aware) at the G_max nodes
    against its G_max stamp (relative RMS over the covered nodes), i.e. how much detail the
    grid loses. Cost: ``Enricher.stamp`` (the top-k blend) and a whole frame at each G; the
    LOO error at each G is listed too.
``examples``
    Number of examples N: the LOO error at the LOO-optimal widths on random subsets of the
    example set (``draws`` per N, mean), against the acquisition cost (N times the mean
    fine-solve time per example) and the run-time cost of ``Enricher.weights``, of the
    top-k blend and of the offline fit (LOO search), each against N (the weights also for
    larger synthetic sets, ``timing_sizes``: keys and stamps repeated with noise, since the
    cost depends only on N and the descriptor length). The full Fig. 7 curve is the
    ``sampling_density`` experiment.

Run-time timings are the minimum over repeated samples of the process's *CPU time* (one
BLAS thread), which a shared machine inflates much less than wall time; solve times are the
pipeline's stored wall times (``Example.solver["wall_time"]``) and do depend on the load,
which the report gives.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ...scene.config import load_scene
from .._figures import figure, save
from .._geometry import top_face
from .._options import merge_parts, run_parts
from .._runner import EXPERIMENTS, Context, Result
from ._studies import STUDIES, StudyResult, TradeoffsParams, load_average, median_time

# the studies register in import order, the order of the report
from .mesh import Solve, common_frame, study_graded, study_mesh  # isort: skip
from .example_set import study_examples, study_orders, study_resolution  # isort: skip

__all__ = ["STUDIES", "StudyResult", "TradeoffsParams", "Solve", "common_frame", "median_time", "study_mesh",
           "study_graded", "study_orders", "study_resolution", "study_examples", "run"]


@EXPERIMENTS.register("tradeoffs", TradeoffsParams,
                      doc="speed vs accuracy of each knob: mesh size/degree, graded mesh, Hermite orders, "
                          "stamp resolution, number of examples")
def run(params: TradeoffsParams, ctx: Context) -> Result:
    """Run the listed studies, collect their tables and figures, draw the overview."""
    base = load_scene(ctx.resolve(params.scene))
    top_face(base)  # a box-shaped object, else a config error
    state: dict = {"base": base}
    load0 = os.getloadavg()

    def done(name, r: StudyResult, seconds: float) -> None:
        ctx.log(f"[{name}] {seconds:.0f} s (load {load_average()}): {r.text}")

    results = run_parts(STUDIES, params.studies, params, ctx, state, log=ctx.log, done=done)
    metrics = {"load_average_start": load0[0], "load_average_end": os.getloadavg()[0]}
    merged, tables, figures = merge_parts(results)
    metrics.update(merged)
    if results:
        figures["overview"] = _overview(ctx.path("overview.png"), results, params.dpi)
    summary = "\n\n".join(f"**{name}.** {r.text}" for name, r in results.items())
    summary += (f"\n\nTimings on a shared {os.cpu_count()}-core machine (load average {load0[0]:.1f} at the "
                f"start, {metrics['load_average_end']:.1f} at the end): compare them within one table, not "
                "across runs.")
    return Result(metrics=metrics, tables=tables, figures=figures, summary=summary)


def _overview(path, results, dpi) -> Path:
    panels = [(n, r.speed) for n, r in results.items() if r.speed]
    fig = figure(4.0 * max(len(panels), 1), 3.6, dpi)
    palette = ["tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange"]
    for k, (name, sp) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1)
        for j, (sname, pts) in enumerate(sp["series"].items()):
            pts = [p for p in pts if p[0] is not None and p[1] is not None and np.isfinite(p[1])]
            if not pts:
                continue
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", ms=3, color=palette[j % len(palette)],
                    label=sname)
            for p in pts:
                ax.annotate(str(p[2]), (p[0], p[1]), fontsize=6, xytext=(2, 2), textcoords="offset points")
        if sp.get("logx"):
            ax.set_xscale("log")
        if sp.get("logy"):
            ax.set_yscale("log")
        ax.set_xlabel(sp["x"], fontsize=8)
        ax.set_ylabel(sp["y"], fontsize=8)
        ax.set_title(sp.get("title", name), fontsize=9)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle("Speed vs accuracy of each knob (down and left is better)", fontsize=10)
    return save(fig, path)
