"""``ddenrich inspect``: the summary, the failures, JSON, errors, and a numpy+h5py-only import."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

from ddenrich.acquisition.cli import main
from ddenrich.database import ExampleDatabase
from ddenrich.runtime import BlendModel, ExampleSet


@pytest.fixture
def db_path(tmp_path, build):
    path = tmp_path / "pillow.h5"
    scene = {"scene": {"name": "pillow", "units": "m"}}
    with ExampleDatabase.create(path, scene=scene, scene_toml='[scene]\nname = "pillow"\n',
                                versions={"dolfinx": "0.11.0", "gmsh": "4.15.2"}) as db:
        db.write_object(build.make_object(labels=np.arange(20) % 4, acquisition_vertices=[1, 6, 11, 16]))
        for i in range(7):
            db.add_example(build.make_example(i))
        db.add_example(build.make_example(7, status="failed"))
        # a real model of the 7 ok examples (inspect loads it as the runtime will), with a fit's info
        model = BlendModel.fit(ExampleSet.from_database(db), 0.125, 0.25, blend="rbf")
        attrs = model.attrs()
        attrs["info"].update(loo_error=3.5e-4, at_grid_edge=False)
        db.write_model(model.to_arrays(), attrs)
    return path


def test_summary(db_path, capsys):
    assert main(["inspect", str(db_path)]) == 0
    out = capsys.readouterr().out
    for text in ["schema 1", "scene      pillow", "dolfinx 0.11.0", "gmsh 4.15.2",
                 "object     pillow: 40 quadrature points, 20 surface vertices, 20 triangles; 4 regions",
                 "4 acquisition points", "examples   8 (7 ok, 1 failed)",
                 "press", "shear", "model      fitted", "sigma_rho            0.125",
                 "info.loo_error       0.00035", "info.at_grid_edge    False",
                 "example_keys         (list of 7)", "coefficients (7, 8, 8, 3) float64"]:
        assert text in out, (text, out)
    assert "STALE" not in out


def test_examples_and_failures(db_path, build, capsys):
    assert main(["inspect", str(db_path), "--examples", "--failed"]) == 0
    out = capsys.readouterr().out
    for i in range(8):
        assert build.make_example(i).key in out
    assert "failed examples: 1" in out
    assert "reason                   newton diverged" in out and "last_converged_load      0.004" in out
    assert "min_det_F                nan" in out


def test_json(db_path, capsys):
    assert main(["inspect", str(db_path), "--json", "--failed", "--examples"]) == 0
    s = json.loads(capsys.readouterr().out)  # strict JSON: NaN became null
    assert s["examples"]["ok"] == 7 and s["examples"]["failed"] == 1
    assert s["objects"][0]["regions"] == {"0": 5, "1": 5, "2": 5, "3": 5}
    assert s["model"]["attrs"]["sigma_u"] == 0.25 and s["model"]["stale"] is False
    assert s["failed_list"][0]["diagnostics"]["min_det_F"] is None
    assert len(s["example_list"]) == 8


def test_stale_model_is_flagged(db_path, build, capsys):
    with ExampleDatabase.open(db_path, "a") as db:
        db.add_example(build.make_example(9))
    assert main(["inspect", str(db_path)]) == 0
    out = capsys.readouterr().out
    assert "STALE" in out and "refit" in out


def test_errors(tmp_path, capsys):
    assert main(["inspect", str(tmp_path / "none.h5")]) == 2
    assert "none.h5" in capsys.readouterr().err
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = 1
    assert main(["inspect", str(foreign)]) == 1
    err = capsys.readouterr().err
    assert "foreign.h5" in err and "not a ddenrich example database" in err


BLOCKER = textwrap.dedent("""
    import sys
    BLOCKED = {"dolfinx", "gmsh", "sklearn", "matplotlib", "petsc4py", "mpi4py", "meshio", "scipy", "basix",
               "ufl"}
    class Block:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"{name} is blocked in this test")
    sys.meta_path.insert(0, Block())
""")


def test_inspect_needs_only_numpy_and_h5py(db_path):
    code = BLOCKER + textwrap.dedent(f"""
        import argparse
        from ddenrich.acquisition.commands import inspect
        inspect.run(argparse.Namespace(db={str(db_path)!r}, examples=True, failed=True, json=False))
        heavy = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
        assert not heavy, heavy
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "examples   8 (7 ok, 1 failed)" in r.stdout


def test_cli_inspect_needs_only_numpy_and_h5py(db_path):
    """Through the CLI entry point, which imports every subcommand module to build --help."""
    code = BLOCKER + ("from ddenrich.acquisition.cli import main\nsys.exit(main(['inspect', "
                      f"{str(db_path)!r}]))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "examples   8 (7 ok, 1 failed)" in r.stdout
