"""The vocabulary of the bad-input catalogue (tests/reliability/test_bad_input_catalogue.py)
and the helpers that build its cases: a Case holds calls (``Cli``: ``main(argv)`` -> exit
code and stderr; ``Api``: a call -> an exception) built in the case's own folder
(``Workspace``), which the test snapshots before and after."""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
import pytest

from ddenrich.database import ExampleDatabase
from ddenrich.runtime import Enricher
from tests import builders, synthetic
from tests.meshfiles import bad_mesh_file, tet_block, write_mesh
from tests.scenes import tiny_cube

NAN = math.nan


# -- the table's vocabulary ----------------------------------------------------------------


@dataclass(frozen=True)
class Cli:
    """``main(argv)`` must return ``exit`` and print every string of ``says`` on stderr."""

    argv: list
    exit: int
    says: tuple


@dataclass(frozen=True)
class Api:
    """``call()`` must raise ``error`` whose message holds every string of ``says``."""

    call: Callable
    error: type
    says: tuple


@dataclass(frozen=True)
class Case:
    kind: str
    category: str  # config | mesh file | off the surface | arguments | runtime | database
    build: Callable  # (Workspace) -> list of Cli / Api
    fenics: bool = False

    def param(self):
        return pytest.param(self, id=self.kind, marks=[pytest.mark.fenics] if self.fenics else [])


@dataclass
class Workspace:
    """The case's folder and the shared fixtures it may copy in."""

    root: Path
    shared: dict = field(default_factory=dict)

    def scene(self, edit: tuple[str, str] | None = None, **overrides) -> Path:
        """The tiny cube in the case's folder with ``overrides`` (tests/scenes.py), then the
        text ``edit`` (old, new) applied to the file, for TOML that no override can write."""
        path = tiny_cube(self.root, **overrides)
        if edit is not None:
            text = path.read_text()
            assert edit[0] in text, f"scene edit {edit[0]!r} does not apply"
            path.write_text(text.replace(*edit, 1))
        return path

    def copy(self, name: str, as_name: str | None = None) -> Path:
        src = self.shared[name]
        dst = self.root / (as_name or src.name)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dst)
        return dst


def acquire(path) -> list:
    return ["acquire", str(path), "--no-progress"]


def config_case(kind: str, overrides: dict, *says: str, edit: tuple[str, str] | None = None) -> Case:
    """A bad scene config (the tiny cube with ``overrides``, or a text ``edit``) fed to
    `ddenrich acquire` (the command that would write): exit 2. `acquire` imports DOLFINx (its
    MPI) before it reads the scene: fenics."""
    return Case(kind, "config", lambda ws: [Cli(acquire(ws.scene(edit, **overrides)), 2, says)], fenics=True)


def mesh_scene(ws: Workspace, kind: str) -> Path:
    """The tiny cube whose object is the bad user mesh file ``bad_mesh_file(kind)`` (tests/meshfiles.py)."""
    bad = bad_mesh_file(ws.root, kind)
    return ws.scene(**USER_MESH, **{"object.path": bad.name})


#: Overrides that make the tiny cube's object a user mesh (``object.path`` to be added).
USER_MESH = {"object.shape": "mesh", "object.edge": None}


def _every_scene_command(scene: Path, *says: str) -> list:
    """The calls of every command that loads a scene, each refusing it (exit 2)."""
    return [Cli(argv, 2, says) for argv in (
        ["check", scene], ["mesh", scene], ["segment", scene], acquire(scene),
        ["run", scene, "--no-progress"], ["fit", scene, "--no-figure"],
        ["import-example", scene, "--deformed", "scan.vtu", "--contact", "0,0,2", "--tool-displacement",
         "0,0,-0.1"])]


