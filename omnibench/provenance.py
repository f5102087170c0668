"""Versions, git commit and machine facts recorded with every manifest, result row and timing.

torch is imported inside the functions that ask it (the timed device, its threads, CUDA versions)."""

from __future__ import annotations

import datetime as _dt
import functools
import importlib.metadata
import os
import platform
import subprocess
from pathlib import Path

import omnibench

_TRACKED = ("numpy", "torch", "mitsuba", "drjit", "trimesh", "pyarrow", "openexr", "deflate",
            "opencv-python-headless", "pyrender", "onnx", "onnxruntime", "ray")


def package_version(name: str) -> str | None:
    """Installed version of distribution ``name``, or None."""
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def dependency_versions(names=_TRACKED) -> dict[str, str]:
    """Versions of the dependencies that change results, for manifests and result rows."""
    out = {"omnibench": omnibench.__version__, "python": platform.python_version()}
    for n in names:
        v = package_version(n)
        if v is not None:
            out[n] = v
    return out


@functools.lru_cache(maxsize=1)
def git_commit() -> str:
    """Commit of the omnibench checkout in use ('' when not a git checkout); '+dirty' if modified."""
    root = Path(omnibench.__file__).resolve().parent.parent
    try:
        sha = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=5).stdout.strip()
        if not sha:
            return ""
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return ""


def utc_now() -> str:
    """Current UTC time, ISO 8601, seconds precision."""
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()


def machine_info() -> dict[str, object]:
    """CPU / OS facts of this machine (the GPU a timing used: :func:`device_facts`)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "os": platform.platform(), "machine": platform.machine()}


def device_facts(device: str) -> dict[str, str]:
    """``{"device": name, "driver": version}`` of the device a timing used (``cpu`` or ``cuda[:i]``).

    CPU: the CPU model and core count (:func:`machine_info`), driver empty. CUDA: the GPU name and
    the NVIDIA driver version (from ``nvidia-smi``; falling back to the CUDA driver API version
    torch reports).
    """
    if not device.startswith("cuda"):
        info = machine_info()
        return {"device": f"cpu: {info['cpu']} ({info['cores']} cores)", "driver": ""}
    import torch

    index = torch.device(device).index or 0
    name = torch.cuda.get_device_name(index)
    driver = ""
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=driver_version", "--format=csv,noheader", f"-i={index}"],
                             capture_output=True, text=True, timeout=10)
        driver = out.stdout.strip().splitlines()[0] if out.returncode == 0 and out.stdout.strip() else ""
    except (OSError, subprocess.SubprocessError, IndexError):
        driver = ""
    if not driver:
        try:
            v = int(torch._C._cuda_getDriverVersion())  # e.g. 12040 -> CUDA driver API 12.4
            driver = f"cuda-driver-api {v // 1000}.{(v % 1000) // 10}"
        except Exception:  # noqa: BLE001 - a private API; absence only loses a label
            driver = ""
    return {"device": name, "driver": driver}


#: the distributions whose versions change timings (with omnibench and python, see timing_versions)
_TIMING_TRACKED = ("numpy", "torch", "onnx", "onnxruntime", "onnxruntime-gpu", "opencv-python-headless")


def timing_versions(extra=()) -> dict[str, str]:
    """Versions that change timings, for timing rows: :func:`dependency_versions` of omnibench,
    python, numpy, torch, onnx, onnxruntime(-gpu), OpenCV and the ``extra`` distributions, plus
    TensorRT, CUDA and cuDNN where installed."""
    out = dependency_versions(_TIMING_TRACKED + tuple(extra))
    for trt_dist in ("tensorrt", "tensorrt-cu12", "tensorrt_cu12"):
        v = package_version(trt_dist)
        if v:
            out["tensorrt"] = v
            break
    try:
        import torch

        if torch.version.cuda:
            out["cuda"] = str(torch.version.cuda)
            if torch.backends.cudnn.is_available():
                out["cudnn"] = str(torch.backends.cudnn.version())
    except ImportError:
        pass
    return out


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def cpu_threads() -> int:
    """Intra-op threads torch uses in this process (the count recorded with CPU timings); the
    usable CPUs where torch is not installed."""
    try:
        import torch

        return int(torch.get_num_threads())
    except ImportError:
        return usable_cpus()


#: CPU flags (``/proc/cpuinfo`` spelling) that select different code in numpy, OpenBLAS, Dr.Jit's
#: LLVM backend or Embree, so they explain where two machines' renders can differ
_ISA_FLAGS = ("sse4_2", "avx", "f16c", "fma", "avx2", "avx512f", "avx512dq", "avx512cd", "avx512bw", "avx512vl",
              "avx512_vnni", "avx512_bf16", "avx512_fp16", "amx_tile")


def _cpu_flags() -> list[str]:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    have = set(line.split(":", 1)[1].split())
                    return [x for x in _ISA_FLAGS if x in have]
    except OSError:
        pass
    return []


def _numpy_simd() -> list[str]:
    """numpy's baseline plus the dispatch targets it enabled on this CPU (e.g. X86_V3 = AVX2 + FMA)."""
    try:
        from numpy._core._multiarray_umath import __cpu_baseline__, __cpu_dispatch__, __cpu_features__
    except ImportError:
        return []
    return list(__cpu_baseline__) + [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]


