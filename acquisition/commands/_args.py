"""Argument checks shared by the subcommands: bounded numbers, output paths.

Every check runs before a command writes anything, and refuses with a
:class:`~ddenrich.acquisition.cli.UsageError` (exit 2) that names the option, says what
was expected and gives the value.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from ..scene._schema import UsageError

__all__ = ["MAX_FRAMES", "bounded", "frame_count", "output_file", "output_folder"]

#: The most frames a command enriches (``enrich --frames``, ``run --frames``): the bound of
#: the scene's ``[demo].frames``.
MAX_FRAMES = 100000


def bounded(kind, test, expected: str):
    """An argparse type: ``kind(text)`` (int or float) that passes ``test``, else argparse's
    error for the option (exit 2): ``argument --grid: expected an integer >= 1, got '0'``.
    A float must also be finite (``float`` accepts 'nan' and 'inf')."""
    def convert(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if (kind is float and not math.isfinite(value)) or not test(value):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return value

    convert.__name__ = kind.__name__
    return convert


def frame_count():
    """The argparse type of a --frames option: an integer in 1..MAX_FRAMES."""
    return bounded(int, lambda v: 1 <= v <= MAX_FRAMES, f"an integer in 1..{MAX_FRAMES}")


def _nearest_existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists (the current folder for a relative path)."""
    for p in (path, *path.parents):
        if p.exists():
            return p
    return Path(".")


def _check_writable_under(path: Path, option: str, expected: str) -> None:
    """The nearest existing ancestor of ``path`` (excluded) is a folder this user can write."""
    base = _nearest_existing(path.parent)
    if not base.is_dir():
        raise UsageError(f"{option}: expected {expected}, got {str(path)!r}, which lies under {str(base)!r}, "
                         "a file")
    if not os.access(base, os.W_OK | os.X_OK):
        raise UsageError(f"{option}: expected {expected}, got {str(path)!r}, but the folder {str(base)!r} "
                         "is not writable")


def output_folder(path, option: str) -> Path:
    """A folder a command will create or fill: an existing folder, or a path whose nearest
    existing ancestor is a folder this user can write. Raises UsageError naming ``option``
    when the path, or an ancestor, is a regular file, or nothing can be written there."""
    path = Path(path)
    expected = "a folder it can create or write to"
    if path.exists() and not path.is_dir():
        raise UsageError(f"{option}: expected {expected}, got {str(path)!r}, which is a file")
    if path.is_dir():
        if not os.access(path, os.W_OK | os.X_OK):
            raise UsageError(f"{option}: expected {expected}, got {str(path)!r}, which is not writable")
        return path
    _check_writable_under(path, option, expected)
    return path


def output_file(path, option: str, suffix: str) -> Path:
    """A file a command will write: named ``*<suffix>`` (numpy's and matplotlib's writers add
    the suffix to a name without it, so the file written would not be the one named), not a
    folder, under a folder that exists or can be created. Raises UsageError naming
    ``option`` before anything is written."""
    path = Path(path)
    expected = f"a file name ending in {suffix}"
    if path.suffix.lower() != suffix:
        raise UsageError(f"{option}: expected {expected}, got {str(path)!r}")
    if path.is_dir():
        raise UsageError(f"{option}: expected {expected}, got {str(path)!r}, which is a folder")
    _check_writable_under(path, option, f"{expected} in a folder it can create or write to")
    return path