def _user_block_scene(ws: Workspace, **overrides) -> Path:
    """The tiny cube whose object is a user mesh: the 6-tet block scaled to 2 x 2 x 1."""
    nodes, tets = tet_block()
    write_mesh(ws.root / "block.vtu", nodes * [2.0, 2.0, 1.0], [("tetra", tets)])
    return ws.scene(**USER_MESH, **{"object.path": "block.vtu", "mesh.coarse_size": 0.5}, **overrides)


def mesh_file_case(kind: str, *says: str) -> Case:
    """A bad user mesh file: `check`, `mesh` and `acquire` refuse it at object.path (exit 2)."""
    def build(ws):
        scene = mesh_scene(ws, kind)
        says_all = ("object.path", "expected a readable, valid volume mesh file", *says)
        return [Cli(["check", str(scene)], 2, says_all), Cli(["mesh", str(scene)], 2, says_all),
                Cli(acquire(scene), 2, says_all)]
    return Case(f"mesh file {kind}", "mesh file", build, fenics=True)


def database_file(ws: Workspace, kind: str) -> Path:
    """A damaged or foreign file in place of the fitted database."""
    path = ws.copy("fitted", "slab.h5")
    if kind == "truncated":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif kind == "foreign":
        path.unlink()
        with h5py.File(path, "w") as f:
            f["mesh/nodes"] = np.zeros((3, 3))
    elif kind == "text":
        path.write_text('[scene]\nname = "slab"\n')
    elif kind == "empty file":
        path.write_bytes(b"")
    elif kind.startswith("schema"):
        with h5py.File(path, "r+") as f:
            f.attrs["schema_version"] = np.int64(int(kind.split()[1]))
    return path


def database_case(kind: str, error: type, *says: str) -> Case:
    """A bad database file given to `ddenrich inspect`, `ddenrich fit` and Enricher.load."""
    def build(ws):
        path = database_file(ws, kind)
        return [Cli(["inspect", str(path)], 1, says), Cli(["fit", str(path), "--no-figure"], 1, says),
                Api(lambda: Enricher.load(path), error, says)]
    return Case(f"database {kind}", "database", build)


# -- runtime inputs (an Enricher loaded from the workspace's copy of the fitted database) ----


def enricher_case(kind: str, make_call: Callable, error: type, *says: str) -> Case:
    def build(ws):
        path = ws.copy("fitted")
        slab = ws.shared["slab"]

        def call():
            enricher = Enricher.load(path)
            return make_call(enricher, slab)
        return [Api(call, error, says)]
    return Case(f"runtime {kind}", "runtime", build)


def _bind(e, s, **change):
    args = dict(points=s.points, volumes=s.volumes, surface_points=s.surface_points,
                surface_normals=s.surface_normals, surface_triangles=s.surface_triangles)
    args.update(change)
    return e.bind(**args)


def _nan_row(a):
    a = np.array(a, dtype=float)
    a[3] = np.nan
    return a


P0 = np.array([5 / 14, 5 / 14, 0.0])  # a vertex of the slab's top face


def _dent(s):
    return synthetic.dent(s.points, P0, 0.02, 0.1)


# -- CLI cases around the fitted database (enrich, fit) ------------------------------------


def enrich_case(kind: str, args: Callable, exit: int, *says: str, files: Callable | None = None) -> Case:
    def build(ws):
        path = ws.copy("fitted")
        if files is not None:
            files(ws.root)
        return [Cli(["enrich", str(path), *args(ws.root)], exit, says)]
    return Case(f"enrich {kind}", "runtime" if "displacement" in kind else "arguments", build)


def _npy(name, value, **kw):
    def write(root):
        np.save(root / name, value, **kw)
    return write


def fit_case(kind: str, args: list, exit: int, *says: str, files: Callable | None = None) -> Case:
    """`ddenrich fit` of the fitted database with ``args`` (``{root}``: the case's folder);
    ``--no-figure`` unless the args name ``--png``."""
    def build(ws):
        if files is not None:
            files(ws.root)
        given = [a.format(root=ws.root) for a in args]
        figure = [] if "--png" in args else ["--no-figure"]
        return [Cli(["fit", str(ws.copy("fitted")), *figure, *given], exit, says)]
    return Case(f"fit {kind}", "arguments", build)


