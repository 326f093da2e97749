"""Deprecated old path of :mod:`ddenrich.acquisition.sites.stamps`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "stamp_nodes", "taper_weights", "make_stamp",
    ], "ddenrich.acquisition.sites.stamps"),
})
