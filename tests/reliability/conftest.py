"""Fixtures of the reliability tests (issue 7); the helpers are in ``_helpers.py``."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest


def load_reliability_helpers():
    """``_helpers.py`` (loaded by path: pytest runs with --import-mode=importlib)."""
    name = "ddenrich_tests_reliability_helpers"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name("_helpers.py"))
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]


# The test modules import the helpers by this name (conftest.py is imported before them).
load_reliability_helpers()


@pytest.fixture(scope="session")
def slab():
    return load_reliability_helpers().synthetic().slab()


@pytest.fixture(scope="session")
def fitted_db(tmp_path_factory, slab) -> Path:
    """A synthetic scene database (the slab, 12 examples) with a fitted model; copy before use."""
    syn = load_reliability_helpers().synthetic()
    contacts, loads = syn.default_grid()
    ex, extra = syn.example_set(slab, contacts, loads)
    return syn.make_database(tmp_path_factory.mktemp("fitted") / "slab.h5", slab, ex, extra, fit=True,
                             grid=3, top_k=4)
