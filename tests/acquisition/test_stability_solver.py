"""The solver-side probes of the ``stability`` experiment (poisson_ratio, indentation_depth,
youngs_modulus), each run in-process through ``ddenrich experiment`` on a tiny cube
(edge 2, coarse mesh 0.5, P1/P2 fine meshes of size 0.15 near the top centre, tool radius
0.3): every result defined or a clear error, never a NaN.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from ddenrich.acquisition.cli import main
from tests.scenes import press, tiny_cube

pytestmark = pytest.mark.fenics


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    """The tiny cube meshed finer (0.15), pressed to 0.1 at its top centre (no [sites])."""
    return tiny_cube(tmp_path_factory.mktemp("probes"), name="probe", sites=None, patterns=[press(0.1)],
                     # pinned: where the solver gives up depends on it (at 50: between 2 and 3.5
                     # radii, what the depth probe's test needs)
                     solver={"penalty": 50},
                     stamp={"radius": 0.5, "resolution": 10}, output=None, **{"mesh.fine_size": 0.15})


def _run(scene: Path, name: str, body: str) -> dict:
    path = scene.parent / f"{name}.toml"
    path.write_text(f'[experiment]\nkind = "stability"\noutput = "{(scene.parent / "runs").as_posix()}"\n'
                    f'dpi = 40\nsolver_scene = "{scene.as_posix()}"\n' + body)
    assert main(["experiment", str(path), "-q"]) == 0
    res = json.loads((scene.parent / "runs" / name / "results.json").read_text())
    m = res["metrics"]
    assert m["nan_count"] == 0 and m["failed_checks"] == 0
    assert all(math.isfinite(v) for v in m.values() if isinstance(v, float))
    return res


def test_poisson_ratio_probe_shows_p1_locking(scene):
    res = _run(scene, "nu", 'probes = ["poisson_ratio"]\npoisson_ratios = [0.3, 0.499]\n'
                            'poisson_variants = ["P1", "P2"]\n')
    rows = {(r[0], r[1]): r for r in res["tables"]["poisson_ratio"]["rows"]}
    assert set(rows) == {(0.3, "P1"), (0.3, "P2"), (0.499, "P1"), (0.499, "P2")}
    assert rows[(0.3, "P2")][3] == "ok" and rows[(0.3, "P2")][6] == 1.0  # the reference of its nu
    # near incompressibility locks P1: it fails (a clear status) or its force grows against P2's
    p1_soft, p1_hard = rows[(0.3, "P1")], rows[(0.499, "P1")]
    assert p1_soft[3] == "ok"
    if p1_hard[3] == "ok" and rows[(0.499, "P2")][3] == "ok":
        assert p1_hard[6] > p1_soft[6]
    else:
        assert p1_hard[3].startswith("failed: ") or rows[(0.499, "P2")][3].startswith("failed: ")
    assert "poisson_ratio" in res["figures"]


def test_indentation_depth_probe_reports_the_failure(scene):
    res = _run(scene, "depth", 'probes = ["indentation_depth"]\ndepth_factors = [0.25, 2.0, 3.5, 8.0]\n'
                               'depth_min_step = 0.125\n')
    m = res["metrics"]
    rows = res["tables"]["indentation_depth"]["rows"]
    assert [r[0] for r in rows] == pytest.approx([0.075, 0.6, 1.05])  # 8 radii = 2.4 >= the edge: not solved
    assert rows[0][2] == "ok" and m["indentation_depth_deepest_converged"] >= 0.075
    failed = [r for r in rows if r[2] == "failed"]
    assert failed, "the deepest press should make the solver give up at this step floor"
    assert m["indentation_depth_first_failed"] == failed[0][0] > m["indentation_depth_deepest_converged"]
    assert "last converged" in failed[0][9] and "attempted" in failed[0][9]
    # the depth the object cannot hold is a clear config error naming the patterns
    errors = [r[0] for r in res["tables"]["clear_errors"]["rows"]]
    assert any("depth 2.4" in e and "patterns" in e for e in errors)


def test_youngs_modulus_probe_is_scale_free(scene):
    res = _run(scene, "moduli", 'probes = ["youngs_modulus"]\nmoduli_scales = [1e-3, 1e6]\n')
    m = res["metrics"]
    assert m["youngs_modulus_failed"] == 0 and m["youngs_modulus_scales"] == 3
    assert m["youngs_modulus_force_ratio_max_deviation"] < 1e-6
    assert m["youngs_modulus_penalty_ratio_max_deviation"] < 1e-12
    assert m["youngs_modulus_detail_change_max"] < 1e-6
    assert m["youngs_modulus_deformation_change_max"] < 1e-6
    scales = [r[0] for r in res["tables"]["youngs_modulus"]["rows"]]
    assert scales == [1e-3, 1.0, 1e6]
