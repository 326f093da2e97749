"""Deprecated old path of :mod:`ddenrich.acquisition.scene.patterns`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "PATTERNS", "TOOLS", "PressParams", "ShearParams", "ProbeParams", "SphereParams", "Stage",
        "LoadPath", "tangent_frame", "press_path", "shear_path", "probe_path", "Sphere", "sphere_tool",
        "build_load_path",
    ], "ddenrich.acquisition.scene.patterns"),
})
