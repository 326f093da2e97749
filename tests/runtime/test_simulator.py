"""examples/simulator.py runs 500 frames with only numpy and h5py importable."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

#: Run the script with the heavy packages made unimportable.
BLOCKED = ("scipy", "sklearn", "matplotlib", "dolfinx", "gmsh", "petsc4py", "mpi4py", "meshio", "basix",
           "ufl")
_RUNNER = """
import runpy, sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {blocked!r}:
            raise ImportError(f"blocked for this test: {{name}}")
        return None
sys.meta_path.insert(0, Block())
sys.argv = {argv!r}
try:
    runpy.run_path({script!r}, run_name="__main__")
except SystemExit as e:
    heavy = sorted(m for m in sys.modules if m.split(".")[0] in {blocked!r})
    print("HEAVY", heavy)
    raise
"""


@pytest.fixture
def fitted_db(tmp_path, syn, slab, slab_examples):
    ex, extra = slab_examples
    return syn.make_database(tmp_path / "slab.h5", slab, ex, extra, fit=True, grid=4,
                             metric="ncc+magnitude", top_k=6)


def test_simulator_runs_500_frames_with_numpy_and_h5py_only(fitted_db):
    script = str(ROOT / "examples" / "simulator.py")
    code = _RUNNER.format(blocked=BLOCKED, argv=[script, str(fitted_db), "--frames", "500"], script=script)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "frames  500: enrich median" in proc.stdout
    assert "all frames finite" in proc.stdout
    assert "HEAVY []" in proc.stdout


def test_simulator_reports_a_database_without_model(tmp_path, syn, slab, slab_examples):
    ex, extra = slab_examples
    path = syn.make_database(tmp_path / "nofit.h5", slab, ex, extra)
    script = str(ROOT / "examples" / "simulator.py")
    proc = subprocess.run([sys.executable, script, str(path), "--frames", "3"], capture_output=True,
                          text=True, timeout=300, cwd=ROOT)
    assert proc.returncode != 0 and "ddenrich fit" in proc.stderr
