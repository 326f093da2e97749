"""h5py and DOLFINx in one process: the order that works, and a clear error for the other.

With numba installed (the ``test`` extra has it), ``dolfinx.fem.petsc`` loads PETSc through
ctypes with global symbols and with it the DOLFINx wheel's HDF5 1.14; an h5py imported
afterwards binds to that library and fails with "Not a datatype". ddenrich's one DOLFINx
import (acquisition/_fenics.py) imports h5py first, and the database turns the failure into
an ImportError that says what to do. Each order runs in a fresh interpreter.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import pytest


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


@pytest.mark.fenics  # imports DOLFINx (in a subprocess)
def test_ddenrich_imports_h5py_before_dolfinx():
    """Through acquisition/_fenics.py DOLFINx and the database load in either order after it."""
    out = _run("import ddenrich.acquisition._fenics\nimport ddenrich.database\nimport h5py\n"
               "h5py.File\nprint(h5py.version.hdf5_version)")
    assert out.returncode == 0, out.stderr
    assert "is running against HDF5" not in out.stderr  # h5py's warning of a mismatched library
    assert out.stdout.strip() == _run("import h5py; print(h5py.version.hdf5_version)").stdout.strip()


@pytest.mark.fenics  # imports DOLFINx (in a subprocess)
def test_dolfinx_first_gives_a_clear_error_where_it_breaks_h5py():
    """dolfinx.fem.petsc first, then the database: with numba installed, our ImportError
    naming the cause and the fix (not h5py's "Not a datatype"); without numba it works."""
    out = _run("from mpi4py import MPI\nimport dolfinx.fem.petsc\nimport ddenrich.database")
    if importlib.util.find_spec("numba") is not None:
        assert out.returncode != 0
        assert "ImportError: h5py failed to initialise" in out.stderr
        assert "import ddenrich (or h5py) before dolfinx" in out.stderr
    else:
        assert out.returncode == 0, out.stderr
