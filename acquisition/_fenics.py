"""The one place that imports DOLFINx: ``from mpi4py import MPI`` must run first
(the wheel's libmpi is found that way). Modules write ``from ._fenics import MPI, dolfinx``.
"""

from mpi4py import MPI  # noqa: F401  (must precede dolfinx)

import dolfinx  # noqa: E402
import dolfinx.fem.petsc  # noqa: E402,F401
from petsc4py import PETSc  # noqa: E402

__all__ = ["MPI", "PETSc", "dolfinx"]
