"""benchmarks/gpu_check.sh on its CPU paths (no GPU here): every step runs and the comparison of
two renders of the same poses passes; the comparison itself catches a changed pixel."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import gpu_check  # noqa: E402


def test_gpu_check_script_runs_its_cpu_paths(tmp_path):
    env = dict(os.environ, PYTHON=sys.executable, PYTHONPATH=str(ROOT))
    p = subprocess.run(["bash", str(ROOT / "benchmarks" / "gpu_check.sh"), "--cpu", str(tmp_path / "out")],
                       env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "-> PASS" in p.stdout and "all steps passed" in p.stdout
    for name in ("bench-tiny-full-fp32", "bench-tiny-aha-fp32"):
        assert "model-only: median" in (tmp_path / "out" / f"{name}.log").read_text()


def test_compare_flags_depth_colour_and_mask_differences():
    rng = np.random.default_rng(0)
    ref = {"depth": rng.uniform(1, 10, (2, 4, 8, 16)).astype(np.float32),
           "rgb": rng.integers(0, 256, (2, 4, 8, 16, 3), dtype=np.uint8)}
    ref["valid"] = ref["depth"] > 0
    assert gpu_check.compare(ref, {k: v.copy() for k, v in ref.items()}, 1e-5)["ok"]
    d = {k: v.copy() for k, v in ref.items()}
    d["depth"][1, 2, 3, 4] *= 1 + 3e-5
    r = gpu_check.compare(ref, d, 1e-5)
    assert not r["ok"] and r["depth_over_rtol"] == 1 and 2e-5 < r["depth_max_rel"] < 4e-5
    c = {k: v.copy() for k, v in ref.items()}
    c["rgb"][0, 0, 0, 0, 1] ^= 1
    assert gpu_check.compare(ref, c, 1e-5)["colour_mismatch"] == 1
    m = {k: v.copy() for k, v in ref.items()}
    m["valid"][0, 1, 2, 3] = False
    assert gpu_check.compare(ref, m, 1e-5)["valid_mismatch"] == 1
