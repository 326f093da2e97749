"""tests/scenes.py writes valid scenes, and its overrides do what its docstring says."""

from __future__ import annotations

import math
import tomllib

import pytest

from ddenrich.acquisition.scene.config import load_scene
from tests.scenes import TINY_CUBE, press, tiny_cube, tiny_pillow, toml_text


@pytest.mark.parametrize("write", [tiny_cube, tiny_pillow])
def test_the_tiny_scenes_are_valid_and_write_below_their_folder(tmp_path, write):
    cfg = load_scene(write(tmp_path))
    assert cfg.output_dir == tmp_path / "out" and cfg.database_path.parent == tmp_path / "out"
    assert not cfg.output.paraview and not cfg.output.figures


def test_overrides_set_remove_and_create(tmp_path):
    path = tiny_cube(tmp_path, name="other", file="x.toml", patterns=[press(0.1)], solver=None,
                     **{"mesh.fine_size": 0.1, "sites.regions": None, "fit.grid": 3})
    assert path == tmp_path / "x.toml"
    data = tomllib.loads(path.read_text())
    assert data["scene"]["name"] == "other" and data["mesh"]["fine_size"] == 0.1
    assert "regions" not in data["sites"] and "solver" not in data and data["fit"] == {"grid": 3}
    assert data["patterns"] == [{"kind": "press", "depths": [0.1]}]
    # not changed in place
    assert TINY_CUBE["mesh"]["fine_size"] == 0.25 and TINY_CUBE["sites"]["regions"] == 2
    cfg = load_scene(path)
    assert cfg.mesh.fine_size == 0.1 and cfg.sites.regions == 6 and cfg.fit.grid == 3  # 6: the default


def test_toml_text_round_trips_awkward_values():
    data = {"t": {"s": 'a "quoted" \\ back\u00e9 \n', "nan": math.nan, "inf": -math.inf, "b": True, "i": -3,
                  "f": 1e-300, "l": [[1.0, 2], []], "d": {"x": 1, "y": "z"}},
            "a": [{"k": 1}, {"k": 2}]}
    back = tomllib.loads(toml_text(data))
    assert math.isnan(back["t"].pop("nan")) and math.isnan(data["t"].pop("nan"))
    assert back == data
