"""The HDF5 layout of schema version 1 (docs/DATABASE.md): writing and reading records.

Functions here work on open ``h5py`` objects and know nothing of commits or locks.
Readers check dtypes here and shapes/values through the record classes, and turn any
violation into :class:`~ddenrich.database.CorruptDatabaseError` naming the file and the
HDF5 path.
"""

from __future__ import annotations

import json
import urllib.parse
from datetime import datetime, timezone

try:
    import h5py
except ValueError as err:  # h5py bound to another HDF5 that was loaded first (its type table fails)
    raise ImportError(
        f"h5py failed to initialise ({err}): another HDF5 library was loaded before it. With numba "
        "installed, `import dolfinx.fem.petsc` loads the DOLFINx wheel's HDF5 with global symbols; "
        "import ddenrich (or h5py) before dolfinx, or use ddenrich.acquisition._fenics, which does") from err
import numpy as np

from . import _faults
from ._errors import CorruptDatabaseError, RecordError
from ._records import Example, ObjectRecord, dumps

#: The marker in the root attribute ``format`` that makes an HDF5 file a ddenrich database.
FORMAT = "ddenrich.database"
#: The schema version this code reads and writes (root attribute ``schema_version``).
SCHEMA_VERSION = 1

_STR = h5py.string_dtype("utf-8")
_OBJECT_ARRAYS = {
    # name: (kind, required)
    "points": ("f", True), "volumes": ("f", True), "density": ("f", True),
    "surface_points": ("f", True), "surface_triangles": ("i", True),
    "surface_normals": ("f", True), "surface_vertices": ("i", True),
    "site_vectors": ("f", False), "site_frames": ("f", False),
    "labels": ("i", False), "acquisition_vertices": ("i", False),
}
_EXAMPLE_ARRAYS = {
    "contact_point": ("f", True), "normal": ("f", True), "frame": ("f", True),
    "site": ("f", True), "deformation": ("f", False), "stamp": ("f", False), "mask": ("b", False),
}
_EXAMPLE_JSON = ("params", "solver", "diagnostics", "attrs")
_EXAMPLE_STR_ATTRS = ("key", "object", "pattern", "frame_rule", "status", "provenance")


def now() -> str:
    """The current UTC time, ISO 8601 with seconds."""
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def group_name(key: str) -> str:
    """The HDF5 group name of an example key: percent-encoded, so '/' cannot nest groups."""
    name = urllib.parse.quote(key, safe="")
    return "%2E" + name[1:] if name.startswith(".") else name


def write_text(group: h5py.Group, name: str, text: str) -> None:
    if name in group:
        del group[name]
    group.create_dataset(name, data=text, dtype=_STR)


def read_text(group: h5py.Group, name: str, where: str) -> str:
    try:
        ds = group[name]
    except KeyError:
        raise CorruptDatabaseError(f"{where}: missing dataset {group.name}/{name}") from None
    if not isinstance(ds, h5py.Dataset) or ds.shape != () or ds.dtype.kind not in "OS":
        raise CorruptDatabaseError(f"{where}: {ds.name} should be a scalar string dataset, got "
                                   f"{_describe(ds)}")
    value = ds[()]
    return value.decode("utf-8", errors="replace") if isinstance(value, bytes) else str(value)


def read_json(group: h5py.Group, name: str, where: str):
    text = read_text(group, name, where)
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise CorruptDatabaseError(f"{where}: {group.name}/{name} is not valid JSON ({err})") from None


def _describe(obj) -> str:
    if isinstance(obj, h5py.Dataset):
        return f"dataset of shape {obj.shape} and dtype {obj.dtype}"
    return type(obj).__name__


def _read_array(group: h5py.Group, name: str, kind: str, where: str) -> np.ndarray:
    ds = group[name]
    if not isinstance(ds, h5py.Dataset):
        raise CorruptDatabaseError(f"{where}: {group.name}/{name} should be a dataset, got a group")
    want = {"f": np.dtype(np.float64), "i": np.dtype(np.int64), "b": np.dtype(np.bool_)}[kind]
    if ds.dtype != want:
        raise CorruptDatabaseError(f"{where}: {ds.name} should have dtype {want}, got {ds.dtype} (shape "
                                   f"{ds.shape})")
    return ds[()]


