"""The acquisition pipeline end to end on a tiny real scene: gmsh meshes, DOLFINx solves,
a real HDF5 database. Resume, kill -9 and resume, config changes, MPI groups, shards."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ddenrich.acquisition.cli import main
from ddenrich.database import ExampleDatabase, merge_databases
from tests.scenes import tiny_cube

pytestmark = pytest.mark.fenics

VENV_BIN = Path(sys.executable).parent

@pytest.fixture(scope="module")
def acquired(tmp_path_factory):
    """One acquisition of the tiny scene (2 points x 1 press x 2 depths), shared."""
    folder = tmp_path_factory.mktemp("acquire")
    scene = tiny_cube(folder)
    assert main(["acquire", str(scene), "--no-progress"]) == 0
    return scene, folder / "out" / "tiny.h5"


def test_acquire_writes_a_valid_database(acquired):
    _, db_path = acquired
    with ExampleDatabase.open(db_path) as db:
        assert db.validate().ok
        rec = db.object("tiny")
        assert len(rec.acquisition_vertices) == 2
        # the explicit acquisition points, snapped to top-face vertices
        assert np.all(rec.surface_points[rec.acquisition_vertices][:, 2] > 1.999)
        examples = db.examples()
        assert len(examples) == 4 and not db.failed()
        for e in examples:
            assert e.provenance == "solved" and e.pattern == "press"
            assert np.all(np.isfinite(e.stamp)) and e.mask.any()
            # the frame's b_z is the outward normal of the top face
            assert e.frame[2, 2] > 0.99
            # the detail is concentrated around the contact: stamp centre vs border
            G = e.stamp.shape[0]
            mag = np.linalg.norm(e.stamp, axis=-1)
            centre = mag[G // 2 - 2:G // 2 + 2, G // 2 - 2:G // 2 + 2].max()
            assert centre > 0 and mag[0, :].max() == 0.0 and mag[:, -1].max() == 0.0
            # (the 1 % penetration bound is checked by the solver's own tests on converged
            #  meshes; this mesh is far too coarse for it, so only a sanity bound here)
            assert 0 <= e.solver["penetration"] < 0.5 * e.params["depth"]
        # a deeper press gives a larger deformation descriptor at the same point
        by_site = {}
        for e in examples:
            by_site.setdefault(e.key.split("/")[1], []).append(e)
        for pair in by_site.values():
            pair.sort(key=lambda e: e.params["depth"])
            assert np.linalg.norm(pair[1].deformation) > np.linalg.norm(pair[0].deformation)


def test_rerun_resumes_without_solving(acquired, capsys):
    scene, db_path = acquired
    with ExampleDatabase.open(db_path) as db:
        before = db.info["generation"] if "generation" in db.info else None
        keys = db.keys()
    assert main(["acquire", str(scene), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "0 tasks solved" in out and "2 skipped" in out
    with ExampleDatabase.open(db_path) as db:
        assert db.keys() == keys
        if before is not None:
            assert db.info["generation"] == before


def test_changed_physics_is_refused_and_restart_accepted(acquired, tmp_path, capsys):
    scene, db_path = acquired
    other = tiny_cube(scene.parent, file="changed.toml", **{"object.material.E": 2.0e5})
    assert main(["acquire", str(other), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "[object]" in err and "--restart" in err
    # --restart starts a new database (in a copy of the scene's folder, not to disturb the
    # shared fixture)
    copy = tiny_cube(tmp_path, file="changed.toml", **{"object.material.E": 2.0e5})
    import shutil
    shutil.copytree(scene.parent / "out", tmp_path / "out")
    assert main(["acquire", str(copy), "--no-progress", "--restart"]) == 0
    with ExampleDatabase.open(tmp_path / "out" / "tiny.h5") as db:
        assert len(db) == 4 and db.scene["object"]["material"]["E"] == 2.0e5


def test_unwritable_output_is_reported_before_solving(tmp_path, capsys):
    scene = tiny_cube(tmp_path)
    blocker = tmp_path / "out"
    blocker.write_text("a file where the output folder should be")
    t0 = time.perf_counter()
    assert main(["acquire", str(scene), "--no-progress"]) == 1
    assert "not writable" in capsys.readouterr().err
    assert time.perf_counter() - t0 < 30  # no solve was started (a guard, not a benchmark)


@pytest.mark.slow
def test_kill_during_acquisition_then_resume(tmp_path):
    """A real `ddenrich acquire` process is killed with SIGKILL once its first task is in
    the database; the file validates, and the rerun solves only the rest."""
    scene = tiny_cube(tmp_path)
    db_path = tmp_path / "out" / "tiny.h5"
    proc = subprocess.Popen([str(VENV_BIN / "ddenrich"), "acquire", str(scene), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.time() + 240
        while time.time() < deadline:
            if db_path.exists():
                try:
                    with ExampleDatabase.open(db_path) as db:
                        if len(db) >= 2:
                            break
                except Exception:
                    pass  # a reader never sees a half-written file; retry on a race with create
            if proc.poll() is not None:
                pytest.fail(f"acquire ended before it could be killed: {proc.stdout.read().decode()[-2000:]}")
            time.sleep(0.05)
        else:
            pytest.fail("the first task never reached the database")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    with ExampleDatabase.open(db_path) as db:
        assert db.validate().ok
        first = {k: db.example(k) for k in db.keys()}
    assert len(first) in (2, 4)
    done = subprocess.run([str(VENV_BIN / "ddenrich"), "acquire", str(scene), "--no-progress"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    with ExampleDatabase.open(db_path) as db:
        assert len(db) == 4 and db.validate().ok
        for k, e in first.items():  # finished examples were not redone
            again = db.example(k)
            assert again.solver["wall_time"] == e.solver["wall_time"]
            assert np.array_equal(again.stamp, e.stamp)
    solved_before = len(first) // 2
    assert f"{2 - solved_before} tasks solved" in done.stdout
    assert f"{solved_before} skipped" in done.stdout


def _mpiexec() -> Path:
    return VENV_BIN / "mpiexec"


@pytest.mark.mpi
@pytest.mark.slow
def test_two_rank_acquisition_equals_one_rank(acquired, tmp_path):
    """`mpiexec -n 2 ddenrich acquire` (two groups of one rank, and one group of two
    ranks) stores the same examples as the serial run, stamps equal to solver tolerance."""
    _, serial = acquired
    for r in (1, 2):
        folder = tmp_path / f"r{r}"
        folder.mkdir()
        scene = tiny_cube(folder)
        run = subprocess.run([str(_mpiexec()), "-n", "2", str(VENV_BIN / "ddenrich"), "acquire", str(scene),
                              "--no-progress", "--ranks-per-example", str(r)],
                             capture_output=True, text=True, timeout=600)
        assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
        with ExampleDatabase.open(serial) as a, ExampleDatabase.open(folder / "out" / "tiny.h5") as b:
            assert a.keys() == b.keys()
            for k in a.keys():
                ea, eb = a.example(k), b.example(k)
                scale = np.abs(ea.stamp).max()
                assert np.abs(ea.stamp - eb.stamp).max() <= 1e-6 * scale + 1e-12, k
                np.testing.assert_allclose(eb.deformation, ea.deformation, rtol=1e-6, atol=1e-10)
                np.testing.assert_allclose(eb.frame, ea.frame, atol=1e-8)


@pytest.mark.slow
def test_shards_merge_to_the_full_database(acquired, tmp_path):
    _, serial = acquired
    scene = tiny_cube(tmp_path)
    for i in range(2):
        assert main(["acquire", str(scene), "--no-progress", "--shard", f"{i}/2"]) == 0
    shards = sorted((tmp_path / "out").glob("tiny.shard-*-of-2.h5"))
    assert len(shards) == 2
    merged = tmp_path / "merged.h5"
    merge_databases(merged, shards)
    with ExampleDatabase.open(serial) as a, ExampleDatabase.open(merged) as b:
        assert a.keys() == b.keys()
        for k in a.keys():
            np.testing.assert_allclose(b.example(k).stamp, a.example(k).stamp, rtol=1e-6, atol=1e-12)


def test_bad_shard_is_a_usage_error(tmp_path, capsys):
    scene = tiny_cube(tmp_path)
    assert main(["acquire", str(scene), "--shard", "2/2"]) == 2
    assert "--shard" in capsys.readouterr().err
    assert main(["acquire", str(scene), "--ranks-per-example", "0"]) == 2
    assert "--ranks-per-example" in capsys.readouterr().err


def test_run_job_reports_a_finite_enriched_demo_and_resumes(acquired, tmp_path, capsys):
    """`ddenrich run` (the README's main job) on the tiny scene: the acquisition is reused from
    a copy of the shared database, then fit, the runtime demo and the report folder."""
    import json
    import shutil

    scene, db = acquired
    copy = tiny_cube(tmp_path, output={"paraview": True, "figures": True}, demo={"frames": 4})
    (tmp_path / "out").mkdir()
    shutil.copy(db, tmp_path / "out" / "tiny.h5")
    assert main(["run", str(copy)]) == 0
    report = tmp_path / "out" / "report"
    res = json.loads((report / "results.json").read_text())
    demo = res["demo"]
    assert demo["frames"] == 4 and demo["offsets_finite"]
    assert len(demo["frame_max_offset"]) == 4
    assert demo["max_offset"] == pytest.approx(max(demo["frame_max_offset"]))
    assert demo["max_offset"] > 0 and demo["frame_shown"] == int(np.argmax(demo["frame_max_offset"]))
    readme = (report / "README.md").read_text()
    assert "## Runtime demo" in readme and "(frame" in readme
    assert "2 acquisition points listed in the config" in readme  # TINY_CUBE's sites.points
    (unseen,) = res["heldout"]["contacts"]
    assert unseen["native_error"] > 0
    assert unseen["native_ratio"] == pytest.approx(unseen["error"] / unseen["native_error"])
    assert "simulator's own contact" in readme
    assert (report / "enriched_frame.png").stat().st_size > 0 and (report / "enriched_frames.pvd").is_file()
    capsys.readouterr()
    assert main(["run", str(copy)]) == 0  # the rerun resumes: nothing solved, the model reused
    out = capsys.readouterr().out
    assert "0 tasks solved" in out or "0 tasks to solve" in out
    assert "reusing the stored model" in out
