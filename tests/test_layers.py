"""The layers of ddenrich, kept by reading every module's imports (docs/ARCHITECTURE.md §2).

Every module under ``descriptors/``, ``database/``, ``runtime/`` and ``acquisition/``
(with ``commands/`` and ``experiments/``) is parsed with :mod:`ast`; its imports, at module
level and inside functions, are resolved to full names (``from ..cli import X`` in
``ddenrich.acquisition.commands.fit`` is ``ddenrich.acquisition.cli``; ``from . import
_base`` is the submodule ``_base``, ``from . import name`` a name of the package's
``__init__``). Dynamic imports (``importlib.import_module``, how the CLI finds its commands
and the runner its experiments) are not seen. The rules, each a test below:

1. **Layer order.** An arrow reads "is imported by":
   descriptors <- database <- runtime <- acquisition helpers (``_fenics``, ``_moved``,
   ``_rows``) <- the stages of acquisition, in pipeline order: scene <- mesh <- fine <-
   coarse <- sites <- pipeline <- the acquisition package (its ``__init__`` and the old
   module paths kept as deprecated shims) <- experiments <- CLI (``acquisition/cli.py`` and
   ``acquisition/commands/``). A module imports only its own layer or one below: nothing
   imports the CLI but the CLI, only the CLI (the ``experiment`` command) and the
   experiments import ``acquisition.experiments``, and no stage imports a later one (the
   fine solve knows nothing of the coarse model, the sites nothing of the pipeline).
   Every module at the top of ``acquisition/`` is a helper, the package, the CLI or an old
   path's shim (it imports nothing but ``_moved``): new code goes into its stage.
2. **No cycles** among ddenrich's modules, counting module-level and function-level
   imports alike: a cycle hidden in a function is still one (``if TYPE_CHECKING:`` blocks
   do not count; they never run).
3. **ddenrich's own modules are imported at module top**, with one exception, the rule of
   lazy imports: a module in :data:`LIGHT` (it must import without the heavy stack: the
   CLI for ``--help``, the package, the config, ``ddenrich check``) may import inside a
   function a ddenrich module that is *heavy*, that is whose module-level imports
   (followed through ddenrich's modules and their parent packages) reach a library of
   :data:`LAZY`. Nothing else is imported inside a function but the libraries of
   :data:`LAZY` themselves (standard library, numpy and h5py go at module top).
   :data:`PENDING` lists the function-level imports still to hoist in modules being
   edited elsewhere; each entry must still exist.
4. **The light layers stay light.** descriptors imports the standard library and numpy;
   database also h5py; runtime also threadpoolctl and numba, inside a function
   (``KernelWidths.fit``, ``use_compiled``; optional). Every module of :data:`LIGHT` imports no library of
   :data:`LAZY` at module level, directly or through the modules it imports.
   ``tests/descriptors/test_imports.py`` and ``tests/runtime/test_simulator.py`` prove the
   same by importing with the heavy packages blocked.
5. **Packages meet through their public API.** A module of one subpackage (descriptors,
   database, runtime, acquisition) imports no ``_private`` module of another (a module whose
   name below the subpackage starts with ``_``): ``from ddenrich.runtime._coupling import
   CoarseSurface`` is refused, ``from ddenrich.runtime import CoarseSurface`` is the way. A
   name another package needs is made public in its owner's ``__init__`` and ``__all__``.

The checks are functions of a scanned source tree, so the last tests feed them a small
fake package with each fault and check that it is reported.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Subpackage folder -> full package name (pyproject.toml's package-dir).
PACKAGES = {
    "descriptors": "ddenrich.descriptors",
    "database": "ddenrich.database",
    "runtime": "ddenrich.runtime",
    "acquisition": "ddenrich.acquisition",
}

#: Module-name prefix -> layer; the longest matching prefix wins. An import may point at
#: its own layer or a lower one.
LAYERS = {
    "ddenrich.descriptors": 0,
    "ddenrich.database": 1,
    "ddenrich.runtime": 2,
    "ddenrich.acquisition._fenics": 3,
    "ddenrich.acquisition._moved": 3,
    "ddenrich.acquisition._rows": 3,
    "ddenrich.acquisition.scene": 4,
    "ddenrich.acquisition.mesh": 5,
    "ddenrich.acquisition.fine": 6,
    "ddenrich.acquisition.coarse": 7,
    "ddenrich.acquisition.sites": 8,
    "ddenrich.acquisition.pipeline": 9,
    "ddenrich.acquisition": 10,
    "ddenrich.acquisition.experiments": 11,
    "ddenrich.acquisition.cli": 12,
    "ddenrich.acquisition.commands": 12,
}
LAYER_NAMES = {0: "descriptors", 1: "database", 2: "runtime", 3: "acquisition helpers", 4: "scene",
               5: "mesh", 6: "fine", 7: "coarse", 8: "sites", 9: "pipeline", 10: "acquisition package",
               11: "experiments", 12: "CLI"}
#: The modules at the top of acquisition/ that are not old paths' shims.
ACQUISITION_TOP = frozenset({"__init__", "_fenics", "_moved", "_rows", "cli"})

#: The heavy libraries: imported inside the function that needs them (or at the top of a
#: heavy module), never by a light one at module level. mpl_toolkits and PIL come with
#: matplotlib.
LAZY = frozenset({
    "dolfinx", "petsc4py", "mpi4py", "ufl", "basix", "gmsh", "sklearn", "matplotlib",
    "mpl_toolkits", "PIL", "meshio", "scipy", "threadpoolctl", "numba",
})

#: Third-party libraries each light layer may import (and the standard library).
LIGHT_LAYER_LIBRARIES = {
    "ddenrich.descriptors": frozenset({"numpy"}),
    "ddenrich.database": frozenset({"numpy", "h5py"}),
    "ddenrich.runtime": frozenset({"numpy", "h5py", "threadpoolctl", "numba"}),
}
#: Of those, the ones a light layer imports only inside a function (optional extras).
FUNCTION_LEVEL_ONLY = {"ddenrich.runtime": frozenset({"threadpoolctl", "numba"})}

#: Modules that must import without the heavy stack (name or package prefix ending "."),
#: and why. Only these may import a heavy ddenrich module inside a function.
LIGHT = {
    "ddenrich.descriptors.": "the runtime's dependencies: numpy only",
    "ddenrich.database.": "numpy and h5py",
    "ddenrich.runtime.": "what a simulator installs: numpy and h5py",
    "ddenrich.acquisition": "importing the package is cheap",
    "ddenrich.acquisition.scene._schema": "the config schema, read by every command",
    "ddenrich.acquisition.scene.config": "`ddenrich check` validates a scene without meshing",
    "ddenrich.acquisition.cli": "`ddenrich --help` imports the CLI and every command",
    "ddenrich.acquisition.commands.": "`ddenrich --help` imports every command",
    "ddenrich.acquisition.experiments": "`ddenrich experiment` (and its --help) imports the runner",
    "ddenrich.acquisition.experiments._runner": "the registry and the config reader",
}

#: Function-level imports still to hoist, in modules edited on other branches at the
#: time of writing: (importer, imported module). Each entry must still match an import;
#: remove an entry once its import is at module top.
PENDING: frozenset[tuple[str, str]] = frozenset()


@dataclass(frozen=True)
class Import:
    """One imported module: ``importer`` (a module name) imports ``target`` at ``path:line``.

    ``target`` is the full name of the module imported (for ``from X import n``: ``X.n``
    when that is a scanned module, else ``X``); ``in_function`` marks an import inside a
    function (at any depth); ``text`` is the source line, for messages.
    """

    importer: str
    target: str
    path: Path
    line: int
    in_function: bool
    text: str

    @property
    def top(self) -> str:
        """The top-level package of the target (``dolfinx`` for ``dolfinx.fem.petsc``)."""
        return self.target.split(".")[0]

    def where(self) -> str:
        return f"{self.importer} ({self.path.name}:{self.line}: {self.text})"


@dataclass(frozen=True)
class Tree:
    """The scanned source: module name -> file, and every import."""

    files: dict[str, Path]
    imports: tuple[Import, ...]
    root: str  # the distribution's name, "ddenrich"

    def own(self, name: str) -> bool:
        return name == self.root or name.startswith(self.root + ".")


def module_names(folder: Path, package: str) -> dict[str, Path]:
    """Module name -> file for every ``.py`` file below ``folder`` (the package ``package``)."""
    names = {}
    for path in sorted(folder.rglob("*.py")):
        parts = list(path.relative_to(folder).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names[".".join([package, *parts])] = path
    return names


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


class _ImportVisitor(ast.NodeVisitor):
    """Collects the imports of one module, with their depth in functions."""

    def __init__(self, module: str, is_package: bool, path: Path, lines: list[str], known: set[str]):
        self.module, self.path, self.lines, self.known = module, path, lines, known
        self.package = module if is_package else module.rpartition(".")[0]
        self.depth = 0
        self.found: list[Import] = []

    def _add(self, node: ast.stmt, target: str) -> None:
        text = self.lines[node.lineno - 1].strip()
        self.found.append(Import(self.module, target, self.path, node.lineno, self.depth > 0, text))

    def visit_FunctionDef(self, node):
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_AsyncFunctionDef = visit_FunctionDef

    def visit_If(self, node):
        if _is_type_checking(node.test):
            for child in node.orelse:
                self.visit(child)
            return
        self.generic_visit(node)

    def visit_Import(self, node):
        for alias in node.names:
            self._add(node, alias.name)

    def visit_ImportFrom(self, node):
        if node.level:
            base = self.package.split(".")
            base = base[: len(base) - (node.level - 1)]
            base = ".".join(base + ([node.module] if node.module else []))
        else:
            base = node.module
        if base == "__future__":
            return
        targets = {f"{base}.{a.name}" if f"{base}.{a.name}" in self.known else base for a in node.names}
        for target in sorted(targets):
            self._add(node, target)


def scan(folders: dict[str, str], base: Path, root: str = "ddenrich") -> Tree:
    """Parse every module of the packages ``{folder: package name}`` below ``base``."""
    files: dict[str, Path] = {}
    for folder, package in folders.items():
        files.update(module_names(base / folder, package))
    imports: list[Import] = []
    for name, path in files.items():
        source = path.read_text()
        visitor = _ImportVisitor(name, path.name == "__init__.py", path, source.splitlines(), set(files))
        visitor.visit(ast.parse(source, filename=str(path)))
        imports.extend(visitor.found)
    return Tree(files, tuple(imports), root)


# ---------------------------------------------------------------------------- the rules


def _longest_prefix(name: str, table: dict):
    """The value of ``table``'s longest key that is ``name`` or a package above it."""
    best = None
    for key in table:
        if (name == key or name.startswith(key + ".")) and (best is None or len(key) > len(best)):
            best = key
    return None if best is None else table[best]


