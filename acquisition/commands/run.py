"""ddenrich run SCENE: the whole pipeline on a scene, and a report (the README's demo)."""

from __future__ import annotations

from ..cli import UsageError
from ..config import load_scene

DESCRIPTION = (
    "Meshes the scene, segments its surface, solves the examples (resuming what an earlier run "
    "finished), fits the kernel widths, enriches a sliding contact with ddenrich.runtime and writes "
    "a report folder <output>/report/ (README.md, results.json, figures, ParaView files). "
    "Rerunning the same command resumes; for MPI use `ddenrich acquire` first."
)


def add_args(parser) -> None:
    parser.add_argument("scene", help="scene config (TOML), e.g. configs/pillow.toml")
    parser.add_argument("--frames", type=int, default=None, help="frames of the runtime demo (default [demo].frames)")
    parser.add_argument("--restart", action="store_true", help="start a new database even if one exists")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from ..job import run_job

    if args.frames is not None and args.frames < 1:
        raise UsageError(f"--frames: expected an integer >= 1, got {args.frames}")
    cfg = load_scene(args.scene)
    result = run_job(cfg, frames=args.frames, restart=args.restart, progress=not args.no_progress)
    print(f"done: report in {result.files['report']}")
    return 0
