"""The experiment runner: TOML -> validated params -> run -> results on disk."""

from __future__ import annotations

import csv
import dataclasses
import json
import platform
import shutil
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .._schema import ConfigError, Registry, option, parse, to_dict
from ..progress import format_seconds

EXPERIMENTS = Registry("experiment")


@dataclass(frozen=True, kw_only=True)
class ExperimentConfig:
    kind: str = option(doc="experiment registry: segmentation | deformation_modes | sampling_density | runtime_performance | transfer | cut | tradeoffs | stability")
    params: object = option(None, doc="the experiment's own keys", variant=EXPERIMENTS, key="kind")
    name: str | None = option(None, doc="output folder name (default: the config file's stem)")
    output: str = option("runs/experiments", doc="parent of the output folder, relative to the working directory")
    description: str = option("", doc="free text, copied into the report")


@dataclass
class Table:
    """A table of results: column names, rows, and an optional caption."""

    columns: list[str]
    rows: list[list[Any]]
    caption: str = ""

    def markdown(self) -> str:
        def fmt(v):
            if isinstance(v, float):
                return f"{v:.4g}"
            return str(v)

        lines = ["| " + " | ".join(self.columns) + " |", "|" + "---|" * len(self.columns)]
        lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in self.rows]
        if self.caption:
            lines = [self.caption, ""] + lines
        return "\n".join(lines) + "\n"


@dataclass
class Result:
    """What an experiment returns: headline metrics, tables, figures and prose."""

    metrics: dict[str, Any] = field(default_factory=dict)
    tables: dict[str, Table] = field(default_factory=dict)
    figures: dict[str, Path] = field(default_factory=dict)  # name -> PNG path (inside out_dir)
    summary: str = ""  # Markdown: what the experiment shows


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


def load_experiment(path: str | Path) -> ExperimentConfig:
    from . import load_all

    load_all()
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"experiment config {str(path)!r} does not exist")
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError("", f"not valid TOML: {err}", str(path)) from None
    if set(data) != {"experiment"}:
        extra = sorted(set(data) - {"experiment"})
        raise ConfigError(extra[0] if extra else "experiment",
                          "an experiment file has exactly one table, [experiment]", str(path))
    try:
        return parse(ExperimentConfig, data["experiment"], "experiment")
    except ConfigError as err:
        raise err.with_source(str(path)) from None


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in ("ddenrich", "numpy", "h5py", "scipy", "scikit-learn", "dolfinx-solver-real", "gmsh"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


def _jsonable(v):
    import numpy as np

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


def run_experiment(path: str | Path, *, docs: Path | None = None, verbose: bool = True) -> tuple[Path, Result]:
    """Run the experiment described by ``path``; returns (output folder, result)."""
    cfg = load_experiment(path)
    path = Path(path)
    name = cfg.name or path.stem
    out_dir = Path(cfg.output) / name
    out_dir.mkdir(parents=True, exist_ok=True)
    ctx = Context(out_dir=out_dir, source=path, verbose=verbose)
    entry = EXPERIMENTS[cfg.kind]
    t0 = time.perf_counter()
    result: Result = entry.builder(cfg.params, ctx)
    elapsed = time.perf_counter() - t0

    for tname, table in result.tables.items():
        (out_dir / f"{tname}.md").write_text(table.markdown())
        with (out_dir / f"{tname}.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(table.columns)
            w.writerows(_jsonable(table.rows))
    figures = {k: str(Path(v).relative_to(out_dir)) if Path(v).is_relative_to(out_dir) else str(v)
               for k, v in result.figures.items()}
    payload = {
        "experiment": cfg.kind,
        "name": name,
        "config": to_dict(cfg),
        "metrics": _jsonable(result.metrics),
        "tables": {k: {"columns": t.columns, "rows": _jsonable(t.rows), "caption": t.caption}
                   for k, t in result.tables.items()},
        "figures": figures,
        "versions": _versions(),
        "elapsed_s": elapsed,
    }
    tmp = out_dir / "results.json.tmp"
    tmp.write_text(json.dumps(payload, indent=2, allow_nan=False))
    tmp.replace(out_dir / "results.json")
    report = _report(name, cfg, result, figures, elapsed)
    (out_dir / "README.md").write_text(report)
    if docs is not None:
        dest = Path(docs) / name
        dest.mkdir(parents=True, exist_ok=True)
        for rel in figures.values():
            src = out_dir / rel
            if src.exists():
                (dest / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(src, dest / rel)
        (dest / "README.md").write_text(report)
        shutil.copy2(out_dir / "results.json", dest / "results.json")
    return out_dir, result


def _report(name: str, cfg: ExperimentConfig, result: Result, figures: dict[str, str], elapsed: float) -> str:
    lines = [f"# Experiment `{name}` ({cfg.kind})", ""]
    if cfg.description:
        lines += [cfg.description, ""]
    if result.summary:
        lines += [result.summary.strip(), ""]
    if result.metrics:
        lines += ["## Headline figures", "", "| metric | value |", "|---|---|"]
        for k, v in result.metrics.items():
            lines.append(f"| {k} | {v:.4g} |" if isinstance(v, float) else f"| {k} | {v} |")
        lines.append("")
    for tname, table in result.tables.items():
        lines += [f"## {tname}", "", table.markdown()]
    for fname, rel in figures.items():
        lines += [f"![{fname}]({rel})", ""]
    lines += [f"Ran in {format_seconds(elapsed)}. Config: `{to_dict(cfg)}`.", ""]
    return "\n".join(lines)