def _light_reason(name: str, light: dict[str, str]) -> str | None:
    """Why ``name`` must stay light (None: it need not). An entry ending in "." covers the
    package and every module below it; any other entry names one module."""
    for entry, reason in sorted(light.items(), key=lambda kv: -len(kv[0])):
        if name == entry.rstrip(".") or (entry.endswith(".") and name.startswith(entry)):
            return reason
    return None


def layer_violations(tree: Tree, layers: dict[str, int] = LAYERS) -> list[str]:
    """Imports of a ddenrich module from a higher layer (docstring rule 1)."""
    faults = []
    for imp in tree.imports:
        if not tree.own(imp.target):
            continue
        mine, theirs = _longest_prefix(imp.importer, layers), _longest_prefix(imp.target, layers)
        if mine is not None and theirs is not None and theirs > mine:
            faults.append(f"{imp.where()}: the {LAYER_NAMES[mine]} layer imports the "
                          f"{LAYER_NAMES[theirs]} layer above it")
    return faults


def own_graph(tree: Tree, *, function_level: bool = True) -> dict[str, dict[str, Import]]:
    """importer -> {imported ddenrich module: the first import of it}."""
    graph: dict[str, dict[str, Import]] = {name: {} for name in tree.files}
    for imp in tree.imports:
        if tree.own(imp.target) and imp.target in tree.files and (function_level or not imp.in_function):
            graph[imp.importer].setdefault(imp.target, imp)
    return graph


