"""Deprecated old path of :mod:`ddenrich.acquisition.fine.solve`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "fem", "PASS_THROUGH", "release_problems", "solve_fine",
    ], "ddenrich.acquisition.fine.solve"),
    **dict.fromkeys([
        "all_nodes", "allreduce_array", "eval_at_points", "gather_nodes", "surface_nodes",
    ], "ddenrich.acquisition.fine.fields"),
    **dict.fromkeys([
        "rigid_body_modes", "solver_options",
    ], "ddenrich.acquisition.fine.solver_options"),
})
