"""Deprecated old path of :mod:`ddenrich.acquisition.mesh.files`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "MESHER_VERSION", "MESHIO_EXTENSIONS", "MeshError", "read_with_meshio", "check_volume_mesh",
        "load_mesh", "add_mesh_file_to_model",
        "FREE_TAG", "SUPPORT_TAG",
    ], "ddenrich.acquisition.mesh.files"),
})
