"""Names that moved to their home module stay importable from the old path, with a warning.

:func:`ddenrich.acquisition._moved.moved` builds the module ``__getattr__`` of every module
whose public names moved (issue 21: one home per name). The old path returns the home's
object and emits a :class:`DeprecationWarning` that names the new module.
"""

from __future__ import annotations

import importlib
import sys
import types
import warnings

import pytest

from ddenrich.acquisition._moved import moved

#: Every deprecated old path: (old module, name, new module, needs DOLFINx).
OLD_PATHS = [
    *[("solve", n, "fields", True)
      for n in ("all_nodes", "allreduce_array", "eval_at_points", "gather_nodes", "surface_nodes")],
    ("solve", "rigid_body_modes", "solver_options", True),
    ("solve", "solver_options", "solver_options", True),
    ("coarse", "sphere_constraint", "coarse_rules", True),
    ("meshing", "mesh_arrays", "mesh_views", True),
    ("meshing", "write_xdmf", "mesh_views", True),
    ("pipeline", "vertex_to_quadrature", "task", True),
    ("sites", "plot_segmentation", "segmentation_output", False),
    ("sites", "write_segmentation_vtu", "segmentation_output", False),
]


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
    sites = importlib.import_module("ddenrich.acquisition.sites.segmentation")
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
    old_module = importlib.import_module(f"ddenrich.acquisition.{old}")
    home = importlib.import_module(f"ddenrich.acquisition.{new}")
    assert name not in vars(old_module)  # no longer imported there
    assert name not in getattr(old_module, "__all__", ())
    with pytest.warns(DeprecationWarning, match=rf"ddenrich\.acquisition\.{new}\.{name}") as seen:
        value = getattr(old_module, name)
    assert value is getattr(home, name)
    assert len(seen) == 1
    with pytest.warns(DeprecationWarning, match=f"import it from ddenrich.acquisition.{new}"):
        exec(f"from ddenrich.acquisition.{old} import {name}", {})


def test_the_table_lists_every_deprecated_old_path():
    """Every module's table of moved names is the list above (sites is light; the others
    are read from their source so the test needs no DOLFINx)."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "acquisition"
    found = set()
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in tree.body:
            if (isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "__getattr__"
                                                     for t in node.targets)
                    and isinstance(node.value, ast.Call) and getattr(node.value.func, "id", "") == "moved"):
                table = node.value.args[1]
                code = compile(ast.Expression(table), str(path), "eval")
                for name, new in eval(code, {}).items():
                    found.add((path.stem, name, new.rsplit(".", 1)[1]))
    assert found == {(old, name, new) for old, name, new, _ in OLD_PATHS}
