"""Deprecated old path of :mod:`ddenrich.acquisition.pipeline.job`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "JobResult", "fit_stage", "demo_stage", "heldout_stage", "write_report", "run_job",
    ], "ddenrich.acquisition.pipeline.job"),
})
