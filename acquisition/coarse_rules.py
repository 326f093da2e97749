"""Deprecated old path of :mod:`ddenrich.acquisition.coarse.rules`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "scene_coupling", "sphere_constraint", "patch_nodes",
    ], "ddenrich.acquisition.coarse.rules"),
})
