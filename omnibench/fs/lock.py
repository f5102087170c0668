"""Advisory locks (``fcntl.flock``): one on an output folder, so two runs never write one folder at
once, and one beside a shared file, so concurrent read-modify-writes of it (leaderboard appends)
happen one after another.

A lock file stays in place (removing it would race with a waiting process); the kernel releases the
lock when the holder exits, however it exits, ``kill -9`` included. The lock file holds the holder's
pid and nothing else, so it is opened without following a symbolic link and refused unless it is a
regular file with one link whose content is empty or a pid: planting a link (or a hard link) to
another file there makes omnibench stop with an error instead of writing into that file.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import re
import stat
import time
from pathlib import Path
from typing import Iterator

from omnibench.errors import FileOperationError, InputError

LOCK_NAME = ".omnibench.lock"

# a pid and a newline at most; anything longer is not a lock file omnibench wrote
_MAX_LOCK_BYTES = 32
_PID_RE = re.compile(rb"\s*[0-9]*\s*")


def _open_lock_file(path: Path) -> int:
    """A descriptor of lock file ``path`` (created if missing), refused unless it is omnibench's own:
    not a symbolic link, a regular file with one link, holding nothing but a pid."""
    flags = os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags, 0o644)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise InputError(f"{path}: is a symbolic link, not omnibench's lock file; remove it "
                             f"(omnibench never writes through a link there)") from None
        raise FileOperationError(path, "create lock file", e) from e
    try:
        st = os.fstat(fd)
        problem = ""
        if not stat.S_ISREG(st.st_mode):
            problem = "is not a regular file"
        elif st.st_nlink != 1:
            problem = f"has {st.st_nlink} hard links (another file's name)"
        elif st.st_size > _MAX_LOCK_BYTES or not _PID_RE.fullmatch(os.pread(fd, _MAX_LOCK_BYTES + 1, 0)):
            problem = "holds something other than a process id"
        if problem:
            raise InputError(f"{path}: {problem}, so it is not omnibench's lock file; move it away and re-run")
    except BaseException:
        os.close(fd)
        raise
    return fd


def _holder(fd: int) -> str:
    try:
        return os.pread(fd, _MAX_LOCK_BYTES, 0).decode(errors="replace").strip()
    except OSError:
        return ""


def _write_pid(fd: int) -> None:
    try:
        os.ftruncate(fd, 0)  # safe: _open_lock_file proved this is omnibench's own pid file
        os.pwrite(fd, str(os.getpid()).encode(), 0)
    except OSError:
        pass  # the pid is only informative


def _try_lock(fd: int, path: Path) -> bool:
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except OSError as e:
        if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            return False
        raise FileOperationError(path, "lock", e) from e


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike, what: str = "render") -> Iterator[Path]:
    """Hold an exclusive lock on ``folder`` (``folder/.omnibench.lock``) for the block; refuse at once
    when another process holds it."""
    path = Path(folder) / LOCK_NAME
    fd = _open_lock_file(path)
    try:
        if not _try_lock(fd, path):
            holder = _holder(fd)
            raise InputError(f"{folder} is in use by another omnibench {what}"
                             + (f" (process {holder})" if holder else "")
                             + "; wait for it to finish or choose another --out")
        _write_pid(fd)
        yield path
    finally:
        os.close(fd)  # closing releases the flock


def sidecar_lock_path(path: str | os.PathLike) -> Path:
    """The lock file of shared file ``path``: ``.<name>.omnibench.lock`` beside it. A sidecar, not the
    file itself, because the file is replaced by an atomic rename (a lock on the old inode would not
    exclude a process that opened the new one)."""
    p = Path(path)
    return p.with_name(f".{p.name}{LOCK_NAME}")


@contextlib.contextmanager
def file_lock(path: str | os.PathLike, timeout_s: float = 120.0) -> Iterator[Path]:
    """Hold an exclusive lock for a read-modify-write of ``path`` (its :func:`sidecar_lock_path`),
    waiting while other processes hold it; an InputError after ``timeout_s`` seconds of waiting."""
    lock = sidecar_lock_path(path)
    fd = _open_lock_file(lock)
    try:
        deadline = time.monotonic() + timeout_s
        delay = 0.005
        while not _try_lock(fd, lock):
            if time.monotonic() > deadline:
                holder = _holder(fd)
                raise InputError(f"{path} is locked by another process" + (f" ({holder})" if holder else "")
                                 + f" for more than {timeout_s:g} s (lock file {lock}); re-run when it is done")
            time.sleep(delay)
            delay = min(delay * 2, 0.1)
        _write_pid(fd)
        yield lock
    finally:
        os.close(fd)


__all__ = ["LOCK_NAME", "file_lock", "folder_lock", "sidecar_lock_path"]
