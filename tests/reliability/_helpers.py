"""Helpers of the reliability tests (issue 7), loaded by path by conftest.py and the test modules.

The other test folders' helpers are reused, not rewritten: they are loaded by path (pytest
runs with ``--import-mode=importlib``, so test folders are not packages):

- ``tests/acquisition/test_pipeline.py``: the TINY scene (a cube of edge 2, coarse 0.5,
  fine 0.25, P1, two explicit points on the top face) and ``write_scene``;
- ``tests/acquisition/test_meshing.py``: ``_bad`` (twelve kinds of bad mesh file),
  ``_tet_block`` and ``_write`` (hand-written meshes);
- ``tests/runtime/_synthetic.py``: the slab object and synthetic example databases;
- ``tests/database/builders.py``: deterministic example records.

:func:`snapshot` records every file and folder under a root (size, mtime, SHA-256), so a
test can prove that a refused input changed nothing on disk.
"""

from __future__ import annotations

import hashlib
import importlib.util
import sys
from pathlib import Path

HERE = Path(__file__).parent
TESTS = HERE.parent


def load_helpers(name: str, path: Path):
    """The module at ``path`` under the name ``name`` (loaded once per session)."""
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]


def pipeline_helpers():
    """tests/acquisition/test_pipeline.py: ``TINY``, ``write_scene``, ``VENV_BIN``."""
    return load_helpers("ddenrich_tests_acquisition_pipeline", TESTS / "acquisition" / "test_pipeline.py")


def meshing_helpers():
    """tests/acquisition/test_meshing.py (imports dolfinx): ``_bad``, ``_tet_block``, ``_write``."""
    return load_helpers("ddenrich_tests_acquisition_meshing", TESTS / "acquisition" / "test_meshing.py")


def synthetic():
    """tests/runtime/_synthetic.py (the same module object the runtime tests use)."""
    return load_helpers("ddenrich_tests_runtime_synthetic", TESTS / "runtime" / "_synthetic.py")


def builders():
    """tests/database/builders.py (the same module object the database tests use)."""
    return load_helpers("ddenrich_tests_database_builders", TESTS / "database" / "builders.py")


def snapshot(root: Path) -> dict:
    """Every folder and file below ``root``: ``{relative path: "dir" | (size, mtime_ns, sha256)}``."""
    out = {}
    for p in sorted(Path(root).rglob("*")):
        rel = p.relative_to(root).as_posix()
        if p.is_dir():
            out[rel + "/"] = "dir"
        else:
            st = p.stat()
            out[rel] = (st.st_size, st.st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
    return out


def tiny_scene(folder: Path, *edits: tuple[str, str], solver: dict | None = None, extra: str = "",
               regions: int = 2, name: str = "tiny.toml") -> Path:
    """The TINY scene of test_pipeline.py in ``folder`` (output ``folder/out``), with text
    replacements ``(old, new)`` (each must occur), ``solver`` keys set in its [solver]
    table (made when TINY has none) and ``extra`` TOML appended."""
    path = pipeline_helpers().write_scene(folder, regions=regions, name=name)
    text = path.read_text()
    for old, new in edits:
        assert old in text, f"scene edit {old!r} does not apply"
        text = text.replace(old, new, 1)
    if solver:
        lines = "".join(f"{k} = {v}\n" for k, v in solver.items())
        if "\n[solver]\n" in text:
            head, tail = text.split("\n[solver]\n", 1)
            kept = [l for l in tail.split("\n") if l.split("=")[0].strip() not in solver]
            text = head + "\n[solver]\n" + lines + "\n".join(kept)
        else:
            text += "\n[solver]\n" + lines
    path.write_text(text + extra)
    return path