def _text_file(name: str) -> Callable:
    """A writer of the regular file ``<root>/<name>`` (an output path that runs under a file)."""
    return lambda root: (root / name).write_text("notes\n")


def _folder_in(name: str) -> Callable:
    """A writer of the folder ``<root>/<name>``."""
    return lambda root: (root / name).mkdir()


def _mesh_into_a_file(ws: Workspace) -> list:
    """`ddenrich mesh --out` naming a regular file, and a folder under it."""
    scene = ws.scene()
    notes = ws.root / "notes.txt"
    notes.write_text("notes\n")
    return [Cli(["mesh", scene, "--out", notes], 2, ("--out: expected a folder it can create or write to",
                                                      "notes.txt', which is a file")),
            Cli(["mesh", scene, "--out", notes / "meshes"], 2, ("--out", "which lies under",
                                                                "notes.txt', a file"))]


def _folder(ws: Workspace, name: str) -> Path:
    path = ws.root / name
    path.mkdir()
    return path


def _npy_of(ws: Workspace, value) -> Path:
    path = ws.root / "u.npy"
    np.save(path, value)
    return path


def _far_inf(s):
    """The dent with an infinite component at the point farthest from the contact (outside its window)."""
    u = _dent(s)
    u[int(np.argmax(((s.points - P0) ** 2).sum(axis=1))), 0] = np.inf
    return u


def _edit_array(name: str, change: Callable | None) -> Callable:
    """An edit of a model: ``arrays[name]`` replaced by ``change(it)``, or deleted (None)."""
    def edit(arrays, attrs):
        if change is None:
            del arrays[name]
        else:
            arrays[name] = change(arrays[name])
    return edit


def _latin_experiment(ws: Workspace) -> Path:
    path = ws.root / "exp.toml"
    path.write_bytes('[experiment]\nname = "r\u00e9sum\u00e9"\n'.encode("latin-1"))
    return path


def _writing_commands(scene: Path, *says: str) -> list:
    """`check` and the commands that mesh or segment ``scene`` (mesh, segment, acquire, run),
    each refusing it (exit 2)."""
    return [Cli(argv, 2, says) for argv in (["check", scene], ["mesh", scene], ["segment", scene],
                                            acquire(scene), ["run", scene, "--no-progress"])]


def _user_mesh_calls(ws: Workspace, overrides: dict, *says: str) -> list:
    """The user-mesh block scene with ``overrides``, refused by check and the commands that mesh it."""
    return _writing_commands(_user_block_scene(ws, **overrides), *says)


def _garbled_user_mesh(ws: Workspace) -> Path:
    """The tiny cube whose object is a .vtu file of five bytes (meshio exits on it)."""
    (ws.root / "garbled.vtu").write_text("hello")
    return ws.scene(**USER_MESH, **{"object.path": "garbled.vtu"})


def _empty_db(ws) -> Path:
    path = ws.root / "empty.h5"
    ExampleDatabase.create(path, fsync=False).close()
    return path


def _failed_only_db(ws) -> Path:
    path = ws.root / "failed.h5"
    with ExampleDatabase.create(path, fsync=False) as db:
        db.write_object(builders.make_object())
        for i in range(3):
            db.add_example(builders.make_example(i, status="failed"))
    return path


def _unfitted_db(ws) -> Path:
    slab = ws.shared["slab"]
    contacts, loads = synthetic.default_grid()
    ex, extra = synthetic.example_set(slab, contacts[:3], loads[:3])
    return synthetic.make_database(ws.root / "unfitted.h5", slab, ex, extra)


