"""Deprecated old path of :mod:`ddenrich.acquisition.scene.mesh_sizes`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "CELLS_PER_CUBE", "MAX_CELLS", "fine_radius", "far_size", "grading", "uniform_cells",
        "graded_cells",
    ], "ddenrich.acquisition.scene.mesh_sizes"),
})
