"""An experiment's report: rendered from its ``results.json``, and the reading beside it.

A run writes ``results.json`` (what it computed: metrics, tables, figures, the summary
prose it generated from its own numbers, versions, timing, and the config it ran); the
README is always rendered from that file by :func:`render_readme`, so that
``ddenrich experiment CONFIG --docs --from-results`` gives byte for byte the README the
run wrote. The README holds only what the run computed.

The hand-written reading of a published result is ``docs/results/<name>/READING.md``. Its
first line is a stamp naming the config and the results it was written for::

    <!-- describes: config sha256:<64 hex digits> results sha256:<64 hex digits> -->

* ``config`` digest (:func:`config_digest`): SHA-256 of the canonical JSON (keys sorted,
  separators ``,`` and ``:``, UTF-8, no NaN) of results.json's ``config`` without the keys
  ``output``, ``name`` and ``description`` (where the run wrote and free text do not change
  what was computed);
* ``results`` digest (:func:`results_digest`): SHA-256 of the canonical JSON of the whole
  of results.json except its ``config`` entry.

Whenever a README is rendered with a reading beside it, the stamp is checked
(:func:`check_reading`): on a mismatch (or a missing stamp) the README opens with a
warning that the reading describes other results, and a :class:`StaleReadingWarning` is
issued. After a person has reread the reading against new results,
``ddenrich experiment CONFIG --docs --stamp-reading`` rewrites the stamp
(:func:`stamp_reading`).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import warnings
from pathlib import Path

from ..pipeline.progress import format_seconds

__all__ = [
    "StaleReadingWarning",
    "canonical_json",
    "config_digest",
    "results_digest",
    "reading_stamp",
    "check_reading",
    "stamp_reading",
    "render_readme",
    "format_table",
    "format_value",
]

#: results.json ``config`` keys that do not enter the config digest.
UNSTAMPED_CONFIG_KEYS = ("output", "name", "description")

_STAMP = re.compile(r"<!--\s*describes:\s*config sha256:([0-9a-f]{64})\s+results sha256:([0-9a-f]{64})\s*-->")


class StaleReadingWarning(UserWarning):
    """A READING.md describes another config or other results than the ones rendered."""


def canonical_json(obj) -> bytes:
    """``obj`` as canonical JSON: keys sorted, no spaces, UTF-8; NaN is an error."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=False).encode()


def config_digest(config: dict) -> str:
    """SHA-256 (hex) of an experiment config (results.json's ``config``) without
    :data:`UNSTAMPED_CONFIG_KEYS`."""
    kept = {k: v for k, v in config.items() if k not in UNSTAMPED_CONFIG_KEYS}
    return hashlib.sha256(canonical_json(kept)).hexdigest()


def results_digest(payload: dict) -> str:
    """SHA-256 (hex) of results.json's content without its ``config`` entry."""
    return hashlib.sha256(canonical_json({k: v for k, v in payload.items() if k != "config"})).hexdigest()


def reading_stamp(payload: dict) -> str:
    """The stamp line of a reading that describes these results."""
    return (f"<!-- describes: config sha256:{config_digest(payload['config'])} results "
            f"sha256:{results_digest(payload)} -->")


def check_reading(reading: Path, payload: dict) -> str | None:
    """None when ``reading`` is stamped for these config and results; else what differs.

    Raises FileNotFoundError when there is no reading.
    """
    text = Path(reading).read_text()
    found = _STAMP.search(text)
    if found is None:
        return "it has no stamp line (`<!-- describes: config sha256:... results sha256:... -->`)"
    want = (config_digest(payload["config"]), results_digest(payload))
    stale = [f"{what} sha256:{have[:12]} (these are sha256:{now[:12]})"
             for what, have, now in zip(("config", "results"), found.groups(), want) if have != now]
    return "it describes " + " and ".join(stale) if stale else None


def stamp_reading(reading: Path, payload: dict) -> None:
    """Stamp ``reading`` for these results: replace its stamp line, or add one on top."""
    reading = Path(reading)
    text = reading.read_text()
    line = reading_stamp(payload)
    if _STAMP.search(text):
        text = _STAMP.sub(line, text, count=1)
    else:
        text = line + "\n\n" + text
    reading.write_text(text)


def format_value(v) -> str:
    """A table cell or headline value: floats to 4 significant digits, None as '-'."""
    if isinstance(v, float):
        return f"{v:.4g}"
    if v is None:
        return "-"
    return str(v)


def format_table(columns, rows, caption: str = "") -> str:
    """A Markdown table (with its caption above it)."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(format_value(v) for v in row) + " |" for row in rows]
    if caption:
        lines = [caption, ""] + lines
    return "\n".join(lines) + "\n"


def _reading_note(reading: Path | None, payload: dict, readme_dir: Path) -> list[str]:
    if reading is None or not Path(reading).is_file():
        return []
    link = Path(os.path.relpath(reading, readme_dir)).as_posix()
    problem = check_reading(reading, payload)
    if problem is None:
        return [f"A hand-written reading of these results: [READING.md]({link}).", ""]
    warnings.warn(f"{reading}: the reading does not describe these results: {problem}. Reread it against "
                  f"them, then restamp it (ddenrich experiment CONFIG --docs --stamp-reading).",
                  StaleReadingWarning, stacklevel=3)
    return [f"> **Warning: the reading [READING.md]({link}) does not describe these results**: {problem}. "
            f"Its text may contradict the numbers below. After rereading it against them, restamp it with "
            f"`ddenrich experiment CONFIG --docs --stamp-reading` (CONFIG: this experiment's TOML).", ""]


def render_readme(payload: dict, *, reading: Path | None = None, readme_dir: Path | None = None) -> str:
    """The README of a result, from its results.json content alone.

    Parameters
    ----------
    payload : dict
        results.json's content.
    reading : Path, optional
        The READING.md that goes with it; linked from the README, and its stamp checked
        (a :class:`StaleReadingWarning` and a warning in the README when it is stale).
    readme_dir : Path, optional
        Where the README is written (for the link); default the reading's folder.
    """
    cfg = payload["config"]
    readme_dir = (Path(readme_dir) if readme_dir is not None else (Path(reading).parent if reading
                                                                   else Path(".")))
    lines = [f"# Experiment `{payload['name']}` ({payload['experiment']})", ""]
    if cfg.get("description"):
        lines += [cfg["description"], ""]
    lines += _reading_note(reading, payload, readme_dir)
    if payload.get("summary"):
        lines += [payload["summary"].strip(), ""]
    if payload["metrics"]:
        lines += ["## Headline figures", "", "| metric | value |", "|---|---|"]
        lines += [f"| {k} | {format_value(v)} |" for k, v in payload["metrics"].items()]
        lines.append("")
    for tname, t in payload["tables"].items():
        lines += [f"## {tname}", "", format_table(t["columns"], t["rows"], t.get("caption", ""))]
    for fname, rel in payload["figures"].items():
        lines += [f"![{fname}]({rel})", ""]
    lines += [f"Ran in {format_seconds(payload['elapsed_s'])}. Config: `{cfg}`.", ""]
    return "\n".join(lines)
