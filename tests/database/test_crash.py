"""Crash safety, for real: writer processes killed with SIGKILL, then the file is checked.

A writer (crash_writer.py) adds examples in a loop and prints ``done KEY`` after each
``add_example`` returned. It is killed (a) by itself at a named phase of the commit path
(DDENRICH_DB_FAULT, a real ``kill -9`` of its own pid), and (b) from here at random times
while it writes. After every kill the file must open, validate, and hold exactly the
examples whose ``add_example`` returned (plus, only when the kill came after the atomic
rename, the one in flight). A rerun must skip every stored example and add the rest.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from ddenrich.database import DatabaseLockedError, ExampleDatabase

WRITER = Path(__file__).with_name("crash_writer.py")
N = 8


class Run:
    """The parsed output of one writer process."""

    def __init__(self, returncode: int, lines: list[str], stderr: str):
        self.returncode, self.lines, self.stderr = returncode, lines, stderr
        self.done = [l.split(" ", 1)[1] for l in lines if l.startswith("done ")]
        self.skip = [l.split(" ", 1)[1] for l in lines if l.startswith("skip ")]
        started = [l.split(" ", 1)[1] for l in lines if l.startswith("start ")]
        self.inflight = started[-1] if started and started[-1] not in self.done else None
        self.finished = "finished" in lines
        self.killed = returncode == -signal.SIGKILL

    def __repr__(self) -> str:  # what a failed assertion shows: the writer's own account
        return (f"<Run rc={self.returncode} last lines={self.lines[-4:]} "
                f"stderr={self.stderr.strip().splitlines()[-6:]}>")


def writer(db: Path, n: int, *args: str, fault: str | None = None, sleep: float | None = None,
           kill_after: int | None = None, delay: float = 0.0) -> Run:
    """Run the writer; with ``kill_after=k``, SIGKILL it ``delay`` s after its k-th ``done``
    line (k = 0: after its first line of output)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("DDENRICH_DB_FAULT")}
    if fault:
        env["DDENRICH_DB_FAULT"] = fault
    if sleep:
        env["DDENRICH_DB_FAULT_SLEEP"] = str(sleep)
    with tempfile.TemporaryFile("w+") as errfile:
        proc = subprocess.Popen([sys.executable, str(WRITER), str(db), str(n), *args], stdout=subprocess.PIPE,
                                stderr=errfile, text=True, env=env)
        lines, done = [], 0
        # Read stdout only through readline (mixing it with communicate() would drop buffered lines).
        for line in proc.stdout:
            lines.append(line.strip())
            done += line.startswith("done ")
            if kill_after is not None and done >= kill_after:
                break
        if kill_after is not None:
            if delay:
                time.sleep(delay)
            proc.send_signal(signal.SIGKILL)
            lines += [line.strip() for line in proc.stdout]
        proc.stdout.close()
        proc.wait(timeout=120)
        errfile.seek(0)
        err = errfile.read()
    return Run(proc.returncode, lines, err)


def expected_examples(build, n: int, failed=()) -> dict:
    return {ex.key: ex for ex in (build.make_example(i, status="failed" if i in failed else "ok")
                                  for i in range(n))}


def check_file(db: Path, want: dict, build, *, stray_ok: bool = True):
    """Open and validate ``db``; it must hold exactly the examples in ``want`` (key -> Example)."""
    with ExampleDatabase.open(db, "r") as d:
        report = d.validate()
        assert set(d.keys()) == set(want), (sorted(set(d.keys()) ^ set(want)))
        for key, ex in want.items():
            assert d.example(key) == ex, key
        if want:
            assert d.object_names() == ["pillow"]
        if not stray_ok:
            assert not any("temporary" in w for w in report.warnings), report.warnings
        return report


# Kill points: (phase, occurrence). Commit 1 creates the file, commit 2 writes the object,
# commit 3.. add examples 0, 1, ...; ``begin``, ``copied``, ``writing`` and ``written`` are
# not passed by the create, so their 3rd occurrence is example 1's or 2's commit.
PHASE_CASES = [
    ("begin", 3), ("copied", 3), ("writing", 3), ("written", 3),
    ("closed", 4), ("synced", 5), ("replaced", 6),
    ("closed", 1), ("synced", 1), ("replaced", 1),  # during create
]


