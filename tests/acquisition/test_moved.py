"""Names that moved to their home module stay importable from the old path, with a warning.

:func:`ddenrich.acquisition._moved.moved` builds the module ``__getattr__`` of every module
whose public names moved (issue 21: one home per name), and of every old module path that
acquisition/'s grouping by pipeline stage left behind (``ddenrich.acquisition.config`` is now
``ddenrich.acquisition.scene.config``; ``ddenrich.acquisition.coarse``, ``.sites`` and
``.pipeline`` are packages whose ``__init__`` forwards the old module's names). The old path
returns the home's object and emits a :class:`DeprecationWarning` that names the new module.
"""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
import types
import warnings
from pathlib import Path

import pytest

from ddenrich.acquisition._moved import moved

A = "ddenrich.acquisition"
ROOT = Path(__file__).resolve().parents[2]

#: Every old module path -> its new module; True where importing the new module needs DOLFINx
#: or gmsh (the old paths themselves import nothing heavy).
OLD_MODULES = {
    "config": ("scene.config", False), "shapes": ("scene.shapes", False),
    "materials": ("scene.materials", False), "patterns": ("scene.patterns", False),
    "mesh_sizes": ("scene.mesh_sizes", False),
    "meshing": ("mesh.meshing", True), "mesh_files": ("mesh.files", True), "mesh_views": ("mesh.views", True),
    "fine_problem": ("fine.problem", True), "solve": ("fine.solve", True),
    "stepping": ("fine.stepping", False),
    "solver_options": ("fine.solver_options", True), "fields": ("fine.fields", True),
    "fine_records": ("fine.records", False), "truncation": ("fine.truncation", True),
    "contact": ("fine.contact", True),
    "coarse": ("coarse.model", True), "coarse_rules": ("coarse.rules", True),
    "simulate": ("coarse.simulate", True), "native_contact": ("coarse.native_contact", False),
    "sites": ("sites.segmentation", False), "segmentation_output": ("sites.segmentation_output", False),
    "stamps": ("sites.stamps", False), "render": ("sites.render", False),
    "task": ("pipeline.task", True), "pipeline": ("pipeline.run", True),
    "object_stage": ("pipeline.object_stage", True), "job": ("pipeline.job", True),
    "imported": ("pipeline.imported", True), "heldout": ("pipeline.heldout", True),
    "progress": ("pipeline.progress", False),
}

#: Names that had moved before the stages, from the module they lived in first:
#: (old module, name, new module, needs DOLFINx).
OLD_PATHS = [
    *[("solve", n, "fine.fields", True)
      for n in ("all_nodes", "allreduce_array", "eval_at_points", "gather_nodes", "surface_nodes")],
    ("solve", "rigid_body_modes", "fine.solver_options", True),
    ("solve", "solver_options", "fine.solver_options", True),
    ("coarse", "sphere_constraint", "coarse.rules", True),
    ("meshing", "mesh_arrays", "mesh.views", True),
    ("meshing", "write_xdmf", "mesh.views", True),
    ("pipeline", "vertex_to_quadrature", "pipeline.task", True),
    ("sites", "plot_segmentation", "sites.segmentation_output", False),
    ("sites", "write_segmentation_vtu", "sites.segmentation_output", False),
    *[("config", n, "scene.size_checks", False)
      for n in ("MAX_TOOL_FRACTION", "tool_size_errors", "generated_bounds", "estimated_cells",
                "object_size_errors")],
]


def _old_file(old: str) -> Path:
    """The file that holds an old path's table: a shim module, or the stage package's __init__."""
    shim = ROOT / "acquisition" / f"{old}.py"
    return shim if shim.exists() else ROOT / "acquisition" / old / "__init__.py"


def _table(path: Path) -> dict[str, str]:
    """The ``__getattr__ = moved(__name__, TABLE)`` table of ``path``, read from its source."""
    for node in ast.parse(path.read_text()).body:
        if (isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "__getattr__" for t in node.targets)
                and isinstance(node.value, ast.Call) and getattr(node.value.func, "id", "") == "moved"):
            return eval(compile(ast.Expression(node.value.args[1]), str(path), "eval"), {})
    return {}


def _defined(module: str) -> set[str]:
    """The names a module of ddenrich.acquisition defines at its top level, read from its source."""
    path = ROOT / "acquisition" / (module.removeprefix(A + ".").replace(".", "/") + ".py")
    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            for target in node.targets:
                names.update(t.id for t in ast.walk(target) if isinstance(t, ast.Name))
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
    return names


