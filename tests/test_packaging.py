"""The wheel carries everything the CLI reads at run time: built from the sources, installed into a
temporary folder and run from a folder outside the checkout, ``render`` finds its rig presets and
``tables`` the paper's reference table. The source tree's user-facing copies match the packaged data."""

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from omnibench.resources import USER_FACING_COPIES, asset_path

REPO = Path(__file__).resolve().parents[1]


def _files(root: Path) -> dict[str, bytes]:
    if root.is_file():
        return {root.name: root.read_bytes()}
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != "README.md"}


@pytest.mark.parametrize("asset,copy", sorted(USER_FACING_COPIES.items()))
def test_user_facing_copies_match_the_packaged_data(asset, copy):
    packaged = _files(asset_path(*asset.split("/")))
    user = _files(REPO / copy)
    assert packaged, asset
    assert packaged == user, f"omnibench/assets/{asset} and {copy} differ: copy one onto the other"


def test_no_packaged_path_points_into_the_checkout():
    from omnibench.eval.tables import REFERENCE_PATH
    from omnibench.methods.stereo_common import DEFAULT_MANIFEST
    from omnibench.rigs.loader import PRESET_DIR
    from omnibench.scenes.hm3d import lists_dir

    package = Path(__import__("omnibench").__file__).parent
    for p in (REFERENCE_PATH, DEFAULT_MANIFEST, PRESET_DIR):
        assert package in Path(p).parents, p
    if not os.environ.get("OMNIBENCH_SCENE_LISTS"):
        assert package in lists_dir().parents


def _run(cmd, cwd, env, timeout=300):
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{cmd} failed ({r.returncode}):\n{r.stdout}\n{r.stderr}"
    return r


def test_wheel_installs_and_runs_outside_the_checkout(tmp_path):
    # build from a copy of the package sources, so the build writes nothing into the checkout
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    shutil.copytree(REPO / "omnibench", src / "omnibench", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--quiet", "-w",
          str(tmp_path / "dist"), str(src)], cwd=tmp_path, env=env)
    (wheel,) = (tmp_path / "dist").glob("omnibench-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for asset in ("rigs/random.yaml", "leaderboard/paper_reference.csv", "scenes/hm3d/minival.txt",
                  "baselines/weights.sha256"):
        assert f"omnibench/assets/{asset}" in names, asset

    site = tmp_path / "site"
    _run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-compile", "--quiet", "--target", str(site),
          str(wheel)], cwd=tmp_path, env=env)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env["PYTHONPATH"] = str(site)  # the installed copy, not the checkout; dependencies from this interpreter
    r = _run([sys.executable, "-c", "import omnibench; print(omnibench.__file__)"], cwd=elsewhere, env=env)
    assert Path(r.stdout.strip()).is_relative_to(site)
    # doctor sees a wheel install: its fix lines name the package, not a checkout's '.'
    r = _run([sys.executable, "-c", "from omnibench.doctor import detect_install as d; i = d(); "
              "print(i.kind, i.extra('onnx'))"], cwd=elsewhere, env=env)
    assert r.stdout.strip() == "wheel pip install 'omnibench[onnx]'"

    omnibench = [sys.executable, "-m", "omnibench"]
    _run(omnibench + ["render", "--scenes", "demo:0", "--groups-per-scene", "1", "--height", "16", "--rig",
                      "random", "--out", "ds", "--quiet"], cwd=elsewhere, env=env)
    assert (elsewhere / "ds" / "manifest.json").is_file()
    r = _run(omnibench + ["tables", "--out", "tables", "--print"], cwd=elsewhere, env=env)
    assert "reported" in r.stdout.lower() or "FastViDAR" in r.stdout
    assert (elsewhere / "tables" / "main.md").is_file()
    assert sorted(p.name for p in elsewhere.iterdir()) == ["ds", "tables"]  # nothing else written here
    # the console script the wheel declares
    r = _run([str(site / "bin" / "omnibench"), "--version"], cwd=elsewhere, env=env)
    assert r.stdout.startswith("omnibench ")
