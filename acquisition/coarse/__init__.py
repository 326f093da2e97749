"""The coarse side: the coarse model, its coupling rules, the stand-in simulator and native contact.

The names of the module that was ``ddenrich.acquisition.coarse`` before the stages (now
:mod:`ddenrich.acquisition.coarse.model` and its neighbours) are importable from here with a
:class:`DeprecationWarning` that names their module.
"""

from .._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "fem", "CoarseStep", "CoarseSolve", "CoarseModel", "solve_coarse", "detail",
    ], "ddenrich.acquisition.coarse.model"),
    **dict.fromkeys([
        "sphere_constraint",
    ], "ddenrich.acquisition.coarse.rules"),
})
