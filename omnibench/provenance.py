"""Versions, git commit and machine facts recorded with every manifest, result row and timing."""

from __future__ import annotations

import datetime as _dt
import functools
import importlib.metadata
import os
import platform
import subprocess
from pathlib import Path

import omnibench

_TRACKED = ("numpy", "torch", "mitsuba", "drjit", "trimesh", "pyarrow", "openexr", "opencv-python-headless",
            "pyrender", "onnx", "onnxruntime", "ray")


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
    """CPU / OS facts of this machine (the GPU, where used, is added by the timing code)."""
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
