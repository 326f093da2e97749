"""Helpers of the reliability tests (issue 7) that no other test folder needs.

The scenes are tests/scenes.py's, the slab and synthetic databases tests/synthetic.py's,
the records tests/builders.py's and the hand-written mesh files tests/meshfiles.py's.

:func:`snapshot` records every file and folder under a root (size, mtime, SHA-256), so a
test can prove that a refused input changed nothing on disk.
"""

from __future__ import annotations

import hashlib
from pathlib import Path


def snapshot(root: Path) -> dict:
    """Every folder and file below ``root``: ``{relative path: "dir" | (size, mtime_ns, sha256)}``."""
    out = {}
    for p in sorted(Path(root).rglob("*")):
        rel = p.relative_to(root).as_posix()
        if p.is_dir():
            out[rel + "/"] = "dir"
        else:
            st = p.stat()
            out[rel] = (st.st_size, st.st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
    return out
