"""The pipeline: tasks, the object stage, acquisition runs, jobs, imported examples and the held-out set.

The names of the module that was ``ddenrich.acquisition.pipeline`` before the stages (now
:mod:`ddenrich.acquisition.pipeline.run` and its neighbours) are importable from here with a
:class:`DeprecationWarning` that names their module.
"""

from .._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "EXAMPLE_INPUTS", "SOLVER_ROBUSTNESS_KEYS", "INTERRUPT_GRACE", "ConfigMismatchError",
        "check_output_dir", "check_inputs", "changed_sections", "open_database", "plan_tasks",
        "phase_points", "AcquireSummary", "parse_shard", "shard_database_path", "acquire",
        "share_tasks",
    ], "ddenrich.acquisition.pipeline.run"),
    **dict.fromkeys([
        "vertex_to_quadrature",
    ], "ddenrich.acquisition.pipeline.task"),
})
