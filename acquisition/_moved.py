"""Names that moved to another module, still importable from the old one with a warning.

A module whose names moved keeps them reachable for old code through a module-level
``__getattr__`` (PEP 562), built here once for every such module::

    __getattr__ = moved(__name__, {"mesh_arrays": "ddenrich.acquisition.mesh.views"})

``from ddenrich.acquisition.mesh.meshing import mesh_arrays`` then returns the object from its
home, ``ddenrich.acquisition.mesh.views``, and emits a :class:`DeprecationWarning` that names
the new path. The new module is imported only on that access.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable

__all__ = ["moved"]


def moved(old: str, names: dict[str, str]) -> Callable[[str], object]:
    """A module ``__getattr__`` for ``old``: ``names`` maps each moved name to its new module."""
    table = dict(names)

    def __getattr__(name: str) -> object:
        new = table.get(name)
        if new is None:
            raise AttributeError(f"module {old!r} has no attribute {name!r}")
        warnings.warn(f"{old}.{name} has moved to {new}.{name}; import it from {new}",
                      DeprecationWarning, stacklevel=2)
        return getattr(importlib.import_module(new), name)

    __getattr__.moved = table  # name -> new module, for tests and tools
    return __getattr__