def strongly_connected(graph: dict[str, dict]) -> list[list[str]]:
    """Tarjan's strongly connected components of ``graph`` with more than one member or a
    self-edge, each sorted, in sorted order."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(start: str) -> None:  # iterative, so a deep graph cannot hit the recursion limit
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                members = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    members.append(member)
                    if member == node:
                        break
                if len(members) > 1 or node in graph[node]:
                    found.append(sorted(members))

    for name in sorted(graph):
        if name not in index:
            visit(name)
    return sorted(found)


def cycle_violations(tree: Tree) -> list[str]:
    """Cycles among ddenrich's modules (docstring rule 2), each with the imports that close it."""
    graph = own_graph(tree)
    faults = []
    for members in strongly_connected(graph):
        inside = set(members)
        edges = [graph[a][b].where() + f" -> {b}" for a in members for b in sorted(graph[a]) if b in inside]
        faults.append("import cycle among " + ", ".join(members) + ":\n    " + "\n    ".join(edges))
    return faults


def module_closure(tree: Tree, name: str) -> set[str]:
    """Every module (ddenrich's and third-party top-level names) that importing ``name``
    runs at module level: its imports, followed through ddenrich's modules and the parent
    packages each of them implies."""
    graph: dict[str, set[str]] = {}
    for imp in tree.imports:
        if not imp.in_function:
            graph.setdefault(imp.importer, set()).add(imp.target if tree.own(imp.target) else imp.top)
    seen: set[str] = set()
    todo = [name]
    while todo:
        current = todo.pop()
        if current in seen:
            continue
        seen.add(current)
        parts = current.split(".")
        todo.extend(".".join(parts[:k]) for k in range(2, len(parts)) if tree.own(current))
        todo.extend(graph.get(current, ()))
    return seen


