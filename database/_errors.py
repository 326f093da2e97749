"""The exceptions of :mod:`ddenrich.database`.

Every error subclasses :class:`DatabaseError`, itself a :class:`ValueError`, except where a
builtin fits better (a missing file is :class:`FileNotFoundError`, an existing one that
``create`` would overwrite is :class:`FileExistsError`). Messages name the file, what was
expected and what was found.
"""

from __future__ import annotations

__all__ = [
    "DatabaseError",
    "NotADatabaseError",
    "TruncatedDatabaseError",
    "ForeignFileError",
    "SchemaVersionError",
    "CorruptDatabaseError",
    "RecordError",
    "DuplicateExampleError",
    "DatabaseLockedError",
    "ReadOnlyError",
    "MergeConflictError",
]


class DatabaseError(ValueError):
    """Base class of every error about an example database or a record for one."""


class NotADatabaseError(DatabaseError):
    """The file is not an HDF5 file at all (empty, text, another binary format)."""


class TruncatedDatabaseError(DatabaseError):
    """The file starts like an HDF5 file but HDF5 cannot read it (truncated or damaged)."""


class ForeignFileError(DatabaseError):
    """A readable HDF5 file without the ddenrich marker (written by another program)."""


class SchemaVersionError(DatabaseError):
    """A ddenrich database of a schema version this ddenrich does not read.

    Attributes
    ----------
    found : int or None
        The version stored in the file.
    expected : int
        The version this ddenrich reads and writes.
    """

    def __init__(self, message: str, *, found=None, expected=None):
        super().__init__(message)
        self.found = found
        self.expected = expected


class CorruptDatabaseError(DatabaseError):
    """A ddenrich database whose content violates the schema (wrong shape, dtype, value)."""


class RecordError(DatabaseError):
    """An :class:`Example` or :class:`ObjectRecord` field is invalid (raised at construction)."""


class DuplicateExampleError(DatabaseError, KeyError):
    """``add_example`` of a key that is already stored, without ``replace=True``."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class DatabaseLockedError(DatabaseError):
    """Another writer holds the database open for appending."""


class ReadOnlyError(DatabaseError):
    """A write to a database opened with ``mode="r"``."""


class MergeConflictError(DatabaseError):
    """Inputs of a merge disagree (scene, schema, an object or an example of the same key)."""
