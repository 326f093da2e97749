"""Fixtures of the database tests: builders of tiny deterministic records (tests/builders.py)."""

from __future__ import annotations

import pytest

from tests import builders


@pytest.fixture
def build():
    """The builders module: ``build.make_example(i)``, ``build.make_object()``."""
    return builders
