"""Content fingerprints of input files, so a resumed run notices that an input changed.

A fingerprint is ``{"bytes", "mtime_ns", "sha256"}``. Hashing is the expensive part, so the sha256 of
a previous fingerprint is reused while the file's size and mtime are unchanged; a changed size or
mtime re-hashes, and only a changed sha256 counts as a change (a ``touch`` or a copy is not one).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Mapping

from omnibench.errors import FileOperationError

Fingerprint = dict  # {"bytes": int, "mtime_ns": int, "sha256": str}


def sha256_file(path, chunk: int = 1 << 22) -> str:
    """Hex sha256 of a file's bytes (checkpoints, weights, shards), read in ``chunk``-byte pieces."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def fingerprint_file(path: str | os.PathLike, previous: Mapping | None = None) -> Fingerprint:
    """The fingerprint of ``path``; ``previous`` (an earlier fingerprint) supplies the hash while the
    size and mtime still match."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError as e:
        raise FileOperationError(p, "read", e) from e
    if previous and previous.get("bytes") == st.st_size and previous.get("mtime_ns") == st.st_mtime_ns \
            and previous.get("sha256"):
        digest = previous["sha256"]
    else:
        try:
            digest = sha256_file(p)
        except OSError as e:
            raise FileOperationError(p, "read", e) from e
    return {"bytes": int(st.st_size), "mtime_ns": int(st.st_mtime_ns), "sha256": digest}


def fingerprint_files(files: Mapping[str, str | os.PathLike],
                      previous: Mapping[str, Mapping] | None = None) -> dict[str, Fingerprint]:
    """Fingerprints of ``files`` (label → path), reusing hashes from ``previous`` (label → fingerprint)."""
    previous = previous or {}
    return {label: fingerprint_file(path, previous.get(label)) for label, path in sorted(files.items())}


def changed_files(old: Mapping[str, Mapping], new: Mapping[str, Mapping]) -> list[str]:
    """Human-readable differences between two fingerprint maps: changed, added and removed labels."""
    out = []
    for label in sorted(set(old) | set(new)):
        a, b = old.get(label), new.get(label)
        if a is None:
            out.append(f"{label} is new")
        elif b is None:
            out.append(f"{label} is gone")
        elif a.get("sha256") != b.get("sha256"):
            out.append(f"{label} changed (sha256 {str(a.get('sha256'))[:12]}... -> {str(b.get('sha256'))[:12]}..., "
                       f"{a.get('bytes')} -> {b.get('bytes')} B)")
    return out


def summarize_changes(changes: list[str], limit: int = 3) -> str:
    """The first ``limit`` changes joined, with a count of the rest."""
    text = "; ".join(changes[:limit])
    if len(changes) > limit:
        text += f"; and {len(changes) - limit} more"
    return text


__all__ = ["changed_files", "fingerprint_file", "fingerprint_files", "summarize_changes"]
