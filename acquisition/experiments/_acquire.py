"""Examples for the experiments: acquisition of a point set, direct solves at given points.

Built on the pipeline's public functions (:mod:`ddenrich.acquisition.pipeline.run`: ``acquire``,
``prepare_object``, ``run_task``, ``example_keys``, ``open_database``), on this process
(``MPI.COMM_SELF``), reusing what a database already holds:

:func:`acquire_points`
    A scene variant with explicit contact points and patterns, written as
    ``<out_dir>/scene.toml`` and acquired by ``pipeline.acquire`` into ``<out_dir>/scene/``
    (the pipeline snaps each point to its nearest coarse surface vertex). A rerun with the same settings
    solves nothing; changed settings start the database again. Returns an :class:`AcquiredSet`.
:func:`acquire_scene`
    A scene acquired (resuming) in its settings folder (:func:`._scenes.scene_folder`).
:func:`solve_points`
    Every pattern of a scene solved directly *at* given points (no snapping: the truth at
    a contact no example saw), with the normal and shear axis of the nearest coarse
    surface vertex unless given; with ``root``, stored in (and reused from) a database
    in the scene's settings folder named by a hash of the points. :func:`point_tasks` are
    its pipeline tasks.

Example keys and loads: :func:`site_of` (the contact part of a key), :func:`site_index`
(the index of an example's point), :func:`describe_load`, :func:`load_examples`.
"""

from __future__ import annotations

import hashlib
import json
import re
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ddenrich.database import ExampleDatabase
from ddenrich.descriptors import DescriptorWarning
from ddenrich.runtime import ExampleSet

from .._fenics import MPI
from ..pipeline.object_stage import prepare_object
from ..pipeline.run import acquire, open_database
from ..pipeline.task import Task, example_keys, run_task
from ._scenes import point_scene, scene_folder, settings_digest

__all__ = [
    "AcquiredSet",
    "press",
    "acquire_points",
    "acquire_scene",
    "point_tasks",
    "solve_points",
    "load_examples",
    "site_of",
    "site_index",
    "describe_load",
]


def _quiet(*args, **kwargs) -> None:
    pass


@dataclass
class AcquiredSet:
    """Examples acquired by :func:`acquire_points`.

    Attributes
    ----------
    cfg : SceneConfig
        The scene written to ``scene_path``.
    scene_path, database : Path
    record : ObjectRecord
        The object's coarse quadrature, surface and acquisition vertices.
    examples : ExampleSet
        The usable examples (status ok with a stamp), sorted by key.
    sites : ndarray of int, shape (N,)
        Contact-point index of each example.
    depths : ndarray of shape (N,)
        Press depth of each example.
    points : ndarray of shape (P, 3)
        The requested contact points; ``snapped`` the surface vertices they were snapped to.
    failed : list of str
        Keys of the examples stored as failed.
    solved : int
        Tasks solved by this call (0 when everything was in the database).
    seconds : float
        Wall time of this call's acquisition; ``solve_seconds`` the fine solves' stored wall
        times (summed over tasks, whenever they were solved).
    frame_rules : dict of str to int
    warnings : dict of str to int
        Descriptor warnings during the acquisition (category -> count).
    """

    cfg: object
    scene_path: Path
    database: Path
    record: object
    examples: object
    sites: np.ndarray
    depths: np.ndarray
    points: np.ndarray
    snapped: np.ndarray
    failed: list
    solved: int
    seconds: float
    solve_seconds: float
    frame_rules: dict
    warnings: dict = field(default_factory=dict)


def press(depths) -> dict:
    """A press pattern table (``patterns`` entry) at these depths."""
    return {"kind": "press", "depths": [float(d) for d in depths]}


def _warning_counts(caught) -> dict:
    counts: dict = {}
    for w in caught:
        if issubclass(w.category, DescriptorWarning):
            counts[w.category.__name__] = counts.get(w.category.__name__, 0) + 1
    return counts


