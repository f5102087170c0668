"""``run_checks``: what works on this machine and what is missing, each missing thing with its exact fix.

Probes that can abort the process (Dr.Jit picking a variant with a bad libLLVM, an OpenGL context
with a broken driver) run in a child Python process with a timeout, so a failed probe is a finding,
never a crash of the caller.
"""

from __future__ import annotations

import ctypes.util
import importlib.metadata
import importlib.util
import json
import os
import platform
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import omnibench
from omnibench import provenance

#: a probe subprocess gets this long (the first LLVM JIT compile of a variant takes a few seconds)
PROBE_TIMEOUT_S = 120


@dataclass
class Check:
    """One finding: ``ok`` or not, what was found (``detail``) and, when not ok, the ``fix``.
    ``required``: omnibench's default path (render with Mitsuba on the CPU) needs it."""

    group: str
    name: str
    ok: bool
    detail: str
    fix: str = ""
    required: bool = False
    facts: dict = field(default_factory=dict)


def _probe(code: str, env: dict | None = None, timeout: float = PROBE_TIMEOUT_S) -> tuple[bool, str]:
    """Run ``code`` in a fresh interpreter; (succeeded, last line of output or the failure)."""
    try:
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout,
                           env={**os.environ, **(env or {})})
    except subprocess.TimeoutExpired:
        return False, f"no answer within {timeout:.0f} s"
    out = (r.stdout.strip().splitlines() or [""])[-1]
    if r.returncode == 0:
        return True, out
    err = [ln for ln in (r.stderr.strip().splitlines() or []) if ln.strip()]
    how = f"exit code {r.returncode}" if r.returncode > 0 else f"killed by signal {-r.returncode} (aborted)"
    return False, f"{how}: {err[-1] if err else out}"[:400]


def _version(dist: str) -> str | None:
    return provenance.package_version(dist)


@dataclass(frozen=True)
class Install:
    """How the omnibench in use was installed: ``"checkout"`` (a source checkout, editable or on
    ``PYTHONPATH``; ``root`` is the folder holding its pyproject.toml) or ``"wheel"`` (a wheel or
    sdist installed into site-packages; ``root`` is None). Fix lines depend on it: a wheel has no
    ``.`` to ``pip install -e`` and no baselines/README.md beside it."""

    kind: str
    root: Path | None = None

    def extra(self, name: str) -> str:
        """The pip command that adds optional dependency group ``name`` (``onnx``, ``ray``, ...)."""
        if self.kind == "checkout":
            here = self.root is not None and Path.cwd().resolve() == self.root
            return f"pip install -e '{'.' if here or self.root is None else self.root}[{name}]'"
        # pip keeps the installed omnibench (it satisfies the requirement) and adds the extra's packages
        return f"pip install 'omnibench[{name}]'"

    def doc(self, rel: str) -> str:
        """Where a document of the source tree (``rel``, e.g. ``baselines/README.md``) is to be read."""
        if self.kind == "checkout" and self.root is not None:
            here = Path.cwd().resolve() == self.root
            return rel if here else str(self.root / rel)
        return f"{rel} of omnibench's source tree, not shipped in the wheel"


def _is_checkout(folder: Path) -> bool:
    """Whether ``folder`` is omnibench's source root (its pyproject.toml names the project)."""
    try:
        text = (folder / "pyproject.toml").read_text(encoding="utf-8", errors="replace")
    except OSError:
        return False
    return re.search(r'^name\s*=\s*["\']omnibench["\']', text, re.MULTILINE) is not None


def detect_install(package_dir: Path | None = None) -> Install:
    """How omnibench was installed (see :class:`Install`). A package folder inside a source checkout
    is a checkout whatever the metadata says (``PYTHONPATH`` beats a stale editable install);
    otherwise pip's ``direct_url.json`` decides (``dir_info.editable`` for ``pip install -e``)."""
    pkg = (package_dir or Path(omnibench.__file__).parent).resolve()
    if _is_checkout(pkg.parent):
        return Install("checkout", pkg.parent)
    try:
        text = importlib.metadata.distribution("omnibench").read_text("direct_url.json")
        info = json.loads(text) if text else {}
    except (importlib.metadata.PackageNotFoundError, ValueError):
        info = {}
    if isinstance(info, dict) and (info.get("dir_info") or {}).get("editable"):
        url = str(info.get("url", ""))
        root = Path(url[len("file://"):]) if url.startswith("file://") else None
        return Install("checkout", root.resolve() if root else None)
    return Install("wheel")


