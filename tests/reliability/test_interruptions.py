"""Interruptions (issue 7): Ctrl-C during a real `ddenrich acquire`, a full disk, an output
folder that cannot be written. Beside the kill -9 tests (tests/database/test_crash.py,
tests/acquisition/test_pipeline.py::test_kill_during_acquisition_then_resume).

Real processes, real signals, real files: SIGINT is sent to a running `ddenrich acquire`
of a tiny scene (3 points x 1 press of 2 depths: 3 tasks of ~1-2 s each: 80 load steps);
the file-size limit of a process (``RLIMIT_FSIZE``, which the kernel enforces on every
write, for root too) stands in for a full disk.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ddenrich.acquisition.cli import main
from ddenrich.acquisition.pipeline.run import INTERRUPT_GRACE, check_output_dir
from ddenrich.database import ExampleDatabase
from tests.reliability._helpers import snapshot
from tests.scenes import TINY_CUBE, press, tiny_cube

pytestmark = pytest.mark.fenics

VENV_BIN = Path(sys.executable).parent

THREE_POINTS = [[0.0, 0.0, 2.0], [0.5, 0.25, 2.0], [-0.5, 0.5, 2.0]]
#: small fixed load steps make each task last long enough to be interrupted in the middle
SLOW = {"penalty": 200, "initial_step": 0.0125, "max_step": 0.0125}


def slow_scene(folder: Path) -> Path:
    return tiny_cube(folder, sites={"regions": 3, "points": THREE_POINTS}, solver=SLOW)


def keys_by_site(db_path) -> dict:
    with ExampleDatabase.open(db_path) as db:
        assert db.validate().ok
        out = {}
        for e in db.examples(status=None):
            out.setdefault(f"site{e.attrs['site']:02d}", {})[e.key] = e
        return out


def acquire_process(scene: Path, *, sigints: int = 0, after: str = "1/3 tasks", delay: float = 0.3,
                    gap: float = 0.3, timeout: float = 300, argv=None,
                    sig: int = signal.SIGINT) -> tuple[int, str, float | None]:
    """Run `ddenrich acquire SCENE` (progress lines on stderr, merged into stdout); once a line
    holds ``after``, wait ``delay`` s (the next task is then running) and send ``sigints``
    SIGINTs ``gap`` s apart. Returns (exit status, output, seconds from the last SIGINT to exit)."""
    cmd = argv or [str(VENV_BIN / "ddenrich"), "acquire", str(scene)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    guard = threading.Timer(timeout, proc.kill)
    guard.start()
    lines, last = [], None
    try:
        for line in proc.stdout:
            lines.append(line)
            if sigints and last is None and after in line:
                time.sleep(delay)
                for i in range(sigints):
                    if i:
                        time.sleep(gap)
                    proc.send_signal(sig)
                last = time.perf_counter()
        code = proc.wait()
    finally:
        guard.cancel()
        if proc.poll() is None:
            proc.kill()
    took = None if last is None else time.perf_counter() - last
    return code, "".join(lines), took


def _no_strays(folder: Path) -> None:
    assert not [p.name for p in folder.iterdir() if ".tmp" in p.name or p.name.endswith(".lock")]


@pytest.mark.slow
def test_sigterm_from_a_scheduler_finishes_the_task_in_flight(tmp_path):
    """SIGTERM (what SLURM or `kill` send before SIGKILL) is handled like the first Ctrl-C."""
    scene = slow_scene(tmp_path)
    db_path = tmp_path / "out" / "tiny.h5"
    code, out, _ = acquire_process(scene, sigints=1, sig=signal.SIGTERM)
    assert code == 130, out
    assert "2 tasks solved, 0 failed, 0 skipped" in out
    first = keys_by_site(db_path)
    assert sorted(first) == ["site00", "site01"]
    _no_strays(db_path.parent)


@pytest.mark.slow
def test_one_ctrl_c_finishes_the_task_in_flight_then_a_rerun_resumes(tmp_path):
    scene = slow_scene(tmp_path)
    db_path = tmp_path / "out" / "tiny.h5"
    code, out, _ = acquire_process(scene, sigints=1)
    assert code == 130, out
    assert "interrupt: finishing the current task; press Ctrl-C again to abandon it" in out
    assert "interrupted: finished examples are saved; rerun the same command to resume." in out
    assert "2 tasks solved, 0 failed, 0 skipped" in out  # the one in flight was finished, no more
    first = keys_by_site(db_path)
    assert sorted(first) == ["site00", "site01"] and all(len(v) == 2 for v in first.values())
    assert all(e.status == "ok" for v in first.values() for e in v.values())
    _no_strays(db_path.parent)

    code, out, _ = acquire_process(scene)
    assert code == 0, out
    assert "1 tasks solved, 0 failed, 2 skipped" in out
    done = keys_by_site(db_path)
    assert sorted(done) == ["site00", "site01", "site02"]
    for site, examples in first.items():  # not redone
        for key, e in examples.items():
            assert done[site][key].solver["wall_time"] == e.solver["wall_time"]
            np.testing.assert_array_equal(done[site][key].stamp, e.stamp)


@pytest.mark.slow
def test_a_second_ctrl_c_abandons_the_task_in_flight(tmp_path):
    scene = slow_scene(tmp_path)
    db_path = tmp_path / "out" / "tiny.h5"
    code, out, took = acquire_process(scene, sigints=2)
    assert code == 130, out
    assert "Rerun the same command to resume" in out
    assert "tasks solved" not in out  # abandoned, not finished: no summary
    assert took < INTERRUPT_GRACE + 5.0  # the watchdog's grace, plus the process's teardown
    first = keys_by_site(db_path)
    # only the task committed before the interrupts; nothing of the abandoned one, not even "failed"
    assert list(first) == ["site00"] and len(first["site00"]) == 2
    assert all(e.status == "ok" for e in first["site00"].values())

    code, out, _ = acquire_process(scene)
    assert code == 0, out
    assert "2 tasks solved, 0 failed, 1 skipped" in out
    done = keys_by_site(db_path)
    assert sorted(done) == ["site00", "site01", "site02"]
    for key, e in first["site00"].items():
        assert done["site00"][key].solver["wall_time"] == e.solver["wall_time"]
    # a writer killed hard leaves a lock (and maybe a temporary): the rerun cleans up
    _no_strays(db_path.parent)


_SWALLOWED = """
import os, signal, sys, time
from ddenrich.acquisition.pipeline.progress import GracefulInterrupt
with GracefulInterrupt("finishing", grace=0.5, abandon_message="abandoned; rerun to resume") as stop:
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.2)
    try:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.2)
    except KeyboardInterrupt:
        pass  # swallowed, as PETSc's SNES swallows an exception raised in a residual callback
    print("swallowed", stop.requested, stop.abandoned, flush=True)
    time.sleep(60)
