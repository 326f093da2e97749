"""Scene configs: every shipped config validates; bad ones name the key path."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import pytest

from ddenrich.acquisition.config import ConfigError, load_scene, parse_scene

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _pillow() -> dict:
    with (CONFIGS / "pillow.toml").open("rb") as fh:
        return tomllib.load(fh)


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.toml")), ids=lambda p: p.name)
def test_shipped_scene_configs_validate(path):
    cfg = load_scene(path)
    assert cfg.scene.name
    # the normalised form parses back to the same config
    assert parse_scene(cfg.to_dict()) == cfg


def test_defaults_are_filled():
    cfg = load_scene(CONFIGS / "pillow.toml")
    assert cfg.solver.quadrature_degree == 4
    assert cfg.descriptors.cutoff == 5.0
    assert cfg.database_path == Path("runs/pillow/pillow.h5")


def _error(data) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        parse_scene(data)
    return info.value


def test_misspelled_key_suggests_the_nearest():
    d = _pillow()
    d["mesh"]["fine_sise"] = d["mesh"].pop("fine_size")
    err = _error(d)
    assert err.path == "mesh.fine_sise"
    assert "did you mean 'fine_size'" in str(err)


def test_unknown_shape_lists_choices():
    d = _pillow()
    d["object"]["shape"] = "pilow"
    err = _error(d)
    assert err.path == "object.shape"
    for name in ("pillow", "cube", "meniscus", "mesh"):
        assert name in str(err)


def test_shape_keys_belong_to_the_chosen_shape():
    d = _pillow()
    d["object"]["edge"] = 2.0  # a cube key on a pillow
    err = _error(d)
    assert err.path == "object.edge"


@pytest.mark.parametrize(
    "section,key,value,fragment",
    [
        ("mesh", "fine_size", -0.01, "> 0"),
        ("mesh", "fine_size", "small", "a number"),
        ("mesh", "coarse_size", float("nan"), "finite"),
        ("descriptors", "window", 0.0, "> 0"),
        ("descriptors", "site_order", 7, "[0, 6]"),
        ("mesh", "degree", 3, "one of 1, 2"),
        ("stamp", "resolution", True, "an integer"),
        ("fit", "metric", "ncc-magnitude", "did you mean"),
    ],
)
def test_bad_values_name_the_key(section, key, value, fragment):
    d = _pillow()
    d[section][key] = value
    err = _error(d)
    assert err.path == f"{section}.{key}"
    assert fragment in str(err)


def test_poisson_ratio_half_is_rejected():
    d = _pillow()
    d["object"]["material"]["nu"] = 0.5
    assert _error(d).path == "object.material.nu"


def test_pattern_errors_carry_the_list_index():
    d = _pillow()
    d["patterns"][1]["drags"] = [0.02, 0.01]
    err = _error(d)
    assert err.path == "patterns[1].drags"
    assert "increasing" in str(err)


def test_cross_field_checks():
    d = _pillow()
    d["stamp"]["radius"] = 1.0
    assert _error(copy.deepcopy(d)).path == "stamp.radius"
    d = _pillow()
    d["mesh"]["fine_size"] = 0.05
    assert _error(d).path == "mesh.fine_size"


def test_malformed_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[scene\nname = 'x'\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_scene(bad)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_scene(tmp_path / "missing.toml")


def test_config_reference_is_current():
    """docs/CONFIG.md is generated from the schema; regenerate it when a key changes:
    .venv/bin/python -m ddenrich.acquisition.config > docs/CONFIG.md"""
    from ddenrich.acquisition.config import _markdown_reference

    doc = CONFIGS.parent / "docs" / "CONFIG.md"
    assert doc.read_text() == _markdown_reference()
