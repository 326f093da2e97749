"""docs/API.md, the public API, is generated from the packages' ``__all__`` and docstrings.

``tools/api_reference.py`` reads the source with :mod:`ast` (nothing is imported, so these
tests need no DOLFINx). Regenerate the page after a change of the public API::

    .venv/bin/python tools/api_reference.py > docs/API.md
"""

from __future__ import annotations

import ast
import importlib.util
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tool():
    spec = importlib.util.spec_from_file_location("api_reference", ROOT / "tools" / "api_reference.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_api_reference_is_current(tool):
    """docs/API.md is the generator's output; regenerate it when a public name or its docstring
    changes: .venv/bin/python tools/api_reference.py > docs/API.md"""
    assert (ROOT / "docs" / "API.md").read_text() == tool.reference()


def test_every_public_package_and_name_is_listed(tool):
    text = (ROOT / "docs" / "API.md").read_text()
    mods = tool.modules()
    packages = tool.public_packages(mods)
    assert {"ddenrich.descriptors", "ddenrich.database", "ddenrich.runtime",
            "ddenrich.acquisition"} <= set(packages)
    for package in packages:
        init = mods[package].path
        names = next(ast.literal_eval(n.value) for n in ast.parse(init.read_text()).body
                     if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", "") == "__all__")
        section = text.split(f"\n## {package}\n", 1)[1].split("\n## ", 1)[0]
        for name in names:
            assert f"- `{name}" in section or f"- `class {name}" in section, (package, name)


def _write(base: Path, files: dict[str, str]) -> None:
    for rel, source in files.items():
        path = base / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(source))


FAKE = {
    "descriptors/__init__.py": '''
        """ddenrich.descriptors: a fake one.

        More about it.
        """
        from ._base import LIMIT, Shape, flatten

        __all__ = ["flatten", "Shape", "LIMIT"]
    ''',
    "descriptors/_base.py": '''
        from dataclasses import dataclass

        #: The largest value
        #: anyone needs.
        LIMIT = 3


        def flatten(x, order: int = 2, *, check=True) -> list:
            """Flatten ``x``
            in one pass.

            Details that are not shown.
            """


        @dataclass
        class Shape:
            """A shape."""

            width: float
            height: float = 1.0
    ''',
    "database/__init__.py": '"""No __all__: not a public package."""\n',
    "runtime/__init__.py": '''
        from ddenrich.descriptors import flatten

        __all__ = ["flatten"]
    ''',
    "acquisition/__init__.py": "",
}


def test_the_page_lists_signature_first_paragraph_and_home(tool, tmp_path):
    _write(tmp_path, FAKE)
    text = tool.reference(tmp_path)
    assert "## ddenrich.descriptors\n\nddenrich.descriptors: a fake one.\n" in text
    assert ("- `flatten(x, order: int=2, *, check=True) -> list`: Flatten ``x`` in one pass. "
            "(descriptors/_base.py)") in text
    assert "- `class Shape(width: float, height: float = 1.0)`: A shape. (descriptors/_base.py)" in text
    assert "- `LIMIT = 3`: The largest value anyone needs. (descriptors/_base.py)" in text
    assert "Details that are not shown" not in text
    assert "ddenrich.database" not in text  # no __all__
    # a name re-exported by another package is shown with its home
    runtime = text.split("## ddenrich.runtime\n", 1)[1]
    assert "- `flatten(x, order: int=2, *, check=True) -> list`: Flatten" in runtime
    assert "(descriptors/_base.py)" in runtime


def test_a_changed_docstring_or_name_changes_the_page(tool, tmp_path):
    _write(tmp_path, FAKE)
    before = tool.reference(tmp_path)
    _write(tmp_path, {"descriptors/_base.py": FAKE["descriptors/_base.py"].replace("in one pass", "in two")})
    assert tool.reference(tmp_path) != before
    _write(tmp_path, FAKE)
    init = FAKE["descriptors/__init__.py"].replace('"LIMIT"', '"MISSING"')
    _write(tmp_path, {"descriptors/__init__.py": init})
    with pytest.raises(LookupError, match="ddenrich.descriptors.MISSING"):
        tool.reference(tmp_path)