def heavy_libraries(tree: Tree, name: str) -> set[str]:
    """The libraries of :data:`LAZY` that importing ``name`` loads at module level."""
    return module_closure(tree, name) & LAZY


def lazy_violations(tree: Tree, light: dict[str, str] = LIGHT,
                    pending: frozenset = PENDING) -> list[str]:
    """Function-level imports the rule of lazy imports does not allow (docstring rule 3)."""
    faults = []
    for imp in tree.imports:
        if not imp.in_function or imp.top in LAZY or (imp.importer, imp.target) in pending:
            continue
        if not tree.own(imp.target):
            faults.append(f"{imp.where()}: only the heavy libraries ({', '.join(sorted(LAZY))}) "
                          f"are imported inside a function; import {imp.target} at module top")
        elif _light_reason(imp.importer, light) is None:
            faults.append(f"{imp.where()}: ddenrich's own modules are imported at module top "
                          f"({imp.importer} is not a light module)")
        elif not heavy_libraries(tree, imp.target):
            faults.append(f"{imp.where()}: {imp.target} imports no heavy library at module "
                          f"level; import it at module top")
    return faults


def stale_pending(tree: Tree, pending: frozenset = PENDING) -> list[str]:
    """Entries of ``pending`` that match no function-level import any more."""
    present = {(imp.importer, imp.target) for imp in tree.imports if imp.in_function}
    return [f"{a} -> {b}: no such function-level import; remove it from PENDING"
            for a, b in sorted(pending - present)]


def light_violations(tree: Tree, light: dict[str, str] = LIGHT) -> list[str]:
    """Libraries the light layers and the light modules may not import (docstring rule 4)."""
    stdlib = set(sys.stdlib_module_names)
    faults = []
    for imp in tree.imports:
        allowed = _longest_prefix(imp.importer, LIGHT_LAYER_LIBRARIES)
        if allowed is None or tree.own(imp.target) or imp.top in stdlib:
            continue
        if imp.top not in allowed:
            faults.append(f"{imp.where()}: {imp.importer.split('.')[1]} imports only the standard "
                          f"library and {', '.join(sorted(allowed))}")
        elif imp.top in (_longest_prefix(imp.importer, FUNCTION_LEVEL_ONLY) or ()) and not imp.in_function:
            faults.append(f"{imp.where()}: {imp.top} is optional; import it inside the function")
    for name in sorted(tree.files):
        reason = _light_reason(name, light)
        heavy = heavy_libraries(tree, name) if reason is not None else ()
        if heavy:
            faults.append(f"{name} must stay light ({reason}) but loads "
                          f"{', '.join(sorted(heavy))} at import")
    return faults


def private_violations(tree: Tree) -> list[str]:
    """Imports of another subpackage's ``_private`` modules (docstring rule 5)."""
    faults = []
    for imp in tree.imports:
        if not tree.own(imp.target):
            continue
        mine, theirs = imp.importer.split(".")[:2], imp.target.split(".")
        if theirs[:2] == mine or not any(part.startswith("_") for part in theirs[2:]):
            continue
        owner = ".".join(theirs[:2])
        faults.append(f"{imp.where()}: {imp.target} is private to {owner}; import the name from "
                      f"{owner} (make it public in its __init__ and __all__ if it is not)")
    return faults


def flat_violations(tree: Tree, top: frozenset[str] = ACQUISITION_TOP) -> list[str]:
    """Modules at the top of acquisition/ that are neither in ``top`` nor a shim (docstring rule 1)."""
    faults = []
    for name, path in sorted(tree.files.items()):
        if not name.startswith("ddenrich.acquisition") or path.parent.name != "acquisition":
            continue
        if path.stem in top:
            continue
        own = sorted({i.target for i in tree.imports if i.importer == name and tree.own(i.target)})
        if own != ["ddenrich.acquisition._moved"]:
            faults.append(f"{name} ({path.name}) sits at the top of acquisition/ but is not an old path's "
                          f"shim (it imports {', '.join(own) or 'nothing'} of ddenrich): move it into "
                          f"its stage")
    return faults


