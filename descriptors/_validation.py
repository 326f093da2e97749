"""Input checks shared by the descriptor functions, and the package's warning classes.

Every check names the argument, what was expected and what was given
(docs/INTERFACES.md conventions).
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


def as_points(name: str, value, *, allow_single: bool = False) -> np.ndarray:
    """Return ``value`` as a finite float64 array of shape (M, 3) (or (3,) if allowed)."""
    arr = _as_float_array(name, value)
    if allow_single and arr.shape == (3,):
        pass
    elif arr.ndim != 2 or arr.shape[1] != 3:
        expected = "(3,) or (K, 3)" if allow_single else "(M, 3)"
        raise ValueError(f"{name} must have shape {expected}; got shape {arr.shape}")
    _check_finite(name, arr)
    return arr


def as_vectors(name: str, value, count: int) -> np.ndarray:
    """Return ``value`` as a finite float64 array of shape (count, 3)."""
    arr = _as_float_array(name, value)
    if arr.shape != (count, 3):
        raise ValueError(f"{name} must have shape ({count}, 3) to match points; got shape {arr.shape}")
    _check_finite(name, arr)
    return arr


def as_weights(name: str, value, count: int, *, default: float | None = None) -> np.ndarray:
    """Return non-negative finite per-point values of shape (count,); scalars broadcast."""
    if value is None:
        if default is None:
            raise TypeError(f"{name} is required")
        return np.full(count, float(default))
    arr = _as_float_array(name, value)
    if arr.ndim == 0:
        arr = np.full(count, float(arr))
    if arr.shape != (count,):
        raise ValueError(f"{name} must have shape ({count},) to match points; got shape {arr.shape}")
    _check_finite(name, arr)
    if np.any(arr < 0):
        first = int(np.flatnonzero(arr < 0)[0])
        raise ValueError(
            f"{name} must be non-negative; got {name}[{first}] = {arr[first]!r}"
        )
    return arr


def as_positive_scalar(name: str, value, *, allow_inf: bool = False) -> float:
    """Return ``value`` as a positive float (finite unless ``allow_inf``)."""
    if type(value) is float and 0.0 < value < math.inf:  # the common case, without the generic checks
        return value
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.ndarray)):
        raise TypeError(f"{name} must be a positive real number; got {value!r}")
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 0:
        raise TypeError(f"{name} must be a scalar; got an array of shape {arr.shape}")
    val = float(arr)
    if np.isnan(val) or val <= 0 or (np.isinf(val) and not allow_inf):
        kind = "a positive number" if allow_inf else "a positive finite number"
        raise ValueError(f"{name} must be {kind}; got {value!r}")
    return val


def as_window_scale(value) -> float:
    """The window scale h: positive, finite, and with h**3 and h**-3 representable."""
    h = as_positive_scalar("h", value)
    if not 1e-100 <= h <= 1e100:
        raise ValueError(
            f"h must lie in [1e-100, 1e100] so that h**3 and h**-3 fit in float64; got {h!r} "
            "(rescale the lengths)"
        )
    return h


def as_order(name: str, value, *, minimum: int = 0) -> int:
    """Return ``value`` as an int >= ``minimum``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer >= {minimum}; got {value!r}")
    val = int(value)
    if val < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}; got {val}")
    return val


def as_choice(name: str, value, choices: tuple[str, ...]) -> str:
    """Return ``value`` if it is one of ``choices``; else raise listing them."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, choices))}; got {value!r}")
    return value


def as_frames(name: str, value, batch: tuple[int, ...]) -> np.ndarray:
    """Return orthonormal bases (columns) of shape (3, 3) or batch + (3, 3)."""
    arr = _as_float_array(name, value)
    if arr.shape != (3, 3) and arr.shape != tuple(batch) + (3, 3):
        raise ValueError(
            f"{name} must have shape (3, 3) or {tuple(batch) + (3, 3)}; got shape {arr.shape}"
        )
    _check_finite(name, arr)
    gram = np.swapaxes(arr, -1, -2) @ arr
    if not np.allclose(gram, np.eye(3), atol=1e-8):
        err = float(np.max(np.abs(gram - np.eye(3))))
        raise ValueError(f"{name} must be orthonormal (B^T B = I); max |B^T B - I| = {err:.3g}")
    return arr


def _as_float_array(name: str, value) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be an array of real numbers; got {type(value).__name__}") from exc
    return arr


def _check_finite(name: str, arr: np.ndarray) -> None:
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        index = ", ".join(map(str, bad))
        raise ValueError(f"{name} must be finite; got {arr[tuple(bad)]!r} at {name}[{index}]")
