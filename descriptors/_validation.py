"""The input checks of ddenrich, and the descriptor package's warning classes.

The one validation module: the descriptor functions use it, and ``ddenrich.database`` and
``ddenrich.runtime`` import it (descriptors is the bottom layer). Every check takes the
value first, then the name its messages use, then what is expected::

    as_real_array(value, name, shape)        as_positive_float(value, name)
    as_index_array(value, name, shape)       as_integer(value, name, minimum=0)
    as_bool_array(value, name, shape)        as_choice(value, name, choices)
    as_points(value, name)                   as_frames(value, name, batch)

and every message names the argument, what was expected and what was given
(docs/INTERFACES.md conventions): ``"points: expected an array of shape (N, 3), got shape
(5, 2)"``. A value of the wrong kind (a string, a complex or bool array where numbers
belong) raises ``type_error`` (TypeError), a wrong value ``error`` (ValueError); the
database passes its ``RecordError`` for both.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

__all__ = [
    "DescriptorWarning",
    "UnderResolvedWindowWarning",
    "DegenerateWindowWarning",
    "InvertedDeformationWarning",
    "as_real_array",
    "check_shape",
    "shape_text",
    "as_index_array",
    "as_bool_array",
    "as_positive_float",
    "as_integer",
    "as_choice",
    "as_points",
    "as_vectors",
    "as_weights",
    "as_window_scale",
    "as_frames",
]


class DescriptorWarning(UserWarning):
    """Base class of the warnings raised by ``ddenrich.descriptors``."""


class UnderResolvedWindowWarning(DescriptorWarning):
    """The window scale ``h`` is smaller than the local point spacing.

    The quadrature of the Gaussian window then sees only a handful of points and the
    moments are dominated by the discretisation (e.g. rho_0 far from the share of the
    window inside the object). Refine the quadrature or enlarge ``h``.
    """


class DegenerateWindowWarning(DescriptorWarning):
    """The moving-least-squares fit of the deformation descriptor is under-determined.

    Fewer than four points, or collinear / coplanar points, in the window: the
    gradient is then the minimum-norm least-squares solution (no gradient along the
    unsampled directions); with no point at all, ``F = I``, ``t = 0`` and ``mu = 0``.
    """


class InvertedDeformationWarning(DescriptorWarning):
    """The fitted deformation gradient has ``det F <= 0`` (an inverted element state).

    The rotation of the polar decomposition is still a proper rotation (det R = +1);
    the descriptor reports ``inverted=True`` and ``det_F``.
    """


_REAL_KINDS = "fiu"  # float, signed and unsigned integer; bool, complex, str, object rejected


def as_real_array(value, name: str, shape: tuple, *, dtype=np.float64, finite: bool = True,
                  nonempty: bool = False, error: type = ValueError,
                  type_error: type = TypeError) -> np.ndarray:
    """``value`` as a C-contiguous real array of the given shape, or a clear error.

    Parameters
    ----------
    value : array_like
        The argument to check.
    name : str
        The argument's name, used in the messages.
    shape : tuple of (int or None or str)
        Expected shape; ``None`` matches any length, a string names a length that must be
        equal wherever the same string occurs (``("K", 3)``). A leading ``...`` allows any
        number of leading axes.
    dtype : numpy dtype, default float64
        The dtype of the returned array (inputs of any real dtype are converted).
    finite : bool, default True
        Reject NaN and infinities.
    nonempty : bool, default False
        ``None`` and named lengths must be at least 1.
    error, type_error : exception classes, default ValueError and TypeError
        Raised for a wrong shape or value, and for a value that is not a real numeric array.

    Returns
    -------
    ndarray of ``dtype``
        ``value`` itself when it already is one (no copy).
    """
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as err:  # ragged nested lists
        raise type_error(f"{name}: expected a real numeric array, got {type(value).__name__} "
                         f"({err})") from None
    if arr.dtype.kind not in _REAL_KINDS:
        raise type_error(f"{name}: expected a real numeric array, got dtype {arr.dtype} "
                         f"({type(value).__name__})")
    check_shape(arr.shape, shape, name, nonempty=nonempty, error=error)
    if arr.dtype != dtype or not arr.flags.c_contiguous:
        arr = np.ascontiguousarray(arr, dtype=dtype)
    if finite and not np.isfinite(arr).all():
        bad = ~np.isfinite(arr)
        n = int(bad.sum())
        first = ", ".join(str(int(i)) for i in np.argwhere(bad)[0])
        raise error(f"{name}: expected finite values, got {n} NaN or infinite entr{'y' if n == 1 else 'ies'} "
                    f"(first {arr[bad][0]} at {name}[{first}])")
    return arr


def shape_text(shape: tuple) -> str:
    """``(N, 3)``: a shape spec as the messages write it (None as N, ``...`` for leading axes)."""
    spec = ", ".join("..." if s is Ellipsis else ("N" if s is None else str(s)) for s in shape)
    return f"({spec}{',' if len(shape) == 1 else ''})"


def check_shape(got: tuple, shape: tuple, name: str, *, nonempty: bool = False,
                error: type = ValueError) -> None:
    """Raise ``error`` unless ``got`` matches the spec ``shape`` (see :func:`as_real_array`)."""
    lead = len(shape) > 0 and shape[0] is Ellipsis
    want = shape[1:] if lead else shape
    ok = len(got) >= len(want) if lead else len(got) == len(want)
    tail = got[len(got) - len(want):] if ok else ()
    sizes: dict[str, int] = {}
    empty = False
    if ok:
        for g, w in zip(tail, want):
            if w is None or isinstance(w, str):
                empty = empty or g < 1
                if isinstance(w, str) and sizes.setdefault(w, g) != g:
                    ok = False
            elif g != w:
                ok = False
    if not ok or (nonempty and empty):
        raise error(f"{name}: expected an array of shape {shape_text(shape)}"
                    f"{' with no empty axis' if ok else ''}, got shape {got}")


def as_index_array(value, name: str, shape: tuple, *, low: int | None = None, high: int | None = None,
                   nonempty: bool = False, error: type = ValueError,
                   type_error: type = TypeError) -> np.ndarray:
    """``value`` as an int64 array of ``shape`` with every entry in ``[low, high)``.

    An empty float array (``[]``) counts as integer; other non-integer dtypes raise
    ``type_error``. Returns ``value`` itself when it already is a C-contiguous int64 array.
    """
    a = np.asarray(value)
    if a.size == 0 and a.dtype.kind == "f":
        a = a.astype(np.int64)
    if a.dtype.kind not in "iu":
        raise type_error(f"{name}: expected an integer array of shape {shape_text(shape)}, got dtype "
                         f"{a.dtype}")
    check_shape(a.shape, shape, name, nonempty=nonempty, error=error)
    a = np.ascontiguousarray(a, dtype=np.int64)
    if a.size:
        if low is not None and a.min() < low:
            raise error(f"{name}: expected indices >= {low}, got {int(a.min())}")
        if high is not None and a.max() >= high:
            raise error(f"{name}: expected indices < {high}, got {int(a.max())}")
    return a


def as_bool_array(value, name: str, shape: tuple, *, nonempty: bool = False, error: type = ValueError,
                  type_error: type = TypeError) -> np.ndarray:
    """``value`` as a bool array of ``shape`` (no other dtype is converted)."""
    a = np.asarray(value)
    if a.dtype != np.bool_:
        raise type_error(f"{name}: expected a bool array, got dtype {a.dtype} (of shape {shape_text(shape)} "
                         "wanted)")
    check_shape(a.shape, shape, name, nonempty=nonempty, error=error)
    return a


def as_positive_float(value, name: str, *, allow_zero: bool = False, allow_inf: bool = False,
                      error: type = ValueError, type_error: type = TypeError) -> float:
    """A float > 0 (>= 0 with ``allow_zero``; +inf allowed with ``allow_inf``), or a clear error.

    Accepts Python and numpy real scalars and 0-d arrays; bool is not a number here.
    """
    if type(value) is float and 0.0 < value < math.inf:  # the common case, without the generic checks
        return value
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.ndarray)):
        raise type_error(f"{name}: expected a real number, got {value!r} ({type(value).__name__})")
    if isinstance(value, np.ndarray):
        if value.ndim != 0 or value.dtype.kind not in _REAL_KINDS:
            raise type_error(f"{name}: expected a real number, got an array of shape {value.shape} "
                             f"and dtype {value.dtype}")
    v = float(value)
    if math.isnan(v) or v < 0 or (v == 0 and not allow_zero) or (math.isinf(v) and not allow_inf):
        bound = ">= 0" if allow_zero else "> 0"
        raise error(f"{name}: expected {'a number' if allow_inf else 'a finite number'} {bound}, got "
                    f"{value!r}")
    return v


def as_integer(value, name: str, *, minimum: int = 0, error: type = ValueError,
               type_error: type = TypeError) -> int:
    """``value`` as an int >= ``minimum`` (bool is not an integer here)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise type_error(f"{name}: expected an integer >= {minimum}, got {value!r}")
    val = int(value)
    if val < minimum:
        raise error(f"{name}: expected an integer >= {minimum}, got {val}")
    return val