def _attr(group, name, where, types):
    if name not in group.attrs:
        raise CorruptDatabaseError(f"{where}: {group.name} is missing attribute {name!r}")
    v = group.attrs[name]
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, np.generic):
        v = v.item()
    if not isinstance(v, types) or isinstance(v, bool) and bool not in types:
        raise CorruptDatabaseError(f"{where}: {group.name} attribute {name!r} should be "
                                   f"{' or '.join(t.__name__ for t in types)}, got {v!r}")
    return v


# --------------------------------------------------------------------------- file


def init_file(f: h5py.File, *, scene, scene_toml, versions, ddenrich_version: str) -> None:
    """Write the root attributes, /meta and the empty /objects and /examples groups."""
    t = now()
    f.attrs["format"] = FORMAT
    f.attrs["schema_version"] = np.int64(SCHEMA_VERSION)
    f.attrs["ddenrich_version"] = ddenrich_version
    f.attrs["created"] = t
    f.attrs["modified"] = t
    f.attrs["generation"] = np.int64(0)
    meta = f.create_group("meta")
    write_text(meta, "scene", dumps(scene))
    write_text(meta, "scene_toml", scene_toml or "")
    write_text(meta, "versions", dumps(versions))
    f.create_group("objects")
    f.create_group("examples")


def check_root(f: h5py.File, where: str) -> None:
    """Check the groups and metadata every version-1 file has (raises CorruptDatabaseError)."""
    for name in ("meta", "objects", "examples"):
        if name not in f or not isinstance(f[name], h5py.Group):
            raise CorruptDatabaseError(f"{where}: missing group /{name} (the file is damaged or incomplete)")
    for name in ("ddenrich_version", "created", "modified"):
        _attr(f, name, where, (str,))
    _attr(f, "generation", where, (int,))
    scene = read_json(f["meta"], "scene", where)
    if scene is not None and not isinstance(scene, dict):
        raise CorruptDatabaseError(f"{where}: /meta/scene should hold a JSON object or null, got "
                                   f"{type(scene).__name__}")
    read_text(f["meta"], "scene_toml", where)
    versions = read_json(f["meta"], "versions", where)
    if not isinstance(versions, dict):
        raise CorruptDatabaseError(f"{where}: /meta/versions should hold a JSON object, got "
                                   f"{type(versions).__name__}")
    if "model" in f and not isinstance(f["model"], h5py.Group):
        raise CorruptDatabaseError(f"{where}: /model should be a group")


# --------------------------------------------------------------------------- objects


def write_object(objects: h5py.Group, rec: ObjectRecord) -> None:
    g = objects.create_group(rec.name)
    for name in _OBJECT_ARRAYS:
        value = getattr(rec, name)
        if value is not None:
            g.create_dataset(name, data=value)
    write_text(g, "attrs", dumps(rec.attrs))


def read_object(g: h5py.Group, where: str) -> ObjectRecord:
    w = f"{where}: object {g.name}"
    fields = {}
    for name, (kind, required) in _OBJECT_ARRAYS.items():
        if name in g:
            fields[name] = _read_array(g, name, kind, where)
        elif required:
            raise CorruptDatabaseError(f"{w} is missing dataset {name!r}")
        else:
            fields[name] = None
    fields["attrs"] = read_json(g, "attrs", where)
    try:
        return ObjectRecord(name=g.name.rsplit("/", 1)[-1], **fields)
    except RecordError as err:
        raise CorruptDatabaseError(f"{where}: stored {err}") from None


# --------------------------------------------------------------------------- examples


def write_example(examples: h5py.Group, ex: Example) -> None:
    g = examples.create_group(group_name(ex.key))
    for name in _EXAMPLE_STR_ATTRS:
        g.attrs[name] = getattr(ex, name)
    g.attrs["h"] = np.float64(ex.h)
    g.attrs["site_order"] = np.int64(ex.site_order)
    g.attrs["deformation_order"] = np.int64(ex.deformation_order)
    if ex.stamp_radius is not None:
        g.attrs["stamp_radius"] = np.float64(ex.stamp_radius)
    g.attrs["written"] = now()
    for i, name in enumerate(_EXAMPLE_ARRAYS):
        value = getattr(ex, name)
        if value is not None:
            g.create_dataset(name, data=value)
        if i == 3:
            _faults.point("writing")
    for name in _EXAMPLE_JSON:
        write_text(g, name, dumps(getattr(ex, name)))