def acquire_points(base, out_dir: Path, points, patterns, *, changes=None, header: str = "", log=None,
                   progress: bool = False, where: str = "experiment") -> AcquiredSet:
    """Acquire a scene variant with explicit contact points and patterns (resumable).

    Parameters
    ----------
    base : SceneConfig
        Its object, materials, tool, descriptors, stamp and solver are used.
    out_dir : Path
        Receives ``scene.toml``; the scene's output folder is ``<out_dir>/scene``.
    points : array_like of shape (P, 3)
        ``sites.points`` (e.g. :func:`._geometry.on_top_face`).
    patterns : list of dict
        The scene's ``patterns`` (e.g. ``[press(depths)]``).
    changes : dict, optional
        ``{"section.key": value}`` (None values ignored), as :func:`._scenes.scene_variant`.
    header : str
        Comment lines at the top of ``scene.toml``.
    log, progress
        Passed to ``pipeline.acquire``.
    where : str
        The experiment key a ConfigError names.
    """
    log = log or _quiet
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    cfg = point_scene(base, out_dir, pts, patterns, changes=changes, header=header, where=where)
    digest = settings_digest(cfg)
    sidecar = cfg.output_dir / "inputs.json"
    restart = not sidecar.is_file() or sidecar.read_text() != digest
    if restart and cfg.database_path.exists():
        log(f"  {cfg.database_path}: made with other settings; starting it again")

    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DescriptorWarning)
        summary = acquire(cfg, comm=MPI.COMM_SELF, progress=progress, log=log, restart=restart)
    seconds = time.perf_counter() - t0
    sidecar.write_text(digest)
    with ExampleDatabase.open(cfg.database_path, "r") as db:
        examples = ExampleSet.from_database(db)
        rec = db.object(cfg.scene.name)
        failed = db.failed()
        stored = {e.key: e for e in db.examples()}
    usable = [stored[k] for k in examples.keys]
    rules: dict = {}
    for e in usable:
        rules[e.frame_rule] = rules.get(e.frame_rule, 0) + 1
    tasks = {e.key.rsplit("/", 1)[0]: float(e.solver.get("wall_time", 0.0)) for e in usable}
    return AcquiredSet(cfg=cfg, scene_path=Path(out_dir) / "scene.toml", database=cfg.database_path,
                       record=rec, examples=examples, sites=np.array([site_index(e) for e in usable],
                                                                     dtype=int),
                       depths=np.array([float(e.params["depth"]) for e in usable]), points=pts,
                       snapped=np.asarray(rec.surface_points[rec.acquisition_vertices]), failed=list(failed),
                       solved=int(summary.done + summary.failed), seconds=seconds,
                       solve_seconds=float(sum(tasks.values())), frame_rules=rules,
                       warnings=_warning_counts(caught))


def acquire_scene(cfg, root: Path, *, log=print):
    """Acquire a scene (resuming) in its settings folder; returns (config, database path, summary)."""
    _, cfg = scene_folder(cfg, root)
    summary = acquire(cfg, comm=MPI.COMM_SELF, progress=False, log=_quiet)
    if summary.interrupted:
        raise KeyboardInterrupt
    log(f"  {cfg.scene.name}: {summary.examples_ok + summary.examples_failed} examples solved now, "
        f"{summary.skipped} tasks reused ({summary.seconds:.0f} s)")
    return cfg, summary.database, summary


