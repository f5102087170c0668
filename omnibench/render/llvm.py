"""Find the libLLVM that Dr.Jit's LLVM backend would load, and refuse versions that abort it.

Dr.Jit 1.5 (the Mitsuba ``llvm_*`` variants) loads libLLVM at the first JIT use. With LLVM 14/15/16
(what a fresh Debian 12 machine has) the process *aborts* at the first ray cast
(``LLVM ERROR: Cannot select: ... fminimum``) -- no Python exception. :func:`check_llvm` repeats
Dr.Jit's search (drjit-core ``jitc_find_library``, see docs/rendering.md) *before* Mitsuba is
imported and raises :class:`~omnibench.errors.DependencyError` naming the fix instead.

Search order (as Dr.Jit):
1. ``DRJIT_LIBLLVM_PATH`` if set: exactly that file (missing file -> error).
2. ``libLLVM.so`` on the dynamic loader's path (``LD_LIBRARY_PATH``, then the system library dirs).
3. The highest-versioned ``/usr/lib/{x86_64,aarch64}-linux-gnu/libLLVM*.so.*`` (and ``/usr/lib/wsl/lib``),
   real files preferred over symlinks of the same version.
A library's version comes from its file name (``libLLVM-15.so.1``, ``libLLVM.so.19.1``, also after
resolving symlinks); when the name carries none, the library is asked through the LLVM C API
(``LLVMGetVersion``, which exists from LLVM 16 on, so its absence means "too old").
"""

from __future__ import annotations

import ctypes
import glob as _glob
import os
import re
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

from omnibench.errors import DependencyError

#: Oldest LLVM major version that Dr.Jit 1.5 runs with (16 and older abort, 19 is tested).
MIN_LLVM_MAJOR = 17

DEFAULT_GLOB_PATTERNS = (
    "/usr/lib/x86_64-linux-gnu/libLLVM*.so.*",
    "/usr/lib/aarch64-linux-gnu/libLLVM*.so.*",
    "/usr/lib/wsl/lib/libLLVM*.so.*",
)

DEFAULT_LIB_DIRS = (
    "/lib/x86_64-linux-gnu", "/usr/lib/x86_64-linux-gnu",
    "/lib/aarch64-linux-gnu", "/usr/lib/aarch64-linux-gnu",
    "/lib64", "/usr/lib64", "/lib", "/usr/lib", "/usr/local/lib",
)

FIX = ("install a newer LLVM (Debian/Ubuntu: `apt-get install libllvm19`) or point "
       "DRJIT_LIBLLVM_PATH at a libLLVM.so of version >= {min} (e.g. "
       "DRJIT_LIBLLVM_PATH=/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1); or use --renderer pyrender")

_VERSION_RE = re.compile(r"libLLVM(?:-(\d+(?:\.\d+)*))?\.so(?:\.(\d+(?:\.\d+)*))?$")


@dataclass(frozen=True)
class LLVMLibrary:
    """The library Dr.Jit would load: its path, how it was found, its version (major, minor, patch)."""

    path: str
    source: str
    version: tuple[int, ...] | None


def version_from_name(path: str) -> tuple[int, ...] | None:
    """Version encoded in a libLLVM file name, e.g. ``libLLVM-15.so.1`` -> (15,), ``libLLVM.so.19.1``
    -> (19, 1); None when the name carries none (``libLLVM.so``). Symlinks are resolved first
    when the link name itself has no version."""
    for name in (os.path.basename(path), os.path.basename(os.path.realpath(path))):
        m = _VERSION_RE.search(name)
        if not m:
            continue
        if m.group(1):          # libLLVM-15.so.1, libLLVM-14.0.6.so.1: the dash part is the version
            return tuple(int(x) for x in m.group(1).split("."))
        if m.group(2):          # libLLVM.so.19.1: the suffix is the version
            return tuple(int(x) for x in m.group(2).split("."))
    return None


def version_from_library(path: str) -> tuple[int, ...] | None:
    """Ask the library itself (``LLVMGetVersion``, LLVM >= 16). Returns (major, minor, patch),
    ``(0,)`` for a loadable LLVM without that symbol (older than 16), None if it cannot be loaded."""
    try:
        lib = ctypes.CDLL(path)
    except OSError:
        return None
    fn = getattr(lib, "LLVMGetVersion", None)
    if fn is None:
        return (0,)
    a, b, c = ctypes.c_uint(), ctypes.c_uint(), ctypes.c_uint()
    fn(ctypes.byref(a), ctypes.byref(b), ctypes.byref(c))
    return (a.value, b.value, c.value)


