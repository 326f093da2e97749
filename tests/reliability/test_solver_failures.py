"""Solver failures (issue 7): a fine solve that cannot converge is stored as failed with its
diagnostics, the batch goes on, `ddenrich inspect --failed` lists it, and a rerun with
repaired robustness settings and ``--retry-failed`` solves only the failed tasks.

Real gmsh meshes, DOLFINx solves and HDF5 files on the tiny cube of tests/scenes.py
(``[solver] penalty = 200`` so that its coarse P1 mesh resolves the contact).

The failure is made certain rather than likely: Newton gets one iteration per load step
(``solver.max_newton = 1``; no step of this nonlinear contact problem converges in one),
the first increment is 1/8 of the load and the floor 1/32, so every step is cut twice and
the stage fails at the floor. These are [solver] robustness keys
(``pipeline.SOLVER_ROBUSTNESS_KEYS``): changing them does not invalidate the database, so
the failing pattern is added next to one already acquired with the default settings.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ddenrich.acquisition.cli import main
from ddenrich.acquisition.pipeline.run import SOLVER_ROBUSTNESS_KEYS
from ddenrich.database import ExampleDatabase
from tests.reliability._helpers import snapshot
from tests.scenes import TINY_CUBE, press, tiny_cube

pytestmark = pytest.mark.fenics

HOPELESS = {"max_newton": 1, "initial_step": 0.125, "min_step": 0.03125}


def scene(folder: Path, *, second: bool, solver: dict | None = None, name: str = "tiny.toml") -> Path:
    """The tiny cube (its second pattern a press to 0.15), with these [solver] keys."""
    patterns = TINY_CUBE["patterns"] + [press(0.15)] if second else TINY_CUBE["patterns"]
    return tiny_cube(folder, file=name, patterns=patterns, **{f"solver.{k}": v for k, v in (solver
                                                                                            or {}).items()})


def test_hopeless_settings_are_robustness_keys():
    assert set(HOPELESS) <= set(SOLVER_ROBUSTNESS_KEYS)


def _examples(db_path) -> dict:
    with ExampleDatabase.open(db_path) as db:
        assert db.validate().ok
        return {e.key: e for e in db.examples(status=None)}


@pytest.fixture(scope="module")
def failed_run(tmp_path_factory):
    """Pattern 0 acquired with the default settings, then pattern 1 added with hopeless ones."""
    folder = tmp_path_factory.mktemp("solver-failures")
    db_path = folder / "out" / "tiny.h5"
    assert main(["acquire", str(scene(folder, second=False, name="first.toml")), "--no-progress"]) == 0
    first = _examples(db_path)
    hopeless = scene(folder, second=True, solver=HOPELESS, name="hopeless.toml")
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["acquire", str(hopeless), "--no-progress"])
    return {"folder": folder, "db": db_path, "first": first, "code": code, "out": out.getvalue(),
            "err": err.getvalue(), "hopeless": hopeless, "after": _examples(db_path)}


def test_the_failed_acquisition_exits_1_and_names_the_failed_tasks(failed_run):
    r = failed_run
    assert r["code"] == 1, r["out"] + r["err"]
    out = r["out"]
    assert "0 tasks solved, 2 failed, 2 skipped" in out
    # the batch went on: the second failing task was tried after the first one failed
    for label in ("site00/p1-press", "site01/p1-press"):
        line = next(l for l in out.splitlines() if l.strip().startswith(f"failed: {label}:"))
        assert "last converged 0" in line and "failed (" in line
    assert "rerun with --retry-failed" in out


def test_failed_examples_are_stored_with_their_diagnostics(failed_run):
    r = failed_run
    failed = {k: e for k, e in r["after"].items() if e.status == "failed"}
    assert sorted(e.attrs["site"] for e in failed.values()) == [0, 1]
    assert all(k.endswith("/p1-press/d0.15") for k in failed)
    points = set()
    for key, e in failed.items():
        d = e.diagnostics
        assert d["last_converged_load"] == 0.0 and d["last_converged_t"] == 0.0
        assert d["reason"] and d["reason"] != "ok"
        # the residual history of the last attempt: the initial residual and one Newton iteration
        assert len(d["residuals"]) == 2 and all(np.isfinite(d["residuals"]))
        assert "min_det_F" in d and "last_converged_min_det_F" in d
        assert d["increment"] == pytest.approx(HOPELESS["min_step"])  # failed at the floor
        assert key.split("/")[1] in d["summary"] or "fine press" in d["summary"]
        # the step was cut by halves from the first increment down to the floor, never below
        tries = [s["increment"] for s in e.solver["history"]]
        assert tries == pytest.approx([0.125, 0.0625, 0.03125])
        assert not any(s["converged"] for s in e.solver["history"])
        assert e.stamp is None and e.deformation is None
        points.add(tuple(e.contact_point))
    assert len(points) == 2  # two tasks, two solves
    # the examples of the first run are untouched
    for key, e in r["first"].items():
        again = r["after"][key]
        assert again.status == "ok" and again.solver["wall_time"] == e.solver["wall_time"]
        np.testing.assert_array_equal(again.stamp, e.stamp)


def test_inspect_lists_the_failures_with_diagnostics(failed_run, capsys):
    db = str(failed_run["db"])
    assert main(["inspect", db, "--failed"]) == 0
    out = capsys.readouterr().out
    assert "6 (4 ok, 2 failed)" in out and "failed examples: 2" in out
    for key in (k for k, e in failed_run["after"].items() if e.status == "failed"):
        assert key in out
    for field in ("last_converged_load", "residuals", "min_det_F", "reason", "attempted_load", "increment"):
        assert f"      {field} " in out
    assert main(["inspect", db, "--failed", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)["failed_list"]
    assert len(listed) == 2 and all(r["diagnostics"]["last_converged_load"] == 0.0 for r in listed)


def test_a_plain_rerun_skips_the_failed_tasks_and_says_so(failed_run, capsys):
    before = snapshot(failed_run["db"].parent)
    assert main(["acquire", str(failed_run["hopeless"]), "--no-progress"]) == 1  # failures remain
    out = capsys.readouterr().out
    assert "0 tasks solved, 0 failed, 4 skipped" in out
    assert "2 skipped task(s) are stored as failed" in out and "--retry-failed" in out
    after = snapshot(failed_run["db"].parent)
    assert after["tiny.h5"] == before["tiny.h5"]  # nothing retried, nothing written


def test_retry_failed_with_repaired_settings_solves_only_the_failed(failed_run, capsys):
    r = failed_run
    repaired = scene(r["folder"], second=True, name="repaired.toml")  # default robustness settings
    assert main(["acquire", str(repaired), "--no-progress", "--retry-failed"]) == 0
    out = capsys.readouterr().out
    assert "2 tasks solved, 0 failed, 2 skipped" in out
    now = _examples(r["db"])
    assert len(now) == 6 and all(e.status == "ok" for e in now.values())
    for key, e in r["first"].items():  # the ok examples were not solved again
        assert now[key].solver["wall_time"] == e.solver["wall_time"]
        np.testing.assert_array_equal(now[key].stamp, e.stamp)
    for key in (k for k, e in r["after"].items() if e.status == "failed"):
        assert now[key].stamp is not None
        assert now[key].solver["wall_time"] != r["after"][key].solver["wall_time"]
        assert np.linalg.norm(now[key].deformation) > 0
