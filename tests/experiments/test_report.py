"""Reports rendered from results.json, and the stamped readings beside them.

The README of a result is a pure function of its results.json (``--from-results`` gives the
run's README byte for byte); a READING.md is stamped with the digests of the config and the
results it describes, and rendering warns, in the README too, when they do not match.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from ddenrich.acquisition.experiments._report import (
    StaleReadingWarning,
    check_reading,
    config_digest,
    render_readme,
    results_digest,
)

ROOT = Path(__file__).resolve().parents[2]
TABLE1 = 'kind = "deformation_modes"\ndivisions = 8\ndpi = 30\n'


def _sha(obj) -> str:
    """The digest as the docs define it: SHA-256 of sorted-key JSON without spaces, UTF-8."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":"),
                                     ensure_ascii=False).encode()).hexdigest()


def test_digests_follow_their_definition():
    payload = {"experiment": "x", "name": "x", "metrics": {"a": 1.5, "b": None}, "tables": {}, "figures": {},
               "config": {"kind": "x", "divisions": 8, "output": "runs", "description": "text", "name": "x"}}
    assert config_digest(payload["config"]) == _sha({"kind": "x", "divisions": 8})
    assert results_digest(payload) == _sha({k: v for k, v in payload.items() if k != "config"})
    # where a run wrote and its free text do not change what it computed ...
    moved = dict(payload["config"], output="elsewhere", description="other text")
    assert config_digest(moved) == config_digest(payload["config"])
    # ... a setting does, and the results digest does not see the config at all
    assert config_digest(dict(payload["config"], divisions=9)) != config_digest(payload["config"])
    assert results_digest(dict(payload, config={})) == results_digest(payload)
    assert results_digest(dict(payload, metrics={"a": 1.25, "b": None})) != results_digest(payload)


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_readme_is_rendered_from_results_json(experiments, tmp_path):
    docs = tmp_path / "docs"
    experiments.run("table1", TABLE1, "--docs", str(docs))
    written = (docs / "table1" / "README.md").read_text()
    assert (experiments.output("table1") / "README.md").read_text() == written  # no reading: the same report
    (docs / "table1" / "README.md").unlink()
    assert experiments.main("table1", None, "--docs", str(docs), "--from-results") == 0
    assert (docs / "table1" / "README.md").read_text() == written
    payload = json.loads((docs / "table1" / "results.json").read_text())
    assert payload["summary"] and payload["summary"] in written  # the prose the run computed
    assert "READING.md" not in written


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_a_stale_reading_is_warned_about(experiments, tmp_path):
    docs = tmp_path / "docs"
    experiments.run("table1", TABLE1, "--docs", str(docs))
    folder = docs / "table1"
    reading = folder / "READING.md"
    reading.write_text("# Reading\n\nThe matrix is symmetric.\n")
    # unstamped: a warning
    with pytest.warns(StaleReadingWarning, match="no stamp"):
        assert experiments.main("table1", None, "--docs", str(docs), "--from-results") == 0
    assert "does not describe these results" in (folder / "README.md").read_text()
    # a person reread it and stamps it: linked, no warning
    assert experiments.main("table1", None, "--docs", str(docs), "--stamp-reading") == 0
    payload = json.loads((folder / "results.json").read_text())
    assert reading.read_text().startswith(f"<!-- describes: config sha256:{config_digest(payload['config'])} "
                                          f"results sha256:{results_digest(payload)} -->")
    assert reading.read_text().endswith("The matrix is symmetric.\n")
    assert check_reading(reading, payload) is None
    text = (folder / "README.md").read_text()
    assert "[READING.md](READING.md)" in text and "does not describe" not in text
    # other results: the README says so and a warning is issued
    changed = dict(payload, metrics={**payload["metrics"], "paper_fit_c": 1.0})
    (folder / "results.json").write_text(json.dumps(changed, indent=2))
    with pytest.warns(StaleReadingWarning, match="results sha256"):
        assert experiments.main("table1", None, "--docs", str(docs), "--from-results") == 0
    assert "does not describe these results" in (folder / "README.md").read_text()
    # the same results again: no warning
    (folder / "results.json").write_text(json.dumps(payload, indent=2))
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", StaleReadingWarning)
        assert experiments.main("table1", None, "--docs", str(docs), "--from-results") == 0
    # a rerun with other settings publishes other results: the reading is stale again
    with pytest.warns(StaleReadingWarning, match="config sha256"):
        experiments.run("table1", TABLE1.replace("divisions = 8", "divisions = 10"), "--docs", str(docs))
    assert "does not describe these results" in (folder / "README.md").read_text()


@pytest.mark.fenics  # needs DOLFINx/gmsh importable (the acquisition library)
def test_from_results_needs_stored_results(experiments, capsys):
    assert experiments.main("never", 'kind = "deformation_modes"\n', "--from-results") == 2
    assert "run the experiment first" in capsys.readouterr().err


@pytest.mark.parametrize("folder", sorted(p.parent.name
                                          for p in (ROOT / "docs" / "results").glob("*/results.json")))
def test_published_results_are_rendered_and_their_readings_current(folder):
    """Every docs/results/<name>/README.md is its results.json rendered; a READING.md beside it
    describes exactly those results (restamp it after rereading: --stamp-reading)."""
    d = ROOT / "docs" / "results" / folder
    payload = json.loads((d / "results.json").read_text())
    reading = d / "READING.md"
    if reading.is_file():
        assert check_reading(reading, payload) is None
    assert (d / "README.md").read_text() == render_readme(payload, reading=reading, readme_dir=d)