def point_tasks(cfg, record, points, *, normals=None, axes=None) -> list[Task]:
    """The pipeline tasks of every pattern of ``cfg`` at exactly these points.

    Task ``site`` i is the index into ``points`` (keys ``<object>/v<i>/...``); its
    ``vertex`` the nearest coarse surface vertex, whose normal and shear axis (b_x of its
    site frame) are used unless ``normals`` / ``axes`` (P, 3) are given.
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tasks = []
    for i, p in enumerate(P):
        v = int(np.argmin(np.linalg.norm(record.surface_points - p, axis=1)))
        n = record.surface_normals[v] if normals is None else normals[i]
        axis = axes[i] if axes is not None else (record.site_frames[v][:, 0] if record.site_frames is not None
                                                  else None)
        for pi, pattern in enumerate(cfg.patterns):
            keys = example_keys(record.name, i, pi, pattern)
            tasks.append(Task(index=len(tasks), site=i, vertex=v, point=tuple(map(float, p)),
                              normal=tuple(map(float, n)),
                              axis=None if axis is None else tuple(map(float, axis)), pattern_index=pi,
                              kind=pattern.kind, keys=tuple(k for k, _ in keys),
                              loads=tuple(l for _, l in keys)))
    return tasks


def solve_points(cfg, points, *, root: Path | None = None, normals=None, axes=None, log=None):
    """Every pattern of ``cfg`` solved directly at exactly these points (no snapping).

    Parameters
    ----------
    cfg : SceneConfig
    points : array_like of shape (P, 3)
    root : Path, optional
        Store the examples in (and reuse them from) ``points-<hash>.h5`` in the scene's
        settings folder below ``root``; None solves everything and stores nothing.
    normals, axes : array_like of shape (P, 3), optional
        See :func:`point_tasks`.
    log : callable, optional

    Returns
    -------
    (ObjectRecord, list of Example)
        One example per load of every task ("ok", or "failed" with the solver's
        diagnostics), in task order; ``attrs["site"]`` is the index into ``points``.
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    t0 = time.perf_counter()
    if root is None:
        info, _, coarse = prepare_object(cfg, None, MPI.COMM_SELF, log=_quiet)
        out = [e for t in point_tasks(cfg, info.record, P, normals=normals, axes=axes)
               for e in run_task(t, cfg, info, coarse, MPI.COMM_SELF)]
        return info.record, out
    folder, cfg = scene_folder(cfg, root)
    digest = hashlib.sha256(json.dumps(np.round(P, 12).tolist()).encode()).hexdigest()[:12]
    out, solved = [], 0
    with open_database(cfg, folder / f"points-{digest}.h5") as db:
        info, _, coarse = prepare_object(cfg, db, MPI.COMM_SELF, log=_quiet)
        for task in point_tasks(cfg, info.record, P, normals=normals, axes=axes):
            if all(db.has_example(k) for k in task.keys):
                out += [db.example(k) for k in task.keys]
                continue
            examples = run_task(task, cfg, info, coarse, MPI.COMM_SELF)
            with db.transaction():
                for e in examples:
                    db.add_example(e, replace=db.has_example(e.key))
            out += examples
            solved += 1
    (log or _quiet)(f"  {cfg.scene.name} at {len(P)} given points: {solved} tasks solved now "
                    f"({time.perf_counter() - t0:.0f} s)")
    return info.record, out


def load_examples(db_path: Path, object_name: str):
    """(ObjectRecord, every example of the object in key order) from a database."""
    with ExampleDatabase.open(db_path, "r") as db:
        return db.object(object_name), db.examples(status=None, object=object_name)


def describe_load(example) -> str:
    """'depth 0.02' or 'depth 0.02, drag 0.01 (k1)'."""
    p = example.params
    if example.pattern == "shear":
        return f"depth {p['depth']:.3g}, drag {p['drag']:.3g} (k{p['direction_index']})"
    return f"depth {p['depth']:.3g}"


def site_of(key: str) -> str:
    """The contact part of an example key (``<object>/v<vertex>/...``): one name per contact."""
    return key.split("/")[1] if "/" in key else key


def site_index(example) -> int:
    """The index of an example's acquisition point in its scene's list (``attrs["site"]``;
    for examples stored without it, the number in the key's contact part)."""
    attrs = getattr(example, "attrs", None) or {}
    if "site" in attrs:
        return int(attrs["site"])
    found = re.search(r"/(?:site|v)(\d+)/", example.key)
    if found is None:
        raise ValueError(f"example {example.key!r}: no site index in its attrs or key")
    return int(found.group(1))
