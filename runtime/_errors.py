"""The exceptions of :mod:`ddenrich.runtime` and the input checks every public function uses.

Every error subclasses a builtin (``ValueError`` or ``TypeError``) and its message names the
argument, what was expected and what was given, so a simulator author can fix the call
without reading the source.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "NotFittedError",
    "EmptyExampleSetError",
    "SingularKernelError",
    "StaleModelError",
    "ContactError",
    "LegacyModelWarning",
    "as_real_array",
    "as_positive_float",
]


class NotFittedError(ValueError, AttributeError):
    """A fitted attribute or a fitted model was asked for before ``fit`` (or ``ddenrich fit``)."""


class EmptyExampleSetError(ValueError):
    """Fitting was asked for without enough usable examples (status "ok" with a stamp)."""


class SingularKernelError(ValueError):
    """``Phi + lambda I`` is singular (duplicate examples with ``regularization = 0``)."""


class StaleModelError(ValueError):
    """The database's examples changed after the model was fitted; rerun ``ddenrich fit``."""


class ContactError(ValueError):
    """A contact point that is not on (or near) the bound surface."""


class LegacyModelWarning(UserWarning):
    """A stored model of format 1: folded with eq. (15) as printed and without the stability
    guard (its coefficients may be unbounded); it still works, but refit it (``ddenrich fit``)."""


_REAL_KINDS = "fiu"  # float, signed and unsigned integer; bool, complex, str, object rejected


def as_real_array(value, name: str, shape: tuple, *, dtype=np.float64, finite: bool = True) -> np.ndarray:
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

    Returns
    -------
    ndarray of ``dtype``

    Raises
    ------
    TypeError
        Not a real numeric array (bool, complex, strings, objects).
    ValueError
        Wrong shape, or non-finite values when ``finite``.
    """
    arr = np.asarray(value)
    if arr.dtype.kind not in _REAL_KINDS:
        raise TypeError(f"{name}: expected a real numeric array, got dtype {arr.dtype} ({type(value).__name__})")
    _check_shape(arr.shape, shape, name)
    if arr.dtype != dtype or not arr.flags.c_contiguous:
        arr = np.ascontiguousarray(arr, dtype=dtype)
    if finite and not np.isfinite(arr).all():
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise ValueError(f"{name}: expected finite values, got {bad} NaN or infinite entr{'y' if bad == 1 else 'ies'}")
    return arr


def _check_shape(got: tuple, shape: tuple, name: str) -> None:
    lead = len(shape) > 0 and shape[0] is Ellipsis
    want = shape[1:] if lead else shape
    ok = len(got) >= len(want) if lead else len(got) == len(want)
    tail = got[len(got) - len(want):] if ok else ()
    sizes: dict[str, int] = {}
    if ok:
        for g, w in zip(tail, want):
            if w is None:
                continue
            if isinstance(w, str):
                if sizes.setdefault(w, g) != g:
                    ok = False
            elif g != w:
                ok = False
    if not ok:
        spec = ", ".join("..." if s is Ellipsis else ("N" if s is None else str(s)) for s in shape)
        raise ValueError(f"{name}: expected an array of shape ({spec}{',' if len(shape) == 1 else ''}), got shape {got}")


def as_positive_float(value, name: str, *, allow_zero: bool = False) -> float:
    """A finite float > 0 (>= 0 with ``allow_zero``), or a clear error."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name}: expected a real number, got {value!r} ({type(value).__name__})")
    v = float(value)
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name}: expected a finite number {'>=' if allow_zero else '>'} 0, got {value!r}")
    return v
