"""One writer per directory: an exclusive, non-blocking `flock` on the directory itself.

Stores, training runs and evaluations each take it before they write, so a second process aimed at
the same directory is refused at once instead of interleaving its output with the first one's
(duplicated metrics rows, rollouts logged twice). The kernel releases the lock when its holder exits,
however it exits (`kill -9` included): a stale lock never blocks a rerun. Local directories only.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


class DirectoryBusy(OSError):
    """Another process holds the directory's writer lock (an OSError: callers that report I/O errors
    report this one too)."""


def lock_directory(path: str | Path, what: str) -> int:
    """Take the writer lock on the existing directory `path`; returns the fd whose closing releases
    it. `what` names the directory in the error, e.g. "run directory"."""
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise DirectoryBusy(f"{what} {path} is in use by another process (one writer at a time); "
                            f"wait for it to finish or use another directory") from None
    return fd


@contextmanager
def locked_directory(path: str | Path, what: str, enabled: bool = True) -> Iterator[None]:
    """`lock_directory` for the body of a `with` (a no-op when not `enabled`, e.g. on non-zero ranks)."""
    fd = lock_directory(path, what) if enabled else None
    try:
        yield
    finally:
        if fd is not None:
            os.close(fd)
