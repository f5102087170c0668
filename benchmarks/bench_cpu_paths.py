"""How a default render's decoded content moves when each CPU-selected code path is varied.

Renders the pinned-content command (tests/test_output_pinned.py) in a fresh process per variant and
compares each with the plain render: decisions (group ids, FOVs, poses) bit for bit, pixels as the
share of bit-identical rgb values and depth pixels. Variants, each runnable on any x86-64 machine:

* ``openblas-prescott``: OpenBLAS's most basic kernels (``OPENBLAS_CORETYPE=Prescott``; numpy's
  DYNAMIC_ARCH OpenBLAS picks its kernels per CPU);
* ``numpy-baseline``: numpy's baseline SIMD only (``NPY_DISABLE_CPU_FEATURES=X86_V3``);
* ``ulp-nudge``: every numpy transcendental's result moved one ULP up or down (what SVML on AVX-512
  CPUs does to numpy's array trigonometry);
* ``drjit-v2x4`` / ``drjit-haswell8``: Dr.Jit's LLVM kernels compiled for x86-64-v2 at 4 lanes /
  haswell at 8 lanes (``jit_llvm_set_target``).

    python benchmarks/bench_cpu_paths.py [--height 32]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

PRELUDE = {
    "plain": "",
    "openblas-prescott": "",
    "numpy-baseline": "",
    "ulp-nudge": """
import numpy as np
_rng = np.random.default_rng(0)
for _n in ("sin", "cos", "tan", "arcsin", "arccos", "arctan", "arctan2", "exp", "exp2", "expm1", "log", "log2",
           "log10", "log1p", "power", "cbrt", "sinh", "cosh", "tanh", "hypot"):
    def _nudged(*a, _f=getattr(np, _n), **k):
        r = _f(*a, **k)
        x = np.asarray(r)
        if x.dtype.kind != "f" or x.size == 0:
            return r
        y = np.where(_rng.random(x.shape) < 0.5, np.nextafter(x, np.inf), np.nextafter(x, -np.inf)).astype(x.dtype)
        return y if isinstance(r, np.ndarray) else y[()]
    setattr(np, _n, _nudged)
""",
    "drjit-v2x4": "TARGET = ('x86-64-v2', '+sse4.2,+popcnt,+avx,+f16c', 4)",
    "drjit-haswell8": "TARGET = ('haswell', '', 8)",
}
ENV = {"openblas-prescott": {"OPENBLAS_CORETYPE": "Prescott"}, "numpy-baseline": {"NPY_DISABLE_CPU_FEATURES": "X86_V3"}}

BODY = """
import ctypes, os, sys
import numpy as np
if "TARGET" in globals():
    import drjit as dr, drjit.llvm
    dr.eval(drjit.llvm.Float(1.0))
    lib = ctypes.CDLL(os.path.join(os.path.dirname(dr.__file__), "libdrjit-core.so"))
    fn = lib._Z19jit_llvm_set_targetPKcS0_j
    fn.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint32]
    fn(TARGET[0].encode(), TARGET[1].encode(), TARGET[2])
sys.path.insert(0, {tests!r})
from content_compare import decoded_content
from omnibench.cli import main
assert main({cmd!r}) == 0
np.savez({npz!r}, **decoded_content({out!r}))
"""


def run_variant(name: str, height: int, tmp: Path) -> dict:
    out, npz = tmp / name, tmp / f"{name}.npz"
    cmd = ["render", "--scenes", "demo:0,demo:1", "--groups-per-scene", "2", "--height", str(height), "--seed", "3",
           "--no-progress", "-q", "--out", str(out)]
    code = PRELUDE[name] + BODY.format(tests=str(ROOT / "tests"), cmd=cmd, npz=str(npz), out=str(out))
    env = dict(os.environ, DRJIT_CACHE_DIR=str(tmp / f"kernels-{name}"), **ENV.get(name, {}))
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    subprocess.run([sys.executable, "-c", code], check=True, env=env)
    with np.load(npz) as z:
        return {k: z[k] for k in z.files}


def compare(ref: dict, got: dict) -> dict:
    d_rgb = np.abs(ref["rgb"].astype(np.int16) - got["rgb"].astype(np.int16))
    return {"ids_equal": bool(np.array_equal(ref["group_id"], got["group_id"])),
            "poses_bit_identical": bool(np.array_equal(ref["T_world_cam"], got["T_world_cam"])),
            "pose_max_diff": float(np.abs(ref["T_world_cam"] - got["T_world_cam"]).max()),
            "rgb_identical_share": float((d_rgb == 0).mean()),
            "depth_identical_share": float((ref["depth"] == got["depth"]).mean())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--height", type=int, default=32)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        ref = run_variant("plain", args.height, Path(tmp))
        rows = {name: compare(ref, run_variant(name, args.height, Path(tmp))) for name in PRELUDE if name != "plain"}
    if args.json:
        print(json.dumps(rows, indent=1))
        return
    print(f"{'variant':20s} {'ids':>5s} {'poses bit-equal':>16s} {'pose max diff':>14s} {'rgb equal':>10s} {'depth equal':>12s}")
    for name, r in rows.items():
        print(f"{name:20s} {str(r['ids_equal']):>5s} {str(r['poses_bit_identical']):>16s} {r['pose_max_diff']:14.3g} "
              f"{r['rgb_identical_share']:10.4f} {r['depth_identical_share']:12.4f}")


if __name__ == "__main__":
    main()
