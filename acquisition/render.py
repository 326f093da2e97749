"""Deprecated old path of :mod:`ddenrich.acquisition.sites.render`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "RenderSurface", "subdivision_levels", "subdivide_surface", "write_surface_series",
        "plot_enriched_frame", "plot_heldout_cut", "plot_error_surface",
    ], "ddenrich.acquisition.sites.render"),
})