def module_location(module) -> str:
    """Where an imported module lives: its file, or for a namespace package (no ``__init__.py``,
    ``__file__`` is None) the folders of its ``__path__``."""
    if getattr(module, "__file__", None):
        return str(module.__file__)
    return ", ".join(map(str, getattr(module, "__path__", []))) or "(no location)"


def spec_location(spec) -> str:
    """:func:`module_location` for a module found but not imported (an ``importlib`` spec)."""
    if spec.origin and spec.has_location:
        return str(spec.origin)
    return ", ".join(map(str, spec.submodule_search_locations or [])) or "(no location)"


#: prints where a probe's module ``m`` lives (:func:`module_location`, inside a child process)
_WHERE = "print(m.__file__ or ', '.join(map(str, getattr(m, '__path__', []))) or '(no location)')"


def check_python(install: Install | None = None) -> list[Check]:
    install = install or detect_install()
    v = sys.version_info
    ok = v >= (3, 11)
    loc = Path(omnibench.__file__).resolve().parent
    commit = provenance.git_commit()
    how = (f"source checkout {install.root}" if install.kind == "checkout" and install.root else
           "source checkout" if install.kind == "checkout" else "installed wheel")
    return [
        Check("python", "python", ok, f"Python {platform.python_version()} at {sys.executable}",
              "" if ok else "install Python >= 3.11 and a virtual environment with it", required=True),
        Check("python", "omnibench", True, f"omnibench {omnibench.__version__} from {loc} ({how}"
              + (f", commit {commit})" if commit else ", not a git checkout)"),
              facts={"version": omnibench.__version__, "commit": commit, "location": str(loc),
                     "install": install.kind, "root": str(install.root) if install.root else None}),
    ]


_MITSUBA_PROBE = """
import mitsuba as mi, drjit as dr
mi.set_variant({variant!r})
scene = mi.load_dict({{"type": "scene", "s": {{"type": "sphere"}}}})
ray = mi.Ray3f(mi.Point3f(0, 0, -5), mi.Vector3f(0, 0, 1))
t = scene.ray_intersect(ray).t
dr.eval(t)
print(f"hit at t={{t}}")
"""


def check_mitsuba() -> list[Check]:
    from omnibench.errors import DependencyError
    from omnibench.render.llvm import FIX, MIN_LLVM_MAJOR, check_llvm

    out = []
    llvm_ok = False
    try:
        lib = check_llvm()
        llvm_ok = True
        out.append(Check("renderer", "libLLVM", True, f"{lib.path} (version {'.'.join(map(str, lib.version or ()))}, "
                                                      f"found via {lib.source})", required=True))
    except DependencyError as e:
        out.append(Check("renderer", "libLLVM", False, str(e), FIX.format(min=MIN_LLVM_MAJOR), required=True))
    mi_version = _version("mitsuba")
    if mi_version is None:
        out.append(Check("renderer", "mitsuba", False, "mitsuba is not installed",
                         "pip install mitsuba==3.9.1 drjit==1.5.0", required=True))
        return out
    for variant, required in (("llvm_ad_rgb", True), ("cuda_ad_rgb", False)):
        if variant.startswith("llvm") and not llvm_ok:
            out.append(Check("renderer", f"mitsuba {variant}", False, "not probed: no usable libLLVM (above)",
                             FIX.format(min=MIN_LLVM_MAJOR), required=True))
            continue
        if variant.startswith("cuda") and ctypes.util.find_library("cuda") is None:
            out.append(Check("renderer", f"mitsuba {variant}", False, "no CUDA driver (libcuda) on this machine",
                             "only on a machine with an NVIDIA GPU and its driver; the llvm variant renders on the CPU"))
            continue
        ok, msg = _probe(_MITSUBA_PROBE.format(variant=variant))
        out.append(Check("renderer", f"mitsuba {variant}", ok,
                         f"mitsuba {mi_version}: {'traced a ray, ' + msg if ok else msg}",
                         "" if ok else (f"OMNIBENCH_MITSUBA_VARIANT=llvm_ad_rgb renders on the CPU; for {variant} check "
                                        "the NVIDIA driver (nvidia-smi)" if variant.startswith("cuda") else
                                        FIX.format(min=MIN_LLVM_MAJOR)),
                         required=required))
    return out


