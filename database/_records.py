"""The records a database stores: :class:`Example` and :class:`ObjectRecord`.

Both are frozen dataclasses that validate and normalise their fields at construction:
arrays become read-only float64 (or int64, bool) copies of the documented shapes, dicts
are normalised through JSON (so a record compares equal to the one read back), and a bad
field raises :class:`~ddenrich.database.RecordError` naming the record and the field. A
database therefore never stores, and never returns, an invalid record.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ddenrich.descriptors import (
    FRAME_RULES,
    as_bool_array,
    as_choice,
    as_index_array,
    as_integer,
    as_positive_float,
    as_real_array,
    deformation_length,
    site_length,
)

from ._errors import RecordError

__all__ = [
    "Example",
    "ObjectRecord",
    "STATUSES",
    "PROVENANCES",
    "site_vector_length",
    "deformation_vector_length",
]

#: Values of :attr:`Example.status`.
STATUSES = ("ok", "failed")
#: Values of :attr:`Example.provenance`.
PROVENANCES = ("solved", "imported")
#: Values of :attr:`Example.frame_rule` (which rule of docs/METHOD.md §5 chose ``b_x``): the
#: descriptors' ``FRAME_RULES``, imported from there.

#: Tolerance of the frame checks (orthonormality, b_z = normal, unit normal).
FRAME_TOL = 1e-6
_MAX_KEY = 1024
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


#: D_rho = sum_{n=0..order} 3**n and D_u = sum_{n=1..order} 3**(n+1), the lengths of the
#: flat descriptor vectors: the descriptors' ``site_length`` and ``deformation_length``.
site_vector_length = site_length
deformation_vector_length = deformation_length


# --------------------------------------------------------------------------- JSON


def to_jsonable(value: Any, where: str, *, allow_nan: bool) -> Any:
    """Convert ``value`` to plain JSON types (numpy scalars and arrays included).

    Raises RecordError naming ``where`` for a value JSON cannot hold (a set, an object),
    a non-string dict key, or (unless ``allow_nan``) a NaN or infinite float.
    """
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise RecordError(f"{where}: expected string keys, got key {k!r} of type {type(k).__name__}")
            out[k] = to_jsonable(v, f"{where}[{k!r}]", allow_nan=allow_nan)
        return out
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v, f"{where}[{i}]", allow_nan=allow_nan) for i, v in enumerate(value)]
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biuf":
            raise RecordError(f"{where}: expected a numeric array, got dtype {value.dtype}")
        return to_jsonable(value.tolist(), where, allow_nan=allow_nan)
    if isinstance(value, np.generic):
        value = value.item()
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        if not allow_nan and not math.isfinite(value):
            raise RecordError(f"{where}: expected a finite number, got {value}")
        return float(value)
    raise RecordError(f"{where}: expected JSON-able values (dict, list, str, number, bool, None), "
                      f"got {type(value).__name__}")


def dumps(value: Any) -> str:
    """Canonical JSON text (sorted keys; NaN/Infinity written as Python's json does)."""
    return json.dumps(value, sort_keys=True, allow_nan=True, separators=(",", ":"))


def json_dict(value: Any, where: str, *, allow_nan: bool) -> dict:
    """Normalise a dict field: JSON round trip, so it equals what a database returns."""
    if value is None:
        value = {}
    if not isinstance(value, dict):
        raise RecordError(f"{where}: expected a dict, got {type(value).__name__}")
    return json.loads(dumps(to_jsonable(value, where, allow_nan=allow_nan)))


# --------------------------------------------------------------------------- arrays


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


# The checks are ddenrich.descriptors._validation's, raising RecordError; a None length in a
# shape is any length >= 1 (a record never holds an empty array).


def float_array(value, where: str, shape: tuple, *, finite: bool = True) -> np.ndarray:
    """A read-only float64 copy of ``value`` with ``shape`` (None entries: any size >= 1)."""
    a = as_real_array(value, where, shape, finite=finite, nonempty=True, error=RecordError,
                      type_error=RecordError)
    return _readonly(np.array(a, copy=True))


def int_array(value, where: str, shape: tuple, *, low: int | None = None,
              high: int | None = None) -> np.ndarray:
    """A read-only int64 copy of an integer array of ``shape`` with values in [low, high)."""
    a = as_index_array(value, where, shape, low=low, high=high, nonempty=True, error=RecordError,
                       type_error=RecordError)
    return _readonly(np.array(a, copy=True))


def bool_array(value, where: str, shape: tuple) -> np.ndarray:
    """A read-only copy of a bool array of ``shape``."""
    a = as_bool_array(value, where, shape, nonempty=True, error=RecordError, type_error=RecordError)
    return _readonly(np.array(a, copy=True))


def _finite_positive(value, where: str) -> float:
    return as_positive_float(value, where, error=RecordError, type_error=RecordError)


def _int(value, where: str, low: int) -> int:
    return as_integer(value, where, minimum=low, error=RecordError, type_error=RecordError)


def _name(value, where: str, *, slash_ok: bool) -> str:
    if not isinstance(value, str) or not value or value != value.strip():
        raise RecordError(f"{where}: expected a non-empty string without surrounding spaces, got {value!r}")
    if _CONTROL.search(value):
        raise RecordError(f"{where}: expected printable characters, got {value!r}")
    if len(value) > _MAX_KEY:
        raise RecordError(f"{where}: expected at most {_MAX_KEY} characters, got {len(value)}")
    if not slash_ok and ("/" in value or value in (".", "..")):
        raise RecordError(f"{where}: expected a name without '/' (and not '.' or '..'), got {value!r}")
    return value


def _choice(value, where: str, choices: tuple) -> str:
    return as_choice(value, where, choices, error=RecordError)


def _arrays_equal(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return a.shape == b.shape and a.dtype == b.dtype and bool(np.array_equal(a, b))


def _records_equal(a, b) -> bool:
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not _arrays_equal(x, y):
                return False
        elif isinstance(x, dict) or isinstance(y, dict):
            if not (isinstance(x, dict) and isinstance(y, dict) and dumps(x) == dumps(y)):
                return False
        elif x != y:
            return False
    return True


def differing_fields(a, b) -> list[str]:
    """Names of the fields in which two records of the same class differ."""
    out = []
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            same = _arrays_equal(x, y)
        elif isinstance(x, dict) or isinstance(y, dict):
            same = isinstance(x, dict) and isinstance(y, dict) and dumps(x) == dumps(y)
        else:
            same = x == y
        if not same:
            out.append(f.name)
    return out


def _set(obj, name, value):
    object.__setattr__(obj, name, value)


# --------------------------------------------------------------------------- Example


@dataclass(frozen=True, kw_only=True, eq=False)
class Example:
    """One acquired example: where and how the object was touched, and the detail it showed.

    All vectors are written in the example's own stamping frame ``frame`` (docs/METHOD.md §5);
    the stamp holds the detail displacement's frame components ``B^T d`` on the shared grid
    (docs/INTERFACES.md, "Stamps"). Lengths are in the scene's units.

    Parameters
    ----------
    key : str
        Deterministic identifier, unique in a database, e.g. ``"pillow/site02/press/d0.0100"``.
    object : str
        Name of the :class:`ObjectRecord` the example was acquired on.
    pattern : str
        Interaction pattern (``"press"``, ``"shear"``, ...).
    params : dict
        The pattern's parameters and this step's load (JSON-able; finite numbers only).
    contact_point : array_like of shape (3,)
        Rest position of the contact on the surface.
    normal : array_like of shape (3,)
        Outward unit surface normal at the contact (``frame[:, 2]``).
    frame : array_like of shape (3, 3)
        Columns ``[b_x, b_y, b_z]``: orthonormal, right-handed, ``b_z = normal``.
    frame_rule : {"site", "deformation", "reference"}
        Which rule chose ``b_x``.
    site : array_like of shape (D_rho,)
        Flat site descriptor in ``frame``, ``D_rho = sum_{n=0..site_order} 3**n``.
    deformation : array_like of shape (D_u,) or None
        Flat deformation descriptor in ``frame``, ``D_u = sum_{n=1..deformation_order} 3**(n+1)``;
        None only for a failed example.
    h : float
        Window scale of both descriptors (> 0).
    site_order, deformation_order : int
        Orders N_rho >= 0 and N_u >= 1.
    stamp : array_like of shape (G, G, 3) or None
        Detail displacement in frame components; 0 where ``mask`` is false. None only for a
        failed example.
    mask : array_like of bool, shape (G, G), or None
        Coverage mask of the stamp; given exactly when ``stamp`` is.
    stamp_radius : float or None
        Half-width R of the stamp's grid; given exactly when ``stamp`` is.
    solver : dict
        Solver statistics (JSON-able; NaN allowed). Conventional keys in docs/DATABASE.md.
    status : {"ok", "failed"}
    diagnostics : dict
        Why a failed example failed (JSON-able; NaN allowed), or notes.
    provenance : {"solved", "imported"}
    attrs : dict
        Anything else (JSON-able).

    Raises
    ------
    RecordError
        A field has the wrong type, shape or value (NaN in a descriptor, a non-orthonormal
        frame, ...). The message names the key and the field.
    """

    key: str
    object: str
    pattern: str
    params: dict
    contact_point: np.ndarray
    normal: np.ndarray
    frame: np.ndarray
    frame_rule: str
    site: np.ndarray
    deformation: np.ndarray | None
    h: float
    site_order: int
    deformation_order: int
    stamp: np.ndarray | None = None
    mask: np.ndarray | None = None
    stamp_radius: float | None = None
    solver: dict = field(default_factory=dict)
    status: str = "ok"
    diagnostics: dict = field(default_factory=dict)
    provenance: str = "solved"
    attrs: dict = field(default_factory=dict)

    def __post_init__(self):
        key = _name(self.key, "Example.key", slash_ok=True)
        w = f"example {key!r}: "
        _set(self, "object", _name(self.object, w + "object", slash_ok=False))
        _set(self, "pattern", _name(self.pattern, w + "pattern", slash_ok=False))
        _set(self, "status", _choice(self.status, w + "status", STATUSES))
        _set(self, "provenance", _choice(self.provenance, w + "provenance", PROVENANCES))
        _set(self, "frame_rule", _choice(self.frame_rule, w + "frame_rule", FRAME_RULES))
        _set(self, "params", json_dict(self.params, w + "params", allow_nan=False))
        _set(self, "solver", json_dict(self.solver, w + "solver", allow_nan=True))
        _set(self, "diagnostics", json_dict(self.diagnostics, w + "diagnostics", allow_nan=True))
        _set(self, "attrs", json_dict(self.attrs, w + "attrs", allow_nan=True))
        _set(self, "h", _finite_positive(self.h, w + "h"))
        _set(self, "site_order", _int(self.site_order, w + "site_order", 0))
        _set(self, "deformation_order", _int(self.deformation_order, w + "deformation_order", 1))

        cp = float_array(self.contact_point, w + "contact_point", (3,))
        n = float_array(self.normal, w + "normal", (3,))
        if abs(np.linalg.norm(n) - 1.0) > FRAME_TOL:
            raise RecordError(f"{w}normal: expected a unit vector, got length {np.linalg.norm(n):.9g}")
        B = float_array(self.frame, w + "frame", (3, 3))
        err = np.abs(B.T @ B - np.eye(3)).max()
        if err > FRAME_TOL:
            raise RecordError(f"{w}frame: expected orthonormal columns, got |B^T B - I| = {err:.3g}")
        if np.linalg.det(B) < 0:
            raise RecordError(f"{w}frame: expected a right-handed frame (det +1), got det "
                              f"{np.linalg.det(B):.6g}")
        if float(B[:, 2] @ n) < 1.0 - FRAME_TOL:
            raise RecordError(f"{w}frame: expected b_z = frame[:, 2] equal to the normal, got b_z . normal = "
                              f"{float(B[:, 2] @ n):.9g}")
        _set(self, "contact_point", cp)
        _set(self, "normal", n)
        _set(self, "frame", B)

        d_rho = site_vector_length(self.site_order)
        _set(self, "site", float_array(self.site, w + "site", (d_rho,)))
        d_u = deformation_vector_length(self.deformation_order)
        if self.deformation is None:
            if self.status == "ok":
                raise RecordError(f"{w}deformation: expected a vector of shape ({d_u},) for an 'ok' example, "
                                  "got None")
        else:
            _set(self, "deformation", float_array(self.deformation, w + "deformation", (d_u,)))

        if self.stamp is None:
            if self.status == "ok":
                raise RecordError(f"{w}stamp: expected an array of shape (G, G, 3) for an 'ok' example, got "
                                  "None")
            if self.mask is not None or self.stamp_radius is not None:
                raise RecordError(f"{w}mask/stamp_radius: expected None without a stamp, got "
                                  f"mask={'array' if self.mask is not None else None}, "
                                  f"stamp_radius={self.stamp_radius!r}")
        else:
            stamp = float_array(self.stamp, w + "stamp", (None, None, 3))
            G = stamp.shape[0]
            if stamp.shape[1] != G or G < 2:
                raise RecordError(f"{w}stamp: expected an array of shape (G, G, 3) with G >= 2, got shape "
                                  f"{stamp.shape}")
            if self.mask is None:
                raise RecordError(f"{w}mask: expected a bool array of shape ({G}, {G}) with the stamp, got "
                                  "None")
            mask = bool_array(self.mask, w + "mask", (G, G))
            leak = int(np.count_nonzero(np.any(stamp[~mask] != 0.0, axis=-1)))
            if leak:
                raise RecordError(f"{w}stamp: expected 0 where mask is false, got nonzero values at {leak} "
                                  "such grid nodes")
            _set(self, "stamp", stamp)
            _set(self, "mask", mask)
            _set(self, "stamp_radius", _finite_positive(self.stamp_radius, w + "stamp_radius"))

    @property
    def resolution(self) -> int | None:
        """G, the stamp's grid size (None without a stamp)."""
        return None if self.stamp is None else int(self.stamp.shape[0])

    def __eq__(self, other):
        if not isinstance(other, Example):
            return NotImplemented
        return _records_equal(self, other)

    __hash__ = None

    def __repr__(self) -> str:
        g = f"stamp {self.resolution}x{self.resolution}" if self.stamp is not None else "no stamp"
        return (f"Example(key={self.key!r}, object={self.object!r}, pattern={self.pattern!r}, "
                f"status={self.status!r}, {g})")


# --------------------------------------------------------------------------- ObjectRecord


@dataclass(frozen=True, kw_only=True, eq=False)
class ObjectRecord:
    """One object of a scene in its rest configuration (quadrature points, surface, sites).

    Parameters
    ----------
    name : str
        Unique name in the database (no ``/``).
    points : array_like of shape (M, 3)
        Quadrature points X_m (docs/METHOD.md §2).
    volumes : array_like of shape (M,)
        Quadrature volumes V_m >= 0.
    density : array_like of shape (M,)
        Density rho_m (1 by default in the method).
    surface_points : array_like of shape (S, 3)
        Rest positions of the surface vertices.
    surface_triangles : array_like of int, shape (T, 3)
        Outward-oriented triangles, indices into 0..S-1.
    surface_normals : array_like of shape (S, 3)
        Area-weighted outward unit vertex normals.
    surface_vertices : array_like of int, shape (S,)
        Index of each surface vertex into ``points`` (0..M-1).
    site_vectors : array_like of shape (S, D_rho) or None
        Flat site descriptors of the surface vertices (world frame unless ``attrs`` says).
    site_frames : array_like of shape (S, 3, 3) or None
        Stamping frames of the surface vertices.
    labels : array_like of int, shape (S,), or None
        Region label of each surface vertex (k-means), >= 0.
    acquisition_vertices : array_like of int, shape (k,), or None
        The acquisition points, as indices into the surface vertices 0..S-1.
    attrs : dict
        Anything else, JSON-able (mesh sizes, units, segmentation criterion, ...).

    Raises
    ------
    RecordError
        A field has the wrong type, shape or value; the message names the object and field.
    """

    name: str
    points: np.ndarray
    volumes: np.ndarray
    density: np.ndarray
    surface_points: np.ndarray
    surface_triangles: np.ndarray
    surface_normals: np.ndarray
    surface_vertices: np.ndarray
    site_vectors: np.ndarray | None = None
    site_frames: np.ndarray | None = None
    labels: np.ndarray | None = None
    acquisition_vertices: np.ndarray | None = None
    attrs: dict = field(default_factory=dict)

    def __post_init__(self):
        name = _name(self.name, "ObjectRecord.name", slash_ok=False)
        w = f"object {name!r}: "
        pts = float_array(self.points, w + "points", (None, 3))
        M = pts.shape[0]
        vol = float_array(self.volumes, w + "volumes", (M,))
        if vol.min() < 0:
            raise RecordError(f"{w}volumes: expected values >= 0, got minimum {vol.min():.6g}")
        _set(self, "points", pts)
        _set(self, "volumes", vol)
        _set(self, "density", float_array(self.density, w + "density", (M,)))
        sp = float_array(self.surface_points, w + "surface_points", (None, 3))
        S = sp.shape[0]
        _set(self, "surface_points", sp)
        _set(self, "surface_triangles", int_array(self.surface_triangles, w + "surface_triangles", (None, 3),
                                                  low=0, high=S))
        _set(self, "surface_normals", float_array(self.surface_normals, w + "surface_normals", (S, 3)))
        _set(self, "surface_vertices", int_array(self.surface_vertices, w + "surface_vertices", (S,), low=0,
                                                 high=M))
        if self.site_vectors is not None:
            _set(self, "site_vectors", float_array(self.site_vectors, w + "site_vectors", (S, None)))
        if self.site_frames is not None:
            _set(self, "site_frames", float_array(self.site_frames, w + "site_frames", (S, 3, 3)))
        if self.labels is not None:
            _set(self, "labels", int_array(self.labels, w + "labels", (S,), low=0))
        if self.acquisition_vertices is not None:
            a = np.asarray(self.acquisition_vertices)
            shape = (a.shape[0] if a.ndim == 1 else None,)
            _set(self, "acquisition_vertices", int_array(a, w + "acquisition_vertices", shape, low=0, high=S))
        _set(self, "attrs", json_dict(self.attrs, w + "attrs", allow_nan=True))

    @property
    def n_regions(self) -> int | None:
        """Number of distinct region labels (None before segmentation)."""
        return None if self.labels is None else int(np.unique(self.labels).size)

    def __eq__(self, other):
        if not isinstance(other, ObjectRecord):
            return NotImplemented
        return _records_equal(self, other)

    __hash__ = None

    def __repr__(self) -> str:
        return (f"ObjectRecord(name={self.name!r}, points={self.points.shape[0]}, "
                f"surface_points={self.surface_points.shape[0]}, "
                f"triangles={self.surface_triangles.shape[0]}, regions={self.n_regions})")
