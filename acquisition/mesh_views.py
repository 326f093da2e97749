"""Deprecated old path of :mod:`ddenrich.acquisition.mesh.views`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "MeshStats", "mesh_stats", "mesh_arrays", "write_xdmf",
    ], "ddenrich.acquisition.mesh.views"),
})
