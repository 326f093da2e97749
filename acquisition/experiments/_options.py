"""Option checks of the experiments' parameter dataclasses, and registered sub-studies.

Checks (each ``check(value) -> message | None`` for ``_schema.option(check=...)``):

:func:`choices`, :func:`one_of`
    distinct values among an allowed tuple (import the tuple from where it is defined:
    ``ddenrich.runtime.METRICS`` / ``BLENDS`` / ``KERNELS``), at least one; one such value.
:func:`registered`
    distinct names of a :class:`~ddenrich.acquisition.scene._schema.Registry`, at least one.
:func:`scene_overrides`
    ``"section.key=value"`` scene overrides (:func:`._scenes.parse_override`).
:func:`model_specs`, :func:`parse_model`, :func:`model_key`, :func:`runtime_model_errors`
    blending models written ``"blend"`` or ``"blend/metric"``.
:func:`identifier`
    a name of letters, digits, ``_`` and ``-``.

Sub-studies: an experiment made of named parts (the stability probes, the tradeoffs
studies) registers each part in a ``Registry`` whose entries' builders return a
:class:`Part` (tables, figures, metrics); :func:`run_parts` runs the configured names in
order and :func:`merge_parts` joins their metrics (prefixed ``<part>_``), tables and
figures for the experiment's :class:`~._runner.Result`.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field

from ddenrich.runtime import BLENDS, METRICS

from ..scene._schema import ConfigError
from ._scenes import parse_override

__all__ = [
    "choices",
    "one_of",
    "registered",
    "scene_overrides",
    "identifier",
    "parse_model",
    "model_specs",
    "model_key",
    "runtime_model_errors",
    "Part",
    "run_parts",
    "merge_parts",
]


def choices(allowed: tuple):
    """Check: a non-empty sequence of distinct values, each among ``allowed``."""

    def check(v):
        bad = [x for x in v if x not in allowed]
        if bad:
            return f"values among {', '.join(map(repr, allowed))} (got {bad[0]!r})"
        if len(set(v)) != len(v):
            return "distinct values"
        return None if v else "at least one entry"

    return check


def one_of(allowed: tuple):
    """Check: a value among ``allowed``."""

    def check(v):
        return None if v in allowed else f"one of {', '.join(map(repr, allowed))}"

    return check


def registered(registry):
    """Check: a non-empty sequence of distinct names registered in ``registry``."""

    def check(names):
        for n in names:
            if n not in registry:
                return f"{registry.concept} names among {', '.join(map(repr, registry.names()))} (got {n!r})"
        if len(set(names)) != len(names):
            return f"distinct {registry.concept} names"
        return None if names else "at least one entry"

    return check


def scene_overrides(items) -> str | None:
    """Check: every item is ``"section.key=value"`` with a TOML value."""
    for item in items:
        try:
            parse_override(item)
        except ValueError as err:
            return f"'section.key=value' strings with a TOML value ({err})"
    return None


def identifier(v: str) -> str | None:
    """Check: a name of letters, digits, '_' and '-' (a file and metric name part)."""
    return None if re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_-]*", v) else "a name of letters, digits, '_', '-'"


def parse_model(spec: str) -> tuple[str, str | None]:
    """``"rbf"`` -> ("rbf", None); ``"shepard/ncc+magnitude"`` -> ("shepard", "ncc+magnitude").

    Raises ValueError naming the spec when the blend or the metric is unknown.
    """
    blend, _, metric = spec.partition("/")
    if blend not in BLENDS or (metric and metric not in METRICS):
        raise ValueError(f"expected 'blend' or 'blend/metric' with blend in {BLENDS} and metric in "
                         f"{METRICS}, got {spec!r}")
    return blend, (metric or None)


def model_specs(v) -> str | None:
    """Check: distinct model specs (:func:`parse_model`)."""
    try:
        for spec in v:
            parse_model(spec)
    except ValueError as err:
        return str(err).removeprefix("expected ")
    return None if len(set(v)) == len(v) else "distinct models"


def model_key(spec: str) -> str:
    """A model spec as a metric-name part: 'shepard/ncc+magnitude' -> 'shepard_magnitude'."""
    return spec.replace("/ncc+magnitude", "_magnitude").replace("/ncc", "_ncc")


def runtime_model_errors(models, runtime_model):
    """(key, message) when ``runtime_model`` is set and not one of ``models`` (a ``_validate`` step)."""
    if runtime_model is not None and runtime_model not in models:
        yield "runtime_model", f"expected one of models {list(models)}, got {runtime_model!r}"


@dataclass
class Part:
    """What one registered part of an experiment returns.

    Attributes
    ----------
    tables : dict of str to Table
    figures : dict of str to Path
    metrics : dict
        Headline numbers; :func:`merge_parts` prefixes them with the part's name.
    """

    tables: dict = field(default_factory=dict)
    figures: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)


def run_parts(registry, names, *args, log=print, done=None) -> dict:
    """Run the parts ``names`` of ``registry`` in order: ``entry.builder(*args)``.

    A ConfigError raised by a part is re-raised at ``experiment (<name>)``. ``done(name,
    part, seconds)`` is called after each part (to log what it found).

    Returns
    -------
    dict of str to Part
    """
    out = {}
    for name in names:
        entry = registry[name]
        log(f"[{name}] {entry.doc}")
        t0 = time.perf_counter()
        try:
            out[name] = entry.builder(*args)
        except ConfigError as err:
            raise ConfigError(f"experiment ({name})", str(err)) from None
        if done is not None:
            done(name, out[name], time.perf_counter() - t0)
    return out


def merge_parts(parts: dict) -> tuple[dict, dict, dict]:
    """(metrics prefixed ``<name>_``, tables, figures) of several parts' results."""
    metrics, tables, figures = {}, {}, {}
    for name, part in parts.items():
        metrics.update({f"{name}_{k}": v for k, v in part.metrics.items()})
        tables.update(part.tables)
        figures.update(part.figures)
    return metrics, tables, figures
