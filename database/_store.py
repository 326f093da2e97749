"""The example database: one HDF5 file per scene, written crash-safely.

Crash safety (docs/DATABASE.md, "Crash safety"): the file at ``path`` is only ever
replaced whole. Every commit copies the committed file to a temporary file beside it,
applies the change there, closes it (HDF5 flushes everything), ``fsync``s it and renames
it over ``path`` with ``os.replace`` (atomic on POSIX), then ``fsync``s the folder. A
process killed at any moment therefore leaves either the previous committed file or the
new one, both complete HDF5 files, plus at most a stray temporary file that the next
writer removes. One writer at a time is enforced with an ``flock`` on ``<path>.lock``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import platform
import resource
import shutil
import uuid
from collections.abc import Iterator
from importlib import metadata
from pathlib import Path

import h5py
import numpy as np

from . import _faults
from . import _layout as L
from ._errors import (
    CorruptDatabaseError,
    DatabaseError,
    DuplicateExampleError,
    ForeignFileError,
    NotADatabaseError,
    ReadOnlyError,
    RecordError,
    SchemaVersionError,
    TruncatedDatabaseError,
)
from ._lock import WriterLock
from ._records import STATUSES, Example, ObjectRecord, json_dict

__all__ = ["ExampleDatabase", "ValidationReport", "default_versions"]

_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


class NoRoomError(OSError):
    """A write was refused before it started: the disk or the file-size limit is too small."""


#: Free bytes kept beyond what a commit is estimated to need.
_ROOM_SLACK = 2**20


def record_bytes(record) -> int:
    """A generous estimate of what one record adds to the HDF5 file (arrays, JSON, headers)."""
    total = 16 * 2**10  # the group, its attributes and B-tree nodes
    for f in dataclasses.fields(record):
        v = getattr(record, f.name)
        if isinstance(v, np.ndarray):
            total += v.nbytes + 1024
        elif isinstance(v, (dict, list, tuple)):
            total += len(json.dumps(v, default=str)) + 1024
    return total


def ensure_room(path: Path, need: int, what: str) -> None:
    """Refuse a write that the disk (or the process's file-size limit) cannot hold.

    Checked before writing because HDF5 cannot fail cleanly there: a write that fails for
    lack of space makes h5py crash the process when the file is closed (a segfault; h5py
    issues #914, #1775). ``need`` is the size the file at ``path`` will reach. Raises
    OSError naming the folder; nothing has been written.
    """
    path = Path(path)
    grow = need - (path.stat().st_size if path.exists() else 0)
    free = shutil.disk_usage(path.parent).free
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    checks = ((free, grow + _ROOM_SLACK, f"the folder {str(path.parent)!r} has {free / 2**20:.1f} MiB free"),
              (limit, need + _ROOM_SLACK, f"this process may write files of at most {limit / 2**20:.2f} MiB (ulimit -f)"))
    for room, wanted, where in checks:
        if room != resource.RLIM_INFINITY and room < wanted:
            raise NoRoomError(f"{path}: not enough room for {what}: it needs about {wanted / 2**20:.2f} MiB but "
                          f"{where}; the database is unchanged: free some space and rerun the same command to resume")


def _ddenrich_version() -> str:
    try:
        return metadata.version("ddenrich")
    except metadata.PackageNotFoundError:
        return "unknown"


def default_versions() -> dict[str, str]:
    """Versions of the packages this process writes with (python, numpy, h5py, HDF5, ddenrich)."""
    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "h5py": h5py.__version__,
        "hdf5": h5py.version.hdf5_version,
        "ddenrich": _ddenrich_version(),
    }


def _tmp_prefix(path: Path) -> str:
    return f".{path.name}.tmp-"


def _fsync_path(path: Path, *, directory: bool = False) -> None:
    fd = os.open(path, (os.O_RDONLY | os.O_DIRECTORY) if directory else os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _has_hdf5_signature(path: Path) -> bool:
    """HDF5's superblock signature at offset 0, 512, 1024, 2048, ... (user block sizes)."""
    size = path.stat().st_size
    with path.open("rb") as fh:
        offset = 0
        while offset + 8 <= size:
            fh.seek(offset)
            if fh.read(8) == _HDF5_SIGNATURE:
                return True
            offset = 512 if offset == 0 else offset * 2
    return False


def _open_checked(path: Path) -> h5py.File:
    """Open ``path`` read-only and check that it is a ddenrich database of our schema.

    Raises FileNotFoundError, IsADirectoryError, NotADatabaseError, TruncatedDatabaseError,
    ForeignFileError, SchemaVersionError or CorruptDatabaseError, each naming the file.
    """
    if not path.exists():
        raise FileNotFoundError(f"example database {str(path)!r} does not exist")
    if path.is_dir():
        raise IsADirectoryError(f"example database {str(path)!r} is a directory, not an HDF5 file")
    size = path.stat().st_size
    if size == 0:
        raise NotADatabaseError(f"{path}: not an example database: the file is empty (0 bytes)")
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        if _has_hdf5_signature(path):
            raise TruncatedDatabaseError(
                f"{path}: an HDF5 file that cannot be read ({size} bytes): it is truncated or "
                f"damaged (HDF5: {err})") from None
        with path.open("rb") as fh:
            head = fh.read(16)
        raise NotADatabaseError(f"{path}: not an example database: not an HDF5 file "
                                f"(it starts with {head!r})") from None
    try:
        fmt = f.attrs.get("format")
        if isinstance(fmt, bytes):
            fmt = fmt.decode(errors="replace")
        if fmt != L.FORMAT:
            names = sorted(f.keys())[:8]
            found = f"format attribute {fmt!r}" if fmt is not None else "no 'format' attribute"
            raise ForeignFileError(
                f"{path}: an HDF5 file but not a ddenrich example database ({found}, expected "
                f"{L.FORMAT!r}; top-level names {names})")
        version = f.attrs.get("schema_version")
        if isinstance(version, np.generic):
            version = version.item()
        if not isinstance(version, int) or isinstance(version, bool):
            raise SchemaVersionError(f"{path}: a ddenrich database without a valid schema_version "
                                     f"attribute (got {version!r}, expected {L.SCHEMA_VERSION})",
                                     found=version, expected=L.SCHEMA_VERSION)
        if version != L.SCHEMA_VERSION:
            hint = ("written by a newer ddenrich; upgrade ddenrich to read it" if version > L.SCHEMA_VERSION
                    else "written by an older ddenrich; no migration exists, re-acquire or use that version")
            raise SchemaVersionError(
                f"{path}: schema version {version}, but this ddenrich ({_ddenrich_version()}) reads "
                f"schema version {L.SCHEMA_VERSION} ({hint})", found=version, expected=L.SCHEMA_VERSION)
        L.check_root(f, str(path))
    except BaseException:
        f.close()
        raise
    return f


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


class ExampleDatabase:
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
                "created": str(a["created"]), "modified": str(a["modified"]), "generation": int(a["generation"])}

    # ------------------------------------------------------------------ commits

    def _require_writable(self) -> None:
        if self._read is None:
            raise DatabaseError(f"{self.path}: the database is closed")
        if self.mode != "a":
            raise ReadOnlyError(f"{self.path}: opened read-only (mode='r'); open with mode='a' to write")

    def _begin(self) -> None:
        _faults.point("begin")
        tmp = self.path.with_name(f"{_tmp_prefix(self.path)}{os.getpid()}-{uuid.uuid4().hex[:8]}")
        self._work_path = tmp
        self._repack = False
        try:
            ensure_room(tmp, self.path.stat().st_size, "a commit (a new copy of the database)")
            shutil.copyfile(self.path, tmp)
            shutil.copymode(self.path, tmp)
            _faults.point("copied")
            self._work = h5py.File(tmp, "r+")
        except BaseException as err:
            self._abort()
            if isinstance(err, OSError) and not isinstance(err, NoRoomError):
                raise _commit_error(self.path, err) from err
            raise

    def _abort(self) -> None:
        work, tmp = self._work, self._work_path
        self._work = self._work_path = None
        try:
            if work is not None:
                work.close()
        finally:
            if tmp is not None:
                tmp.unlink(missing_ok=True)
                tmp.with_name(tmp.name + "-packed").unlink(missing_ok=True)

    def _finish(self) -> None:
        """Close the temporary, fsync it and rename it over the database (the commit point)."""
        tmp = self._work_path
        try:
            f = self._work
            f.attrs["generation"] = np.int64(int(f.attrs["generation"]) + 1)
            f.attrs["modified"] = L.now()
            _faults.point("written")
            f.close()
            self._work = None
            _faults.point("closed")
            if self._repack:
                tmp = _repack(tmp)
                _faults.point("repacked")
            if self._fsync:
                _fsync_path(tmp)
            _faults.point("synced")
            os.replace(tmp, self.path)
        except BaseException as err:
            self._abort()
            if isinstance(err, OSError) and not isinstance(err, NoRoomError):
                raise _commit_error(self.path, err) from err
            raise
        self._work_path = None
        try:
            _faults.point("replaced")
            if self._fsync:
                _fsync_path(self.path.parent, directory=True)
        finally:
            old, self._read = self._read, h5py.File(self.path, "r")
            old.close()
            self._index = None

    @contextlib.contextmanager
    def _mutation(self):
        self._require_writable()
        if self._work is not None:  # inside transaction(): commit at its end
            self._index = None
            yield self._work
            return
        self._begin()
        try:
            yield self._work
        except BaseException:
            self._abort()
            raise
        self._finish()

    @contextlib.contextmanager
    def transaction(self):
        """Group several writes into one commit (all of them, or none after a crash).

        Reads inside the block see the uncommitted writes. An exception in the block
        abandons every write of the block and propagates.
        """
        self._require_writable()
        if self._work is not None:
            raise DatabaseError(f"{self.path}: transactions do not nest")
        self._begin()
        try:
            yield self
        except BaseException:
            self._abort()
            self._index = None
            raise
        self._finish()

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
        for pos, arg, value in ((1, "pattern", pattern), (2, "object", object), (3, "provenance", provenance)):
            if value is None:
                crit.append((pos, None))
            elif isinstance(value, str):
                crit.append((pos, {value}))
            else:
                try:
                    vals = set(value)
                except TypeError:
                    raise TypeError(f"{arg}: expected a string, an iterable of strings or None, got {value!r}") from None
                crit.append((pos, vals))
        out = []
        for key, (_name, *rest) in self._get_index().items():
            if all(want is None or rest[pos] in want for pos, want in crit):
                out.append(key)
        return out

    def examples(self, status: str | None = "ok", pattern=None, object=None, provenance=None) -> list[Example]:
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
        return ValidationReport(self.path, len(objects), counts, model, bool(info and info["stale"]), warnings)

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
                            "acquisition_points": None if o.acquisition_vertices is None else int(o.acquisition_vertices.size)})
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
            model = {**self.model_info(), "arrays": {k: {"shape": list(v.shape), "dtype": str(v.dtype)} for k, v in arrays.items()},
                     "attrs": attrs}
        total = {s: sum(d[s] for d in by_pattern.values()) for s in STATUSES}
        return {"path": str(self.path), **self.info,
                "scene": {"name": _scene_name(scene), "stored": scene is not None, "toml": bool(self.scene_toml)},
                "versions": self.versions, "objects": objects,
                "examples": {"total": len(self), **total, "by_pattern": dict(sorted(by_pattern.items())),
                             "by_provenance": by_provenance},
                "model": model}


