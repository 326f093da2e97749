"""The config-driven experiments segmentation, deformation_modes, runtime_performance and
stability, run in-process through ``ddenrich experiment`` with tiny settings.

Each test writes a small ``[experiment]`` TOML into tmp_path (the ``experiments`` fixture:
output below tmp_path, scene paths absolute) and checks the properties the experiment
exists to show: Table 1's structure, the cube's purity, no NaN anywhere at the extremes.
Timings are only checked to be present and positive (measurements, never pass/fail).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def _finite(values) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


# -- deformation_modes ------------------------------------------------------------------


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_deformation_modes_table1_structure(experiments, tmp_path):
    res = experiments.run("table1", 'kind = "deformation_modes"\ndivisions = 16\n', "--docs",
                          str(tmp_path / "docs"))
    m = res["metrics"]
    for prefix in ("", "magnitude_"):
        assert m[f"{prefix}symmetry_error"] <= 1e-12
        assert m[f"{prefix}diagonal_max"] <= 1e-12
        assert m[f"{prefix}dented_vs_rotated"] <= 1e-4  # all other entries are >= 0.19
        assert m[f"{prefix}bent_up_down_largest"] is True
    assert m["bent_up_down"] == pytest.approx(2.0, abs=1e-9)  # exact opposites
    assert 1.0 < m["paper_fit_c"] < 10.0 and 0.0 <= m["paper_fit_relative"] < 1.0
    du = np.array([row[1:] for row in res["tables"]["du"]["rows"]], dtype=float)
    assert du.shape == (8, 8)
    np.testing.assert_allclose(du, du.T, atol=1e-3)  # rounded to 3 digits in the table
    np.testing.assert_allclose(du[0, 1:], 1.0, atol=1e-3)  # the rest state against anything: the limit 1
    # --docs copies the report, results.json and the heat map
    docs = tmp_path / "docs" / "table1"
    assert {p.name for p in docs.iterdir()} >= {"README.md", "results.json", "table1.png"}


def test_structure_checks_and_fit_fail_on_a_broken_matrix():
    from ddenrich.acquisition.experiments.deformation_modes import PAPER_TABLE1, fit_scale, structure_checks
    from ddenrich.descriptors.synthetic import TABLE1_MODES

    D = PAPER_TABLE1 / 4.0
    ok = structure_checks(D, TABLE1_MODES)
    assert ok["bent_up_down_largest"] and ok["symmetry_error"] == 0 and ok["dented_vs_rotated"] == 0
    fit = fit_scale(D)
    assert fit["c"] == pytest.approx(4.0) and fit["rms"] == pytest.approx(0.0, abs=1e-12)
    assert fit["spearman"] == pytest.approx(1.0)
    bad = D.copy()
    bad[0, 5] += 3.0  # asymmetric, and now the largest entry
    b = structure_checks(bad, TABLE1_MODES)
    assert b["symmetry_error"] == pytest.approx(3.0) and not b["bent_up_down_largest"]
    assert b["largest_pair"] == "rest / stretched"


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_bad_experiment_key_is_a_config_error(experiments, capsys):
    assert experiments.main("bad", 'kind = "deformation_modes"\ndivison = 12\n') == 2
    assert "divisions" in capsys.readouterr().err  # the nearest valid key is suggested


# -- segmentation -----------------------------------------------------------------------


def test_geometric_classes_on_a_box():
    from ddenrich.acquisition.experiments._geometry import cube_classes, purity, vertical_thickness
    from ddenrich.descriptors import boundary_surface
    from ddenrich.descriptors.synthetic import box_tet_mesh

    nodes, tets = box_tet_mesh([-1, -1, 0], [1, 1, 0.4], (10, 10, 2))
    surf = boundary_surface(nodes, tets)
    t = vertical_thickness(surf.points, surf.normals, surf.triangles)
    np.testing.assert_allclose(t, 0.4, atol=1e-9)  # a slab: the same height everywhere, walls included
    cls = cube_classes(surf.points, [-1, -1, 0], [1, 1, 0.4], 0.15)
    corners = np.all(np.isclose(np.abs(surf.points[:, :2]), 1.0), axis=1) & np.isin(surf.points[:, 2],
                                                                                    [0.0, 0.4])
    assert corners.sum() == 8
    assert (cls[corners] == 2).all()
    assert cls[np.argmin(np.linalg.norm(surf.points - [0, 0, 0.4], axis=1))] == 0
    assert purity(cls, cls) == 1.0
    assert purity(np.zeros_like(cls), cls) == pytest.approx(np.bincount(cls).max() / cls.size)


@pytest.mark.fenics
def test_segmentation_scores_three_objects(experiments):
    body = f"""kind = "segmentation"
max_regions = 4
paraview = false
dpi = 40

[[experiment.scenes]]
config = "{(ROOT / 'configs/cube.toml').as_posix()}"
role = "cube"
regions = 6

[[experiment.scenes]]
config = "{(ROOT / 'configs/pillow.toml').as_posix()}"
role = "pillow"
coarse_size = 0.02
regions = 4

