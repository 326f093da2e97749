"""ddenrich check SCENE: validate a scene config and print its normalised form."""

from __future__ import annotations

import json

from ..scene.config import load_scene
from ..scene.mesh_sizes import MAX_CELLS
from ..scene.size_checks import estimated_cells

DESCRIPTION = (
    "Validate a scene config (every key, type and value; unknown keys are answered with the "
    "nearest valid one) and print it with every default filled in. For a user mesh "
    "(object.shape = \"mesh\") the mesh file is read and checked too. The cells of the meshes are "
    f"estimated from the object's volume and the element sizes and must be at most {MAX_CELLS:.0e} "
    "(docs/CONFIG.md). Writes nothing."
)


def add_args(parser) -> None:
    parser.add_argument("scene", help="scene config (TOML)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a summary")


def run(args) -> int:
    cfg = load_scene(args.scene)
    volume = None
    if cfg.object.shape == "mesh" or cfg.sites.restrict.box is not None:  # the file, or the geometry, is read
        from ..pipeline.run import check_inputs

        volume = check_inputs(cfg)
    if volume is None:
        ex, ey, ez = cfg.object.params.extent()
        volume = ex * ey * ez  # the bounding box: the estimate's volume (size_checks.object_size_errors)
    cells = estimated_cells(cfg, volume)
    if args.json:
        print(json.dumps(cfg.to_dict(), indent=2))
    else:
        o = cfg.object
        print(f"{args.scene}: valid scene {cfg.scene.name!r}")
        print(f"  object   {o.shape} {o.params}")
        print(f"  material {o.material.model} E={o.material.E:g} Pa nu={o.material.nu}"
              + "".join(f"; layer {l.name} {l.thickness:g} {cfg.scene.units}" for l in o.layers))
        print(f"  mesh     coarse {cfg.mesh.coarse_size:g}, fine {cfg.mesh.fine_size:g} {cfg.scene.units}, "
              f"P{cfg.mesh.degree}")
        coarse = "the file's" if o.shape == "mesh" else f"~{cells['coarse']:.3g}"
        print(f"  cells    {coarse} coarse, ~{cells['fine']:.3g} per fine mesh (estimates; at most "
              f"{MAX_CELLS:.0e})")
        print("  patterns " + ", ".join(p.kind for p in cfg.patterns))
        print(f"  output   {cfg.output_dir}")
    return 0
