"""ddenrich acquire SCENE: solve the examples of a scene into its database (resumable).

Under MPI (``mpiexec -n K ddenrich acquire SCENE --ranks-per-example r``) the ranks form
K/r groups that solve their share of the examples in parallel; rank 0 writes.
"""

from __future__ import annotations

from ..cli import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK
from ..scene._schema import UsageError
from ..scene.config import load_scene


def add_args(parser) -> None:
    parser.add_argument("scene", help="scene config (TOML)")
    parser.add_argument("--ranks-per-example", type=int, default=1, metavar="R",
                        help="MPI ranks that solve one example together (default 1)")
    parser.add_argument("--shard", metavar="I/N", default=None,
                        help="take only every N-th task starting at I; writes <name>.shard-I-of-N.h5 "
                             "(join shards with `ddenrich merge`)")
    parser.add_argument("--retry-failed", action="store_true",
                        help="solve again the examples stored as failed")
    parser.add_argument("--restart", action="store_true",
                        help="start a new database even if one exists (the old one is replaced)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from .._fenics import MPI
    from ..pipeline.run import acquire, parse_shard

    try:
        shard = parse_shard(args.shard)
    except ValueError as err:
        raise UsageError(str(err)) from None
    ranks = MPI.COMM_WORLD.size
    if not 1 <= args.ranks_per_example <= ranks:
        raise UsageError(f"--ranks-per-example: expected an integer in 1..{ranks} (the number of MPI ranks), "
                         f"got {args.ranks_per_example}")
    cfg = load_scene(args.scene)
    summary = acquire(cfg, ranks_per_example=args.ranks_per_example, shard=shard,
                      retry_failed=args.retry_failed, restart=args.restart,
                      progress=not args.no_progress)
    if summary is None:  # not MPI rank 0
        return EXIT_OK
    print(summary.text(), flush=True)
    if summary.interrupted:
        return EXIT_INTERRUPTED
    # 1 while the database holds failed examples (solved now, or skipped as failed earlier)
    return EXIT_OK if summary.failed == 0 and summary.skipped_failed == 0 else EXIT_FAILED