print("not reached", flush=True)
"""


def test_the_watchdog_abandons_when_the_interrupt_is_swallowed(tmp_path):
    script = tmp_path / "swallow.py"
    script.write_text(_SWALLOWED)
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 130, run.stdout + run.stderr
    assert "swallowed True True" in run.stdout and "not reached" not in run.stdout
    assert "interrupt: abandoned; rerun to resume" in run.stderr
    assert time.perf_counter() - t0 < 20


# -- the disk -----------------------------------------------------------------------------

_LIMITED = """
import resource, sys
from ddenrich.acquisition._fenics import MPI  # MPI first: MPICH writes its shared-memory files at init
limit = int(sys.argv[1])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
from ddenrich.acquisition.cli import main
sys.exit(main(sys.argv[2:]))
"""


def limited(tmp_path: Path, limit: int, *argv) -> subprocess.CompletedProcess:
    """`ddenrich ARGV` in a process that may write files of at most ``limit`` bytes."""
    script = tmp_path / "limited.py"
    script.write_text(_LIMITED)
    return subprocess.run([sys.executable, str(script), str(limit), *map(str, argv)], capture_output=True,
                          text=True, timeout=300)


def test_too_little_free_space_is_reported_before_solving(tmp_path):
    free = shutil.disk_usage(tmp_path).free
    with pytest.raises(OSError) as info:
        check_output_dir(tmp_path / "out", need_bytes=free + 2**40)
    msg = str(info.value)
    assert str(tmp_path / "out") in msg and "MiB free" in msg and "MiB are needed" in msg
    assert [p.name for p in (tmp_path / "out").iterdir()] == []  # the probe was removed


def test_a_disk_that_takes_no_byte_is_reported_before_solving(tmp_path):
    scene = tiny_cube(tmp_path)
    t0 = time.perf_counter()
    run = limited(tmp_path, 0, "acquire", scene, "--no-progress")
    assert run.returncode == 1, run.stdout + run.stderr
    assert "output folder" in run.stderr and "is not writable: File too large" in run.stderr
    assert time.perf_counter() - t0 < 60
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == []  # no database, no mesh, no probe


def test_a_disk_full_at_a_commit_loses_nothing_and_the_rerun_resumes(tmp_path):
    """The database holds pattern 0; pattern 1 is added, and the process may not write a file
    64 KiB larger than the database: the commit is refused cleanly (not an HDF5 crash)."""
    first = tiny_cube(tmp_path, file="first.toml")
    assert main(["acquire", str(first), "--no-progress"]) == 0
    db_path = tmp_path / "out" / "tiny.h5"
    before = snapshot(tmp_path / "out")
    more = tiny_cube(tmp_path, file="more.toml", patterns=TINY_CUBE["patterns"] + [press(0.15)])
    run = limited(tmp_path, db_path.stat().st_size + 2**16, "acquire", more, "--no-progress")
    assert run.returncode == 1, run.stdout + run.stderr
    assert "Segmentation fault" not in run.stderr and run.returncode != -signal.SIGSEGV
    assert "not enough room for a commit" in run.stderr and str(db_path.parent) in run.stderr
    assert "ulimit -f" in run.stderr and "rerun the same command to resume" in run.stderr
    after = snapshot(tmp_path / "out")
    assert after["tiny.h5"] == before["tiny.h5"]  # not a byte of the database changed
    _no_strays(db_path.parent)

    assert main(["acquire", str(more), "--no-progress"]) == 0
    with ExampleDatabase.open(db_path) as db:
        assert len(db) == 6 and not db.failed() and db.validate().ok


def _unwritable(tmp_path: Path) -> Path:
    """A folder this process cannot create files in: a read-only place for root (who ignores
    permissions), a mode-0500 folder for anyone else."""
    if os.geteuid() != 0:
        folder = tmp_path / "locked"
        folder.mkdir()
        folder.chmod(0o500)
        return folder / "out"
    if Path("/sys").is_dir() and _cannot_mkdir("/sys"):
        return Path("/sys/ddenrich-reliability-test/out")
    # a property of the machine, not of ddenrich: root ignores permissions, so the test needs
    # a read-only place such as /sys; in a container that mounts /sys writable there is none
    pytest.skip("running as root with no read-only location (/sys is writable here): "
                "an unwritable output folder cannot be staged")


def _cannot_mkdir(parent: str) -> bool:
    probe = Path(parent) / f"ddenrich-probe-{os.getpid()}"
    try:
        probe.mkdir()
    except OSError:
        return True
    probe.rmdir()
    return False


def test_an_unwritable_output_folder_is_reported_before_solving(tmp_path, capsys):
    out = _unwritable(tmp_path)
    scene = tiny_cube(tmp_path, **{"scene.output": str(out)})
    t0 = time.perf_counter()
    assert main(["acquire", str(scene), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert f"output folder {str(out)!r} is not writable" in err
    assert time.perf_counter() - t0 < 30
    assert not out.exists()
