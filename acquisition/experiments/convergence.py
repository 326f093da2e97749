"""Experiment ``convergence``: how far each fine model's detail is from the converged one.

The examples' truth is a fine solve; this experiment asks how close to converged a fine
model is. The same contacts and load paths (``points``, presses at ``press_depths``, one
drag of ``drags`` at ``drag_depth``) are acquired at every level of ``levels`` (each a
named list of ``section.key=value`` overrides of the scene: element degree, sizes, far
field, solver), each level through the pipeline (:func:`._acquire.acquire_points`: the
scene's coarse mesh, points snapped to its vertices, the fine cache per level, resumable).

The detail of an example (the stamp of u_fine - u_coarse in its stamping frame, which
depends only on the coarse state and is therefore the same frame at every level) is
compared key by key with the ``reference`` level's (the finest): the RMS difference over
the nodes both cover relative to the reference's RMS detail, pooled over all examples
(``error``), per contact point and per pattern. ``change`` is the same measure between
consecutive levels of ``ladder`` (the refinement sequence); the last change is the
converged criterion (``converged_change``). Costs: the fine solves' CPU seconds (the
solver statistics ``task_cpu_time``; wall seconds beside them on a shared machine), per
example and in total, and the largest fine mesh's DOFs. ``per_cost`` ranks the levels by
error x CPU seconds (closest to converged per unit of cost).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ddenrich.database import ExampleDatabase

from ..scene._schema import ConfigError, in_range, non_empty, option, positive
from ..scene.config import load_scene
from ._acquire import acquire_points, site_of
from ._runner import EXPERIMENTS, Context, Result, Table
from ._scenes import parse_override
from ._stats import stamp_difference

__all__ = ["ConvergenceParams", "run", "pooled_difference"]

Point = tuple[float, float, float]


def _levels(value) -> str | None:
    names = []
    for i, level in enumerate(value):
        if not level:
            return f"levels[{i}]: a list [name, 'section.key=value', ...], got an empty list"
        names.append(level[0])
        for item in level[1:]:
            try:
                parse_override(item)
            except ValueError as err:
                return f"levels[{i}]: {err}"
    if len(set(names)) != len(names):
        return f"distinct level names, got {names}"
    return None


@dataclass(frozen=True, kw_only=True)
class ConvergenceParams:
    scene: str = option("configs/pillow.toml", doc="the scene whose fine model is studied")
    points: tuple[Point, ...] = option(doc="contact points (snapped to the nearest coarse surface vertices)",
                                       check=non_empty)
    press_depths: tuple[float, ...] = option((0.01, 0.02), doc="depths of the press pattern", unit="length",
                                             check=positive)
    drag_depth: float = option(0.015, doc="press depth of the drag pattern", unit="length", check=positive)
    drags: tuple[float, ...] = option((0.01,), doc="drag lengths (one direction, tied)", unit="length",
                                      check=positive)
    levels: tuple[tuple[str, ...], ...] = option(doc="the fine models: [name, 'section.key=value', ...] each "
                                                     "(TOML values), overriding the "
                                                     "scene", check=lambda v: non_empty(v) or _levels(v))
    reference: str | None = option(None, doc="the level taken as converged (default: the last)")
    ladder: tuple[str, ...] = option((), doc="the refinement sequence whose consecutive changes are reported "
                                             "(default: every level in order)")
    converged_change: float = option(0.05, doc="the change between the last two levels of the ladder below "
                                               "which the reference counts as "
                                               "converged", check=in_range(0.0, 1.0, lo_open=True))

    def _validate(self):
        names = [level[0] for level in self.levels]
        if self.reference is not None and self.reference not in names:
            yield "reference", f"expected one of {names}, got {self.reference!r}"
        for name in self.ladder:
            if name not in names:
                yield "ladder", f"expected level names among {names}, got {name!r}"


def pooled_difference(stamps: dict, ref: dict, keys=None) -> float:
    """sqrt(sum_k RMS(s_k - r_k)^2 / sum_k RMS(r_k)^2) over the keys both hold (all, or ``keys``).

    Each RMS over the nodes both masks cover. inf when no key is shared.
    """
    num = den = 0.0
    for key in (stamps.keys() & ref.keys()) if keys is None else keys:
        diff, rms, _ = stamp_difference(*stamps[key], *ref[key])
        num, den = num + diff ** 2, den + rms ** 2
    return float(np.sqrt(num / den)) if den > 0 else float("inf")


def _acquired(params, ctx, base, level) -> dict:
    name, items = level[0], level[1:]
    changes = dict(parse_override(i) for i in items)
    patterns = [{"kind": "press", "depths": list(params.press_depths)},
                {"kind": "shear", "depth": params.drag_depth, "drags": list(params.drags), "directions": 1}]
    ctx.log(f"  level {name}: {', '.join(items) or 'the scene as given'}")
    acq = acquire_points(base, ctx.out_dir / "levels" / name, params.points, patterns, changes=changes,
                         header=f"Written by the convergence experiment (level {name}).", log=ctx.log,
                         where="experiment.levels")
    stamps, tasks = {}, {}
    with ExampleDatabase.open(acq.database, "r") as db:
        for key in db.select(status="ok"):
            e = db.example(key)
            stamps[key] = (np.asarray(e.stamp), np.asarray(e.mask, bool))
            tasks[key.rsplit("/", 2 if "-shear/" in key else 1)[0]] = e.solver
    failed = len(acq.failed)
    cpu = sum(float(s.get("task_cpu_time", np.nan)) for s in tasks.values())
    wall = sum(float(s.get("wall_time", np.nan)) for s in tasks.values())
    dofs = max((int(s.get("dofs", 0)) for s in tasks.values()), default=0)
    newton = sum(int(s.get("newton_iterations", 0)) for s in tasks.values())
    return {"name": name, "stamps": stamps, "cpu": cpu, "wall": wall, "dofs": dofs, "newton": newton,
            "examples": len(stamps), "failed": failed, "tasks": len(tasks), "changes": list(items)}


def _groups(keys) -> dict:
    """{"point <site>": keys, "pattern <kind>": keys} of example keys."""
    out: dict = {}
    for k in keys:
        out.setdefault(f"point {site_of(k)}", []).append(k)
        out.setdefault(f"pattern {k.split('/')[2].split('-', 1)[1]}", []).append(k)
    return dict(sorted(out.items()))


@EXPERIMENTS.register("convergence", ConvergenceParams,
                      "fine-model convergence: detail error of each level against the finest, and its cost")
def run(params: ConvergenceParams, ctx: Context) -> Result:
    try:
        base = load_scene(ctx.resolve(params.scene))
    except (OSError, ConfigError) as err:
        raise ConfigError("experiment.scene", str(err)) from None
    levels = {lv[0]: _acquired(params, ctx, base, lv) for lv in params.levels}
    ref_name = params.reference or params.levels[-1][0]
    ref = levels[ref_name]
    ladder = list(params.ladder) or list(levels)
    groups = _groups(ref["stamps"])
    res = Result()
    rows = []
    for name, lv in levels.items():
        err = pooled_difference(lv["stamps"], ref["stamps"])
        per = {g: pooled_difference(lv["stamps"], ref["stamps"], [k for k in keys if k in lv["stamps"]])
               for g, keys in groups.items()}
        cost = lv["cpu"] / max(lv["examples"], 1)
        rows.append([name, " ".join(lv["changes"]), lv["dofs"], lv["examples"], lv["failed"], lv["newton"],
                     lv["cpu"], cost, lv["wall"], err, err * lv["cpu"] if name != ref_name else None]
                    + [per[g] for g in groups])
        res.metrics[f"error_{name}"] = err
        res.metrics[f"cpu_s_{name}"] = lv["cpu"]
    changes = []
    for a, b in zip(ladder, ladder[1:]):
        changes.append([f"{a} -> {b}", pooled_difference(levels[a]["stamps"], levels[b]["stamps"]),
                        levels[b]["cpu"] / max(levels[a]["cpu"], 1e-9)])
    last = changes[-1][1] if changes else float("nan")
    res.metrics["last_change"] = last
    res.metrics["converged"] = bool(last <= params.converged_change)
    ranked = sorted((r for r in rows if r[0] != ref_name), key=lambda r: r[10])
    res.metrics["per_cost"] = " < ".join(r[0] for r in ranked)
    res.tables["levels"] = Table(
        ["level", "overrides", "DOFs (largest)", "examples", "failed", "Newton its", "CPU s",
         "CPU s / example", "wall s", f"error vs {ref_name}", "error x CPU s"]
        + [f"error, {g}" for g in groups], rows, caption=(
            f"Each level's detail stamps against the {ref_name} level's, key by key: RMS difference over the "
            "nodes both cover relative to the reference's RMS detail, pooled over the examples (all, per "
            "contact point, per pattern). CPU s: the fine solves' CPU seconds (one rank), wall s their wall "
            "seconds on a shared machine; DOFs of the largest fine mesh."))
    res.tables["changes"] = Table(["step", "change (rel.)", "cost ratio (CPU)"], changes,
                                  caption="The detail change between consecutive levels of the ladder "
                                          "(relative to the finer level's RMS detail) and the CPU cost ratio "
                                          "finer / coarser.")
    res.summary = (f"{len(params.points)} contacts x (press at "
                   f"{', '.join(f'{d:g}' for d in params.press_depths)}, drag "
                   f"{', '.join(f'{d:g}' for d in params.drags)} at {params.drag_depth:g}), "
                   f"{ref['examples']} examples a level, against {ref_name} ({ref['dofs']} DOFs, "
                   f"{ref['cpu']:.0f} s CPU). "
                   + "; ".join(f"{r[0]}: {r[9]:.3f} in {r[6]:.0f} s" for r in rows if r[0] != ref_name)
                   + ". Last change of the ladder "
                     f"{last:.3f} ({'<=' if last <= params.converged_change else '>'} "
                   f"{params.converged_change:g}: "
                   f"{'converged' if last <= params.converged_change else 'not converged'}). "
                   f"Closest to converged per unit of cost (error x CPU s): {res.metrics['per_cost']}.")
    return res
