"""ddenrich.database: the example database (one HDF5 file per scene, h5py).

The schema, its version policy and the crash-safety mechanism are documented in
docs/DATABASE.md. Only numpy and h5py are imported.
"""

from ddenrich.descriptors import FRAME_RULES

from ._errors import (
    CorruptDatabaseError,
    DatabaseError,
    DatabaseLockedError,
    DuplicateExampleError,
    ForeignFileError,
    MergeConflictError,
    NotADatabaseError,
    ReadOnlyError,
    RecordError,
    SchemaVersionError,
    TruncatedDatabaseError,
)
from ._layout import FORMAT, SCHEMA_VERSION
from ._merge import MergeReport, merge_databases
from ._records import (
    PROVENANCES,
    STATUSES,
    Example,
    ObjectRecord,
    deformation_vector_length,
    site_vector_length,
    to_jsonable,
)
from ._store import ExampleDatabase, ValidationReport, default_versions

__all__ = [
    "ExampleDatabase",
    "Example",
    "ObjectRecord",
    "merge_databases",
    "MergeReport",
    "ValidationReport",
    "default_versions",
    "site_vector_length",
    "deformation_vector_length",
    "SCHEMA_VERSION",
    "FORMAT",
    "STATUSES",
    "PROVENANCES",
    "FRAME_RULES",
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
    "to_jsonable",
]
