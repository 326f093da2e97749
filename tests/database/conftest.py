"""Fixtures of the database tests: builders of tiny deterministic records."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).parent


def _load_builders():
    name = "ddenrich_tests_database_builders"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, HERE / "builders.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]


@pytest.fixture
def build():
    """The builders module: ``build.make_example(i)``, ``build.make_object()``."""
    return _load_builders()
