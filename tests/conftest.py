"""Shared fixtures (randomness is seeded through ``rng`` only) and the collection rule of
``make test-fast`` (:func:`pytest_ignore_collect`)."""

from __future__ import annotations

import ast
import os
from pathlib import Path

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator; every test that draws numbers takes it."""
    return np.random.default_rng(20261214)


#: The marks ``make test-fast`` deselects (``-m "not fenics and not slow and not mpi"``).
FAST_EXCLUDED = frozenset({"fenics", "slow", "mpi"})


def module_marks(path) -> set[str]:
    """The names ``X`` of ``pytest.mark.X`` in a test module's top-level ``pytestmark``."""
    tree = ast.parse(Path(path).read_text(encoding="utf-8"))
    marks = set()
    for node in tree.body:
        if (isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "pytestmark"
                                                 for t in node.targets)):
            for sub in ast.walk(node.value):
                if (isinstance(sub, ast.Attribute) and isinstance(sub.value, ast.Attribute)
                    and sub.value.attr == "mark"):
                    marks.add(sub.attr)
    return marks


def pytest_ignore_collect(collection_path, config):
    """Under ``make test-fast`` (DDENRICH_TEST_FAST=1, DOLFINx and gmsh blocked by
    tests/fast_guard): a module marked fenics, slow or mpi as a whole is not imported (every
    test of it is deselected anyway, and its imports would fail); every other module is."""
    if os.environ.get("DDENRICH_TEST_FAST") != "1":
        return None
    if collection_path.suffix == ".py" and collection_path.name.startswith("test_") and \
            module_marks(collection_path) & FAST_EXCLUDED:
        return True
    return None
