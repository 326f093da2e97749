"""The experiments sampling_density (Fig. 7) and tradeoffs (speed vs accuracy of each knob),
run in-process through ``ddenrich experiment`` with tiny settings, and their helpers.

The two end-to-end tests solve a handful of coarse pillow contacts with the real pipeline
(gmsh, DOLFINx) below tmp_path and check structure and sanity: every error finite, the
leave-one-out curve not increasing on average, the mesh study's error decreasing with
refinement. Timings are only checked to be positive (measurements, never pass/fail).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
PILLOW = (ROOT / "configs" / "pillow.toml").as_posix()
CUBE = (ROOT / "configs" / "cube.toml").as_posix()


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


# -- helpers (no FEniCS) ----------------------------------------------------------------


def test_grid_points_one_per_cell():
    from ddenrich.acquisition.experiments._geometry import grid_points

    lo, hi = np.array([-1.0, -0.5]), np.array([1.0, 0.5])
    P = grid_points(lo, hi, (4, 2), 0.5, np.random.default_rng(3))
    assert P.shape == (8, 2)
    cell = (hi - lo) / [4, 2]
    idx = np.floor((P - lo) / cell).astype(int)
    assert sorted(map(tuple, idx)) == [(i, j) for i in range(4) for j in range(2)]
    # jitter 0.5: at most a quarter cell from the centre
    centres = lo + (idx + 0.5) * cell
    assert np.all(np.abs(P - centres) <= 0.25 * cell + 1e-12)
    regular = grid_points(lo, hi, (4, 2), 0.0, np.random.default_rng(1))  # jitter 0: the cell centres
    np.testing.assert_allclose(regular[:4, 0], lo[0] + (np.arange(4) + 0.5) * cell[0])
    np.testing.assert_allclose(regular[::4, 1], lo[1] + (np.arange(2) + 0.5) * cell[1])


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_scene_toml_round_trip():
    from ddenrich.acquisition.experiments._scenes import scene_toml, set_keys
    from ddenrich.acquisition.scene.config import load_scene, parse_scene

    cfg = load_scene(PILLOW)
    d = set_keys(cfg.to_dict(), {"mesh.fine_size": 0.012, "stamp.resolution": None})
    d["sites"]["points"] = [[0.0, 0.0, 0.12], [0.1, 0.05, 0.12]]
    text = scene_toml(d, "a header\nwith two lines")
    back = parse_scene(tomllib.loads(text))
    assert back.to_dict() == parse_scene(d).to_dict()
    assert back.mesh.fine_size == 0.012 and back.stamp.resolution == cfg.stamp.resolution
    assert len(back.object.layers) == 1 and back.patterns[1].kind == "shear"


def test_elbow_and_subsets():
    from ddenrich.acquisition.experiments._loo import default_sizes, draw_subsets, elbow

    N = np.arange(2, 31)
    assert elbow(N, 1.0 / N) in range(3, 9)  # a sharp knee near the start
    assert elbow(N, N.astype(float)) is None  # increasing: no elbow
    assert elbow(N, 1.0 - N / 30.0) is None  # a straight line: nothing below the chord
    sizes = default_sizes(30)
    assert sizes[0] == 2 and sizes[-1] == 30 and sizes == sorted(set(sizes))
    rng = np.random.default_rng(0)
    sub = draw_subsets(30, sizes, 3, rng)
    assert all(len(v) == (1 if n == 30 else 3) for n, v in sub.items())
    assert all(len(np.unique(i)) == n for n, v in sub.items() for i in v)
    groups = np.repeat(np.arange(10), 3)
    g = draw_subsets(30, [1, 2, 10], 2, rng, groups=groups)
    assert set(g) == {3, 6, 30}
    for n, v in g.items():  # whole groups only
        for idx in v:
            assert np.all(np.bincount(groups[idx])[np.unique(groups[idx])] == 3)


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_common_frame_and_stamp_difference():
    from ddenrich.acquisition.experiments._stats import stamp_difference
    from ddenrich.acquisition.experiments.tradeoffs import common_frame

    for n in ([0, 0, 1.0], [1.0, 0, 0], [0.3, -0.4, 0.8]):
        B = common_frame(n)
        np.testing.assert_allclose(B.T @ B, np.eye(3), atol=1e-12)
        assert np.linalg.det(B) == pytest.approx(1.0)
        np.testing.assert_allclose(B[:, 2], np.asarray(n) / np.linalg.norm(n))
    np.testing.assert_allclose(common_frame([0, 0, 1.0]), np.eye(3), atol=1e-15)
    rng = np.random.default_rng(0)
    a = rng.standard_normal((6, 6, 3))
    m = np.ones((6, 6), bool)
    m2 = m.copy()
    m2[0] = False
    diff, rms, share = stamp_difference(a + 0.1, m2, a, m)  # over the nodes both cover
    assert diff == pytest.approx(0.1 * math.sqrt(3)) and share == pytest.approx(30 / 36)
    assert rms == pytest.approx(math.sqrt((a[1:] ** 2).sum() / 30))
    assert stamp_difference(a, ~m, a, m)[0] == math.inf


# -- the experiments end to end (real solves) -------------------------------------------


@pytest.mark.fenics
def test_sampling_density_tiny(experiments):
    body = f"""kind = "sampling_density"
