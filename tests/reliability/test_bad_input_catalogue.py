"""The bad-input catalogue (issue 7): one table of the bad inputs a user can plausibly give.

Every row is one *kind* of bad input, fed through the entry points a user meets -- mostly
the CLI in-process (``ddenrich.acquisition.cli.main([...])`` -> exit code), plus
``Enricher``, ``KernelWidths`` and ``ExampleDatabase`` calls -- and every row checks

(a) the exit code (the CLI's one table, ``cli.FAULTS``: 1 the work failed -- a solve, a
    database file --, 2 bad input -- the config, the arguments, a point off the surface, a
    missing path) or the exception type;
(b) that the message names the key path or the argument, what was expected and what was
    given (``says``: substrings that must all appear);
(c) that nothing changed on disk: every file and folder of the case's folder (size,
    mtime, SHA-256) is the same afterwards, and a refused scene created neither its output
    folder nor a database.

Related catalogues elsewhere (not repeated here, only sampled): tests/acquisition/
test_config.py (config key paths), tests/acquisition/test_meshing.py (the twelve bad mesh
files, through ``load_mesh``), tests/database/test_bad_input.py (bad files and records
through ``ExampleDatabase``), tests/runtime/test_bad_input.py (31 runtime inputs).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ddenrich.acquisition.cli import main
from ddenrich.database import (
    ForeignFileError,
    NotADatabaseError,
    SchemaVersionError,
    TruncatedDatabaseError,
)
from ddenrich.runtime import EmptyExampleSetError, Enricher, KernelWidths, NotFittedError
from tests.meshfiles import tet_block, write_mesh
from tests.reliability._catalogue import (
    NAN,
    P0,
    USER_MESH,
    Api,
    Case,
    Cli,
    Workspace,
    _bind,
    _dent,
    _edit_array,
    _empty_db,
    _every_scene_command,
    _failed_only_db,
    _far_inf,
    _folder,
    _folder_in,
    _garbled_user_mesh,
    _latin_experiment,
    _mesh_into_a_file,
    _nan_row,
    _npy,
    _npy_of,
    _physics_changed,
    _scene_bytes,
    _set,
    _text_file,
    _truncated_scene_db,
    _unfitted_db,
    _user_block_scene,
    _user_mesh_calls,
    _writing_commands,
    acquire,
    config_case,
    database_case,
    enrich_case,
    enricher_case,
    fit_case,
    import_case,
    mesh_file_case,
    model_case,
    point_case,
    scene_file_case,
)
from tests.reliability._helpers import snapshot
from tests.scenes import TINY_CUBE, press, tiny_cube, tiny_pillow

# -- the catalogue --------------------------------------------------------------------------

CASES = [
    # ---- scene configs, through `ddenrich acquire` (nothing may be written: exit 2)
    config_case("malformed TOML (unclosed table)", {}, "<top level>", "not valid TOML", "Expected ']'",
                "line 11", edit=("[mesh]", "[mesh")),
    config_case("malformed TOML (duplicate key)", {}, "not valid TOML", "Cannot overwrite a value",
                edit=("degree = 1", "degree = 1\ndegree = 2")),
    config_case("misspelt section", {"mesh": None, "meshh": TINY_CUBE["mesh"]}, "meshh: unknown key",
                "did you mean 'mesh'?", "valid keys here"),
    config_case("misspelt key", {"mesh.fine_size": None, "mesh.fine_sise": 0.25},
                "mesh.fine_sise: unknown key", "did you mean 'fine_size'?"),
    config_case("misspelt material key", {"object.material.nu": None, "object.material.nuu": 0.3},
                "object.material.nuu: unknown key", "did you mean 'nu'?"),
    config_case("unknown shape", {"object.shape": "cubee"}, "object.shape", "expected one of",
                "'mesh'", "got 'cubee'", "did you mean 'cube'?"),
    config_case("unknown pattern", {"patterns": [{"kind": "pres", "depths": [0.05, 0.1]}]},
                "patterns[0].kind", "expected one of 'press', 'shear', 'probe'", "got 'pres'",
                "did you mean 'press'?"),
    config_case("string for a number", {"mesh.coarse_size": "big"}, "mesh.coarse_size",
                "expected a number", "got 'big'"),
    config_case("float for an integer", {"stamp.resolution": 12.5}, "stamp.resolution",
                "expected an integer", "got 12.5"),
    config_case("string for a boolean", {"output.paraview": "no"}, "output.paraview",
                "expected true or false", "got 'no'"),
    config_case("point of two coordinates", {"sites.points": [[0.0, 0.0], [0.5, 0.25, 2.0]]},
                "sites.points[0]", "expected a list of 3 numbers", "got 2 entries"),
    config_case("list for a number", {"descriptors.window": [0.7]}, "descriptors.window",
                "expected a number", "got [0.7]"),
    config_case("negative size", {"object.edge": -2.0}, "object.edge", "expected a value > 0", "got -2.0"),
    config_case("zero element size", {"mesh.fine_size": 0}, "mesh.fine_size",
                "expected a value > 0", "got 0"),
    config_case("NaN element size", {"mesh.coarse_size": NAN}, "mesh.coarse_size",
                "expected a finite number", "got nan"),
    config_case("negative modulus", {"object.material.E": -1.0e5}, "object.material.E",
                "expected a value > 0", "got -100000.0"),
    config_case("zero modulus", {"object.material.E": 0}, "object.material.E", "expected a value > 0",
                "got 0"),
    config_case("NaN modulus", {"object.material.E": NAN}, "object.material.E", "expected a finite number",
                "got nan"),
    config_case("infinite modulus", {"object.material.E": math.inf}, "object.material.E",
                "expected a finite number", "got inf"),
    config_case("Poisson ratio 0.5", {"object.material.nu": 0.5}, "object.material.nu",
                "expected a value in (-1.0, 0.5)", "got 0.5"),
    config_case("Poisson ratio above 0.5", {"object.material.nu": 0.7}, "object.material.nu",
                "expected a value in (-1.0, 0.5)", "got 0.7"),
    config_case("NaN Poisson ratio", {"object.material.nu": NAN}, "object.material.nu",
                "expected a finite number"),
    config_case("negative depth", {"patterns": [press(-0.05, 0.1)]}, "patterns[0].depths",
                "expected a value > 0", "got [-0.05, 0.1]"),
    config_case("zero depth", {"patterns": [press(0.0, 0.1)]}, "patterns[0].depths",
                "expected a value > 0", "got [0.0, 0.1]"),
    config_case("NaN depth", {"patterns": [press(0.05, NAN)]}, "patterns[0].depths[1]",
                "expected a finite number", "got nan"),
    config_case("depth through the object", {"patterns": [press(0.05, 2.5)]}, "patterns[0]",
                "expected depths smaller than the object's smallest extent (2.0)", "got 2.5"),
    config_case("depths not increasing", {"patterns": [press(0.1, 0.05)]}, "patterns[0].depths",
                "expected strictly increasing values", "got [0.1, 0.05]"),
    config_case("no depths", {"patterns": [press()]}, "patterns[0].depths",
                "expected at least one entry", "got []"),
    config_case("negative window width", {"descriptors.window": -0.7}, "descriptors.window",
                "expected a value > 0", "got -0.7"),
    config_case("NaN window width", {"descriptors.window": NAN}, "descriptors.window",
                "expected a finite number", "got nan"),
    config_case("zero tool radius", {"tool.radius": 0.0}, "tool.radius", "expected a value > 0",
                "got 0.0"),
    Case("tool larger than the object", "config", lambda ws: _every_scene_command(
        ws.scene(**{"tool.radius": 5.0}), "tool.radius",
        "expected a tool radius <= half the object's smallest extent (1.0)", "got 5.0"), fenics=True),
    Case("tool larger than the pillow", "config", lambda ws: _every_scene_command(
        tiny_pillow(ws.root, **{"object.size": [0.6, 0.5, 0.4], "tool.radius": 5.0, "mesh.coarse_size": 0.2,
                                "sites.points": [[0.0, 0.0, 0.4]], "stamp.radius": 0.3,
                                "descriptors.window": 0.1, "patterns": [press(0.05)]}),
        "tool.radius", "expected a tool radius <= half the object's smallest extent (0.2)", "got 5.0"),
        fenics=True),
    config_case("probe tip larger than the object", {"patterns": [{"kind": "probe", "tip_radius": 1.5,
                                                                   "depths": [0.1]}]},
                "patterns[0].tip_radius", "expected a tool radius <= half the object's smallest extent (1.0)",
                "got 1.5"),
    Case("tool larger than a user mesh", "config", lambda ws: [
        Cli([cmd, str(_user_block_scene(ws, **{"tool.radius": 0.6}))], 2,
            ("tool.radius", "expected a tool radius <= half the object's smallest extent (0.5)", "got 0.6"))
        for cmd in ("check", "mesh", "segment", "acquire")], fenics=True),
    config_case("stamp radius larger than the object", {"stamp.radius": 3.0}, "stamp.radius",
                "expected a stamp radius smaller than the object (2.0)", "got 3.0"),
    config_case("stamp grid too coarse", {"stamp.resolution": 2}, "stamp.resolution",
                "expected a value in [4, 1024]", "got 2"),
    config_case("fine mesh coarser than coarse", {"mesh.fine_size": 0.75}, "mesh.fine_size",
                "expected fine_size <= coarse_size (0.5)", "got 0.75"),
    config_case("coarse mesh larger than the object", {"mesh.coarse_size": 1.5},
                "mesh.coarse_size", "expected coarse_size <= half the smallest extent (1.0)", "got 1.5"),
    config_case("missing required key", {"stamp.radius": None}, "stamp.radius", "missing required key"),
    config_case("no patterns", {"patterns": None}, "patterns",
                "missing required key"),
    config_case("kernel width range reversed", {"fit.sigma_rho": [1.0, 0.1]}, "fit.sigma_rho",
                "expected [min, max] with min < max", "got [1.0, 0.1]"),
    config_case("NaN kernel width", {"fit.sigma_u": [NAN, 1.0]}, "fit.sigma_u[0]", "expected a finite number",
                "got nan"),
    config_case("solver floor above the first step", {"solver.min_step": 0.5}, "solver.min_step",
                "expected min_step <= initial_step (0.25)", "got 0.5"),
    config_case("layers thicker than the object",
                {"object.layers": [{"name": "skin", "thickness": 1.5, "material": {"E": 1e5, "nu": 0.3}}]},
                "object.layers", "expected layers thinner in total than half the smallest extent (1.0)",
                "got 1.5"),
    config_case("scene name with a space", {"scene.name": "ti ny"}, "scene.name",
                "expected a name of letters, digits", "got 'ti ny'"),
    Case("missing scene file", "config",
         lambda ws: [Cli(acquire(ws.root / "nothere.toml"), 2, ("scene config", "nothere.toml",
                                                                "does not exist")),
                     Cli(["check", str(ws.root / "nothere.toml")], 2, ("does not exist",))], fenics=True),

    # ---- user mesh files (object.shape = "mesh"): `check`, `mesh` and `acquire` refuse them
    mesh_file_case("missing", "nothere.msh", "does not exist"),
    mesh_file_case("empty-vtu", "empty.vtu", "is empty (0 bytes)"),
    mesh_file_case("surface-vtu", "not a volume mesh (no tetrahedra; found triangle)"),
    mesh_file_case("inverted", "1 of 6 cells are inverted (negative volume"),
    mesh_file_case("degenerate", "cells are degenerate (zero volume"),
    mesh_file_case("bowtie", "non-manifold boundary"),
    mesh_file_case("three-on-a-face", "non-manifold: 1 face(s) are shared by more than two cells"),
    mesh_file_case("garbage-msh", "gmsh cannot read it"),

    # ---- points off the object's surface
    point_case("on a face's plane, far from the face", "1,0,5", 2, "--point",
               "expected a point on the surface", "got '1,0,5'", "3 m from the surface"),
    point_case("inside the object", "0,0,1", 2, "--point", "expected a point on the surface", "got '0,0,1'",
               "1 m from the surface"),
    point_case("two coordinates", "0,0", 2, "--point: expected X,Y,Z (three numbers)", "got '0,0'"),
    import_case("contact far from the surface", "0,0,5", "0,0,-0.1", 2, "--contact",
                "expected a point on the rest surface", "got [0.0, 0.0, 5.0]", "3 m from the surface"),
    import_case("zero tool displacement", "0,0,2", "0,0,0", 2, "--tool-displacement",
                "expected a non-zero displacement", "got 0,0,0"),
    import_case("NaN contact", "0,nan,2", "0,0,-0.1", 2, "--contact", "expected three finite numbers",
                "got '0,nan,2'"),
    enrich_case("contact far from the surface", lambda r: ["--contact", "0.5", "0.5", "9"], 2, "--contact",
                "expected a point on the bound surface", "[0.5 0.5 9. ]", "at distance 9"),

    # ---- command-line arguments
    enrich_case("NaN contact", lambda r: ["--contact", "0", "nan", "0"], 2, "--contact",
                "expected finite numbers", "nan"),
    enrich_case("zero dent width", lambda r: ["--width", "0"], 2, "--width", "expected a width > 0",
                "got 0.0"),
    enrich_case("not an integer", lambda r: ["--frames", "abc"], 2, "argument --frames",
                "expected an integer in 1..100000", "'abc'"),
    enrich_case("vertex out of range", lambda r: ["--vertex", "999999"], 2, "--vertex",
                "expected surface vertex indices in 0..", "[999999]"),
    fit_case("zero grid", ["--grid", "0"], 2, "argument --grid", "expected an integer in 1..400", "got '0'"),
    fit_case("grid of a million points per width", ["--grid", "1000000"], 2, "argument --grid",
             "expected an integer in 1..400", "got '1000000'"),
    enrich_case("displacement file a folder", lambda r: ["--displacement", str(r / "u.npy")], 2,
                "--displacement: expected a .npy file", "u.npy", "which is a folder",
                files=_folder_in("u.npy")),
    fit_case("NaN kernel width", ["--sigma-rho", "nan", "1"], 2, "argument --sigma-rho",
             "expected a finite width > 0", "got 'nan'"),
    fit_case("reversed kernel widths", ["--sigma-u", "1", "0.1"], 2, "--sigma-u", "expected MIN <= MAX",
             "got 1 0.1"),
    fit_case("negative regularisation", ["--regularization", "-1"], 2, "argument --regularization",
             "expected a finite number >= 0", "got '-1'"),
    Case("more ranks per example than ranks", "arguments",
         lambda ws: [Cli(acquire(ws.scene()) + ["--ranks-per-example", "2"], 2,
                         ("--ranks-per-example", "expected an integer in 1..1", "got 2"))], fenics=True),
    Case("bad shard", "arguments",
         lambda ws: [Cli(acquire(ws.scene()) + ["--shard", "2/2"], 2,
                         ("--shard", "expected I/N with 0 <= I < N",
                                                                        "got 2/2"))], fenics=True),

    # ---- runtime inputs: NaN, wrong shapes, wrong dtypes
    enricher_case("NaN site descriptor", lambda e, s: e.weights(np.r_[np.nan, np.zeros(39)], np.ones(36)),
                  ValueError, "site: expected finite values", "got 1 NaN"),
    enricher_case("site descriptor of the wrong length", lambda e, s: e.weights(np.zeros(39), np.ones(36)),
                  ValueError, "site: expected an array of shape (..., 40)", "got shape (39,)"),
    enricher_case("complex deformation descriptor", lambda e, s: e.weights(np.zeros(40), np.ones(36,
                                                                                                 complex)),
                  TypeError, "deformation: expected a real numeric array", "complex128"),
    enricher_case("NaN bind points", lambda e, s: _bind(e, s, points=_nan_row(s.points)), ValueError,
                  "points", "expected finite values"),
    enricher_case("2-d surface normals", lambda e, s: _bind(e, s, surface_normals=s.surface_normals[:, :2]),
                  ValueError, "surface_normals", "expected an array of shape", "got shape"),
    enricher_case("NaN displacement", lambda e, s: _bind(e, s).enrich(P0, _nan_row(_dent(s))), ValueError,
                  "displacement: expected finite values", "displacement[3]"),
    enricher_case("displacement of the wrong shape", lambda e, s: _bind(e, s).enrich(P0, _dent(s)[:-1]),
                  ValueError, "displacement: expected an array of shape", "got shape"),
    enricher_case("string displacement", lambda e, s: _bind(e, s).enrich(P0, _dent(s).astype(str)), TypeError,
                  "displacement: expected a real numeric array", "<U"),
    enricher_case("NaN contact point", lambda e, s: _bind(e, s).enrich([0.5, np.nan, 0.0], _dent(s)),
                  ValueError, "contact_point: expected finite values"),
    enrich_case("displacement file of the wrong shape", lambda r: ["--displacement", str(r / "u.npy")], 1,
                "displacement: expected an array of shape", "got shape (5, 3)",
                files=_npy("u.npy", np.zeros((5, 3)))),
    enrich_case("complex displacement file", lambda r: ["--displacement", str(r / "u.npy")], 1,
                "displacement: expected a real numeric array", "complex128",
                files=_npy("u.npy", np.zeros((10, 3), complex))),
    enrich_case("pickled displacement file", lambda r: ["--displacement", str(r / "u.npy")], 1,
                "--displacement: expected a .npy file", "u.npy", "numpy cannot read",
                files=_npy("u.npy", np.array([None] * 3, dtype=object), allow_pickle=True)),
    enrich_case("missing displacement file", lambda r: ["--displacement", str(r / "u.npy")], 2,
                "--displacement: expected a .npy file", "u.npy", "does not exist"),

    # ---- database files: damaged, foreign, another schema, empty, unfitted, another scene's
    database_case("truncated", TruncatedDatabaseError, "slab.h5", "truncated or damaged"),
    database_case("foreign", ForeignFileError, "not a ddenrich example database", "no 'format' attribute",
                  "['mesh']"),
    database_case("text", NotADatabaseError, "not an HDF5 file", "[scene]"),
    database_case("empty file", NotADatabaseError, "empty (0 bytes)"),
    database_case("schema 99", SchemaVersionError, "schema version 99", "reads schema version 1", "newer"),
    database_case("schema 0", SchemaVersionError, "schema version 0", "reads schema version 1", "older"),
    Case("missing database", "database",
         lambda ws: [Cli(["inspect", str(ws.root / "no.h5")], 2, ("no.h5", "does not exist")),
                     Cli(["fit", str(ws.root / "no.h5")], 2, ("no.h5", "does not exist")),
                     Api(lambda: Enricher.load(ws.root / "no.h5"), FileNotFoundError,
                         ("no.h5", "does not exist"))]),
    Case("empty database to fit", "database",
         lambda ws: [Cli(["fit", str(p := _empty_db(ws)), "--no-figure"], 1,
                         ("empty.h5", "expected at least one usable example", "got none")),
                     Api(lambda: KernelWidths().fit(p), EmptyExampleSetError, ("got none",))]),
    Case("only failed examples to fit", "database",
         lambda ws: [Cli(["fit", str(_failed_only_db(ws)), "--no-figure"], 1,
                         ("failed.h5", "expected at least one usable example", "3 failed"))]),
    Case("database without a model", "database",
         lambda ws: [Cli(["enrich", str(p := _unfitted_db(ws))], 1, ("unfitted.h5", "holds no fitted model",
                                                                     "ddenrich fit")),
                     Api(lambda: Enricher.load(p), NotFittedError, ("holds no fitted model",
                                                                    "ddenrich fit"))]),
    Case("database of other physics", "database", _physics_changed, fenics=True),
    Case("truncated scene database to acquire", "database",
         lambda ws: [Cli(acquire(_truncated_scene_db(ws)), 1, ("tiny.h5", "truncated or damaged"))],
         fenics=True),

    # ---- (issue 13) 1. errors that were tracebacks at the CLI: the argument is named
    enrich_case("unknown example key", lambda r: ["--example", "no-such-key"], 2, "--example",
                "expected the key of an example stored in", "12 stored", "got 'no-such-key'"),
    enrich_case("unknown object", lambda r: ["--object", "nope"], 2, "--object",
                "expected one of the objects stored in", "['slab']", "got 'nope'"),
    enrich_case("dent overflowing the descriptors", lambda r: ["--dent", "1e130"], 2, "--dent",
                "expected a depth of magnitude below the object's smallest extent (0.4)", "got 1e+130"),
    enrich_case("frames too large for numpy", lambda r: ["--frames", "100000000000000000000"], 2,
                "argument --frames", "expected an integer in 1..100000", "got '100000000000000000000'"),

    # ---- 2. non-finite output: refused before any NaN
    enrich_case("dent of 1e200", lambda r: ["--dent", "1e200"], 2, "--dent", "got 1e+200"),
    enrich_case("negative dent through the object", lambda r: ["--dent", "-5"], 2, "--dent",
                "expected a depth of magnitude below the object's smallest extent (0.4)", "got -5"),
    enricher_case("displacement of 1e300", lambda e, s: _bind(e, s).enrich(P0, _dent(s) * 1e302), ValueError,
                  "displacement: expected components of magnitude at most 1e+06 x the bound object's size",
                  "got 2e+300 at displacement["),
    enricher_case("displacement of 1e130", lambda e, s: _bind(e, s).enrich(P0, _dent(s) * 1e132), ValueError,
                  "displacement: expected components of magnitude at most 1e+06", "(a unit error?)"),
    enricher_case("infinite displacement far from the contact", lambda e, s: _bind(e, s).enrich(P0,
                                                                                                _far_inf(s)),
                  ValueError, "displacement: expected finite values, got [", "inf", "at displacement["),
    enricher_case("surface displacement of 1e300",
                  lambda e, s: _bind(e, s, surface_points=s.surface_points).enrich(
                      P0, _dent(s), surface_displacement=np.full_like(s.surface_points, 1e300)),
                  ValueError, "surface_displacement: expected components of magnitude at most 1e+06",
                  "got 1e+300"),
    Case("enrich displacement file of 1e300", "runtime", lambda ws: [Cli(
        ["enrich", str(ws.copy("fitted")), "--displacement", str(_npy_of(ws, np.full((1350, 3), 1e300)))], 1,
        ("displacement: expected components of magnitude at most 1e+06", "got 1e+300"))]),

    # ---- 3. scene files that are not UTF-8 TOML: named, exit 2
    scene_file_case("latin-1", lambda ws: _scene_bytes(ws, "latin.toml", lambda t: t.encode("latin-1")),
                    "latin.toml", "expected UTF-8 text, got the byte 0xe9 at line",
                    "a latin-1 or cp1252 file?"),
    scene_file_case("UTF-16", lambda ws: _scene_bytes(ws, "wide.toml", lambda t: t.encode("utf-16")),
                    "wide.toml", "expected UTF-8 text, got UTF-16", "byte-order mark"),
    scene_file_case("UTF-16 without a byte-order mark",
                    lambda ws: _scene_bytes(ws, "le.toml", lambda t: t.encode("utf-16-le")),
                    "le.toml", "expected UTF-8 text, got a NUL byte at offset 1"),
    scene_file_case("a folder", lambda ws: _folder(ws, "tiny.toml"), "scene config", "tiny.toml",
                    "expected a TOML file, got a folder"),
    Case("scene file a database", "config", lambda ws: [
        Cli([*argv[:1], str(ws.copy("fitted")), *argv[1:]], 2,
            ("slab.h5", "expected a TOML text file, got an HDF5 "
                                                                  "file (an example database?"))
        for argv in (["check"], ["mesh"], ["segment"], ["acquire", "--no-progress"],
                     ["run", "--no-progress"])],
        fenics=True),
    Case("experiment config a folder", "config", lambda ws: [
        Cli(["experiment", str(_folder(ws, "exp.toml"))], 2, ("experiment config", "exp.toml",
                                                              "expected a TOML file, got a folder"))],
         fenics=True),
    Case("experiment config in latin-1", "config", lambda ws: [
        Cli(["experiment", str(_latin_experiment(ws))], 2, ("exp.toml", "expected UTF-8 text", "0xe9"))],
        fenics=True),

    # ---- 4. scenes `check` refuses before anything is written (segment wrote meshes and a database)
    Case("drag longer than the object", "config", lambda ws: _every_scene_command(
        ws.scene(patterns=[{"kind": "shear", "depth": 0.05, "drags": [500.0], "directions": 1}]),
        "patterns[0].drags", "expected drags smaller than the object's smallest extent (2)", "got 500.0"),
         fenics=True),
    config_case("second drag longer than the cube", {"patterns": [{"kind": "shear", "depth": 0.05,
                                                                   "drags": [0.1, 2.5]}]},
                "patterns[0].drags", "smallest extent (2)", "got 2.5"),
    Case("coarse mesh of 1e19 cells", "config", lambda ws: _every_scene_command(
        ws.scene(**{"mesh.coarse_size": 1e-6, "mesh.fine_size": 1e-6}), "mesh.coarse_size",
        "expected element sizes that give a coarse mesh of at most 5e+07 cells", "got 1e-06",
        "about 4.8e+19 cells"), fenics=True),
    config_case("fine mesh of 3e12 cells", {"mesh.fine_size": 1e-4}, "mesh.fine_size",
                "a fine mesh of at most 5e+07 cells", "got 0.0001", "about 2.7e+12 cells"),
    config_case("uniform fine mesh of 6e9 cells", {"mesh.fine_size": 0.002, "mesh.uniform_fine": True},
                "mesh.fine_size", "a fine mesh of at most 5e+07 cells", "about 6e+09 cells"),
    config_case("truncated fine domain smaller than the stamp", {"mesh.fine_extent": 0.1}, "mesh.fine_extent",
                "expected fine_extent >= sqrt(2) x stamp.radius (0.848528", "got 0.1"),
    Case("support face a cube does not have", "config", lambda ws: _every_scene_command(
        ws.scene(**{"object.support": "top"}), "object.support",
        "expected one of 'bottom', 'none' for a generated shape", "got 'top'"), fenics=True),
    Case("restriction box beside the object", "config", lambda ws: _every_scene_command(
        ws.scene(**{"sites.restrict": {"box": [[5.0, 5.0, 5.0], [6.0, 6.0, 6.0]]}}), "sites.restrict.box",
        "expected a box that meets the object (its bounding box [[-1.0, -1.0, 0.0], [1.0, 1.0, 2.0]])",
        "got [[5.0, 5.0, 5.0], [6.0, 6.0, 6.0]]"), fenics=True),
    Case("restriction box below the pillow", "config", lambda ws: [Cli(acquire(tiny_pillow(
        ws.root, **{"sites.restrict": {"box": [[-2.0, -2.0, -2.0], [2.0, 2.0, -0.5]]}})), 2,
        ("sites.restrict.box", "its bounding box [[-1.5, -1.0, 0.0], [1.5, 1.0, 0.8]]"))], fenics=True),
    Case("restriction box inside the cube", "config", lambda ws: _writing_commands(
        ws.scene(**{"sites.restrict": {"box": [[-0.5, -0.5, 0.5], [0.5, 0.5, 1.5]]}}), "sites.restrict.box",
        "expected a box that holds part of the object's surface", "got [[-0.5, -0.5, 0.5], [0.5, 0.5, 1.5]]",
        "it lies inside the object"), fenics=True),
    Case("restriction box inside a user mesh", "config", lambda ws: _user_mesh_calls(
        ws, {"sites.restrict": {"box": [[0.5, 0.5, 0.25], [1.5, 1.5, 0.75]]}}, "sites.restrict.box",
        "expected a box that holds part of the object's surface"), fenics=True),
    Case("restriction to a surface group", "config", lambda ws: _every_scene_command(
        ws.scene(**{"sites.restrict": {"group": "skin"}}), "sites.restrict.group",
        "restricts the points by sites.restrict.box only", "got 'skin'"), fenics=True),
    Case("drag longer than a user mesh", "config", lambda ws: _user_mesh_calls(
        ws, {"patterns": [{"kind": "shear", "depth": 0.05, "drags": [5.0], "directions": 1}]},
        "patterns[0].drags", "smallest extent (1)", "got 5.0"), fenics=True),
    Case("restriction box beside a user mesh", "config", lambda ws: _user_mesh_calls(
        ws, {"sites.restrict": {"box": [[5.0, 5.0, 5.0], [6.0, 6.0, 6.0]]}}, "sites.restrict.box",
        "its bounding box [[0.0, 0.0, 0.0], [2.0, 2.0, 1.0]]"), fenics=True),
    Case("user mesh refined to 3e12 cells", "config", lambda ws: _user_mesh_calls(
        ws, {"mesh.fine_size": 1e-4}, "mesh.fine_size", "a fine mesh of at most 5e+07 cells",
        "with the object's volume V = 4"), fenics=True),
    Case("support group a user mesh does not have", "config", lambda ws: _user_mesh_calls(
        ws, {"object.support": "clamp"}, "object.path",
        "object.support = 'clamp' is not a physical surface group"),
        fenics=True),

    # ---- 5. damaged models: refused on load, by inspect and enrich
    model_case("negative sigma_rho", _set(sigma_rho=-0.1), "/model",
               "sigma_rho: expected a finite number > 0", "got -0.1", "refit the model"),
    model_case("NaN sigma_u", _set(sigma_u=NAN), "sigma_u: expected a finite number > 0", "got nan"),
    model_case("stamp radius 0", _set(stamp_radius=0.0), "stamp_radius: expected a finite number > 0",
               "got 0.0"),
    model_case("top_k 0", _set(top_k=0), "top_k: expected none or an integer >= 1", "got 0"),
    model_case("negative regularization", _set(regularization=-1e-8),
               "regularization: expected a finite number >= 0"),
    model_case("site order 9", _set(site_order=9), "site_order: expected an integer in 0..6", "got 9"),
    model_case("site array of the wrong width", _edit_array("site", lambda a: a[:, :39]), "array 'site'",
               "expected shape (12, 40)", "got shape (12, 39)"),
    model_case("deformation array of the wrong width", _edit_array("deformation", lambda a: a[:, :9]),
               "array 'deformation'", "expected shape (12, 36)", "got shape (12, 9)"),
    model_case("coefficients deleted", _edit_array("coefficients", None), "missing entry 'coefficients'",
               "refit the model (ddenrich fit)"),
    model_case("resolution unlike the stamps",
               _set(resolution=48), "resolution: expected the coefficient stamps' "
                                                                    "grid G = 16", "got 48"),
    model_case("unknown frame mode", _set(descriptor__frame_mode="twist"),
               "descriptor.frame_mode: expected one of", "got 'twist'"),
    model_case("negative window cutoff",
               _set(descriptor__cutoff=-5.0), "descriptor.cutoff: expected a finite "
                                                                        "number > 0"),
    model_case("example keys of another model", _set(example_keys=["a",
                                                                   "b"]), "example_keys: expected a list of "
                                                                               "12 strings", "got 2 entries"),

    # ---- 6. fit and enrich arguments, all checked before anything is written
    fit_case("figure under a regular file", ["--png", "{root}/notes.txt/fit.png"], 2, "--png",
             "which lies under", "notes.txt', a file", files=_text_file("notes.txt")),
    fit_case("figure without .png", ["--png", "{root}/figure"], 2,
             "--png: expected a file name ending in .png", "figure'"),
    enrich_case("output without .npz", lambda r: ["--out", str(r / "result")], 2,
                "--out: expected a file name ending in .npz", "result'"),
    enrich_case("output under a regular file", lambda r: ["--out", str(r / "notes.txt" / "x.npz")], 2,
                "--out", "which lies under", "notes.txt', a file", files=_text_file("notes.txt")),
    enrich_case("output that is a folder", lambda r: ["--out", str(r / "result.npz")], 2,
                "--out: expected a file name ending in .npz", "which is a folder",
                files=_folder_in("result.npz")),
    enrich_case("slide off the surface", lambda r: ["--slide", "5", "0", "0", "--frames", "3"], 2,
                "--slide: expected a slide that keeps the contacts on the bound surface", "got 5 0 0",
                "at frame 2 of 3"),
    enrich_case("frames written as a float", lambda r: ["--frames", "1e20"], 2, "argument --frames",
                "expected an integer in 1..100000", "got '1e20'"),
    enrich_case("slide of one frame", lambda r: ["--slide", "0.1", "0", "0"], 2,
                "--frames: expected an integer >= 2 with --slide", "got 1"),
    enrich_case("dent narrower than a point spacing", lambda r: ["--width", "1e-200"], 2,
                "--width: expected a width of at least 0.01 x the window h (0.0012)", "got 1e-200"),
    Case("run frames 0", "arguments", lambda ws: [Cli(["run", str(ws.scene()), "--frames", "0"], 2,
                                                      ("argument --frames",
                                                       "expected an integer in 1..100000", "got '0'"))]),

    # ---- 7. bind and enrich inputs the runtime could refuse
    enricher_case("all-zero volumes", lambda e, s: _bind(e, s, volumes=np.zeros_like(s.volumes)), ValueError,
                  "volumes: expected quadrature volumes with a positive sum", "got all 1350 zero"),
    enricher_case("surface 100 m from the points", lambda e, s: _bind(e, s, surface_points=s.surface_points
                                                                      + 100.0),
                  ValueError, "surface_points: expected surface vertices on the material",
                  "674 of 674 vertices without material", "from the nearest point"),
    enricher_case("all-zero density", lambda e, s: _bind(e, s).enricher.bind(
        s.points, s.volumes, s.surface_points, s.surface_normals, s.surface_triangles,
        density=np.zeros(1350)),
        ValueError, "surface_points: expected surface vertices on the material",
                  "positive volume and density"),
    enricher_case("empty triangle array", lambda e, s: _bind(e, s, surface_triangles=np.zeros((0, 3), int)),
                  ValueError, "surface_triangles: expected at least one triangle", "got shape (0, 3)"),
    enricher_case("no contact", lambda e, s: _bind(e, s).enrich(np.zeros((0, 3)), _dent(s)), ValueError,
                  "contact_point: expected at least one contact", "got shape (0, 3)"),

    # ---- 8. units: a tool in mm against a model in m
    enricher_case("tool radius in mm", lambda e, s: _bind(e, s).enrich(P0, _dent(s), tool=(P0 + [0, 0, 20.0],
                                                                                           20.0)),
                  ValueError, "tool radius: expected at most 10 x the model's stamp radius (0.3: at most 3)",
                  "got 20", "a unit error"),
    enricher_case("tool holding the whole surface", lambda e, s: _bind(e, s).enrich(
        P0, _dent(s), tool=([0.5, 0.5, -0.2], 2.9)), ValueError,
        "tool: expected a sphere that does not contain the whole render surface",
                  "all 674 deformed surface vertices"),

    # ---- 9. import-example: meshio's exit, negative coordinates typed as users type them
    import_case("empty deformed surface", "0,0,2", "0,0,-0.1", 2, "--deformed: expected a surface mesh file",
                "scan.vtu", "is empty (0 bytes)", scan=lambda p: p.write_bytes(b""), category="arguments"),
    import_case("garbled deformed surface", "0,0,2", "0,0,-0.1", 1, "deformed surface", "scan.vtu",
                "meshio cannot read it", "Couldn't read file", scan=lambda p: p.write_text("hello"),
                category="arguments"),
    import_case("deformed surface a folder", "0,0,2", "0,0,-0.1", 2, "--deformed", "which is a folder",
                scan=lambda p: p.mkdir(), category="arguments"),
    import_case("negative contact off the surface", "-0.5,-0.25,5", "0,0,-0.1", 2, "--contact",
                "expected a point on the rest surface", "got [-0.5, -0.25, 5.0]", "m from the surface"),
    import_case("negative zero displacement", "0,0,2", "-0,-0,-0", 2, "--tool-displacement",
                "expected a non-zero displacement"),
    import_case("negative contact of two numbers", "-0.5,-0.25", "0,0,-0.1", 2, "--contact",
                "expected three finite numbers X,Y,Z", "got '-0.5,-0.25'"),
    point_case("infinite point", "1e400,0,2", 2, "--point: expected X,Y,Z (three finite numbers)",
               "got '1e400,0,2'"),
    Case("mesh folder a regular file", "arguments", _mesh_into_a_file, fenics=True),
    point_case("negative point of two numbers", "-1,-1", 2, "--point: expected X,Y,Z (three numbers)",
               "got '-1,-1'"),
    point_case("negative point off the surface", "-5,0,0.5", 2, "--point", "expected a point on the surface",
               "got '-5,0,0.5'", "4 m from the surface"),
    Case("garbled user mesh file (meshio exits)", "mesh file",
         lambda ws: [Cli([cmd, str(_garbled_user_mesh(ws))], 2, (
        "object.path", "expected a readable, valid volume mesh file", "meshio cannot read it",
        "Couldn't read file")) for cmd in ("check", "mesh", "acquire")], fenics=True),
]


# -- the test ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def shared(tmp_path_factory, fitted_db, slab):
    return {"fitted": fitted_db, "slab": slab}


@pytest.fixture(scope="module")
def segmented(tmp_path_factory):
    """The tiny cube segmented (its object in a database, no solve)."""
    folder = tmp_path_factory.mktemp("segmented")
    assert main(["segment", str(tiny_cube(folder))]) == 0
    return folder / "out" / "tiny.h5"


@pytest.mark.parametrize("case", [c.param() for c in CASES])
def test_bad_input(case, tmp_path, shared, request, capsys, monkeypatch):
    monkeypatch.delenv("DDENRICH_TRACEBACK", raising=False)
    monkeypatch.chdir(tmp_path)  # a relative default output (runs/<name>) would land here
    ws = Workspace(tmp_path / "case", dict(shared))
    ws.root.mkdir()
    if case.fenics and "import-example" in case.kind:
        ws.shared["segmented"] = request.getfixturevalue("segmented")
    calls = case.build(ws)
    capsys.readouterr()
    before = snapshot(tmp_path)
    for call in calls:
        if isinstance(call, Cli):
            code = main([str(a) for a in call.argv])
            err = capsys.readouterr().err
            assert code == call.exit, f"{call.argv[0]}: exit {code}, expected {call.exit}; stderr: {err}"
            assert "Traceback" not in err, err
            message = err
        else:
            with pytest.raises(call.error) as info:
                call.call()
            message = str(info.value)
        for fragment in call.says:
            assert fragment in message, f"{fragment!r} not in: {message}"
    after = snapshot(tmp_path)  # (holds folders too: a created output folder shows up here)
    assert after == before, ("a refused input changed the disk: "
                             f"{sorted(set(after.items()) ^ set(before.items()))}")


def test_the_catalogue_has_at_least_30_kinds():
    kinds = [c.kind for c in CASES]
    assert len(set(kinds)) == len(kinds) and len(kinds) >= 30
    assert {c.category for c in CASES} == {"config", "mesh file", "off the surface", "arguments", "runtime",
                                          "database"}


@pytest.mark.fenics
def test_a_valid_user_mesh_passes_the_same_checks(tmp_path, capsys):
    """The control: the mesh-file checks accept a good file (tests/meshfiles.py's 6-tet block)."""
    nodes, tets = tet_block()
    write_mesh(tmp_path / "block.vtu", nodes * [2.0, 2.0, 1.0], [("tetra", tets)])
    scene = tiny_cube(tmp_path, **USER_MESH, **{"object.path": "block.vtu", "mesh.coarse_size": 1.0})
    assert main(["check", str(scene)]) == 0
    assert "valid scene 'tiny'" in capsys.readouterr().out
