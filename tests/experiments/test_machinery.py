"""The experiments' shared machinery without solves: scene variants, statistics, option checks,
registered parts, figures."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ddenrich.acquisition.scene._schema import ConfigError, Registry
from ddenrich.acquisition.scene.config import load_scene

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_scene_variant_applies_changes_overrides_and_shares():
    from ddenrich.acquisition.experiments._scenes import scene_variant

    pillow, cube = load_scene(ROOT / "configs" / "pillow.toml"), load_scene(ROOT / "configs" / "cube.toml")
    v = scene_variant(cube, {"mesh.coarse_size": 0.3, "stamp.resolution": None,
                             "sites.points": np.array([[0, 0, 2.0]])},
                      overrides=("mesh.fine_size=0.05", 'patterns=[{kind = "press", depths = [0.01]}]'),
                      share_from=pillow, share=("tool",))
    assert v.mesh.coarse_size == 0.3 and v.mesh.fine_size == 0.05
    assert v.stamp.resolution == cube.stamp.resolution  # None keeps the base's value
    assert [p.kind for p in v.patterns] == ["press"] and list(v.patterns[0].params.depths) == [0.01]
    assert v.tool.params.radius == pillow.tool.params.radius
    assert v.output.paraview is False and v.output.figures is False
    assert cube.mesh.coarse_size != 0.3  # the base is not changed
    with pytest.raises(ConfigError) as err:
        scene_variant(cube, overrides=("mesh.fine_size=50.0",), where="experiment.overrides")
    assert err.value.path == "experiment.overrides" and "fine_size" in str(err.value)


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_override_scene_caps_the_fine_size(tmp_path):
    from ddenrich.acquisition.experiments._scenes import override_scene, write_scene

    pillow = load_scene(ROOT / "configs" / "pillow.toml")
    small = override_scene(pillow, coarse_size=pillow.mesh.fine_size / 2, regions=3)
    assert small.mesh.fine_size == small.mesh.coarse_size == pillow.mesh.fine_size / 2
    assert small.sites.regions == 3
    back = write_scene(small, tmp_path / "scene.toml", header="a header")
    assert back.mesh.coarse_size == small.mesh.coarse_size and back.sites.regions == 3
    assert (tmp_path / "scene.toml").read_text().startswith("# a header")


def test_surface_samples_are_uniform_by_area_and_inside_their_triangles():
    from ddenrich.acquisition.experiments._geometry import surface_samples

    # two triangles in the plane z = 0 (areas 1/2 and 3/8) and a third, not allowed, far away
    P = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0.25, 1, 0], [5, 5, 5], [6, 5, 5], [5, 6, 5]], float)
    T = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6]])
    rng = np.random.default_rng(3)
    allowed = np.array([True] * 4 + [False] * 3)
    X, t = surface_samples(P, T, 20000, rng, allowed=allowed)
    assert set(np.unique(t)) == {0, 1}
    assert np.mean(t == 0) == pytest.approx(0.5 / (0.5 + 0.375), abs=0.015)  # areas 1/2 and 3/8
    for k in (0, 1):  # barycentric coordinates of every sample in [0, 1]
        A, B, C = P[T[k]]
        M = np.column_stack([B - A, C - A])[:2]
        uv = np.linalg.solve(M, (X[t == k] - A)[:, :2].T).T
        assert (uv >= -1e-12).all() and (uv.sum(axis=1) <= 1 + 1e-12).all()
    assert np.allclose(X[:, 2], 0.0)
    with pytest.raises(ValueError, match="no allowed triangle"):
        surface_samples(P, T, 3, rng, allowed=np.zeros(7, bool))


def test_masked_statistics_against_direct_sums():
    from ddenrich.acquisition.experiments._stats import masked_rms, pooled_rms, ratio_summary

    rng = np.random.default_rng(1)
    stamps = rng.normal(size=(3, 5, 5, 3))
    masks = rng.random((3, 5, 5)) > 0.3
    stamps[~masks] = 0.0
    for i in range(3):
        v = stamps[i][masks[i]]
        assert masked_rms(stamps, masks)[i] == pytest.approx(math.sqrt((v ** 2).sum() / len(v)))
    allv = stamps[masks]
    assert pooled_rms(stamps, masks) == pytest.approx(math.sqrt((allv ** 2).sum() / len(allv)))
    assert pooled_rms(stamps, np.zeros_like(masks)) == 0.0 and masked_rms(stamps[0], np.zeros((5, 5),
                                                                                              bool)) == 0.0
    errors = rng.random(41) * 2
    s = ratio_summary(list(errors) + [math.inf, math.nan])
    assert s["n"] == 42 and s["worst"] == math.inf  # inf is a (worst) error, NaN is no sample
    assert s["median"] == pytest.approx(np.median(list(errors) + [math.inf]))
    assert s["below"] == int((errors < 1).sum()) and s["improved"] == pytest.approx(s["below"] / 42)
    assert ratio_summary(errors)["p90"] == pytest.approx(np.percentile(errors, 90))
    assert ratio_summary([]) == {"n": 0, "median": None, "p90": None, "best": None, "worst": None, "below": 0,
                                 "improved": None}


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_option_checks_name_what_is_allowed():
    from ddenrich.acquisition.experiments._options import (
        choices,
        model_key,
        model_specs,
        one_of,
        parse_model,
        registered,
        scene_overrides,
    )
    from ddenrich.runtime import BLENDS, METRICS

    assert choices(METRICS)(("ncc",)) is None and "l2" in choices(METRICS)(("ncc", "l2"))
    assert choices(BLENDS)(("rbf",
                            "rbf")) == "distinct values" and choices(BLENDS)(()) == "at least one entry"
    assert one_of(BLENDS)("shepard") is None and "'rbf'" in one_of(BLENDS)("gauss")
    reg = Registry("probe")
    reg.register("a", object, "first")(lambda: None)
    assert registered(reg)(("a",)) is None and "(got 'b')" in registered(reg)(("b",))
    assert scene_overrides(("mesh.fine_size=0.1",)) is None
    assert "TOML" in scene_overrides(("mesh.fine_size=[1,",))
    assert parse_model("shepard/ncc+magnitude") == ("shepard",
                                                    "ncc+magnitude") and parse_model("rbf") == ("rbf", None)
    assert model_specs(("rbf", "rbf")) == "distinct models" and "blend" in model_specs(("gauss",))
    assert model_key("shepard/ncc+magnitude") == "shepard_magnitude" and model_key("rbf/ncc") == "rbf_ncc"


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_registered_parts_run_in_order_and_merge():
    from ddenrich.acquisition.experiments._options import Part, merge_parts, run_parts

    reg = Registry("study")
    calls = []

    @reg.register("one", object, "the first")
    def one(x):
        calls.append("one")
        return Part(metrics={"v": x}, tables={"t1": "T1"})

    @reg.register("two", object, "the second")
    def two(x):
        calls.append("two")
        raise ConfigError("mesh.fine_size", "a value > 0")

    parts = run_parts(reg, ["one"], 3, log=lambda *a: None)
    assert calls == ["one"]
    assert merge_parts(parts) == ({"one_v": 3}, {"t1": "T1"}, {})
    with pytest.raises(ConfigError) as err:
        run_parts(reg, ["one", "two"], 1, log=lambda *a: None)
    assert err.value.path == "experiment (two)" and "mesh.fine_size" in str(err.value)


def test_figures_are_written_as_palette_pngs(tmp_path):
    from PIL import Image

    from ddenrich.acquisition.experiments._figures import figure, placeholder, save

    fig = figure(3.0, 2.0, 50)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot([0, 1], [1, 0])
    path = save(fig, tmp_path / "a.png")
    with Image.open(path) as im:
        assert im.size == (150, 100) and im.mode == "P"
    with Image.open(placeholder(tmp_path / "b.png", "nothing", 40)) as im:
        assert im.size == (160, 80)