scene = "{PILLOW}"
coarse_size = 0.03
fine_size = 0.03
degree = 1
resolution = 12
depths = [0.01, 0.02]
grid = [3, 1]
draws = 2
fit_grid = 5
dpi = 40
"""
    res = experiments.run("sd", body)
    m = res["metrics"]
    assert m["examples"] == 6 and m["contact_points"] == 3 and m["failed_examples"] == 0
    assert m["detail_rms"] > 0 and m["acquisition_solve_seconds"] > 0
    curve = res["tables"]["curve"]
    cols = curve["columns"]
    rows = np.array(curve["rows"], dtype=float)
    assert rows[0, 0] == 2 and rows[-1, 0] == 6 and rows[-1, 1] == 1  # all examples: one draw
    for metric in ("ncc", "ncc+magnitude"):
        for blend in ("rbf", "shepard"):
            j = cols.index(f"{metric} / {blend} mean [mm]")
            e = rows[:, j]
            assert np.all(np.isfinite(e)) and np.all(e > 0)
            # at most the examples' RMS detail (a very narrow kernel predicts no detail) ...
            assert np.all(e <= 1e3 * m["detail_rms"] * 1.2)
            # ... and not increasing on average (the second half below the first)
            assert e[len(e) // 2:].mean() <= e[:len(e) - len(e) // 2].mean() * 1.05
            assert _finite(m[f"loo_all_{metric}_{blend}"])
    by_depth = res["tables"]["by_depth"]
    assert len(by_depth["rows"]) == 4 and all(_finite(v) for r in by_depth["rows"] for v in r[4:])
    assert 0.0 <= m["magnitude_wins_share_rbf"] <= 1.0
    assert (experiments.output("sd") / "loo_vs_examples.png").is_file()
    assert (experiments.output("sd") / "scene.toml").is_file()
    # a rerun solves nothing (resumed from the experiment's database)
    res2 = experiments.run("sd", body)
    assert res2["metrics"]["examples"] == 6
    assert res2["tables"]["curve"]["rows"] == curve["rows"]


@pytest.mark.fenics
def test_tradeoffs_tiny(experiments):
    body = f"""kind = "tradeoffs"
