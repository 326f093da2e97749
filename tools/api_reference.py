"""Write docs/API.md: the public API, read from each public package's ``__all__``.

    .venv/bin/python tools/api_reference.py > docs/API.md

A public package is a package ``__init__.py`` with an ``__all__`` (ddenrich.descriptors,
ddenrich.database, ddenrich.runtime, ddenrich.acquisition and the experiment packages). For
each name of its ``__all__``, in that order, the page gives its signature and the first
paragraph of its docstring (for a constant, of its ``#:`` comment), and the module that
defines it. Everything is read with :mod:`ast` from the source, nothing is imported, so the
page is the same with or without DOLFINx; ``tests/test_api_reference.py`` fails until the
file is current.
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: Subpackage folder -> package name (pyproject.toml's package-dir).
PACKAGES = {
    "descriptors": "ddenrich.descriptors",
    "database": "ddenrich.database",
    "runtime": "ddenrich.runtime",
    "acquisition": "ddenrich.acquisition",
}

#: A constant's value is shown when its source is at most this long.
MAX_VALUE = 70


@dataclass
class Module:
    name: str
    path: Path
    tree: ast.Module
    lines: list[str]
    is_package: bool


def modules(root: Path = ROOT) -> dict[str, Module]:
    """Every module of the distribution: full name -> parsed source."""
    found = {}
    for folder, package in PACKAGES.items():
        for path in sorted((root / folder).rglob("*.py")):
            parts = list(path.relative_to(root / folder).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            if is_package:
                parts = parts[:-1]
            source = path.read_text()
            name = ".".join([package, *parts])
            found[name] = Module(name, path, ast.parse(source), source.splitlines(), is_package)
    return found


def _resolve(module: Module, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.name.split(".") if module.is_package else module.name.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _all(module: Module) -> list[str] | None:
    for node in module.tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "__all__" for t in node.targets):
            return list(ast.literal_eval(node.value))
    return None


def _top_level(body):
    """The statements of a module body, with those of its if/try blocks."""
    for node in body:
        yield node
        if isinstance(node, ast.If):
            yield from _top_level(node.body)
            yield from _top_level(node.orelse)
        elif isinstance(node, ast.Try):
            yield from _top_level(node.body)


def definition(mods: dict[str, Module], module_name: str, name: str, seen=()):
    """(module, node) where ``name`` of ``module_name`` is defined, following imports."""
    module = mods[module_name]
    for node in _top_level(module.tree.body):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and node.name == name:
            return module, node
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if any(isinstance(t, ast.Name) and t.id == name for t in targets):
                return module, node
        if isinstance(node, ast.ImportFrom):
            for alias in node.names:
                if (alias.asname or alias.name) == name:
                    source = _resolve(module, node)
                    if source in mods and (source, alias.name) not in seen:
                        return definition(mods, source, alias.name, (*seen, (source, alias.name)))
    raise LookupError(f"{module_name}.{name}: not defined in the source")


def first_paragraph(text: str | None) -> str:
    if not text:
        return ""
    paragraph = []
    for line in text.strip().splitlines():
        if not line.strip():
            break
        paragraph.append(line.strip())
    return " ".join(paragraph)


def _comment_above(module: Module, node: ast.stmt) -> str:
    """The ``#:`` comment lines right above a statement."""
    lines, k = [], node.lineno - 2
    while k >= 0 and module.lines[k].strip().startswith("#:"):
        lines.insert(0, module.lines[k].strip()[2:].strip())
        k -= 1
    return " ".join(lines)


def _arguments(args: ast.arguments, drop_first: bool = False) -> str:
    text = ast.unparse(args)
    if drop_first:
        parts = [p.strip() for p in text.split(",")]
        text = ", ".join(parts[1:]) if parts and parts[0] in ("self", "cls") else text
        text = text.removeprefix("*, ") if text.startswith("*, ") and not args.kwonlyargs else text
    return text


def _is_dataclass(node: ast.ClassDef) -> bool:
    for d in node.decorator_list:
        target = d.func if isinstance(d, ast.Call) else d
        if (isinstance(target, ast.Name) and target.id == "dataclass") or (
                isinstance(target, ast.Attribute) and target.attr == "dataclass"):
            return True
    return False