# ---------------------------------------------------------------------- helpers


def _real(path) -> Path:
    """``path``, or the file a symbolic link points to (commits replace the file, not the link)."""
    path = Path(path)
    return Path(os.path.realpath(path)) if path.is_symlink() else path


def _scene_name(scene) -> str | None:
    """``scene["scene"]["name"]`` of a scene config dict, if present."""
    section = scene.get("scene") if isinstance(scene, dict) else None
    name = section.get("name") if isinstance(section, dict) else None
    return name if isinstance(name, str) else None


def _check_meta(scene, scene_toml, versions):
    if scene is not None and not isinstance(scene, dict):
        to_dict = getattr(scene, "to_dict", None)
        if not callable(to_dict):
            raise RecordError(f"scene: expected a dict or a config with to_dict(), got {type(scene).__name__}")
        scene = to_dict()
    scene_d = None if scene is None else json_dict(scene, "scene", allow_nan=False)
    if scene_toml is not None and not isinstance(scene_toml, str):
        raise RecordError(f"scene_toml: expected the TOML text as a str, got {type(scene_toml).__name__}")
    vers = default_versions()
    if versions is not None:
        if not isinstance(versions, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in versions.items()):
            raise RecordError(f"versions: expected a dict of package name to version string, got {versions!r}")
        vers.update(versions)
    return scene_d, scene_toml, vers