def _report(faults: list[str]) -> str:
    return f"{len(faults)} fault(s):\n" + "\n".join(faults)


# ------------------------------------------------------------------------- the package


@pytest.fixture(scope="module")
def tree() -> Tree:
    return scan(PACKAGES, ROOT)


def test_the_scan_sees_every_module_and_resolves_relative_imports(tree):
    assert len(tree.files) == sum(1 for f in PACKAGES for _ in (ROOT / f).rglob("*.py"))
    assert "ddenrich.acquisition.commands.fit" in tree.files
    assert "ddenrich.acquisition.experiments.stability.solver" in tree.files
    targets = {(i.importer, i.target) for i in tree.imports}
    # from . import _base: the submodule; from ._schema import X: the module
    assert ("ddenrich.descriptors._site", "ddenrich.descriptors._base") in targets
    assert ("ddenrich.acquisition", "ddenrich.acquisition.scene._schema") in targets


def test_imports_follow_the_layer_order(tree):
    faults = layer_violations(tree)
    assert not faults, _report(faults)


def test_the_top_of_acquisition_holds_helpers_and_old_paths_only(tree):
    faults = flat_violations(tree)
    assert not faults, _report(faults)


def test_no_import_cycles(tree):
    faults = cycle_violations(tree)
    assert not faults, _report(faults)


def test_function_level_imports_are_heavy_libraries_only(tree):
    faults = lazy_violations(tree)
    assert not faults, _report(faults)


def test_pending_function_level_imports_still_exist(tree):
    faults = stale_pending(tree)
    assert not faults, _report(faults)


def test_no_import_of_another_packages_private_modules(tree):
    faults = private_violations(tree)
    assert not faults, _report(faults)


def test_light_layers_and_modules_import_no_heavy_library(tree):
    faults = light_violations(tree)
    assert not faults, _report(faults)


def test_help_and_check_run_with_the_heavy_libraries_blocked():
    """What the static rules promise for the CLI, run: ``ddenrich --help`` (every command
    module, found by name) and ``ddenrich check`` load none of :data:`LAZY`."""
    code = textwrap.dedent(f"""
        import contextlib, io, sys
        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in {sorted(LAZY)!r}:
                    raise ImportError(f"{{name}} is blocked in this test")
        sys.meta_path.insert(0, Block())
        from ddenrich.acquisition import cli
        with contextlib.redirect_stdout(io.StringIO()) as out:
            scene = {str(ROOT / "configs" / "pillow-small.toml")!r}
            codes = [cli.main(["--help"]), cli.main(["check", scene])]
        assert codes == [0, 0], (codes, out.getvalue())
        assert "valid scene" in out.getvalue(), out.getvalue()
        print(sorted(m for m in sys.modules if m.split(".")[0] in {sorted(LAZY)!r}))
    """)
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


def test_every_light_entry_names_a_module(tree):
    for entry in LIGHT:
        assert any(_light_reason(name, {entry: ""}) is not None for name in tree.files), entry


# ------------------------------------------------------- a fake package: each fault seen

