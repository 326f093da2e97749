"""The checks that need the object's size: its tools, drags, restriction box and the
estimated cells of its meshes (for a generated shape at parse time, for a user mesh once
:func:`ddenrich.acquisition.pipeline.run.check_inputs` has read the file)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from .mesh_sizes import MAX_CELLS, far_size, fine_radius, graded_cells, grading, uniform_cells

if TYPE_CHECKING:
    from .config import SceneConfig

__all__ = ["MAX_TOOL_FRACTION", "estimated_cells", "generated_bounds", "object_size_errors",
           "tool_size_errors"]

#: The largest tool radius, as a fraction of the object's smallest extent (see tool_size_errors).
MAX_TOOL_FRACTION = 0.5


def tool_size_errors(cfg: SceneConfig, extent) -> list[tuple[str, str]]:
    """(key, message) for each rigid tool larger than the object allows.

    A tool radius (``tool.radius``, and a probe's ``patterns[i].tip_radius``, which replaces
    it) must be at most ``MAX_TOOL_FRACTION`` = half the object's smallest extent (of its
    bounding box, ``extent`` (3,)): a larger sphere no longer makes a local contact (a
    5 m ball on a 0.4 m pillow presses the whole face at once) and its detail cannot fit
    a stamp. Used by the config's own checks (generated shapes) and, for a user mesh, by
    :func:`ddenrich.acquisition.pipeline.run.check_inputs` once the file is read.
    """
    limit = MAX_TOOL_FRACTION * min(extent)
    tools = [("tool.radius", getattr(cfg.tool.params, "radius", None))]
    tools += [(f"patterns[{i}].tip_radius", getattr(p.params, "tip_radius", None)) for i,
              p in enumerate(cfg.patterns)]
    return [(key, f"expected a tool radius <= half the object's smallest extent ({limit}), got {r}")
            for key, r in tools if r is not None and r > limit]


def generated_bounds(extent) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The bounding box (lower, upper corner) of a generated shape of ``extent`` (x, y, z):
    every shape stands on z = 0, centred on the z axis (acquisition/scene/shapes.py)."""
    ex, ey, ez = (float(v) for v in extent)
    return (-0.5 * ex, -0.5 * ey, 0.0), (0.5 * ex, 0.5 * ey, ez)


def estimated_cells(cfg: SceneConfig, volume: float) -> dict[str, float]:
    """Estimated cells of the scene's meshes for an object of ``volume``
    (:mod:`ddenrich.acquisition.scene.mesh_sizes`): ``coarse`` (uniform at ``mesh.coarse_size``) and
    ``fine`` (one acquisition point's graded mesh, or the uniform one of ``mesh.uniform_fine``).
    A user mesh's coarse mesh is its file; its fine meshes grade to ``coarse_size``."""
    m = cfg.mesh
    if m.uniform_fine:
        fine = uniform_cells(volume, m.fine_size)
    else:
        far = m.coarse_size if cfg.object.shape == "mesh" else far_size(cfg)
        fine = graded_cells(volume, m.fine_size, fine_radius(cfg), grading(cfg), far)
    return {"coarse": uniform_cells(volume, m.coarse_size), "fine": fine}


def object_size_errors(cfg: SceneConfig, lower, upper, volume: float) -> list[tuple[str, str]]:
    """(key, message) for each setting the object's size rules out: every check that needs
    the object's bounding box (``lower``, ``upper`` corners) and volume, for a generated
    shape (from its keys) and a user mesh (once :func:`ddenrich.acquisition.pipeline.run.
    check_inputs` has read the file):

    - the tools (:func:`tool_size_errors`);
    - a shear's drags below the object's smallest extent (a longer tied drag carries the
      tool off the object: a 500 m drag on a 2 m cube);
    - ``sites.restrict.box`` meets the bounding box (a box beside the object allows no vertex);
    - the estimated cells of the coarse mesh (generated shapes; a user mesh is its own coarse
      mesh) and of a fine mesh (:func:`estimated_cells`) at most ``MAX_CELLS`` = 5e7.
    """
    extent = [b - a for a, b in zip(lower, upper)]
    smallest = min(extent)
    errors = list(tool_size_errors(cfg, extent))
    for i, pattern in enumerate(cfg.patterns):
        long = [d for d in getattr(pattern.params, "drags", ()) if d >= smallest]
        if long:
            errors.append((f"patterns[{i}].drags", "expected drags smaller than the object's smallest extent "
                                                   f"({smallest:g}), got {long[-1]}"))
    box = cfg.sites.restrict.box  # touching counts: the restriction keeps the vertices on its faces
    if box is not None and not all(b0 <= u and b1 >= l for b0, b1, l, u in zip(box[0], box[1], lower, upper)):
        corners = [[round(v, 6) for v in lower], [round(v, 6) for v in upper]]
        errors.append(("sites.restrict.box", "expected a box that meets the object (its bounding box "
                                             f"{corners}), got {[list(box[0]), list(box[1])]}"))
    cells = estimated_cells(cfg, volume)
    kinds = (("fine", "mesh.fine_size"),) if cfg.object.shape == "mesh" else (("coarse", "mesh.coarse_size"),
                                                                           ("fine", "mesh.fine_size"))
    for kind, key in kinds:
        if cells[kind] > MAX_CELLS:
            size = cfg.mesh.coarse_size if kind == "coarse" else cfg.mesh.fine_size
            errors.append((key, f"expected element sizes that give a {kind} mesh of at most {MAX_CELLS:.0e} "
                                f"cells, got {size:g}: about {cells[kind]:.2g} cells (6 V / size^3 with the "
                                f"object's volume V = {volume:.4g}; docs/CONFIG.md)"))
    return errors
