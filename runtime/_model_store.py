"""The stored form of a blending model: the arrays and attrs ``ExampleDatabase.write_model``
writes, and the model rebuilt from them with every entry checked (``_model_checks``).

Format 2 adds the ``kernel`` attribute; format 1 models (no ``kernel``) were folded with
eq. (15) as printed and are read as ``kernel="paper"``, with a :class:`LegacyModelWarning`.
Models stored before the load scaling (no ``load_scaling`` attribute) blend plainly.
"""

from __future__ import annotations

import json
import warnings

import numpy as np

from ._errors import LegacyModelWarning
from ._examples import DESCRIPTOR_DEFAULTS
from ._kernel import ExampleKeys
from ._load import DEFAULT_LOAD_SCALE_MAX
from ._model_checks import check_model

__all__ = ["MODEL_FORMAT", "READABLE_FORMATS", "model_arrays", "model_attrs", "read_model"]

#: Version of the arrays/attrs layout written by :func:`model_arrays` / :func:`model_attrs`.
MODEL_FORMAT = 2
READABLE_FORMATS = (1, 2)

def model_attrs(model) -> dict:
    """JSON-able settings of the model (``ExampleDatabase.write_model`` attrs)."""
    return {
        "format": MODEL_FORMAT,
        "blend": model.blend,
        "metric": model.metric,
        "kernel": model.kernel,
        "sigma_rho": model.sigma_rho,
        "sigma_u": model.sigma_u,
        "regularization": model.regularization,
        "top_k": model.top_k,
        "stamp_radius": model.stamp_radius,
        "resolution": model.resolution,
        "h": model.h,
        "site_order": model.site_order,
        "deformation_order": model.deformation_order,
        "descriptor": dict(model.descriptor),
        "example_keys": list(model.example_keys),
        "info": _jsonable(model.info),
        "load_scaling": model.load_scaling,
        "load_scale_max": model.load_scale_max,
        "load_floor": model.load_floor,
    }


def model_arrays(model) -> dict:
    """Named arrays of the model (``ExampleDatabase.write_model`` arrays)."""
    out = {
        "site": model.keys.site,
        "deformation": model.keys.deformation,
        "coefficients": model.coefficients,
        "masks": model.masks,
    }
    out.update(model.extra)
    return out


def read_model(cls, arrays: dict, attrs: dict, *, where: str = "model"):
    """Rebuild a model of class ``cls`` written by :func:`model_arrays` / :func:`model_attrs`.

    Raises
    ------
    ValueError
        A missing or inconsistent entry (``where`` names the source).
    """
    try:
        fmt = attrs.get("format")
        if fmt not in READABLE_FORMATS:
            raise ValueError(f"expected model format {' or '.join(map(str, READABLE_FORMATS))}, got "
                             f"{fmt!r}")
        # format 1 had no kernel attribute: eq. (15) as printed
        kernel = attrs["kernel"] if fmt >= 2 else attrs.get("kernel", "paper")
        site = np.asarray(arrays["site"], dtype=np.float64)
        deformation = np.asarray(arrays["deformation"], dtype=np.float64)
        coefficients = np.ascontiguousarray(arrays["coefficients"], dtype=np.float64)
        masks = np.asarray(arrays["masks"]).astype(bool)
        n = site.shape[0]
        if (deformation.shape[0] != n or coefficients.shape[0] != n
            or masks.shape != coefficients.shape[:3]):
            raise ValueError(f"arrays disagree in shape: site {site.shape}, deformation "
                             f"{deformation.shape}, coefficients {coefficients.shape}, masks "
                             f"{masks.shape}")
        for name, a in (("site", site), ("deformation", deformation), ("coefficients", coefficients)):
            if not np.isfinite(a).all():
                raise ValueError(f"array {name!r} holds NaN or infinite values")
        check_model(arrays, attrs, site, deformation, coefficients, masks)  # runtime/_model_checks.py
        keys = ExampleKeys.build(site, deformation, attrs["metric"], kernel)
        extra = {k: np.asarray(v) for k, v in arrays.items() if k not in ("site", "deformation",
                                                                          "coefficients", "masks")}
        top_k = attrs.get("top_k")
        model = cls(keys, coefficients, masks, float(attrs["stamp_radius"]), float(attrs["sigma_rho"]),
                   float(attrs["sigma_u"]), attrs["blend"],
                   float(attrs["regularization"]), None if top_k is None else int(top_k),
                   tuple(attrs.get("example_keys", [f"ex{i:04d}" for i in range(n)])),
                   None if attrs.get("h") is None else float(attrs["h"]), int(attrs["site_order"]),
                   int(attrs["deformation_order"]), {**DESCRIPTOR_DEFAULTS, **attrs.get("descriptor",
                                                                                        {})},
                   dict(attrs.get("info", {})), extra,
                   # models stored before the load scaling blend plainly
                   str(attrs.get("load_scaling", "none")),
                   float(attrs.get("load_scale_max", DEFAULT_LOAD_SCALE_MAX)),
                   None if attrs.get("load_floor") is None else float(attrs["load_floor"]))
        if fmt == 1:
            warnings.warn(f"{where}: a format-1 model, folded with eq. (15) as printed (kernel 'paper') "
                          "and without the stability guard, so its coefficient stamps may be unbounded; "
                          "refit it (`ddenrich fit`)", LegacyModelWarning, stacklevel=4)
        return model
    except KeyError as err:
        raise ValueError(f"{where}: missing entry {err.args[0]!r}; refit the model (ddenrich "
                         "fit)") from None
    except (ValueError, TypeError) as err:
        raise ValueError(f"{where}: {err}; refit the model (ddenrich fit)") from None


def _jsonable(d: dict) -> dict:
    return json.loads(json.dumps(d, default=float))