#: A small package with every layer, clean: no check reports anything.
CLEAN = {
    "descriptors/__init__.py": "from ._base import flatten\n",
    "descriptors/_base.py": "import math\n\nimport numpy as np\n\n\ndef flatten(x):\n    return "
                            "np.ravel(x)\n",
    "database/__init__.py": "import h5py\n\nfrom ddenrich.descriptors import flatten\n",
    "runtime/__init__.py": "from ._fit import fit\n",
    "runtime/_fit.py": (
        "from ddenrich.database import flatten\n\n\ndef fit():\n    try:\n        import threadpoolctl\n    "
        "except ImportError:\n        threadpoolctl = None\n"
    ),
    "acquisition/__init__.py": "from .scene._schema import ConfigError\n",
    "acquisition/_fenics.py": "from mpi4py import MPI\nimport dolfinx\n",
    "acquisition/_moved.py": "def moved(old, names):\n    pass\n",
    "acquisition/solve.py": "from ._moved import moved\n\n__getattr__ = moved(__name__, {})\n",  # an old path
    "acquisition/scene/__init__.py": "",
    "acquisition/scene/_schema.py": "class ConfigError(ValueError):\n    pass\n",
    "acquisition/fine/__init__.py": "",
    "acquisition/fine/solve.py": "from ddenrich.runtime import fit\n\nfrom .._fenics import MPI, dolfinx\n",
    "acquisition/sites/__init__.py": "",
    "acquisition/sites/segmentation.py": "def cluster():\n    from sklearn.cluster import KMeans\n",
    "acquisition/cli.py": "from .scene._schema import ConfigError\n",
    "acquisition/commands/__init__.py": "",
    "acquisition/commands/run.py": (
        "from typing import TYPE_CHECKING\n\nfrom ..cli import ConfigError\nfrom ..sites.segmentation import "
        "cluster\n\nif TYPE_CHECKING:\n    from ..fine.solve import fit\n\n\n"
        "def run(args):\n    from ..fine.solve import fit  # heavy: lazy in a light module\n"
    ),
    "acquisition/experiments/__init__.py": "EXPERIMENTS = {}\n",
    "acquisition/experiments/demo.py": "from ..fine.solve import fit\nfrom . import EXPERIMENTS\n",
    "acquisition/commands/experiment.py": "from ..experiments import EXPERIMENTS\n",
}

#: The fake package's light modules.
FAKE_LIGHT = {"ddenrich.descriptors.": "", "ddenrich.database.": "", "ddenrich.runtime.": "",
              "ddenrich.acquisition": "", "ddenrich.acquisition.cli": "",
              "ddenrich.acquisition.commands.": ""}


def fake_tree(base: Path, changes: dict[str, str] | None = None) -> Tree:
    """Write :data:`CLEAN` updated by ``changes`` (path -> source) below ``base`` and scan it."""
    for rel, source in {**CLEAN, **(changes or {})}.items():
        path = base / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(source))
    return scan(PACKAGES, base)


def all_faults(tree: Tree, pending: frozenset = frozenset()) -> list[str]:
    return (layer_violations(tree) + flat_violations(tree) + cycle_violations(tree)
            + lazy_violations(tree, FAKE_LIGHT, pending) + stale_pending(tree, pending)
            + light_violations(tree, FAKE_LIGHT) + private_violations(tree))


def test_the_clean_fake_package_has_no_fault(tmp_path):
    tree = fake_tree(tmp_path)
    assert not all_faults(tree), _report(all_faults(tree))
    assert heavy_libraries(tree, "ddenrich.acquisition.experiments.demo") == {"dolfinx", "mpi4py"}
    assert heavy_libraries(tree, "ddenrich.acquisition.commands.run") == set()


def test_a_cycle_is_reported_with_its_members_and_lines(tmp_path):
    tree = fake_tree(tmp_path, {  # two flat modules, as acquisition/ had them
        "acquisition/meshing.py": "from ._fenics import dolfinx\nfrom .shapes import SHAPES\n",
        "acquisition/shapes.py": "SHAPES = {}\n\n\ndef build():\n    from .meshing import read\n",
    })
    faults = cycle_violations(tree)
    assert len(faults) == 1, _report(faults)
    assert "ddenrich.acquisition.meshing, ddenrich.acquisition.shapes" in faults[0]
    assert "meshing.py:2: from .shapes import SHAPES" in faults[0]
    assert "shapes.py:5: from .meshing import read" in faults[0]
    # the function-level half is a fault of its own: shapes is not a light module
    assert any("shapes.py:5" in f for f in lazy_violations(tree, FAKE_LIGHT))


def test_a_three_module_cycle_at_module_level(tmp_path):
    tree = fake_tree(tmp_path, {
        "database/_a.py": "from . import _b\n",
        "database/_b.py": "from ._c import x\n",
        "database/_c.py": "from ddenrich.database._a import y\nx = 1\n",
    })
    faults = cycle_violations(tree)
    assert len(faults) == 1, _report(faults)
    assert faults[0].startswith("import cycle among ddenrich.database._a, ddenrich.database._b, "
                                "ddenrich.database._c")


def test_a_type_checking_import_closes_no_cycle(tmp_path):
    tree = fake_tree(tmp_path, {
        "acquisition/fine/solve.py": CLEAN["acquisition/fine/solve.py"] + (
            "from typing import TYPE_CHECKING\n\nif TYPE_CHECKING:\n    from ..commands.run import run\n"),
    })
    assert not cycle_violations(tree)
    assert not layer_violations(tree)


