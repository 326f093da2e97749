"""Fault injection for the crash tests (testing only; inert unless an env variable is set).

The commit path of :class:`~ddenrich.database.ExampleDatabase` calls :func:`point` at each
of its phases. Two environment variables, read at every call, turn a point into a fault:

``DDENRICH_DB_FAULT="PHASE@N[,PHASE@N...]"``
    The process sends itself SIGKILL the N-th time (1-based, counted per process) it
    reaches PHASE. A real kill -9: no Python cleanup, no HDF5 close, no flush.
``DDENRICH_DB_FAULT_SLEEP="SECONDS"``
    Sleep this long at every point, to widen the windows a test that kills the process
    from outside at random times can hit.

Phases, in order: ``begin``, ``copied``, ``writing`` (inside an example's write, between
datasets), ``written``, ``closed``, ``repacked`` (only when the commit deleted something),
``synced``, ``replaced``; :data:`PHASES` lists them. Creating a file (``create``, the
output of a merge) passes ``closed``, ``synced`` and ``replaced`` only.
"""

from __future__ import annotations

import os
import signal
import time

PHASES = ("begin", "copied", "writing", "written", "closed", "repacked", "synced", "replaced")
_counts: dict[str, int] = {}


def point(phase: str) -> None:
    """Mark that the commit path reached ``phase`` (may sleep or kill this process)."""
    spec = os.environ.get("DDENRICH_DB_FAULT")
    delay = os.environ.get("DDENRICH_DB_FAULT_SLEEP")
    if not spec and not delay:
        return
    if delay:
        time.sleep(float(delay))
    if spec:
        _counts[phase] = _counts.get(phase, 0) + 1
        for item in spec.split(","):
            name, _, n = item.strip().partition("@")
            if name == phase and _counts[phase] == int(n or 1):
                os.kill(os.getpid(), signal.SIGKILL)
                time.sleep(10)  # never reached: SIGKILL is not deliverable late
