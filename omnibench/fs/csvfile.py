"""Reading the CSV files omnibench writes (leaderboards, per_group.csv) without a traceback: the file
must be a regular file (a FIFO or device would block or never end), and what the ``csv`` module
refuses — a cell over its field size limit (131,072 characters), a NUL byte, a broken quote — or a
file that is not UTF-8 text becomes one InputError naming the file and the line.
"""

from __future__ import annotations

import contextlib
import csv
import os
import stat
from pathlib import Path
from typing import IO, Iterator

from omnibench.errors import FileOperationError, InputError


def open_csv(path: str | os.PathLike) -> IO[str]:
    """``path`` opened for reading as UTF-8 text (``newline=""`` as the csv module wants); refused
    unless it is a regular file."""
    path = Path(path)
    try:
        st = os.stat(path)
    except OSError as e:
        raise FileOperationError(path, "read", e) from e
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{path}: not a regular file")
    try:
        return open(path, newline="", encoding="utf-8")
    except OSError as e:
        raise FileOperationError(path, "read", e) from e


@contextlib.contextmanager
def csv_errors(path: str | os.PathLike, reader=None, what: str = "CSV file") -> Iterator[None]:
    """Turn the csv module's and the decoder's errors inside the block into an InputError naming
    ``path`` (and ``reader``'s line, when given) and ``what`` the file should have been."""
    try:
        yield
    except csv.Error as e:
        # line_num counts the lines of the records read whole: the failing record starts on the next
        line = f", line {reader.line_num + 1}" if reader is not None else ""
        raise InputError(f"{path}{line}: not a readable {what} ({e})") from None
    except UnicodeDecodeError as e:
        raise InputError(f"{path}: not a UTF-8 text {what} ({e.reason} at byte {e.start})") from None


__all__ = ["csv_errors", "open_csv"]