@pytest.mark.parametrize("rel, source, expected", [
    ("database/_store.py", "from ddenrich.runtime import fit\n",
     "ddenrich.database._store (_store.py:1: from ddenrich.runtime import fit): the database layer imports "
     "the runtime layer"),
    ("descriptors/_site.py", "import numpy as np\n\n\ndef f():\n    from ..database import flatten\n",
     "ddenrich.descriptors._site (_site.py:5: from ..database import flatten): the descriptors layer imports "
     "the database layer"),
    ("runtime/_model.py", "from ddenrich.acquisition.scene._schema import ConfigError\n",
     "(_model.py:1: from ddenrich.acquisition.scene._schema import ConfigError): the runtime layer imports "
     "the scene layer"),
    ("acquisition/pipeline/job.py", "from ..commands.run import run\n",
     "ddenrich.acquisition.pipeline.job (job.py:1: from ..commands.run import run): the pipeline layer "
     "imports the CLI layer"),
    ("acquisition/pipeline/job.py", "from .. import cli\n",
     "(job.py:1: from .. import cli): the pipeline layer imports the CLI layer"),
    ("acquisition/pipeline/job.py", "from ..experiments import demo\n",
     "(job.py:1: from ..experiments import demo): the pipeline layer imports the experiments layer"),
    # a stage imports a later stage
    ("acquisition/scene/config.py", "from ..fine.solve import fit\n",
     "ddenrich.acquisition.scene.config (config.py:1: from ..fine.solve import fit): the scene layer "
     "imports the fine layer above it"),
    ("acquisition/fine/records.py", "def f():\n    from ..sites.segmentation import cluster\n",
     "(records.py:2: from ..sites.segmentation import cluster): the fine layer imports the sites layer"),
    # a helper imports a stage; a stage imports an old path
    ("acquisition/_rows.py", "from .scene._schema import ConfigError\n",
     "(_rows.py:1: from .scene._schema import ConfigError): the acquisition helpers layer imports the "
     "scene layer"),
    ("acquisition/fine/records.py", "from .. import solve\n",
     "(records.py:1: from .. import solve): the fine layer imports the acquisition package layer"),
    ("acquisition/experiments/demo.py", "import ddenrich.acquisition.commands.run\n",
     "(demo.py:1: import ddenrich.acquisition.commands.run): the experiments layer imports the CLI layer"),
])
def test_an_arrow_against_the_layers_is_reported(tmp_path, rel, source, expected):
    faults = layer_violations(fake_tree(tmp_path, {rel: source}))
    assert len(faults) == 1 and expected in faults[0], _report(faults)


@pytest.mark.parametrize("rel, source, expected", [
    ("acquisition/stamps.py", "import numpy as np\n",
     "ddenrich.acquisition.stamps (stamps.py) sits at the top of acquisition/ but is not an old path's shim "
     "(it imports nothing of ddenrich)"),
    ("acquisition/solve.py", "from ._moved import moved\nfrom .fine.solve import fit\n",
     "(it imports ddenrich.acquisition._moved, ddenrich.acquisition.fine.solve of ddenrich)"),
])
def test_a_flat_module_that_is_no_shim_is_reported(tmp_path, rel, source, expected):
    faults = flat_violations(fake_tree(tmp_path, {rel: source}))
    assert len(faults) == 1 and expected in faults[0], _report(faults)


@pytest.mark.parametrize("rel, source, expected", [
    # an own light module inside a function, in a module that is not light
    ("acquisition/pipeline/job.py", "def f():\n    from ..sites.segmentation import cluster\n",
     "ddenrich.acquisition.pipeline.job (job.py:2: from ..sites.segmentation import cluster): ddenrich's own "
     "modules are imported at module top"),
    # an own heavy module inside a function, in a module that is not light
    ("acquisition/pipeline/job.py", "def f():\n    from .._fenics import MPI\n",
     "(job.py:2: from .._fenics import MPI): ddenrich's own modules are imported at module top"),
    # an own light module inside a function of a light module
    ("acquisition/commands/run.py", "def run(args):\n    from ..sites.segmentation import cluster\n",
     "(run.py:2: from ..sites.segmentation import cluster): ddenrich.acquisition.sites.segmentation imports "
     "no heavy library at module level"),
    # numpy (or the standard library) inside a function
    ("acquisition/pipeline/job.py", "def f():\n    import numpy as np\n",
     "(job.py:2: import numpy as np): only the heavy libraries"),
    ("runtime/_fit.py", "def f():\n    import json\n",
     "(_fit.py:2: import json): only the heavy libraries"),
])
def test_a_function_level_import_the_rule_refuses_is_reported(tmp_path, rel, source, expected):
    faults = lazy_violations(fake_tree(tmp_path, {rel: source}), FAKE_LIGHT)
    assert len(faults) == 1 and expected in faults[0], _report(faults)


