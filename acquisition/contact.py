"""Deprecated old path of :mod:`ddenrich.acquisition.fine.contact`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "gap", "sphere_normal", "normal_penalty_energy", "penalty_curvature", "pressure",
        "tied_energy", "coulomb_residual", "tool_force", "penetration", "hertz_force", "hertz_block",
    ], "ddenrich.acquisition.fine.contact"),
})
