"""Load another revision's ddenrich.descriptors / runtime / database next to the current ones.

    ns = load_revision("HEAD~1")      # ns.descriptors, ns.runtime, ns.database, ns.rev
    ns.descriptors.deformation_descriptor(...)

For benchmarks that print "previous vs now" in the same run (same machine, same load):
``git archive REV runtime descriptors database`` is unpacked into a temporary folder as a
package ``ddrev_<sha>`` whose internal ``ddenrich.<subpackage>`` imports are rewritten to it,
so both versions live in one interpreter. Numpy and h5py are shared.
"""

from __future__ import annotations

import importlib
import io
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path
from types import SimpleNamespace

ROOT = Path(__file__).resolve().parents[1]
_SUBPACKAGES = ("runtime", "descriptors", "database")


def load_revision(rev: str, root: Path = ROOT) -> SimpleNamespace:
    """Import ``rev``'s runtime, descriptors and database subpackages under a private name."""
    sha = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=10", rev], check=True,
                         capture_output=True, text=True).stdout.strip()
    name = f"ddrev_{sha}"
    if name not in sys.modules:
        data = subprocess.run(["git", "-C", str(root), "archive", "--format=tar", sha, *_SUBPACKAGES],
                              check=True, capture_output=True).stdout
        base = Path(tempfile.mkdtemp(prefix="ddenrich-rev-"))
        package = base / name
        package.mkdir()
        with tarfile.open(fileobj=io.BytesIO(data)) as tar:
            tar.extractall(package, filter="data")
        (package / "__init__.py").write_text(f'"""ddenrich at {sha} (benchmarks/_revision.py)."""\n')
        for path in package.rglob("*.py"):
            text = path.read_text()
            for sub in _SUBPACKAGES:
                text = text.replace(f"ddenrich.{sub}", f"{name}.{sub}")
            path.write_text(text)
        sys.path.insert(0, str(base))
    return SimpleNamespace(rev=sha, **{sub: importlib.import_module(f"{name}.{sub}") for sub in _SUBPACKAGES})
