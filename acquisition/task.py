"""Deprecated old path of :mod:`ddenrich.acquisition.pipeline.task`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "FINE_INPUTS", "example_keys", "Task", "vertex_to_quadrature", "FineResult", "fine_cache_path",
        "solve_task_fine", "CoarseState", "coarse_counterparts", "coarse_far_field", "build_examples",
        "run_task",
    ], "ddenrich.acquisition.pipeline.task"),
})
