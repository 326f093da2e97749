"""``make test-fast``'s guard: DOLFINx, gmsh and their stack refuse to import, as if not installed.

``make test-fast`` puts this folder first on PYTHONPATH, so the interpreter of pytest and of
every subprocess a test starts imports it at start-up (Python's ``sitecustomize`` hook). A
test that needs DOLFINx or gmsh but lacks the ``fenics`` mark then fails with the message
below instead of passing in the fast loop on a machine that has them.
"""

import sys

#: The top-level packages of DOLFINx's and gmsh's stack.
BLOCKED = frozenset({"dolfinx", "gmsh", "basix", "ufl", "ffcx", "petsc4py"})


class FastLoopBlocker:
    """A meta-path finder that refuses the packages of :data:`BLOCKED`."""

    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name}: not importable under make test-fast (tests/fast_guard); a test that "
                              "needs DOLFINx or gmsh must be marked fenics")
        return None


sys.meta_path.insert(0, FastLoopBlocker())
