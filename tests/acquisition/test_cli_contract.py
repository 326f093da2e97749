"""The CLI's contract across commands: one exit code per fault class (``cli.FAULTS``), and
explicit acquisition points that snap to one vertex acquired once, with a warning naming
them and an acquire summary that counts what the database holds.

(The bad inputs themselves, fed through every command, are tests/reliability's catalogue.)
"""

from __future__ import annotations

import errno

import numpy as np
import pytest

from ddenrich.acquisition import ConfigError
from ddenrich.acquisition.cli import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_USAGE,
    FAULTS,
    build_parser,
    fault_of,
    main,
)
from ddenrich.acquisition.mesh.files import MeshError
from ddenrich.acquisition.pipeline.run import plan_tasks
from ddenrich.acquisition.scene._schema import UsageError
from ddenrich.acquisition.scene.config import load_scene
from ddenrich.acquisition.sites.segmentation import (
    DuplicateSiteWarning,
    merge_duplicate_points,
    snap_to_vertices,
)
from ddenrich.database import ExampleDatabase, TruncatedDatabaseError
from ddenrich.runtime import ContactError
from tests import builders
from tests.scenes import tiny_cube

#: The module imports the acquisition library (DOLFINx, gmsh) at top: every test needs them.
pytestmark = pytest.mark.fenics


@pytest.mark.parametrize("err, code", [
    (ConfigError("mesh.fine_size", "expected a value > 0, got 0"), EXIT_USAGE),
    (UsageError("--contact: expected a point on the rest surface"), EXIT_USAGE),
    (FileNotFoundError("database 'x.h5' does not exist"), EXIT_USAGE),
    (IsADirectoryError(errno.EISDIR, "is a directory"), EXIT_USAGE),
    (KeyboardInterrupt(), EXIT_INTERRUPTED),
    (MeshError("gmsh failed"), EXIT_FAILED),
    (TruncatedDatabaseError("truncated"), EXIT_FAILED),
    (ContactError("a stored vertex off the bound surface"), EXIT_FAILED),  # not an argument: the data's fault
    (OSError(errno.ENOSPC, "no room"), EXIT_FAILED),
    (RuntimeError("solver"), EXIT_FAILED),
])
def test_each_fault_class_has_one_exit_code(err, code):
    assert fault_of(err).exit == code


def test_the_fault_table_is_ordered_specific_first():
    """A row never shadows a later one entirely (ConfigError and UsageError are ValueErrors)."""
    assert fault_of(SystemExit(0)) is None and fault_of(GeneratorExit()) is None
    for i, row in enumerate(FAULTS):
        for later in FAULTS[i + 1:]:
            assert not all(issubclass(e, row.errors) for e in later.errors), (row.name, later.name)


def test_merge_keeps_the_first_point_per_vertex_and_names_the_others():
    surface = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    given = [[0.0, 0.0, 0.1], [0.9, 0.0, 0.0], [0.05, 0.0, 0.0], [0.9, 0.0, 0.0], [0.0, 1.0, 0.0]]
    ids, _ = snap_to_vertices(surface, given)
    np.testing.assert_array_equal(ids, [0, 1, 0, 1, 2])  # by hand: the nearest corner
    with pytest.warns(DuplicateSiteWarning) as caught:
        keep = merge_duplicate_points(ids, given, surface)
    np.testing.assert_array_equal(keep, [0, 1, 4])
    text = str(caught[0].message)
    assert "sites.points[2] = [0.05, 0.0, 0.0]" in text and "as sites.points[0] = [0.0, 0.0, 0.1]" in text
    assert "sites.points[3]" in text and "as sites.points[1]" in text and "surface vertex 1 (1, 0, 0)" in text
    assert "3 acquisition points from 5 given" in text