def _check_folder(path: Path) -> None:
    parent = path.parent
    if not parent.is_dir():
        raise FileNotFoundError(f"example database {str(path)!r}: the folder {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise PermissionError(f"example database {str(path)!r}: the folder {str(parent)!r} is not writable")


def _remove_stray_temporaries(path: Path) -> None:
    """Remove temporary files of killed writers (call only while holding the writer lock)."""
    for p in path.parent.glob(_tmp_prefix(path) + "*"):
        p.unlink(missing_ok=True)


def _write_new_file(path: Path, *, fsync: bool, init, populate=None) -> None:
    """Write a new file atomically: build it in a temporary, fsync, rename over ``path``."""
    tmp = path.with_name(f"{_tmp_prefix(path)}{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        with h5py.File(tmp, "w") as f:
            init(f)
            if populate is not None:
                populate(f)
        _faults.point("closed")
        if fsync:
            _fsync_path(tmp)
        _faults.point("synced")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _faults.point("replaced")
    if fsync:
        _fsync_path(path.parent, directory=True)


def _repack(tmp: Path) -> Path:
    """Copy every object of ``tmp`` into ``tmp-packed`` (reclaims deleted space); remove ``tmp``."""
    out = tmp.with_name(tmp.name + "-packed")
    try:
        with h5py.File(tmp, "r") as src, h5py.File(out, "w") as dst:
            for k, v in src.attrs.items():
                dst.attrs[k] = v
            for name in src:
                src.copy(src[name], dst, name=name)
    except BaseException:
        out.unlink(missing_ok=True)
        raise
    tmp.unlink()
    return out


def _commit_error(path: Path, err: OSError) -> OSError:
    """An OSError of a failed commit that says the database is unchanged (full disk, ...)."""
    msg = (f"{path}: could not commit ({err.strerror or err}); the database is unchanged "
           f"(check the disk space and permissions of {path.parent}, then rerun)")
    return type(err)(err.errno, msg) if err.errno is not None else OSError(msg)