def as_choice(value, name: str, choices: tuple, *, error: type = ValueError):
    """``value`` if it is one of ``choices``; else raise listing them."""
    if value not in choices:
        raise error(f"{name}: expected one of {', '.join(map(repr, choices))}, got {value!r}")
    return value


# -- the descriptors' own shapes ---------------------------------------------------------


def as_points(value, name: str, *, allow_single: bool = False) -> np.ndarray:
    """``value`` as a finite float64 array of shape (M, 3) (or (3,) with ``allow_single``)."""
    arr = as_real_array(value, name, (...,), finite=False)
    if not (allow_single and arr.shape == (3,)) and (arr.ndim != 2 or arr.shape[1] != 3):
        expected = "(3,) or (K, 3)" if allow_single else "(N, 3)"
        raise ValueError(f"{name}: expected an array of shape {expected}, got shape {arr.shape}")
    return _finite(arr, name)


def as_vectors(value, name: str, count: int) -> np.ndarray:
    """``value`` as a finite float64 array of shape (count, 3) (one vector per point)."""
    return as_real_array(value, name, (count, 3))


def as_weights(value, name: str, count: int, *, default: float | None = None) -> np.ndarray:
    """Non-negative finite per-point values of shape (count,); a scalar is broadcast, None
    gives ``default`` everywhere (a TypeError without one)."""
    if value is None:
        if default is None:
            raise TypeError(f"{name}: expected an array of shape ({count},), got None")
        return np.full(count, float(default))
    arr = as_real_array(value, name, (...,))
    if arr.ndim == 0:
        arr = np.full(count, float(arr))
    check_shape(arr.shape, (count,), name)
    if np.any(arr < 0):
        first = int(np.flatnonzero(arr < 0)[0])
        raise ValueError(f"{name}: expected values >= 0, got {name}[{first}] = {arr[first]!r}")
    return arr


