"""Fixtures of the runtime tests: a tiny slab object, synthetic example sets, databases."""

from __future__ import annotations

import pytest

from ddenrich.runtime import use_compiled
from tests import synthetic


@pytest.fixture(scope="session")
def syn():
    """The helper module tests/synthetic.py (slab, example sets, databases)."""
    return synthetic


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


@pytest.fixture(params=[False, True], ids=["numpy", "compiled"])
def path(request):
    """The frame's arithmetic: numpy, or the compiled path (runtime/_compiled.py: the weights,
    the nearest vertex and the deformation window's one-pass sums)."""
    previous = use_compiled(request.param)
    yield request.param
    use_compiled(previous)
