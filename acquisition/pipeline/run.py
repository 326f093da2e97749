"""The acquisition pipeline: scene -> object and sites -> solves -> examples -> database.

Stages (docs/ARCHITECTURE.md §4), each reading what the one before wrote and
skipping work whose inputs have not changed, so that a rerun resumes:

1. :func:`prepare_object` (acquisition/pipeline/object_stage.py): the coarse mesh, its
   vertex-lumped quadrature, its surface, the site segmentation and the acquisition
   points -> an :class:`ObjectRecord` in the database (recomputed only when the sections
   it depends on change).
2. :func:`plan_tasks`: one :class:`Task` per (acquisition point, pattern); each names
   the keys of the examples it produces. A task whose examples are all in the database is
   skipped (``retry_failed`` redoes those stored as failed).
3. :func:`~ddenrich.acquisition.pipeline.task.run_task` (acquisition/pipeline/task.py): the fine
   hyperelastic contact solve (cached), the coarse counterpart under the scene's
   coupling, and per recorded load step the descriptors, the frame and the stamp ->
   :class:`Example` records.
4. :func:`acquire`: runs the tasks, in parallel when launched under MPI: the world
   communicator is split into groups of ``ranks_per_example`` ranks, each solving its
   share of the tasks on its sub-communicator; world rank 0 alone writes the database,
   one atomic commit per example (kill -9 safe, see docs/DATABASE.md).
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

from ddenrich.database import Example, ExampleDatabase, ObjectRecord, default_versions
from ddenrich.runtime import CoarseSurface

from .._fenics import MPI
from ..coarse.model import CoarseModel
from ..mesh.files import MeshError, _boundary_triangles, _gmsh_model, _signed_volumes, load_mesh
from ..mesh.meshing import _build_geometry, build_coarse_mesh, build_fine_mesh
from ..mesh.views import mesh_arrays
from ..scene._schema import ConfigError
from ..scene.config import SceneConfig
from ..scene.patterns import tangent_frame
from ..scene.size_checks import object_size_errors
from .object_stage import prepare_object
from .progress import GracefulInterrupt, Progress, format_seconds
from .task import Task, example_keys, run_task

__all__ = [
    "AcquireSummary",
    "ConfigMismatchError",
    "acquire",
    "check_inputs",
    "check_output_dir",
    "open_database",
    "parse_shard",
    "phase_points",
    "plan_tasks",
]


#: Config sections whose change invalidates the examples already in a database.
EXAMPLE_INPUTS = ("object", "mesh", "descriptors", "tool", "stamp", "solver", "coarse")
#: [solver] keys that change how hard the solver tries, not what a converged solve is:
#: changing them keeps the examples (so a rerun with --retry-failed can use them).
SOLVER_ROBUSTNESS_KEYS = ("linear", "line_search", "max_newton", "initial_step", "min_step",
                          "max_step", "grow", "easy_iterations", "lag_jacobian", "reuse_problem",
                          "warm_start", "factorization", "matrix", "divergence", "low_rank",
                          "refresh_iterations", "krylov_rtol", "inexact", "preconditioner")

_TAG_RESULT, _TAG_DONE = 11, 12
#: Seconds after a second Ctrl-C before acquire exits hard (status 130) if the interrupt has
#: not ended the task in flight (see progress.GracefulInterrupt).
INTERRUPT_GRACE = 3.0


class ConfigMismatchError(ValueError):
    """The database was made with a config that differs in sections its examples depend on."""


# -- output folder -----------------------------------------------------------------------


def check_output_dir(path: Path, *, need_bytes: int = 64 * 2**20) -> None:
    """Fail early, before any solve, when ``path`` cannot hold the results.

    Creates the folder, writes and removes a probe file, and checks that at least
    ``need_bytes`` are free. Raises OSError naming the folder.
    """
    path = Path(path)
    probe = path / f".write-probe-{os.getpid()}"
    try:
        path.mkdir(parents=True, exist_ok=True)
        with probe.open("wb") as fh:
            fh.write(b"ddenrich")
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as err:
        raise OSError(f"output folder {str(path)!r} is not writable: {err.strerror or err}") from None
    finally:  # also when the write failed (a full disk creates the file, then refuses the bytes)
        try:
            probe.unlink(missing_ok=True)
        except OSError:
            pass
    free = shutil.disk_usage(path).free
    if free < need_bytes:
        raise OSError(
            f"output folder {str(path)!r} has {free / 2**20:.0f} MiB free; "
            f"at least {need_bytes / 2**20:.0f} MiB are needed (free some space or set scene.output)"
        )


def check_inputs(cfg: SceneConfig) -> float | None:
    """Check the scene's input files and geometry, which parsing the config cannot, before
    anything is written.

    For ``object.shape = "mesh"`` the mesh file is read and checked as the meshing stage
    will (:func:`ddenrich.acquisition.mesh.meshing.load_mesh`: it exists, is not empty, is a
    volume mesh, has no inverted or degenerate cells, a manifold boundary, the support
    group, cells above ``mesh.min_quality``), and the rules that need the object's size
    are applied to its bounding box and volume
    (:func:`~ddenrich.acquisition.scene.size_checks.object_size_errors`: the tools, the drags,
    ``sites.restrict.box``, the estimated fine-mesh cells). For every shape a
    ``sites.restrict.box`` must hold part of the surface (:func:`_box_surface_error`). Writes
    nothing. Returns the user mesh's volume (None for a generated shape, whose size rules
    the config's own checks cover). Raises :class:`~ddenrich.acquisition.scene.config.ConfigError`
    at ``object.path`` (or the key a rule names).
    """
    source = str(cfg.source) if cfg.source is not None else None
    if cfg.object.shape != "mesh":
        error = _box_surface_error(cfg)
        if error:
            raise ConfigError("sites.restrict.box", error, source)
        return None

    params = cfg.object.params
    try:
        data = load_mesh(cfg.resolve(params.path), MPI.COMM_SELF, support=cfg.object.support,
                         scale=params.scale, min_quality=cfg.mesh.min_quality)
    except (FileNotFoundError, MeshError) as err:
        raise ConfigError("object.path",
                          f"expected a readable, valid volume mesh file, got {params.path!r}: {err}",
                          source) from None
    nodes, tets = mesh_arrays(data.mesh)
    volume = float(np.abs(_signed_volumes(nodes, tets)).sum())
    for key, message in object_size_errors(cfg, nodes.min(axis=0).tolist(), nodes.max(axis=0).tolist(),
                                           volume):
        raise ConfigError(key, message, source)
    error = _box_surface_error(cfg, nodes[np.unique(_boundary_triangles(tets))])
    if error:
        raise ConfigError("sites.restrict.box", error, source)
    return volume


def _box_surface_error(cfg: SceneConfig, surface_nodes=None) -> str | None:
    """Why ``sites.restrict.box`` holds no part of the object's surface (None: it does, or
    there is no box). A user mesh: none of its boundary vertices ``surface_nodes`` is in the
    box. A generated shape: the box meets the bounding box of none of the shape's boundary
    faces (its OCC geometry, not meshed: a box inside the object, between its faces). The
    box outside the object's bounding box is the config's own check."""
    box = cfg.sites.restrict.box
    if box is None:
        return None
    lo, hi = np.asarray(box, dtype=np.float64)
    if surface_nodes is not None:
        inside = bool(np.all((surface_nodes >= lo) & (surface_nodes <= hi), axis=1).any())
    else:
        with _gmsh_model("restrict") as gmsh:
            faces = [gmsh.model.getBoundingBox(2, s) for s in _build_geometry(gmsh, cfg).boundary]
        inside = any(all(b[k] <= hi[k] and b[k + 3] >= lo[k] for k in range(3)) for b in faces)
    if inside:
        return None
    return (f"expected a box that holds part of the object's surface, got {[list(box[0]), list(box[1])]}, "
            "which holds none (it lies inside the object, between its faces)")


# -- database ----------------------------------------------------------------------------


def _versions() -> dict:
    out = dict(default_versions())
    for pkg in ("dolfinx-solver-real", "gmsh", "scikit-learn", "meshio"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


def _scene_toml(cfg: SceneConfig) -> str | None:
    if cfg.source is not None and Path(cfg.source).is_file():
        return Path(cfg.source).read_text()
    return None


def _physics(section: str, table):
    if section == "solver" and isinstance(table, dict):
        return {k: v for k, v in table.items() if k not in SOLVER_ROBUSTNESS_KEYS}
    return table


def changed_sections(stored: dict, scene: dict) -> list[str]:
    """The sections of :data:`EXAMPLE_INPUTS` in which two scene dicts differ (the solver's
    robustness settings excepted)."""
    return [s for s in EXAMPLE_INPUTS if _physics(s, stored.get(s)) != _physics(s, scene.get(s))]


def open_database(cfg: SceneConfig, path: Path | None = None, *, restart: bool = False) -> ExampleDatabase:
    """Open (or create) the scene's database for writing.

    An existing database made with a config that differs in :data:`EXAMPLE_INPUTS` raises
    :class:`ConfigMismatchError` (its examples would not match the new settings);
    ``restart=True`` starts a new file instead.
    """
    path = Path(path) if path is not None else cfg.database_path
    scene = cfg.to_dict()
    if path.exists() and not restart:
        db = ExampleDatabase.open(path, "a")
        changed = changed_sections(db.scene or {}, scene)
        n = len(db)
        if changed and n:
            db.close()
            raise ConfigMismatchError(
                f"{path}: this database was made with different [{'], ['.join(changed)}] settings "
                f"than {cfg.source or 'the given config'}; its {n} examples would not match. "
                "Use --restart to start a new database, or set scene.output to another folder."
            )
        return db
    path.parent.mkdir(parents=True, exist_ok=True)
    return ExampleDatabase.create(path, scene=scene, scene_toml=_scene_toml(cfg), versions=_versions(),
                                  overwrite=restart)


# -- tasks -------------------------------------------------------------------------------


def plan_tasks(cfg: SceneConfig, record: ObjectRecord) -> list[Task]:
    """Every (acquisition point, phase, pattern) of the scene, in a fixed order; a vertex listed
    twice (a segmentation stored before duplicates were merged) is planned once.

    Phases: the point itself, then each of ``sites.offsets`` (:func:`phase_points`)."""
    tasks = []
    seen = set()
    surface = CoarseSurface(record.surface_points, record.surface_normals, record.surface_triangles)
    for site, v in enumerate(record.acquisition_vertices):
        v = int(v)
        if v in seen:
            continue
        seen.add(v)
        for j, (p, n, axis) in enumerate(phase_points(cfg, record, v, surface)):
            for pi, pattern in enumerate(cfg.patterns):
                keys = example_keys(record.name, v, pi, pattern, offset=j)
                tasks.append(Task(
                    index=len(tasks), site=site, vertex=v,
                    point=tuple(map(float, p)), normal=tuple(map(float, n)),
                    axis=None if axis is None else tuple(map(float, axis)),
                    pattern_index=pi, kind=pattern.kind,
                    keys=tuple(k for k, _ in keys), loads=tuple(l for _, l in keys), offset=j,
                ))
    return tasks


def phase_points(cfg: SceneConfig, record: ObjectRecord, vertex: int,
                 surface: CoarseSurface | None = None) -> list[tuple]:
    """The contacts acquired for one acquisition point: ``(point, normal, axis)`` of the
    vertex itself, then of each ``sites.offsets`` entry (a, b). ``surface``: the record's
    coarse surface, when the caller has built it.

    An offset's point is q = p + h (a b_x + b b_y) (h = ``mesh.coarse_size``, b_x, b_y the
    vertex's site frame; without stored frames the tangent frame of its normal), projected
    onto the coarse surface (closest point; its normal interpolated over the triangle). Its
    shear axis is b_x projected onto the new tangent plane, so every phase drags the same way.
    """
    p = np.asarray(record.surface_points[vertex], dtype=np.float64)
    n = np.asarray(record.surface_normals[vertex], dtype=np.float64)
    frame = record.site_frames[vertex] if record.site_frames is not None else None
    axis = None if frame is None else np.asarray(frame[:, 0], dtype=np.float64)
    out = [(p, n, axis)]
    offsets = cfg.sites.offsets
    if not offsets:
        return out
    bx, by, _ = tangent_frame(n, axis)
    if surface is None:
        surface = CoarseSurface(record.surface_points, record.surface_normals, record.surface_triangles)
    h = float(cfg.mesh.coarse_size)
    for a, b in offsets:
        q, m, _, _ = surface.locate(p + h * (a * bx + b * by))
        out.append((q, m, None if axis is None else tangent_frame(m, bx)[0]))
    return out


def _task_state(task: Task, db: ExampleDatabase) -> str:
    """'done' (every key stored ok), 'failed' (all stored, some failed), or 'todo'."""
    present = [db.has_example(k) for k in task.keys]
    if not all(present):
        return "todo"
    statuses = {db.example_info(k)["status"] for k in task.keys}
    return "done" if statuses == {"ok"} else "failed"


# -- the batch ---------------------------------------------------------------------------


@dataclass
class AcquireSummary:
    """What an acquisition did: counts, failures and time."""

    database: Path
    tasks: int = 0
    done: int = 0
    failed: int = 0
    skipped: int = 0
    skipped_failed: int = 0
    examples_ok: int = 0
    examples_failed: int = 0
    held_ok: int = 0
    held_failed: int = 0
    seconds: float = 0.0
    interrupted: bool = False
    failures: list = field(default_factory=list)
    groups: int = 1
    write_seconds: float = 0.0

    def text(self) -> str:
        lines = [
            f"acquisition: {self.done} tasks solved, {self.failed} failed, {self.skipped} skipped "
            f"(already in the database) of {self.tasks}; {self.examples_ok} examples ok, "
            f"{self.examples_failed} failed; {format_seconds(self.seconds)} on {self.groups} group(s) "
            f"(database writes {self.write_seconds:.1f} s)",
            f"database: {self.database} holds {self.held_ok + self.held_failed} examples "
            f"({self.held_ok} ok, {self.held_failed} failed)",
        ]
        for f in self.failures:
            lines.append(f"  failed: {f}")
        if self.skipped_failed:
            lines.append(f"{self.skipped_failed} skipped task(s) are stored as failed "
                         "(`ddenrich inspect DB --failed` shows why).")
        if self.interrupted:
            lines.append("interrupted: finished examples are saved; rerun the same command to resume.")
        elif self.failed or self.skipped_failed:
            lines.append("rerun with --retry-failed to try the failed examples again.")
        return "\n".join(lines)


def parse_shard(shard) -> tuple[int, int]:
    if shard is None:
        return 0, 1
    if isinstance(shard, str):
        try:
            i, n = (int(x) for x in shard.split("/"))
        except ValueError:
            raise ValueError(f"--shard: expected I/N with integers 0 <= I < N, got {shard!r}") from None
    else:
        i, n = shard
    if not (n >= 1 and 0 <= i < n):
        raise ValueError(f"--shard: expected I/N with 0 <= I < N, got {i}/{n}")
    return i, n


def shard_database_path(cfg: SceneConfig, shard: tuple[int, int]) -> Path:
    i, n = shard
    if n == 1:
        return cfg.database_path
    return cfg.output_dir / f"{cfg.scene.name}.shard-{i}-of-{n}.h5"


def acquire(cfg: SceneConfig, *, comm=None, ranks_per_example: int = 1, shard=None,
            retry_failed: bool = False, restart: bool = False, progress: bool = True,
            log=print, database: Path | None = None) -> AcquireSummary | None:
    """Stage 4: acquire every example of the scene that is not in its database yet.

    Parameters
    ----------
    cfg : SceneConfig
    comm : MPI communicator, default MPI.COMM_WORLD
        Split into ``comm.size // ranks_per_example`` groups (the remainder ranks join
        the last group).
    ranks_per_example : int
        Ranks that solve one example together.
    shard : "I/N" or (I, N), optional
        Take only tasks I, I+N, I+2N, ...; the database is then
        ``<name>.shard-I-of-N.h5`` (join them with ``ddenrich merge``).
    retry_failed : bool
        Solve again the tasks whose examples are stored as failed.
    restart : bool
        Start a new database even if one exists.

    Returns
    -------
    AcquireSummary on world rank 0, None on the other ranks.
    """
    world = comm if comm is not None else MPI.COMM_WORLD
    rank0 = world.rank == 0
    say = log if rank0 else (lambda *a, **k: None)
    if ranks_per_example < 1 or ranks_per_example > world.size:
        raise ValueError(f"--ranks-per-example: expected 1..{world.size} (the number of ranks), got "
                         f"{ranks_per_example}")
    sh = parse_shard(shard)
    t0 = time.perf_counter()
    db_path = Path(database) if database is not None else shard_database_path(cfg, sh)

    db = None
    error = None
    if rank0:
        try:
            check_inputs(cfg)  # before anything is written: a bad mesh file leaves no trace
            check_output_dir(cfg.output_dir)
            db = open_database(cfg, db_path, restart=restart)
        except Exception as err:  # reported on every rank below
            error = err
    error = world.bcast(error, root=0)
    if error is not None:
        if db is not None:
            db.close()
        raise error

    try:
        info, _, coarse = prepare_object(cfg, db, world, log=say)
        tasks = plan_tasks(cfg, info.record) if rank0 else None
        todo = None
        summary = AcquireSummary(database=db_path) if rank0 else None
        if rank0:
            summary.tasks = len([t for t in tasks if t.index % sh[1] == sh[0]])
            todo = []
            for t in tasks:
                if t.index % sh[1] != sh[0]:
                    continue
                state = _task_state(t, db)
                if state == "done" or (state == "failed" and not retry_failed):
                    summary.skipped += 1
                    summary.skipped_failed += state == "failed"
                    continue
                todo.append(t)
            _build_fine_meshes(cfg, todo, say)
        todo = world.bcast(todo, root=0)
        info = world.bcast(info, root=0)

        n_groups = max(world.size // ranks_per_example, 1)
        color = min(world.rank // ranks_per_example, n_groups - 1)
        group = world.Split(color, world.rank)
        if rank0:
            summary.groups = n_groups
        if n_groups > 1 or group.size != world.size:
            coarse = _coarse_on(cfg, group)
        mine = share_tasks(todo, n_groups, color, by_point=cfg.solver.reuse_problem)
        bar = Progress(len(todo), "tasks", enabled=rank0 and progress)
        if rank0:
            say(f"acquisition: {len(todo)} tasks to solve ({summary.skipped} already done), "
                f"{n_groups} group(s) of {ranks_per_example} rank(s)")

        def commit(task_label: str, examples: list[Example]) -> None:
            ok = sum(e.status == "ok" for e in examples)
            t_write = time.perf_counter()
            with db.transaction():  # one atomic commit per task
                for e in examples:
                    db.add_example(e, replace=db.has_example(e.key))
            summary.write_seconds += time.perf_counter() - t_write
            summary.examples_ok += ok
            summary.examples_failed += len(examples) - ok
            if ok == len(examples):
                summary.done += 1
            else:
                summary.failed += 1
                bad = next(e for e in examples if e.status != "ok")
                summary.failures.append(f"{task_label}: {bad.diagnostics.get('summary', bad.diagnostics)}")
            bar.step(task_label)

        def drain(block: bool, remaining: set) -> None:
            status = MPI.Status()
            while remaining:
                if not block and not world.iprobe(source=MPI.ANY_SOURCE, tag=MPI.ANY_TAG, status=status):
                    return
                msg = world.recv(source=MPI.ANY_SOURCE, tag=MPI.ANY_TAG, status=status)
                if status.Get_tag() == _TAG_DONE:
                    remaining.discard(status.Get_source())
                else:
                    commit(*msg)

        others = {r for r in range(world.size) if r != 0 and r % ranks_per_example == 0
                  and r // ranks_per_example < n_groups}
        # results go to rank 0 without waiting for it (a blocking send of a large message
        # waits until rank 0, busy with its own task, posts the receive)
        sends = []
        # Ctrl-C once: finish the task in flight, then stop. Twice: abandon it (nothing of it
        # is written; the watchdog exits hard if a C library swallowed the interrupt).
        with GracefulInterrupt("finishing the current task; press Ctrl-C again to abandon it",
                               grace=INTERRUPT_GRACE,
                               abandon_message="abandoned the task in flight; finished tasks are saved. "
                                               "Rerun the same command to resume.") as stop:
            model = CoarseModel(coarse.data, cfg) if mine else None  # one factorisation for all tasks
            for task in mine:
                if group.allreduce(stop.requested, op=MPI.LOR):  # the whole group stops together
                    break
                examples = run_task(task, cfg, info, coarse, group, model=model)
                if stop.abandoned:  # the second Ctrl-C came during the solve (and was swallowed)
                    raise KeyboardInterrupt
                if group.rank == 0:
                    if rank0:
                        commit(task.label, examples)
                        drain(False, others)
                    else:
                        sends.append(world.isend((task.label, examples), dest=0, tag=_TAG_RESULT))
            if group.rank == 0 and not rank0:
                MPI.Request.waitall(sends)
                world.send(None, dest=0, tag=_TAG_DONE)
            if rank0:
                drain(True, others)
        group.Free()
        if rank0:
            summary.held_ok, summary.held_failed = len(db.select("ok")), len(db.select("failed"))
    finally:
        if db is not None:
            db.close()
    if not rank0:
        return None
    summary.interrupted = stop.requested and summary.done + summary.failed + summary.skipped < summary.tasks
    summary.seconds = time.perf_counter() - t0
    return summary


def share_tasks(tasks: list[Task], n_groups: int, color: int, *, by_point: bool = False) -> list[Task]:
    """The tasks group ``color`` of ``n_groups`` solves: every n-th task, or with ``by_point``
    (``solver.reuse_problem``: a point's patterns share one fine problem) every n-th point's
    tasks, when there are at least as many points as groups."""
    points = list(dict.fromkeys(t.point for t in tasks))
    if by_point and len(points) >= n_groups:
        return [t for t in tasks if points.index(t.point) % n_groups == color]
    return [t for i, t in enumerate(tasks) if i % n_groups == color]


def _coarse_on(cfg, comm):
    return build_coarse_mesh(cfg, comm=comm)


def _build_fine_meshes(cfg: SceneConfig, tasks: list[Task], log) -> None:
    """Generate (or reuse) the fine mesh of every point the tasks need, serially on this rank.

    Done once before the solves so that MPI groups never generate the same file twice.
    """
    seen = set()
    for t in tasks:
        if t.point in seen:
            continue
        seen.add(t.point)
        m = build_fine_mesh(cfg, np.array(t.point), comm=MPI.COMM_SELF)
        if not m.reused:
            dofs = m.stats.p1_dofs if cfg.mesh.degree == 1 else m.stats.p2_dofs
            log(f"fine mesh for {t.label.split('/')[0]}: {m.stats.cells} cells, {dofs} P{cfg.mesh.degree} "
                f"DOFs ({format_seconds(m.stats.seconds or 0.0)})")
