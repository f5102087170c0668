"""The render process's heap: large blocks go back to the operating system when freed.

glibc's malloc serves a block above its mmap threshold with a mapping of its own, unmapped on free,
but it raises that threshold to the size of every mapped block freed (up to 32 MiB). A scene load
frees many large temporaries (the OBJ text, its parsed tables), so afterwards blocks of up to tens
of MiB come from the heap, where freed space interleaved with live arrays stays resident; worker
threads (texture decode, pyarrow's parse) keep their own arenas besides. What a 5 M-triangle OBJ then
holds at its peak (the BVH build) is itemised in benchmarks/RESULTS.md ("Paper-scale scenes").
Fixing the threshold (``mallopt(M_MMAP_THRESHOLD)``, which also ends the adjustment) keeps every
block of at least ``LARGE_BLOCK`` in its own mapping, so what the load frees is returned at once.

Only a render process calls :func:`return_large_blocks` (the worker's scene cache); a setting the
user made (``MALLOC_MMAP_THRESHOLD_`` or ``GLIBC_TUNABLES`` naming ``mmap_threshold``) is kept. Other
C libraries (macOS, musl) are left as they are.
"""

from __future__ import annotations

import ctypes
import os

#: glibc's ``M_MMAP_THRESHOLD`` parameter of ``mallopt`` (malloc.h)
_M_MMAP_THRESHOLD = -3
#: blocks of at least this many bytes get a mapping of their own (a 640x320 float32 RGB view is 2.4 MiB)
LARGE_BLOCK = 1 << 20


def _user_set_threshold() -> bool:
    return "MALLOC_MMAP_THRESHOLD_" in os.environ or "mmap_threshold" in os.environ.get("GLIBC_TUNABLES", "")


def return_large_blocks() -> bool:
    """Fix glibc's mmap threshold at ``LARGE_BLOCK`` for this process (see the module docstring).

    Returns whether the setting was made: False on a C library without glibc's ``mallopt`` or when
    the user's environment sets the threshold."""
    if _user_set_threshold():
        return False
    try:
        libc = ctypes.CDLL(None)
    except OSError:
        return False
    if not (hasattr(libc, "mallopt") and hasattr(libc, "gnu_get_libc_version")):   # glibc only (musl's mallopt is a no-op)
        return False
    mallopt = libc.mallopt
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return mallopt(_M_MMAP_THRESHOLD, LARGE_BLOCK) == 1