scene = "{PILLOW}"
cube_scene = "{CUBE}"
coarse_size = 0.03
depths = [0.01]
mesh_variants = [[0.03, 1], [0.02, 1]]
mesh_reference = [0.015, 1]
graded_variants = [[0.03, 1]]
grid = [2, 1]
example_depths = [0.01, 0.02]
fine_size = 0.03
resolution_max = 17
resolutions = [5, 9]
loo_resolution = 9
site_orders = [1, 3]
deformation_orders = [1, 2]
cube_coarse_size = 0.3
repeats = 3
timing_sizes = [2, 4, 20]
draws = 2
fit_grid = 4
dpi = 40
"""
    res = experiments.run("to", body)
    m, t = res["metrics"], res["tables"]
    # mesh: finite errors, the fine displacement's decreasing with refinement, none for the reference
    e1, e2 = m["mesh_fine_error_h0.03_P1"], m["mesh_fine_error_h0.02_P1"]
    assert _finite(e1) and _finite(e2) and e2 < e1
    assert _finite(m["mesh_detail_error_h0.02_P1"]) and _finite(m["mesh_force_error_h0.02_P1"])
    assert m["mesh_seconds_h0.02_P1"] > 0 and m["mesh_reference_dofs"] > m["mesh_dofs_h0.03_P1"]
    rows = t["mesh"]["rows"]
    assert rows[-1][0].endswith("(reference)") and rows[-1][8] == 0.0 and rows[-1][9] == 0.0
    # graded vs uniform: both solved, finite differences (at fine = coarse size both meshes are alike)
    g = t["graded"]["rows"][0]
    assert g[1] > 0 and g[2] > 0 and all(_finite(v) for v in g[5:11])
    # orders: purity in [0, 1] for every N_rho, a LOO error for every pair
    assert all(0.0 < m[f"orders_cube_purity_Nrho{n}"] <= 1.0 for n in (1, 3))
    loo = np.array([r[1:] for r in t["orders_loo"]["rows"]], dtype=float)
    assert loo.shape == (2, 2) and np.all(np.isfinite(loo)) and np.all(loo > 0)
    assert all(r[5] > 0 for r in t["orders_runtime"]["rows"])  # frame times
    # resolution: the lookup error falls with G and vanishes at G_max (the same grid)
    assert m["resolution_error_G9"] < m["resolution_error_G5"]
    assert m["resolution_error_G17"] < 1e-12
    # examples: finite errors, weights timed for every N
    ex = t["examples_loo"]["rows"]
    assert ex[0][0] == 2 and ex[-1][0] == 4 and all(_finite(r[2]) for r in ex)
    assert [r[0] for r in t["examples_runtime"]["rows"]] == [2, 4, 20]
    assert all(r[1] > 0 for r in t["examples_runtime"]["rows"])
    out = experiments.output("to")
    for name in ("mesh", "graded", "orders", "resolution", "examples", "overview"):
        assert (out / f"{name}.png").is_file()


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_tradeoffs_config_errors(experiments, capsys):
    assert experiments.main("bad", 'kind = "tradeoffs"\nstudies = ["mesh", "speed"]\n') == 2
    assert "speed" in capsys.readouterr().err
    assert experiments.main("bad2", 'kind = "tradeoffs"\nresolution_max = 97\nresolutions = [10]\n') == 2
    assert "resolutions" in capsys.readouterr().err
    assert experiments.main("bad3", 'kind = "sampling_density"\nmetrics = ["ncc", "l2"]\n') == 2
    assert "metrics" in capsys.readouterr().err
    assert experiments.main("bad4", 'kind = "tradeoffs"\nblend = "gauss"\n') == 2
    err = capsys.readouterr().err
    assert "blend" in err and "'rbf'" in err


@pytest.mark.fenics
def test_convergence_tiny(experiments):
    """Three P1 levels of a coarsened pillow at one contact: the reference scores 0, the
    errors are finite, the finer level is closer to the reference than the coarser one,
    and the ladder's changes are the pooled differences of consecutive levels."""
    body = f"""kind = "convergence"
scene = "{PILLOW}"
points = [[0.05, 0.03, 0.12]]
press_depths = [0.01]
drag_depth = 0.01
drags = [0.01]
levels = [["coarse", "mesh.coarse_size=0.03", "mesh.fine_size=0.03", "mesh.far_size=0.03", "mesh.degree=1"],
          ["middle", "mesh.coarse_size=0.03", "mesh.fine_size=0.02", "mesh.far_size=0.03", "mesh.degree=1"],
          ["fine", "mesh.coarse_size=0.03", "mesh.fine_size=0.012", "mesh.far_size=0.03", "mesh.degree=1"]]
"""
    res = experiments.run("conv", body)
    m, t = res["metrics"], res["tables"]
    assert m["error_fine"] == 0.0
    assert _finite(m["error_coarse"]) and _finite(m["error_middle"])
    assert 0.0 < m["error_middle"] < m["error_coarse"]
    rows = {r[0]: r for r in t["levels"]["rows"]}
    assert rows["fine"][3] == 2 and rows["fine"][4] == 0  # a press depth and a drag, none failed
    assert all(r[6] > 0 for r in rows.values())  # CPU seconds recorded
    steps = t["changes"]["rows"]
    assert [s[0] for s in steps] == ["coarse -> middle", "middle -> fine"]
    assert steps[1][1] == pytest.approx(m["error_middle"])  # the last step is against the reference itself
    assert m["last_change"] == steps[1][1] and m["converged"] == (steps[1][1] <= 0.05)


@pytest.mark.fenics  # the experiment's config check loads the acquisition library
def test_convergence_levels_are_checked(experiments):
    body = f"""kind = "convergence"
scene = "{PILLOW}"
points = [[0.05, 0.03, 0.12]]
levels = [["a", "mesh.degree=1"], ["a", "mesh.degree=2"]]
"""
    assert experiments.main("bad", body) == 2
    body2 = body.replace('["a", "mesh.degree=2"]', '["b", "mesh.degree 2"]')
    assert experiments.main("bad2", body2) == 2
