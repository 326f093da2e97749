"""Deprecated old path of :mod:`ddenrich.acquisition.coarse.native_contact`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "NATIVE_RULES", "ContactInfo", "sphere_contact", "native_state",
    ], "ddenrich.acquisition.coarse.native_contact"),
})
