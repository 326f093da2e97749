"""Fixtures of the runtime tests: a tiny slab object, synthetic example sets, databases."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).parent


def load_synthetic():
    """The helper module ``_synthetic.py`` (loaded by path: pytest runs with importlib mode)."""
    name = "ddenrich_tests_runtime_synthetic"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, HERE / "_synthetic.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]


@pytest.fixture(scope="session")
def syn():
    return load_synthetic()


@pytest.fixture(scope="session")
def slab(syn):
    """The slab [0,1] x [0,1] x [-0.4, 0] (14 x 14 x 5 cells), h = 0.12."""
    return syn.slab()


@pytest.fixture(scope="session")
def slab_examples(syn, slab):
    """12 examples on the slab: 4 contact points (vertices) x 3 loads of distinct shape.

    Returns (ExampleSet, [(p, displacement, B), ...]).
    """
    contacts, loads = syn.default_grid()
    return syn.example_set(slab, contacts, loads)
