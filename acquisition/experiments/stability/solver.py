"""Stability probes of the solver: Poisson ratio (locking), indentation depth, Young's modulus.

Each is a few fine solves through the pipeline's ``run_task`` at the centre of the top face
of ``solver_scene`` (:func:`direct_solve`), with ``solver_overrides``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ...fine.contact import hertz_force
from ...scene._schema import ConfigError
from ...scene.config import load_scene
from .._acquire import solve_points
from .._figures import figure, save
from .._runner import Context, Table
from .._scenes import scene_variant
from .._stats import masked_rms, nan_count, relative_error, restamp
from ._probes import ProbeResult, StabilityParams, register_probe

__all__ = ["solver_scene", "direct_solve", "probe_poisson_ratio", "probe_indentation_depth",
           "probe_youngs_modulus"]


def solver_scene(params: StabilityParams, ctx: Context, *overrides: str, name: str):
    """The solver probes' scene with overrides, writing below ``<out>/solver/<name>``.

    One region (the segmentation is not what is probed), no ParaView files or figures.
    Raises ConfigError at ``experiment.solver_overrides`` for an invalid combination.
    """
    base = load_scene(ctx.resolve(params.solver_scene))
    if base.object.shape not in ("pillow", "cube"):
        raise ConfigError("experiment.solver_scene", "expected a pillow or cube scene (the probes press the "
                                                     "centre of the top face), got shape "
                                                     f"{base.object.shape!r}")
    return scene_variant(base, {"scene.output": str(ctx.out_dir / "solver" / name)},
                         overrides=("sites.regions=1",) + params.solver_overrides + tuple(overrides),
                         where="experiment.solver_overrides")


def _press_pattern(depths) -> str:
    return "patterns=[{kind = \"press\", depths = [" + ", ".join(repr(float(d)) for d in depths) + "]}]"


def _top(cfg):
    """(point, normal, axis) at the centre of the box's top face."""
    c = float(cfg.object.params.extent()[2])
    return np.array([0.0, 0.0, c]), np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])


def direct_solve(cfg):
    """``pipeline.run_task`` of the scene's patterns at the centre of the top face, normal +z,
    shear axis +x (:func:`.._acquire.solve_points`; nothing stored).

    Returns
    -------
    list of Example
        One per load: "ok" with stamp, descriptors and solver statistics, or "failed" with
        the solver's diagnostics (what the pipeline stores).
    """
    p, n, axis = _top(cfg)
    return solve_points(cfg, [p], normals=[n], axes=[axis])[1]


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
    return float(masked_rms(e.stamp, e.mask))


def _stamp_change(a, b) -> float:
    """|a - b| / |b| over b's mask (the stamps of two solves of the same press); 0/0 -> 0.

    a's stamp is first resampled into b's frame when the two frames differ (the stamping
    frame's b_x may turn between two solves of the same press: the deformation rule).
    """
    stamp = a.stamp
    if not np.allclose(a.frame, b.frame, atol=1e-9):
        stamp, _ = restamp(a.stamp, a.mask, float(a.stamp_radius), a.frame, b.frame)
    return relative_error(stamp, b.stamp, b.mask)


def _account(res: ProbeResult, examples) -> None:
    """Count NaN over every ok example's numbers and in the failed ones' diagnostics."""
    for e in examples:
        if e.status == "ok":
            n, t = nan_count(*_example_numbers(e))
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
        layers = ", ".join(f"{{name = {l.name!r}, thickness = {l.thickness!r}, material = "
                           f"{table(l.material)}}}"
                           for l in cfg.object.layers)
        items.append(f"object.layers=[{layers}]")
    return tuple(items)


def _depth(params, cfg) -> float:
    return params.solver_depth if params.solver_depth is not None else 0.5 * float(cfg.tool.params.radius)


@register_probe("poisson_ratio", "solver",
                "Poisson ratio 0.3 -> 0.499: P1 against P2 and the mixed u-p formulation (locking), solver "
                "statistics")
