"""The solves run unchanged on 2 ranks and give the serial results (mpiexec -n 2)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.acquisition import test_solve as ts

ROOT = Path(__file__).resolve().parents[2]  # the repository: tests/ is a package there

_SCRIPT = r"""
import sys
sys.path.insert(0, {root!r})
import numpy as np
from mpi4py import MPI
from tests.acquisition import test_solve as ts
from ddenrich.acquisition.coarse.model import detail, solve_coarse
from ddenrich.acquisition.fine.solve import solve_fine

cfg = ts.scene(mesh={{"degree": 1}},
               patterns=[{{"kind": "shear", "depth": 0.004, "drags": [0.004], "directions": 1}}])
fine = solve_fine(ts.fine_block(), cfg, cfg.patterns[0], ts.TOP, [0, 0, 1], [1, 0, 0], comm=MPI.COMM_WORLD)
coarse = solve_coarse(ts.coarse_block(), cfg, fine, comm=MPI.COMM_WORLD)
d = detail(fine, coarse)
if MPI.COMM_WORLD.rank == 0:
    np.savez({out!r}, force=np.array([r.force for r in fine.recorded]),
             its=np.array([s.iterations for s in fine.steps]),
             u=np.array([r.displacement for r in fine.recorded]), points=fine.surface_points,
             nodes=fine.surface_nodes, d=np.array(d), uc=np.array(coarse.vertex_displacement),
             status=fine.status)
"""


@pytest.mark.fenics
@pytest.mark.mpi
def test_shear_on_two_ranks_matches_serial(tmp_path):
    from ddenrich.acquisition.coarse.model import detail, solve_coarse
    from ddenrich.acquisition.fine.solve import solve_fine

    out = tmp_path / "two.npz"
    script = tmp_path / "two_ranks.py"
    script.write_text(_SCRIPT.format(root=str(ROOT), out=str(out)))
    mpiexec = Path(sys.executable).parent / "mpiexec"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PMI_", "MPI", "HYDRA"))}
    run = subprocess.run([str(mpiexec), "-n", "2", sys.executable, str(script)], capture_output=True,
                         text=True, timeout=600, env=env)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    two = np.load(out)

    cfg = ts.scene(mesh={"degree": 1}, patterns=[{"kind": "shear", "depth": 0.004, "drags": [0.004],
                                                  "directions": 1}])
    fine = solve_fine(ts.fine_block(), cfg, cfg.patterns[0], ts.TOP, [0, 0, 1], [1, 0, 0])
    coarse = solve_coarse(ts.coarse_block(), cfg, fine)
    d = detail(fine, coarse)

    assert str(two["status"]) == fine.status == "ok"
    np.testing.assert_array_equal(two["nodes"], fine.surface_nodes)
    np.testing.assert_allclose(two["points"], fine.surface_points, atol=1e-14)
    np.testing.assert_array_equal(two["its"], [s.iterations for s in fine.steps])
    scale = np.abs(two["force"]).max()
    np.testing.assert_allclose(two["force"], [r.force for r in fine.recorded], atol=1e-7 * scale)
    np.testing.assert_allclose(two["u"], [r.displacement for r in fine.recorded], atol=1e-9)
    np.testing.assert_allclose(two["d"], np.array(d), atol=1e-9)
    np.testing.assert_allclose(two["uc"], np.array(coarse.vertex_displacement), atol=1e-9)