def test_distinct_points_merge_silently():
    import warnings

    surface = np.eye(3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_array_equal(merge_duplicate_points(np.array([2, 0, 1]), surface.tolist(), surface),
                                      [0, 1, 2])


def test_a_stored_segmentation_with_a_vertex_twice_plans_it_once(tmp_path):
    """A database segmented before duplicates were merged: each vertex is one task per pattern."""
    cfg = load_scene(tiny_cube(tmp_path))
    record = builders.make_object(name="tiny", acquisition_vertices=np.array([3, 7, 3, 3]))
    tasks = plan_tasks(cfg, record)
    assert [t.vertex for t in tasks] == [3, 7]  # one pattern
    assert len({k for t in tasks for k in t.keys}) == sum(len(t.keys) for t in tasks)


@pytest.mark.fenics
def test_points_that_snap_to_one_vertex_are_acquired_once(tmp_path, capsys):
    """sites.points: the same point twice and one 1 mm from it, beside a distinct one: two
    tasks, and the summary counts the four examples the database holds."""
    points = [[0.0, 0.0, 2.0], [0.5, 0.25, 2.0], [0.0, 0.0, 2.0], [0.001, 0.0, 2.0]]
    scene = tiny_cube(tmp_path, **{"sites.points": points})
    with pytest.warns(DuplicateSiteWarning, match=r"sites.points\[2\] = \[0.0, 0.0, 2.0\] snaps to the same "
                                                   r"surface vertex \d+ .* as sites.points\[0\]") as caught:
        assert main(["acquire", str(scene), "--no-progress"]) == 0
    assert "sites.points[3] = [0.001, 0.0, 2.0]" in str(caught[0].message)
    out = capsys.readouterr().out
    assert "2 tasks solved, 0 failed, 0 skipped (already in the database) of 2; 4 examples ok" in out
    assert "holds 4 examples (4 ok, 0 failed)" in out
    with ExampleDatabase.open(tmp_path / "out" / "tiny.h5") as db:
        assert len(db) == 4
        vertices = db.object("tiny").acquisition_vertices
        assert len(set(vertices.tolist())) == 2 == len(vertices)
    assert main(["acquire", str(scene), "--no-progress"]) == 0  # the rerun: nothing solved, the same count
    out = capsys.readouterr().out
    assert "0 tasks solved" in out and "holds 4 examples (4 ok, 0 failed)" in out


def test_an_unexpected_exception_is_one_line_naming_its_type(monkeypatch, capsys):
    """The last row of FAULTS: a bug (here a KeyError raised by a command) is exit 1 and one
    line with the exception's type, no traceback unless DDENRICH_TRACEBACK=1."""
    from ddenrich.acquisition.cli import _command_module

    def broken(args):
        raise KeyError("no-such-key")

    monkeypatch.setattr(_command_module("inspect"), "run", broken)
    monkeypatch.delenv("DDENRICH_TRACEBACK", raising=False)
    assert main(["inspect", "x.h5"]) == EXIT_FAILED
    err = capsys.readouterr().err
    assert "ddenrich inspect: internal error (KeyError: 'no-such-key'); this is a bug" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    monkeypatch.setenv("DDENRICH_TRACEBACK", "1")
    assert main(["inspect", "x.h5"]) == EXIT_FAILED
    assert "Traceback" in capsys.readouterr().err
    assert fault_of(OverflowError()).name == "internal error" and fault_of(MemoryError()).exit == EXIT_FAILED


@pytest.mark.parametrize("command, argv, attr, value", [
    ("import-example", ["--contact", "-0.11,-0.12,0.12"], "contact", "-0.11,-0.12,0.12"),
    ("import-example", ["--tool-displacement", "-1e-3,0,-.5"], "tool_displacement", "-1e-3,0,-.5"),
    ("mesh", ["--point", "-0.2,-0.1,0.12"], "point", ["-0.2,-0.1,0.12"]),
    ("enrich", ["--slide", "-1e-3", "0", "-.5"], "slide", [-1e-3, 0.0, -0.5]),
    ("enrich", ["--contact", "-1e-2", "-0.5", "-inf"], "contact", [[-1e-2, -0.5, -float("inf")]]),
])
def test_negative_numbers_are_values_as_users_type_them(command, argv, attr, value):
    """Without '=': argparse alone took -0.11,-0.12,0.12 and -1e-3 for unknown options."""
    base = {"import-example": ["s.toml", "--deformed", "x.vtu", "--contact", "0,0,1", "--tool-displacement",
                               "0,0,-1"],
            "mesh": ["s.toml"], "enrich": ["db.h5"]}[command]
    args = build_parser(command).parse_args([command, *base, *argv])
    assert getattr(args, attr) == value


def test_an_unknown_option_is_still_refused(capsys):
    assert main(["mesh", "s.toml", "-x"]) == EXIT_USAGE
    assert "unrecognized arguments: -x" in capsys.readouterr().err
