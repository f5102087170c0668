"""scripts/install_torch.sh (the Makefile's torch step): a torch that imports is kept; without an NVIDIA
driver torch comes from PyTorch's CPU index, and from the default index when that one cannot be used.
pip runs with --dry-run against local indexes holding a stand-in torch wheel, so nothing is installed
and nothing is downloaded."""

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "install_torch.sh"
UNREACHABLE = "http://127.0.0.1:9/"   # the discard port: connection refused at once

no_driver = pytest.mark.skipif(shutil.which("nvidia-smi") is not None or Path("/proc/driver/nvidia").exists(),
                               reason="this machine has an NVIDIA driver: the script uses the default index")


def _index_with_torch(root: Path) -> str:
    """A PEP 503 index (file://) serving a stand-in torch-2.13.0 wheel."""
    folder = root / "simple" / "torch"
    folder.mkdir(parents=True)
    wheel = folder / "torch-2.13.0-py3-none-any.whl"
    info = "torch-2.13.0.dist-info"
    with zipfile.ZipFile(wheel, "w") as z:
        z.writestr("torch/__init__.py", "")
        z.writestr(f"{info}/METADATA", "Metadata-Version: 2.1\nName: torch\nVersion: 2.13.0\n")
        z.writestr(f"{info}/WHEEL", "Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\nTag: py3-none-any\n")
        z.writestr(f"{info}/RECORD", "")
    (folder / "index.html").write_text(f'<html><body><a href="{wheel.name}">{wheel.name}</a></body></html>\n')
    return (root / "simple").as_uri()


def _python_without_torch(root: Path) -> Path:
    """This interpreter, with a torch on PYTHONPATH that fails to import (pip's view is unchanged)."""
    shadow = root / "shadow" / "torch"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text("raise ImportError('no torch here')\n")
    py = root / "python"
    py.write_text(f'#!/bin/sh\nPYTHONPATH={shadow.parent} exec {sys.executable} "$@"\n')
    py.chmod(0o755)
    return py


def _run(py, env_extra, tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("PIP_")}
    env.update(PIP_CONFIG_FILE=os.devnull, PIP_DISABLE_PIP_VERSION_CHECK="1", **env_extra)
    # --ignore-installed: pip must find torch in an index although this interpreter has one
    r = subprocess.run(["sh", str(SCRIPT), str(py), "--dry-run", "--no-deps", "--ignore-installed"],
                       capture_output=True, text=True, env=env, timeout=120, cwd=tmp_path)
    return r.returncode, r.stdout + r.stderr


def test_an_importable_torch_is_kept(tmp_path):
    rc, out = _run(sys.executable, {"OMNIBENCH_TORCH_CPU_INDEX": UNREACHABLE}, tmp_path)
    assert rc == 0 and "is installed: kept" in out and "Would install" not in out


@no_driver
def test_cpu_index_first_then_the_default_index(tmp_path):
    py = _python_without_torch(tmp_path)
    good = _index_with_torch(tmp_path / "good")
    empty = (tmp_path / "empty")
    empty.mkdir()
    # the CPU index serves torch: it is used, the default index (empty) is not needed
    rc, out = _run(py, {"OMNIBENCH_TORCH_CPU_INDEX": good, "PIP_INDEX_URL": empty.as_uri()}, tmp_path)
    assert rc == 0 and f"(CPU build) from {good}" in out and "Would install torch-2.13.0" in out, out
    assert "trying the default index" not in out
    # the CPU index is unreachable: the default index (here the local one) provides torch
    rc, out = _run(py, {"OMNIBENCH_TORCH_CPU_INDEX": UNREACHABLE, "PIP_INDEX_URL": good}, tmp_path)
    assert rc == 0 and f"could not install torch==2.13.0 from {UNREACHABLE}: trying the default index" in out, out
    assert "Would install torch-2.13.0" in out
    # neither has it: the script fails with pip's error
    rc, out = _run(py, {"OMNIBENCH_TORCH_CPU_INDEX": UNREACHABLE, "PIP_INDEX_URL": empty.as_uri()}, tmp_path)
    assert rc != 0 and "No matching distribution found for torch==2.13.0" in out, out