[[experiment.scenes]]
config = "{(ROOT / 'configs/meniscus-medial.toml').as_posix()}"
role = "meniscus"
label = "meniscus"
regions = 5
"""
    res = experiments.run("seg", body)
    m = res["metrics"]
    # The cube's regions do not mix corner, edge and face vertices (paper Fig. 6c).
    assert m["cube_purity"] >= 0.85
    assert m["cube_k"] == 6
    # The pillow's flat interior is one region: rho_0 near 1/2, holding nearly all flat vertices.
    assert m["pillow_flat_region_rho0"] > 0.45
    assert m["pillow_flat_recall"] > 0.9
    assert 0.0 <= m["meniscus_rim_recall"] <= 1.0 and 0.0 <= m["meniscus_rim_precision"] <= 1.0
    for label in ("cube", "pillow", "meniscus"):
        assert 2 <= m[f"{label}_k_by_silhouette"] <= 4 and 1 <= m[f"{label}_k_by_elbow"] <= 4
    scores = res["tables"]["scores"]["rows"]
    assert [row[0] for row in scores] == [1, 2, 3, 4]
    out = experiments.output("seg")
    assert {"cube.png", "pillow.png", "meniscus.png", "overview.png",
            "k_scores.png"} <= {p.name for p in out.iterdir()}


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_segmentation_rejects_a_bad_override(experiments, capsys):
    body = f"""kind = "segmentation"
[[experiment.scenes]]
config = "{(ROOT / 'configs/cube.toml').as_posix()}"
role = "cube"
coarse_size = 5.0
"""
    assert experiments.main("segbad", body) == 2
    assert "coarse_size" in capsys.readouterr().err


# -- stability --------------------------------------------------------------------------


@pytest.mark.fenics
def test_stability_no_nan_at_the_extremes(experiments):
    body = f"""kind = "stability"
scene = "{(ROOT / 'configs/cube.toml').as_posix()}"
coarse_size = 0.5
window_count = 6
sigma_count = 4
examples = 5
resolution = 4
dpi = 40
"""
    res = experiments.run("stab", body)
    m = res["metrics"]
    assert m["nan_count"] == 0
    assert m["failed_checks"] == 0
    assert m["values_checked"] > 1000
    assert m["window_clear_errors"] == 4  # h = 0, -1, nan, inf
    assert m["kernel_widths_clear_errors"] >= 1  # duplicates with lambda = 0
    rows = res["tables"]["kernel_widths"]["rows"]
    assert {r[0] for r in rows} == {"distinct", "zero deformation", "duplicates"}
    assert all(r[6] == 0 for r in rows)  # no non-finite weight or blend anywhere
    status = {r[0]: r[2] for r in res["tables"]["probes"]["rows"]}
    assert status["poisson_ratio"] == "available, not run" and status["window"] == "ran"
    assert "NaN count: 0" in (experiments.output("stab") / "README.md").read_text()


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_stability_kernel_widths_extremes_directly():
    from ddenrich.acquisition.experiments.stability import synthetic_examples
    from ddenrich.runtime import BlendModel

    ex, queries = synthetic_examples(5, resolution=4)
    for sigma in (1e-6, 1e4):
        for blend in ("rbf", "shepard"):
            model = BlendModel.fit(ex, sigma, sigma, blend=blend, top_k=None)
            for qs, qd in queries.values():
                w = model.weights(qs, qd)
                assert np.isfinite(w).all()
                if blend == "shepard":
                    assert w.sum() == pytest.approx(1.0)
    tiny = BlendModel.fit(ex, 1e-6, 1e-6, blend="shepard", top_k=None)
    assert tiny.weights(*queries["own"]).max() == pytest.approx(1.0)  # the example itself wins
    wide = BlendModel.fit(ex, 1e4, 1e4, blend="shepard", top_k=None)
    np.testing.assert_allclose(wide.weights(*queries["between"]), 1.0 / ex.n, atol=1e-6)


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_stability_probe_names_are_checked(experiments, capsys):
    from ddenrich.acquisition.experiments.stability import PROBES, SIDES

    # the solver-side probes are registered (tests/acquisition/test_stability_solver.py runs them)
    assert {n for n in PROBES.names() if SIDES[n] == "solver"} == {"poisson_ratio", "indentation_depth",
                                                                    "youngs_modulus"}
    assert experiments.main("slot", 'kind = "stability"\nprobes = ["window", "poisson_rato"]\n') == 2
    err = capsys.readouterr().err
    assert "poisson_rato" in err and "poisson_ratio" in err


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_exact_box_rho0_limits():
    from ddenrich.acquisition.experiments.stability import exact_box_rho0

    lo, hi = np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, 2.0])
    assert exact_box_rho0([0, 0, 2], lo, hi, 1e-3) == pytest.approx(0.5)
    assert exact_box_rho0([1, 0, 2], lo, hi, 1e-3) == pytest.approx(0.25)
    assert exact_box_rho0([1, 1, 2], lo, hi, 1e-3) == pytest.approx(0.125)
    assert exact_box_rho0([0, 0, 1], lo, hi, 1e3) == pytest.approx(8.0 / (2 * np.pi) ** 1.5 / 1e9, rel=1e-3)


# -- runtime_performance ----------------------------------------------------------------


@pytest.mark.fenics
def test_runtime_performance_reports_the_paper_beside_ours(experiments):
    res = experiments.run("perf", 'kind = "runtime_performance"\nsizes = [5, 10]\nframes = 3\ndpi = 40\n')
    m = res["metrics"]
    assert _finite([m["weights_N5_us"], m["weights_N10_us"], m["frame_ms"], m["frame_reference_ms"]])
    assert m["weights_N5_us"] > 0 and m["frame_ms"] > 0
    assert m["cores"] >= 1 and isinstance(m["blas"], str) and m["cpu"]
    rows = res["tables"]["paper_vs_ours"]["rows"]
    figures = [r[0] for r in rows]
    assert "weights of 5 examples" in figures and "whole enriched pillow frame, one contact" in figures
    assert any("14 ms" in r[1] for r in rows)
    assert (experiments.output("perf") / "benchmark.txt").read_text().strip()
