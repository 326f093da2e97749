"""The ``transfer`` and ``cut`` experiments, run in-process through ``ddenrich experiment``
on tiny scenes (a cube of edge 2 and a 3 x 2 x 0.8 pillow, P1 fine meshes of size 0.1),
and their helpers.

The two experiments share one output folder (the ``shared_experiments`` fixture), so the
cube source is acquired once. Checked: every reported number is finite, no prediction holds a NaN, the
transferred error of an easy case (the same cube, presses between the source's depths) is
below the no-enrichment baseline 1, and the uncut examples enrich the cut pillow with finite
offsets near and far from the slot.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.scenes import TINY_CUBE, press, tiny_cube, tiny_pillow


@pytest.fixture(scope="module")
def scenes(shared_experiments):
    """The tiny cube and slab scene files beside the module's experiment configs."""
    f = shared_experiments.folder
    tiny_cube(f, name="cube", sites={"points": TINY_CUBE["sites"]["points"]}, solver=None, output=None,
              patterns=[press(0.05, 0.1, 0.15)], **{"mesh.fine_size": 0.1})
    tiny_pillow(f, name="slab", output=None)
    return shared_experiments


def _finite_numbers(metrics: dict) -> bool:
    return all(math.isfinite(v) for v in metrics.values() if isinstance(v, float))


# -- helpers (no solves) ------------------------------------------------------------------


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_parse_override_and_relative_error():
    from ddenrich.acquisition.experiments._scenes import parse_override
    from ddenrich.acquisition.experiments._stats import relative_error

    assert parse_override("mesh.fine_size=0.01") == ("mesh.fine_size", 0.01)
    assert parse_override('patterns=[{kind = "press", depths = [0.02]}]') == (
        "patterns", [{"kind": "press", "depths": [0.02]}])
    for bad in ("mesh.fine_size", "=1", "mesh.fine_size=[1,"):
        with pytest.raises(ValueError, match="section.key=value|TOML|dotted"):
            parse_override(bad)
    rng = np.random.default_rng(0)
    true = rng.normal(size=(6, 6, 3))
    mask = np.ones((6, 6), bool)
    mask[0] = False
    assert relative_error(np.zeros_like(true), true, mask) == pytest.approx(1.0)  # no enrichment
    assert relative_error(true, true, mask) == 0.0
    assert relative_error(2 * true, true, mask) == pytest.approx(1.0)
    zero = np.zeros_like(true)
    assert relative_error(zero, zero, mask) == 0.0 and relative_error(true, zero, mask) == math.inf


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_restamp_turns_a_stamp_about_the_normal_and_slot_distance():
    from ddenrich.acquisition.experiments._stats import restamp
    from ddenrich.acquisition.experiments.cut import slot_distance
    from ddenrich.runtime import stamp_coordinates

    R, G = 1.0, 9
    phi = stamp_coordinates(R, G)
    X, Y = np.meshgrid(phi, phi, indexing="ij")
    stamp = np.stack([X, 2 * Y, X * Y], axis=-1)  # a field written in frame B0
    mask = np.ones((G, G), bool)
    B0 = np.eye(3)
    B1 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # b_x' = y, b_y' = -x
    moved, cover = restamp(stamp, mask, R, B0, B1)
    assert cover.all()
    # node (phi, varphi) of B1 is the world point (-varphi, phi); the vector rewritten in B1
    world = np.stack([-Y, X, np.zeros_like(X)], axis=-1)
    expect = np.stack([world[..., 0], 2 * world[..., 1], world[..., 0] * world[..., 1]], axis=-1) @ B0.T @ B1
    np.testing.assert_allclose(moved, expect, atol=1e-12)
    back, _ = restamp(moved, cover, R, B1, B0)
    np.testing.assert_allclose(back, stamp, atol=1e-12)
    d = slot_distance([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [0.0, 3.0, 1.0], [2.0, 3.0, 0.0]], (0.0, 0.0), 2.0,
                      2.0)
    np.testing.assert_allclose(d, [0.0, 1.0, 2.0, math.hypot(1.0, 2.0)])


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_bad_overrides_are_config_errors(scenes, capsys):
    cube = (scenes.folder / "cube.toml").as_posix()
    assert scenes.main("bad1", f'kind = "transfer"\n[[experiment.cases]]\nname = "x"\nsource = "{cube}"\n'
                               f'target = "{cube}"\noverrides = ["mesh.fine_size"]\n') == 2
    assert "overrides" in capsys.readouterr().err
    # a valid string that makes an invalid scene: named by its key path, before any solve
    assert scenes.main("bad2", f'kind = "transfer"\n[[experiment.cases]]\nname = "x"\nsource = "{cube}"\n'
                               f'target = "{cube}"\ntarget_overrides = ["mesh.fine_size=5.0"]\n') == 2
    err = capsys.readouterr().err
    assert "experiment.cases[0].target_overrides" in err and "fine_size" in err
    runs = scenes.folder / "runs" / "_scenes"
    assert not runs.exists() or not any(runs.glob("cube-*/*.h5"))


