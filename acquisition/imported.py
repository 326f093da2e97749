"""Deprecated old path of :mod:`ddenrich.acquisition.pipeline.imported`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "read_surface", "import_example",
    ], "ddenrich.acquisition.pipeline.imported"),
})