def test_pending_entries_excuse_an_import_and_stale_ones_are_reported(tmp_path):
    tree = fake_tree(tmp_path, {"acquisition/pipeline/job.py":
                                "def f():\n    from ..sites.segmentation import cluster\n"})
    entry = ("ddenrich.acquisition.pipeline.job", "ddenrich.acquisition.sites.segmentation")
    assert not lazy_violations(tree, FAKE_LIGHT, frozenset({entry}))
    assert not stale_pending(tree, frozenset({entry}))
    stale = stale_pending(tree, frozenset({entry, ("ddenrich.acquisition.pipeline.job",
                                                   "ddenrich.acquisition.fine.solve")}))
    assert len(stale) == 1 and "acquisition.pipeline.job -> ddenrich.acquisition.fine.solve" in stale[0]


@pytest.mark.parametrize("rel, source, expected", [
    ("descriptors/_site.py", "import h5py\n",
     "ddenrich.descriptors._site (_site.py:1: import h5py): descriptors imports only the standard library "
     "and numpy"),
    ("descriptors/_site.py", "def f():\n    import scipy.special\n",
     "(_site.py:2: import scipy.special): descriptors imports only the standard library and numpy"),
    ("database/_store.py", "def f():\n    from sklearn.cluster import KMeans\n",
     "(_store.py:2: from sklearn.cluster import KMeans): database imports only the standard library and "
     "h5py, numpy"),
    ("runtime/_model.py", "import threadpoolctl\n",
     "(_model.py:1: import threadpoolctl): threadpoolctl is optional; import it inside the function"),
    ("runtime/_model.py", "import matplotlib.pyplot as plt\n",
     "runtime imports only the standard library and h5py, numba, numpy, threadpoolctl"),
    # a light module reaching dolfinx through a module-level import of a heavy module
    ("acquisition/commands/run.py", "from ..fine.solve import fit\n",
     "ddenrich.acquisition.commands.run must stay light () but loads dolfinx, mpi4py at import"),
    # ... or through its parent package
    ("acquisition/commands/__init__.py", "from .._fenics import MPI\n",
     "ddenrich.acquisition.commands must stay light () but loads dolfinx, mpi4py at import"),
])
def test_a_heavy_import_in_a_light_module_is_reported(tmp_path, rel, source, expected):
    faults = light_violations(fake_tree(tmp_path, {rel: source}), FAKE_LIGHT)
    assert any(expected in f for f in faults), _report(faults)


@pytest.mark.parametrize("rel, source, expected", [
    ("acquisition/fine/solve.py", "from ddenrich.runtime._fit import fit\n",
     "ddenrich.acquisition.fine.solve (solve.py:1: from ddenrich.runtime._fit import fit): "
     "ddenrich.runtime._fit is private to ddenrich.runtime; import the name from ddenrich.runtime"),
    ("runtime/_fit.py", "import ddenrich.descriptors._base\n",
     "(_fit.py:1: import ddenrich.descriptors._base): ddenrich.descriptors._base is private to "
     "ddenrich.descriptors"),
    ("database/__init__.py", "from ddenrich.descriptors import _base\n",
     "(__init__.py:1: from ddenrich.descriptors import _base): ddenrich.descriptors._base is private"),
    # inside a function too
    ("acquisition/sites/segmentation.py", "def cluster():\n    from ddenrich.runtime._fit import fit\n",
     "(segmentation.py:2: from ddenrich.runtime._fit import fit): ddenrich.runtime._fit is private"),
])
def test_an_import_of_another_packages_private_module_is_reported(tmp_path, rel, source, expected):
    faults = private_violations(fake_tree(tmp_path, {rel: source}))
    assert len(faults) == 1 and expected in faults[0], _report(faults)


def test_a_private_module_of_the_own_package_is_not_a_fault(tmp_path):
    tree = fake_tree(tmp_path, {
        "acquisition/commands/run.py": ("from ..scene._schema import ConfigError\n"
                                        "from ddenrich.acquisition._fenics import MPI\n"),
        "acquisition/experiments/demo.py": ("from ..scene._schema import ConfigError\n"
                                            "from ..fine.solve import fit\n"),
    })
    assert not private_violations(tree), _report(private_violations(tree))
