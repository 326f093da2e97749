"""Progress reporting for long batch work, and a two-stage Ctrl-C.

:class:`Progress` draws a one-line bar on a terminal (or prints one line per item when the
stream is not a terminal, e.g. under a batch scheduler), with the elapsed time and an
estimate of the time left. :class:`GracefulInterrupt` turns the first Ctrl-C into a
request to stop after the current item and the second into KeyboardInterrupt (with an
optional watchdog that makes the abandon certain).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from typing import TextIO

__all__ = ["Progress", "GracefulInterrupt", "format_seconds"]


def format_seconds(seconds: float) -> str:
    """'1h02m', '3m05s' or '12.3s'."""
    if seconds != seconds or seconds < 0:  # NaN or negative: unknown
        return "?"
    if seconds < 60:
        return f"{seconds:.1f}s"
    m, s = divmod(int(round(seconds)), 60)
    if m < 60:
        return f"{m}m{s:02d}s"
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m"


class Progress:
    """A progress bar over ``total`` items.

    ``step(label)`` marks one more item done. ``enabled=False`` silences it (other MPI
    ranks). The rate excludes items that were skipped (already done), so the estimate
    is about the work still to do.
    """

    def __init__(self, total: int, what: str = "items", *, stream: TextIO | None = None,
                 enabled: bool = True, width: int = 28):
        self.total = max(int(total), 0)
        self.what = what
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.width = width
        self.done = 0
        self.worked = 0
        self.start = time.perf_counter()
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def step(self, label: str = "", *, skipped: bool = False, count: int = 1) -> None:
        self.done += count
        if not skipped:
            self.worked += count
        self._draw(label)

    def note(self, text: str) -> None:
        """A message on its own line that does not break the bar."""
        if not self.enabled:
            return
        if self._tty:
            self.stream.write("\r\033[K")
        self.stream.write(text + "\n")
        self.stream.flush()
        if self._tty:
            self._draw("")

    def _draw(self, label: str) -> None:
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.start
        left = self.total - self.done
        eta = elapsed / self.worked * left if self.worked else float("nan")
        frac = self.done / self.total if self.total else 1.0
        filled = int(round(frac * self.width))
        bar = "#" * filled + "." * (self.width - filled)
        text = (f"[{bar}] {self.done}/{self.total} {self.what}  "
                f"{format_seconds(elapsed)} elapsed, {format_seconds(eta) if left else '0s'} left")
        if label:
            text += f"  {label}"
        if self._tty:
            self.stream.write("\r\033[K" + text)
            if self.done >= self.total:
                self.stream.write("\n")
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


class GracefulInterrupt:
    """Context manager: the first SIGINT (or SIGTERM) sets ``requested``; the second abandons the item.

    Work loops check ``requested`` between items and stop cleanly. The second Ctrl-C sets
    ``abandoned`` and raises KeyboardInterrupt; the loop must also check ``abandoned`` before
    it saves an item, because a C library that calls back into Python can swallow the
    exception (PETSc's SNES turns an exception in a residual callback into a failed solve,
    and the solver then carries on with a smaller step). With ``grace`` seconds, a
    watchdog makes the abandon certain: if the block is still running ``grace`` s after the
    second Ctrl-C (the exception was swallowed, or a long C call such as a sparse
    factorisation has not returned), the process exits at once with status 130. That is
    safe only where every write is atomic (the example database's are; see
    docs/DATABASE.md): nothing committed is lost, the item in flight is not written.
    Only installed in the main thread; a no-op elsewhere.
    """

    def __init__(self, message: str = "finishing the current item; press Ctrl-C again to abandon it",
                 stream: TextIO | None = None, *, grace: float | None = None,
                 abandon_message: str = "abandoned the current item; finished work is saved. "
                                        "Rerun the same command to resume."):
        self.message = message
        self.abandon_message = abandon_message
        self.stream = stream if stream is not None else sys.stderr
        self.grace = grace
        self.requested = False
        self.abandoned = False
        self._previous = None
        self._inside = False
        self._watchdog: threading.Timer | None = None

    def _handler(self, signum, frame):
        if self.requested:
            if not self.abandoned:
                self.abandoned = True
                if self.grace is not None:
                    self._watchdog = threading.Timer(self.grace, self._hard_exit)
                    self._watchdog.daemon = True
                    self._watchdog.start()
            raise KeyboardInterrupt
        self.requested = True
        self.stream.write(f"\ninterrupt: {self.message}\n")
        self.stream.flush()

    def _hard_exit(self) -> None:
        if not self._inside:
            return
        text = f"\ninterrupt: {self.abandon_message}\n"
        try:  # os.write, not the stream: the main thread may hold the stream's lock
            os.write(self.stream.fileno(), text.encode())
        except (AttributeError, OSError, ValueError):
            pass
        finally:
            os._exit(130)

    #: Handled like Ctrl-C: SIGTERM is what batch schedulers (SLURM, PBS) and `kill` send first.
    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __enter__(self) -> "GracefulInterrupt":
        self._previous = {}
        try:
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handler)
        except ValueError:  # not the main thread
            self._previous = {}
        self._inside = True
        return self

    def __exit__(self, *exc) -> None:
        self._inside = False
        if self._watchdog is not None:
            self._watchdog.cancel()
        for sig, previous in (self._previous or {}).items():
            signal.signal(sig, previous)
