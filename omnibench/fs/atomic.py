"""Atomic file writes: every file omnibench writes goes through here.

A write goes to a temp file in the destination's own folder (same file system, so the final
``os.replace`` is atomic), is fsynced, then renamed over the destination and the folder fsynced. On
any error, interruption included, the temp file is removed and the destination is untouched; OS
errors become :class:`omnibench.errors.FileOperationError` naming the path and the operation.

Temp names are ``.<final name>.omnibench-<pid>-<8 hex>.tmp``: hidden, never ending in ``.parquet``
or any other extension a reader globs for, and recognisable (:func:`is_temp_name`), so clean-up
(:func:`clear_temps`) deletes omnibench's own leftovers and nothing else.
"""

from __future__ import annotations

import contextlib
import os
import re
import uuid
from pathlib import Path
from typing import IO, Iterator

from omnibench.errors import FileOperationError

TEMP_SUFFIX = ".tmp"
TEMP_TAG = "omnibench"
# ``.<name>.omnibench-<pid>-<hex8>.tmp``; the untagged ``.<name>.<pid>-<hex8>.tmp`` is recognised too:
# such temps exist on disk (docs/design.md §4).
_TEMP_RE = re.compile(r"^\.(?P<final>.+)\.(?:omnibench-)?(?P<pid>[0-9]+)-[0-9a-f]{8}\.tmp$")

#: Environment variable naming a fault-injection point for the tests (see :func:`fault_point`).
FAULT_ENV = "OMNIBENCH_FAULT"


def temp_path_for(final: str | os.PathLike) -> Path:
    """A unique temp name beside ``final`` (same folder, so the rename is atomic)."""
    final = Path(final)
    return final.with_name(f".{final.name}.{TEMP_TAG}-{os.getpid()}-{uuid.uuid4().hex[:8]}{TEMP_SUFFIX}")


def is_temp_name(name: str) -> bool:
    """True for a temp file name this module makes."""
    return _TEMP_RE.match(name) is not None


def _unlink_quiet(path: Path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def fsync_dir(path: str | os.PathLike) -> None:
    """Make a rename inside ``path`` durable (best effort: some file systems refuse directory fsync)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def _temp_removed_on_error(tmp: Path, final: Path):
    """Remove ``tmp`` if the block fails in any way (Ctrl-C included); an OS error becomes a
    :class:`FileOperationError` naming ``final`` and the write."""
    try:
        yield
    except OSError as e:
        _unlink_quiet(tmp)
        raise FileOperationError(final, "write", e) from e
    except BaseException:
        _unlink_quiet(tmp)
        raise


def write_temp(final: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to a fresh fsynced temp file beside ``final``; returns its path (commit it with
    :func:`commit_temp`). Nothing is left behind on error."""
    final = Path(final)
    tmp = temp_path_for(final)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except OSError as e:
        raise FileOperationError(final, "write", e) from e
    with _temp_removed_on_error(tmp, final):
        try:
            view = memoryview(data)
            while view:
                n = os.write(fd, view)
                view = view[n:]
            os.fsync(fd)
        finally:
            os.close(fd)
    return tmp


def commit_temp(tmp: str | os.PathLike, final: str | os.PathLike) -> None:
    """Atomically move a finished temp file to ``final``; the temp is removed if that fails."""
    tmp, final = Path(tmp), Path(final)
    with _temp_removed_on_error(tmp, final):
        os.replace(tmp, final)
    fsync_dir(final.parent)


def atomic_write_bytes(final: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``final`` so that ``final`` is either its old self (or absent) or complete."""
    final = Path(final)
    commit_temp(write_temp(final, data), final)
    return final


def atomic_write_text(final: str | os.PathLike, text: str, encoding: str = "utf-8") -> Path:
    """:func:`atomic_write_bytes` of ``text`` encoded with ``encoding``."""
    return atomic_write_bytes(final, text.encode(encoding))


@contextlib.contextmanager
def atomic_path(final: str | os.PathLike) -> Iterator[Path]:
    """A temp path for a library that writes files by name (safetensors, torch.save): the block writes
    it, then it is fsynced and renamed to ``final``. On any error the temp is removed."""
    final = Path(final)
    tmp = temp_path_for(final)
    try:
        yield tmp
        _fsync_file(tmp)
    except OSError as e:
        _unlink_quiet(tmp)
        raise FileOperationError(final, "write", e) from e
    except BaseException:
        _unlink_quiet(tmp)
        raise
    commit_temp(tmp, final)


@contextlib.contextmanager
def atomic_open(final: str | os.PathLike, mode: str = "w", **kwargs) -> Iterator[IO]:
    """``open`` for writing ``final`` atomically: the block writes the returned file object (text mode
    by default; ``newline=``/``encoding=`` pass through), which is fsynced and renamed on success."""
    if "r" in mode or "a" in mode or "+" in mode:
        raise ValueError(f"atomic_open writes a new file; mode {mode!r} is not supported")
    with atomic_path(final) as tmp:
        try:
            f = open(tmp, mode, **kwargs)
        except OSError as e:
            raise FileOperationError(final, "write", e) from e
        with f:
            yield f
            f.flush()
            os.fsync(f.fileno())


def clear_temps(directory: str | os.PathLike) -> list[str]:
    """Delete the temp files this module made in ``directory`` (other files, whatever their name, are
    never touched); returns the names removed. The caller decides whether the folder is omnibench's."""
    directory = Path(directory)
    removed = []
    try:
        entries = sorted(directory.iterdir()) if directory.is_dir() else []
    except OSError:
        return removed
    for p in entries:
        if is_temp_name(p.name) and p.is_file() and not p.is_symlink():
            try:
                p.unlink()
            except FileNotFoundError:
                continue
            removed.append(p.name)
    return removed


def fault_point(name: str) -> None:
    """Test hook: when ``$OMNIBENCH_FAULT`` is ``pause:<name>``, stop here (sleep) so a test can kill the
    process at exactly this point; ``exit:<name>`` ends the process at once (``os._exit(97)``);
    ``delay:<name>`` sleeps 0.5 s each time (so a test can kill a run that is still mid-way however
    fast the machine renders)."""
    spec = os.environ.get(FAULT_ENV)
    if not spec:
        return
    action, _, where = spec.partition(":")
    if where != name:
        return
    if action == "exit":
        os._exit(97)
    if action == "delay":
        import time

        time.sleep(0.5)
        return
    if action == "pause":
        import time

        marker = os.environ.get(FAULT_ENV + "_MARKER")
        if marker:
            Path(marker).write_text(str(os.getpid()))
        while True:
            time.sleep(0.05)
