"""Deprecated old path of :mod:`ddenrich.acquisition.pipeline.heldout`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "Contact", "LOAD_DRAWS", "SHALLOW", "BEYOND", "DEPTH_SPREAD", "DRAG_SPREAD", "UP_FACING",
        "draw_contacts", "heldout_task", "surface_values_at", "fine_at_points", "phase_sensitivity",
        "stamp_area", "Yardstick",
    ], "ddenrich.acquisition.pipeline.heldout"),
})
