"""ddenrich import-example SCENE: an example from a captured or modelled deformed surface."""

from __future__ import annotations

from ..scene.config import load_scene

DESCRIPTION = (
    "Computes the detail of a deformed surface (a scan registered to the rest surface, or a "
    "modelled one; any meshio format) against the coarse solve of the same tool displacement, "
    "and stores it as an ordinary example with provenance 'imported' (paper 6.6). The scene's "
    "object must be in its database (run `ddenrich segment SCENE` first)."
)


def add_args(parser) -> None:
    parser.add_argument("scene", help="scene config (TOML)")
    parser.add_argument("--deformed", required=True, metavar="MESH", help="the deformed surface mesh")
    parser.add_argument("--contact", required=True, metavar="X,Y,Z",
                        help="contact point on the rest surface (negative numbers as typed: "
                             "-0.11,-0.12,0.12)")
    parser.add_argument("--tool-displacement", required=True, metavar="DX,DY,DZ",
                        help="how far the tool moved (the contact goes to contact + displacement)")
    parser.add_argument("--key", default=None, help="example key (default <object>/imported/<file stem>)")
    parser.add_argument("--replace", action="store_true", help="replace an example with the same key")


def run(args) -> int:
    from ..pipeline.imported import _vec, import_example

    contact = _vec(args.contact, "--contact")  # UsageError (exit 2) when not X,Y,Z
    delta = _vec(args.tool_displacement, "--tool-displacement")
    cfg = load_scene(args.scene)
    e = import_example(cfg, args.deformed, contact, delta, key=args.key, replace=args.replace)
    print(f"imported {e.key}: frame rule {e.frame_rule}, coverage {e.diagnostics['coverage']:.0%}, "
          f"largest detail {e.diagnostics['detail_max']:.4g} {cfg.scene.units} -> {cfg.database_path}")
    return 0
