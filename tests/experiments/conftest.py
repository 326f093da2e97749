"""Fixtures for running config-driven experiments in tests.

``experiments`` (one per test, in ``tmp_path``) and ``shared_experiments`` (one per test
module, so that expensive scenes are acquired once) are :class:`Experiments`: write an
``[experiment]`` TOML with tiny settings and run it in-process through
``ddenrich experiment``, with every output below the folder::

    def test_table1(experiments):
        res = experiments.run("table1", 'kind = "deformation_modes"\\ndivisions = 16\\n')
        assert res["metrics"]["symmetry_error"] <= 1e-12
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ddenrich.acquisition.cli import main


class Experiments:
    """Experiment configs and their runs below one folder (``<folder>/runs/<name>/``)."""

    def __init__(self, folder: Path, header: str = ""):
        self.folder = Path(folder)
        self.header = header

    def write(self, name: str, body: str) -> Path:
        """``<folder>/<name>.toml``: an [experiment] table writing below ``<folder>/runs``."""
        path = self.folder / f"{name}.toml"
        path.write_text(f'[experiment]\noutput = "{(self.folder / "runs").as_posix()}"\n{self.header}{body}')
        return path

    def output(self, name: str) -> Path:
        return self.folder / "runs" / name

    def main(self, name: str, body: str | None = None, *args: str) -> int:
        """The exit code of ``ddenrich experiment <name>.toml -q *args`` (written first if ``body``)."""
        path = self.write(name, body) if body is not None else self.folder / f"{name}.toml"
        return main(["experiment", str(path), "-q", *args])

    def run(self, name: str, body: str | None = None, *args: str) -> dict:
        """Run (must succeed) and return the run's results.json."""
        assert self.main(name, body, *args) == 0
        assert (self.output(name) / "README.md").is_file()
        return json.loads((self.output(name) / "results.json").read_text())


@pytest.fixture
def experiments(tmp_path) -> Experiments:
    return Experiments(tmp_path)


@pytest.fixture(scope="module")
def shared_experiments(tmp_path_factory) -> Experiments:
    """One folder for the tests of a module: scenes acquired by one test are reused by the next."""
    return Experiments(tmp_path_factory.mktemp("experiments"), header="dpi = 40\n")


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return Path(__file__).resolve().parents[2]
