"""The one place that imports DOLFINx: ``from mpi4py import MPI`` must run first
(the wheel's libmpi is found that way). Modules write ``from ._fenics import MPI, dolfinx``.

h5py is imported before DOLFINx: with numba installed (the ``compiled`` and ``test``
extras), ``dolfinx.fem.petsc`` loads PETSc through ctypes with global symbols, and with it
the DOLFINx wheel's HDF5 1.14; an h5py imported after that binds to it and fails ("Not a
datatype"). ``tests/acquisition/test_import_order.py`` checks both orders in subprocesses.
"""

import h5py  # noqa: F401  (must precede dolfinx.fem.petsc; see above)
from mpi4py import MPI  # must precede dolfinx

# isort: split
import dolfinx
import dolfinx.fem.petsc
from petsc4py import PETSc

__all__ = ["MPI", "PETSc", "dolfinx"]