_PYRENDER_PROBE = """
import pyrender
r = pyrender.OffscreenRenderer(8, 8)
r.delete()
print("offscreen context ok")
"""


def check_pyrender(install: Install | None = None) -> list[Check]:
    install = install or detect_install()
    out = []
    have = _version("pyrender")
    for platform_name, lib, fix in (
            ("osmesa", "OSMesa", "apt-get install libosmesa6 (and pip install 'PyOpenGL>=3.1.5')"),
            ("egl", "EGL", "apt-get install libegl1 libgl1-mesa-dri (EGL needs a GPU driver or Mesa's software EGL)")):
        found = ctypes.util.find_library(lib)
        if not found:
            out.append(Check("renderer", f"pyrender {platform_name}", False, f"lib{lib} not found", fix))
            continue
        if have is None:
            out.append(Check("renderer", f"pyrender {platform_name}", False, f"lib{lib} found ({found}); pyrender "
                             "is not installed", f"pip install pyrender==0.1.45 --no-deps && {install.extra('pyrender')}"))
            continue
        ok, msg = _probe(_PYRENDER_PROBE, env={"PYOPENGL_PLATFORM": platform_name}, timeout=60)
        out.append(Check("renderer", f"pyrender {platform_name}", ok, f"lib{lib} ({found}), pyrender {have}: {msg}",
                         "" if ok else f"{fix}; then PYOPENGL_PLATFORM={platform_name} omnibench render --renderer pyrender"))
    return out


def check_torch() -> list[Check]:
    try:
        import torch
    except ImportError as e:
        return [Check("compute", "torch", False, f"not importable ({e})",
                      "pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu (the CPU build; on a "
                      "GPU machine the CUDA build for its driver, https://pytorch.org/get-started)",
                      required=True)]
    out = [Check("compute", "torch", True, f"torch {torch.__version__}, {torch.get_num_threads()} CPU threads",
                 required=True)]
    if torch.cuda.is_available():
        devs = [f"cuda:{i} {torch.cuda.get_device_name(i)} "
                f"({torch.cuda.get_device_properties(i).total_memory / 2 ** 30:.0f} GiB)"
                for i in range(torch.cuda.device_count())]
        out.append(Check("compute", "CUDA devices", True, "; ".join(devs), facts={"devices": devs}))
    else:
        why = "CPU build of torch" if torch.version.cuda is None else f"torch built for CUDA {torch.version.cuda}, no device"
        out.append(Check("compute", "CUDA devices", False, f"none ({why})",
                         "on a machine with an NVIDIA GPU install a CUDA torch build (https://pytorch.org/get-started); "
                         "everything except omnistereo and TensorRT runs on the CPU"))
    return out


def check_deploy(install: Install | None = None) -> list[Check]:
    install = install or detect_install()
    out = []
    ort = _version("onnxruntime")
    if ort is None:
        out.append(Check("deploy", "onnxruntime", False, "not installed", install.extra("onnx")))
    else:
        import onnxruntime

        out.append(Check("deploy", "onnxruntime", True,
                         f"onnxruntime {ort}, providers {', '.join(onnxruntime.get_available_providers())}"))
    trt = importlib.util.find_spec("tensorrt") is not None
    trtexec = shutil.which("trtexec")
    if trt or trtexec:
        out.append(Check("deploy", "TensorRT", True, f"python module {'found' if trt else 'absent'}; trtexec "
                                                     f"{trtexec or 'not on PATH'}"))
    else:
        out.append(Check("deploy", "TensorRT", False, "neither the tensorrt module nor trtexec found",
                         "on a CUDA machine: pip install tensorrt (or NVIDIA's TensorRT packages / JetPack on a Jetson); "
                         "'omnibench export' writes the trtexec commands without it"))
    ray = _version("ray")
    out.append(Check("deploy", "ray", ray is not None, f"ray {ray}" if ray else "not installed",
                     "" if ray else f"{install.extra('ray')} (only for render --executor ray)"))
    return out


