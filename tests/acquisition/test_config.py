"""Scene configs: every shipped config validates; bad ones name the key path."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import pytest

from ddenrich.acquisition import ConfigError
from ddenrich.acquisition.scene.config import load_scene, parse_scene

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
    .venv/bin/python -m ddenrich.acquisition.scene.config > docs/CONFIG.md"""
    from ddenrich.acquisition.scene.config import _markdown_reference

    doc = CONFIGS.parent / "docs" / "CONFIG.md"
    assert doc.read_text() == _markdown_reference()


def test_a_utf8_byte_order_mark_is_accepted(tmp_path):
    """Windows editors save UTF-8 with a byte-order mark: the same scene as without it."""
    plain = (CONFIGS / "pillow.toml").read_bytes()
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + plain)
    assert load_scene(bom).to_dict() == load_scene(CONFIGS / "pillow.toml").to_dict()


def test_a_latin1_file_is_refused_at_the_line_and_column_of_its_byte(tmp_path):
    """The position in the message is the one of the first non-UTF-8 byte, counted here by hand."""
    text = (CONFIGS / "pillow.toml").read_text().replace('description = "A', 'description = "Un caf\u00e9: a',
                                                         1)
    path = tmp_path / "latin.toml"
    path.write_bytes(text.encode("latin-1"))
    line = next(i for i, t in enumerate(text.splitlines(), start=1) if "\u00e9" in t)
    column = text.splitlines()[line - 1].index("\u00e9") + 1
    with pytest.raises(ConfigError) as info:
        load_scene(path)
    assert info.value.source == str(path) and info.value.path == ""
    assert f"got the byte 0xe9 at line {line}, column {column}, which is not UTF-8" in str(info.value)


def test_a_folder_and_a_database_are_not_scenes(tmp_path):
    (tmp_path / "scene.toml").mkdir()
    with pytest.raises(IsADirectoryError,
                       match="scene config .*scene.toml.*expected a TOML file, got a folder"):
        load_scene(tmp_path / "scene.toml")
    db = tmp_path / "db.h5"
    db.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(64))
    with pytest.raises(ConfigError, match="expected a TOML text file, got an HDF5 file"):
        load_scene(db)