def probe_poisson_ratio(params: StabilityParams, ctx: Context) -> ProbeResult:
    """One press per (nu, variant) on the same fine mesh: contact force and detail (locking table).

    The reference of each nu is its mixed u-p solve (else P2): the normal force and the
    detail stamp of P1 / P2 are compared with it; Hertz's half-space force
    (``contact.hertz_force``, E of the outermost material) is given for scale.
    """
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
        ref_variant = ("mixed" if "mixed" in params.poisson_variants
                       else ("P2" if "P2" in params.poisson_variants else None))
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
                rows.append([nu, variant, s.get("dofs", "-"), f"failed: {d.get('reason')}", "-", "-", "-",
                             "-", "-", "-", s.get("newton_iterations", "-"),
                             f"{s.get('accepted_steps')}/{s.get('steps')}", "-", "-", seconds])
                degraded.append((nu, variant, None, None))
    res.tables["poisson_ratio"] = Table(
        ["nu", "variant", "DOFs", "status", "normal force F_n", "F_n / Hertz", "F_n / reference",
         "detail RMS", "max |detail|", "detail change vs reference", "Newton its", "accepted/attempted steps",
         "min det F", "penetration / depth", "seconds"],
        rows, caption=(f"Locking: a press {depth:g} deep (tool radius {R:g}) at the top centre of "
                       f"{params.solver_scene} (with the solver overrides) for every nu and element; the "
                       "same fine mesh; reference = the "
                       f"{'mixed u-p' if 'mixed' in params.poisson_variants else 'P2'} solve of the same nu. "
                       "Hertz: the half-space force 4/3 E/(1-nu^2) sqrt(R) d^1.5 for scale (a finite block "
                       "is stiffer). Detail = the stamp of u_fine - u_coarse (the coarse model with the same "
                       "nu)."))
    p1 = [r for r in rows if r[1] == "P1" and isinstance(r[6], float)]
    res.metrics.update({"depth": depth, "solves": len(rows), "failed": sum(r[3] != "ok" for r in rows),
                        "p1_force_over_reference_max": max((r[6] for r in p1), default=None),
                        "p1_detail_change_max": max((r[9] for r in p1 if isinstance(r[9], float)),
                                                    default=None)})
    if degraded:
        parts = [f"{v} at nu = {nu:g} "
                 f"({'failed' if f is None else f'force x{f:.3g}, detail changed {d:.2g}'})"
                 for nu, v, f, d in degraded]
        first = (min(nu for nu, v, *_ in degraded if v == "P1") if any(v == "P1" for _, v, *_ in degraded)
                 else None)
        res.degrades = ((f"P1 departs from the reference by more than {params.solver_tolerance:.0%} from nu "
                         f"= {first:g} on (locking: the contact force grows and the detail "
                         "changes); " if first is not None else "")
                        + "beyond the tolerance: " + "; ".join(parts) + ".")
    else:
        res.degrades = (f"every variant stays within {params.solver_tolerance:.0%} of the reference force "
                        f"and detail for nu up to {max(params.poisson_ratios):g} on this mesh.")
    res.figures["poisson_ratio"] = _poisson_figure(ctx.path("poisson_ratio.png"), rows, params, params.dpi)
    return res


def _poisson_figure(path, rows, params, dpi) -> Path:
    fig = figure(10.0, 3.6, dpi)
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
    return save(fig, path)


@register_probe("indentation_depth", "solver",
                "indentation depth up to where the solver fails, and what it then reports")
