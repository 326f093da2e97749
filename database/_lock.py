"""One writer per database: an exclusive ``flock`` on a sidecar ``<file>.lock``.

The kernel drops an flock when its process dies, however it dies (kill -9 included), so a
lock never outlives its writer. The sidecar is removed on a clean close; one left by a
killed writer is harmless and reused. Removal is race-free because a writer that locked a
file checks that the path still names the inode it locked, and retries otherwise.
"""

from __future__ import annotations

import errno
import fcntl
import os
from pathlib import Path

from ._errors import DatabaseLockedError


def lock_path(path: Path) -> Path:
    return path.with_name(path.name + ".lock")


class WriterLock:
    """An acquired writer lock on database ``path`` (``release()`` to drop it)."""

    def __init__(self, path: Path):
        self.path = lock_path(path)
        self.database = path
        self._fd: int | None = None
        for _ in range(100):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as err:
                holder = _read_holder(fd)
                os.close(fd)
                if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    who = f" (process {holder})" if holder else ""
                    raise DatabaseLockedError(
                        f"{path}: the database is open for writing by another writer{who}; "
                        f"wait for it to finish, or open with mode='r' to read "
                        f"(lock file {self.path})") from None
                raise
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
                self._fd = fd
                return
            os.close(fd)  # the previous holder removed the file we locked; lock the new one
        raise DatabaseLockedError(f"{path}: could not acquire the writer lock {self.path}")

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass
        finally:
            os.close(fd)


def _read_holder(fd: int) -> str:
    try:
        return os.pread(fd, 32, 0).decode(errors="replace").strip()
    except OSError:
        return ""
