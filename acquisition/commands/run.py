"""ddenrich run SCENE: the whole pipeline on a scene, and a report (the README's demo)."""

from __future__ import annotations

from ..scene.config import load_scene
from ._args import MAX_FRAMES, frame_count

DESCRIPTION = (
    "Meshes the scene, segments its surface, solves the examples (resuming what an earlier run "
    "finished), fits the kernel widths, enriches a sliding contact with ddenrich.runtime and writes "
    "a report folder <output>/report/ (README.md, results.json, figures, ParaView files). "
    "Rerunning the same command resumes; for MPI use `ddenrich acquire` first."
)


def add_args(parser) -> None:
    parser.add_argument("scene", help="scene config (TOML), e.g. configs/pillow.toml")
    parser.add_argument("--frames", type=frame_count(), default=None,
                        help=f"frames of the runtime demo (default [demo].frames; at most {MAX_FRAMES})")
    parser.add_argument("--restart", action="store_true", help="start a new database even if one exists")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from ..pipeline.job import run_job

    cfg = load_scene(args.scene)
    result = run_job(cfg, frames=args.frames, restart=args.restart, progress=not args.no_progress)
    print(f"done: report in {result.files['report']}")
    return 0
