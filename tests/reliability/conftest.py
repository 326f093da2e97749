"""Fixtures of the reliability tests (issue 7): the synthetic slab and a fitted database of it."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests import synthetic


@pytest.fixture(scope="session")
def slab():
    return synthetic.slab()


@pytest.fixture(scope="session")
def fitted_db(tmp_path_factory, slab) -> Path:
    """A synthetic scene database (the slab, 12 examples) with a fitted model; copy before use."""
    contacts, loads = synthetic.default_grid()
    ex, extra = synthetic.example_set(slab, contacts, loads)
    return synthetic.make_database(tmp_path_factory.mktemp("fitted") / "slab.h5", slab, ex, extra, fit=True,
                                   grid=3, top_k=4)
