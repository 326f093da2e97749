"""Progress reporting for long batch work, and a two-stage Ctrl-C.

:class:`Progress` draws a one-line bar on a terminal (or prints one line per item when the
stream is not a terminal, e.g. under a batch scheduler), with the elapsed time and an
estimate of the time left. :class:`GracefulInterrupt` turns the first Ctrl-C into a
request to stop after the current item and the second into KeyboardInterrupt.
"""

from __future__ import annotations

import signal
import sys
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
    """Context manager: the first SIGINT sets ``requested``; the second raises.

    Work loops check ``requested`` between items and stop cleanly; a second Ctrl-C
    abandons the current item (whose results are not written, since every write is
    atomic). Only installed in the main thread; a no-op elsewhere.
    """

    def __init__(self, message: str = "finishing the current item; press Ctrl-C again to abandon it",
                 stream: TextIO | None = None):
        self.message = message
        self.stream = stream if stream is not None else sys.stderr
        self.requested = False
        self._previous = None

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        self.stream.write(f"\ninterrupt: {self.message}\n")
        self.stream.flush()

    def __enter__(self) -> "GracefulInterrupt":
        try:
            self._previous = signal.signal(signal.SIGINT, self._handler)
        except ValueError:  # not the main thread
            self._previous = None
        return self

    def __exit__(self, *exc) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