@pytest.mark.parametrize("phase,occurrence", PHASE_CASES, ids=[f"{p}@{n}" for p, n in PHASE_CASES])
def test_kill_at_a_commit_phase_then_resume(tmp_path, build, phase, occurrence):
    db = tmp_path / "scene.h5"
    run = writer(db, N, fault=f"{phase}@{occurrence}")
    assert run.killed, (run.returncode, run.lines, run.stderr)
    assert not run.finished
    during_create = occurrence == 1 and phase in ("closed", "synced", "replaced")
    all_examples = expected_examples(build, N)

    stray = sorted(p.name for p in tmp_path.iterdir() if ".tmp-" in p.name)
    in_temp = phase in ("copied", "writing", "written", "closed", "synced")
    assert bool(stray) == in_temp, stray
    if during_create and phase != "replaced":
        assert not db.exists()  # create() never returned: no database, only a stray temporary
        committed = set()
    else:
        assert run.inflight is not None or during_create
        committed = set(run.done) | ({run.inflight} if phase == "replaced" and run.inflight else set())
        report = check_file(db, {k: all_examples[k] for k in committed}, build)
        assert any("temporary" in w for w in report.warnings) == in_temp

    rerun = writer(db, N)
    assert rerun.finished and rerun.returncode == 0, rerun.stderr
    assert set(rerun.skip) == committed
    assert not set(rerun.done) & set(run.done)  # nothing redone
    assert set(run.done) | set(rerun.done) | committed == set(all_examples)
    check_file(db, all_examples, build, stray_ok=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.h5"]  # no temporaries, no lock file


def test_kill_while_replacing_failed_examples_and_writing_the_model(tmp_path, build):
    db = tmp_path / "scene.h5"
    first = writer(db, 6, "--failed", "1,4")
    assert first.finished
    check_file(db, expected_examples(build, 6, failed=(1, 4)), build)

    # Retrying the failed ones replaces groups, so commits repack the file; kill the 2nd repack.
    retry = writer(db, 6, "--retry", fault="repacked@2")
    assert retry.killed and retry.done == [build.make_example(1).key]
    assert retry.inflight == build.make_example(4).key
    check_file(db, expected_examples(build, 6, failed=(4,)), build)

    # Kill the model's commit (example 4 is retried first: its commit is synced@1).
    model = writer(db, 6, "--retry", "--model", fault="synced@2")
    assert model.killed and "model written" not in model.lines and "model started" in model.lines
    assert model.done == [build.make_example(4).key]
    check_file(db, expected_examples(build, 6), build)
    with ExampleDatabase.open(db) as d:
        assert d.read_model() is None

    final = writer(db, 6, "--retry", "--model")
    assert final.finished and final.done == [] and len(final.skip) == 6 and "model written" in final.lines
    with ExampleDatabase.open(db) as d:
        arrays, attrs = d.read_model()
        assert attrs == {"n": 6} and arrays["weights"].shape == (6,)
        assert not d.model_info()["stale"]


def test_random_kills_in_a_loop_lose_nothing_and_redo_nothing(tmp_path, build):
    """SIGKILL from outside at random moments (sleeps at each commit phase widen them).

    Each run is killed a random 0-30 ms after its k-th committed example (k random in
    0..2), and the next run resumes the same file, until a run finishes. After every kill
    the file must validate and hold every acknowledged example, and nothing else but
    examples that were in flight (written, not yet acknowledged); no run may redo an
    example that was stored before it started.
    """
    rng = np.random.default_rng(7)
    n = 16
    db = tmp_path / "scene.h5"
    all_examples = expected_examples(build, n)
    acknowledged: set[str] = set()
    in_flight: set[str] = set()
    stored: set[str] = set()
    kills_mid_commit = 0
    run = None
    for runs in range(1, 40):
        k = int(rng.integers(0, 3))
        run = writer(db, n, sleep=0.002, kill_after=k,
                     delay=float(rng.uniform(0.0, 0.03)) if runs > 1 else 0.0)
        assert set(run.done).isdisjoint(stored), "an example stored before this run was redone"
        assert set(run.skip) <= stored
        acknowledged |= set(run.done)
        if run.finished:
            break
        assert run.killed, run.stderr
        if run.inflight:
            in_flight.add(run.inflight)
            kills_mid_commit += 1
        if not db.exists():
            assert not acknowledged  # killed before create() returned
            continue
        with ExampleDatabase.open(db) as d:
            d.validate()
            stored = set(d.keys())
        assert acknowledged <= stored, sorted(acknowledged - stored)
        assert stored <= acknowledged | in_flight, sorted(stored - acknowledged - in_flight)
    assert run.finished, f"not finished after {runs} runs"
    print(f"random kills: {runs - 1} kills, {kills_mid_commit} inside add_example, "
          f"{len(in_flight - acknowledged)} in-flight examples found committed")
    assert runs >= 5 and kills_mid_commit >= 3, (runs, kills_mid_commit)  # the kills really hit writes
    check_file(db, all_examples, build, stray_ok=False)


def test_second_writer_gets_a_clear_error_and_the_lock_dies_with_its_process(tmp_path, build):
    db = tmp_path / "scene.h5"
    ExampleDatabase.create(db).close()
    with ExampleDatabase.open(db, "a"):
        with pytest.raises(DatabaseLockedError,
                           match=f"open for writing by another writer \\(process {os.getpid()}\\)"):
            ExampleDatabase.open(db, "a")

    # A writer process that is slow inside its commits holds the lock; kill -9 frees it.
    env = {**os.environ, "DDENRICH_DB_FAULT_SLEEP": "0.3"}
    proc = subprocess.Popen([sys.executable, str(WRITER), str(db), "50"], stdout=subprocess.PIPE, text=True,
                            env=env)
    try:
        assert proc.stdout.readline().strip() == "opened"
        with pytest.raises(DatabaseLockedError, match=f"process {proc.pid}"):
            ExampleDatabase.open(db, "a")
        with ExampleDatabase.open(db, "r") as reader:  # readers are never blocked
            reader.validate()
    finally:
        proc.kill()
        proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    with ExampleDatabase.open(db, "a") as d:
        d.validate()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.h5"]


def test_ctrl_c_at_random_moments_cleans_up_and_loses_nothing(tmp_path, build):
    """SIGINT (KeyboardInterrupt) mid-commit: the commit completes or is abandoned cleanly,
    the writer's ``with`` block closes the database (no temporary, no lock file left)."""
    rng = np.random.default_rng(11)
    n = 8
    db = tmp_path / "scene.h5"
    acknowledged: set[str] = set()
    interrupted = restarts = 0
    env = {**os.environ, "DDENRICH_DB_FAULT_SLEEP": "0.003"}
    for _ in range(60):
        if interrupted >= 3:
            break
        proc = subprocess.Popen([sys.executable, str(WRITER), str(db), str(n)], stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True, env=env)
        lines = []
        for line in proc.stdout:
            lines.append(line.strip())
            if line.startswith("start ") and rng.random() < 0.5:
                time.sleep(float(rng.uniform(0, 0.02)))
                proc.send_signal(signal.SIGINT)
                break
        lines += [line.strip() for line in proc.stdout]
        proc.wait(timeout=120)
        run = Run(proc.returncode, lines, "")
        acknowledged |= set(run.done)
        if run.finished:
            # the writer got through before a signal landed (a fast machine): the file must be
            # whole; start again from nothing so that the interrupts still happen
            check_file(db, expected_examples(build, n), build, stray_ok=False)
            db.unlink()
            acknowledged.clear()
            restarts += 1
            continue
        interrupted += 1
        # KeyboardInterrupt propagated (Python re-raises SIGINT)
        assert proc.returncode == -signal.SIGINT, run
        assert sorted(p.name for p in tmp_path.iterdir()) in (["scene.h5"], [])  # cleaned up
        if db.exists():
            with ExampleDatabase.open(db) as d:
                d.validate()
                assert acknowledged <= set(d.keys()) <= acknowledged | ({run.inflight} - {None})
    print(f"Ctrl-C: {interrupted} interrupts, {restarts} uninterrupted runs")
    assert interrupted >= 3, (interrupted, restarts)
    final = writer(db, n)  # the rerun completes what the interrupts left
    assert final.finished, final
    check_file(db, expected_examples(build, n), build, stray_ok=False)


def test_readers_during_writes_always_see_a_complete_file(tmp_path, build):
    """Every open by a reader while a writer commits sees some committed state, whole."""
    db = tmp_path / "scene.h5"
    ExampleDatabase.create(db).close()
    proc = subprocess.Popen([sys.executable, str(WRITER), str(db), "8"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    seen = []
    try:
        while proc.poll() is None:
            with ExampleDatabase.open(db) as d:
                d.validate()
                seen.append(len(d))
    finally:
        proc.wait(timeout=120)
    assert proc.returncode == 0
    assert seen == sorted(seen) and len(set(seen)) >= 3, seen  # it really read while writing
    check_file(db, expected_examples(build, 8), build, stray_ok=False)
