"""Deprecated old path of :mod:`ddenrich.acquisition.pipeline.object_stage`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "OBJECT_INPUTS", "ObjectInfo", "prepare_object",
    ], "ddenrich.acquisition.pipeline.object_stage"),
})
