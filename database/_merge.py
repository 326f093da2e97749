"""Merging shard databases of one scene (``ddenrich merge``)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import h5py

from . import _layout as L
from ._errors import MergeConflictError
from ._file import _check_folder, _remove_stray_temporaries, _write_new_file
from ._lock import WriterLock
from ._records import differing_fields, dumps
from ._store import ExampleDatabase

__all__ = ["merge_databases", "MergeReport"]


@dataclass(frozen=True)
class MergeReport:
    """What :func:`merge_databases` wrote.

    Attributes
    ----------
    output : pathlib.Path
    inputs : tuple of pathlib.Path
    objects : int
        Objects in the output.
    examples : dict[str, int]
        Examples in the output per status.
    duplicates : int
        Examples found in more than one input and kept once (identical, or an 'ok' one
        preferred over a 'failed' one of the same key).
    notes : tuple of str
        E.g. models that were not carried over.
    """

    output: Path
    inputs: tuple
    objects: int
    examples: dict
    duplicates: int
    notes: tuple = field(default=())


def merge_databases(output, inputs, *, overwrite: bool = False, fsync: bool = True) -> MergeReport:
    """Join shard databases of the same scene into one new database.

    The inputs must have the same schema version and the same scene config (compared as
    JSON; when no input stores a scene, their raw TOML texts are compared). Objects of the
    same name must be equal. An example key found in several inputs is kept once when the
    copies are equal; an 'ok' copy wins over 'failed' ones; two different 'ok' copies (or
    two different 'failed' ones) are a conflict. Fitted models are not carried over (they
    belong to each shard's example set): refit the merged database.

    The output is written as one atomic commit: a crash leaves no output or a complete one.

    Parameters
    ----------
    output : str or os.PathLike
        The database to write; must not be one of the inputs.
    inputs : sequence of str or os.PathLike
        At least one input database.
    overwrite : bool
        Replace an existing output instead of raising FileExistsError.

    Returns
    -------
    MergeReport

    Raises
    ------
    MergeConflictError
        Scenes, objects or examples disagree; the message names the files and the key.
    FileNotFoundError, FileExistsError, and the open errors of :meth:`ExampleDatabase.open`.
    """
    output = Path(output)
    inputs = [Path(p) for p in (inputs if not isinstance(inputs, (str, os.PathLike)) else [inputs])]
    if not inputs:
        raise ValueError("inputs: expected at least one input database, got none")
    out_res = output.resolve()
    for p in inputs:
        if p.resolve() == out_res:
            raise ValueError(f"output: {str(output)!r} is also an input; write the merge to a new file")
    _check_folder(output)
    dbs = []
    try:
        for p in inputs:
            dbs.append(ExampleDatabase.open(p, "r"))
        first = dbs[0]
        scene, toml = first.scene, first.scene_toml
        for db in dbs[1:]:
            if dumps(db.scene) != dumps(scene):
                raise MergeConflictError(f"{db.path}: its scene config differs from {first.path}'s "
                                         f"({_scene_diff(scene, db.scene)}); only shards of one scene merge")
            if scene is None and db.scene_toml != toml:
                raise MergeConflictError(f"{db.path}: its scene TOML differs from {first.path}'s; "
                                         f"only shards of one scene merge")

        objects: dict[str, tuple] = {}
        for db in dbs:
            for name in db.object_names():
                rec = db.object(name)
                if name in objects:
                    other_db, other = objects[name]
                    if rec != other:
                        raise MergeConflictError(
                            f"object {name!r} differs between {other_db.path} and {db.path} "
                            f"(fields {differing_fields(other, rec)})")
                else:
                    objects[name] = (db, rec)

        chosen: dict[str, tuple] = {}
        duplicates = 0
        for db in dbs:
            for key in db.keys():
                if key not in chosen:
                    chosen[key] = (db, None)
                    continue
                duplicates += 1
                other_db, other = chosen[key]
                other = other if other is not None else other_db.example(key)
                ex = db.example(key)
                chosen[key] = (other_db, other)
                if ex == other:
                    continue
                if ex.status == "ok" and other.status == "failed":
                    chosen[key] = (db, ex)
                elif ex.status == "failed" and other.status == "ok":
                    continue
                else:
                    raise MergeConflictError(
                        f"example {key!r} differs between {other_db.path} and {db.path} "
                        f"(fields {differing_fields(other, ex)}); remove one copy before merging")

        notes = tuple(f"the model of {db.path} was not carried over; refit the merged database"
                      for db in dbs if db.read_model() is not None)
        merged_from = [{"path": str(db.path), "generation": db.info["generation"], "examples": len(db),
                        "versions": db.versions} for db in dbs]
        counts = {"ok": 0, "failed": 0}

        def populate(f: h5py.File) -> None:
            L.write_text(f["meta"], "merged_from", dumps(merged_from))
            for name, (db, _rec) in sorted(objects.items()):
                db._h.copy(db._h["objects"][name], f["objects"], name=name)
            for key, (db, ex) in sorted(chosen.items()):
                name = L.group_name(key)
                db._h.copy(db._h["examples"][name], f["examples"], name=name)
                counts[db._get_index()[key][1]] += 1

        lock = WriterLock(output)
        try:
            if output.exists() and not overwrite:
                raise FileExistsError(f"merge output {str(output)!r} already exists; pass overwrite=True "
                                      f"(--overwrite) to replace it")
            _remove_stray_temporaries(output)
            _write_new_file(output, fsync=fsync, populate=populate, init=lambda f: L.init_file(
                f, scene=scene, scene_toml=toml, versions=first.versions,
                ddenrich_version=first.info["ddenrich_version"]))
        finally:
            lock.release()
    finally:
        for db in dbs:
            db.close()
    with ExampleDatabase.open(output, "r") as db:
        db.validate()
    return MergeReport(output, tuple(inputs), len(objects), counts, duplicates, notes)


def _scene_diff(a, b) -> str:
    if not isinstance(a, dict) or not isinstance(b, dict):
        return f"{'no scene' if a is None else 'a scene'} vs {'no scene' if b is None else 'a scene'}"
    keys = sorted(k for k in set(a) | set(b) if dumps(a.get(k)) != dumps(b.get(k)))
    return f"tables {keys} differ"