def _physics_changed(ws) -> list:
    """A database made by a scene with E = 1e5, then the scene says E = 2e5 (no --restart)."""
    path = ws.scene(**{"object.material.E": 2.0e5})
    (ws.root / "out").mkdir()
    scene = tiny_cube(ws.root / "made")  # the E = 1e5 scene that made the database
    from ddenrich.acquisition.scene.config import load_scene

    with ExampleDatabase.create(ws.root / "out" / "tiny.h5", scene=load_scene(scene).to_dict(),
                                fsync=False) as db:
        db.add_example(builders.make_example(0, obj="tiny"))
    return [Cli(acquire(path), 1, ("different [object] settings", "its 1 examples would not match",
                                   "--restart"))]


# -- import-example (needs the segmented TINY object) ----------------------------------------


def _one_triangle_scan(path: Path) -> None:
    import meshio

    meshio.write(str(path), meshio.Mesh(np.array([[0, 0, 1.9], [1, 0, 1.9], [0, 1, 1.9]]),
                                        [("triangle", np.array([[0, 1, 2]]))]))


def import_case(kind: str, contact: str, delta: str, exit: int, *says: str, scan: Callable | None = None,
                category: str = "off the surface") -> Case:
    """`ddenrich import-example` of the segmented tiny cube; ``scan(path)`` writes the deformed
    surface (default: one triangle 0.1 below the top face); the arguments are given as a user
    types them (``--contact -0.5,0,2``, no ``=``)."""
    def build(ws):
        scene = ws.scene()
        ws.copy("segmented", "out/tiny.h5")
        path = ws.root / "scan.vtu"
        (scan or _one_triangle_scan)(path)
        return [Cli(["import-example", str(scene), "--deformed", str(path), "--contact", contact,
                     "--tool-displacement", delta], exit, says)]
    return Case(f"import-example {kind}", category, build, fenics=True)


# -- scene and experiment files that are not UTF-8 TOML ------------------------------------


def _scene_bytes(ws: Workspace, name: str, encode: Callable) -> Path:
    """The tiny cube, with a comment holding an accented letter, written as ``encode(text)``."""
    text = ws.scene().read_text() + "# un résumé\n"
    path = ws.root / name
    path.write_bytes(encode(text))
    return path


def scene_file_case(kind: str, make: Callable, *says: str) -> Case:
    """A scene file that is not UTF-8 TOML (``make(ws)`` -> its path), given to every command
    that loads a scene: exit 2, the file named."""
    return Case(f"scene file {kind}", "config", lambda ws: _every_scene_command(make(ws), *says), fenics=True)


# -- damaged fitted models (the database is fine, its /model is not) -------------------------


def model_case(kind: str, edit: Callable, *says: str) -> Case:
    """The fitted database with its model rewritten after ``edit(arrays, attrs)``: `inspect`
    and `enrich` fail (exit 1), ``Enricher.load`` raises ValueError, each naming the entry."""
    def build(ws):
        path = ws.copy("fitted")
        with ExampleDatabase.open(path, "a", fsync=False) as db:
            arrays, attrs = db.read_model()
            edit(arrays, attrs)
            db.write_model(arrays, attrs)
        return [Cli(["inspect", str(path)], 1, says), Cli(["enrich", str(path)], 1, says),
                Api(lambda: Enricher.load(path), ValueError, says)]
    return Case(f"model {kind}", "database", build)


def _set(**changes) -> Callable:
    """An edit of a model: attributes set (``descriptor__cutoff``: a key of ``descriptor``)."""
    def edit(arrays, attrs):
        for key, value in changes.items():
            table, _, leaf = key.rpartition("__")
            (attrs[table] if table else attrs)[leaf] = value
    return edit


def point_case(kind: str, point: str, exit: int, *says: str) -> Case:
    return Case(f"mesh --point {kind}", "off the surface",
                lambda ws: [Cli(["mesh", str(ws.scene()), "--point", point], exit, says)], fenics=True)


def _truncated_scene_db(ws) -> Path:
    scene = ws.scene()
    (ws.root / "out").mkdir()
    shutil.copy2(database_file(ws, "truncated"), ws.root / "out" / "tiny.h5")
    return scene
