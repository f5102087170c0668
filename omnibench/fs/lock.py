"""An advisory lock on an output folder (``fcntl.flock``), so two runs never write one folder at once.

The lock file ``<folder>/.omnibench.lock`` stays in place (removing it would race with a waiting
run); the kernel releases the lock when the holder exits, however it exits, ``kill -9`` included.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
from pathlib import Path
from typing import Iterator

from omnibench.errors import FileOperationError, InputError

LOCK_NAME = ".omnibench.lock"


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike, what: str = "render") -> Iterator[Path]:
    """Hold an exclusive lock on ``folder`` for the block; refuse at once when another process holds it."""
    path = Path(folder) / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as e:
        raise FileOperationError(path, "create lock file", e) from e
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                holder = ""
                try:
                    holder = os.pread(fd, 64, 0).decode(errors="replace").strip()
                except OSError:
                    pass
                raise InputError(f"{folder} is in use by another omnibench {what}"
                                 + (f" (process {holder})" if holder else "")
                                 + "; wait for it to finish or choose another --out") from None
            raise FileOperationError(path, "lock", e) from e
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, str(os.getpid()).encode(), 0)
        except OSError:
            pass  # the pid is only informative
        yield path
    finally:
        os.close(fd)  # closing releases the flock


__all__ = ["LOCK_NAME", "folder_lock"]