def _with_path(folder: Path) -> dict:
    """Environment for a probe that imports from ``folder`` first (and still finds omnibench)."""
    return {"PYTHONPATH": os.pathsep.join(p for p in (str(folder), os.environ.get("PYTHONPATH", "")) if p)}


def _weights(folder: Path, patterns) -> list[Path]:
    return sorted(p for pat in patterns for p in folder.glob(pat)) if folder.is_dir() else []


def _timm_fix(install: Install) -> str:
    """timm without its dependencies, plus the torchvision timm imports unless the installed one is
    the build made for the installed torch (PyPI's torchvision pulls a CUDA build a CPU torch cannot
    load, and its own torch pin)."""
    readme = install.doc("baselines/README.md")
    try:
        import torch
    except ImportError:
        return f"install torch first (above), then pip install --no-deps timm and its torchvision; see {readme}"
    from omnibench.methods.lightstereo import torchvision_command, torchvision_version

    want, have = torchvision_version(torch.__version__), _version("torchvision")
    local = torch.__version__.partition("+")[2]
    matched = (have is not None and want is not None and have.partition("+")[0] == want
               and have.partition("+")[2] == local)
    cmd = "pip install --no-deps timm"
    if not matched:
        cmd += f" && {torchvision_command(torch.__version__, torch.version.cuda)}"
    why = (f"keeps torch {torch.__version__} and its torchvision {have}" if matched else
           f"the torchvision built for torch {torch.__version__}" + (f", replacing torchvision {have}" if have else ""))
    return f"{cmd} ({why}; see {readme})"