def _openblas_core() -> str | None:
    """The OpenBLAS kernel family numpy's BLAS picked for this CPU (OpenBLAS ``DYNAMIC_ARCH`` builds)."""
    import ctypes

    try:
        with open("/proc/self/maps") as f:
            libs = {line.split()[-1] for line in f if "openblas" in line.rsplit("/", 1)[-1]}
    except OSError:
        return None
    for lib in sorted(libs):
        try:
            handle = ctypes.CDLL(lib)
        except OSError:
            continue
        for sym in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename64_",
                    "openblas_get_corename"):
            fn = getattr(handle, sym, None)
            if fn is not None:
                fn.restype = ctypes.c_char_p
                name = fn()
                return name.decode() if name else None
    return None


def _drjit_llvm_target() -> dict[str, object] | None:
    """Dr.Jit's LLVM target CPU and vector width, when Dr.Jit is already loaded in this process
    (it is never imported just to ask). The C entry points are not exposed to Python, so they are
    read from ``libdrjit-core`` by their C++ names; None where that fails."""
    import ctypes
    import sys

    dr = sys.modules.get("drjit")
    if dr is None or not getattr(dr, "__file__", None):
        return None
    try:
        lib = ctypes.CDLL(os.path.join(os.path.dirname(dr.__file__), "libdrjit-core.so"))
        cpu, width = lib._Z19jit_llvm_target_cpuv, lib._Z21jit_llvm_vector_widthv
    except (OSError, AttributeError):
        return None
    cpu.restype, width.restype = ctypes.c_char_p, ctypes.c_uint32
    name = cpu()
    if not name:   # the LLVM backend was never initialised in this process
        return None
    return {"target_cpu": name.decode(), "vector_width": int(width())}


@functools.lru_cache(maxsize=1)
def compute_platform() -> dict[str, object]:
    """What decides a render's floating-point results on this machine, for each shard's manifest
    record: CPU model and ISA flags, the SIMD targets numpy dispatches to, OpenBLAS's kernel
    family, Dr.Jit's LLVM target (when loaded), libc and the library versions. docs/design.md §4
    says which outputs are identical across machines and which agree within a tolerance."""
    libc = platform.libc_ver()
    out: dict[str, object] = {"cpu": machine_info()["cpu"], "machine": platform.machine(), "isa": _cpu_flags(),
                              "numpy_simd": _numpy_simd(), "libc": "-".join(x for x in libc if x) or None,
                              "versions": dependency_versions()}
    core = _openblas_core()
    if core:
        out["openblas_core"] = core
    target = _drjit_llvm_target()
    if target:
        out["drjit_llvm"] = target
    return out

