"""Config-driven experiments: one module per paper result or measured trade-off.

An experiment is registered in :data:`EXPERIMENTS` with a parameter dataclass (the keys of
its ``[experiment]`` table) and a function ``run(params, ctx) -> Result``. The runner
(:func:`run_experiment`) reads the TOML, validates it, calls the experiment and writes,
in the output folder: ``results.json`` (headline metrics, tables, figure paths, versions,
timing), one Markdown and one CSV file per table, the PNG figures, and ``README.md``
(a short report). ``ddenrich experiment CONFIG [--docs]`` runs it; ``--docs`` also copies
the report and figures into ``docs/results/<name>/``.
"""

from __future__ import annotations

import importlib

from ._runner import (
    EXPERIMENTS,
    Context,
    ExperimentConfig,
    Result,
    Table,
    load_experiment,
    run_experiment,
)

#: Modules that register experiments (imported on first use of the registry).
MODULES = (
    "segmentation",
    "deformation_modes",
    "sampling_density",
    "runtime_performance",
    "transfer",
    "cut",
    "tradeoffs",
    "stability",
    "heldout",
)


def load_all() -> None:
    """Import every experiment module that exists, so that EXPERIMENTS is complete."""
    for name in MODULES:
        try:
            importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as err:
            if err.name != f"{__name__}.{name}":
                raise


__all__ = [
    "EXPERIMENTS",
    "Context",
    "ExperimentConfig",
    "Result",
    "Table",
    "load_all",
    "load_experiment",
    "run_experiment",
]