def probe_indentation_depth(params: StabilityParams, ctx: Context) -> ProbeResult:
    """One press load path through ``depth_factors`` x the tool radius until the solver gives up.

    Depths the scene cannot hold (>= the object's smallest extent) are a config error
    (recorded as a clear error). Converged depths are examples (force, penetration, det F,
    detail); the first depth not reached and every one after it are failed examples with
    the solver's diagnostics (reason, last converged and attempted load, residuals, det F).
    """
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
                res.failures.append(f"a press {d:g} deep (>= the object's smallest extent {extent:g}) was "
                                    "accepted")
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
                             float(np.abs(e.stamp).max()), _stamp_rms(e), bool(e.diagnostics.get("inverted")),
                             "-"])
            else:
                g = e.diagnostics
                text = (f"{g.get('reason')}: {g.get('stage_name')} {g.get('quantity')} attempted "
                        f"{g.get('attempted_load', float('nan')):.4g} (increment "
                        f"{g.get('increment', float('nan')):.3g}), "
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
                        f"({res.metrics['deepest_converged_over_radius'] or 0:.3g} tool radii) with "
                        f"penetration up to {100 * (res.metrics['penetration_over_depth_max'] or 0):.2g} % "
                        "of the depth and min det F "
                        f"{res.metrics['min_det_F_at_deepest'] if ok else float('nan'):.3g} at the deepest; "
                        + (f"at {bad[0][0]:g} ({bad[0][1]:.3g} radii) it stops and the failed examples "
                           f"report: {summary}." if bad else "every requested depth converged.")
                        + (f" Deeper than the object's smallest extent ({extent:g}) is a config error."
                           if res.errors
                           else ""))
    res.tables["indentation_depth"] = Table(
        ["depth", "depth / tool radius", "status", "normal force F_n", "penetration / depth", "min det F",
         "max |detail|", "detail RMS", "coarse det F <= 0 at p", "what the failed example reports"],
        rows,
        caption=(f"One press load path through increasing depths at the top centre of {params.solver_scene} "
                 f"(tool radius {R:g}, solver.min_step {params.depth_min_step:g}): each depth is an example "
                 "of the pipeline (pipeline.run_task), ok or failed with diagnostics."))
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
        cfg = solver_scene(params, ctx, _press_pattern([depth]), *_material_overrides(base, scale=sc),
                           name="moduli")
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
            mu = float(np.linalg.norm(e.deformation - ref.deformation) / max(np.linalg.norm(ref.deformation),
                                                                             1e-300))
            if max(abs(f - 1), dst, mu) > params.solver_tolerance:
                degraded.append((sc, f, dst, mu))
            rows.append([sc, "ok", float(s["normal_force"]), f, k, dst, mu, s["newton_iterations"],
                         f"{s['accepted_steps']}/{s['steps']}", s["penetration"] / depth, seconds])
        else:
            g = e.diagnostics
            rows.append([sc, f"failed: {g.get('reason', '-')}", "-", "-", "-", "-", "-",
                         s.get("newton_iterations", "-"), f"{s.get('accepted_steps')}/{s.get('steps')}", "-",
                         seconds])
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
            f"E x {sc:g} " + ("failed" if f is None
                              else f"(force ratio {f:.4g}, detail change {d:.2g}, descriptor "
                                                        f"change {m:.2g})") for sc, f, d, m in degraded)
                        + ".")
    else:
        res.degrades = (f"E x {min(scales):g} .. {max(scales):g} under the same displacement: force / E "
                        f"constant to {res.metrics['force_ratio_max_deviation']:.1e}, the penalty scales "
                        f"with E ({res.metrics['penalty_ratio_max_deviation']:.1e}), detail and deformation "
                        f"descriptor unchanged to {res.metrics['detail_change_max']:.1e} and "
                        f"{res.metrics['deformation_change_max']:.1e} (relative).")
    res.tables["youngs_modulus"] = Table(
        ["E scale s", "status", "normal force F_n", "F_n / (s F_ref)", "penalty k / (s k_ref)",
         "detail change vs s = 1", "deformation descriptor change vs s = 1", "Newton its",
         "accepted/attempted steps", "penetration / depth", "seconds"],
        rows,
        caption=(f"The same press ({depth:g} deep) with every Young's modulus multiplied by s: a scale-free "
                       f"problem under displacement loading, so every ratio should be 1 and every change 0."))
    return res
