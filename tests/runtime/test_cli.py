"""`ddenrich fit` and `ddenrich enrich` in-process (main([...]) -> exit code)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from ddenrich.acquisition.cli import main
from ddenrich.database import ExampleDatabase

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def db_path(tmp_path, syn, slab, slab_examples):
    ex, extra = slab_examples
    return syn.make_database(tmp_path / "slab.h5", slab, ex, extra)


def test_fit_writes_model_and_figure(db_path, capsys):
    assert main(["fit", str(db_path), "--grid", "5", "--metric", "ncc+magnitude", "--top-k", "4"]) == 0
    out = capsys.readouterr().out
    assert "fitted 12 examples" in out and "sigma_rho =" in out
    png = db_path.parent / "figures" / "slab_fit.png"
    assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with ExampleDatabase.open(db_path) as db:
        arrays, attrs = db.read_model()
    assert arrays["loo_errors"].shape == (5, 5) and attrs["metric"] == "ncc+magnitude" and attrs["top_k"] == 4
    m = re.search(r"sigma_rho = ([0-9.e+-]+)", out)
    assert float(m.group(1)) == pytest.approx(attrs["sigma_rho"], rel=1e-3)


def test_fit_dry_run_and_brute_force_write_nothing(db_path, capsys, tmp_path):
    assert main(["fit", str(db_path), "--grid", "3", "--dry-run", "--brute-force", "--no-figure"]) == 0
    assert "dry run: nothing written" in capsys.readouterr().out
    with ExampleDatabase.open(db_path) as db:
        assert db.read_model() is None


def test_fit_holds_out_whole_points_with_cv_point(db_path, capsys):
    """--cv point: the 12 slab examples sit at 4 contact points; the fit says so and stores it,
    and its error is larger than leave-one-out's (the same point's loads are held out too)."""
    assert main(["fit", str(db_path), "--grid", "5", "--cv", "point"]) == 0
    out = capsys.readouterr().out
    assert "leave-one-point-out over 4 points" in out
    with ExampleDatabase.open(db_path) as db:
        point = db.read_model()[1]
    assert main(["fit", str(db_path), "--grid", "5", "--cv", "example"]) == 0
    assert "(masked stamp error, length units; leave-one-out)" in capsys.readouterr().out
    with ExampleDatabase.open(db_path) as db:
        example = db.read_model()[1]
    point, example = point["info"], example["info"]
    assert point["cv"] == "point" and point["cv_points"] == 4 and example["cv"] == "example"
    assert point["loo_error"] > example["loo_error"]


def test_fit_through_the_scene_config(tmp_path, syn, slab, slab_examples, capsys):
    ex, extra = slab_examples
    text = (ROOT / "configs" / "pillow.toml").read_text()
    text = re.sub(r'output = "runs/pillow"', f'output = "{(tmp_path / "run").as_posix()}"', text)
    text += "\n" if "[fit]" in text else ""
    scene = tmp_path / "pillow.toml"
    scene.write_text(text.replace('metric = "ncc"', 'metric = "ncc+magnitude"').replace("[fit]",
                                                                                        "[fit]\ngrid = 4"))
    (tmp_path / "run").mkdir()
    syn.make_database(tmp_path / "run" / "pillow.h5", slab, ex, extra)
    assert main(["fit", str(scene)]) == 0
    out = capsys.readouterr().out
    assert "ncc+magnitude" in out and (tmp_path / "run" / "figures" / "pillow_fit.png").exists()
    with ExampleDatabase.open(tmp_path / "run" / "pillow.h5") as db:
        assert db.read_model()[1]["metric"] == "ncc+magnitude"


def test_fit_errors_become_exit_codes(tmp_path, capsys):
    assert main(["fit", str(tmp_path / "missing.h5")]) == 2
    assert "does not exist" in capsys.readouterr().err
    empty = tmp_path / "empty.h5"
    ExampleDatabase.create(empty, fsync=False).close()
    assert main(["fit", str(empty)]) == 1
    assert "expected at least one usable example" in capsys.readouterr().err


def test_enrich_writes_offsets(db_path, tmp_path, capsys):
    assert main(["fit", str(db_path), "--grid", "4", "--no-figure", "--metric", "ncc+magnitude"]) == 0
    out = tmp_path / "e.npz"
    assert main(["enrich", str(db_path), "--contact", "0.5", "0.5", "0.0", "--contact", "0.2", "0.7", "0.0",
                 "--slide", "0.05", "0.0", "0.0", "--frames", "3", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "enriched 3 frame(s)" in text and "ms per frame" in text
    z = np.load(out)
    S = z["surface_points"].shape[0]
    assert z["offsets"].shape == (3, S, 3) and z["weights"].shape == (3, 2, 12) and z["frames"].shape == (3,
                                                                                                          2,
                                                                                                          3,
                                                                                                          3)
    assert np.isfinite(z["offsets"]).all() and np.abs(z["offsets"]).max() > 0
    np.testing.assert_allclose(z["contact_points"][-1][0], [0.55, 0.5, 0.0], atol=1e-12)
    # from a displacement file and at a stored example's contact
    with ExampleDatabase.open(db_path) as db:
        key = db.select("ok")[0]
        M = db.object("slab").points.shape[0]
    np.save(tmp_path / "u.npy", np.zeros((M, 3)))
    assert main(["enrich", str(db_path), "--example", key, "--displacement", str(tmp_path / "u.npy"),
                 "--out", str(out)]) == 0
    assert np.load(out)["offsets"].shape == (1, S, 3)


def test_enrich_errors(db_path, tmp_path, capsys):
    assert main(["enrich", str(db_path)]) == 1
    assert "ddenrich fit" in capsys.readouterr().err
    assert main(["fit", str(db_path), "--grid", "3", "--no-figure"]) == 0
    assert main(["enrich", str(db_path), "--vertex", "999999"]) == 2
    assert "--vertex: expected surface vertex indices" in capsys.readouterr().err
    assert main(["enrich", str(db_path), "--contact", "0.5", "0.5", "9.0"]) == 2  # bad input, as everywhere
    assert "contact_point: expected a point on the bound surface" in capsys.readouterr().err
    np.save(tmp_path / "bad.npy", np.zeros((3, 3)))
    assert main(["enrich", str(db_path), "--displacement", str(tmp_path / "bad.npy")]) == 1
    assert "displacement: expected an array of shape" in capsys.readouterr().err
