"""The experiment runner: TOML -> validated params -> run -> results.json -> README.

:func:`run_experiment` runs an experiment and writes, in its output folder,
``results.json`` (everything the run computed), one Markdown and one CSV file per table,
the figures, and ``README.md`` rendered from results.json (:mod:`._report`); with a docs
folder it also publishes results.json, the README and the figures into
``<docs>/<name>/``, where the README links the hand-written ``READING.md`` and warns when
its stamp does not match. :func:`render_stored` renders a README from a stored
results.json without running anything, :func:`restamp_reading` stamps a reading for the
stored results.
"""

from __future__ import annotations

import csv
import importlib
import json
import platform
import shutil
import time
import warnings
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from ..scene._schema import ConfigError, Registry, option, parse, read_toml, to_dict
from ._report import config_digest, format_table, render_readme, stamp_reading

__all__ = ["EXPERIMENTS", "MODULES", "load_all", "ExperimentConfig", "Table", "Result", "Context",
           "load_experiment", "run_experiment", "render_stored", "restamp_reading", "stored_results",
           "StaleResultsWarning"]

EXPERIMENTS = Registry("experiment")

#: Modules (or packages) of this package that register experiments, imported by :func:`load_all`.
MODULES = (
    "segmentation",
    "deformation_modes",
    "sampling_density",
    "runtime_performance",
    "transfer",
    "cut",
    "tradeoffs",
    "stability",
    "heldout",
    "error_budget",
    "convergence",
)


def load_all() -> None:
    """Import every experiment module that exists, so that EXPERIMENTS is complete."""
    for name in MODULES:
        try:
            importlib.import_module(f"{__package__}.{name}")
        except ModuleNotFoundError as err:
            if err.name != f"{__package__}.{name}":
                raise


@dataclass(frozen=True, kw_only=True)
class ExperimentConfig:
    kind: str = option(doc="the experiment (registry EXPERIMENTS; `ddenrich experiment --list`)")
    params: object = option(None, doc="the experiment's own keys", variant=EXPERIMENTS, key="kind")
    name: str | None = option(None, doc="output folder name (default: the config file's stem)")
    output: str = option("runs/experiments",
                         doc="parent of the output folder, relative to the working directory")
    description: str = option("", doc="free text, copied into the report")


@dataclass
class Table:
    """A table of results: column names, rows, and an optional caption."""

    columns: list[str]
    rows: list[list[Any]]
    caption: str = ""

    def markdown(self) -> str:
        return format_table(self.columns, self.rows, self.caption)


@dataclass
class Result:
    """What an experiment returns: headline metrics, tables, figures, and the summary.

    ``summary`` is Markdown generated from the run's own numbers (never a hand-written
    reading: that is ``docs/results/<name>/READING.md``).
    """

    metrics: dict[str, Any] = field(default_factory=dict)
    tables: dict[str, Table] = field(default_factory=dict)
    figures: dict[str, Path] = field(default_factory=dict)  # name -> PNG path (inside out_dir)
    summary: str = ""


@dataclass
class Context:
    """Where an experiment writes, and how it reports progress."""

    out_dir: Path
    source: Path | None
    verbose: bool = True

    def path(self, name: str) -> Path:
        p = self.out_dir / name
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def log(self, text: str) -> None:
        if self.verbose:
            print(text, flush=True)

    def resolve(self, path: str) -> Path:
        """A path written in the experiment config: relative to the repository root
        (the working directory) if it exists there, else to the config's folder."""
        p = Path(path)
        if p.is_absolute() or p.exists() or self.source is None:
            return p
        return self.source.parent / p


class StaleResultsWarning(UserWarning):
    """A stored results.json was computed with another config than the config file's."""


def load_experiment(path: str | Path) -> ExperimentConfig:
    """The validated config of an experiment file (every experiment module loaded first)."""
    load_all()
    path = Path(path)
    data = read_toml(path, "experiment config")
    if set(data) != {"experiment"}:
        extra = sorted(set(data) - {"experiment"})
        raise ConfigError(extra[0] if extra else "experiment",
                          "an experiment file has exactly one table, [experiment]", str(path))
    try:
        return parse(ExperimentConfig, data["experiment"], "experiment")
    except ConfigError as err:
        raise err.with_source(str(path)) from None


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("ddenrich", "numpy", "h5py", "scipy", "scikit-learn", "dolfinx-solver-real", "gmsh"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, np.generic):
        return _jsonable(v.item())  # a numpy NaN becomes None too
    if isinstance(v, float) and v != v:
        return None  # JSON has no NaN
    if isinstance(v, Path):
        return str(v)
    return v