# -- the experiments ----------------------------------------------------------------------


@pytest.mark.fenics
def test_transfer_between_cubes(scenes):
    cube = (scenes.folder / "cube.toml").as_posix()
    body = f"""kind = "transfer"
figure_examples = 2

[[experiment.cases]]
name = "easy"
label = "cube -> same cube, between depths"
source = "{cube}"
target = "{cube}"
target_overrides = ["scene.name='cube-b'", "sites.points=[[0.0, 0.0, 2.0]]",
                    'patterns=[{{kind = "press", depths = [0.075, 0.125]}}]']

[[experiment.cases]]
name = "bigger"
source = "{cube}"
target = "{cube}"
target_overrides = ["scene.name='cube-c'", "object.edge=2.4", "sites.points=[[0.2, 0.1, 2.4]]",
                    'patterns=[{{kind = "press", depths = [0.1]}}]']
"""
    res = scenes.run("transfer", body)
    m = res["metrics"]
    assert _finite_numbers(m)
    assert m["nonfinite_predictions"] == 0
    assert m["easy_examples"] == 2 and m["easy_failed"] == 0 and m["bigger_examples"] == 1
    # the easy case: the same object and contact, depths between the source's: better than no enrichment
    assert m["easy_rbf_transfer_median"] < 1.0
    assert m["easy_best_single_median"] < 1.0
    for key in ("easy_rbf_loo_median", "easy_shepard_transfer_median", "bigger_rbf_transfer_median",
                "easy_runtime_median"):
        assert isinstance(m[key], float) and m[key] >= 0.0
    rows = res["tables"]["examples"]["rows"]
    assert len(rows) == 3 and all(isinstance(r[6], float) and math.isfinite(r[6]) for r in rows)
    out = scenes.output("transfer")
    assert {"stamps_easy.png", "stamps_bigger.png", "summary.png"} <= {p.name for p in out.iterdir()}


@pytest.mark.fenics
def test_cut_pillow_with_uncut_examples(scenes):
    slab = (scenes.folder / "slab.toml").as_posix()
    body = f"""kind = "cut"
source = "{slab}"
centre = [0.6, 0.0]
length = 0.8
width = 0.1
depth = 0.3
points = [[0.6, 0.25, 0.8], [-0.9, 0.0, 0.8]]
target_overrides = ['patterns=[{{kind = "press", depths = [0.1]}}]']
figure_examples = 2
"""
    res = scenes.run("cut", body)
    m = res["metrics"]
    assert m["nan_count"] == 0 and m["failed"] == 0 and m["examples"] == 2
    assert m["runtime_offsets_finite"] is True and m["slot_wall_vertices"] > 0
    assert _finite_numbers(m)
    for key in ("rbf_near_median", "rbf_far_median", "shepard_near_median", "cut_changes_detail_near_median",
                "cut_changes_detail_far_median", "runtime_max_offset_over_true_max"):
        assert isinstance(m[key], float) and math.isfinite(m[key]), key
    # (how much the cut changes the true detail is not asserted: on meshes this coarse the
    # detail u_fine - u_coarse depends on which coarse nodes the contact patch catches, and
    # the cut remeshes the whole object)
    near_far = {r[1] for r in res["tables"]["contacts"]["rows"]}
    assert near_far == {"near", "far"}
    out = scenes.output("cut")
    assert {"stamps.png", "offsets.png"} <= {p.name for p in out.iterdir()}
