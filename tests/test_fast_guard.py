"""``make test-fast``'s guard (tests/fast_guard/sitecustomize.py, ``pytest_ignore_collect``
in tests/conftest.py): DOLFINx and gmsh refuse to import in the fast loop and in the
subprocesses its tests start, and modules marked fenics, slow or mpi as a whole are not
collected there."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from tests.conftest import module_marks

TESTS = Path(__file__).resolve().parent


def test_module_marks_reads_the_top_level_pytestmark(tmp_path):
    assert module_marks(TESTS / "acquisition" / "test_meshing.py") == {"fenics"}
    assert module_marks(TESTS / "runtime" / "test_ties.py") == set()
    listed = tmp_path / "test_listed.py"
    listed.write_text("import pytest\npytestmark = [pytest.mark.slow, pytest.mark.mpi]\n"
                      "def test_x():\n    pytestmark = pytest.mark.fenics\n")
    assert module_marks(listed) == {"slow", "mpi"}  # a name inside a function is not the module's


def test_the_guard_blocks_dolfinx_and_gmsh_in_a_subprocess_and_nothing_else():
    code = ("import importlib\n"
            "for name in ('gmsh', 'dolfinx', 'dolfinx.fem', 'ufl', 'basix', 'petsc4py'):\n"
            "    try:\n"
            "        importlib.import_module(name)\n"
            "    except ImportError as err:\n"
            "        assert 'must be marked fenics' in str(err), err\n"
            "    else:\n"
            "        raise SystemExit(f'{name} was imported')\n"
            "import numpy, h5py, ddenrich.runtime, ddenrich.database\n"
            "print('ok')\n")
    env = dict(os.environ, PYTHONPATH=str(TESTS / "fast_guard"))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
