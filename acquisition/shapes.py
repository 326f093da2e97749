"""Deprecated old path of :mod:`ddenrich.acquisition.scene.shapes`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "SHAPES", "CutParams", "PillowParams", "CubeParams", "MeniscusParams", "MeshFileParams",
        "ShapeGeometry", "rounded_box_volume", "build_pillow", "build_cube", "meniscus_volume",
        "build_meniscus", "build_mesh_file",
    ], "ddenrich.acquisition.scene.shapes"),
})