def test_the_helper_returns_the_home_object_and_warns_with_the_new_path(monkeypatch):
    home = types.ModuleType("fake_home")
    home.thing = object()
    monkeypatch.setitem(sys.modules, "fake_home", home)
    getattr_ = moved("fake_old", {"thing": "fake_home"})
    with pytest.warns(DeprecationWarning, match=r"fake_old\.thing has moved to fake_home\.thing") as seen:
        assert getattr_("thing") is home.thing
    assert "import it from fake_home" in str(seen[0].message)
    assert seen[0].filename == __file__  # the warning points at the caller
    with pytest.raises(AttributeError, match="module 'fake_old' has no attribute 'other'"):
        getattr_("other")


def test_a_name_that_did_not_move_raises_attribute_error_without_a_warning():
    sites = importlib.import_module("ddenrich.acquisition.sites")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(AttributeError):
            getattr(sites, "no_such_name")
        assert not hasattr(sites, "no_such_name")


@pytest.mark.parametrize("old, name, new", [
    pytest.param(old, name, new, marks=[pytest.mark.fenics] if heavy else [], id=f"{old}.{name}")
    for old, name, new, heavy in OLD_PATHS
])
def test_an_old_path_works_and_warns_naming_the_new_module(old, name, new):
    old_module = importlib.import_module(f"{A}.{old}")
    home = importlib.import_module(f"{A}.{new}")
    assert name not in vars(old_module)  # no longer imported there
    assert name not in getattr(old_module, "__all__", ())
    with pytest.warns(DeprecationWarning, match=rf"ddenrich\.acquisition\.{new}\.{name}") as seen:
        value = getattr(old_module, name)
    assert value is getattr(home, name)
    assert len(seen) == 1
    with pytest.warns(DeprecationWarning, match=f"import it from {A}.{new}"):
        exec(f"from {A}.{old} import {name}", {})


@pytest.mark.parametrize("old, new", [
    pytest.param(old, new, marks=[pytest.mark.fenics] if heavy else [], id=old)
    for old, (new, heavy) in OLD_MODULES.items()
])
def test_an_old_module_path_forwards_its_names_to_the_new_module(old, new):
    """``from ddenrich.acquisition.<old> import X`` gives the new module's X, with a warning."""
    table = _table(_old_file(old))
    names = [n for n, home in table.items() if home == f"{A}.{new}"]
    assert names, f"{old} forwards nothing to {new}"
    old_module = importlib.import_module(f"{A}.{old}")
    home = importlib.import_module(f"{A}.{new}")
    for name in names:
        with pytest.warns(DeprecationWarning, match=rf"{A}\.{old}\.{name} has moved to {A}\.{new}\.{name}"):
            assert getattr(old_module, name) is getattr(home, name)


def test_the_tables_list_every_old_module_and_every_name_is_at_its_home():
    """Every shim at the top of acquisition/ and every stage package that replaced a module of
    its name is in :data:`OLD_MODULES`; each forwarded name is defined in the module it names
    (read from the source, so the test needs no DOLFINx), and every public top-level name of
    the new module is forwarded."""
    shims = {p.stem for p in (ROOT / "acquisition").glob("*.py") if _table(p)}
    packages = {p.parent.name for p in (ROOT / "acquisition").glob("*/__init__.py") if _table(p)}
    assert shims | packages == set(OLD_MODULES)
    before = {(old, name, new) for old, name, new, _ in OLD_PATHS}
    for old, (new, _) in OLD_MODULES.items():
        table = _table(_old_file(old))
        for name, home in table.items():
            assert name in _defined(home), (old, name, home)
            if home != f"{A}.{new}":
                assert (old, name, home.removeprefix(A + ".")) in before, (old, name, home)
        public = {n for n in _defined(f"{A}.{new}") if not n.startswith("_")}
        assert public <= set(table), (old, sorted(public - set(table)))


def test_the_old_config_generator_command_still_prints_the_reference():
    """``python -m ddenrich.acquisition.config`` (docs/CONFIG.md's generator before the stages)
    prints what ``python -m ddenrich.acquisition.scene.config`` prints."""
    def run(module):
        return subprocess.run([sys.executable, "-m", module], capture_output=True, text=True, timeout=120,
                              check=True).stdout
    assert run(f"{A}.config") == run(f"{A}.scene.config") == (ROOT / "docs" / "CONFIG.md").read_text()
