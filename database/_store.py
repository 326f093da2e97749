"""The example database API: :class:`ExampleDatabase` and :class:`ValidationReport`.

One HDF5 file per scene (schema in docs/DATABASE.md): create and open it, its metadata,
objects, examples and fitted model, validation and a summary. Every write commits
crash-safely (docs/DATABASE.md, "Crash safety"): the commits, the checked opening and the
room checks are :mod:`ddenrich.database._file`. One writer at a time is enforced with an
``flock`` on ``<path>.lock`` (:mod:`ddenrich.database._lock`).
"""

from __future__ import annotations

import hashlib
import platform
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np

from . import _layout as L
from ._errors import CorruptDatabaseError, DatabaseError, DuplicateExampleError, RecordError
from ._file import (
    AtomicCommits,
    _check_folder,
    _ddenrich_version,
    _open_checked,
    _real,
    _remove_stray_temporaries,
    _tmp_prefix,
    _write_new_file,
    ensure_room,
    record_bytes,
)
from ._lock import WriterLock
from ._records import STATUSES, Example, ObjectRecord, json_dict

__all__ = ["ExampleDatabase", "ValidationReport", "default_versions"]

def default_versions() -> dict[str, str]:
    """Versions of the packages this process writes with (python, numpy, h5py, HDF5, ddenrich)."""
    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "h5py": h5py.__version__,
        "hdf5": h5py.version.hdf5_version,
        "ddenrich": _ddenrich_version(),
    }


class ValidationReport:
    """What :meth:`ExampleDatabase.validate` checked.

    Attributes
    ----------
    path : pathlib.Path
    objects : int
    examples : dict[str, int]
        Count per status.
    model : bool
        Whether a fitted model is stored; ``model_stale`` whether the examples changed since.
    warnings : list of str
        Things that are allowed but worth knowing (an example of an unknown object, a stray
        temporary file of a killed writer, a stale model).
    """

    def __init__(self, path, objects, examples, model, model_stale, warnings):
        self.path, self.objects, self.examples = path, objects, examples
        self.model, self.model_stale, self.warnings = model, model_stale, warnings

    @property
    def ok(self) -> bool:
        return True  # validate() raises on errors; the report exists only for valid files

    def __repr__(self) -> str:
        return (f"ValidationReport({str(self.path)!r}, objects={self.objects}, examples={self.examples}, "
                f"model={self.model}, warnings={len(self.warnings)})")


