"""Importing Mitsuba 3 and Dr.Jit with a variant, once per process (the Mitsuba renderer and the
free-space placement ray caster share it).

The variant is ``OMNIBENCH_MITSUBA_VARIANT`` when set, else ``cuda_ad_rgb`` when a CUDA device is
usable, else ``llvm_ad_rgb``; an LLVM variant first has its libLLVM checked
(:func:`omnibench.render.llvm.check_llvm`), because an LLVM that Dr.Jit cannot run aborts the
process at the first ray cast instead of raising.
"""

from __future__ import annotations

import ctypes.util
import os

from omnibench.errors import DependencyError

_MI = None  # (mitsuba, drjit) once imported with a variant


def _cuda_driver_present() -> bool:
    return ctypes.util.find_library("cuda") is not None


def import_mitsuba(variant: str | None = None):
    """Import mitsuba + drjit with ``variant`` (default: ``OMNIBENCH_MITSUBA_VARIANT``, else
    ``cuda_ad_rgb`` when a CUDA device is usable, else ``llvm_ad_rgb`` after
    :func:`omnibench.render.llvm.check_llvm`).

    Mitsuba's variant is process-wide: the first call decides it.
    """
    global _MI
    if _MI is not None:
        return _MI
    variant = variant or os.environ.get("OMNIBENCH_MITSUBA_VARIANT") or None
    if variant is None and _cuda_driver_present():
        try:
            import drjit as dr

            if dr.has_backend(dr.JitBackend.CUDA):
                variant = "cuda_ad_rgb"
        except Exception:  # a broken CUDA install falls back to the CPU variant
            variant = None
    variant = variant or "llvm_ad_rgb"
    if variant.startswith("llvm"):
        from omnibench.render.llvm import check_llvm

        check_llvm()
    try:
        import drjit as dr
        import mitsuba as mi
    except ImportError as e:
        raise DependencyError(f"the mitsuba renderer needs `pip install mitsuba==3.9.1 drjit==1.5.0` ({e})") from e
    try:
        mi.set_variant(variant)
    except Exception as e:
        raise DependencyError(f"Mitsuba variant {variant!r} is unavailable ({e}); available: {mi.variants()}") from e
    _MI = (mi, dr)
    return _MI


def host_writable(mi, dr, array_type, n: int):
    """A new uninitialised Dr.Jit array of ``n`` entries of ``array_type`` (e.g. ``mi.UInt32``) and a
    writable numpy view of its memory, so that a large table is written once, in place, instead of
    being built in numpy and copied; the view is None where numpy cannot write Dr.Jit's memory
    (GPU variants: fill a numpy array and convert it instead)."""
    arr = dr.empty(array_type, int(n))
    dr.make_opaque(arr)
    view = arr.numpy() if mi.variant().startswith("llvm") else None
    if view is None or not view.flags.writeable:
        return arr, None
    return arr, view