def as_window_scale(value) -> float:
    """The window scale h: positive, finite, and with h**3 and h**-3 representable."""
    h = as_positive_float(value, "h")
    if not 1e-100 <= h <= 1e100:
        raise ValueError(f"h: expected a value in [1e-100, 1e100] (so that h**3 and h**-3 fit in float64), "
                         f"got {h!r} (rescale the lengths)")
    return h


def as_frames(value, name: str, batch: tuple[int, ...]) -> np.ndarray:
    """Orthonormal bases (columns) of shape (3, 3) or batch + (3, 3)."""
    arr = as_real_array(value, name, (...,), finite=False)
    if arr.shape != (3, 3) and arr.shape != tuple(batch) + (3, 3):
        raise ValueError(f"{name}: expected an array of shape (3, 3) or {tuple(batch) + (3, 3)}, got shape "
                         f"{arr.shape}")
    _finite(arr, name)
    gram = np.swapaxes(arr, -1, -2) @ arr
    if not np.allclose(gram, np.eye(3), atol=1e-8):
        err = float(np.max(np.abs(gram - np.eye(3))))
        raise ValueError(f"{name}: expected orthonormal columns (B^T B = I), got max |B^T B - I| = {err:.3g}")
    return arr


def _finite(arr: np.ndarray, name: str) -> np.ndarray:
    if not np.isfinite(arr).all():
        as_real_array(arr, name, (...,))  # raises, naming the first bad entry
    return arr
