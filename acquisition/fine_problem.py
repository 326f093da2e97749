"""Deprecated old path of :mod:`ddenrich.acquisition.fine.problem`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "fem", "volume_quadrature_degree", "KeptPreconditioner", "ContactProblem", "FREE", "SUPPORT",
    ], "ddenrich.acquisition.fine.problem"),
})