def _sort_key(path: str, is_link: Callable[[str], bool]):
    v = version_from_name(path) or (-1,)
    return (v, 0 if is_link(path) else 1)


def find_libllvm(env: Mapping[str, str] | None = None,
                 lib_dirs: Sequence[str] = DEFAULT_LIB_DIRS,
                 glob_patterns: Sequence[str] = DEFAULT_GLOB_PATTERNS,
                 glob: Callable[[str], list[str]] = _glob.glob,
                 exists: Callable[[str], bool] = os.path.exists,
                 is_link: Callable[[str], bool] = os.path.islink) -> LLVMLibrary | None:
    """Locate the libLLVM Dr.Jit would pick (order in the module docstring); None when none exists.

    The keyword arguments exist so tests can point the search at a fake library directory.
    """
    env = os.environ if env is None else env
    forced = env.get("DRJIT_LIBLLVM_PATH")
    if forced:
        if not exists(forced):
            raise DependencyError(
                f"DRJIT_LIBLLVM_PATH={forced} does not exist; Dr.Jit's LLVM backend (Mitsuba llvm_ad_rgb) "
                f"cannot start. Fix: {FIX.format(min=MIN_LLVM_MAJOR)}")
        return LLVMLibrary(forced, "DRJIT_LIBLLVM_PATH", version_from_name(forced))
    dirs = [d for d in env.get("LD_LIBRARY_PATH", "").split(":") if d] + list(lib_dirs)
    for d in dirs:
        p = os.path.join(d, "libLLVM.so")
        if exists(p):
            return LLVMLibrary(p, "libLLVM.so on the loader path", version_from_name(p))
    candidates: list[str] = []
    for pattern in glob_patterns:
        candidates.extend(glob(pattern))
    if not candidates:
        return None
    best = max(candidates, key=lambda p: _sort_key(p, is_link))
    return LLVMLibrary(best, "highest " + os.path.dirname(best) + "/libLLVM*.so.*", version_from_name(best))


def check_llvm(env: Mapping[str, str] | None = None, probe: bool = True, **search) -> LLVMLibrary:
    """Raise DependencyError unless the libLLVM Dr.Jit would load is version >= MIN_LLVM_MAJOR.

    Call this before importing mitsuba/drjit for an ``llvm_*`` variant. ``probe`` allows loading the
    library through ctypes when its file name carries no version. ``search`` is passed to
    :func:`find_libllvm` (tests use it for a fake library directory). Returns what was found.
    """
    lib = find_libllvm(env=env, **search)
    fix = FIX.format(min=MIN_LLVM_MAJOR)
    if lib is None:
        raise DependencyError(
            "no libLLVM found (DRJIT_LIBLLVM_PATH unset, no libLLVM.so on the loader path, nothing matching "
            f"{', '.join(search.get('glob_patterns', DEFAULT_GLOB_PATTERNS))}); Mitsuba's CPU variant "
            f"llvm_ad_rgb needs LLVM >= {MIN_LLVM_MAJOR}. Fix: {fix}")
    version = lib.version
    if version is None and probe:
        version = version_from_library(lib.path)
    if version is None:
        raise DependencyError(
            f"cannot tell the version of {lib.path} (found via {lib.source}); Mitsuba's llvm_ad_rgb needs "
            f"LLVM >= {MIN_LLVM_MAJOR} and aborts the process with older ones. Fix: {fix}")
    if version[0] < MIN_LLVM_MAJOR:
        shown = ".".join(map(str, version)) if version != (0,) else "< 16 (no LLVMGetVersion)"
        raise DependencyError(
            f"Dr.Jit would load {lib.path} (found via {lib.source}), LLVM {shown}; Mitsuba's llvm_ad_rgb "
            f"needs LLVM >= {MIN_LLVM_MAJOR} (older versions abort the process at the first ray cast). "
            f"Fix: {fix}")
    return LLVMLibrary(lib.path, lib.source, version)