class ExampleDatabase(AtomicCommits):
    """The example database of one scene (an HDF5 file; schema in docs/DATABASE.md).

    Use :meth:`create` or :meth:`open`, preferably as a context manager. A database opened
    with ``mode="a"`` holds the writer lock until :meth:`close`; every write method commits
    atomically before it returns (or, inside :meth:`transaction`, when the block ends), so
    a process killed at any moment loses nothing that was committed.

    Examples are iterated, listed and returned in sorted key order.
    """

    def __init__(self, path: Path, mode: str, handle: h5py.File, lock: WriterLock | None, fsync: bool):
        self.path = path
        self.mode = mode
        self._read = handle
        self._lock = lock
        self._fsync = fsync
        self._work: h5py.File | None = None
        self._work_path: Path | None = None
        self._repack = False
        self._index: dict[str, tuple] | None = None

    # ------------------------------------------------------------------ opening

    @classmethod
    def create(cls, path, *, scene=None, scene_toml: str | None = None, versions: dict | None = None,
               overwrite: bool = False, fsync: bool = True) -> "ExampleDatabase":
        """Create an empty database and return it opened for appending (``mode="a"``).

        Parameters
        ----------
        path : str or os.PathLike
            The HDF5 file to write; its folder must exist.
        scene : dict or object with ``to_dict()``, optional
            The validated scene config (stored as JSON).
        scene_toml : str, optional
            The scene file's raw TOML text.
        versions : dict of str to str, optional
            Versions of the packages that made the data (``dolfinx``, ``gmsh``, ...); the
            versions of python, numpy, h5py, HDF5 and ddenrich are added.
        overwrite : bool
            Replace an existing file (atomically) instead of raising FileExistsError.
        fsync : bool
            fsync every commit (durability against power loss; kill -9 safety holds without).

        Raises
        ------
        FileExistsError, FileNotFoundError (missing folder), DatabaseLockedError, RecordError
        """
        path = _real(path)
        scene_d, toml, vers = _check_meta(scene, scene_toml, versions)
        _check_folder(path)
        lock = WriterLock(path)
        try:
            if path.exists() and not overwrite:
                raise FileExistsError(f"example database {str(path)!r} already exists; open it with "
                                      f"ExampleDatabase.open(path, 'a') to add to it, or pass overwrite=True")
            _remove_stray_temporaries(path)
            _write_new_file(path, fsync=fsync, init=lambda f: L.init_file(
                f, scene=scene_d, scene_toml=toml, versions=vers, ddenrich_version=_ddenrich_version()))
            handle = _open_checked(path)
        except BaseException:
            lock.release()
            raise
        return cls(path, "a", handle, lock, fsync)

    @classmethod
    def open(cls, path, mode: str = "r", *, fsync: bool = True) -> "ExampleDatabase":
        """Open an existing database for reading (``"r"``) or appending (``"a"``).

        Raises
        ------
        FileNotFoundError
            No such file.
        NotADatabaseError, TruncatedDatabaseError, ForeignFileError, SchemaVersionError, CorruptDatabaseError
            The file is not an HDF5 file, is truncated, is another program's HDF5 file, has
            another schema version, or its metadata is damaged.
        DatabaseLockedError
            ``mode="a"`` while another writer has it open.
        """
        if mode not in ("r", "a"):
            raise ValueError(f"mode: expected 'r' or 'a', got {mode!r}")
        path = _real(path)
        lock = None
        if mode == "a":
            if not path.exists():
                raise FileNotFoundError(f"example database {str(path)!r} does not exist; "
                                        f"create it with ExampleDatabase.create(path, ...)")
            _check_folder(path)
            lock = WriterLock(path)
        try:
            handle = _open_checked(path)
            if lock is not None:
                _remove_stray_temporaries(path)
        except BaseException:
            if lock is not None:
                lock.release()
            raise
        return cls(path, mode, handle, lock, fsync)

    def close(self) -> None:
        """Close the file and release the writer lock (an open transaction is abandoned)."""
        if self._work is not None:
            self._abort()
        if self._read is not None:
            self._read.close()
            self._read = None
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self) -> "ExampleDatabase":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._read is None else f"mode={self.mode!r}"
        return f"<ExampleDatabase {str(self.path)!r} {state}>"

    @property
    def closed(self) -> bool:
        return self._read is None

    # ------------------------------------------------------------------ metadata

    @property
    def _h(self) -> h5py.File:
        if self._work is not None:
            return self._work
        if self._read is None:
            raise DatabaseError(f"{self.path}: the database is closed")
        return self._read

    @property
    def schema_version(self) -> int:
        """The file's schema version (always :data:`SCHEMA_VERSION` for an open database)."""
        return int(self._h.attrs["schema_version"])

    @property
    def scene(self) -> dict | None:
        """The scene config the database was made with (a dict), or None."""
        return L.read_json(self._h["meta"], "scene", str(self.path))

    @property
    def scene_toml(self) -> str:
        """The scene file's raw TOML text ('' when not given)."""
        return L.read_text(self._h["meta"], "scene_toml", str(self.path))

    @property
    def versions(self) -> dict:
        """Package versions the database was created with."""
        return L.read_json(self._h["meta"], "versions", str(self.path))

    @property
    def info(self) -> dict:
        """Root attributes: ddenrich_version, created, modified (UTC ISO 8601), generation."""
        a = self._h.attrs
        return {"schema_version": int(a["schema_version"]), "ddenrich_version": str(a["ddenrich_version"]),
                "created": str(a["created"]), "modified": str(a["modified"]),
                "generation": int(a["generation"])}

    # ------------------------------------------------------------------ objects

    def write_object(self, record: ObjectRecord, *, replace: bool = False) -> None:
        """Store an object's rest geometry and sites (one atomic commit).

        Writing a record equal to the stored one is a no-op; a different record of the same
        name needs ``replace=True`` (e.g. to add region labels after segmentation).
        """
        if not isinstance(record, ObjectRecord):
            raise TypeError(f"record: expected an ObjectRecord, got {type(record).__name__}")
        self._require_writable()
        if record.name in self._h["objects"]:
            if self.object(record.name) == record:
                return
            if not replace:
                raise DatabaseError(f"{self.path}: object {record.name!r} is already stored with other "
                                    f"content; pass replace=True to overwrite it")
        with self._mutation() as f:
            ensure_room(self._work_path, self._work_path.stat().st_size + record_bytes(record),
                        f"object {record.name!r}")
            if record.name in f["objects"]:
                del f["objects"][record.name]
                self._repack = True
            L.write_object(f["objects"], record)

    def object(self, name: str) -> ObjectRecord:
        """The stored :class:`ObjectRecord` called ``name`` (KeyError lists the stored names)."""
        objects = self._h["objects"]
        if not isinstance(name, str) or name not in objects:
            raise KeyError(f"{self.path}: no object {name!r}; stored objects: {sorted(objects.keys())}")
        return L.read_object(objects[name], str(self.path))

    def object_names(self) -> list[str]:
        """Names of the stored objects, sorted."""
        return sorted(self._h["objects"].keys())

    # ------------------------------------------------------------------ examples

    def add_example(self, example: Example, replace: bool = False) -> None:
        """Store one example, atomically: when this returns, it survives a kill -9.

        Raises
        ------
        DuplicateExampleError
            The key is already stored and ``replace`` is false (check :meth:`has_example`
            to skip finished work; pass ``replace=True`` to retry a failed example).
        """
        if not isinstance(example, Example):
            raise TypeError(f"example: expected an Example, got {type(example).__name__}")
        self._require_writable()
        exists = self.has_example(example.key)
        if exists and not replace:
            raise DuplicateExampleError(f"{self.path}: example {example.key!r} is already stored; "
                                        f"pass replace=True to overwrite it")
        with self._mutation() as f:
            ensure_room(self._work_path, self._work_path.stat().st_size + record_bytes(example),
                        f"example {example.key!r}")
            name = L.group_name(example.key)
            if name in f["examples"]:
                del f["examples"][name]
                self._repack = True
            L.write_example(f["examples"], example)

    def remove_example(self, key: str) -> None:
        """Delete a stored example (KeyError if absent); one atomic commit."""
        if not self.has_example(key):
            raise KeyError(f"{self.path}: no example {key!r}")
        with self._mutation() as f:
            del f["examples"][L.group_name(key)]
            self._repack = True

    def has_example(self, key: str) -> bool:
        """Whether an example with this key is stored (committed, or written in this transaction)."""
        return isinstance(key, str) and bool(key) and L.group_name(key) in self._h["examples"]

    def _get_index(self) -> dict[str, tuple]:
        if self._index is None:
            where = str(self.path)
            index = {}
            for name, g in self._h["examples"].items():
                if not isinstance(g, h5py.Group):
                    raise CorruptDatabaseError(f"{where}: /examples/{name} should be a group")
                key, *rest = L.example_summary(g, where)
                index[key] = (name, *rest)
            self._index = dict(sorted(index.items()))
        return self._index

    def keys(self) -> list[str]:
        """Every stored example key, sorted."""
        return list(self._get_index())

    def __len__(self) -> int:
        return len(self._h["examples"])

    def __contains__(self, key) -> bool:
        return self.has_example(key)

    def __iter__(self) -> Iterator[Example]:
        for key in self.keys():
            yield self.example(key)

    def example(self, key: str) -> Example:
        """The stored example ``key`` (KeyError if absent)."""
        if not self.has_example(key):
            raise KeyError(f"{self.path}: no example {key!r}")
        return L.read_example(self._h["examples"][L.group_name(key)], str(self.path))

    def example_info(self, key: str) -> dict:
        """``{"status", "pattern", "object", "provenance"}`` of a stored example, without reading
        its arrays (KeyError if absent)."""
        if not self.has_example(key):
            raise KeyError(f"{self.path}: no example {key!r}")
        _name, status, pattern, obj, prov = self._get_index()[key]
        return {"status": status, "pattern": pattern, "object": obj, "provenance": prov}

    def select(self, status: str | None = "ok", pattern=None, object=None, provenance=None) -> list[str]:
        """Keys of the examples matching every given criterion, sorted.

        Parameters
        ----------
        status : {"ok", "failed"} or None
            None selects both.
        pattern, object, provenance : str, iterable of str, or None
            One value or several; None selects all.
        """
        if status is not None and status not in STATUSES:
            raise ValueError(f"status: expected one of {STATUSES} or None, got {status!r}")
        crit = [(0, None if status is None else {status})]
        for pos, arg, value in ((1, "pattern", pattern), (2, "object", object),
                                (3, "provenance", provenance)):
            if value is None:
                crit.append((pos, None))
            elif isinstance(value, str):
                crit.append((pos, {value}))
            else:
                try:
                    vals = set(value)
                except TypeError:
                    raise TypeError(f"{arg}: expected a string, an iterable of strings or None, got "
                                    f"{value!r}") from None
                crit.append((pos, vals))
        out = []
        for key, (_name, *rest) in self._get_index().items():
            if all(want is None or rest[pos] in want for pos, want in crit):
                out.append(key)
        return out

    def examples(self, status: str | None = "ok", pattern=None, object=None,
                 provenance=None) -> list[Example]:
        """The examples matching the criteria of :meth:`select`, in sorted key order."""
        return [self.example(k) for k in self.select(status, pattern, object, provenance)]

    def failed(self, pattern=None, object=None) -> list[Example]:
        """The failed examples (with their diagnostics), in sorted key order."""
        return self.examples("failed", pattern, object)

    # ------------------------------------------------------------------ model

    def examples_digest(self) -> str:
        """SHA-256 (hex, 16 digits) of the sorted keys of the 'ok' examples."""
        return hashlib.sha256("\n".join(self.select("ok")).encode()).hexdigest()[:16]

    def write_model(self, arrays: dict, attrs: dict) -> None:
        """Store the runtime's fitted blending model, replacing any previous one.

        Parameters
        ----------
        arrays : dict of str to ndarray
            Named numeric arrays, stored as they are (no interpretation).
        attrs : dict
            JSON-able settings and scores of the fit (NaN allowed).
        """
        arrays = L.check_model_arrays(arrays, "write_model arrays")
        attrs = json_dict(attrs, "write_model attrs", allow_nan=True)
        self._require_writable()
        digest, n = self.examples_digest(), len(self.select("ok"))
        with self._mutation() as f:
            need = sum(a.nbytes for a in arrays.values()) + len(str(attrs)) + 64 * 2**10
            ensure_room(self._work_path, self._work_path.stat().st_size + need, "the fitted model")
            if "model" in f:
                del f["model"]
                self._repack = True
            L.write_model(f, arrays, attrs, digest, n)

    def read_model(self):
        """The stored model as ``(arrays, attrs)``, or None when none was fitted."""
        if "model" not in self._h:
            return None
        return L.read_model(self._h["model"], str(self.path))

    def model_info(self) -> dict | None:
        """When the model was written, for how many 'ok' examples, and whether it is stale."""
        if "model" not in self._h:
            return None
        g = self._h["model"]
        return {"written": str(g.attrs.get("written", "")), "n_examples": int(g.attrs.get("n_examples", -1)),
                "stale": str(g.attrs.get("examples_digest", "")) != self.examples_digest()}

    def delete_model(self) -> None:
        """Remove the stored model (no-op without one)."""
        if "model" in self._h:
            with self._mutation() as f:
                del f["model"]
                self._repack = True

    # ------------------------------------------------------------------ validation

    def validate(self) -> ValidationReport:
        """Read every record and check it against the schema.

        Returns
        -------
        ValidationReport

        Raises
        ------
        CorruptDatabaseError
            Naming the file, the HDF5 path and what is wrong.
        """
        where = str(self.path)
        L.check_root(self._h, where)
        warnings = []
        objects = self.object_names()
        for name in objects:
            self.object(name)
        counts = {s: 0 for s in STATUSES}
        unknown = set()
        for key in self.keys():
            ex = self.example(key)
            counts[ex.status] += 1
            if ex.object not in objects:
                unknown.add(ex.object)
        if unknown:
            warnings.append(f"examples refer to objects that are not stored: {sorted(unknown)}")
        model = self.read_model() is not None
        info = self.model_info()
        if info and info["stale"]:
            warnings.append("the model was fitted to another set of 'ok' examples (refit it)")
        stray = sorted(p.name for p in self.path.parent.glob(_tmp_prefix(self.path) + "*"))
        if stray and self._work_path is not None:
            stray = [s for s in stray if s != self._work_path.name]
        if stray:
            warnings.append(f"temporary files of an interrupted writer (removed by the next writer): {stray}")
        return ValidationReport(self.path, len(objects), counts, model, bool(info and info["stale"]),
                                warnings)

    # ------------------------------------------------------------------ summary

    def summary(self) -> dict:
        """A JSON-able overview: scene, versions, objects, examples by pattern/status, model."""
        scene = self.scene
        objects = []
        for name in self.object_names():
            o = self.object(name)
            regions = None
            if o.labels is not None:
                labels, counts = np.unique(o.labels, return_counts=True)
                regions = {str(int(l)): int(c) for l, c in zip(labels, counts)}
            objects.append({"name": name, "points": int(o.points.shape[0]),
                            "surface_points": int(o.surface_points.shape[0]),
                            "surface_triangles": int(o.surface_triangles.shape[0]),
                            "site_descriptors": o.site_vectors is not None,
                            "regions": regions,
                            "acquisition_points": (None if o.acquisition_vertices is None
                                                   else int(o.acquisition_vertices.size))})
        by_pattern: dict[str, dict[str, int]] = {}
        by_provenance: dict[str, int] = {}
        for key, (_n, status, pattern, _obj, prov) in self._get_index().items():
            d = by_pattern.setdefault(pattern, {s: 0 for s in STATUSES})
            d[status] += 1
            by_provenance[prov] = by_provenance.get(prov, 0) + 1
        model = None
        m = self.read_model()
        if m is not None:
            arrays, attrs = m
            model = {**self.model_info(), "arrays": {k: {"shape": list(v.shape), "dtype": str(v.dtype)} for k,
                                                     v in arrays.items()},
                     "attrs": attrs}
        total = {s: sum(d[s] for d in by_pattern.values()) for s in STATUSES}
        return {"path": str(self.path), **self.info,
                "scene": {"name": _scene_name(scene), "stored": scene is not None,
                          "toml": bool(self.scene_toml)},
                "versions": self.versions, "objects": objects,
                "examples": {"total": len(self), **total, "by_pattern": dict(sorted(by_pattern.items())),
                             "by_provenance": by_provenance},
                "model": model}


# ---------------------------------------------------------------------- helpers


def _scene_name(scene) -> str | None:
    """``scene["scene"]["name"]`` of a scene config dict, if present."""
    section = scene.get("scene") if isinstance(scene, dict) else None
    name = section.get("name") if isinstance(section, dict) else None
    return name if isinstance(name, str) else None


def _check_meta(scene, scene_toml, versions):
    if scene is not None and not isinstance(scene, dict):
        to_dict = getattr(scene, "to_dict", None)
        if not callable(to_dict):
            raise RecordError("scene: expected a dict or a config with to_dict(), got "
                              f"{type(scene).__name__}")
        scene = to_dict()
    scene_d = None if scene is None else json_dict(scene, "scene", allow_nan=False)
    if scene_toml is not None and not isinstance(scene_toml, str):
        raise RecordError(f"scene_toml: expected the TOML text as a str, got {type(scene_toml).__name__}")
    vers = default_versions()
    if versions is not None:
        if (not isinstance(versions, dict) or not all(isinstance(k, str) and isinstance(v, str) for k,
                                                      v in versions.items())):
            raise RecordError("versions: expected a dict of package name to version string, got "
                              f"{versions!r}")
        vers.update(versions)
    return scene_d, scene_toml, vers
