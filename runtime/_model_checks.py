"""The checks of a stored blending model (``BlendModel.from_arrays``): attributes and array shapes.

A model read from a database is only used if every setting is in range and every array
has the shape the settings imply, so that a damaged or hand-edited model is refused when
it is loaded -- naming the attribute or array, what was expected and what was given --
instead of enriching with zeros (a stamp radius of 0) or failing later with a bare numpy
error (a site array of the wrong width). The rules:

=====================  =====================================================================
sigma_rho, sigma_u     finite numbers > 0 (the kernel widths)
stamp_radius           a finite number > 0
regularization         a finite number >= 0
h                      none, or a finite number > 0
top_k                  none, or an integer >= 1
site_order             an integer in 0..6; deformation_order an integer in 1..6
site                   (N, D_rho) with N >= 1 and D_rho = sum_{n<=site_order} 3^n
deformation            (N, D_u), D_u = sum_{1<=n<=deformation_order} 3^(n+1)
coefficients, masks    (N, G, G, 3) and (N, G, G) with G >= 2; attribute resolution = G
example_keys           N strings (when present)
descriptor             cutoff a finite number > 0; frame_threshold and taper in [0, 1];
                       normalization, frame_mode and stamp_kind one of their choices; a model
                       of "fine" stamps holds the array "unity"
=====================  =====================================================================
"""

from __future__ import annotations

import numbers

import numpy as np

from ddenrich.descriptors import as_positive_float, deformation_length, site_length

__all__ = ["check_model"]

#: The largest descriptor orders a stored model may name (the scene config's bounds).
MAX_SITE_ORDER = MAX_DEFORMATION_ORDER = 6
#: The choices of the stored descriptor settings.
DESCRIPTOR_CHOICES = {"normalization": ("quadrature", "paper"), "frame_mode": ("blend", "switch"),
                      "stamp_kind": ("detail", "fine")}


def _optional_positive(attrs: dict, name: str) -> None:
    if attrs.get(name) is not None:
        as_positive_float(attrs[name], name, type_error=ValueError)


def _order(attrs: dict, name: str, lo: int, hi: int) -> int:
    value = attrs[name]
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not lo <= value <= hi:
        raise ValueError(f"{name}: expected an integer in {lo}..{hi}, got {value!r}")
    return int(value)


def _shape(name: str, a: np.ndarray, expected: tuple, why: str) -> None:
    if a.shape != expected:
        raise ValueError(f"array {name!r}: expected shape {expected} ({why}), got shape {a.shape}")


def _check_scalars(attrs: dict) -> tuple[int, int]:
    """The scalar attributes; returns (site_order, deformation_order)."""
    for name in ("sigma_rho", "sigma_u", "stamp_radius"):
        as_positive_float(attrs[name], name, type_error=ValueError)
    as_positive_float(attrs["regularization"], "regularization", allow_zero=True, type_error=ValueError)
    _optional_positive(attrs, "h")
    top_k = attrs.get("top_k")
    if (top_k is not None and (isinstance(top_k, bool) or not isinstance(top_k, numbers.Integral)
                               or top_k < 1)):
        raise ValueError(f"top_k: expected none or an integer >= 1, got {top_k!r}")
    return (_order(attrs, "site_order", 0, MAX_SITE_ORDER),
            _order(attrs, "deformation_order", 1, MAX_DEFORMATION_ORDER))


def _check_descriptor(descriptor: dict, arrays: dict) -> None:
    cutoff = descriptor.get("cutoff")
    if cutoff is not None:
        as_positive_float(cutoff, "descriptor.cutoff", type_error=ValueError)
    for name in ("frame_threshold", "taper"):
        value = descriptor.get(name)
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0.0 <= float(value) <= 1.0:
            raise ValueError(f"descriptor.{name}: expected a number in [0, 1], got {value!r}")
    for name, choices in DESCRIPTOR_CHOICES.items():
        if name in descriptor and descriptor[name] not in choices:
            raise ValueError(f"descriptor.{name}: expected one of {list(choices)}, got {descriptor[name]!r}")
    if descriptor.get("stamp_kind") == "fine" and "unity" not in arrays:
        raise ValueError("descriptor.stamp_kind: a model of 'fine' stamps needs the array 'unity' (the "
                         "folded masks), which is missing")


def check_model(arrays: dict, attrs: dict, site: np.ndarray, deformation: np.ndarray,
                coefficients: np.ndarray, masks: np.ndarray) -> None:
    """Raise ValueError (naming the attribute or array) unless the model's attributes are in
    range and its arrays have the shapes they imply (the module docstring's table).
    ``arrays`` and ``attrs`` are the stored model; the four arrays as ``from_arrays`` read them."""
    site_order, deformation_order = _check_scalars(attrs)
    if site.ndim != 2 or site.shape[0] < 1:
        raise ValueError("array 'site': expected shape (N, D_rho) with N >= 1 examples, got shape "
                         f"{site.shape}")
    n = site.shape[0]
    _shape("site", site, (n, site_length(site_order)), f"N x the site length of site_order {site_order}")
    _shape("deformation", deformation, (n, deformation_length(deformation_order)),
           f"N x the deformation length of deformation_order {deformation_order}")
    if coefficients.ndim != 4 or coefficients.shape[1] < 2:
        raise ValueError(f"array 'coefficients': expected shape (N, G, G, 3) with G >= 2, got shape "
                         f"{coefficients.shape}")
    G = coefficients.shape[1]
    _shape("coefficients", coefficients, (n, G, G, 3), "N stamps of G x G nodes, 3 components")
    _shape("masks", masks, (n, G, G), "one G x G mask per stamp")
    resolution = attrs.get("resolution")
    if resolution is not None and resolution != G:
        raise ValueError(f"resolution: expected the coefficient stamps' grid G = {G}, got {resolution!r}")
    keys = attrs.get("example_keys")
    if (keys is not None and (not isinstance(keys, list) or len(keys) != n
                              or not all(isinstance(k, str) for k in keys))):
        raise ValueError(f"example_keys: expected a list of {n} strings (one per example), got "
                         f"{len(keys) if isinstance(keys, list) else type(keys).__name__} entries")
    _check_descriptor(attrs.get("descriptor") or {}, arrays)