def _dataclass_fields(node: ast.ClassDef) -> str:
    fields = []
    for stmt in node.body:
        if not (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)):
            continue
        annotation = ast.unparse(stmt.annotation)
        if annotation.startswith(("ClassVar", "typing.ClassVar")):
            continue
        if isinstance(stmt.value, ast.Call) and getattr(stmt.value.func, "id", "") == "field" and any(
                k.arg == "init" and isinstance(k.value, ast.Constant) and k.value.value is False
                for k in stmt.value.keywords):
            continue
        text = f"{stmt.target.id}: {annotation}"
        if stmt.value is not None:
            value = stmt.value
            if isinstance(value, ast.Call) and getattr(value.func, "id", "") in ("field", "option"):
                default = next((k.value for k in value.keywords if k.arg == "default"), None)
                if default is None and value.args and getattr(value.func, "id", "") == "option":
                    default = value.args[0]
                text += " = " + (ast.unparse(default) if default is not None else "...")
            else:
                text += " = " + ast.unparse(value)
        fields.append(text)
    return ", ".join(fields)


def signature(name: str, node: ast.stmt) -> str:
    """The line a reader calls or reads: ``f(a, b=1) -> T``, ``class C(a, b)``, ``NAME = value``."""
    if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
        returns = f" -> {ast.unparse(node.returns)}" if node.returns is not None else ""
        return f"{name}({_arguments(node.args)}){returns}"
    if isinstance(node, ast.ClassDef):
        bases = [ast.unparse(b) for b in node.bases]
        if _is_dataclass(node):
            return f"class {name}({_dataclass_fields(node)})"
        init = next((s for s in node.body if isinstance(s, ast.FunctionDef) and s.name == "__init__"), None)
        if init is not None:
            return f"class {name}({_arguments(init.args, drop_first=True)})"
        return f"class {name}" + (f"({', '.join(bases)})" if bases else "")
    value = node.value
    annotation = f": {ast.unparse(node.annotation)}" if isinstance(node, ast.AnnAssign) else ""
    text = ast.unparse(value) if value is not None else ""
    if text and len(text) <= MAX_VALUE:
        return f"{name}{annotation} = {text}"
    return f"{name}{annotation}" if annotation else f"{name} = {type_hint(value)}"


def type_hint(value) -> str:
    kinds = {ast.Dict: "{...}", ast.List: "[...]", ast.Tuple: "(...)", ast.Set: "{...}"}
    for kind, text in kinds.items():
        if isinstance(value, kind):
            return text
    if isinstance(value, ast.Call):
        return ast.unparse(value.func) + "(...)"
    return "..."


def doc_of(module: Module, node: ast.stmt) -> str:
    if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
        return first_paragraph(ast.get_docstring(node))
    return _comment_above(module, node)


def public_packages(mods: dict[str, Module]) -> list[str]:
    return [name for name, m in mods.items() if m.is_package and _all(m) is not None]


def reference(root: Path = ROOT) -> str:
    """The text of docs/API.md."""
    mods = modules(root)
    out = [
        "# Public API",
        "",
        "Generated from each public package's `__all__` and the docstrings by `tools/api_reference.py`;",
        "do not edit. Regenerate it after a change of the public API:",
        "",
        "    .venv/bin/python tools/api_reference.py > docs/API.md",
        "",
        "(`tests/test_api_reference.py` fails until it is current). A public package is a package",
        "whose `__init__.py` has an `__all__`; a name is imported from its package",
        "(`from ddenrich.runtime import Enricher`), never from the private module that defines it.",
        "Each entry: the signature, the first paragraph of the docstring (of the `#:` comment for a",
        "constant) and the defining module.",
        "",
    ]
    packages = public_packages(mods)
    out.append("Packages: " + ", ".join(f"[`{p}`](#{p.replace('.', '')})" for p in packages) + ".")
    for package in packages:
        module = mods[package]
        out += ["", f"## {package}", ""]
        intro = first_paragraph(ast.get_docstring(module.tree))
        if intro:
            out += [intro, ""]
        for name in _all(module):
            owner, node = definition(mods, package, name)
            doc = doc_of(owner, node)
            where = owner.path.relative_to(root).as_posix()
            line = f"- `{signature(name, node)}`"
            line += f": {doc}" if doc else ""
            out.append(f"{line} ({where})")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.stdout.write(reference())
