"""A default render decodes to the content pinned in ``tests/fixtures/pinned_render.npz``, on any
x86-64 CPU.

Decisions (group ids, scenes, FOVs, poses) must match exactly (poses at 1e-9); pixels within the
tolerances of ``content_compare.PixelTolerance`` (docs/design.md §4 "What is identical on every
CPU"). The planted-change tests prove the comparison still fails on a real content change. A
deliberate change of what ``omnibench render`` produces re-pins with
``python tests/test_output_pinned.py --repin`` (say why in the commit).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from content_compare import compare_content, decoded_content, pixel_agreement
from omnibench.cli import main as cli

FIXTURE = Path(__file__).parent / "fixtures" / "pinned_render.npz"
COMMAND = ["render", "--scenes", "demo:0,demo:1", "--groups-per-scene", "2", "--height", "32", "--seed", "3",
           "--no-progress", "-q"]

#: numpy's array transcendentals: on AVX-512 machines numpy routes several to SVML, which rounds
#: differently from the glibc / AVX2 code elsewhere; the perturbation test moves each by an ULP
TRANSCENDENTALS = ("sin", "cos", "tan", "arcsin", "arccos", "arctan", "arctan2", "exp", "exp2", "expm1", "log",
                   "log2", "log10", "log1p", "power", "cbrt", "sinh", "cosh", "tanh", "hypot")


def render(out: Path) -> dict:
    assert cli(COMMAND + ["--out", str(out)]) == 0
    return decoded_content(out)


def load_fixture() -> dict:
    with np.load(FIXTURE) as z:
        ref = {k: z[k] for k in z.files}
    ref["depth"] = ref["depth"].astype(np.float32)
    return ref


@pytest.fixture(scope="module")
def default_render(tmp_path_factory):
    out = tmp_path_factory.mktemp("pinned") / "ds"
    return out, render(out)


def test_default_render_matches_the_pinned_content(default_render):
    problems = compare_content(load_fixture(), default_render[1])
    assert problems == {"decisions": [], "rgb": [], "depth": []}


def test_each_shard_records_the_machine_that_rendered_it(default_render):
    manifest = json.loads((default_render[0] / "manifest.json").read_text())
    assert manifest["shards"]
    for rec in manifest["shards"].values():
        plat = rec["platform"]
        assert plat["machine"] and plat["cpu"] and isinstance(plat["isa"], list)
        assert plat["numpy_simd"] and plat["versions"]["numpy"] == np.__version__
        assert "mitsuba" in plat["versions"]


def _shift_geometry(monkeypatch, dx: float):
    import omnibench.scenes.procedural as procedural

    real = procedural.generate_demo_scene

    def shifted(*a, **k):
        scene = real(*a, **k)
        for m in scene.meshes:
            m.vertices = (m.vertices + np.float32(dx)).astype(np.float32)
        return scene

    monkeypatch.setattr(procedural, "generate_demo_scene", shifted)


def _brighten_colours(monkeypatch, levels: int):
    import omnibench.scenes.procedural as procedural

    real = procedural.generate_demo_scene

    def brighter(*a, **k):
        scene = real(*a, **k)
        for m in scene.meshes:
            if m.texture is not None:
                m.texture = np.clip(m.texture.astype(np.int16) + levels, 0, 255).astype(np.uint8)
            if m.vertex_colors is not None:
                m.vertex_colors = np.clip(m.vertex_colors.astype(np.int16) + levels, 0, 255).astype(np.uint8)
            m.base_color = tuple(min(255, int(c) + levels) for c in m.base_color)
        return scene

    monkeypatch.setattr(procedural, "generate_demo_scene", brighter)


def test_a_planted_geometry_change_fails_the_comparison(tmp_path, monkeypatch):
    _shift_geometry(monkeypatch, 0.01)   # every scene 1 cm along +x
    problems = compare_content(load_fixture(), render(tmp_path / "ds"))
    assert problems["decisions"] or problems["depth"]


def test_a_planted_colour_change_fails_only_the_colour_check(tmp_path, monkeypatch):
    _brighten_colours(monkeypatch, 4)
    problems = compare_content(load_fixture(), render(tmp_path / "ds"))
    assert problems["rgb"] and not problems["decisions"] and not problems["depth"]


def test_decisions_do_not_depend_on_numpy_array_transcendentals(tmp_path, monkeypatch, default_render):
    """Every numpy transcendental returns its result one ULP up or down (as CPU-specific SIMD
    routines may): the decisions stay exactly the same and the pixels within the tolerance."""
    rng = np.random.default_rng(0)
    for name in TRANSCENDENTALS:
        real = getattr(np, name)

        def nudged(*a, _real=real, **k):
            r = _real(*a, **k)
            arr = np.asarray(r)
            if arr.dtype.kind != "f" or arr.size == 0:
                return r
            out = np.where(rng.random(arr.shape) < 0.5, np.nextafter(arr, np.inf), np.nextafter(arr, -np.inf))
            out = out.astype(arr.dtype)
            return out if isinstance(r, np.ndarray) else out[()]

        monkeypatch.setattr(np, name, nudged)
    got = render(tmp_path / "ds")
    monkeypatch.undo()
    ref = default_render[1]
    problems = compare_content(ref, got)
    assert problems == {"decisions": [], "rgb": [], "depth": []}
    assert np.array_equal(ref["T_world_cam"], got["T_world_cam"])   # bit for bit


def _openblas_core(env: dict) -> str | None:
    code = "import numpy, json; from omnibench.provenance import compute_platform; " \
           "print(json.dumps(compute_platform().get('openblas_core')))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    return json.loads(r.stdout.strip().splitlines()[-1]) if r.returncode == 0 and r.stdout.strip() else None


def test_poses_do_not_depend_on_the_blas_kernel(tmp_path, default_render):
    """OpenBLAS picks its kernels per CPU; forcing its most basic x86-64 kernel family in a
    subprocess leaves every pose bit-identical to this process's render."""
    env = dict(os.environ, OPENBLAS_CORETYPE="Prescott")
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).parent), str(Path(__file__).parent.parent),
                                         env.get("PYTHONPATH", "")])
    here, forced = _openblas_core(dict(os.environ)), _openblas_core(env)
    if forced is None or forced == here:
        pytest.skip(f"numpy's OpenBLAS does not switch kernels by OPENBLAS_CORETYPE here ({here!r})")
    out = tmp_path / "ds"
    code = ("import sys, numpy as np; from omnibench.cli import main; from content_compare import decoded_content; "
            f"assert main({COMMAND + ['--out', str(out)]!r}) == 0; "
            f"np.save({str(tmp_path / 'T.npy')!r}, decoded_content({str(out)!r})['T_world_cam'])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert np.array_equal(np.load(tmp_path / "T.npy"), default_render[1]["T_world_cam"])


#: Dr.Jit's C entry point that sets the LLVM backend's target (not exposed to Python)
_SET_TARGET = "_Z19jit_llvm_set_targetPKcS0_j"


@pytest.mark.parametrize("cpu,features,width", [("x86-64-v2", "+sse4.2,+popcnt,+avx,+f16c", 4)])
def test_pixels_within_tolerance_for_another_drjit_target(tmp_path, default_render, cpu, features, width):
    """Dr.Jit compiles its kernels for the host CPU and vector width; compiled for a plainer
    target and width here, the render keeps its decisions exactly and its pixels within tolerance."""
    out = tmp_path / "ds"
    code = f"""
import ctypes, os, numpy as np
import drjit as dr, drjit.llvm
dr.eval(drjit.llvm.Float(1.0))   # the LLVM backend initialises with the host target first
lib = ctypes.CDLL(os.path.join(os.path.dirname(dr.__file__), "libdrjit-core.so"))
fn = getattr(lib, {_SET_TARGET!r}, None)
if fn is None:
    raise SystemExit(3)
fn.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint32]
fn({cpu!r}.encode(), {features!r}.encode(), {width})
got = lib._Z21jit_llvm_vector_widthv
got.restype = ctypes.c_uint32
assert got() == {width}, got()
from omnibench.cli import main
from content_compare import decoded_content
assert main({COMMAND + ['--out', str(out)]!r}) == 0
np.savez({str(tmp_path / 'c.npz')!r}, **decoded_content({str(out)!r}))
"""
    env = dict(os.environ, DRJIT_CACHE_DIR=str(tmp_path / "kernels"))
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).parent), str(Path(__file__).parent.parent),
                                         env.get("PYTHONPATH", "")])
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    if r.returncode == 3:
        pytest.skip(f"this Dr.Jit build has no {_SET_TARGET}")
    assert r.returncode == 0, r.stderr[-2000:]
    with np.load(tmp_path / "c.npz") as z:
        got = {k: z[k] for k in z.files}
    ref = default_render[1]
    assert compare_content(ref, got) == {"decisions": [], "rgb": [], "depth": []}
    assert np.array_equal(ref["T_world_cam"], got["T_world_cam"])


def repin() -> None:
    """Re-record the fixture from this checkout's default render (a deliberate content change)."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        c = render(Path(tmp) / "ds")
    FIXTURE.parent.mkdir(parents=True, exist_ok=True)
    # depth cells are half floats by default, so float16 holds the decoded depth exactly
    assert np.array_equal(c["depth"].astype(np.float16).astype(np.float32), c["depth"])
    np.savez_compressed(FIXTURE, **{**c, "depth": c["depth"].astype(np.float16)})
    print(f"wrote {FIXTURE}: {len(c['group_id'])} groups, {pixel_agreement(c, c)}")


if __name__ == "__main__":
    if sys.argv[1:] != ["--repin"]:
        sys.exit("usage: python tests/test_output_pinned.py --repin")
    sys.path.insert(0, str(Path(__file__).parent))
    repin()