def check_baselines(weights_dir: Path, checkouts_dir: Path, install: Install | None = None) -> list[Check]:
    install = install or detect_install()
    from omnibench.methods.lightstereo import LIGHTSTEREO_FILE
    from omnibench.methods.omnistereo import DEFAULT_CHECKPOINT

    out = []
    try:
        import torch

        cuda = torch.cuda.is_available()
    except ImportError:
        cuda = False

    # vggt: the installed package, or a clone under checkouts_dir
    clone = checkouts_dir / "vggt"
    spec = importlib.util.find_spec("vggt")
    if spec is None and (clone / "vggt").is_dir():
        ok, msg = _probe(f"import vggt.models.vggt, vggt as m; {_WHERE}", env=_with_path(clone), timeout=60)
        where = f"clone {clone} (pass --repo {clone})"
    elif spec is not None:
        ok, msg = _probe(f"import vggt.models.vggt, vggt as m; {_WHERE}", timeout=60)
        where = f"installed package {spec_location(spec)}"
    else:
        ok, msg, where = False, "the 'vggt' package is not importable", ""
    out.append(Check("baselines", "vggt code", ok, f"{where}: {'imports from ' + msg if ok else msg}" if where else msg,
                     "" if ok else "git clone https://github.com/facebookresearch/vggt && pip install -e vggt "
                                   f"(see {install.doc('baselines/README.md')})"))
    w = _weights(weights_dir / "vggt", ("*.pt", "*.safetensors"))
    out.append(Check("baselines", "vggt weights", bool(w), ", ".join(map(str, w)) or f"none in {weights_dir / 'vggt'}",
                     "" if w else f"download VGGT-1B model.pt to {weights_dir / 'vggt'}/model.pt (non-commercial "
                                  "licence) and pass --weights"))
    out.append(Check("baselines", "vggt GPU", True, "CPU or CUDA" + (" (CUDA available)" if cuda else
                                                                    " (CPU here: minutes per group)")))

    # lightstereo: an OpenStereo v2 checkout and timm, imported the way the adapter imports it
    repo = Path(os.environ.get("OMNIBENCH_OPENSTEREO_REPO") or checkouts_dir / "OpenStereo")
    has = (repo / LIGHTSTEREO_FILE).is_file()
    timm = _version("timm")
    if not has:
        ok, detail = False, f"OpenStereo checkout {repo}: missing"
        fix = (f"git clone -b v2 https://github.com/XiandaGuo/OpenStereo {checkouts_dir / 'OpenStereo'} "
               "(or set OMNIBENCH_OPENSTEREO_REPO)")
    elif timm is None:
        ok, detail = False, f"OpenStereo checkout {repo}: found; timm not installed"
        fix = _timm_fix(install)
    else:
        ok, msg = _probe("from pathlib import Path; from omnibench.methods.lightstereo import import_lightstereo; "
                         f"print(import_lightstereo(Path({str(repo)!r})).__module__)", timeout=60)
        detail = f"OpenStereo checkout {repo}, timm {timm}: {'imports ' + msg if ok else msg}"
        fix = "" if ok else (f"see the error above and {install.doc('baselines/README.md')} (timm and torchvision "
                             "versions)")
    out.append(Check("baselines", "lightstereo code", ok, detail, fix))
    w = _weights(weights_dir / "lightstereo", ("*.ckpt", "*.pth", "*.pt", "*.tar"))
    out.append(Check("baselines", "lightstereo weights", bool(w),
                     ", ".join(map(str, w)) or f"none in {weights_dir / 'lightstereo'}",
                     "" if w else f"put LightStereo-M-SceneFlow.ckpt (or your fine-tune) in {weights_dir / 'lightstereo'} "
                                  "and pass --weights"))
    out.append(Check("baselines", "lightstereo GPU", True, "CPU or CUDA"))

    # omnistereo: its checkout (which holds the checkpoint) and a CUDA GPU
    repo = Path(os.environ.get("OMNIBENCH_OMNISTEREO_REPO") or checkouts_dir / "OmniStereo")
    has = (repo / "models" / "omnistereo.py").is_file()
    if not has:
        ok, detail = False, f"checkout {repo}: missing"
        fix = (f"git clone https://github.com/DengJiaxi1/OmniStereo {checkouts_dir / 'OmniStereo'} (or set "
               "OMNIBENCH_OMNISTEREO_REPO); then build its CUDA extension: cd utils/iter_pixels_cuda && "
               "python setup.py install")
    else:
        ok, msg = _probe(f"import models.omnistereo as m; {_WHERE}", env=_with_path(repo), timeout=60)
        detail = f"checkout {repo}: {'imports ' + msg if ok else msg}"
        fix = "" if ok else ("install what the error names (its code also needs torchvision, scipy and ocamcamera); "
                             "build its CUDA extension: cd utils/iter_pixels_cuda && python setup.py install")
    out.append(Check("baselines", "omnistereo code", ok, detail, fix))
    ckpt = repo / DEFAULT_CHECKPOINT
    out.append(Check("baselines", "omnistereo weights", ckpt.is_file(), str(ckpt) + ("" if ckpt.is_file() else " missing"),
                     "" if ckpt.is_file() else f"the checkpoint comes with the checkout ({DEFAULT_CHECKPOINT}); "
                                               "or pass --weights PATH"))
    out.append(Check("baselines", "omnistereo GPU", cuda, "CUDA available" if cuda else "needs a CUDA GPU; none here",
                     "" if cuda else "run omnistereo on a machine with an NVIDIA GPU and a CUDA torch build"))
    return out


def run_checks(weights_dir: str | os.PathLike = "baselines/weights",
               checkouts_dir: str | os.PathLike = "baselines/checkouts", install: Install | None = None) -> list[Check]:
    """Every check, in report order. ``weights_dir``/``checkouts_dir``: where baselines/README.md
    puts the baselines' weights and clones; ``install``: how omnibench was installed (detected when
    None), which the fix lines follow."""
    weights_dir, checkouts_dir = Path(weights_dir).expanduser(), Path(checkouts_dir).expanduser()
    install = install or detect_install()
    return (check_python(install) + check_mitsuba() + check_pyrender(install) + check_torch()
            + check_deploy(install) + check_baselines(weights_dir, checkouts_dir, install))
