"""The database file on disk: checked opening and crash-safe commits.

Crash safety (docs/DATABASE.md, "Crash safety"): the file at ``path`` is only ever
replaced whole. Every commit copies the committed file to a temporary file beside it,
applies the change there, closes it (HDF5 flushes everything), ``fsync``s it and renames
it over ``path`` with ``os.replace`` (atomic on POSIX), then ``fsync``s the folder. A
process killed at any moment therefore leaves either the previous committed file or the
new one, both complete HDF5 files, plus at most a stray temporary file that the next
writer removes. One writer at a time is enforced with an ``flock`` on ``<path>.lock``.

:func:`_open_checked` opens a file read-only and checks that it is a database of this
schema; :class:`AtomicCommits` (the base of :class:`~ddenrich.database.ExampleDatabase`) is
the copy-on-write transaction; :func:`_write_new_file` writes a new file the same way;
:func:`ensure_room` refuses a write the disk or the file-size limit cannot hold.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import resource
import shutil
import uuid
from importlib import metadata
from pathlib import Path

import h5py
import numpy as np

from . import _faults
from . import _layout as L
from ._errors import (
    DatabaseError,
    ForeignFileError,
    NotADatabaseError,
    ReadOnlyError,
    SchemaVersionError,
    TruncatedDatabaseError,
)

__all__ = ["AtomicCommits", "NoRoomError", "ensure_room", "record_bytes"]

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
              (limit, need + _ROOM_SLACK,
               f"this process may write files of at most {limit / 2**20:.2f} MiB (ulimit -f)"))
    for room, wanted, where in checks:
        if room != resource.RLIM_INFINITY and room < wanted:
            raise NoRoomError(f"{path}: not enough room for {what}: it needs about {wanted / 2**20:.2f} MiB "
                              f"but {where}; the database is unchanged: free some space and rerun the same "
                              "command to resume")


def _ddenrich_version() -> str:
    try:
        return metadata.version("ddenrich")
    except metadata.PackageNotFoundError:
        return "unknown"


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


class AtomicCommits:
    """The crash-safe commits of :class:`~ddenrich.database.ExampleDatabase` (its base class).

    Every write goes through :meth:`_mutation` (one commit, or the enclosing
    :meth:`transaction`): a temporary copy of the committed file is changed, closed, fsynced
    and renamed over ``path`` (the module docstring). Uses the attributes
    ``ExampleDatabase.__init__`` sets: ``path``, ``mode``, ``_read`` (the committed file,
    open read-only), ``_fsync``, ``_work`` and ``_work_path`` (the temporary of the commit in
    progress), ``_repack`` (deleted objects to reclaim) and ``_index`` (the example index,
    dropped at every commit).
    """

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


def _real(path) -> Path:
    """``path``, or the file a symbolic link points to (commits replace the file, not the link)."""
    path = Path(path)
    return Path(os.path.realpath(path)) if path.is_symlink() else path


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