def _payload(cfg: ExperimentConfig, name: str, result: Result, out_dir: Path, elapsed: float) -> dict:
    figures = {k: str(Path(v).relative_to(out_dir)) if Path(v).is_relative_to(out_dir) else str(v)
               for k, v in result.figures.items()}
    return {
        "experiment": cfg.kind,
        "name": name,
        "config": to_dict(cfg),
        "summary": result.summary.strip(),
        "metrics": _jsonable(result.metrics),
        "tables": {k: {"columns": t.columns, "rows": _jsonable(t.rows), "caption": t.caption}
                   for k, t in result.tables.items()},
        "figures": figures,
        "versions": _versions(),
        "elapsed_s": elapsed,
    }


def _write_tables(out_dir: Path, payload: dict) -> None:
    for tname, t in payload["tables"].items():
        (out_dir / f"{tname}.md").write_text(format_table(t["columns"], t["rows"], t["caption"]))
        with (out_dir / f"{tname}.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(t["columns"])
            w.writerows(t["rows"])


def _write_json(path: Path, payload: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2, allow_nan=False))
    tmp.replace(path)


def _publish(out_dir: Path, dest: Path, payload: dict) -> None:
    """Copy results.json and the figures to ``dest``; render its README (checking the reading)."""
    dest.mkdir(parents=True, exist_ok=True)
    for rel in payload["figures"].values():
        src = out_dir / rel
        if src.exists():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)
    shutil.copy2(out_dir / "results.json", dest / "results.json")
    (dest / "README.md").write_text(render_readme(payload, reading=dest / "READING.md", readme_dir=dest))


def run_experiment(path: str | Path, *, docs: Path | None = None,
                   verbose: bool = True) -> tuple[Path, Result]:
    """Run the experiment described by ``path``; returns (output folder, result).

    With ``docs``, the results are also published into ``<docs>/<name>/`` (results.json,
    figures, README; a READING.md there is linked and its stamp checked).
    """
    cfg = load_experiment(path)
    path = Path(path)
    name = cfg.name or path.stem
    out_dir = Path(cfg.output) / name
    out_dir.mkdir(parents=True, exist_ok=True)
    ctx = Context(out_dir=out_dir, source=path, verbose=verbose)
    entry = EXPERIMENTS[cfg.kind]
    t0 = time.perf_counter()
    result: Result = entry.builder(cfg.params, ctx)
    payload = _payload(cfg, name, result, out_dir, time.perf_counter() - t0)
    _write_tables(out_dir, payload)
    _write_json(out_dir / "results.json", payload)
    (out_dir / "README.md").write_text(render_readme(payload, readme_dir=out_dir))
    if docs is not None:
        _publish(out_dir, Path(docs) / name, payload)
    return out_dir, result


def stored_results(path: str | Path, *, docs: Path | None = None) -> tuple[Path, dict]:
    """(folder, results.json content) of the stored results of the experiment ``path``:
    ``<docs>/<name>/`` with ``docs``, else the run folder ``<output>/<name>/``.

    Issues a :class:`StaleResultsWarning` when the stored results were computed with
    another config than the file's now (see :func:`._report.config_digest`).
    """
    cfg = load_experiment(path)
    name = cfg.name or Path(path).stem
    folder = (Path(docs) if docs is not None else Path(cfg.output)) / name
    file = folder / "results.json"
    if not file.is_file():
        raise FileNotFoundError(f"{file} does not exist: run the experiment first (ddenrich experiment {path}"
                                + (" --docs)" if docs is not None else ")"))
    payload = json.loads(file.read_text())
    if config_digest(payload["config"]) != config_digest(to_dict(cfg)):
        warnings.warn(f"{path} has changed since {file} was computed: the stored results are of another "
                      f"config; rerun the experiment to refresh them", StaleResultsWarning, stacklevel=2)
    return folder, payload


def render_stored(path: str | Path, *, docs: Path | None = None) -> Path:
    """Render the README of the stored results of ``path`` (:func:`stored_results`) from
    their results.json; returns the README's path. Nothing is run."""
    folder, payload = stored_results(path, docs=docs)
    reading = folder / "READING.md" if docs is not None else None
    readme = folder / "README.md"
    readme.write_text(render_readme(payload, reading=reading, readme_dir=folder))
    return readme


def restamp_reading(path: str | Path, *, docs: Path) -> Path:
    """Stamp ``<docs>/<name>/READING.md`` for the stored results (after a person has reread
    it against them), then render the README; returns the reading's path."""
    folder, payload = stored_results(path, docs=docs)
    reading = folder / "READING.md"
    if not reading.is_file():
        raise FileNotFoundError(f"{reading} does not exist: write the reading first")
    stamp_reading(reading, payload)
    (folder / "README.md").write_text(render_readme(payload, reading=reading, readme_dir=folder))
    return reading
