"""Experiment ``stability``: numerical behaviour at the extremes.

Every probe drives one input far beyond its usual range and checks that each result is
either *defined* (finite, with the limits docs/METHOD.md fixes) or a *clear error* (an
exception naming the input), never a NaN, and says where accuracy degrades. Probes are
registered in :data:`PROBES` (a ``_schema.Registry``; :data:`SIDES` says which side each
probes); the config's ``probes`` key lists which to run. Modules: ``_probes`` (registry,
parameters, :class:`ProbeResult`), ``window``, ``kernel_widths``, ``solver``.

Descriptor / runtime probes:

``window``
    The window h of the site descriptor from below the coarse mesh spacing to beyond the
    object size, on a real gmsh coarse mesh (the cube of ``configs/cube.toml``). rho_0 at
    a face centre, an edge midpoint and a corner is compared with the exact value for the
    box, ``prod_k (erf((b_k - p_k)/(sqrt 2 h)) - erf((a_k - p_k)/(sqrt 2 h))) / 2``, and
    with the limits 1/2, 1/4, 1/8 of a small window (docs/METHOD.md §3). The deformation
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

from .._options import merge_parts, run_parts
from .._runner import EXPERIMENTS, Context, Result, Table
from ._probes import PROBES, SIDES, ProbeResult, StabilityParams, register_probe

# the probes register in import order, the order of the report
from .window import exact_box_rho0, probe_window  # isort: skip
from .kernel_widths import probe_kernel_widths, synthetic_examples  # isort: skip
from .solver import (  # isort: skip
    direct_solve,
    probe_indentation_depth,
    probe_poisson_ratio,
    probe_youngs_modulus,
    solver_scene,
)

__all__ = [
    "PROBES",
    "SIDES",
    "ProbeResult",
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


def _log_probe(ctx):
    def done(name, r: ProbeResult, seconds: float) -> None:
        ctx.log(f"  {r.checked} values checked, {r.nan_count} NaN, {len(r.errors)} clear errors, "
                f"{len(r.failures)} failed checks ({seconds:.1f} s)")
        for f in r.failures:
            ctx.log(f"  FAILED: {f}")

    return done


@EXPERIMENTS.register("stability", StabilityParams,
                      doc="numerical stability at the extremes: window h, kernel widths, Poisson ratio, "
                          "indentation depth, Young's modulus")
def run(params: StabilityParams, ctx: Context) -> Result:
    """Run the configured probes; NaN count, tables and figures (module docstring)."""
    results = run_parts(PROBES, params.probes, params, ctx, log=ctx.log, done=_log_probe(ctx))
    nan = sum(r.nan_count for r in results.values())
    checked = sum(r.checked for r in results.values())
    failures = [f"{n}: {f}" for n, r in results.items() for f in r.failures]
    metrics: dict = {"nan_count": nan, "values_checked": checked, "failed_checks": len(failures)}
    merged, tables, figures = merge_parts(results)
    metrics.update(merged)
    tables["probes"] = Table(
        ["probe", "side", "status", "what it drives to the extreme"],
        [[n, SIDES[n], "ran" if n in results else "available, not run", PROBES[n].doc]
         for n in PROBES.names()],
        caption="The probe registry.")
    errors = [e for r in results.values() for e in r.errors]
    tables["clear_errors"] = Table(["provoked error"], [[e] for e in errors[:40]] + (
        [[f"... and {len(errors) - 40} more"]] if len(errors) > 40 else []),
        caption="Errors provoked on purpose: each names the input and what was expected.")
    text = [f"**NaN count: {nan}** (of {checked} values computed by the probes {', '.join(results)}); "
            f"{len(failures)} failed checks."]
    text += [f"- **{n}**: {r.degrades}" for n, r in results.items()]
    if failures:
        text.append("- Failed checks: " + "; ".join(failures))
    return Result(metrics=metrics, tables=tables, figures=figures, summary="\n".join(text))
