"""Deprecated old path of :mod:`ddenrich.acquisition.fine.fields`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "fem", "as_mesh_data", "exterior_facets", "support_facets", "gather_nodes", "all_nodes",
        "surface_nodes", "allreduce_array", "gather_values", "node_cells", "values_at_nodes",
        "eval_at_points", "write_fields",
    ], "ddenrich.acquisition.fine.fields"),
})