def example_summary(g: h5py.Group, where: str) -> tuple[str, str, str, str, str]:
    """(key, status, pattern, object, provenance) from an example group's attributes."""
    attrs = _AttrView(g, dict(g.attrs.items()))
    return tuple(_attr(attrs, n, where, (str,)) for n in ("key", "status", "pattern", "object", "provenance"))


def read_example(g: h5py.Group, where: str) -> Example:
    attrs = _AttrView(g, dict(g.attrs.items()))
    key = _attr(attrs, "key", where, (str,))
    w = f"{where}: example {key!r} ({g.name})"
    if group_name(key) != g.name.rsplit("/", 1)[-1]:
        raise CorruptDatabaseError(f"{w}: the group name does not match the key (expected "
                                   f"{group_name(key)!r})")
    fields = {n: _attr(attrs, n, where, (str,)) for n in _EXAMPLE_STR_ATTRS}
    fields["h"] = _attr(attrs, "h", where, (float,))
    fields["site_order"] = _attr(attrs, "site_order", where, (int,))
    fields["deformation_order"] = _attr(attrs, "deformation_order", where, (int,))
    fields["stamp_radius"] = (_attr(attrs, "stamp_radius", where, (float,)) if "stamp_radius" in attrs.attrs
                              else None)
    members = set(g.keys())
    for name, (kind, required) in _EXAMPLE_ARRAYS.items():
        if name in members:
            fields[name] = _read_array(g, name, kind, w)
        elif required:
            raise CorruptDatabaseError(f"{w} is missing dataset {name!r}")
        else:
            fields[name] = None
    for name in _EXAMPLE_JSON:
        fields[name] = read_json(g, name, w)
    try:
        return Example(**fields)
    except RecordError as err:
        raise CorruptDatabaseError(f"{where}: stored {err}") from None


class _AttrView:
    """A group's attributes read once (h5py reads each access from the file)."""

    def __init__(self, group, attrs: dict):
        self.name = group.name
        self.attrs = attrs


# --------------------------------------------------------------------------- model


def check_model_arrays(arrays, where: str) -> dict[str, np.ndarray]:
    if not isinstance(arrays, dict):
        raise RecordError(f"{where}: expected a dict of named arrays, got {type(arrays).__name__}")
    out = {}
    for name, value in arrays.items():
        if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
            raise RecordError(f"{where}: expected array names without '/', got {name!r}")
        a = np.asarray(value)
        if a.dtype.kind not in "biuf":
            raise RecordError(f"{where}[{name!r}]: expected a numeric or bool array, got dtype {a.dtype}")
        out[name] = a
    return out


def write_model(f: h5py.File, arrays: dict, attrs: dict, digest: str, n_examples: int) -> None:
    g = f.create_group("model")
    g.attrs["written"] = now()
    g.attrs["examples_digest"] = digest
    g.attrs["n_examples"] = np.int64(n_examples)
    a = g.create_group("arrays")
    for name, value in arrays.items():
        a.create_dataset(name, data=value)
    write_text(g, "attrs", dumps(attrs))


def read_model(g: h5py.Group, where: str):
    if "arrays" not in g or not isinstance(g["arrays"], h5py.Group):
        raise CorruptDatabaseError(f"{where}: /model is missing group 'arrays'")
    arrays = {}
    for name, ds in g["arrays"].items():
        if not isinstance(ds, h5py.Dataset) or ds.dtype.kind not in "biuf":
            raise CorruptDatabaseError(f"{where}: /model/arrays/{name} should be a numeric dataset, got "
                                       f"{_describe(ds)}")
        arrays[name] = ds[()]
    attrs = read_json(g, "attrs", where)
    if not isinstance(attrs, dict):
        raise CorruptDatabaseError(f"{where}: /model/attrs should hold a JSON object, got "
                                   f"{type(attrs).__name__}")
    return arrays, attrs
