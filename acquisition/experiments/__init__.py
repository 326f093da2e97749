"""Config-driven experiments: one module (or package) per paper result or measured trade-off.

An experiment is registered in :data:`EXPERIMENTS` with a parameter dataclass (the keys of
its ``[experiment]`` table) and a function ``run(params, ctx) -> Result``. The runner
(:func:`run_experiment`) reads the TOML, validates it, calls the experiment and writes, in
the output folder: ``results.json`` (headline metrics, tables, figure paths, the summary
generated from the run's numbers, versions, timing), one Markdown and one CSV file per
table, the PNG figures, and ``README.md`` rendered from results.json.
``ddenrich experiment CONFIG [--docs]`` runs it; ``--docs`` also publishes into
``docs/results/<name>/``, where the README links the hand-written ``READING.md`` and warns
when its stamp names another config or other results (:mod:`._report`);
``--from-results`` renders a README from a stored results.json, ``--stamp-reading``
restamps the reading.

The experiments share one machinery and never import each other:

======================  =================================================================
``_runner``             registry, config, Table / Result / Context, run, render, restamp
``_report``             README from results.json; digests and stamps of READING.md
``_options``            option checks (choices, registered names, overrides, model specs)
                        and registered sub-studies (:class:`~._options.Part`)
``_scenes``             scene variants, scene files, settings folders, coarse meshes
``_geometry``           contact grids on a box's top face, geometric classes of surfaces
``_acquire``            acquisition of a point set, direct solves at given points
``_stats``              masked stamp statistics and error summaries
``_loo``                leave-one-out curves over random example subsets
``_evaluate``           a fitted source model evaluated against true examples
``_figures``            matplotlib setup and saving
======================  =================================================================
"""

from __future__ import annotations

from ._runner import (
    EXPERIMENTS,
    MODULES,
    Context,
    ExperimentConfig,
    Result,
    Table,
    load_all,
    load_experiment,
    render_stored,
    restamp_reading,
    run_experiment,
)

__all__ = [
    "EXPERIMENTS",
    "MODULES",
    "Context",
    "ExperimentConfig",
    "Result",
    "Table",
    "load_all",
    "load_experiment",
    "render_stored",
    "restamp_reading",
    "run_experiment",
]
